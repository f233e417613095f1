"""``gearrattle reproduce``: the seed paper's numerical study in one command.

    gearrattle reproduce [--out gearrattle-results/reproduce] [--ensemble 8] [--workers 2] [--quick]

Runs the cases of the paper's study as one resumable sweep (:mod:`gearrattle.runs.sweep`, the case
function :func:`gearrattle.runs.cases.run_case`):

* the Fig. 6 grid H_1 in {0, 0.05, 0.1, 0.15, 0.2} x H_2 in {0, 0.1, 1, 5, 10} N*m, starved and
  full lubrication (Table 4), every case an ensemble of ``--ensemble`` runs (default 8) whose
  starts differ by 1e-9 rad;
* (H_1, H_2) = (0, 0) full-and-cold (mu = 0.5 Pa*s) for Fig. 12;

then writes into ``--out``: the figures (Fig. 6 panels and heat maps, Figs. 7-10 time histories,
Figs. 11-12 spectra, the engine's harmonic content, impact-speed histograms, rattle-power and
impact-rate heat maps), ``report.md`` (reproduced G.I. beside the paper's, the paper's Fig. 6
observations checked against the ensemble spread, the parameters the paper leaves open),
``results.csv`` (one row per case), ``reproduce.sqlite`` (the sweep's results; a rerun with the
same settings skips finished cases) and ``reproduce_sweep.toml`` (the same cases as a sweep file
for ``gearrattle sweep``).  Prints its wall time.

The local pool keeps its worker processes (as ``gearrattle sweep`` does), so each worker assembles
the model once and reuses it for all its cases (:func:`run_case` caches it per process).
``--scheduler tcp://host:port`` runs the cases on a Dask cluster.  Progress (the cases, then the
figures) goes to stderr: a bar on a terminal, plain periodic lines elsewhere (``--no-progress``: none).

Exit status: 0 ok, 2 usage or input error, 3 some cases failed (the report is written with what
there is and names them), 130 interrupted (rerun to resume).
"""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from ..components.errors import UserError

__all__ = ["plan", "FULL", "QUICK", "run_study"]

CASE_FN = "gearrattle.runs.cases:run_case"

#: the paper's study
FULL = {
    "h1s": [0.0, 0.05, 0.1, 0.15, 0.2],
    "h2s": [0.0, 0.1, 1.0, 5.0, 10.0],
    "lubs": ["starved", "full"],
    "extra": [("full_cold", 0.0, 0.0)],
    "ensemble": 8,
    # 2 s runs analysed over [1, 2] s instead of the model's 3 s / [2, 3] s: the 5-minute budget
    # (see WINDOW_NOTE); --t-end 3 --transient 2 gives the model's
    "t_end": 2.0,
    "transient": 1.0,
}

#: why the default runs are 2 s long (measured with the model's 3 s runs, printed in the report)
WINDOW_NOTE = (
    "Runs of 2 s analysed over [1, 2] s (the model file says 3 s and [2, 3] s) to fit the 5-minute budget on "
    "2 cores. Measured on paper_idle with 8 cases (starved and full; (H_1, H_2) = (0, 0), (0.05, 0.1), (0.2, 1), "
    "(0.1, 10)) x 8 runs of 3 s: the ensemble G.I. over [1, 2] s and over [2, 3] s of the same runs agree within "
    "1.5 combined standard errors in all 16 comparisons (|z| 0.0-1.5, mean 0.7, as expected for noise), so a 1 s "
    "transient leaves the statistics unchanged at this ensemble size. `--t-end 3 --transient 2` restores the "
    "longer runs (1.5x the time)."
)
#: a reduced study for tests: both figure cases, three H_2 values (the H_2 trend needs three)
QUICK = {
    "h1s": [0.0, 0.2],
    "h2s": [0.0, 1.0, 10.0],
    "lubs": ["starved", "full"],
    "extra": [("full_cold", 0.0, 0.0)],
    "ensemble": 4,
    "t_end": 1.0,
    "transient": 0.6,
}

H1, H2 = "clutch.H_1", "clutch.H_2"
#: impact detection at sample_rate x this (10 kHz x 10 = 100 kHz)
IMPACT_OVERSAMPLE = 10


