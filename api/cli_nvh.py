"""``gearrattle modes``, ``gearrattle campbell``, ``gearrattle frf`` and ``gearrattle plot``: the NVH command lines
(gearrattle.analysis.modes, gearrattle.analysis.frf, gearrattle.analysis.plots).  ``--preset`` and ``--set`` mean what they mean for ``gearrattle simulate``."""
from __future__ import annotations

import json

from .cli import ArgumentParser, _configured_simulation, check_output, run_command

__all__ = ["build_modes_parser", "modes_main", "build_plot_parser", "plot_main", "plot_signals",
           "build_campbell_parser", "campbell_main", "check_plot_options", "build_frf_parser", "frf_main",
           "energy_lines", "build_runup_parser", "runup_main", "build_draw_parser", "draw_main"]

SET_HELP = "override a runtime parameter: a number in SI, or a number and a unit (\"clutch.k_c1=0.1 N*m/deg\")"


def _add_model_options(ap) -> None:
    ap.add_argument("model", help="model file (TOML), or the name of a shipped model, e.g. paper_idle")
    ap.add_argument("--preset", default=None, help="parameter preset of the model file (e.g. starved, full)")
    ap.add_argument("--set", action="append", metavar="COMP.PARAM=VALUE", help=SET_HELP)
    ap.add_argument("--formulation", choices=("smooth", "stickslip"), default=None, help="clutch friction law")


def _add_linearisation_options(ap) -> None:
    """The operating point of gearrattle.analysis.modes.operating_point."""
    ap.add_argument("--contact", choices=("drive", "open"), default="drive",
                    help="meshes held on the drive flank (default) or open in the middle of the backlash")
    ap.add_argument("--stage", type=int, choices=(1, 2), default=1,
                    help="clutch stage linearised about (default 1: inside the transition angle)")


# ----------------------------------------------------------------------------------------------
# modes

def build_modes_parser() -> ArgumentParser:
    ap = ArgumentParser(
        prog="gearrattle modes",
        description="Natural frequencies, damping ratios and mode shapes, linearised about the start state at "
                    "idle speed (the system's own Jacobian, averaged over the mesh stiffness cycle; frictions "
                    "slipping; rigid-body and overdamped eigenvalues left out).",
        epilog="example: gearrattle modes paper_idle --contact open --json")
    _add_model_options(ap)
    _add_linearisation_options(ap)
    ap.add_argument("--json", action="store_true",
                    help='print one JSON line ("frequencies_hz" ascending, "damping_ratios", "shapes") '
                         'instead of the table')
    return ap


def cmd_modes(args) -> int:
    from .analysis.modes import linear_modes
    sim = _configured_simulation(args)
    lin = linear_modes(sim.system, sim.p, contact=args.contact, stage=args.stage)
    print(json.dumps(lin.to_json()) if args.json else lin.table())
    return 0


def modes_main(argv=None) -> int:
    ap = build_modes_parser()
    return run_command("gearrattle modes", lambda: cmd_modes(ap.parse_args(argv)))


# ----------------------------------------------------------------------------------------------
# plots of one run: gearrattle simulate --plot, gearrattle plot

def signal_list(text: str | None) -> list[str] | None:
    """--signals a,b,... -> the names (None: the default signals)."""
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        from .components.errors import UserError
        raise UserError(f"--signals {text!r}: give signal names separated by commas, e.g. mesh1.s,flywheel.w")
    return names


def plot_signals(result, path, signals_text: str | None = None) -> None:
    """The figure of ``result`` (gearrattle.analysis.plots.plot_result) written to ``path``."""
    from .analysis.plots import plot_result
    plot_result(result, signal_list(signals_text), path)


def check_plot_options(path, signals_text, system=None, option: str = "--plot") -> None:
    """The figure file and --signals (names of ``system``'s states and outputs, when given) refused
    before the work when they cannot be honoured."""
    from .analysis.plots import check_figure_path
    from .components.errors import UnknownNameError
    check_output(path, option)
    check_figure_path(path)
    names = signal_list(signals_text) or []
    if system is not None:
        known = set(system.state_names) | set(system.output_names)
        unknown = [n for n in names if n not in known]
        if unknown:
            raise UnknownNameError(f"--signals: {system.name} has no signal {unknown[0]!r} "
                                   f"(gearrattle info MODEL --outputs lists them)")


