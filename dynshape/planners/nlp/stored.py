"""The NLP program in the disk cache: its key, its compiled entry, loading and compiling it.

A program is defined by the problem's content, its structural options and the knot count
(:func:`program_key`, with :func:`dynshape.cache.code_version` of the code it is built from).
Building it in a process (the expression graph, then Ipopt's derivative functions) takes 0.1-0.3 s
with ``graph="mx"`` and about 1 s with ``"sx"``; compiled to C and stored in
``cache_dir("nlp")/KEY`` it loads in milliseconds and evaluates several times faster.

An entry holds what the planner needs besides the expression graph:

* ``program.so``: Ipopt's oracle functions (``nlp``, ``nlp_f``, ``nlp_g``, ``nlp_grad``,
  ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_hess_l``), the constraint function, the cost and the cost
  terms, generated from the ``"mx"`` graph (its per-knot functions stay loops: compact C), and
  the inverse dynamics mapped over the dense grid of the limit refinement (:mod:`.refine`);
* ``arrays.npz``: the variable and row bounds, the knot and joint of every row;
* ``manifest.json``: sizes, the constraint blocks' labels, terms and grids (for
  :func:`~.diagnosis.diagnose`), the cost terms' and scales' names, the digests of the
  two files. Written last: an entry without it is incomplete.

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
from pathlib import Path

import casadi as ca
import numpy as np

from dynshape.cache import (Claim, cache_dir, code_version, compile_library, compile_policy, compiler, compiler_slot,
                            content_key, file_digest, prune, publish_dir, read_json, remove_entry, run_detached,
                            seen_before, staging_dir, trusted, write_atomic)
from dynshape.planners.nlp import terms as T
from dynshape.planners.nlp.transcription import large_arm
from dynshape.task.problem import Problem

__all__ = ["program_key", "load_program", "compile_program", "schedule_compile", "FORMAT", "ORACLE",
           "G_NAME", "COST_NAME", "TERMS_NAME", "TAU_NAME"]

FORMAT = 1  # layout of an entry; bump when it changes
ORACLE = ("nlp", "nlp_f", "nlp_g", "nlp_grad", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
G_NAME, COST_NAME, TERMS_NAME, TAU_NAME = "dynshape_g", "dynshape_cost", "dynshape_terms", "dynshape_dense_tau"
_KEEP_PROGRAMS = 32  # compiled programs kept (least recently used go first)
# The code a program depends on: the stages up to the planners (tests/test_architecture.py keeps
# the imports that way).
_CODE = ("__init__.py", "cache", "errors.py", "tables.py", "trajectory.py", "model", "measure", "task", "planners")


def program_key(problem: Problem, objective: str, alignment: str, midpoints: bool, torque_margin: float,
                knots: int, derivatives: str = "structured") -> str:
    """The content key of a program: what its functions, bounds and rows depend on.

    The problem's content (:attr:`Problem.fingerprint`), the structural options that change the
    terms, the knot count, how the cost is differentiated (``derivatives``: an ``"auto"`` program
    is another graph, its covariance solved with ``"lapacklu"``), and
    :func:`dynshape.cache.code_version`. Ipopt's settings
    (``max_iter``, ``tol``, ``verbose``) and the expression graph are not part of it.
    """
    return content_key("nlp-program", FORMAT, problem.fingerprint, objective, alignment, bool(midpoints),
                       float(torque_margin), int(knots), str(derivatives), code_version(*_CODE))


def load_program(program) -> bool:
    """Load ``program``'s (an :class:`~.program.NLPPlanner`) compiled entry into it.

    Returns False when there is none; an entry that does not load is removed.
    """
    entry = program.entry
    if not trusted(entry.parent):
        return False
    manifest = read_json(entry / "manifest.json")
    if manifest is None:
        if entry.exists():  # a directory without a readable manifest: not ours to trust
            remove_entry(entry)
        return False
    try:
        _restore(program, entry, manifest)
    except Exception:  # noqa: BLE001 - anything wrong with an entry means: rebuild it
        remove_entry(entry)
        return False
    try:
        os.utime(entry)  # its last use, for pruning
    except OSError:
        pass
    return True


def _restore(program, entry: Path, manifest: dict) -> None:
    tr = program.tr
    if (manifest.get("format") != FORMAT or manifest.get("key") != program.key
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
        blocks.append(T.Block(label=meta["label"], expr=None, lb=data["lbg"][rows], ub=data["ubg"][rows],
                              knot=data["knot"][rows], joint=data["joint"][rows],
                              term=program.constraints[int(meta["term"])], interior=bool(meta["interior"]),
                              frac=float(meta["frac"])))
        offset = rows.stop
    if offset != manifest["n_g"] or data["lbx"].shape != (tr.layout.size,):
        raise ValueError("sizes differ")
    g_fn, cost_fn, term_fn = (ca.external(name, str(library)) for name in (G_NAME, COST_NAME, TERMS_NAME))
    if g_fn.size1_out(0) != offset or term_fn.n_out() != len(manifest["terms"]):
        raise ValueError("functions differ")
    solver = ca.nlpsol("dynshape_nlp", "ipopt", str(library), program._opts)
    program.blocks = blocks
    program._set_rows()
    program._lbx, program._ubx = data["lbx"], data["ubx"]
    program._g_fn, program._cost_fn, program._term_fn = g_fn, cost_fn, term_fn
    program._term_names = list(manifest["terms"])
    program._dense_tau = ca.external(TAU_NAME, str(library))
    program.solver, program._library = solver, library


def compile_program(program, nice: bool = False) -> Path:
    """Generate C for ``program`` (from its ``"mx"`` graph), compile it, publish the entry.

    Takes from a few seconds to a minute (the C compiler). Returns the entry's directory.

    Raises
    ------
    RuntimeError
        No C compiler, or it failed, or the program is of a large arm (never compiled whole:
        :func:`.transcription.large_arm`).
    """
    from dynshape.planners.nlp.program import NLPPlanner

    if large_arm(program.robot):
        raise RuntimeError(f"{program.problem.name}: a program with kernels is not compiled whole; its per-point "
                           "functions are compiled one by one (DYNSHAPE_COMPILE=sync compiles them at once)")

    source = program
    if program.graph != "mx" or program.source != "built":
        source = NLPPlanner(program.problem, knots=program.K, objective=program.objective,
                            alignment=program.alignment, midpoints=program.midpoints,
                            torque_margin=program.torque_margin, graph="mx", cache=False,
                            derivatives=program.derivatives)
    staging = staging_dir("nlp")
    try:
        cg = ca.CodeGenerator("program.c", {"with_header": False})
        for name in ORACLE:
            cg.add(source.solver.oracle() if name == "nlp" else source.solver.get_function(name))
        for fn in (source._g_fn, source._cost_fn, source._term_fn, _dense_tau(source)):
            cg.add(fn)
        cg.generate(str(staging) + os.sep)
        compile_library(staging / "program.c", staging / "program.so", nice=nice)
        (staging / "program.c").unlink()
        blocks = source.blocks
        index = {id(term): i for i, term in enumerate(source.constraints)}
        np.savez(staging / "arrays.npz", lbx=source._lbx, ubx=source._ubx, lbg=source._lbg, ubg=source._ubg,
                 knot=_concat(blocks, "knot"), joint=_concat(blocks, "joint"))
        manifest = {
            "format": FORMAT, "key": program.key, "problem": program.problem.name,
            "n_x": int(source.tr.layout.size), "n_g": int(source._lbg.size),
            "n_p": int(source.tr.parameters().numel()),
            "scales": list(source.tr.scales), "terms": list(source._term_names),
            "blocks": [{"label": b.label, "term": index[id(b.term)], "interior": bool(b.interior),
                        "frac": float(b.frac), "size": int(b.size)} for b in blocks],
            "library": "program.so", "sha256": file_digest(staging / "program.so"),
            "arrays": "arrays.npz", "arrays_sha256": file_digest(staging / "arrays.npz"),
        }
        write_atomic(staging / "manifest.json", json.dumps(manifest, indent=1))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    publish_dir(staging, program.entry)
    prune("nlp", keep=_KEEP_PROGRAMS)
    return program.entry


def _dense_tau(program) -> ca.Function:
    """The inverse dynamics over the dense grid: ``(q, qd, qdd) -> tau``, each (n, T)."""
    n, size = program.robot.n, program._dense_t.size
    args = [ca.MX.sym(name, n, size) for name in ("q", "qd", "qdd")]
    return ca.Function(TAU_NAME, args, [program.robot.mapped("inverse_dynamics", size)(*args)])


def _concat(blocks: list, attr: str) -> np.ndarray:
    """The per-row integer attribute ``attr`` of all blocks, in row order."""
    return np.concatenate([getattr(b, attr) for b in blocks]).astype(np.int64) if blocks else np.zeros(0, np.int64)


def schedule_compile(program) -> str:
    """Compile a just-built ``program`` into the cache as :func:`dynshape.cache.compile_policy` says.

    Returns what was done: ``"compiled"`` (at once), ``"background"`` (a detached child process
    compiles it), ``"kernels"`` (a program of a large arm, :func:`.transcription.large_arm`, is
    never compiled whole: its per-point functions were compiled one by one as it was built, or
    queued, as the policy says), or ``""`` (nothing: policy, no compiler, first sighting under
    ``auto``, or no child process possible).
    """
    policy = compile_policy()
    if policy == "never" or compiler() is None or not trusted(program.entry.parent):
        return ""
    if large_arm(program.robot):
        return "kernels"
    if policy == "auto" and not seen_before("nlp", program.key):
        return ""
    if policy == "sync":
        try:
            compile_program(program)
        except RuntimeError:
            return ""  # a failed compile only costs speed: the built program is used
        return "compiled"
    return "background" if run_detached(lambda: _compile_once(program)) else ""


def _compile_once(program) -> None:
    """In the detached child: one compile per program, and one at a time on the machine."""
    claims = cache_dir("nlp-claims")
    mine, slot = Claim(claims / f"{program.key}.lock"), compiler_slot()
    if not mine.acquire():
        return
    try:
        if slot.acquire():
            try:
                if not (program.entry / "manifest.json").exists():
                    compile_program(program, nice=True)
            finally:
                slot.release()
    finally:
        mine.release()
