"""Start-up benchmark (issue 12, fast start): how long the shell around the solver takes.

    python benchmarks/bench_startup.py              # 5 repeats of each row (median), ~1-2 min
    python benchmarks/bench_startup.py --repeat 9

Rows (every one a fresh process, measured in this run):
  python          ``python -c pass``: the interpreter's own start, the floor of every other row
  import          ``python -c "import gearrattle"``, whole process wall
  warm simulate   ``gearrattle simulate paper_idle --t-end 3 --set clutch.H_1=0.2 --set clutch.H_2=1
                  --json`` with a warm cache: whole process wall, and the process minus the
                  solver's own wall (``stats.wall`` of the JSON line)
  cold simulate   the same command with an empty cache (assembly, code generation, compile):
                  one run, no target
  argument error  ``gearrattle simulate paper_idle --t-end abc`` (exit 2), whole process wall
  --set typo      ``gearrattle simulate paper_idle --set clutch.H_9=1`` (exit 2): reads the model
                  file for its one-line message; no target
  sweep           ``gearrattle sweep`` of 20 cases of 2 s (paper_idle, clutch.H_1 x clutch.H_2, analysis
                  over [1, 2] s) on 2 local workers, whole process wall, with the workers kept for the
                  whole sweep (the default; median of N) and with ``--isolate`` (a fresh process per
                  case; one run).  Efficiency = the cases' solver CPU (``solve_cpu`` of run_case, summed)
                  / (process wall x workers); target >= 0.80 for the default pool.  ``--quick`` skips
                  the --isolate run, ``--skip-sweep`` both.

The warm rows use a private cache prepared by one untimed run, so the benchmark never depends on
(or disturbs) the user's cache.  Bytecode is written (to a private PYTHONPYCACHEPREFIX, even when
PYTHONDONTWRITEBYTECODE is set), as an installed package has it: without it every process
compiles gearrattle's modules from source (~0.1-0.2 s here).  The machine's load average is printed: on a shared machine
every time is inflated.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import sqlite3
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

SIMULATE = ["simulate", "paper_idle", "--t-end", "3", "--set", "clutch.H_1=0.2", "--set", "clutch.H_2=1", "--json"]
CLI = [sys.executable, "-m", "gearrattle.cli"]
#: targets of the issue (seconds, this 2-core machine, warm cache)
TARGETS = {"import": 0.3, "warm": 1.0, "warm_overhead": 0.5, "argument_error": 0.3}
#: the sweep rows: cases x simulated seconds on SWEEP_WORKERS local workers, efficiency target
SWEEP_WORKERS = 2
SWEEP_EFFICIENCY = 0.80
SWEEP_OUTPUTS = ["gi_mesh1", "gi_mesh2", "solve_cpu", "solve_time", "build_time"]
SWEEP_GRID = {"clutch.H_1": [0.0, 0.05, 0.1, 0.15, 0.2], "clutch.H_2": [0.0, 0.1, 1.0, 10.0]}


_PYC = tempfile.mkdtemp(prefix="gearrattle-bench-pyc-")


def timed(cmd, cache, expect_rc=0, timeout=1800.0):
    """(wall seconds, stdout) of one fresh process."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.update(GEARRATTLE_CACHE=cache, PYTHONPYCACHEPREFIX=_PYC)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    wall = time.perf_counter() - t0
    if r.returncode != expect_rc:
        sys.exit(f"bench_startup: {' '.join(cmd)} exited {r.returncode}, expected {expect_rc}: {r.stderr[-500:]}")
    return wall, r.stdout


def solver_wall(stdout: str) -> float:
    return float(json.loads(stdout.strip().splitlines()[-1])["stats"]["wall"])


def median_of(n, fn):
    return statistics.median(fn() for _ in range(n))


def row(name, value, target=None, note=""):
    verdict = "" if target is None else ("ok" if value <= target else "MISSED")
    tgt = "" if target is None else f"<= {target:.2f} s"
    return f"| {name:<34} | {value:8.3f} s | {tgt:>9} | {verdict:>6} | {note}"


