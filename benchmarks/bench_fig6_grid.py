"""CPU per case of the default solver on every case of the Fig. 6 grid (issue 13), against a baseline
in the same run, and the whole command a user runs.

    python benchmarks/bench_fig6_grid.py            # 2 x 25 cases, 3 s each (~3 min)
    python benchmarks/bench_fig6_grid.py --quick    # the 6 cases H = (0, 0), (0.2, 1), (0, 10), 3 s

For each case (starved/full x H_1 x H_2 of ``paper_idle``, one unperturbed 3 s run sampled at
10 kHz) the compiled DOPRI5 solve as method ``dopri5`` runs it (rtol 1e-6, the model's per-state
atol: ``experiment.speed_atol`` and ``mesh_speed_atol``; rows from the dense output) and, as the
baseline, the same solve as it ran before (every speed state's atol at 1e-5 rad/s, stepping onto
every sample, state derivatives written).  CPU: ``time.process_time`` around the solve
(the C loop, outputs at every sample included), the least of REPEATS solves.  Steps and
evaluations are deterministic on one machine; CPU depends on the load, printed with the machine.  Then ``gearrattle simulate
models/paper_idle.toml`` as a subprocess: wall and CPU of the whole command (start-up included).
Output: a markdown table, printed and written to ``benchmarks/results/fig6_grid.md``.
"""
from __future__ import annotations

import argparse
import math
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "paper_idle.toml"
OUT = Path(__file__).resolve().parent / "results" / "fig6_grid.md"
H1 = (0.0, 0.05, 0.1, 0.15, 0.2)
H2 = (0.0, 0.1, 1.0, 5.0, 10.0)
QUICK = ((0.0, 0.0), (0.2, 1.0), (0.0, 10.0))
#: issue 13's estimate of the floor: steps of an independent event-located implementation per 3 s case
REFERENCE_STEPS = 1.5e5
BASELINE_SPEED_ATOL = 1e-5
#: solves per case and configuration; the table gives the least CPU (the trajectory is the same each time)
REPEATS = 3


def machine() -> str:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_work_precision import machine as m
    return m()


def solve_case(lub, h, baseline: bool):
    import numpy as np

    from gearrattle import Simulation
    from gearrattle.solver.compiled_methods import Dopri5, compiled_model
    sim = Simulation(str(MODEL), preset=lub, parameters={"clutch.H_1": h[0], "clutch.H_2": h[1]})
    s, p = sim.system, sim.p
    cm = compiled_model(s)
    atol = np.array(s.atol, dtype=float)
    how = dict(sampling=Dopri5.sampling, derivatives=False)
    if baseline:
        for i, unit in enumerate(s.state_units):
            if unit == "rad/s":
                atol[i] = BASELINE_SPEED_ATOL
        how = dict(sampling="step", derivatives=True)
    t_out = np.linspace(0.0, 3.0, 30001)
    cpu = math.inf
    for _ in range(REPEATS):          # the least of a few: CPU time on a shared VM jitters by ~30 %
        t0 = time.process_time()
        r = cm.solve(0.0, s.start_state(p), p, t_out, rtol=1e-6, atol=atol, **how)
        cpu = min(cpu, time.process_time() - t0)
    st = r["stats"]
    if st["status"] != 0:
        raise SystemExit(f"{lub} {h}: the solve failed: {st['message']}")
    return dict(cpu=cpu, steps=st["steps"], rejected=st["rejected"], rhs=st["n_rhs"], events=st["events"])


def whole_command() -> tuple[float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    exe = Path(sys.executable).with_name("gearrattle")
    subprocess.run([str(exe) if exe.exists() else (shutil.which("gearrattle") or "gearrattle"), "simulate",
                    str(MODEL)], check=True, capture_output=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the 6 cases H = (0, 0), (0.2, 1), (0, 10) only")
    args = ap.parse_args(argv)
    grid = QUICK if args.quick else [(a, b) for a in H1 for b in H2]
    cases = [(lub, h) for lub in ("starved", "full") for h in grid]
    start = machine()
    solve_case(*cases[0], False)          # build (or load) the library once, outside the timings
    rows = []
    for i, (lub, h) in enumerate(cases):
        new, old = solve_case(lub, h, False), solve_case(lub, h, True)
        rows.append((lub, h, new, old))
        print(f"# {i + 1}/{len(cases)} {lub} {h}: {new['cpu']:.3f} s ({old['cpu']:.3f} s baseline)",
              file=sys.stderr, flush=True)
    wall, cpu = whole_command()
    out = [f"Fig. 6 grid, {len(cases)} cases x 3 s (one unperturbed run each, 10 kHz samples), compiled DOPRI5 "
           f"at rtol 1e-6; CPU the least of {REPEATS} solves.", f"Machine at start: {start}.", f"Machine at end: {machine()}.", "",
           "| case | steps | rejected | rhs evals | events | CPU s | baseline steps | baseline rhs evals | baseline CPU s |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for lub, h, new, old in rows:
        out.append(f"| {lub} ({h[0]:g}, {h[1]:g}) | {new['steps']:.3g} | {new['rejected']:.3g} | {new['rhs']:.3g} | "
                   f"{new['events']:.3g} | {new['cpu']:.3f} | {old['steps']:.3g} | {old['rhs']:.3g} | {old['cpu']:.3f} |")
    n = len(rows)

    def stat(key, which):
        vals = [r[which][key] for r in rows]
        return sum(vals) / n, max(vals)

    for label, which in (("default", 2), ("baseline (speed atol 1e-5 everywhere, stepping onto every sample)", 3)):
        (cm, cx), (sm, sx), (rm, _) = stat("cpu", which), stat("steps", which), stat("rhs", which)
        out.append(f"\n{label}: CPU per case mean {cm:.3f} s, max {cx:.3f} s; steps per case mean {sm:.3g}, max "
                   f"{sx:.3g} ({sm / REFERENCE_STEPS:.2f}x / {sx / REFERENCE_STEPS:.2f}x the 1.5e5 of the "
                   f"independent implementation); {rm / sm:.2f} rhs evaluations per step")
    out.append(f"\nWhole command `gearrattle simulate models/paper_idle.toml` (3 s, start-up included): "
               f"{wall:.2f} s wall, {cpu:.2f} s CPU.")
    text = "\n".join(out) + "\n"
    print(text)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)


if __name__ == "__main__":
    main()
