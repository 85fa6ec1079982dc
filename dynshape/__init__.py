"""dynshape: plan robot-arm tracking motions insusceptible to unknown torque disturbances.

Data flows one way, one subpackage per stage, each importing only from the stages before it:
``model`` (robot, CasADi mirror, IK) -> ``measure`` (sensitivity measures) -> ``task`` (path,
time law, problem files) -> ``trajectory`` -> ``planners`` -> ``evaluate`` (post-check,
simulation) -> ``studies`` (compare, sweeps, benchmarks) -> ``output`` (files, tables, figures)
-> ``cli``.
"""

from dynshape.version import __version__
from dynshape.errors import DynshapeError, InfeasibleError, ModelError, ProblemError
from dynshape.model.robot import Robot
from dynshape.measure.numeric import Sensitivity, sensitivity
from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.task import Disturbance, Path, Problem, TimeLaw, default_problem_path, load_problem
from dynshape.trajectory import Trajectory
from dynshape.planners import Knot, PlanResult, Status
from dynshape.evaluate import CheckReport, Prediction, plan, post_check, predict, simulate, simulate_at_rest, validate
from dynshape.model.control import Tracking
from dynshape.studies.comparison import compare


__all__ = [
    "__version__", "DynshapeError", "InfeasibleError", "ModelError", "ProblemError",
    "Robot", "Sensitivity", "sensitivity", "symbolic_measure",
    "Path", "TimeLaw", "Disturbance", "Problem", "default_problem_path", "load_problem",
    "Trajectory", "Knot", "PlanResult", "Status", "CheckReport", "plan", "post_check",
    "simulate", "simulate_at_rest", "predict", "Prediction", "Tracking", "compare", "validate",
]
