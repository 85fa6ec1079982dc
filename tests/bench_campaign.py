"""Benchmark of ``dynshape campaign`` (not collected by pytest; no timed assertions).

Run: ``python tests/bench_campaign.py [--trials 2000] [--repeats 1] [--no-dask] [--wait-idle 120]
[--out DIR]``. On 8 runs (randomized and quintic x 4 seeds of problems/paper_3r_small_noise.toml):

1. End to end, as a user runs it: ``python -m dynshape campaign SPEC --out DIR --workers N`` (a
   fresh interpreter, spec expansion, pool start-up, 8 runs, CSV / JSON / summary / figure),
   N = 1 and 2, interleaved in one invocation; the speed-up is the ratio of the wall times.
2. The same 8 runs through ``--scheduler`` on a Dask ``LocalCluster`` (2 worker processes,
   1 thread each, started beforehand); its rows are compared with the local pool's (times aside).
3. Per-run overhead of the Dask path: the round trip of one no-op task carrying a real run
   (problem bytes included) through ``Client.get_executor()`` vs a warm local process pool, and
   the idle worker time per run in the campaigns, ``(wall x workers - sum of run times) / runs``.

The machine's own limit is reported too: two runs at a time are each slower than one alone
(shared core resources; the vCPUs may be hyperthread siblings), so the bench gives the scaling of
the run times themselves and the speed-up as a fraction of it. On a shared machine other users'
work skews the timings: each timing first waits (up to ``--wait-idle`` s) for an idle machine and
records the CPU time other processes took meanwhile. Prints a table; with ``--out`` writes
``bench_campaign.json`` there. Everything in one run: compare ratios, the machines are shared.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import dynshape.campaign as campaign
from dynshape.output.files import write_json_atomic
from dynshape.studies.campaign import default_workers

SMALL = Path(__file__).resolve().parent.parent / "problems" / "paper_3r_small_noise.toml"


def _echo(run) -> str:
    """A no-op task: what a run costs the executor, without the run."""
    return run.id


def write_spec(directory: Path, trials: int) -> Path:
    path = directory / "bench_spec.toml"
    path.write_text(f'name = "bench"\nproblems = ["{SMALL}"]\nplanners = ["randomized", "quintic"]\n'
                    f"seeds = [0, 1, 2, 3]\ntrials = {trials}\n")
    return path


def _cpu_busy_s() -> float:
    """Non-idle CPU seconds of the whole machine so far (Linux /proc/stat; 0 elsewhere)."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return 0.0
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def wait_idle(timeout: float, busy_max: float = 0.1) -> float:
    """Wait (up to ``timeout`` s) until the machine is at most ``busy_max`` busy over 1 s, so that
    other users' work does not skew the timings; returns the busy fraction last seen."""
    deadline = time.monotonic() + timeout
    cpus = os.cpu_count() or 1
    while True:
        b0, t0 = _cpu_busy_s(), time.monotonic()
        time.sleep(1.0)
        busy = (_cpu_busy_s() - b0) / ((time.monotonic() - t0) * cpus)
        if busy <= busy_max or time.monotonic() > deadline:
            return busy


def time_cli(spec: Path, out: Path, *where: str, env: dict, idle_timeout: float = 0.0,
             cluster_pids: tuple = ()) -> dict:
    """Wall time of one CLI campaign, and the CPU time other processes used meanwhile."""
    if idle_timeout > 0:
        wait_idle(idle_timeout)
    busy0, own0 = _cpu_busy_s(), _own_cpu_s()
    dask0 = _pids_cpu_s(cluster_pids)
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "dynshape", "campaign", str(spec), "--out", str(out), *where,
                          "--no-progress"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if res.returncode not in (0, 1):
        raise RuntimeError(f"campaign {' '.join(where)} failed ({res.returncode}): {res.stderr}")
    ours = (_own_cpu_s() - own0) + (_pids_cpu_s(cluster_pids) - dask0)
    return {"wall_s": wall, "own_cpu_s": ours, "other_cpu_s": max(0.0, _cpu_busy_s() - busy0 - ours)}


def _pids_cpu_s(pids) -> float:
    """CPU seconds of processes we started that are not our children (the Dask workers)."""
    total = 0.0
    for pid in pids:
        try:
            f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            pass
    return total


