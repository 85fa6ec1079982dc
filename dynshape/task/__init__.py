"""The task: tool path, time law along it, disturbance, planner options, problem files."""

from dynshape.task.loader import default_problem_path, load_problem, problem_from_dict
from dynshape.task.options import PLANNER_NAMES, PLANNER_OPTIONS
from dynshape.task.path import Path
from dynshape.task.problem import Disturbance, Problem
from dynshape.task.timelaw import TimeLaw

__all__ = ["Path", "TimeLaw", "Disturbance", "Problem", "load_problem", "problem_from_dict",
           "default_problem_path", "PLANNER_NAMES", "PLANNER_OPTIONS"]
