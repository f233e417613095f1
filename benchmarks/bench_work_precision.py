"""Work-precision benchmark on the paper model (issue 13): for each method and tolerance, the G.I.
error of an ensemble against a converged reference ensemble versus the CPU seconds per case.

    python benchmarks/bench_work_precision.py            # full: 6 cases, 8-run ensembles, 24-run reference, 3 s
    python benchmarks/bench_work_precision.py --quick    # 3 starved cases, 4 vs 8 runs, 1 s, fewer tolerances

Cases: starved/full lubrication x (H_1, H_2) = (0, 0), (0.2, 1), (0, 10) of ``paper_idle``.
Methods, each at its own sensible tolerances (``rtol``; ``atol`` is the model's per-state vector
times ``atol_scale``):

* default: stick/slip clutch + DOPRI5 with located events (``method="auto"``);
* smooth + RODAS4 (``formulation="smooth"``, analytic Jacobian);
* the paper's method: smoothed law + explicit DOPRI5 at ordinary tolerances: atol grows with rtol
  (``atol_scale`` 1000, 100, 10 at rtol 1e-3, 1e-4, 1e-5: positions 1e-6..1e-8 rad, speeds
  1e-3..1e-5 rad/s), not the model's tight vector with the slip speed at 0.1/sigma = 1e-7 rad/s
  (with it the stick phases hold the step at ~4e-9 s);
* scipy LSODA and Radau on the numeric (Python) right-hand side, if registered.

Error: ensemble mean G.I. minus the reference's (24 runs, default method, rtol 10x tighter than the
tightest above and atol 10x tighter than the model's), in combined standard errors sqrt(se_ens^2 + se_ref^2) and in % of the reference;
the worst of the two meshes.  An error of ~1 standard error is the statistical floor of an 8-run
ensemble: below it the solver's error cannot be seen.  DOPRI5 runs with the solver's default step
budget and so with its stiffness stop (reported as "stiff stop").  CPU: ``time.process_time`` of each solve
(the case runner's ``cpu``), averaged over the members.  Every run has a wall budget (``--budget``);
member 0 runs first, and a configuration whose member 0 fails is reported ("over budget", "stiff
stop") without running the rest.  Output: a markdown table (printed and written to
``benchmarks/results/work_precision.md``) and ``benchmarks/results/work_precision.png``.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

MODEL = "paper_idle"
H_CASES = ((0.0, 0.0), (0.2, 1.0), (0.0, 10.0))
OUT_DIR = Path(__file__).resolve().parent / "results"

#: (label, case keys, full (rtol, atol_scale)s, quick ones, scipy)
METHOD_SPECS = (
    ("default: stick/slip + dopri5", {"method": "auto"}, ((1e-5, 1), (1e-6, 1), (1e-7, 1)), ((1e-5, 1), (1e-6, 1)), False),
    ("smooth + rodas4", {"formulation": "smooth", "method": "rodas4"}, ((1e-5, 1), (1e-6, 1), (1e-7, 1)),
     ((1e-6, 1),), False),
    # ordinary tolerances: atol grows with rtol (positions 1e-6..1e-8 rad, speeds 1e-3..1e-5 rad/s)
    ("paper: smooth + dopri5", {"formulation": "smooth", "method": "dopri5"},
     ((1e-3, 1000), (1e-4, 100), (1e-5, 10)), ((1e-3, 1000), (1e-4, 100)), False),
    ("scipy-LSODA (stick/slip)", {"method": "scipy-LSODA"}, ((1e-6, 1),), ((1e-6, 1),), True),
    ("scipy-Radau (stick/slip)", {"method": "scipy-Radau"}, ((1e-6, 1),), ((1e-6, 1),), True),
)


def machine() -> str:
    """CPU model, cores and load average: a shared machine's timings need them."""
    model = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return f"{model}, {os.cpu_count()} cores, load average {load}"


def gi_error(ens, ref) -> tuple[float, float]:
    """|ensemble mean - reference mean| in combined standard errors and in % of the reference mean
    (``ens``, ``ref``: EnsembleStats)."""
    d = abs(ens.mean - ref.mean)
    se = math.hypot(ens.sem, ref.sem)
    return (d / se if se > 0 else math.inf), 100.0 * d / abs(ref.mean)


def worst_error(ens: dict, ref: dict) -> tuple[float, float]:
    """The larger error over the meshes (``{mesh: EnsembleStats}`` each), in SE and in %."""
    errs = [gi_error(ens[m], ref[m]) for m in ref]
    return max(e[0] for e in errs), max(e[1] for e in errs)


