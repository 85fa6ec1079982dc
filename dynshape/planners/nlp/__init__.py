"""The NLP planner: CasADi direct transcription over joint knots, solved by Ipopt.

:mod:`.hermite` (quintic pieces between knots), :mod:`.transcription` (symbols and grids),
:mod:`.terms` (one class per constraint and cost), :mod:`.guess` (global initial guesses),
:mod:`.planner` (the program: build, solve, decode, diagnose).
"""

from dynshape.planners.nlp.planner import (DEFAULT_STARTS, DEFAULT_WEIGHTS, NLPPlanner, get_planner, knot_times,
                                           plan_nlp)

__all__ = ["DEFAULT_STARTS", "DEFAULT_WEIGHTS", "NLPPlanner", "get_planner", "knot_times", "plan_nlp"]
