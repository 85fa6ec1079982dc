"""The NLP program in the disk cache: its key, its compiled entry, loading and compiling it.

A program is defined by the problem's content, its structural options and the knot count
(:func:`program_key`, with :func:`dynshape.cache.code_version` of the code it is built from).
Building it in a process (the expression graph, then Ipopt's derivative functions) takes a while,
longer with ``graph="sx"`` than with ``"mx"``; compiled to C and stored in
``cache_dir("nlp")/KEY`` it loads in milliseconds and evaluates several times faster.

An entry holds what the planner needs besides the expression graph:

* ``program.so``: Ipopt's oracle functions (``nlp``, ``nlp_f``, ``nlp_g``, ``nlp_grad``,
  ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_hess_l``), the constraint function, the cost and the cost
  terms, generated from the ``"mx"`` graph (its per-knot functions stay loops: compact C), and
  the inverse dynamics mapped over the dense grid of the limit refinement (:mod:`.dense_limits`);
* ``arrays.npz``: the variable and row bounds, the knot and joint of every row;
* ``manifest.json``: sizes, the constraint blocks' labels, terms and grids (for
  :func:`~.diagnosis.diagnose`), the cost terms' and scales' names, the digests of the
  two files. Written last: an entry without it is incomplete.

:func:`load_program` returns the entry as the same :class:`~.build.ProgramParts` a build returns.

The transcription's numeric data and the terms are recomputed from the problem (milliseconds,
deterministic). The entry is assembled in a staging directory and published by renaming it
(:func:`dynshape.cache.publish_dir`); a loader checks sizes and digests, and removes an entry
that fails (the program is then built). A program loaded from the cache and one built with
``graph="mx"`` evaluate the same graph: their plans agree to rounding.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from dynshape.cache import (Claim, cache_dir, code_version, compile_library, compile_policy, compiler, compiler_slot,
                            content_key, file_digest, prune, publish_dir, read_json, remove_entry, run_detached,
                            seen_before, staging_dir, trusted, write_atomic)
from dynshape.model.robot import Robot
from dynshape.planners.nlp.build import COST_NAME, G_NAME, TAU_NAME, TERMS_NAME, ProgramParts
from dynshape.planners.nlp.constraints import Block, ConstraintRows, ConstraintTerm
from dynshape.planners.nlp.dense_limits import dense_grid
from dynshape.planners.nlp.transcription import Transcription, large_arm
from dynshape.task.problem import Problem

__all__ = ["program_key", "program_entry", "load_program", "compile_program", "schedule_compile", "FORMAT",
           "ORACLE"]

FORMAT = 1  # layout of an entry; bump when it changes
ORACLE = ("nlp", "nlp_f", "nlp_g", "nlp_grad", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
_KEEP_PROGRAMS = 32  # compiled programs kept (least recently used go first)
# The code a program depends on: the stages up to the planners (tests/test_architecture.py keeps
# the imports that way).
_CODE = ("__init__.py", "cache", "errors.py", "tables.py", "trajectory.py", "model", "measure", "task", "planners")


def program_key(problem: Problem, objective: str, alignment: str, midpoints: bool, torque_margin: float,
                knots: int, derivatives: str = "structured", substeps: int = 1) -> str:
    """The content key of a program: what its functions, bounds and rows depend on.

    The problem's content (:attr:`Problem.fingerprint`), the structural options that change the
    terms, the knot count, how the cost is differentiated (``derivatives``: an ``"auto"`` program
    is another graph, its covariance solved with ``"lapacklu"``), the robust objective's
    propagation steps per segment (``substeps``; 1 leaves the key as it was without them), and
    :func:`dynshape.cache.code_version`. Ipopt's settings
    (``max_iter``, ``tol``, ``verbose``) and the expression graph are not part of it.
    """
    extra = () if int(substeps) == 1 else (int(substeps),)
    return content_key("nlp-program", FORMAT, problem.fingerprint, objective, alignment, bool(midpoints),
                       float(torque_margin), int(knots), str(derivatives), *extra, code_version(*_CODE))


def program_entry(key: str) -> Path:
    """The directory of the program with content key ``key`` in the disk cache (it may not exist)."""
    return cache_dir("nlp") / key


def load_program(tr: Transcription, constraints: list[ConstraintTerm], key: str,
                 solver_options: dict) -> ProgramParts | None:
    """The parts of the program ``key`` on ``tr`` with these constraint terms, from its compiled entry.

    ``solver_options``: ``nlpsol``'s options (Ipopt's settings). Creates on ``tr`` the scale
    parameters the program has. Returns None when there is no entry; an entry that does not
    load is removed.
    """
    entry = program_entry(key)
    if not trusted(entry.parent):
        return None
    manifest = read_json(entry / "manifest.json")
    if manifest is None:
        if entry.exists():  # a directory without a readable manifest: not ours to trust
            remove_entry(entry)
        return None
    try:
        parts = _restore(tr, constraints, key, entry, manifest, solver_options)
    except Exception:  # noqa: BLE001 - anything wrong with an entry means: rebuild it
        remove_entry(entry)
        return None
    try:
        os.utime(entry)  # its last use, for pruning
    except OSError:
        pass
    return parts


def _restore(tr: Transcription, constraints: list[ConstraintTerm], key: str, entry: Path, manifest: dict,
             solver_options: dict) -> ProgramParts:
    if (manifest.get("format") != FORMAT or manifest.get("key") != key
            or manifest.get("n_x") != tr.layout.size):
        raise ValueError("entry of another program")
    library, arrays_path = entry / manifest["library"], entry / manifest["arrays"]
    if file_digest(library) != manifest["sha256"] or file_digest(arrays_path) != manifest["arrays_sha256"]:
        raise ValueError("corrupt entry")
    with np.load(arrays_path, allow_pickle=False) as arrays:
        data = {k: arrays[k] for k in arrays.files}
    for name in manifest["scales"]:
        tr.scale(name)
    if tr.parameters().numel() != manifest["n_p"]:
        raise ValueError("parameters differ")
    blocks, offset = [], 0
    for meta in manifest["blocks"]:
        rows = slice(offset, offset + int(meta["size"]))
        blocks.append(Block(label=meta["label"], expr=None, lb=data["lbg"][rows], ub=data["ubg"][rows],
                            knot=data["knot"][rows], joint=data["joint"][rows],
                            term=constraints[int(meta["term"])], interior=bool(meta["interior"]),
                            frac=float(meta["frac"])))
        offset = rows.stop
    if offset != manifest["n_g"] or data["lbx"].shape != (tr.layout.size,):
        raise ValueError("sizes differ")
    g_fn, cost_fn, term_fn = (ca.external(name, str(library)) for name in (G_NAME, COST_NAME, TERMS_NAME))
    if g_fn.size1_out(0) != offset or term_fn.n_out() != len(manifest["terms"]):
        raise ValueError("functions differ")
    solver = ca.nlpsol("dynshape_nlp", "ipopt", str(library), solver_options)
    return ProgramParts(rows=ConstraintRows(blocks, tr.t), lbx=data["lbx"], ubx=data["ubx"], solver=solver,
                        g=g_fn, cost=cost_fn, terms=term_fn, term_names=list(manifest["terms"]),
                        library=library, dense_tau=ca.external(TAU_NAME, str(library)))


def compile_program(parts: ProgramParts, tr: Transcription, constraints: list[ConstraintTerm], key: str,
                    nice: bool = False) -> Path:
    """Generate C for a program built in this process on an ``"mx"`` graph (``parts`` on ``tr``,
    with these constraint terms), compile it, publish it as the entry of ``key``.

    Takes from a few seconds to a minute (the C compiler). Returns the entry's directory.

    Raises
    ------
    RuntimeError
        No C compiler, or it failed, or the program is of a large arm (never compiled whole:
        :func:`.transcription.large_arm`), or ``parts`` were not built on an ``"mx"`` graph.
    """
    if large_arm(tr.robot):
        raise RuntimeError(f"{tr.problem.name}: a program with kernels is not compiled whole; its per-point "
                           "functions are compiled one by one (DYNSHAPE_COMPILE=sync compiles them at once)")
    if parts.nlp is None or tr.graph != "mx":
        raise RuntimeError(f"{tr.problem.name}: only a program built on an 'mx' graph is compiled")
    staging = staging_dir("nlp")
    try:
        cg = ca.CodeGenerator("program.c", {"with_header": False})
        for name in ORACLE:
            cg.add(parts.solver.oracle() if name == "nlp" else parts.solver.get_function(name))
        for fn in (parts.g, parts.cost, parts.terms, _dense_tau(tr.robot, dense_grid(tr.t).size)):
            cg.add(fn)
        cg.generate(str(staging) + os.sep)
        compile_library(staging / "program.c", staging / "program.so", nice=nice)
        (staging / "program.c").unlink()
        rows = parts.rows
        index = {id(term): i for i, term in enumerate(constraints)}
        np.savez(staging / "arrays.npz", lbx=parts.lbx, ubx=parts.ubx, lbg=rows.lbg, ubg=rows.ubg,
                 knot=_concat(rows.blocks, "knot"), joint=_concat(rows.blocks, "joint"))
        manifest = {
            "format": FORMAT, "key": key, "problem": tr.problem.name,
            "n_x": int(tr.layout.size), "n_g": int(rows.size),
            "n_p": int(tr.parameters().numel()),
            "scales": list(tr.scales), "terms": list(parts.term_names),
            "blocks": [{"label": b.label, "term": index[id(b.term)], "interior": bool(b.interior),
                        "frac": float(b.frac), "size": int(b.size)} for b in rows.blocks],
            "library": "program.so", "sha256": file_digest(staging / "program.so"),
            "arrays": "arrays.npz", "arrays_sha256": file_digest(staging / "arrays.npz"),
        }
        write_atomic(staging / "manifest.json", json.dumps(manifest, indent=1))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    entry = program_entry(key)
    publish_dir(staging, entry)
    prune("nlp", keep=_KEEP_PROGRAMS)
    return entry


def _dense_tau(robot: Robot, size: int) -> ca.Function:
    """The inverse dynamics over a grid of ``size`` times: ``(q, qd, qdd) -> tau``, each (n, size)."""
    args = [ca.MX.sym(name, robot.n, size) for name in ("q", "qd", "qdd")]
    return ca.Function(TAU_NAME, args, [robot.mapped("inverse_dynamics", size)(*args)])


def _concat(blocks: list[Block], attr: str) -> np.ndarray:
    """The per-row integer attribute ``attr`` of all blocks, in row order."""
    return np.concatenate([getattr(b, attr) for b in blocks]).astype(np.int64) if blocks else np.zeros(0, np.int64)


def schedule_compile(key: str, robot: Robot, compile: Callable[[bool], Path]) -> str:
    """Compile the just-built program ``key`` of ``robot`` into the cache as
    :func:`dynshape.cache.compile_policy` says; ``compile(nice)`` compiles it (:meth:`.NLPPlanner.compile`).

    Returns what was done: ``"compiled"`` (at once), ``"background"`` (a detached child process
    compiles it), ``"kernels"`` (a program of a large arm, :func:`.transcription.large_arm`, is
    never compiled whole: its per-point functions were compiled one by one as it was built, or
    queued, as the policy says), or ``""`` (nothing: policy, no compiler, first sighting under
    ``auto``, or no child process possible).
    """
    policy = compile_policy()
    if policy == "never" or compiler() is None or not trusted(program_entry(key).parent):
        return ""
    if large_arm(robot):
        return "kernels"
    if policy == "auto" and not seen_before("nlp", key):
        return ""
    if policy == "sync":
        try:
            compile(False)
        except RuntimeError:
            return ""  # a failed compile only costs speed: the built program is used
        return "compiled"
    return "background" if run_detached(lambda: _compile_once(key, compile)) else ""


def _compile_once(key: str, compile: Callable[[bool], Path]) -> None:
    """In the detached child: one compile per program, and one at a time on the machine."""
    claims = cache_dir("nlp-claims")
    mine, slot = Claim(claims / f"{key}.lock"), compiler_slot()
    if not mine.acquire():
        return
    try:
        if slot.acquire():
            try:
                if not (program_entry(key) / "manifest.json").exists():
                    compile(True)
            finally:
                slot.release()
    finally:
        mine.release()