def failure_kind(error: str) -> str:
    """A failed run's one line reduced to what the table says."""
    if "stiff" in error:               # before "budget": the stiffness stop names the step budget
        return "stiff stop"
    if "budget" in error:
        return "over budget"
    return "failed: " + error.split(": ", 1)[-1][:100]


def members(spec: dict, ks) -> list[dict]:
    """The member cases ``ks`` of one ensemble spec (the starts of runs.runner.ensemble_cases)."""
    return [{**spec, "member": k, "perturbation": 1e-9, "seed": 0} for k in ks]


def configurations(quick: bool):
    from gearrattle.solver import available_methods
    have = set(available_methods())
    for label, keys, full, short, _ in METHOD_SPECS:
        if keys["method"] != "auto" and keys["method"] not in have:
            print(f"# {label}: method {keys['method']!r} not registered, skipped", file=sys.stderr)
            continue
        for rtol, atol_scale in (short if quick else full):
            yield label, {**keys, "atol_scale": float(atol_scale)}, rtol


def run(args) -> tuple[list[dict], dict]:
    from gearrattle.analysis.rattle import ensemble_stats
    from gearrattle.runs.runner import run_cases
    lubs = ("starved",) if args.quick else ("starved", "full")
    cases = [(lub, h) for lub in lubs for h in H_CASES]
    configs = list(configurations(args.quick))
    ref_rtol = min(c[2] for c in configs if c[1]["method"] == "auto") / 10

    def spec(case, keys, rtol):
        lub, (h1, h2) = case
        return {"model": MODEL, "preset": lub, "parameters": {"clutch.H_1": h1, "clutch.H_2": h2},
                "t_end": args.t_end, "rtol": rtol, "max_wall": args.budget, **keys}

    def stats_of(rows):
        return {m: ensemble_stats([r["gi"][m] for r in rows]) for m in rows[0]["gi"]}

    refs = {c: spec(c, {"method": "auto", "atol_scale": 0.1}, ref_rtol) for c in cases}   # rtol and atol 10x tighter
    print(f"# reference: {args.reference} runs per case, default method, rtol {ref_rtol:g}, atol x 0.1", flush=True)
    ref_rows = run_cases([m for c in cases for m in members(refs[c], range(args.reference))],
                         workers=args.workers, progress=True, desc="reference")
    bad = [r for r in ref_rows if not r["ok"]]
    if bad:
        raise SystemExit(f"reference run failed: {bad[0]['error']}")
    ref = {c: stats_of(ref_rows[i * args.reference:(i + 1) * args.reference]) for i, c in enumerate(cases)}

    grid = [(label, keys, rtol, c) for label, keys, rtol in configs for c in cases]
    probes = run_cases([members(spec(c, keys, rtol), [0])[0] for _, keys, rtol, c in grid],
                       workers=args.workers, progress=True, desc="member 0")
    alive = [i for i, r in enumerate(probes) if r["ok"]]
    rest = run_cases([m for i in alive for m in members(spec(grid[i][3], grid[i][1], grid[i][2]),
                                                        range(1, args.ensemble))],
                     workers=args.workers, progress=True, desc="ensembles")
    per = args.ensemble - 1
    rows = []
    for i, (label, keys, rtol, c) in enumerate(grid):
        row = {"method": label, "rtol": rtol, "atol_scale": keys.get("atol_scale", 1.0), "case": c}
        if i in alive:
            j = alive.index(i)
            runs = [probes[i], *rest[j * per:(j + 1) * per]]
            failed = [r for r in runs if not r["ok"]]
            if failed:
                row["status"] = f"{len(failed)}/{len(runs)} {failure_kind(failed[0]['error'])}"
            else:
                se, pct = worst_error(stats_of(runs), ref[c])
                n = len(runs)
                row.update(status="ok", err_se=se, err_pct=pct,
                           cpu=sum(r["cpu"] for r in runs) / n,
                           steps=sum(r["stats"]["steps"] for r in runs) / n,
                           rhs=sum(r["stats"]["n_rhs"] for r in runs) / n,
                           events=sum(r["stats"].get("events", 0) for r in runs) / n)
        else:
            row["status"] = failure_kind(probes[i]["error"])
        rows.append(row)
    return rows, ref


def case_name(c) -> str:
    lub, (h1, h2) = c
    return f"{lub} ({h1:g}, {h2:g})"


