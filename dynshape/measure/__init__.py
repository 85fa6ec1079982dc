"""Sensitivity measures of a posture: numeric, Gramians, closed-form symbolic counterparts."""

from dynshape.measure.gramian import output_gramian, predicted_covariance, principal_axes
from dynshape.measure.numeric import (PostureMeasure, Sensitivity, deviation_angle, gravity_acts,
                                          normal_basis, sensitivity)
from dynshape.measure.casadi_measure import SymbolicMeasure, symbolic_measure
from dynshape.measure.selfmotion import SelfMotion, self_motion

__all__ = ["Sensitivity", "sensitivity", "PostureMeasure", "deviation_angle", "normal_basis", "gravity_acts",
           "output_gramian", "predicted_covariance", "principal_axes", "SymbolicMeasure", "symbolic_measure",
           "SelfMotion", "self_motion"]
