"""Solver benchmark on the paper model (issue 3): wall time per 3 s simulated on one core, solver
statistics and G.I. for each formulation/method, the Fig. 6 grid on a process pool, and the peak
memory of one case with every output at 10 kHz.

    python benchmarks/bench_solvers.py                 # full run (~10 min on 2 quiet cores)
    python benchmarks/bench_solvers.py --quick         # 2 cases, 10-case grid (~2 min)
    python benchmarks/bench_solvers.py --out bench.md  # also write the markdown report

Timed, in one run on the same machine:

(a) the default compiled solver (stick/slip clutch + DOPRI5 with located events) and the other
    formulation (smoothed clutch law + RODAS4 with the analytic Jacobian), 3 s from the model's
    start, G.I. over [2, 3] s;
(b) explicit DOPRI5 on the same compiled smoothed right-hand side (the paper's method).  Where it
    is too slow to finish (the clutch stick phases make it stiff) it runs under a wall-time budget
    and the cost is extrapolated linearly to 3 s from the simulated time it reached; with H_2 >= 5
    it runs directly over a short horizon from a developed state (t = 0.5 s of the RODAS4 run) --
    the table says which;
(c) scipy LSODA on the numeric (Python, lambdified) right-hand side over a short horizon from the
    developed state, scaled to 3 s.

Each row gives the CPU time of the solve (``time.process_time``; a solve is single-threaded, so
this is what an idle core would take) and the solver's own wall time (``res.stats["wall"]``), the
best of ``--repeat`` runs for (a).  The machine's load average is printed: on a shared machine the
wall times are inflated (and CPU times somewhat, by cache and hyper-thread sharing).
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

MODEL = "paper_idle"
T_SIM = 3.0
CASES = [(lub, h) for lub in ("starved", "full") for h in ((0.0, 0.0), (0.2, 1.0), (0.2, 10.0), (0.0, 10.0))]
QUICK_CASES = [("starved", (0.2, 1.0)), ("full", (0.2, 10.0))]
GRID_H1 = (0.0, 0.05, 0.1, 0.15, 0.2)
GRID_H2 = (0.0, 0.1, 1.0, 5.0, 10.0)
T_DEV = 0.5                      # start of the short horizons: a developed state


def _timed(fn, *a, **kw):
    """fn(*a, **kw) and the CPU seconds it took (a solve is single-threaded: CPU time is what an
    idle core would take; wall time on a shared core is inflated by the other processes)."""
    from gearrattle.solver import SolveError
    c = time.process_time()
    try:
        res = fn(*a, **kw)
    except SolveError as e:
        e.cpu = time.process_time() - c
        raise
    res.cpu = time.process_time() - c
    return res


def _sims():
    from gearrattle import Simulation
    return {f: Simulation(MODEL, formulation=f) for f in ("stickslip", "smooth")}


def _p(sim, lub, h):
    return sim.system.parameter_vector({**sim.presets[lub], "clutch.H_1": h[0], "clutch.H_2": h[1]})


def _x0(sim, p):
    """The model's start state for the parameters p (what Simulation.solve uses)."""
    return sim.system.start_state(p) if hasattr(sim.system, "start_state") else sim.system.x0


def _stuck_rms(res, formulation, start):
    """rms of the clutch relative acceleration over the stuck samples after ``start`` (NaN if none)."""
    w = res.t >= start - 1e-12
    a = res["clutch.a_rel"][w]
    stuck = (res.mode[w, 0] == 0) if formulation == "stickslip" else (np.abs(res["clutch.w_rel"][w]) < 1e-3)
    return (float(np.sqrt(np.mean(a[stuck] ** 2))) if stuck.any() else math.nan), float(np.mean(stuck))


def _row(label, res, scale=1.0, note="", gi=True, formulation="stickslip", stuck_from=2.0, cpu=None):
    st = res.stats
    g = res.gear_indices(start=2.0) if gi else {}
    friction = np.any(res.p[[res.system.index("param", "clutch.H_1"), res.system.index("param", "clutch.H_2")]] > 0)
    rms, frac = (_stuck_rms(res, formulation, stuck_from) if len(res.t) > 2 and friction else (math.nan, math.nan))
    cpu = getattr(res, "cpu", math.nan) if cpu is None else cpu
    return {"label": label, "wall": st["wall"] * scale, "cpu": cpu * scale, "steps": st["steps"] * scale, "n_rhs": st["n_rhs"] * scale,
            "events": st["events"] * scale, "switches": st["mode_switches"] * scale,
            "gi1": g.get("mesh1", math.nan), "gi2": g.get("mesh2", math.nan), "stuck_rms": rms, "stuck": frac,
            "note": note}


