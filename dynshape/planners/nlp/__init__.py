"""The NLP planner: CasADi direct transcription over joint knots, solved by Ipopt.

The program, in the order it is made:

* :mod:`.hermite` (quintic pieces between knots) and :mod:`.transcription` (symbols and grids);
* :mod:`.constraints` and :mod:`.costs`, the terms (one class each), picked by :mod:`.terms`;
  :mod:`.local` and :mod:`.derivatives`, the structured derivatives of per-point rows and
  separable costs;
* :mod:`.build` (the program's parts: functions, bounds, constraint rows) and
  :mod:`.program_cache` (the same parts compiled into and loaded from the disk cache);
* :mod:`.guess` (global initial guesses; :mod:`.aligned`, the aligned-posture search for the
  paper objective), :mod:`.program` (:class:`NLPPlanner`: solve and decode),
  :mod:`.dense_limits` (limits checked on the post-check's dense grid and tightened),
  :mod:`.diagnosis` (why a run failed, in one line), :mod:`.solution` (what a solve returns);
* :mod:`.planner`, the entry point (programs kept in memory per problem content).
"""

from dynshape.planners.nlp.hermite import knot_times
from dynshape.planners.nlp.planner import get_planner, plan_nlp
from dynshape.planners.nlp.program import DEFAULT_STARTS, DEFAULT_WEIGHTS, NLPPlanner

__all__ = ["DEFAULT_STARTS", "DEFAULT_WEIGHTS", "NLPPlanner", "get_planner", "knot_times", "plan_nlp"]
