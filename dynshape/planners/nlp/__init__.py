"""The NLP planner (CasADi direct transcription over joint knots, solved by Ipopt)."""

from dynshape.planners.nlp.planner import DEFAULT_WEIGHTS, NLPPlanner, get_planner, knot_times, plan_nlp

__all__ = ["DEFAULT_WEIGHTS", "NLPPlanner", "get_planner", "knot_times", "plan_nlp"]