def _short(sim, p, x0, method, horizon, max_wall, formulation, fs=1e4):
    """Run from the developed state x0 at T_DEV for ``horizon`` s under ``max_wall``; scale to 3 s
    (by the time reached: sample at ``fs`` fine enough that a budget-limited run reaches some)."""
    from gearrattle.solver import SolveError, solve
    t_out = T_DEV + np.arange(int(round(horizon * fs)) + 1) / fs
    try:
        # only the wall budget: no step budget, so no early stiffness stop (the point is the timing)
        res = _timed(solve, sim.system, t_out=t_out, p=p, x0=x0, method=method, max_wall=max_wall,
                     max_steps=math.inf)
        note = f"{horizon * 1e3:g} ms from t={T_DEV} s, x{T_SIM / horizon:g}" + (f", {fs:g} Hz samples" if fs != 1e4 else "")
    except SolveError as e:
        res = e.result
        res.cpu = e.cpu
        note = (f"wall budget {max_wall:g} s: reached {1e3 * (res.t[-1] - T_DEV):.3g} ms from t={T_DEV} s, extrapolated"
                + (f", {fs:g} Hz samples" if fs != 1e4 else ""))
    reached = float(res.t[-1] - T_DEV)
    if reached <= 0:
        raise RuntimeError(f"{method}: no sample within the budget of {max_wall} s")
    return _row("", res, T_SIM / reached, note, gi=False, formulation=formulation, stuck_from=T_DEV)


def bench_cases(cases, args, log):
    from gearrattle.solver import SolveError, solve
    sims = _sims()
    ss, sm = sims["stickslip"], sims["smooth"]
    # warm the compiled libraries (first build in a fresh cache takes seconds)
    for s in (ss, sm):
        solve(s.system, 0.001, p=s.p)
    rows = []
    for lub, h in cases:
        tag = f"{lub}, H=({h[0]:g}, {h[1]:g})"
        log(f"-- {tag}")
        pss, psm = _p(ss, lub, h), _p(sm, lub, h)
        # (a) default: stick/slip + dopri5; the other formulation: smooth + rodas4
        best = None
        for _ in range(args.repeat):
            r = _timed(solve, ss.system, T_SIM, p=pss, x0=_x0(ss, pss), method="dopri5")
            best = r if best is None or r.cpu < best.cpu else best
        rows.append({"case": tag, **_row("stick/slip + dopri5 (default)", best, formulation="stickslip")})
        best_sm = None
        for _ in range(args.repeat):
            r = _timed(solve, sm.system, T_SIM, p=psm, x0=_x0(sm, psm), method="rodas4")
            best_sm = r if best_sm is None or r.cpu < best_sm.cpu else best_sm
        rows.append({"case": tag, **_row("smooth + rodas4", best_sm, formulation="smooth")})
        x_dev_ss = best.x[int(round(T_DEV * 1e4))].copy()
        x_dev_sm = best_sm.x[int(round(T_DEV * 1e4))].copy()
        # (b) the paper's method: dopri5 on the smoothed law
        label = "smooth + dopri5 (paper's method)"
        if h[1] >= 5.0:
            r = _short(sm, psm, x_dev_sm, "dopri5", args.short_horizon, args.paper_budget / 2, "smooth", fs=1e6)
            rows.append({"case": tag, **r, "label": label})
        else:
            try:
                r = _timed(solve, sm.system, T_SIM, p=psm, x0=_x0(sm, psm), method="dopri5",
                           max_wall=args.paper_budget, max_steps=math.inf)
                rows.append({"case": tag, **_row(label, r, formulation="smooth")})
            except SolveError as e:
                part = e.result
                scale = T_SIM / part.t[-1]
                rows.append({"case": tag, **_row(label, part, scale, gi=False, formulation="smooth", stuck_from=0.0,
                                                 cpu=e.cpu),
                             "note": f"wall budget {args.paper_budget:g} s: reached {part.t[-1]:.3g} s, extrapolated"})
        # (c) scipy LSODA on the numeric right-hand side
        for form, sim, p, x0 in (("stickslip", ss, pss, x_dev_ss), ("smooth", sm, psm, x_dev_sm)):
            if args.quick and form == "smooth":
                continue
            r = _short(sim, p, x0, "scipy-LSODA", args.lsoda_horizon, args.lsoda_budget, form)
            rows.append({"case": tag, **r, "label": f"{'stick/slip' if form == 'stickslip' else 'smooth'} + scipy LSODA (numeric rhs)"})
        for r in rows[-(4 if args.quick else 5):]:
            log(f"   {r['label']:<40} wall {r['wall']:9.3g} s, cpu {r['cpu']:9.3g} s per 3 s  {r['note']}")
    return rows


