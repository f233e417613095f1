"""``gearrattle export-fmu`` and ``gearrattle cosim``: the command lines of gearrattle.fmu_export.

``--set COMP.PARAM=VALUE [UNIT]`` means what it means for ``gearrattle simulate`` (gearrattle.cli):
a bare number is SI, a unit is converted to the parameter's own, a structural or unknown name is
refused with where to change it."""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

from .fmu_export.pairing import KEEP_CHOICES
from .cli import ArgumentParser, _load_model, _parse_set, _si_overrides, check_output, positive_int, run_command

__all__ = ["build_cosim_parser", "build_export_parser", "cosim_main", "export_main", "set_values"]

SET_HELP = "override a runtime parameter: a number in SI, or a number and a unit (\"clutch.H_1=0.2 N*m\")"


def set_values(model, items) -> dict[str, float]:
    """The --set items of ``model`` (a model file or shipped name) as SI runtime parameters."""
    raw = _parse_set(items)
    if not any(unit for _, unit in raw.values()):
        return {k: v for k, (v, _) in raw.items()}
    return _si_overrides(_load_model(model), raw)


def _add_model_options(ap: argparse.ArgumentParser, model_help: str, *, cut_default, cut_help: str, keep_help: str,
                       optional: bool = False) -> None:
    """The options export-fmu and cosim share: the model, where it is cut and which side keeps the
    cut component, its preset and --set overrides."""
    ap.add_argument("model", nargs="?" if optional else None, help=model_help)
    ap.add_argument("--cut", default=cut_default, help=cut_help)
    ap.add_argument("--keep", choices=KEEP_CHOICES, default="auto", help=keep_help)
    ap.add_argument("--stick", choices=("smooth", "joined"), default="smooth",
                    help="a stick/slip clutch kept with the heavier body (--keep a for paper_idle): smooth (default, "
                         "the smoothed law) or joined (exact stick phases, the stuck inertia handed across the cut; "
                         "experimental)")
    ap.add_argument("--preset", default=None, help="parameter preset of the model file (e.g. starved, full)")
    ap.add_argument("--set", action="append", metavar="COMP.PARAM=VALUE", help=SET_HELP)


# ----------------------------------------------------------------------------------------------
# export-fmu

def build_export_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(
        prog="gearrattle export-fmu",
        description="Export a model (or one part of it, cut at a compliant component) as a standalone "
                    "FMI 2.0 FMU (Model Exchange + Co-Simulation, linux64 binary + sources).",
        epilog="example: gearrattle export-fmu models/paper_idle.toml --out Gearbox.fmu --cut clutch "
               "--side gearbox --preset full")
    _add_model_options(ap, "model file (TOML) or the name of a shipped model, e.g. paper_idle",
                       cut_default=None, cut_help="cut at this compliant component (e.g. clutch) or connection "
                                                  "'comp.port--comp.port'",
                       keep_help="with --cut at a component: which side keeps it: auto (default: the side on "
                                 "which a stick/slip clutch keeps exact stick phases, for paper_idle the gearbox), "
                                 "a (the side of its flange_a) or b (of its flange_b)")
    ap.add_argument("--out", required=True, help="the .fmu file to write")
    ap.add_argument("--side", default="gearbox", help="with --cut: the part to export, gearbox or engine "
                                                      "(default gearbox)")
    ap.add_argument("--formulation", choices=("smooth", "stickslip"), default=None, help="clutch friction law")
    ap.add_argument("--model-identifier", default=None, help="C identifier of the FMU (default: the model name)")
    ap.add_argument("--cs-method", choices=("dopri5", "rodas4"), default=None,
                    help="Co-Simulation integrator (default: rodas4 for the smooth clutch law, else dopri5)")
    ap.add_argument("--pairing", default=None, metavar="FILE.json",
                    help="with --cut: write the pairing table (which output feeds which input) as JSON")
    ap.add_argument("--platforms", default=None, metavar="LIST",
                    help="binaries to build, comma-separated: linux64, win64, darwin64 (default: this "
                         "machine's; the others need `pip install ziglang`)")
    return ap


def _main(parser: argparse.ArgumentParser, command, argv) -> int:
    """Parse ``argv`` (default: sys.argv[1:]) and run ``command(args)`` under gearrattle.cli's exit codes."""
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as e:        # --help (0) or a usage error (2, one line)
        return int(e.code or 0)
    return run_command(parser.prog, command, args)


