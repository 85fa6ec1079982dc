"""Campaigns: problems x planners x variants x seeds, each run a plan, a prediction and a Monte Carlo.

A campaign spec (:mod:`.spec`, TOML) lists problem files, planners with their options, seeds and
trials, and ``[[variant]]`` tables (planner options, ``[disturbance]`` and ``[tracking]``
overrides) multiplying the runs. :func:`expand` (:mod:`.runs`) lists the runs with their stable
content ids; :func:`execute_run` (:mod:`.execute`) does one on a worker, the problem shipped by
content; :func:`completed` (:mod:`.engine`) drives them through any
:class:`concurrent.futures.Executor` (a local process pool, a ``dask.distributed`` client's
executor). Writing a campaign's directory (``results.csv``, ``runs/<id>/result.json``, resume)
is :func:`dynshape.output.campaign.run_campaign`; ``dynshape.campaign`` gathers both.
"""

from dynshape.studies.campaign.engine import InlineExecutor, completed, default_workers, local_pool
from dynshape.studies.campaign.execute import (COLUMNS, LABEL_COLUMNS, TIME_COLUMNS, clear_problem_cache,
                                               execute_run, executor_error)
from dynshape.studies.campaign.runs import BASE_VARIANT, ProblemContent, Run, expand, merge_tracking
from dynshape.studies.campaign.spec import PLANNERS, CampaignSpec, SpecError, Variant, load_spec, spec_from_dict
from dynshape.studies.campaign.summary import SUMMARY_COLUMNS, format_summary, summarize

__all__ = ["SpecError", "CampaignSpec", "Variant", "load_spec", "spec_from_dict", "PLANNERS",
           "ProblemContent", "Run", "expand", "merge_tracking", "BASE_VARIANT",
           "COLUMNS", "TIME_COLUMNS", "LABEL_COLUMNS", "execute_run", "executor_error", "clear_problem_cache",
           "InlineExecutor", "completed", "default_workers", "local_pool",
           "SUMMARY_COLUMNS", "summarize", "format_summary"]