# ---------------------------------------------------------------------------------------------
# Plan: the cases as a sweep file
# ---------------------------------------------------------------------------------------------
def plan(presets: dict, cfg: dict) -> list[tuple[str, float, float, dict]]:
    """(lubrication, H_1, H_2, sweep parameters) of every case; the lubrication's preset values are
    written into each case's parameters so that one sweep holds all lubrications."""
    out = []
    seen = set()

    def add(lub, h1, h2):
        key = (lub, float(h1), float(h2))
        if key in seen:
            return
        seen.add(key)
        params = {H1: float(h1), H2: float(h2)}
        params.update({k: float(v) for k, v in sorted(presets[lub].items())})
        out.append((lub, float(h1), float(h2), params))

    for lub in cfg["lubs"]:
        for h2 in cfg["h2s"]:
            for h1 in cfg["h1s"]:
                add(lub, h1, h2)
    for lub, h1, h2 in cfg["extra"]:
        add(lub, h1, h2)
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def write_sweep_file(path: Path, model: Path, options: dict, cases: Sequence[tuple]) -> Path:
    lines = ["# The seed paper's study as a sweep file, written by `gearrattle reproduce`.",
             "# Rerun (or extend) it with: gearrattle sweep <this file> --histories",
             f"model = {_toml_value(str(model.resolve()))}", "", "[options]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in options.items()]
    for lub, h1, h2, params in cases:
        lines += ["", f"[[cases]]  # {lub}, H_1 = {h1:g}, H_2 = {h2:g}"]
        lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in params.items()]
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------------------------
def _write_csv(path: Path, study) -> Path:
    from .report import CaseData  # noqa: F401 - for the type

    first = ["lubrication", "H_1", "H_2", "status"]
    names: list[str] = []
    for c in study.cases:
        for k in c.outputs:
            if k not in names:
                names.append(k)

    def order(k: str):
        for i, pre in enumerate(("gi_", "impact_rate_", "rattle_power_", "impact_energy_", "psd_share_")):
            if k.startswith(pre):
                return (i, k)
        return (9, k)

    names.sort(key=order)
    cols = first + names + ["wall_time", "error", "case_id"]
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for c in study.cases:
            w.writerow([c.lub, c.h1, c.h2, c.status, *(c.outputs.get(k, "") for k in names),
                        "" if not math.isfinite(c.wall_time) else round(c.wall_time, 4), c.error or "", c.case_id])
    os.replace(tmp, path)
    return path