def build_plot_parser() -> ArgumentParser:
    ap = ArgumentParser(
        prog="gearrattle plot",
        description="Time histories of a saved run (gearrattle simulate --out RUN.npz): one panel per signal, "
                    "units on the axes, each mesh's flanks at ±b from the run's parameters.",
        epilog="example: gearrattle plot run.npz --out run.png --signals mesh1.s,mesh2.s,flywheel.w")
    ap.add_argument("result", help="a result file written by gearrattle simulate --out (.npz)")
    ap.add_argument("--out", required=True, help="the figure to write (.png, .svg or .pdf)")
    ap.add_argument("--signals", default=None, metavar="A,B,...",
                    help="signals to plot, comma separated (default: each mesh's s)")
    ap.add_argument("--energy", action="store_true",
                    help="plot the energy budget instead (a run of gearrattle simulate --energy): input work, "
                         "parametric work, each loss, the stored change")
    return ap


def energy_lines(result) -> list[str]:
    """The energy budget of ``result`` (gearrattle.analysis.energy), one line per term."""
    from .analysis.energy import energy_budget
    b = energy_budget(result)
    lines = [f"  energy over {b.t_end:g} s: input work {b.input_work:.6g} J, stored change {b.stored_change:.6g} J"]
    lines += [f"    parametric work {n}: {e:+.4g} J" for n, e in b.parametric.items()]
    lines += [f"    loss {n}: {e:.4g} J" for n, e in b.losses.items()]
    lines.append(f"  balance residual {b.residual:.3g} of the input work "
                 f"({b.residual_without_parametric:.3g} without the parametric work)")
    return lines


def cmd_plot(args) -> int:
    from .results import Result
    check_plot_options(args.out, None if args.energy else args.signals, option="--out")
    result = Result.load(args.result)
    if args.energy:
        from .analysis.energy import energy_budget
        from .analysis.plots import plot_energy_budget
        plot_energy_budget(energy_budget(result), args.out, title=result.layout.name)
    else:
        plot_signals(result, args.out, args.signals)
    print(f"figure written to {args.out}")
    return 0


def plot_main(argv=None) -> int:
    ap = build_plot_parser()
    return run_command("gearrattle plot", lambda: cmd_plot(ap.parse_args(argv)))


# ----------------------------------------------------------------------------------------------
# campbell

def _orders(text: str) -> tuple[float, ...]:
    import argparse
    try:
        orders = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give engine orders separated by commas, e.g. 2,4,6") from None
    if not orders or any(not (0 < o < 1e3) for o in orders):
        raise argparse.ArgumentTypeError(f"{text!r}: engine orders must be above 0 and below 1000")
    return tuple(int(o) if o.is_integer() else o for o in orders)


def build_campbell_parser() -> ArgumentParser:
    from .cli import positive_int
    ap = ArgumentParser(
        prog="gearrattle campbell",
        description="Campbell diagram: the natural frequencies of gearrattle modes against engine speed (the "
                    "reference speed w0, every body at its mean speed), the engine orders as lines, their "
                    "crossings marked.",
        epilog="example: gearrattle campbell paper_idle --out campbell.png --from 200 --to 3000")
    _add_model_options(ap)
    ap.add_argument("--out", required=True, help="the figure to write (.png, .svg or .pdf)")
    ap.add_argument("--from", dest="n_from", type=float, default=200.0, help="lowest engine speed [rev/min] (default 200)")
    ap.add_argument("--to", dest="n_to", type=float, default=3000.0, help="highest engine speed [rev/min] (default 3000)")
    ap.add_argument("--speeds", type=positive_int, default=57, help="speeds linearised at (default 57: every 50 rev/min)")
    ap.add_argument("--orders", type=_orders, default=(2, 4, 6), help="engine orders drawn (default 2,4,6)")
    _add_linearisation_options(ap)
    ap.add_argument("--json", action="store_true",
                    help='also print one JSON line ("speeds_rpm", "frequencies_hz" per speed, "crossings")')
    return ap