def bench_grid(args, log):
    from gearrattle.runs.runner import run_cases
    lubs = ("starved", "full")
    h1s, h2s = (GRID_H1, GRID_H2) if not args.quick else ((0.0, 0.2), (0.0, 1.0, 10.0))
    cases = [{"model": MODEL, "preset": lub, "parameters": {"clutch.H_1": a, "clutch.H_2": b}, "t_end": T_SIM}
             for lub in lubs for a in h1s for b in h2s]
    run_cases([{**cases[0], "t_end": 1e-3}], workers=0, progress=False)   # fills the disk cache the workers read
    t = time.perf_counter()
    rows = run_cases(cases, workers=args.workers, progress=not args.no_progress, desc="Fig. 6 grid")
    wall = time.perf_counter() - t
    bad = [r for r in rows if not r["ok"]]
    if bad:
        raise RuntimeError(f"{len(bad)} grid cases failed; first: {bad[0]['error']}")
    per = [r["stats"]["wall"] for r in rows]
    cpu = [r["cpu"] for r in rows]
    log(f"-- grid: {len(rows)} cases in {wall:.2f} s on {args.workers} workers")
    return {"n": len(rows), "wall": wall, "workers": args.workers, "case_sum": sum(per), "case_max": max(per),
            "case_mean": float(np.mean(per)), "cpu_sum": sum(cpu), "cpu_mean": float(np.mean(cpu)),
            "cpu_max": max(cpu), "rows": rows}


def bench_memory(args, log):
    """Peak RSS of a fresh worker: building the model, then one 3 s case with all outputs at 10 kHz."""
    from gearrattle.runs.executors import LocalProcessExecutor
    from gearrattle.runs.runner import run_case
    case = {"model": MODEL, "preset": "full", "parameters": {"clutch.H_1": 0.2, "clutch.H_2": 1.0}, "t_end": T_SIM}
    with LocalProcessExecutor(1, reuse_workers=False) as ex:     # a fresh worker process per case
        base, full = (ex.outcome(ex.submit(run_case, c)) for c in ({**case, "t_end": 1e-3}, {**case, "outputs": "all"}))
    nbytes = sum(np.asarray(v).nbytes for v in full["signals"].values())
    log(f"-- memory: baseline {base['maxrss_mb']:.0f} MB, one case with all outputs {full['maxrss_mb']:.0f} MB")
    return {"baseline_mb": base["maxrss_mb"], "case_mb": full["maxrss_mb"], "signals_mb": nbytes / 2**20,
            "n_signals": len(full["signals"]) - 1, "n_samples": len(full["signals"]["t"])}


def _fmt(v, digits=3):
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if abs(v) >= 1e4:
        return f"{v:.3g}"
    return f"{v:.{digits}g}"


