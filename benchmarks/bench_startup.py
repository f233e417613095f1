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

The warm rows use a private cache prepared by one untimed run, so the benchmark never depends on
(or disturbs) the user's cache.  Bytecode is written (to a private PYTHONPYCACHEPREFIX, even when
PYTHONDONTWRITEBYTECODE is set), as an installed package has it: without it every process
compiles gearrattle's modules from source (~0.1-0.2 s here).  The machine's load average is printed: on a shared machine
every time is inflated.
"""
from __future__ import annotations

import argparse
import json
import os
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per row (the median is shown)")
    args = ap.parse_args(argv)
    n = max(1, args.repeat)
    cold_cache = tempfile.mkdtemp(prefix="gearrattle-bench-cold-")
    warm_cache = tempfile.mkdtemp(prefix="gearrattle-bench-warm-")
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
    finally:
        shutil.rmtree(cold_cache, ignore_errors=True)
        shutil.rmtree(warm_cache, ignore_errors=True)
        shutil.rmtree(_PYC, ignore_errors=True)
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"gearrattle start-up, {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, "
          f"median of {n}")
    print("| what                               |     wall   |    target | result | note")
    print("|------------------------------------|------------|-----------|--------|-----")
    print(row("python -c pass (process)", bare, None, "the interpreter alone: the floor of every row"))
    print(row("import gearrattle (process)", imp, TARGETS["import"]))
    print(row("warm simulate paper_idle (process)", warm, TARGETS["warm"], f"solver's own wall {solve:.3f} s"))
    print(row("  warm: process minus solver", overhead, TARGETS["warm_overhead"]))
    print(row("cold simulate paper_idle (process)", cold, None, "empty cache: assembly, C generation, compile"))
    print(row("argument error --t-end abc", bad_arg, TARGETS["argument_error"]))
    print(row("--set typo clutch.H_9", typo, None, "reads the model file for the message"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
