"""``gearrattle draw``: a model's driveline as a schematic (gearrattle.analysis.schematic lays it
out from the component graph, gearrattle.analysis.plots.plot_schematic draws it)."""
from __future__ import annotations

from .cli import ArgumentParser, check_output, run_command

__all__ = ["build_draw_parser", "draw_main"]


def build_draw_parser() -> ArgumentParser:
    ap = ArgumentParser(
        prog="gearrattle draw",
        description="Draw a model's driveline from its component graph: the driving source on the left, bodies "
                    "as discs sized by inertia, springs, dampers, clutches, each gear mesh down to its shaft, "
                    "drags to ground; every component labelled with its name, type and first parameters (SI).",
        epilog="example: gearrattle draw paper_idle --out paper_idle.svg")
    ap.add_argument("model", help="model file (TOML), or the name of a shipped model, e.g. paper_idle")
    ap.add_argument("--out", required=True, help="the figure to write (.svg, .png or .pdf)")
    return ap


def cmd_draw(args) -> int:
    from .analysis.plots import check_figure_path, plot_schematic
    from .analysis.schematic import disc_heights, layout
    from .assembly.model_file import load_model
    from .runs.assembled import find_model_file
    check_figure_path(args.out)
    check_output(args.out, "--out")
    model, _ = load_model(find_model_file(args.model))
    plot_schematic(layout(model), args.out, disc_heights=disc_heights(model))
    print(f"driveline of {model.name} drawn to {args.out}")
    return 0


def draw_main(argv=None) -> int:
    ap = build_draw_parser()
    return run_command("gearrattle draw", lambda: cmd_draw(ap.parse_args(argv)))
