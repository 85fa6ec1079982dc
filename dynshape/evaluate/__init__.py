"""Evaluation of plans: the Pinocchio post-check, the randomized baseline, Monte Carlo simulation."""

from dynshape.evaluate.at_rest import AtRestResult, simulate_at_rest
from dynshape.evaluate.check import CheckReport, attach_check, post_check, trajectory_figures
from dynshape.evaluate.monte_carlo import SimulationResult, simulate
from dynshape.evaluate.planning import plan
from dynshape.evaluate.prediction import Prediction, predict
from dynshape.evaluate.tracking_error import TrackingErrors, tracking_errors
from dynshape.evaluate.validate import validate

__all__ = ["CheckReport", "post_check", "attach_check", "trajectory_figures", "plan", "simulate",
           "SimulationResult", "simulate_at_rest", "AtRestResult", "predict", "Prediction", "tracking_errors",
           "TrackingErrors", "validate"]