def cmd_campbell(args) -> int:
    import numpy as np
    from .analysis.modes import campbell
    from .analysis.plots import plot_campbell
    from .components.errors import UserError
    check_plot_options(args.out, None, option="--out")
    if not 0 < args.n_from < args.n_to < 1e5 or args.speeds < 2:
        raise UserError(f"--from {args.n_from:g} --to {args.n_to:g} --speeds {args.speeds}: need "
                        f"0 < from < to < 100000 rev/min and at least 2 speeds")
    sim = _configured_simulation(args)
    c = campbell(sim.system, sim.p, np.linspace(args.n_from, args.n_to, args.speeds), orders=args.orders,
                 contact=args.contact, stage=args.stage)
    plot_campbell(c.speeds_rpm, c.frequencies_hz, c.orders, c.crossings, args.out,
                  title=f"{c.model}: meshes {args.contact}, clutch stage {args.stage}")
    for x in c.crossings:
        print(f"order {x['order']:g} crosses mode {x['mode']} ({x['frequency_hz']:.4g} Hz) at {x['speed_rpm']:.0f} rev/min")
    print(f"figure written to {args.out}")
    if args.json:
        print(json.dumps(c.to_json()))
    return 0


def campbell_main(argv=None) -> int:
    ap = build_campbell_parser()
    return run_command("gearrattle campbell", lambda: cmd_campbell(ap.parse_args(argv)))



# ----------------------------------------------------------------------------------------------
# frf

def build_frf_parser() -> ArgumentParser:
    from .cli import positive_int
    ap = ArgumentParser(
        prog="gearrattle frf",
        description="Frequency response from the engine excitation (the model's torque source with engine orders, "
                    "per N*m, or its imposed motion, per rad/s) to each mesh's line-of-action displacement s and "
                    "relative acceleration, from the linearisation of gearrattle modes.",
        epilog="example: gearrattle frf paper_idle --fmin 1 --fmax 3000 --plot frf.png")
    _add_model_options(ap)
    _add_linearisation_options(ap)
    ap.add_argument("--fmin", type=float, default=None, help="lowest frequency [Hz] (default: a tenth of the lowest mode, at most 1)")
    ap.add_argument("--fmax", type=float, default=None, help="highest frequency [Hz] (default: 1.5 times the highest mode)")
    ap.add_argument("--points", type=positive_int, default=2000, help="log-spaced frequencies (default 2000)")
    ap.add_argument("--plot", default=None, metavar="FILE.png", help="write the figure (.png, .svg or .pdf)")
    ap.add_argument("--json", action="store_true",
                    help='print one JSON line ("frequencies_hz", "input_unit", per mesh "s_magnitude" [m per input '
                         'unit], "a_magnitude" [m/s^2 per unit], "peaks_hz"; "modes_hz") instead of the table')
    return ap


def _frf_grid(args, modes_hz):
    import numpy as np
    from .analysis.frf import MAX_FREQUENCIES, default_grid
    from .components.errors import UserError
    auto = default_grid(modes_hz)
    lo = auto[0] if args.fmin is None else args.fmin
    hi = auto[-1] if args.fmax is None else args.fmax
    if not (0 < lo < hi < 1e7) or args.points < 2 or args.points > MAX_FREQUENCIES:
        raise UserError(f"--fmin {lo:g} --fmax {hi:g} --points {args.points}: need 0 < fmin < fmax < 1e7 Hz "
                        f"and 2 to {MAX_FREQUENCIES} points")
    return np.geomspace(lo, hi, args.points)


