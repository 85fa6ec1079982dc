"""Across- and along-path tracking errors, defined as a seam needs them.

* **across**: the tool's distance from the path extended by its end tangents
  (:meth:`~dynshape.task.path.Path.project_extended`); on a straight path, the component of the
  tracking error normal to the path. A tool that lags behind the start or overshoots the end is
  not counted as off the seam for it.
* **along**: the tangential component of the tracking error ``p - p_des(t)`` at the prescribed
  position ``p_des(t)`` (signed, + ahead).
* **distance**: the distance from the path as drawn (its end points included): it also counts
  overshooting a seam's end. Reported separately, never under the name "across".

For 3-D paths the across error is split into its part along the workpiece normal (``[path]
normal``, default world z: too high or too low over the seam) and its lateral part (beside the
seam, in the workpiece surface). The linearized prediction (:mod:`dynshape.evaluate.prediction`)
uses the same definitions to first order: the across variance is the tool covariance projected on
the plane normal to the path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynshape.task.problem import Problem

__all__ = ["TrackingErrors", "tracking_errors"]


@dataclass(frozen=True)
class TrackingErrors:
    """Errors of tool positions ``p`` (..., T, m) at times ``t`` (T,), each (..., T), m.

    ``across_normal`` and ``across_lateral`` (3-D paths only, else None) are the signed parts of
    the across error along the workpiece normal and beside the seam.
    """

    across: np.ndarray
    along: np.ndarray
    distance: np.ndarray
    across_normal: np.ndarray | None = None
    across_lateral: np.ndarray | None = None


def tracking_errors(problem: Problem, t: np.ndarray, p: np.ndarray) -> TrackingErrors:
    """Across, along and distance errors of positions ``p`` (..., T, m) at times ``t`` (T,)."""
    p = np.asarray(p, dtype=float)
    t = np.asarray(t, dtype=float).reshape(-1)
    path, law = problem.path, problem.time_law
    flat = p.reshape(-1, p.shape[-1])
    s, offset = path.project_extended(flat)
    across = np.sqrt(np.einsum("ij,ij->i", offset, offset))
    if path.kind == "line":
        # Beyond an end of a segment the closest point is that end: add the overshoot.
        distance = np.hypot(across, np.maximum(-s, 0.0) + np.maximum(s - path.length, 0.0))
    else:
        _, distance = path.project(flat)
    shape = p.shape[:-1]
    along = np.einsum("...tm,tm->...t", p - law.position(t), path.tangent(law.s(t)))
    parts = {}
    if path.m == 3:
        # On a straight line the axes are one pair for all points: evaluated once, broadcast.
        straight = path.kind == "line" and not path.pieces
        normal, lateral = path.across_axes(np.clip(s[:1] if straight else s, 0.0, path.length))
        normal, lateral = np.broadcast_to(normal, offset.shape), np.broadcast_to(lateral, offset.shape)
        parts = {"across_normal": np.einsum("ij,ij->i", offset, normal).reshape(shape),
                 "across_lateral": np.einsum("ij,ij->i", offset, lateral).reshape(shape)}
    return TrackingErrors(across=across.reshape(shape), along=along, distance=distance.reshape(shape), **parts)