def table(rows, ref, budget: float, n_ens: int) -> str:
    out = ["| method | rtol | atol × | case | G.I. error (SE) | G.I. error % | CPU s / case | steps | rhs evals |",
           "|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        head = f"| {r['method']} | {r['rtol']:g} | {r['atol_scale']:g} | {case_name(r['case'])} |"
        if r["status"] == "ok":
            out.append(f"{head} {r['err_se']:.2f} | {r['err_pct']:.2f} | {r['cpu']:.3g} | {r['steps']:.3g} |"
                       f" {r['rhs']:.3g} |")
        else:
            out.append(f"{head} {r['status']} (> {budget:g} s wall) | | | | |" if "budget" in r["status"]
                       else f"{head} {r['status']} | | | | |")
    out.append("")
    out.append(f"| case | reference G.I. 1 (± SE) | reference G.I. 2 (± SE) | 1 SE of a {n_ens}-run ensemble, % |")
    out.append("|---|---:|---:|---:|")
    for c, st in ref.items():
        vals = " | ".join(f"{s.mean:.3f} ± {s.sem:.3f}" for s in st.values())
        out.append(f"| {case_name(c)} | {vals} | {noise_floor_pct(st, n_ens):.2f} |")
    return "\n".join(out)


def noise_floor_pct(ref: dict, n_ens: int) -> float:
    """One combined standard error of an ``n_ens``-run ensemble against ``ref`` ({mesh: EnsembleStats}),
    in % of the reference, worst mesh: errors below it are statistical noise, not the solver's."""
    return max(100.0 * s.std * math.sqrt(1.0 / n_ens + 1.0 / s.n) / abs(s.mean) for s in ref.values())


def plot(rows, ref, n_ens: int, path: Path) -> None:
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    from gearrattle.analysis.plots import GRID_ALPHA, PANEL_HEIGHT, legend_below, new_figure, save_figure
    cases = list(dict.fromkeys(r["case"] for r in rows))
    labels = list(dict.fromkeys(r["method"] for r in rows))
    ncol = min(3, len(cases))
    nrow = math.ceil(len(cases) / ncol)
    fig = new_figure((4.0 * ncol, PANEL_HEIGHT * nrow + 0.8))
    handles = {}
    for k, c in enumerate(cases):
        ax = fig.add_subplot(nrow, ncol, k + 1)
        for j, label in enumerate(labels):
            pts = sorted((r["err_pct"], r["cpu"]) for r in rows
                         if r["case"] == c and r["method"] == label and r["status"] == "ok")
            if pts:
                (h,) = ax.loglog([max(p[0], 1e-3) for p in pts], [p[1] for p in pts], "o-", color=f"C{j}",
                                 label=label)
                handles[label] = h
        h = ax.axvline(noise_floor_pct(ref[c], n_ens), color="0.5", ls="--", lw=1)
        handles["1 SE: statistical floor"] = h
        for axis in (ax.xaxis, ax.yaxis):           # plain numbers on 1-2-5 ticks: the ranges are short
            axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(NullFormatter())
        ax.set_title(case_name(c), fontsize=9)
        ax.set_xlabel("G.I. error, % (worst mesh)")
        ax.set_ylabel("CPU s per case")
        ax.grid(True, which="both", alpha=GRID_ALPHA)
    legend_below(fig, list(handles.values()), list(handles))
    save_figure(fig, path, legend_below=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="starved cases only, ensemble 4, reference 8, t_end 1 s, fewer tolerances, budget 15 s")
    ap.add_argument("--ensemble", type=int, help="runs per ensemble (8; quick 4)")
    ap.add_argument("--reference", type=int, help="runs of the reference (24; quick 8)")
    ap.add_argument("--t-end", type=float, help="simulated seconds per run (3; quick 1)")
    ap.add_argument("--budget", type=float, help="wall seconds per run (120; quick 15)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out-dir", type=Path, default=OUT_DIR)
    args = ap.parse_args(argv)
    for name, full, quick in (("ensemble", 8, 4), ("reference", 24, 8), ("t_end", 3.0, 1.0), ("budget", 120.0, 15.0)):
        if getattr(args, name) is None:
            setattr(args, name, quick if args.quick else full)
    start = machine()
    print(f"# machine at start: {start}", flush=True)
    t0 = time.time()
    rows, ref = run(args)
    end = machine()
    mode = "quick" if args.quick else "full"
    head = (f"Work-precision, {mode}: {MODEL}, {args.t_end:g} s per run, ensembles of {args.ensemble} against "
            f"{args.reference}-run references, budget {args.budget:g} s wall per run, {args.workers} workers, "
            f"{time.time() - t0:.0f} s wall in all.\nMachine at start: {start}.\nMachine at end: {end}.\n")
    text = head + "\n" + table(rows, ref, args.budget, args.ensemble) + "\n"
    print(text)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    (args.out_dir / "work_precision.md").write_text(text)
    plot(rows, ref, args.ensemble, args.out_dir / "work_precision.png")
    print(f"# wrote {args.out_dir / 'work_precision.md'} and work_precision.png", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