def run_study(args, argv_text: str) -> int:
    from ..assembly.model_file import ModelFileError
    from ..runs.assembled import AssembledModel, find_model_file
    from ..runs.cases import equivalent_mass
    from ..runs.executors import cpu_count
    from ..runs.sweep import run_sweep
    from ..runs.sweep_spec import load_sweep
    from .report import Study, make_figures, run_checks, write_markdown
    from .study_data import cases_from_sweep

    t0 = time.perf_counter()
    cfg = dict(QUICK if args.quick else FULL)
    ensemble = args.ensemble or cfg["ensemble"]
    model_path = find_model_file(args.model).resolve()
    sim = AssembledModel(model_path, formulation=args.formulation)
    missing = [p for p in ("starved", "full", "full_cold") if p not in sim.presets]
    if missing:
        raise ModelFileError(f"{model_path}: no preset {missing[0]!r}: the study needs presets starved, full and "
                             f"full_cold (Table 4 and Fig. 12)")
    meshes = list(sim.system.info.get("analysis", {}).get("meshes", []))
    if len(meshes) < 2:
        raise ModelFileError(f"{model_path}: [analysis] meshes must name the two gear pairs of the paper's study")
    exp = sim.system.info.get("experiment", {})
    t_end = float(args.t_end or cfg["t_end"] or exp.get("t_end", 3.0))
    transient = args.transient if args.transient is not None else cfg["transient"]
    transient = float(transient if transient is not None else exp.get("transient", 0.0))
    if args.t_end is not None and args.transient is None and transient >= t_end:
        transient = max(0.0, t_end - 1.0)
    if not (0.0 <= transient < t_end):
        raise UserError(f"--transient {transient:g} s must be >= 0 and before --t-end {t_end:g} s")
    try:  # compile (or find in the cache) once here rather than in every worker at the same time
        from ..solver.compiled_methods import compiled_model
        compiled_model(sim.system)
    except Exception:  # noqa: BLE001 - no compiler: the workers fall back to scipy and say so per case
        pass

    options = {
        "t_end": t_end, "transient": transient, "ensemble": int(ensemble), "perturbation": 1e-9,
        "seed": int(args.seed), "method": args.method, "rtol": float(args.rtol),
        "histories": [f"{m}.s" for m in meshes], "details": True, "psd_bands": [25.0, 50.0],
        "psd_fmax": 1000.0,
        # impacts need ~100 kHz (a tooth contact lasts ~60 us; see gearrattle.runs.cases); the G.I.
        # keeps the paper's 10 kHz samples; no samples (no step clipping) during the transient
        "impact_oversample": IMPACT_OVERSAMPLE, "output_grid": "window",
    }
    if args.formulation:
        options["formulation"] = args.formulation
    cases = plan(sim.presets, cfg)

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create the directory ({exc.strerror or exc})") from None
    results = out / "reproduce.sqlite"
    if args.fresh:
        for p in (results, results.with_name(results.name + "-wal"), results.with_name(results.name + "-shm")):
            if p.exists():
                p.unlink()
        shutil.rmtree(out / "reproduce.histories", ignore_errors=True)
    sweep_file = write_sweep_file(out / "reproduce_sweep.toml", model_path, options, cases)
    spec = load_sweep(sweep_file)
    workers = args.workers or cpu_count()
    progress = not args.no_progress
    try:
        load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover
        load = "?"
    print(f"gearrattle reproduce: {len(cases)} cases x {ensemble} runs of {t_end:g} s "
          f"(window [{transient:g}, {t_end:g}] s) on {workers} worker(s) -> {out}/", file=sys.stderr)
    t_sweep = time.perf_counter()
    # the local pool keeps its workers: each assembles the model once
    res = run_sweep(spec, CASE_FN, results, scheduler=args.scheduler, workers=workers, progress=progress,
                    store_histories=True)
    t_sweep = time.perf_counter() - t_sweep

    t_fig = time.perf_counter()
    data = cases_from_sweep(res, spec, cases)
    p0 = sim.system.p0
    half_b = {m: float(p0[sim.system.index("param", f"{m}.b")]) for m in meshes}
    m_eq = {m: equivalent_mass(sim.system, p0, m) for m in meshes}
    cmd = "gearrattle reproduce " + argv_text if argv_text else "gearrattle reproduce"
    formulation = args.formulation
    if formulation is None:
        formulation = next((c.values.get("formulation") for c in sim.model.components.values()
                            if "formulation" in c.PARAMS), None)
    study = Study(cases=data, meshes=meshes, b=half_b, m_eq=m_eq, options={**options, "formulation": formulation},
                  model_path=model_path, sim=sim, h1s=list(cfg["h1s"]), h2s=list(cfg["h2s"]), command=cmd,
                  quick=bool(args.quick), results_file=results.name, csv_file="results.csv")
    if not args.quick and args.t_end is None and args.transient is None:
        study.notes.append(WINDOW_NOTE)
    csv_path = _write_csv(out / "results.csv", study)
    checks = run_checks(data, meshes)
    figures = make_figures(study, out, progress=progress)
    ok_cases = [c for c in data if c.ok]
    study.timing = {
        "sweep": t_sweep, "cpus": cpu_count(), "workers": workers, "load": load,
        "cpu": sum(c.wall_time for c in ok_cases if math.isfinite(c.wall_time)),
        "cpu_process": sum(float(c.outputs.get("cpu_time", math.nan)) for c in ok_cases),
        "runs": sum(int(c.outputs.get("n_runs", 0)) for c in ok_cases),
        "n_run": res.n_run, "n_skipped": res.n_skipped,
    }
    study.timing["figures"] = time.perf_counter() - t_fig
    study.timing["wall"] = time.perf_counter() - t0
    report = write_markdown(study, checks, figures, out)
    wall = time.perf_counter() - t0
    n_failed = len(study.failed)
    print(f"gearrattle reproduce: {len(ok_cases)} of {len(data)} cases ok ({res.n_skipped} from an earlier run), "
          f"{len(figures)} figures, report {report}, table {csv_path}", file=sys.stderr)
    for ch in checks:
        print(f"  {ch.statement}: {ch.verdict()} ({ch.tally() if ch.n else ch.note})", file=sys.stderr)
    print(f"wall time {wall:.1f} s (cases {t_sweep:.1f} s, figures and report {time.perf_counter() - t_fig:.1f} s)")
    if n_failed:
        for c in study.failed[:5]:
            print(f"  failed: {c.lub}, H_1 = {c.h1:g}, H_2 = {c.h2:g}: {c.error or c.status}", file=sys.stderr)
        return 3
    return 0