def cmd_frf(args) -> int:
    from .analysis.frf import excitation_source, frequency_response
    from .analysis.modes import linear_modes
    if args.plot is not None:
        check_plot_options(args.plot, None)
    sim = _configured_simulation(args)
    source, kind = excitation_source(sim.model)
    modes = linear_modes(sim.system, sim.p, contact=args.contact, stage=args.stage).frequencies_hz
    fr = frequency_response(sim.system, sim.p, _frf_grid(args, modes), source=source, kind=kind,
                            contact=args.contact, stage=args.stage)
    what = f"the {kind} of {source} [{fr.input_unit}]"
    if args.plot:
        from .analysis.plots import plot_frf
        plot_frf(fr.frequencies_hz, fr.displacement, fr.modes_hz, args.plot, input_unit=fr.input_unit,
                 title=f"{fr.model}: response to {what}, meshes {args.contact}, clutch stage {args.stage}")
    if args.json:
        print(json.dumps(fr.to_json()))
        return 0
    print(f"{fr.model}: frequency response to {what} ({fr.frequencies_hz[0]:.3g} to "
          f"{fr.frequencies_hz[-1]:.4g} Hz), meshes {args.contact}, clutch stage {args.stage}")
    for mesh, h in fr.displacement.items():
        peaks = ", ".join(f"{f:.4g}" for f in fr.peaks(mesh)) or "none"
        print(f"  {mesh}: max |s| {max(abs(h)) * 1e6:.3g} µm per {fr.input_unit}; peaks at {peaks} Hz")
    print("  natural frequencies: " + ", ".join(f"{f:.4g}" for f in fr.modes_hz) + " Hz")
    if args.plot:
        print(f"  figure written to {args.plot}")
    return 0


def frf_main(argv=None) -> int:
    ap = build_frf_parser()
    return run_command("gearrattle frf", lambda: cmd_frf(ap.parse_args(argv)))



# ----------------------------------------------------------------------------------------------
# runup

def build_runup_parser() -> ArgumentParser:
    ap = ArgumentParser(
        prog="gearrattle runup",
        description="Run-up: the engine speed ramped linearly (the source's own law with its ramp parameter; the "
                    "orders follow the speed), simulated with progress; writes DIR/runup.csv (per window: speed, "
                    "each mesh's G.I., impact rate and order amplitudes of its relative acceleration), "
                    "DIR/waterfall_<mesh>.png, DIR/order_cuts.png and DIR/rattle_vs_speed.png.",
        epilog="example: gearrattle runup paper_idle --from 700 --to 3000 --duration 20 --out runup")
    _add_model_options(ap)
    ap.add_argument("--from", dest="n_from", type=float, default=700.0, help="start speed [rev/min] (default 700)")
    ap.add_argument("--to", dest="n_to", type=float, default=3000.0, help="end speed [rev/min] (default 3000)")
    ap.add_argument("--duration", type=float, default=20.0, help="time of the ramp [s] (default 20)")
    ap.add_argument("--out", required=True, metavar="DIR", help="folder for runup.csv and the figures (made if missing)")
    ap.add_argument("--window", type=float, default=0.2, help="analysis window [s] (default 0.2, half overlapping)")
    ap.add_argument("--orders", type=_orders, default=(2, 4, 6), help="engine orders tracked (default 2,4,6)")
    ap.add_argument("--sample-rate", type=float, default=None, help="samples per second (default: the model's)")
    ap.add_argument("--fmax", type=float, default=None, help="top of the waterfalls [Hz] (default 1.5 x the highest order)")
    ap.add_argument("--method", default="auto", help="solver method (default auto)")
    ap.add_argument("--rtol", type=float, default=1e-6, help="relative tolerance (default 1e-6)")
    return ap


def _runup_folder(path: str):
    from pathlib import Path
    from .components.errors import UserError
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {path}: exists and is not a folder")
    check_output(out / "runup.csv" if out.is_dir() else out, "--out")
    out.mkdir(exist_ok=True)
    return out