def rows_without_times(out: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in campaign.TIME_COLUMNS}
            for r in campaign.read_results_csv(out)]


def idle_per_run(out: Path, wall: float, workers: int) -> float:
    runs = [float(r["run_time_s"]) for r in campaign.read_results_csv(out)]
    return (wall * workers - sum(runs)) / len(runs)


def round_trip(executor: cf.Executor, run, count: int) -> float:
    executor.submit(_echo, run).result()  # warm: worker started, modules imported
    times = []
    for _ in range(count):
        t0 = time.perf_counter()
        executor.submit(_echo, run).result()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=2000, help="Monte Carlo trials per run (default 2000)")
    p.add_argument("--repeats", type=int, default=1, help="repeats of each timing, median (default 1)")
    p.add_argument("--round-trips", type=int, default=200, help="no-op tasks for the round trip (default 200)")
    p.add_argument("--no-dask", action="store_true", help="skip the Dask measurements")
    p.add_argument("--wait-idle", type=float, default=120.0, metavar="S",
                   help="before each timing wait up to S s for the machine to be idle (default 120; 0: no wait)")
    p.add_argument("--out", metavar="DIR", help="write bench_campaign.json there")
    args = p.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="bench_campaign-"))
    env = {**os.environ, "DYNSHAPE_CACHE_DIR": str(work / "cache"), "MPLBACKEND": "Agg"}
    os.environ.update({k: env[k] for k in ("DYNSHAPE_CACHE_DIR", "MPLBACKEND")})
    spec = write_spec(work, args.trials)
    runs = campaign.expand(spec)
    data: dict = {"machine": {"cpus": default_workers(), "python": platform.python_version(),
                              "platform": platform.platform()},
                  "runs": len(runs), "trials": args.trials, "spec": spec.read_text()}

    timings: dict[str, list[dict]] = {"workers1": [], "workers2": [], "dask2": []}
    outs: dict[str, Path] = {}
    idle: dict[str, list[float]] = {"workers1": [], "workers2": [], "dask2": []}
    run_sums: dict[str, list[float]] = {"workers1": [], "workers2": [], "dask2": []}
    cluster = client = None
    pids: tuple = ()
    if not args.no_dask:
        from distributed import Client, LocalCluster

        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        data["dask_cluster_start_s"] = time.perf_counter() - t0
        pids = tuple(client.run(os.getpid).values())  # the worker processes (for their CPU time)
    modes = [("workers1", ("--workers", "1")), ("workers2", ("--workers", "2"))]
    if cluster is not None:
        modes.append(("dask2", ("--scheduler", cluster.scheduler_address)))
    for rep in range(args.repeats):  # interleaved, so that a slow spell hits every mode alike
        for key, where in modes:
            outs[key] = work / f"{key}-{rep}"
            t = time_cli(spec, outs[key], *where, env=env, idle_timeout=args.wait_idle,
                         cluster_pids=pids if key == "dask2" else ())
            timings[key].append(t)
            idle[key].append(idle_per_run(outs[key], t["wall_s"], 1 if key == "workers1" else 2))
            run_sums[key].append(sum(float(r["run_time_s"]) for r in campaign.read_results_csv(outs[key])))
            print(f"{key} repeat {rep}: {t['wall_s']:.2f} s (other processes: {t['other_cpu_s']:.1f} CPU s)",
                  file=sys.stderr)

    walls = {k: [t["wall_s"] for t in v] for k, v in timings.items() if v}
    med = {k: statistics.median(v) for k, v in walls.items()}
    data["timings"] = timings
    data["other_cpu_s_max"] = max(t["other_cpu_s"] for v in timings.values() for t in v)
    data["median_wall_s"] = med
    data["speedup_workers2_vs_1"] = med["workers1"] / med["workers2"]
    # What the machine itself allows: two runs at a time are each slower than one alone (shared
    # core resources, hyperthread siblings behind the vCPUs). 2 x sum(run times alone) / sum(run
    # times two at a time) is the best speed-up any scheduler could reach; efficiency = ours / that.
    data["run_time_sums_s"] = run_sums
    data["hardware_scaling_per_repeat"] = [2 * a / b for a, b in zip(run_sums["workers1"], run_sums["workers2"])]
    data["efficiency_per_repeat"] = [(ta["wall_s"] / tb["wall_s"]) / h for ta, tb, h in
                                     zip(timings["workers1"], timings["workers2"], data["hardware_scaling_per_repeat"])]
    pairs = list(zip(timings["workers1"], timings["workers2"]))
    data["speedup_per_repeat"] = [a["wall_s"] / b["wall_s"] for a, b in pairs]
    quiet = min(range(len(pairs)), key=lambda i: pairs[i][0]["other_cpu_s"] + pairs[i][1]["other_cpu_s"])
    data["speedup_quietest_repeat"] = {"repeat": quiet, "speedup": data["speedup_per_repeat"][quiet],
                                       "other_cpu_s": pairs[quiet][0]["other_cpu_s"] + pairs[quiet][1]["other_cpu_s"]}
    data["run_time_s_sum"] = {k: sum(float(r["run_time_s"]) for r in campaign.read_results_csv(outs[k]))
                              for k in med}
    data["idle_worker_s_per_run"] = {k: statistics.median(v) for k, v in idle.items() if v}
    ref = rows_without_times(outs["workers1"])
    data["rows_equal"] = {k: rows_without_times(outs[k]) == ref for k in med}

    # Round trip of one task with a real run as argument (the problem travels by content).
    import pickle

    data["run_pickle_bytes"] = len(pickle.dumps(runs[0]))
    with cf.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        data["round_trip_pool_s"] = round_trip(pool, runs[0], args.round_trips)
    if client is not None:
        data["round_trip_dask_s"] = round_trip(client.get_executor(pure=False), runs[0], args.round_trips)
        data["dask_overhead_per_run_s"] = data["round_trip_dask_s"] - data["round_trip_pool_s"]
        client.close()
        cluster.close()

    rows = [("runs", f"{len(runs)} (randomized + quintic x 4 seeds, {args.trials} trials each)"),
            ("CPUs", str(data["machine"]["cpus"])),
            ("--workers 1 wall", f"{med['workers1']:.2f} s"),
            ("--workers 2 wall", f"{med['workers2']:.2f} s"),
            ("speed-up 2 vs 1 (medians)", f"{data['speedup_workers2_vs_1']:.2f}x"),
            ("speed-up per repeat", ", ".join(f"{x:.2f}x" for x in data["speedup_per_repeat"])),
            ("speed-up, quietest repeat", f"{data['speedup_quietest_repeat']['speedup']:.2f}x (other processes "
             f"{data['speedup_quietest_repeat']['other_cpu_s']:.1f} CPU s)"),
            ("hardware scaling (2 runs at once)", ", ".join(f"{x:.2f}x" for x in data["hardware_scaling_per_repeat"])),
            ("speed-up / hardware scaling", ", ".join(f"{x:.0%}" for x in data["efficiency_per_repeat"])),
            ("CPU used by other processes", f"at most {data['other_cpu_s_max']:.1f} s during one timing")]
    if "dask2" in med:
        rows += [("--scheduler (LocalCluster 2x1) wall", f"{med['dask2']:.2f} s "
                  f"(cluster start {data['dask_cluster_start_s']:.2f} s, not included)"),
                 ("dask rows == pool rows", str(data["rows_equal"]["dask2"]))]
    rows += [("workers 2 rows == workers 1 rows", str(data["rows_equal"]["workers2"])),
             ("idle worker time per run", ", ".join(f"{k} {v * 1e3:.0f} ms"
                                                  for k, v in data["idle_worker_s_per_run"].items())),
             ("pickled run", f"{data['run_pickle_bytes']} bytes"),
             ("no-op round trip, local pool", f"{data['round_trip_pool_s'] * 1e3:.2f} ms")]
    if "round_trip_dask_s" in data:
        rows += [("no-op round trip, Dask executor", f"{data['round_trip_dask_s'] * 1e3:.2f} ms"),
                 ("Dask overhead per run", f"{data['dask_overhead_per_run_s'] * 1e3:.2f} ms")]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        print(f"wrote {write_json_atomic(Path(args.out) / 'bench_campaign.json', data)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