def export_main(argv=None) -> int:
    """`gearrattle export-fmu ...`; exit 0 ok, 2 user error or compiler problem (one line)."""
    return _main(build_export_parser(), _export_command, argv)


def _export_command(args) -> int:
    from .fmu_export.errors import ExportError
    if args.cut is None and args.side != "gearbox":
        raise ExportError("--side needs --cut")
    if args.pairing and args.cut is None:
        raise ExportError("--pairing needs --cut")
    if not args.out.endswith(".fmu"):
        raise ExportError(f"--out {args.out!r}: the file name must end in .fmu")
    check_output(args.pairing, "--pairing")
    from .fmu_export.export import export_fmu         # after the checks: a usage error answers at once
    path, cut = export_fmu(args.model, args.out, preset=args.preset, parameters=set_values(args.model, args.set),
                           cut=args.cut, side=args.side, keep=args.keep, stick=args.stick,
                           model_identifier=args.model_identifier, cs_method=args.cs_method,
                           formulation=args.formulation, return_cut=True, progress=True,
                           platforms=None if args.platforms is None else
                           [p.strip() for p in args.platforms.split(",") if p.strip()])
    print(f"wrote {path}")
    if cut is not None:
        print(cut.describe())
        if args.pairing:
            from .fmu_export.pairing import cut_file_text
            Path(args.pairing).write_text(cut_file_text(cut.pairing, cut.analysis_roles()))
            print(f"pairing table written to {args.pairing}")
    return 0


# ----------------------------------------------------------------------------------------------
# cosim

