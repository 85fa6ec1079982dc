"""Disturbance samples: held zero-mean white-noise joint torques, seeded per trial.

Trial ``i`` draws its samples from its own stream, ``SeedSequence(seed).spawn(trials)[i]``, so a
trial's noise does not depend on how many trials run, and two trajectories with the same number
of joints and duration meet the same disturbance draws for the same seed.
"""

from __future__ import annotations

import math

import numpy as np

from dynshape.errors import DynshapeError

__all__ = ["noise_samples", "time_grid", "check_trials", "check_substeps", "check_positive", "variance_vector",
           "seed_sequence"]


def check_trials(trials) -> int:
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or trials < 1:
        raise DynshapeError(f"trials must be an integer >= 1, got {trials!r}")
    return int(trials)


def check_substeps(substeps) -> int:
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise DynshapeError(f"substeps must be an integer >= 1, got {substeps!r}")
    return int(substeps)


def check_positive(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise DynshapeError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise DynshapeError(f"{name} must be a positive number, got {value!r}")
    return value


def variance_vector(variance, n: int) -> np.ndarray:
    """Per-joint variance (n,) from a scalar or a length-n sequence, N^2 m^2."""
    v = np.asarray(variance, dtype=float)
    if v.ndim == 0:
        v = np.full(n, float(v))
    if v.shape != (n,):
        raise DynshapeError(f"variance must be a number or {n} per-joint values, got shape {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise DynshapeError(f"variance must be finite and >= 0, got {v.tolist()}")
    return v


def seed_sequence(seed) -> np.random.SeedSequence:
    """The root ``SeedSequence`` of a seed: an int >= 0, a SeedSequence (copied) or a Generator
    (one integer drawn from it; call once per run and pass the result on)."""
    if isinstance(seed, np.random.SeedSequence):
        # A fresh copy: spawn() advances the caller's sequence, which would change the draws.
        return np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key, pool_size=seed.pool_size)
    if isinstance(seed, np.random.Generator):
        # Draw the root entropy from the caller's generator: reproducible for a seeded generator.
        return np.random.SeedSequence(int(seed.integers(2 ** 63)))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise DynshapeError(f"seed must be a non-negative integer or a numpy Generator, got {seed!r}")
    return np.random.SeedSequence(int(seed))


def noise_samples(variance, steps: int, trials: int, seed=0) -> np.ndarray:
    """Held white-noise torque samples, N m, shape (trials, steps, n).

    Sample ``[i, k, j]`` acts on joint ``j`` during noise period ``k`` of trial ``i``: zero-mean
    Gaussian with variance ``variance[j]`` (N^2 m^2). Trial ``i`` uses the stream
    ``SeedSequence(seed).spawn(trials)[i]``, so its samples do not depend on ``trials``.
    """
    variance = np.asarray(variance, dtype=float).reshape(-1)
    std = np.sqrt(variance)
    children = seed_sequence(seed).spawn(check_trials(trials))
    out = np.empty((len(children), int(steps), variance.size))
    for i, child in enumerate(children):
        out[i] = np.random.default_rng(child).standard_normal((int(steps), variance.size))
    out *= std  # in place: the batch can be hundreds of megabytes
    return out


def time_grid(duration: float, period: float) -> np.ndarray:
    """Noise-period boundaries from 0 to ``duration``, s (K + 1,); the last period may be short."""
    duration = check_positive("duration", duration)
    period = check_positive("period", period)
    # The tolerance keeps 1.2 / 0.001 = 1199.9999... at 1200 periods instead of 1201.
    steps = max(1, math.ceil(duration / period - 1e-9))
    t = np.minimum(np.arange(steps + 1) * period, duration)
    t[-1] = duration
    return t


