"""Campaigns: spec checks, content ids, tracking / disturbance variants, predictions, the local pool,
errors, a Dask LocalCluster, kill-and-resume, a clean cwd.

Small and fast: quintic / randomized runs of problems/paper_3r_small_noise.toml with few trials.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

import dynshape
import dynshape.campaign as campaign
from dynshape.campaign import TIME_COLUMNS, SpecError, expand, load_spec, read_results_csv, run_campaign
from dynshape.cli import main
from dynshape.output.campaign import campaign_lock, results_csv_text
from dynshape.studies.campaign import COLUMNS, clear_problem_cache, merge_tracking

from conftest import PROBLEMS, one_error_line

SMALL = PROBLEMS / "paper_3r_small_noise.toml"
PD = '[[variant]]\nname = "open"\n[[variant]]\nname = "pd"\ntracking = { controller = "pd", bandwidth = 10.0 }\n'

try:
    import distributed  # noqa: F401
    HAVE_DISTRIBUTED = True
except ModuleNotFoundError:
    HAVE_DISTRIBUTED = False


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    """Every test its own cache (the workers inherit DYNSHAPE_CACHE_DIR)."""
    monkeypatch.setenv("DYNSHAPE_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))


def write_spec(directory: Path, body: str = "", problems=None, planners=("quintic", "randomized"),
               seeds=(0, 1), trials: int | None = 4, name: str = "t") -> Path:
    problems = [str(SMALL)] if problems is None else problems
    lines = [f'name = "{name}"', "problems = [" + ", ".join(f'"{p}"' for p in problems) + "]",
             "planners = [" + ", ".join(f'"{p}"' for p in planners) + "]",
             "seeds = [" + ", ".join(map(str, seeds)) + "]"]
    if trials is not None:
        lines.append(f"trials = {trials}")
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "spec.toml"
    path.write_text("\n".join(lines) + "\n" + body)
    return path


def without_times(rows):
    return [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in rows]


def cli_command(*args) -> list[str]:
    return [sys.executable, "-m", "dynshape", "campaign", *map(str, args)]


# --- spec -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("body, key", [
    ('worker = 3\n', "'worker'"),
    ('[[variant]]\nname = "a"\nnoise = 1\n', "'variant[0].noise'"),
    ('[[variant]]\ndisturbance = { variance = 1e-3 }\n', "'variant[0].name'"),
    ('[planner.nlp]\nw_dev = 1.0\n', "[planner.nlp]"),                  # nlp is not among the planners
    ('[planner.randomized]\nno_such_option = 1\n', "planner.randomized.no_such_option"),
    ('[[variant]]\nname = "a"\ndisturbance = { variance = 1e-3, noise = 2 }\n', "disturbance.noise"),
    ('[[variant]]\nname = "a"\ntracking = { controller = "pd", gain = 2 }\n', "tracking.gain"),
    ('[[variant]]\nname = "a"\ntracking = { controller = "lqr" }\n', "tracking.controller"),
])
def test_bad_spec_is_one_line_naming_the_key(tmp_path, capsys, body, key):
    spec = write_spec(tmp_path, body)
    with pytest.raises(SpecError, match=key.replace("[", r"\[").replace("]", r"\]")):
        expand(load_spec(spec))
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out")]) == 2
    assert key in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


def test_bad_command_lines_are_one_line(tmp_path, capsys):
    spec = write_spec(tmp_path)
    assert main(["campaign", str(spec)]) == 2
    assert "--out DIR is required" in one_error_line(capsys.readouterr().err)
    assert main(["campaign", str(spec), "--out", "x", "--workers", "1", "--scheduler", "tcp://h:1"]) == 2
    assert "not allowed with" in one_error_line(capsys.readouterr().err)
    assert main(["campaign", str(spec), "--out", "x", "--workers", "-1"]) == 2
    assert "--workers" in one_error_line(capsys.readouterr().err)
    assert main(["campaign", str(tmp_path / "missing.toml"), "--out", "x"]) == 2
    assert "campaign spec not found" in one_error_line(capsys.readouterr().err)


def test_spec_value_errors(tmp_path):
    with pytest.raises(SpecError, match=r"problems\[0\]: no file matches"):
        load_spec(write_spec(tmp_path, problems=["nothing/*.toml"]))
    with pytest.raises(SpecError, match=r"planners\[1\]: unknown planner 'rrt'"):
        load_spec(write_spec(tmp_path, planners=("quintic", "rrt")))
    with pytest.raises(SpecError, match=r"seeds\[0\] must be an integer"):
        load_spec(write_spec(tmp_path, seeds=('"a"',)))
    with pytest.raises(SpecError, match="trials must be >= 1"):
        load_spec(write_spec(tmp_path, trials=0))
    with pytest.raises(SpecError, match=r"variant 'pd'.*missing key 'tracking.controller'"):
        expand(write_spec(tmp_path, '[[variant]]\nname = "pd"\ntracking = { bandwidth = 20.0 }\n'))


def test_globs_relative_to_the_spec_and_run_order(tmp_path):
    rel = os.path.relpath(PROBLEMS, tmp_path / "specs")
    runs = expand(write_spec(tmp_path / "specs", problems=[rel + "/*_small_*.toml", str(SMALL)], seeds=(3, 1),
                             trials=None))
    assert [(r.planner, r.seed) for r in runs] == [("quintic", 3), ("quintic", 1), ("randomized", 3), ("randomized", 1)]
    assert all(r.trials == 50 for r in runs)  # the problem's disturbance.trials
    assert [r.index for r in runs] == list(range(4))
    assert runs[0].problem.file == os.path.join(rel, SMALL.name)


def test_variants_multiply_restrict_and_override(tmp_path):
    runs = expand(write_spec(tmp_path, '''
[[variant]]
name = "a"
[[variant]]
name = "b"
planners = ["randomized"]
trials = 7
planner.randomized = { candidates = 1 }
disturbance = { variance = 1e-3 }
tracking = { controller = "pd", kp = [400.0, 300.0, 100.0], kd = [40.0, 30.0, 10.0] }
'''))
    assert [(r.variant, r.planner, r.seed) for r in runs] == [
        ("a", "quintic", 0), ("a", "quintic", 1), ("a", "randomized", 0), ("a", "randomized", 1),
        ("b", "randomized", 0), ("b", "randomized", 1)]
    b = runs[-1]
    assert b.trials == 7 and b.options == {"candidates": 1}
    assert b.problem.data["disturbance"]["variance"] == 1e-3 and runs[0].problem.data["disturbance"]["variance"] == 4e-4
    assert b.controller == "pd" and b.tracking["gains"] == "explicit" and b.tracking["kp"] == [400.0, 300.0, 100.0]
    assert runs[0].controller == "none" and "tracking" not in runs[0].problem.data
    assert len({r.id for r in runs}) == len(runs)


def test_tracking_overrides_merge_like_the_command_line():
    pd = {"controller": "pd", "gains": "explicit", "kp": [1.0], "kd": [2.0]}
    assert merge_tracking(pd, {"bandwidth": 20.0}) == {"controller": "pd", "gains": "inertia", "bandwidth": 20.0}
    assert merge_tracking({"controller": "pd", "bandwidth": 5.0}, {"kp": [3.0], "kd": [4.0]}) == {
        "controller": "pd", "bandwidth": 5.0, "kp": [3.0], "kd": [4.0], "gains": "explicit"}
    assert merge_tracking(pd, {"controller": "none"}) == {"controller": "none"}
    assert merge_tracking({}, {"controller": "computed-torque", "saturate": False}) == {
        "controller": "computed-torque", "saturate": False}


# --- ids and content ------------------------------------------------------------------------------

def _copy_problem(dst: Path, text_edit=None) -> Path:
    (dst / "robots").mkdir(parents=True, exist_ok=True)
    shutil.copy(PROBLEMS / "robots" / "paper_3r.urdf", dst / "robots" / "paper_3r.urdf")
    text = SMALL.read_text()
    (dst / SMALL.name).write_text(text_edit(text) if text_edit else text)
    return dst / SMALL.name


def test_ids_are_stable_and_come_from_content(tmp_path):
    def ids(spec):
        return [r.id for r in expand(spec)]

    ref = ids(write_spec(tmp_path / "a"))
    assert ref == ids(write_spec(tmp_path / "a"))  # stable
    assert all(len(i) == 24 for i in ref) and len(set(ref)) == 4
    # The same content elsewhere, with other comments: the same ids.
    moved = _copy_problem(tmp_path / "elsewhere", lambda t: "# a comment\n" + t)
    assert ids(write_spec(tmp_path / "b", problems=[moved])) == ref
    # Content changes change the ids: the problem, its URDF's bytes, trials, seeds, options.
    changed = _copy_problem(tmp_path / "changed", lambda t: t.replace("duration = 1.2", "duration = 1.3"))
    assert set(ids(write_spec(tmp_path / "c", problems=[changed]))).isdisjoint(ref)
    urdf = tmp_path / "elsewhere" / "robots" / "paper_3r.urdf"
    urdf.write_text(urdf.read_text().replace("<robot", "<!-- edited -->\n<robot", 1))
    assert set(ids(write_spec(tmp_path / "d", problems=[moved]))).isdisjoint(ref)
    assert set(ids(write_spec(tmp_path / "e", trials=5))).isdisjoint(ref)
    assert ids(write_spec(tmp_path / "f", seeds=(1, 0))) == [ref[1], ref[0], ref[3], ref[2]]
    opt = ids(write_spec(tmp_path / "g", "[planner.randomized]\ncandidates = 1\n"))
    assert opt[:2] == ref[:2] and set(opt[2:]).isdisjoint(ref)
    # Tracking and disturbance variants change the ids of their runs only; a variant's planner
    # selection, or its options for another planner, leave a run's id alone.
    both = ids(write_spec(tmp_path / "h", PD + '[[variant]]\nname = "loud"\ndisturbance = { variance = 1e-3 }\n'))
    assert len(set(both)) == 12
    v1 = ids(write_spec(tmp_path / "i", '[[variant]]\nname = "v"\nplanners = ["quintic"]\n'))
    v2 = ids(write_spec(tmp_path / "j", '[[variant]]\nname = "v"\nplanner.randomized = { candidates = 1 }\n'))
    assert v1 == v2[:2]


def test_worker_gets_the_problem_by_content(tmp_path, monkeypatch):
    src = _copy_problem(tmp_path / "submit")
    run = expand(write_spec(tmp_path, problems=[src], planners=("quintic",), seeds=(0,)))[0]
    assert run.problem.files[0][0] == "files/robot.urdf/paper_3r.urdf"
    assert run.problem.data["robot"]["urdf"] == "files/robot.urdf/paper_3r.urdf"
    shutil.rmtree(tmp_path / "submit")  # the worker never sees the submitting machine's files
    run = pickle.loads(pickle.dumps(run))  # as an executor ships it
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    clear_problem_cache()
    record = campaign.execute_run(run)
    assert record["error"] is None, record["error"]
    assert record["row"]["success"] is True and record["row"]["across_rms_m"] > 0
    assert list(work.iterdir()) == []  # nothing in the current directory
    tmp_root = Path(os.environ["DYNSHAPE_CACHE_DIR"]) / "campaign" / "problems"
    assert list(tmp_root.iterdir()) == []  # the problem's temporary directory is gone


# --- the local pool, outputs, predictions ---------------------------------------------------------

@pytest.fixture(scope="module")
def pool_campaign(tmp_path_factory):
    """8 runs (open loop and PD x quintic, randomized x seeds 0, 1) on a 2-process pool, started
    in an empty directory; 45 trials: enough for the compiled RK4 step (written to the cache)."""
    d = tmp_path_factory.mktemp("pool")
    mp = pytest.MonkeyPatch()
    mp.setenv("DYNSHAPE_CACHE_DIR", str(d / "cache"))
    (d / "cwd").mkdir()
    mp.chdir(d / "cwd")
    spec = write_spec(d, PD, trials=45)
    try:
        result = run_campaign(spec, d / "out", workers=2, progress=False)
        assert os.listdir(d / "cwd") == []  # workers leave the user's directory alone
    finally:
        mp.undo()
    return spec, result


def test_local_pool_writes_every_output(pool_campaign):
    spec, result = pool_campaign
    out = result.out
    assert result.ran == 8 and result.reused == 0 and result.errors == 0 and result.failed == 0
    rows = read_results_csv(out)
    assert list(rows[0]) == list(COLUMNS)
    assert [r["id"] for r in rows] == [r.id for r in expand(spec)]
    for r in rows:
        assert r["success"] == "True" and r["error"] == "" and r["code"] == "solved"
        assert float(r["across_rms_m"]) > 0 and float(r["along_rms_m"]) > 0
        assert float(r["predicted_across_rms_m"]) > 0 and float(r["predicted_along_rms_m"]) > 0
        assert float(r["min_condition_number"]) > 1 and r["nominal_path_error_m"] != ""
        assert r["controller"] == {"open": "none", "pd": "pd"}[r["variant"]] and r["trials"] == "45"
        record = json.loads((out / "runs" / r["id"] / "result.json").read_text())
        assert record["monte_carlo"]["backend"] in ("simd", "casadi-jit")
        assert record["prediction"]["tracking"]["controller"] == r["controller"]
    worker = json.loads((out / "runs" / rows[0]["id"] / "result.json").read_text())["worker"]
    assert worker["pid"] != os.getpid()
    assert worker["threads"] == {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    for name in ("summary.csv", "summary.txt", "campaign.json", "figures/t-rms.png"):
        assert (out / name).is_file(), name
    assert not list(out.glob(".*.tmp"))
    assert "pd" in (out / "summary.txt").read_text()


def test_prediction_and_monte_carlo_columns_are_dynshape_predict_and_simulate(pool_campaign):
    _, result = pool_campaign
    rows = read_results_csv(result.out)
    base = dynshape.load_problem(SMALL)
    problems = {"open": base, "pd": replace(base, tracking=dynshape.Tracking(controller="pd", bandwidth=10.0))}
    for r in (rows[0], rows[-1]):  # open-loop quintic seed 0, PD randomized seed 1
        problem = problems[r["variant"]]
        plan = dynshape.plan(problem, planner=r["planner"], seed=int(r["seed"]), check_baseline=False)
        pred = dynshape.predict(problem, plan.trajectory)
        assert float(r["predicted_across_rms_m"]) == pred.across_rms_m
        assert float(r["predicted_along_rms_m"]) == pred.along_rms_m
        sim = dynshape.simulate(problem, plan.trajectory, trials=45, seed=int(r["seed"]), progress=False)
        assert float(r["across_rms_m"]) == pytest.approx(sim.across_rms_m, rel=1e-9)
        assert float(r["along_rms_m"]) == pytest.approx(sim.along_rms_m, rel=1e-9)


def test_tracking_variant_changes_the_results(pool_campaign):
    _, result = pool_campaign
    rows = {(r["variant"], r["planner"], r["seed"]): r for r in read_results_csv(result.out)}
    for planner in ("quintic", "randomized"):
        open_, pd = rows[("open", planner, "0")], rows[("pd", planner, "0")]
        assert open_["id"] != pd["id"]
        assert open_["max_deviation_deg"] == pd["max_deviation_deg"]  # the same plan...
        # ...followed in closed loop: the feedback removes most of the across-path error.
        assert float(pd["predicted_across_rms_m"]) < 0.5 * float(open_["predicted_across_rms_m"])
        assert float(pd["across_rms_m"]) < 0.5 * float(open_["across_rms_m"])


def test_disturbance_variant_changes_the_results(tmp_path):
    spec = write_spec(tmp_path, '[[variant]]\nname = "base"\n[[variant]]\nname = "loud"\n'
                                'disturbance = { variance = 1.6e-3 }\n', planners=("quintic",), seeds=(0,))
    rows = run_campaign(spec, tmp_path / "out", workers=0, progress=False, figures=False).rows
    assert rows[0]["id"] != rows[1]["id"]
    # Open loop, in the linear regime: 4x the variance is 2x the RMS (the nominal offset is nil).
    assert rows[1]["predicted_across_rms_m"] / rows[0]["predicted_across_rms_m"] == pytest.approx(2.0, rel=1e-3)


def test_rows_do_not_depend_on_the_executor(pool_campaign, tmp_path):
    spec, result = pool_campaign
    ref = without_times(read_results_csv(result.out))
    # In this process (workers=0); a thread pool is the executor of the executor-failure test.
    inline = run_campaign(spec, tmp_path / "inline", workers=0, progress=False, figures=False)
    assert without_times(read_results_csv(inline.out)) == ref


def test_second_run_reuses_everything(pool_campaign):
    spec, result = pool_campaign
    before = (result.out / "results.csv").read_bytes()
    again = run_campaign(spec, result.out, workers=2, progress=False)
    assert again.ran == 0 and again.reused == 8
    assert (result.out / "results.csv").read_bytes() == before


def test_list_shows_runs_and_what_is_done(pool_campaign, capsys):
    spec, result = pool_campaign
    assert main(["campaign", str(spec), "--out", str(result.out), "--list"]) == 0
    out = capsys.readouterr().out
    assert "campaign t: 8 runs, 8 in" in out and out.count("  done") == 8


@pytest.mark.skipif(not HAVE_DISTRIBUTED, reason="needs dask.distributed (the dask extra)")
def test_dask_local_cluster_gives_the_same_rows(pool_campaign, tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    spec, result = pool_campaign
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")  # the workers' cwd too
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        dask_run = run_campaign(spec, tmp_path / "dask", client.get_executor(pure=False), progress=False)
        assert client.run(os.getcwd) and set(client.run(os.getcwd).values()) == {str(tmp_path / "cwd")}
    pids = {json.loads((tmp_path / "dask" / "runs" / r["id"] / "result.json").read_text())["worker"]["pid"]
            for r in dask_run.rows}
    assert dask_run.ran == 8 and dask_run.errors == 0
    assert os.getpid() not in pids
    assert without_times(read_results_csv(tmp_path / "dask")) == without_times(read_results_csv(result.out))
    assert os.listdir(tmp_path / "cwd") == []


# --- errors ----------------------------------------------------------------------------------------

def test_a_run_that_raises_is_a_row(tmp_path, capsys):
    # q0_deg of the wrong length passes the spec's type check; the planner raises on the worker.
    spec = write_spec(tmp_path, '[[variant]]\nname = "ok"\n[[variant]]\nname = "bad"\nplanners = ["quintic"]\n'
                                'planner.quintic = { q0_deg = [1.0, 2.0] }\n', seeds=(0,))
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out"), "--workers", "0", "--no-progress"]) == 1
    assert "1 of 3 runs did not succeed (1 raised an error)" in capsys.readouterr().err
    rows = read_results_csv(tmp_path / "out")
    assert [(r["variant"], r["planner"], r["success"]) for r in rows] == [
        ("ok", "quintic", "True"), ("ok", "randomized", "True"), ("bad", "quintic", "False")]
    assert rows[2]["code"] == "error" and rows[2]["predicted_across_rms_m"] == ""
    assert rows[2]["error"].startswith("plan: ProblemError: planner.quintic.q0_deg must be a list of 3 numbers")
    record = json.loads((tmp_path / "out" / "runs" / rows[2]["id"] / "result.json").read_text())
    assert record["error"]["stage"] == "plan" and "Traceback" in record["error"]["traceback"]


class _FlakyExecutor(cf.ThreadPoolExecutor):
    """Fails the futures of the runs in ``fail`` as a dying worker would."""

    def __init__(self, fail):
        super().__init__(2)
        self.fail = set(fail)

    def submit(self, fn, run, *a, **kw):
        if run.id in self.fail:
            f = cf.Future()
            f.set_exception(cf.process.BrokenProcessPool("worker died"))
            return f
        return super().submit(fn, run, *a, **kw)


def test_executor_failures_are_rows_and_run_again(tmp_path):
    spec = write_spec(tmp_path)
    ids = [r.id for r in expand(spec)]
    with _FlakyExecutor(ids[1:3]) as flaky:
        first = run_campaign(spec, tmp_path / "out", flaky, progress=False, figures=False)
    rows = read_results_csv(tmp_path / "out")
    assert first.ran == 4 and [r["id"] for r in rows] == ids
    assert [bool(r["error"]) for r in rows] == [False, True, True, False]
    assert rows[1]["error"] == "executor: BrokenProcessPool: worker died"
    again = run_campaign(spec, tmp_path / "out", workers=0, progress=False, figures=False)
    assert again.ran == 2 and again.reused == 2
    rows2 = read_results_csv(tmp_path / "out")
    assert [r["id"] for r in rows2] == ids and not any(r["error"] for r in rows2)
    assert rows2[0] == rows[0] and rows2[3] == rows[3]


def test_one_campaign_per_output_directory(tmp_path):
    spec = write_spec(tmp_path, planners=("quintic",), seeds=(0,))
    out = tmp_path / "out"
    out.mkdir()
    with campaign_lock(out):  # another driver holds the directory
        with pytest.raises(dynshape.DynshapeError, match="another campaign is writing to"):
            run_campaign(spec, out, workers=0, progress=False)
    assert run_campaign(spec, out, workers=0, progress=False).ran == 1


# --- kill and resume -------------------------------------------------------------------------------

def _default_sigint() -> None:
    # A shell without job control starts background commands with SIGINT ignored, and Python keeps
    # an inherited SIG_IGN: the test suite run with `&` (as a script or CI step may) would hand the
    # driver an ignored Ctrl-C. A terminal's Ctrl-C meets the default handler: give it that.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(spec: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen(cli_command(spec, "--out", out, "--workers", "1", "--no-progress", "--no-figures"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)


def _wait_for_results(proc: subprocess.Popen, out: Path, k: int) -> None:
    deadline = time.monotonic() + 120
    while len(list(out.glob("runs/*/result.json"))) < k:
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, f"no {k} results within 120 s"
        time.sleep(0.02)


def _kill_group(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def test_kill_and_resume_ends_with_every_row_once(tmp_path):
    spec = write_spec(tmp_path, seeds=(0, 1, 2, 3), trials=40)
    out = tmp_path / "out"
    ids = [r.id for r in expand(spec)]
    assert len(ids) == 8
    proc = _start(spec, out)
    try:
        _wait_for_results(proc, out, 2)
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its pool, mid-campaign
    finally:
        _kill_group(proc)
    assert proc.returncode == -signal.SIGKILL
    done = {p.parent.name for p in out.glob("runs/*/result.json")}
    assert 2 <= len(done) < 8, "the campaign must be killed half way"
    before = {}
    if (out / "results.csv").exists():  # a complete file (atomic), possibly lagging the records
        lines = (out / "results.csv").read_text().splitlines()[1:]
        before = {line.split(",", 1)[0]: line for line in lines}
        assert set(before) <= done and len(before) == len(lines)  # no row twice
    res = subprocess.run(cli_command(spec, "--out", out, "--workers", "2", "--no-progress", "--no-figures"),
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert f"{8 - len(done)} run now, {len(done)} already in" in res.stdout
    lines = (out / "results.csv").read_text().splitlines()[1:]
    assert [line.split(",", 1)[0] for line in lines] == ids  # every row exactly once, in order
    after = {line.split(",", 1)[0]: line for line in lines}
    for run_id in done:  # earlier rows byte-identical (times included: not run again)
        if run_id in before:
            assert after[run_id] == before[run_id]
        record = json.loads((out / "runs" / run_id / "result.json").read_text())
        assert after[run_id] == results_csv_text([record["row"]]).splitlines()[1]
    assert not list(out.glob(".*.tmp")) and not list(out.glob("runs/*/.*.tmp"))


def test_ctrl_c_stops_cleanly_and_resumes(tmp_path):
    spec = write_spec(tmp_path, seeds=(0, 1, 2), trials=40)
    out = tmp_path / "out"
    proc = _start(spec, out)
    try:
        _wait_for_results(proc, out, 1)
        os.kill(proc.pid, signal.SIGINT)  # the driver only, as a terminal's Ctrl-C reaches it first
        _, err = proc.communicate(timeout=60)
    finally:
        _kill_group(proc)
    done = {p.parent.name for p in out.glob("runs/*/result.json")}
    assert proc.returncode == 130, err
    assert "interrupted; the finished runs are in" in err and "Traceback" not in err
    assert [r["id"] for r in read_results_csv(out)] == [r.id for r in expand(spec) if r.id in done]
    deadline = time.monotonic() + 20
    while True:  # the pool's workers are gone too
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "worker processes outlive the interrupted campaign"
        time.sleep(0.05)
    again = run_campaign(spec, out, workers=2, progress=False, figures=False)
    assert again.reused == len(done) and again.ran == 6 - len(done) and again.foreign == 0
