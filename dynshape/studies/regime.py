"""Where dynamics shaping helps: the across-path RMS ratio of a plan to a reference plan.

:func:`regime_study` takes plans made once (say the NLP's and the quintic comparison trajectory)
and asks how much smaller the shaped plan's across-path error is than the reference's

* **open loop, against the noise intensity** (the problem's variance scaled by ``noise_scales``):
  the linearized prediction's ratio does not depend on the intensity (the covariance scales with
  it), so the Monte Carlo says where the linear regime ends and the ratio with it;
* **closed loop, against the controller bandwidth**, for two gain structures of joint PD:
  ``"inertia"`` (``kp_j = Mbar_j w^2``, ``kd_j = 2 zeta w Mbar_j``) and ``"equal"`` (the same
  gains on every joint, ``kp = Mbar_mean w^2``, ``kd = 2 zeta w Mbar_mean``: the same average
  stiffness), from the prediction, with Monte Carlo spot checks.

The plans are not re-planned per setting: the study shows how the same motions fare as the noise
or the controller changes. Every Monte Carlo run meets the same draws (the same seed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.evaluate import predict, simulate
from dynshape.model.control import Tracking, max_inertia_diagonal
from dynshape.planners import PlanResult
from dynshape.tables import format_table, mm
from dynshape.task.problem import Disturbance, Problem

__all__ = ["RegimeStudy", "regime_study", "equal_gains"]

GAIN_MODES = ("inertia", "equal")


def equal_gains(problem: Problem, bandwidth: float, damping: float = 1.0) -> Tracking:
    """Joint PD with the same gains on every joint: ``kp = Mbar_mean w^2``, ``kd = 2 zeta w Mbar_mean``."""
    c = float(np.mean(max_inertia_diagonal(problem.robot)))
    n = problem.robot.n
    return Tracking("pd", gains="explicit", kp=(c * bandwidth ** 2,) * n, kd=(2.0 * damping * bandwidth * c,) * n)


def _tracking(problem: Problem, mode: str, bandwidth: float, damping: float) -> Tracking:
    if mode == "inertia":
        return Tracking("pd", bandwidth=bandwidth, damping=damping, gains="inertia")
    return equal_gains(problem, bandwidth, damping)


@dataclass
class RegimeStudy:
    """Records of :func:`regime_study`, one per setting and plan.

    Each record: ``axis`` (``"noise"`` or ``"bandwidth"``), ``gains`` (``"open loop"``,
    ``"inertia"``, ``"equal"``), ``value`` (noise scale, or bandwidth rad/s), ``plan``,
    ``predicted_across_m``, ``predicted_ratio`` (plan / reference), ``mc_across_m`` and
    ``mc_ratio`` (NaN where no Monte Carlo ran), ``linear`` (the prediction's own verdict).
    """

    problem: Problem
    reference: str
    records: list[dict] = field(default_factory=list)
    trials: int = 0
    seed: int = 0

    def rows(self, axis: str, gains: str, plan: str) -> list[dict]:
        return [r for r in self.records if r["axis"] == axis and r["gains"] == gains and r["plan"] == plan]

    def table(self) -> str:
        rows = [{**r, "pred_mm": mm(r["predicted_across_m"]), "mc_mm": mm(r["mc_across_m"])}
                for r in self.records if r["plan"] != self.reference]
        return format_table(rows, [("axis", "axis", "{}"), ("gains", "gains", "{}"), ("value", "value", "{:.3g}"),
                                   ("plan", "plan", "{}"), ("pred_mm", "pred across mm", "{:.4g}"),
                                   ("predicted_ratio", "pred ratio", "{:.3f}"), ("mc_mm", "MC across mm", "{:.4g}"),
                                   ("mc_ratio", "MC ratio", "{:.3f}"), ("linear", "linear", "{}")])

    def to_dict(self) -> dict:
        return {"problem": self.problem.name, "reference": self.reference, "trials": self.trials,
                "seed": self.seed, "records": self.records}


def regime_study(problem: Problem, plans: Mapping[str, PlanResult], reference: str = "quintic",
                 noise_scales: Sequence[float] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0),
                 bandwidths: Sequence[float] = (2.5, 5.0, 10.0, 20.0, 40.0), damping: float = 1.0,
                 gains: Sequence[str] = GAIN_MODES, trials: int = 50, seed: int = 0,
                 mc_noise: Sequence[float] | None = None, mc_bandwidths: Sequence[float] | None = None) -> RegimeStudy:
    """Across-path RMS of ``plans`` relative to ``plans[reference]`` against noise and bandwidth.

    Parameters
    ----------
    problem : Problem
        Robot, path, timing and the base disturbance (variance, period).
    plans : mapping label -> PlanResult
        Plans with trajectories; ``reference`` is one of them.
    noise_scales : sequence of float
        Factors on the problem's variance, open loop.
    bandwidths : sequence of float
        PD bandwidths, rad/s.
    gains : sequence of {"inertia", "equal"}
    trials : int
        Monte Carlo trials per spot check.
    mc_noise, mc_bandwidths : sequence of float, optional
        Settings spot-checked by Monte Carlo (default: all noise scales; bandwidths 5 and 20).
    """
    if reference not in plans:
        raise DynshapeError(f"regime_study: the reference plan {reference!r} is not among the plans "
                            f"({', '.join(plans)})")
    for label, res in plans.items():
        if res.trajectory is None:
            raise DynshapeError(f"regime_study: plan {label!r} has no trajectory ({res.message})")
    for g in gains:
        if g not in GAIN_MODES:
            raise DynshapeError(f"regime_study: gains must be among {', '.join(GAIN_MODES)}, got {g!r}")
    mc_noise = list(noise_scales) if mc_noise is None else list(mc_noise)
    mc_bandwidths = [b for b in (5.0, 20.0) if b in bandwidths] if mc_bandwidths is None else list(mc_bandwidths)
    study = RegimeStudy(problem, reference, trials=int(trials), seed=int(seed))
    base = problem.disturbance

    def settings():
        for scale in noise_scales:
            dist = Disturbance(variance=base.variance * float(scale), period=base.period, trials=base.trials)
            yield ("noise", "open loop", float(scale), problem.with_changes(disturbance=dist, tracking=Tracking()),
                   float(scale) in mc_noise)
        for mode in gains:
            for w in bandwidths:
                yield ("bandwidth", mode, float(w), problem.with_changes(tracking=_tracking(problem, mode, w, damping)),
                       float(w) in mc_bandwidths)

    for axis, mode, value, prob, run_mc in settings():
        rows = {}
        for label, res in plans.items():
            pred = predict(prob, res.trajectory)
            mc = simulate(prob, res.trajectory, trials=trials, seed=seed).across_rms_m if run_mc else float("nan")
            rows[label] = {"axis": axis, "gains": mode, "value": value, "plan": label,
                           "predicted_across_m": pred.across_rms_m, "mc_across_m": mc, "linear": pred.linear}
        ref = rows[reference]
        for row in rows.values():
            row["predicted_ratio"] = row["predicted_across_m"] / ref["predicted_across_m"]
            row["mc_ratio"] = row["mc_across_m"] / ref["mc_across_m"]
            study.records.append(row)
    return study