def write_sweep(folder: str, name: str, grid: dict, t_end: float, transient: float) -> str:
    """A sweep file of the shipped paper_idle over ``grid`` (lists of values per parameter)."""
    from gearrattle.runs.assembled import find_model_file

    lines = [f"model = {json.dumps(str(find_model_file('paper_idle').resolve()))}",
             f"outputs = {json.dumps(SWEEP_OUTPUTS)}", "[options]", f"t_end = {t_end}", f"transient = {transient}",
             "[grid]"] + [f"{json.dumps(k)} = {json.dumps(v)}" for k, v in grid.items()]
    path = os.path.join(folder, name)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def sweep_run(sweep: str, results: str, cache: str, isolate: bool) -> dict:
    """One timed `gearrattle sweep` process into a new results file, and what its cases report."""
    cmd = CLI + ["sweep", sweep, "-j", str(SWEEP_WORKERS), "-o", results, "--no-progress"]
    t0 = datetime.datetime.now(datetime.timezone.utc)
    wall, _ = timed(cmd + (["--isolate"] if isolate else []), cache)
    with sqlite3.connect(results) as con:
        rows = [(json.loads(o), w) for o, w in con.execute("SELECT outputs, worker FROM cases WHERE status = 'ok'")]
        first, last = con.execute("SELECT min(started_at), max(finished_at) FROM cases").fetchone()
    if len(rows) != len(SWEEP_GRID["clutch.H_1"]) * len(SWEEP_GRID["clutch.H_2"]):
        sys.exit(f"bench_startup: {results}: {len(rows)} cases ok")
    cpu = sum(o["solve_cpu"] for o, _ in rows)
    builds = sorted((o["build_time"] for o, _ in rows), reverse=True)
    n_workers = len({w for _, w in rows})
    return {"wall": wall, "cpu": cpu, "solve_wall": sum(o["solve_time"] for o, _ in rows),
            "efficiency": cpu / (wall * SWEEP_WORKERS), "workers": n_workers,
            "first_builds": builds[:n_workers], "later_build": max(builds[n_workers:], default=0.0),
            "first_start": (datetime.datetime.fromisoformat(first) - t0).total_seconds(),
            "last_end": (datetime.datetime.fromisoformat(last) - t0).total_seconds()}


