"""The aligned-chain search's outcome in the disk cache (``cache_dir("aligned")``).

The search (:func:`~dynshape.planners.nlp.aligned.aligned_chain` at its defaults) is a pure
function of the problem's content and the code: its outcome is stored by content key (the
problem's fingerprint and :func:`dynshape.cache.code_version` of the code up to the planners) as
JSON, arrays with their dtype and shape, floats written to the last bit (``repr``), so that a
later process reads exactly what the search returned instead of repeating it (tens of
milliseconds, most of a warm plan's time). Anything unreadable is a miss (the search runs).
"""

from __future__ import annotations

import json

import numpy as np

from dynshape.cache import cache_dir, code_version, content_key, read_json, write_atomic
from dynshape.planners.nlp.aligned.chain import AlignedChain
from dynshape.planners.nlp.aligned.common import AlignedSet
from dynshape.task.problem import Problem

__all__ = ["chain_key", "decode_outcome", "encode_outcome", "load_outcome", "store_outcome"]

FORMAT = 1
# The code the search depends on (the same parts as the NLP program's key: one code_version).
_CODE = ("__init__.py", "cache", "errors.py", "tables.py", "trajectory.py", "model", "measure", "task", "planners")
_SET = ("point", "tangent", "q", "condition_number", "deviation_deg", "exact", "stats")
_CHAIN = ("q", "condition_number", "deviation_deg", "sum_log_condition", "motion_cost", "chains", "postures",
          "fallback_points", "timing", "method", "free")


def chain_key(problem: Problem) -> str:
    """The cache key of the default search on ``problem``."""
    return content_key("aligned-chain", FORMAT, problem.fingerprint, code_version(*_CODE))


def _enc(value):
    if isinstance(value, np.ndarray):
        return {"__nd__": value.ravel().tolist(), "dtype": value.dtype.str, "shape": list(value.shape)}
    if isinstance(value, tuple):
        return {"__tuple__": [_enc(v) for v in value]}
    if isinstance(value, dict):
        return {"__dict__": [[k, _enc(v)] for k, v in value.items()]}
    if isinstance(value, list):
        return [_enc(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _dec(value):
    if isinstance(value, dict):
        if "__nd__" in value:
            return np.array(value["__nd__"], dtype=np.dtype(value["dtype"])).reshape(value["shape"])
        if "__tuple__" in value:
            return tuple(_dec(v) for v in value["__tuple__"])
        return {k: _dec(v) for k, v in value["__dict__"]}
    if isinstance(value, list):
        return [_dec(v) for v in value]
    return value


def encode_outcome(problem: Problem, outcome) -> dict:
    """A :class:`~dynshape.planners.nlp.aligned.ChainOutcome` as JSON-ready data (exact)."""
    chain = outcome.chain
    return {"format": FORMAT, "key": chain_key(problem), "method": outcome.method, "reason": outcome.reason,
            "time_s": float(outcome.time_s),
            "sets": [{k: _enc(getattr(s, k)) for k in _SET} for s in outcome.sets],
            "chain": None if chain is None else {k: _enc(getattr(chain, k)) for k in _CHAIN},
            "chain_shares_sets": chain is not None and chain.sets is outcome.sets}


def decode_outcome(problem: Problem, data, outcome_type):
    """:func:`encode_outcome`'s data back as an ``outcome_type``, or None when it is not that."""
    if not (isinstance(data, dict) and data.get("format") == FORMAT and data.get("key") == chain_key(problem)):
        return None
    try:
        sets = [AlignedSet(**{k: _dec(v) for k, v in s.items()}) for s in data["sets"]]
        chain = None
        if data["chain"] is not None:
            fields = {k: _dec(v) for k, v in data["chain"].items()}
            chain = AlignedChain(**fields, sets=sets if data["chain_shares_sets"] else list(sets))
        return outcome_type(chain, sets, data["method"], data["reason"], float(data["time_s"]))
    except (KeyError, TypeError, ValueError):
        return None


def store_outcome(problem: Problem, outcome) -> None:
    """Store a :class:`~dynshape.planners.nlp.aligned.ChainOutcome` (a failure to write only
    costs a later search)."""
    try:
        write_atomic(cache_dir("aligned") / f"{chain_key(problem)}.json",
                     json.dumps(encode_outcome(problem, outcome)))
    except (OSError, TypeError, ValueError):
        pass


def load_outcome(problem: Problem, outcome_type):
    """The stored outcome of ``problem``'s search as an ``outcome_type``, or None."""
    return decode_outcome(problem, read_json(cache_dir("aligned") / f"{chain_key(problem)}.json"), outcome_type)
