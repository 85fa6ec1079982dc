"""The NLP planner: CasADi direct transcription over joint knots, solved by Ipopt.

:mod:`.hermite` (quintic pieces between knots), :mod:`.transcription` (symbols and grids),
:mod:`.terms` (one class per constraint and cost), :mod:`.guess` (global initial guesses),
:mod:`.program` (the program: build, solve, decode), :mod:`.diagnosis` (why a run failed, in one
line), :mod:`.planner` (entry point).
"""

from dynshape.planners.nlp.hermite import knot_times
from dynshape.planners.nlp.planner import get_planner, plan_nlp
from dynshape.planners.nlp.program import DEFAULT_STARTS, DEFAULT_WEIGHTS, NLPPlanner

__all__ = ["DEFAULT_STARTS", "DEFAULT_WEIGHTS", "NLPPlanner", "get_planner", "knot_times", "plan_nlp"]