def write_table_csv(path, columns, values) -> None:
    """``values`` (rows x columns) as CSV with a header, through a temporary file (never half written)."""
    import os
    import numpy as np
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        np.savetxt(tmp, values, delimiter=",", header=",".join(columns), comments="", fmt="%.9g")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def cmd_runup(args) -> int:
    from .analysis import plots
    from .components.errors import UserError
    from .runs.runup import analyse_meshes, mesh_signals, runup_setup, simulate_runup
    out = _runup_folder(args.out)
    sim = _configured_simulation(args)
    system = sim.system
    setup = runup_setup(system, sim.model, sim.p, args.n_from, args.n_to, args.duration)
    fs = args.sample_rate or system.info.get("experiment", {}).get("sample_rate", 1e4)
    if not (0 < fs <= 1e6) or not (0 < args.window < args.duration):
        raise UserError(f"--sample-rate {fs:g} --window {args.window:g}: need 0 < sample rate <= 1e6 Hz and "
                        f"0 < window < duration")
    record = simulate_runup(system, setup, args.duration, mesh_signals(system), sample_rate=fs, method=args.method,
                            rtol=args.rtol)
    try:
        rows = analyse_meshes(system, setup.p, record, window=args.window, orders=args.orders)
    except ValueError as e:
        raise UserError(f"--window {args.window:g}: {e}") from None
    write_table_csv(out / "runup.csv", *rows.table())
    for mesh in rows.waterfall:
        plots.plot_waterfall(rows, mesh, out / f"waterfall_{mesh}.png", fmax=args.fmax,
                             title=f"{system.name}, {mesh}: s'' over the run-up (orders dashed)")
    plots.plot_order_cuts(rows, out / "order_cuts.png", title=f"{system.name}: order cuts of s''")
    plots.plot_rattle_vs_speed(rows, out / "rattle_vs_speed.png", title=f"{system.name}: rattle over the run-up")
    print(f"{system.name}: run-up of {setup.source} from {args.n_from:g} to {args.n_to:g} rev/min in "
          f"{args.duration:g} s, {len(rows.t_mid)} windows of {args.window:g} s")
    for mesh in rows.waterfall:
        gi = rows.gear_index.get(mesh)
        peak = {k: rows.speed_rpm[int(a.argmax())] for k, a in rows.orders[mesh].items()}
        print(f"  {mesh}: G.I. {gi.min():.3g} to {gi.max():.3g}; " if gi is not None else f"  {mesh}: ", end="")
        print("largest order amplitude at " + ", ".join(f"order {k:g} {n:.0f}" for k, n in peak.items()) + " rev/min")
    print(f"  written to {out}: runup.csv, waterfall_<mesh>.png, order_cuts.png, rattle_vs_speed.png")
    return 0


def runup_main(argv=None) -> int:
    ap = build_runup_parser()
    return run_command("gearrattle runup", lambda: cmd_runup(ap.parse_args(argv)))



# ----------------------------------------------------------------------------------------------
# draw

def build_draw_parser() -> ArgumentParser:
    ap = ArgumentParser(
        prog="gearrattle draw",
        description="The driveline drawn from the model graph: rigid bodies as discs, shafts and springs with their "
                    "dampers, the clutch, gear meshes, the engine torque on the left, drags and inputs to ground; "
                    "each labelled with its name and first parameters.",
        epilog="example: gearrattle draw paper_idle --out paper_idle.svg")
    ap.add_argument("model", help="model file (TOML), or the name of a shipped model, e.g. paper_idle")
    ap.add_argument("--out", required=True, help="the figure to write (.svg, .png or .pdf)")
    return ap


def cmd_draw(args) -> int:
    from .analysis.plots import plot_driveline
    from .analysis.schematic import driveline_schematic
    from .cli import _load_model
    check_plot_options(args.out, None, option="--out")
    schematic = driveline_schematic(_load_model(args.model))
    plot_driveline(schematic, args.out)
    print(f"{schematic.model}: {len(schematic.bodies)} bodies, {len(schematic.links)} compliant elements, "
          f"{len(schematic.attachments)} one-flange elements drawn to {args.out}")
    return 0


def draw_main(argv=None) -> int:
    ap = build_draw_parser()
    return run_command("gearrattle draw", lambda: cmd_draw(ap.parse_args(argv)))