def report(rows, grid, mem, args, meta) -> str:
    out = []
    out.append(f"Machine: {meta['cpu']}, {meta['cores']} cores; Python {meta['python']}; "
               f"load average {meta['load0']} at start, {meta['load1']} at end"
               + (" (shared machine: timings inflated)" if meta["shared"] else ""))
    out.append(f"Command: `{meta['command']}`  ({meta['date']})")
    out.append("")
    out.append("Per case, one core, CPU and wall time per 3 s simulated (rtol 1e-6, outputs at 10 kHz; CPU time is "
               "what an idle core would take, wall time includes waiting for other processes); "
               "G.I. over [2, 3] s; 'stuck a_rel' = rms clutch relative acceleration over the stuck samples "
               "(stick/slip: mode 0; smooth: |slip speed| < 1e-3 rad/s).")
    out.append("")
    out.append("| case | formulation + method | CPU / 3 s [s] | wall / 3 s [s] | steps | rhs evals | events "
               "| stick/slip switches | G.I. mesh1 | G.I. mesh2 | stuck | stuck a_rel [rad/s²] | note |")
    out.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        out.append(f"| {r['case']} | {r['label']} | {_fmt(r['cpu'])} | {_fmt(r['wall'])} | {_fmt(r['steps'])} "
                   f"| {_fmt(r['n_rhs'])} "
                   f"| {_fmt(r['events'])} | {_fmt(r['switches'])} | {_fmt(r['gi1'])} | {_fmt(r['gi2'])} "
                   f"| {_fmt(100 * r['stuck'], 3) + ' %' if not math.isnan(r['stuck']) else '-'} "
                   f"| {_fmt(r['stuck_rms'])} | {r['note']} |")
    if grid:
        out.append("")
        out.append(f"Fig. 6 grid: {grid['n']} cases (H_1 x H_2 x 2 lubrications, default solver, 3 s each) in "
                   f"**{grid['wall']:.1f} s wall on {grid['workers']} workers** (sum of case walls "
                   f"{grid['case_sum']:.1f} s; CPU {grid['cpu_sum']:.1f} s in all, mean {grid['cpu_mean']:.2f} s, "
                   f"max {grid['cpu_max']:.2f} s per case: {grid['cpu_sum'] / grid['workers']:.1f} s of work per core).")
    if mem:
        out.append("")
        out.append(f"Peak memory (ru_maxrss of a fresh worker): {mem['baseline_mb']:.0f} MB after building the model; "
                   f"**{mem['case_mb']:.0f} MB** after one 3 s case with all {mem['n_signals']} signals at 10 kHz "
                   f"({mem['n_samples']} samples, {mem['signals_mb']:.0f} MB of arrays).")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 cases, a 12-case grid, shorter budgets")
    ap.add_argument("--out", type=Path, help="also write the markdown report to this file")
    ap.add_argument("--workers", type=int, default=2, help="workers for the grid (default 2)")
    ap.add_argument("--repeat", type=int, default=None, help="repeats of (a), best taken (default 2; quick 1)")
    ap.add_argument("--paper-budget", type=float, default=None,
                    help="wall budget [s] of the paper's method per case before extrapolating (default 60; quick 10)")
    ap.add_argument("--short-horizon", type=float, default=0.05, help="short horizon [s] for H_2 >= 5 (default 0.05)")
    ap.add_argument("--lsoda-horizon", type=float, default=0.01, help="LSODA horizon [s] (default 0.01)")
    ap.add_argument("--lsoda-budget", type=float, default=30.0, help="LSODA wall budget [s] (default 30)")
    ap.add_argument("--no-grid", action="store_true")
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.repeat is None:
        args.repeat = 1 if args.quick else 2
    if args.paper_budget is None:
        args.paper_budget = 10.0 if args.quick else 60.0
    for name in ("workers", "repeat"):
        if getattr(args, name) < 1:
            print(f"bench_solvers: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    for name in ("paper_budget", "short_horizon", "lsoda_horizon", "lsoda_budget"):
        if not getattr(args, name) > 0:
            print(f"bench_solvers: --{name.replace('_', '-')} must be > 0", file=sys.stderr)
            return 2
    try:
        from gearrattle.solver.compiled import CompilerNotFoundError, find_compiler
        find_compiler()
    except CompilerNotFoundError as e:
        print(f"bench_solvers: {e}", file=sys.stderr)
        return 2

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    meta = {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "load0": f"{load0:.1f}",
            "command": "python benchmarks/bench_solvers.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M")}
    rows = bench_cases(QUICK_CASES if args.quick else CASES, args, log)
    grid = None if args.no_grid else bench_grid(args, log)
    mem = None if args.no_memory else bench_memory(args, log)
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    meta["load1"] = f"{load1:.1f}"
    meta["shared"] = load0 > 0.5   # others were running when we started
    text = report(rows, grid, mem, args, meta)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
