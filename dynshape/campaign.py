"""Campaigns on any executor: ``dynshape.campaign.expand(spec)``, ``dynshape.campaign.run_campaign(spec, out)``.

The public API of the feature, gathered from two stages: the spec, the runs and their execution
(:mod:`dynshape.studies.campaign`) and the output directory with resume, summary and figure
(:mod:`dynshape.output.campaign`). Example::

    import dynshape.campaign as campaign

    runs = campaign.expand("problems/campaigns/example.toml")       # ids, problems, planners, seeds
    result = campaign.run_campaign("problems/campaigns/example.toml", "results/example", workers=2)

    from distributed import Client                                  # on a Dask cluster
    with Client("tcp://scheduler:8786") as client:
        campaign.run_campaign(spec, out, executor=client.get_executor(pure=False))
"""

from dynshape.output.campaign import CampaignResult, read_results_csv, run_campaign, write_reports
from dynshape.studies.campaign import (COLUMNS, SUMMARY_COLUMNS, TIME_COLUMNS, CampaignSpec, ProblemContent, Run,
                                       SpecError, Variant, execute_run, expand, format_summary, load_spec,
                                       spec_from_dict, summarize)

__all__ = ["CampaignSpec", "Variant", "SpecError", "load_spec", "spec_from_dict", "expand", "Run", "ProblemContent",
           "execute_run", "run_campaign", "CampaignResult", "read_results_csv", "write_reports", "summarize",
           "format_summary", "COLUMNS", "TIME_COLUMNS", "SUMMARY_COLUMNS"]