def build_cosim_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(
        prog="gearrattle cosim",
        description="Co-simulate the two parts of a cut driveline as FMUs in fmpy (fixed communication step, "
                    "input derivatives). Give a model file (the FMUs are exported first) or --fmus + --pairing.",
        epilog="examples:\n  gearrattle cosim models/paper_idle.toml --cut clutch --t-end 3 --step 1e-4 --ensemble 8 "
               "--compare\n  gearrattle cosim --fmus Engine.fmu Gearbox.fmu --pairing pairing.json --t-end 3",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_model_options(ap, "model file (TOML) or shipped model name (exports the two FMUs)", optional=True,
                       cut_default="clutch", cut_help="component or connection to cut at (default clutch)",
                       keep_help="which side keeps the cut component: auto (default) = the side on which a "
                                 "stick/slip clutch keeps exact stick phases (for paper_idle b), a = its flange_a side "
                                 "(the engine keeps the clutch, smoothed), b = its flange_b side (the gearbox keeps "
                                 "the clutch with exact stick phases and receives the flywheel's motion)")
    ap.add_argument("--fmus", nargs=2, metavar=("ENGINE_FMU", "GEARBOX_FMU"), help="use these FMUs instead of a model")
    ap.add_argument("--pairing", default=None, help="with --fmus: the pairing JSON written by export-fmu --pairing")
    ap.add_argument("--t-end", type=float, default=None, help="simulated time [s] (default: the model's, or 3 s)")
    ap.add_argument("--step", type=float, default=1e-4,
                    help="communication step [s] (default 1e-4: converged with the linearized clutch interface and "
                         "the default 2 corrector passes, see benchmarks/bench_fmu.py)")
    ap.add_argument("--tolerance", type=float, default=None, help="relative tolerance of the FMUs (default 1e-6)")
    ap.add_argument("--no-input-derivatives", action="store_true",
                    help="hand over a staircase, not ramps (implies --plain-interface)")
    ap.add_argument("--plain-interface", action="store_true",
                    help="exchange only torque and motion (no linearization of the cut element; the baseline)")
    ap.add_argument("--scheme", choices=("consistent", "jacobi"), default="consistent", help="master algorithm")
    ap.add_argument("--iterations", type=int, default=2,
                    help="corrector passes per step with FMU-state rollback (default 2; 0 = explicit)")
    ap.add_argument("--refine", type=positive_int, default=1,
                    help="split a step into this many when the linearization's stiffness/damping jumps over it "
                         "(a clutch stage change; default 1 = never)")
    ap.add_argument("--ensemble", type=positive_int, default=1, help="runs from starts perturbed by 1e-9 rad (model only)")
    ap.add_argument("--compare", action="store_true", help="also run the monolithic model in-process (model only)")
    ap.add_argument("--fmu-dir", default=None, help="keep the exported FMUs (and the SSP) in this folder")
    ap.add_argument("--ssp", default=None, metavar="FILE.ssp", help="also write an SSP 1.0 package of the system")
    ap.add_argument("--out", default=None, help="write the sampled signals (first run) to this .npz")
    ap.add_argument("--max-wall", type=float, default=0.0, help="wall-time budget per run [s] (0 = none)")
    ap.add_argument("--json", action="store_true",
                    help="print one JSON line on stdout (gear_index, stuck_fraction: share of the window's samples "
                         "with |slip speed| < 1e-3 rad/s at the cut, their standard errors, each run's; with --compare "
                         "the same under \"monolithic\"); the other lines go to stderr")
    return ap


def cosim_main(argv=None) -> int:
    """`gearrattle cosim ...`: 0 ok, 2 user error or compiler problem (one line), 3 co-simulation failed."""
    return _main(build_cosim_parser(), _cosim_command, argv)


def _check_cosim_arguments(args) -> None:
    """The combinations of options that cannot work, before anything is loaded (one line, exit 2)."""
    from .fmu_export.errors import CosimUserError
    if (args.model is None) == (args.fmus is None):
        raise CosimUserError("give either a model file or --fmus ENGINE_FMU GEARBOX_FMU (with --pairing)")
    if args.fmus:
        if not args.pairing:
            raise CosimUserError("--fmus needs --pairing FILE.json (from gearrattle export-fmu --cut ... --pairing)")
        if args.ensemble > 1 or args.compare or args.preset or args.set:
            raise CosimUserError("--ensemble, --compare, --preset and --set need a model file, not --fmus")


def _cosim_command(args) -> int:
    _check_cosim_arguments(args)
    check_output(args.out, "--out")
    from .fmu_export.cosim import cosim_fmus, cosim_info, stuck_fraction_of
    from .fmu_export.pairing import load_cut_file, plain_pairing
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print     # --json: stdout is the JSON line
    tmp = None
    try:
        params = set_values(args.model, args.set) if args.model is not None else {}
        plain = args.plain_interface or args.no_input_derivatives
        if args.fmus:
            fmus = {"engine": args.fmus[0], "gearbox": args.fmus[1]}
            pairing, info = load_cut_file(args.pairing)
            if not info:
                say(f"note: {args.pairing} declares no analysis roles (a pairing file from an older export-fmu): "
                    f"no gear index or stuck fraction")
            if plain:
                pairing = plain_pairing(pairing)
            t_end = 3.0 if args.t_end is None else args.t_end
            starts, sim, cut = [None], None, None
        else:
            from .fmu_export.export import export_cut_fmus
            d = Path(args.fmu_dir) if args.fmu_dir else Path(tempfile.mkdtemp(prefix="gr_cosim_"))
            if not args.fmu_dir:
                tmp = d
            fmus, cut, sim = export_cut_fmus(args.model, d, cut=args.cut, keep=args.keep, stick=args.stick,
                                             preset=args.preset,
                                             parameters=params, progress=True)
            pairing = plain_pairing(cut.pairing) if plain else cut.pairing
            exp = cut.mono.info.get("experiment", {})
            t_end = float(exp.get("t_end", 3.0)) if args.t_end is None else args.t_end
            info = cosim_info(cut)
            starts = [cut.start_values(x, linearized=not plain) for x in sim.perturbed_starts(args.ensemble, seed=1)]
            say(cut.describe())
        if args.ssp:
            from .fmu_export.ssp import write_ssp
            write_ssp(args.ssp, fmus, pairing, stop_time=t_end, step_size=args.step)
            say(f"SSP written to {args.ssp}")
        runs, first = [], None
        for i, sv in enumerate(starts):
            res = cosim_fmus(fmus, pairing, t_end, args.step, start_values=sv, tolerance=args.tolerance,
                             input_derivatives=not args.no_input_derivatives, scheme=args.scheme,
                             iterations=args.iterations, progress=True, info=info, max_wall=args.max_wall,
                             refine=args.refine)
            first = first or res
            runs.append({"gear_index": res.gear_indices(), "stuck_fraction": stuck_fraction_of(res)})
            wall, refined = res.stats["wall"], res.stats["refined_steps"]
            say(f"run {i}: {t_end:g} s in {wall:.2f} s ({wall / t_end:.2f} s per simulated s"
                + (f", {refined} steps refined" if refined else "") + "): " + _run_line(runs[-1]))
        cosim_summary = _summary(runs)
        if len(runs) > 1:
            say(_summary_lines("co-simulation", cosim_summary))
        report = {"t_end": t_end, "step": args.step, **cosim_summary}
        if args.compare:
            mono = _monolithic(args, params, t_end, max(2, args.ensemble), cut)
            report["monolithic"] = mono
            say(_summary_lines("monolithic", mono, cosim_summary if len(runs) > 1 else None))
        if args.out:
            first.to_npz(args.out)
            say(f"signals written to {args.out}")
        if args.json:
            print(json.dumps(report, allow_nan=False, default=_json_number))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _json_number(x):
    return float(x)


def _run_line(run: dict) -> str:
    parts = [f"G.I. {m} {v:.3f}" for m, v in run["gear_index"].items()]
    if run["stuck_fraction"] is not None:
        parts.append(f"stuck {100 * run['stuck_fraction']:.2f} % of the samples")
    return ", ".join(parts) or "(no analysis roles)"


def _finite(x):
    """A statistic for JSON: NaN (a standard error of one run) becomes null."""
    return None if x is None or not math.isfinite(x) else float(x)


def _summary(runs: list[dict]) -> dict:
    """Ensemble mean and standard error of the gear indices and of the stuck fraction, and every run's."""
    from .analysis.rattle import ensemble_stats
    gi = {m: ensemble_stats([r["gear_index"][m] for r in runs]) for m in runs[0]["gear_index"]}
    fractions = [r["stuck_fraction"] for r in runs if r["stuck_fraction"] is not None]
    sf = ensemble_stats(fractions) if fractions else None
    return {"n": len(runs), "gear_index": {m: s.mean for m, s in gi.items()},
            "gear_index_sem": {m: _finite(s.sem) for m, s in gi.items()},
            "stuck_fraction": None if sf is None else sf.mean,
            "stuck_fraction_sem": None if sf is None else _finite(sf.sem), "runs": runs}


def _summary_lines(label: str, s: dict, other: dict | None = None) -> str:
    lines = []
    for m, v in s["gear_index"].items():
        line = f"  {label} G.I. {m}: {v:.3f} ± {_fmt(s['gear_index_sem'][m])} (mean ± s.e., n = {s['n']})"
        if other is not None:
            line += _difference(other["gear_index"][m], other["gear_index_sem"][m], v, s["gear_index_sem"][m])
        lines.append(line)
    if s["stuck_fraction"] is not None:
        line = (f"  {label} stuck fraction: {100 * s['stuck_fraction']:.2f} ± "
                f"{_fmt(s['stuck_fraction_sem'], 100)} % (|slip speed| < 1e-3 rad/s)")
        if other is not None and other["stuck_fraction"] is not None:
            line += _difference(other["stuck_fraction"], other["stuck_fraction_sem"], s["stuck_fraction"],
                                s["stuck_fraction_sem"])
        lines.append(line)
    return "\n".join(lines)


def _fmt(sem, scale: float = 1.0) -> str:
    return "nan" if sem is None else f"{scale * sem:.3f}"


def _difference(a, sa, b, sb) -> str:
    """The co-simulation's mean a minus the monolithic b, in combined standard errors."""
    if sa is None or sb is None or math.hypot(sa, sb) == 0:
        return f"; difference {a - b:+.4g}"
    return f"; difference {a - b:+.4g} = {(a - b) / math.hypot(sa, sb):+.2f} combined s.e."


def _monolithic(args, params, t_end: float, n: int, cut) -> dict:
    """The monolithic model's ensemble (in-process, starts perturbed as the co-simulation's): the same
    summary, the stuck fraction from the slip speed of the element at the cut."""
    from .analysis.rattle import stuck_fraction
    from .runs.runner import run_ensemble
    from .simulation import Simulation
    mono = Simulation(args.model, preset=args.preset, parameters=params)
    slip = f"{cut.element}.w_rel" if cut.analysis_roles().get("friction") else None
    _, rows = run_ensemble(mono.system, mono.p, n, keep="none", t_end=t_end, histories=[slip] if slip else [])
    runs = [{"gear_index": r["gi"],
             "stuck_fraction": stuck_fraction(r["histories"][slip]) if slip else None} for r in rows]
    return _summary(runs)
