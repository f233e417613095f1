"""The `gearrattle` command line. User mistakes (and compiler problems) give one line on stderr and
exit code 2; a failed solve gives exit code 3 and keeps the partial result (with --out); stdout
closed early (`| head`) ends quietly with exit code 1; any other exception is a bug: one line, exit 1,
the traceback with `gearrattle --debug ...`.  Every subcommand maps exceptions to exit codes through
one table (:data:`ERROR_TABLE`, :func:`run_command`); user errors derive from
:class:`gearrattle.components.errors.UserError`."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from .components.errors import ParameterError, UserError

#: exit codes: user (or user-environment) error, failed solve, stdout closed early (Python's own
#: code for EPIPE), Ctrl-C
EXIT_USER, EXIT_SOLVE, EXIT_BROKEN_PIPE, EXIT_INTERRUPTED = 2, 3, 1, 130


class ArgumentParser(argparse.ArgumentParser):
    """argparse with its usage errors on one line (exit 2)."""

    def error(self, message):
        self.exit(EXIT_USER, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def _integer(text: str, minimum: int, allow_inf: bool, what: str) -> float:
    """argparse type body: an integer >= minimum (or inf where allowed), else one line."""
    if allow_inf and text.strip().lower() in ("inf", "infinity"):
        return math.inf
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer{' (or inf)' if allow_inf else ''}") from None
    if n < minimum:
        raise argparse.ArgumentTypeError(f"must be {what}, got {n}")
    return n


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _integer(text, 1, False, "an integer >= 1")


def workers_count(text: str) -> int:
    """argparse type: a worker count >= 0 (0 or 1: in this process)."""
    return _integer(text, 0, False, "an integer >= 0 (0 or 1: in this process)")


def step_budget(text: str) -> float:
    """argparse type: a step count >= 0, or inf (no budget)."""
    return _integer(text, 0, True, ">= 0 (0: the default budget)")


#: (exception classes as "module:Class", exit code, label, first line only) in match order: the one
#: mapping of exceptions to exit codes of every subcommand.  Compiler problems are the user's
#: environment; their messages' first line says what failed, the rest is compiler output.
ERROR_TABLE = (
    (("gearrattle.solver.base:SolveError",), EXIT_SOLVE, "solve failed", False),
    (("gearrattle.fmu_export.errors:CosimError",), EXIT_SOLVE, "co-simulation failed", False),
    (("gearrattle.fmu_export.errors:FmuBuildError",), EXIT_USER, "building the FMU failed", True),
    (("gearrattle.solver.build:BuildError", "gearrattle.solver.build:CompilerNotFoundError"), EXIT_USER, "error",
     True),
    (("gearrattle.components.errors:UserError", "builtins:OSError"), EXIT_USER, "error", False),
)
#: Any other exception is a bug: exit 1 with one line, the traceback with --debug (or GEARRATTLE_DEBUG=1).
EXIT_INTERNAL = 1
DEBUG = os.environ.get("GEARRATTLE_DEBUG", "") not in ("", "0")


def _loaded_class(ref: str):
    """The class "module:Class" if its module is loaded, else None: an exception of a module that
    was never imported cannot have been raised, so the table imports nothing (fast usage errors)."""
    module, _, name = ref.partition(":")
    return getattr(sys.modules.get(module), name, None)


def _error_table():
    """ERROR_TABLE with the classes of the loaded modules: (classes, exit code, label, first line only)."""
    return tuple((tuple(c for c in map(_loaded_class, refs) if c is not None), code, label, first)
                 for refs, code, label, first in ERROR_TABLE)


def error_message(e: BaseException, first_line: bool = False) -> str:
    """The one line shown for an exception (KeyError's repr quotes removed, OSError as path: reason)."""
    if isinstance(e, KeyError) and e.args:
        msg = str(e.args[0])
    elif isinstance(e, OSError) and e.strerror:
        msg = f"{e.filename}: {e.strerror}" if e.filename is not None else e.strerror
    else:
        msg = str(e)
    if first_line:
        msg = next((ln for ln in msg.splitlines() if ln.strip()), "")
    return " ".join(msg.split()) or type(e).__name__


def report_error(prog: str, e: BaseException) -> int | None:
    """Print the one line for a known exception and return its exit code; None if it is a bug."""
    for classes, code, label, first_line in _error_table():
        if isinstance(e, classes):
            print(f"{prog}: {label}: {error_message(e, first_line)}", file=sys.stderr)
            return code
    return None


def _silence_stdout() -> None:
    """After EPIPE: point stdout at devnull so that the flush at exit does not fail again (Python
    docs, "Note on SIGPIPE")."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def run_command(prog: str, func, *args) -> int:
    """func(*args) -> exit code, with every known error as one line on stderr and its code."""
    try:
        rc = int(func(*args) or 0)
        sys.stdout.flush()
        return rc
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        rc = report_error(prog, e)
        if rc is not None:
            return rc
        if DEBUG:
            raise
        print(f"{prog}: internal error: {type(e).__name__}: {error_message(e, True)} (a bug in gearrattle: "
              f"rerun with --debug for the traceback and report it)", file=sys.stderr)
        return EXIT_INTERNAL


def _parse_set(items) -> dict[str, tuple[float, str | None]]:
    """--set component.parameter=VALUE [UNIT] items -> {name: (number, unit or None)}; a bare number
    is SI.  One-line ValueError otherwise."""
    out = {}
    for it in items or []:
        key, sep, val = it.partition("=")
        if not sep or not key.strip():
            raise UserError(f"--set {it!r}: write component.parameter=value [unit], e.g. clutch.H_1=0.2 N*m")
        number, _, unit = val.strip().partition(" ")
        try:
            v = float(number)
        except ValueError:
            raise UserError(f"--set {it!r}: value {val!r} is not a number (with an optional unit)") from None
        if not math.isfinite(v):
            raise UserError(f"--set {it!r}: value must be finite")
        out[key.strip()] = (v, unit.strip() or None)
    return out


def _override_error(model, key: str) -> ValueError:
    """Why ``key`` of a declared Model cannot be set at run time (System.configure's message)."""
    from .system.numeric import parameter_table, refusal
    return ParameterError(refusal(parameter_table(model.components.values()), key, model.source or model.name))


def _runtime_units(model) -> dict[str, str]:
    """{name: SI unit} of the runtime parameters of a declared Model."""
    units = {n: u for c in model.components.values() for n, _, u, _ in c.runtime_parameters()}
    return {"w0": "rad/s", **units}


def _si_values(raw: dict, units: dict[str, str], refuse) -> dict[str, float]:
    """--set values in SI: a unit is converted to the parameter's own unit (one line if its
    dimension differs); a name that is not a runtime parameter gets ``refuse(name)`` raised."""
    from .components.units import UnitError, to_si
    out = {}
    for key, (v, unit) in raw.items():
        if key not in units:
            raise refuse(key)
        if unit is not None:
            try:
                v = to_si(v, unit, units[key] if units[key] not in ("", "-") else "1")
            except UnitError as e:
                raise UserError(f"--set {key}: {e} (the unit of {key})") from None
        out[key] = v
    return out


def _si_overrides(model, raw: dict) -> dict[str, float]:
    """--set values in SI for a declared Model (unknown and structural names refused)."""
    return _si_values(raw, _runtime_units(model), lambda key: _override_error(model, key))


def _configured_simulation(args, **kwargs):
    """The Simulation of args.model with --preset, --set and --formulation (checked by
    System.configure).  --set values without a unit go straight to Simulation; with a unit, the
    parameters' units come from the assembled system (a warm start: no sympy)."""
    from .simulation import Simulation
    raw = _parse_set(getattr(args, "set", None))

    def simulation(parameters=None):
        return Simulation(args.model, preset=args.preset, parameters=parameters, formulation=args.formulation,
                          **kwargs)
    si = {k: v for k, (v, _) in raw.items()}
    if any(unit for _, unit in raw.values()):
        sim = simulation()
        system = sim.system
        si = _si_values(raw, dict(zip(system.param_names, system.param_units)),
                        lambda key: ParameterError(system.refusal(key, sim.source)))
    return simulation(si)


def _load_model(ref):
    from .assembly.model_file import load_model
    from .simulation import find_model_file
    return load_model(find_model_file(ref))[0]


def check_output(path, option: str) -> None:
    """Refuse an output file that cannot be written before the work, not after it."""
    if path is None:
        return
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise UserError(f"{option} {path}: is a directory")
    if not folder.is_dir():
        raise UserError(f"{option} {path}: {folder} is not an existing folder")
    if not os.access(folder, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UserError(f"{option} {path}: not writable")


def _check_transient(transient, t_end, system) -> None:
    """--transient must leave a window before the end of the run (one line, before the solve)."""
    if transient is None:
        return
    t_end = system.info.get("experiment", {}).get("t_end", 1.0) if t_end is None else t_end
    if not 0 <= transient < t_end:
        raise UserError(f"--transient {transient:g}: must be >= 0 and below the simulated time ({t_end:g} s)")


def _solve(sim, args, opts):
    """One run, or an ensemble (every member under the same budgets, in parallel on --workers):
    (the first member's result, {mesh: EnsembleStats} or None)."""
    if args.ensemble > 1:
        stats, (first,) = sim.ensemble(args.ensemble, t_end=args.t_end, transient=args.transient,
                                       workers=args.workers, results="first", **opts)
        return first, stats
    return sim.solve(args.t_end, **opts), None


def _stats_json(s) -> dict:
    """EnsembleStats as JSON fields (NaN, for n = 1, as null)."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in (("mean", s.mean), ("sem", s.sem), ("std", s.std), ("n", s.n))}


def _simulate_json(res, ens, transient, energy: bool = False) -> str:
    st = res.stats
    out = {"gear_index": res.gear_indices(start=transient),
           "stats": {k: v for k, v in st.items() if isinstance(v, (int, float, str))}}
    if ens is not None:
        out["gear_index"] = {m: s.mean for m, s in ens.items()}
        out["ensemble"] = {m: _stats_json(s) for m, s in ens.items()}
    if transient is not None:
        out["transient"] = transient
    if energy:
        from .analysis.energy import energy_budget
        out.update(energy_budget(res).to_json())
    return json.dumps(out)


def cmd_simulate(args):
    from .results import Result
    from .solver import SolveError
    check_output(args.out, "--out")
    sim = _configured_simulation(args, energy=args.energy)
    if args.plot is not None:
        from .cli_nvh import check_plot_options
        check_plot_options(args.plot, args.signals, sim.system)
    _check_transient(args.transient, args.t_end, sim.system)
    t0 = time.perf_counter()
    try:
        opts = dict(method=args.method, rtol=args.rtol, max_wall=args.max_wall, max_steps=args.max_steps)
        res, ens = _solve(sim, args, opts)
    except SolveError as e:
        if args.out and e.result is not None:
            Result.of(e.result).to_npz(args.out)
            print(f"partial result ({len(e.result.t)} samples) written to {args.out}", file=sys.stderr)
        raise
    wall = time.perf_counter() - t0
    st = res.stats
    print(f"{sim.system.name}: {res.t[-1]:g} s simulated by {res.method} in {wall:.2f} s "
          f"({st.get('steps', 0)} steps, {st.get('events', 0)} events)")
    if ens is not None:
        for m, s in ens.items():
            print(f"  G.I. {m}: {s.mean:.3f} ± {s.sem:.3f} (mean ± s.e., n = {s.n})")
    else:
        for m, g in res.gear_indices(start=args.transient).items():
            print(f"  G.I. {m}: {g:.3f}")
    if args.energy:
        from .cli_nvh import energy_lines
        print("\n".join(energy_lines(res)))
    if args.out:
        Result.of(res).to_npz(args.out)
        print(f"  time histories written to {args.out}")
    if args.plot:
        from .cli_nvh import plot_signals
        plot_signals(Result.of(res), args.plot, args.signals)
        print(f"  figure written to {args.plot}")
    if args.json:
        print(_simulate_json(res, ens, args.transient, energy=args.energy))
    return 0


def _preset_lines(sim, name) -> list[str]:
    """The values of preset ``name`` (checked by Simulation) with the parameters' units."""
    units = dict(zip(sim.system.param_names, sim.system.param_units))
    return [f"preset {name}:"] + [f"  {k} = {v:g} {units.get(k, '')}".rstrip()
                                  for k, v in sim.presets[name].items()]


def cmd_info(args):
    from .simulation import Simulation
    sim = Simulation(args.model, preset=args.preset, formulation=args.formulation)
    s = sim.system
    if args.outputs:
        print("\n".join(f"{n} [{u or '1'}]" for n, u in zip(s.output_names, s.output_units)))
    if args.preset is not None:
        print("\n".join(_preset_lines(sim, args.preset)))
    if not (args.outputs or args.preset is not None):
        print(s.describe())
        if sim.presets:
            print("presets: " + ", ".join(sim.presets))
    if args.c:
        print(s.c_source)
    return 0


def cmd_uncoupled(args):
    from .study.uncoupled import compare
    raw = _parse_set(args.set)
    si = _si_overrides(_load_model(args.model), raw) if raw else {}
    cmp = compare(args.model, preset=args.preset, parameters=si, n=args.n, wheels=args.wheels,
                  t_end=args.t_end, transient=args.transient, contact_damping=args.contact_damping,
                  method=args.method, rtol=args.rtol)
    print(cmp.table())
    if args.json:
        print(json.dumps({"gear_index": {m: {"coupled": _stats_json(cmp.coupled[m]),
                                             "uncoupled": _stats_json(cmp.uncoupled[m])}
                                         for m in cmp.coupled}, "window": list(cmp.window)}))
    return 0


def cmd_components(args):
    from .docs import components_document
    sys.stdout.write(components_document())
    return 0


def _passthrough(module, func):
    """The main function of a subcommand with its own parser (imported when it is run)."""
    def run(argv):
        import importlib
        return getattr(importlib.import_module(f"gearrattle.{module}"), func)(argv)
    return run


def _dispatch(module, func):
    run = _passthrough(module, func)
    return lambda args: run(args.rest)


def _add_case_options(p, t_end_help="simulated time [s] (default: the model's)") -> None:
    """The options that say which case runs: preset, overrides, friction law, time, window, solver."""
    p.add_argument("model", help="model file (TOML), or the name of a shipped model, e.g. paper_idle")
    p.add_argument("--t-end", type=float, default=None, help=t_end_help)
    p.add_argument("--transient", type=float, default=None, metavar="SECONDS",
                   help="start of the G.I. window [s] (default: the model's experiment.transient)")
    p.add_argument("--preset", default=None, help="parameter preset of the model file (e.g. starved, full)")
    p.add_argument("--set", action="append", metavar="COMP.PARAM=VALUE",
                   help='override a runtime parameter: SI, or with a unit, e.g. --set "clutch.H_1=0.2 N*m"')
    p.add_argument("--method", default="auto", help="solver method (default: auto = fastest right one)")
    p.add_argument("--rtol", type=float, default=1e-6, help="relative tolerance (default 1e-6)")


def build_parser():
    ap = ArgumentParser(prog="gearrattle", description="Driveline torsional dynamics and gear rattle.")
    ap.add_argument("--debug", action="store_true",
                    help="show the traceback of an internal error (exit 1; also GEARRATTLE_DEBUG=1)")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate a model file and print the gear index of each mesh")
    _add_case_options(s)
    s.add_argument("--formulation", choices=("smooth", "stickslip"), default=None, help="clutch friction law")
    s.add_argument("--ensemble", type=positive_int, default=1, help="runs with 1e-9 rad start perturbations (G.I. mean ± s.e.)")
    s.add_argument("--workers", type=workers_count, default=None,
                   help="processes for --ensemble (default: the usable cores, at most one per run; 0 or 1: this process)")
    s.add_argument("--max-wall", type=float, default=0.0,
                   help="wall-time budget [s] of each run (default 0: the solver's default, derived from the simulated time; inf: none)")
    s.add_argument("--max-steps", type=step_budget, default=0,
                   help="step budget of each run (default 0: the solver's default, derived from the simulated time; inf: none)")
    s.add_argument("--out", default=None, help="write the time histories to this .npz file")
    s.add_argument("--json", action="store_true",
                   help="also print a JSON line (with --ensemble: mean and standard error per mesh)")
    s.add_argument("--plot", default=None, metavar="FILE.png",
                   help="plot the time histories (.png, .svg, .pdf; meshes with their flanks at ±b)")
    s.add_argument("--signals", default=None, metavar="A,B,...",
                   help="with --plot: signals to plot, comma separated (default: each mesh's s)")
    s.add_argument("--energy", action="store_true",
                   help="integrate the energy budget (input, parametric work, each loss); print it and, with "
                        '--json, "energy_residual" (the balance\'s largest imbalance / the input work)')
    s.set_defaults(func=cmd_simulate)

    i = sub.add_parser("info", help="show the assembled system: states, parameters, bodies")
    i.add_argument("model")
    i.add_argument("--formulation", choices=("smooth", "stickslip"), default=None)
    i.add_argument("--outputs", action="store_true", help="list the output names with their units")
    i.add_argument("--preset", metavar="NAME", default=None, help="show the parameter values of a preset")
    i.add_argument("--c", action="store_true", help="print the generated C source")
    i.set_defaults(func=cmd_info)

    c = sub.add_parser("components", help="list the components with their parameters, units and laws")
    c.set_defaults(func=cmd_components)

    u = sub.add_parser("uncoupled", help="the uncoupled approach (loaded path, then each pair alone) vs the coupled model")
    _add_case_options(u)
    u.add_argument("--n", type=positive_int, default=8, help="ensemble size (default 8)")
    u.add_argument("--wheels", choices=("reflected", "none"), default="reflected",
                   help="wheels on the loaded path: rigidly reflected (default) or left out")
    u.add_argument("--contact-damping", type=float, default=None, metavar="N*s/m",
                   help="give every analysed mesh a contact damping that never pulls [N*s/m]")
    u.add_argument("--json", action="store_true", help="also print a JSON line (mean and standard error per mesh)")
    u.set_defaults(func=cmd_uncoupled)

    for name, (module, func, helptext) in PASSTHROUGH.items():
        p = sub.add_parser(name, help=helptext, add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER)
        p.set_defaults(func=_dispatch(module, func))
    return ap


#: subcommands with their own argument parsers (they receive everything after their name)
PASSTHROUGH = {
    "reproduce": ("cli_reproduce", "reproduce_main", "reproduce the paper's study (figures + report)"),
    "sweep": ("cli_sweep", "sweep_main", "run a parameter sweep file (local pool or Dask)"),
    "export-fmu": ("cli_fmu", "export_main", "export a model or subsystem as an FMI 2.0 FMU"),
    "cosim": ("cli_fmu", "cosim_main", "co-simulate FMUs in fmpy"),
    "modes": ("cli_nvh", "modes_main", "natural frequencies, damping ratios and mode shapes (linearised)"),
    "plot": ("cli_nvh", "plot_main", "plot the time histories of a saved run (.npz)"),
    "campbell": ("cli_nvh", "campbell_main", "Campbell diagram: natural frequencies against engine speed, orders"),
    "frf": ("cli_nvh", "frf_main", "frequency response from the engine torque to each mesh's relative motion"),
    "runup": ("cli_nvh", "runup_main", "run-up: engine speed ramp, waterfall, order cuts, G.I. against speed"),
    "draw": ("cli_nvh", "draw_main", "draw the driveline (the model graph as a schematic) to .svg/.png/.pdf"),
}


def main(argv=None) -> int:
    global DEBUG
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--debug" in argv[:1]:                  # before the subcommand: tracebacks of internal errors
        DEBUG, argv = True, argv[1:]
    if argv and argv[0] in PASSTHROUGH:        # argparse would swallow their leading options
        module, func, _ = PASSTHROUGH[argv[0]]
        return run_command(f"gearrattle {argv[0]}", _passthrough(module, func), argv[1:])
    args = build_parser().parse_args(argv)
    return run_command(f"gearrattle {args.command}", args.func, args)


if __name__ == "__main__":
    sys.exit(main())