def sweep_rows(cache: str, n: int, isolate: bool) -> list[dict]:
    """The default pool (median of n by wall) and, with ``isolate``, one --isolate run."""
    folder = tempfile.mkdtemp(prefix="gearrattle-bench-sweep-")
    try:
        sweep = write_sweep(folder, "sweep20.toml", SWEEP_GRID, 2.0, 1.0)
        warm = write_sweep(folder, "warmup.toml", {"clutch.H_1": [0.0, 0.1]}, 0.2, 0.1)
        timed(CLI + ["sweep", warm, "-o", os.path.join(folder, "warmup.sqlite"), "--no-progress"], cache)
        runs = sorted((sweep_run(sweep, os.path.join(folder, f"p{k}.sqlite"), cache, False) for k in range(n)),
                      key=lambda r: r["wall"])
        out = [dict(runs[len(runs) // 2], mode="persistent")]
        if isolate:
            out.append(dict(sweep_run(sweep, os.path.join(folder, "isolate.sqlite"), cache, True), mode="isolate"))
        return out
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def ratio_row(name, value, target, note=""):
    verdict = "" if target is None else ("ok" if value >= target else "MISSED")
    tgt = "" if target is None else f">= {target:.2f}"
    return f"| {name:<34} | {value:8.3f}   | {tgt:>9} | {verdict:>6} | {note}"


def print_sweep_rows(rows: list[dict]) -> None:
    cases = len(SWEEP_GRID["clutch.H_1"]) * len(SWEEP_GRID["clutch.H_2"])
    for r in rows:
        default = r["mode"] == "persistent"
        label = f"sweep {cases}x2 s -j {SWEEP_WORKERS}" + (" (process)" if default else " --isolate")
        builds = r["first_builds"]
        build = (", ".join(f"{b:.2f}" for b in builds) + f" s in each worker's first case, "
                 f"{r['later_build']:.2f} s later") if default else f"{sum(builds) / len(builds):.2f} s per case"
        print(row(label, r["wall"], None,
                  f"solver CPU {r['cpu']:.2f} s (solver wall {r['solve_wall']:.2f} s) over {cases} cases; "
                  f"{r['workers']} worker processes; model build {build}; "
                  f"cases ran from {r['first_start']:.2f} s to {r['last_end']:.2f} s of the process"))
        print(ratio_row("  efficiency" + ("" if default else " --isolate"), r["efficiency"],
                        SWEEP_EFFICIENCY if default else None,
                        "solver CPU / (wall x workers)" + ("" if default else ": a fresh process per case")))


def _load() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return " ".join(f"{x:.2f}" for x in load)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per row (the median is shown)")
    ap.add_argument("--quick", action="store_true", help="sweep rows without the --isolate run")
    ap.add_argument("--skip-sweep", action="store_true", help="no sweep rows")
    args = ap.parse_args(argv)
    n = max(1, args.repeat)
    load0 = _load()
    cold_cache = tempfile.mkdtemp(prefix="gearrattle-bench-cold-")
    warm_cache = tempfile.mkdtemp(prefix="gearrattle-bench-warm-")
    sweeps = []
    try:
        cold, _ = timed(CLI + SIMULATE, cold_cache)
        timed(CLI + SIMULATE, warm_cache)                                 # prepares the warm cache
        bare = median_of(n, lambda: timed([sys.executable, "-c", "pass"], warm_cache)[0])
        imp = median_of(n, lambda: timed([sys.executable, "-c", "import gearrattle"], warm_cache)[0])
        runs = [timed(CLI + SIMULATE, warm_cache) for _ in range(n)]
        warm = statistics.median(w for w, _ in runs)
        overhead = statistics.median(w - solver_wall(out) for w, out in runs)
        solve = statistics.median(solver_wall(out) for _, out in runs)
        bad_arg = median_of(n, lambda: timed(CLI + ["simulate", "paper_idle", "--t-end", "abc"], warm_cache, 2)[0])
        typo = median_of(n, lambda: timed(CLI + ["simulate", "paper_idle", "--set", "clutch.H_9=1"], warm_cache, 2)[0])
        load_sweep = _load()
        if not args.skip_sweep:
            sweeps = sweep_rows(warm_cache, n, isolate=not args.quick)
    finally:
        shutil.rmtree(cold_cache, ignore_errors=True)
        shutil.rmtree(warm_cache, ignore_errors=True)
        shutil.rmtree(_PYC, ignore_errors=True)
    print(f"gearrattle start-up, {os.cpu_count()} cores, load average (1, 5, 15 min) {load0} at the start, "
          f"{load_sweep} before the sweep rows, {_load()} at the end; median of {n}")
    print("| what                               |     wall   |    target | result | note")
    print("|------------------------------------|------------|-----------|--------|-----")
    print(row("python -c pass (process)", bare, None, "the interpreter alone: the floor of every row"))
    print(row("import gearrattle (process)", imp, TARGETS["import"]))
    print(row("warm simulate paper_idle (process)", warm, TARGETS["warm"], f"solver's own wall {solve:.3f} s"))
    print(row("  warm: process minus solver", overhead, TARGETS["warm_overhead"]))
    print(row("cold simulate paper_idle (process)", cold, None, "empty cache: assembly, C generation, compile"))
    print(row("argument error --t-end abc", bad_arg, TARGETS["argument_error"]))
    print(row("--set typo clutch.H_9", typo, None, "reads the model file for the message"))
    print_sweep_rows(sweeps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
