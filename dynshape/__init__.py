"""dynshape: plan robot-arm tracking motions insusceptible to unknown torque disturbances.

Data flows one way: robot model -> sensitivity measure -> problem -> planner -> trajectory ->
simulation / evaluation -> plots and reports.
"""

__version__ = "0.1.0"

from .errors import DynshapeError, InfeasibleError, ModelError, ProblemError
from .robot import Robot
from .measure import Sensitivity, sensitivity, symbolic_measure
from .path import Path, TimeLaw
from .problem import Disturbance, Problem, default_problem_path, load_problem
from .trajectory import Trajectory
from .planners import Knot, PlanResult
from .check import CheckReport, plan, post_check
from .simulation import simulate, simulate_at_rest
from .comparison import compare


__all__ = [
    "DynshapeError", "InfeasibleError", "ModelError", "ProblemError",
    "Robot", "Sensitivity", "sensitivity", "symbolic_measure",
    "Path", "TimeLaw", "Disturbance", "Problem", "default_problem_path", "load_problem",
    "Trajectory", "Knot", "PlanResult", "CheckReport", "plan", "post_check",
    "simulate", "simulate_at_rest", "compare",
]
