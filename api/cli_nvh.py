"""``gearrattle modes`` and ``gearrattle plot``: the NVH command lines (gearrattle.analysis.modes,
gearrattle.analysis.plots).  ``--preset`` and ``--set`` mean what they mean for ``gearrattle simulate``."""
from __future__ import annotations

import json

from .cli import ArgumentParser, _configured_simulation, check_output, run_command

__all__ = ["build_modes_parser", "modes_main", "build_plot_parser", "plot_main", "plot_signals"]

SET_HELP = "override a runtime parameter: a number in SI, or a number and a unit (\"clutch.k_c1=0.1 N*m/deg\")"


def _add_model_options(ap) -> None:
    ap.add_argument("model", help="model file (TOML), or the name of a shipped model, e.g. paper_idle")
    ap.add_argument("--preset", default=None, help="parameter preset of the model file (e.g. starved, full)")
    ap.add_argument("--set", action="append", metavar="COMP.PARAM=VALUE", help=SET_HELP)
    ap.add_argument("--formulation", choices=("smooth", "stickslip"), default=None, help="clutch friction law")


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
    ap.add_argument("--contact", choices=("drive", "open"), default="drive",
                    help="meshes held on the drive flank (default) or open in the middle of the backlash")
    ap.add_argument("--stage", type=int, choices=(1, 2), default=1,
                    help="clutch stage linearised about (default 1: inside the transition angle)")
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
