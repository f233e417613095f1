"""The NVH figures of the paper model (models/paper_idle.toml), as linked from the README.

    python examples/nvh_gallery.py                       # all figures into docs/images/nvh (~1 min)
    python examples/nvh_gallery.py --quick --out /tmp/g  # short runs (CI)
    python examples/nvh_gallery.py --only frf,runup      # some of them

Figures (each a function below, each the Python side of a command line):

- ``driveline.png``: the model drawn from its graph (``gearrattle draw``);
- ``campbell.png``: natural frequencies against engine speed, orders 2, 4, 6 and their crossings
  (``gearrattle campbell``);
- ``frf.png``: each mesh's response to the engine torque, the modes marked (``gearrattle frf``);
- ``time_history.png``: one run's mesh displacements with their flanks and the flywheel speed
  (``gearrattle simulate --plot``);
- ``energy_budget.png``: input work, parametric work, each loss, the stored change at rtol 1e-9
  (``gearrattle simulate --energy``, ``gearrattle plot --energy``);
- ``runup_waterfall_mesh1.png``, ``runup_order_cuts.png``, ``runup_rattle_vs_speed.png``: a run-up
  from 700 to 3000 rev/min in 20 s (``gearrattle runup``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gearrattle import Simulation
from gearrattle.analysis import plots
from gearrattle.analysis.energy import energy_budget
from gearrattle.analysis.frf import frequency_response
from gearrattle.analysis.modes import campbell
from gearrattle.analysis.schematic import disc_heights, layout
from gearrattle.runs.runup import analyse_meshes, mesh_signals, runup_setup, simulate_runup

MODEL = "paper_idle"
HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE.parent / "docs" / "images" / "nvh"


def driveline_figure(out: Path, quick: bool) -> list[Path]:
    path = out / "driveline.png"
    model = Simulation(MODEL).model
    plots.plot_schematic(layout(model), path, disc_heights=disc_heights(model))
    return [path]


def campbell_figure(out: Path, quick: bool) -> list[Path]:
    sim = Simulation(MODEL)
    c = campbell(sim.system, sim.p, np.linspace(200, 3000, 8 if quick else 57))
    path = out / "campbell.png"
    plots.plot_campbell(c.speeds_rpm, c.frequencies_hz, c.orders, c.crossings, path,
                        title=f"{MODEL}: meshes on the drive flank, clutch stage 1")
    return [path]


def frf_figure(out: Path, quick: bool) -> list[Path]:
    sim = Simulation(MODEL)
    fr = frequency_response(sim.system, sim.p, np.geomspace(1.0, 2.0e4, 300 if quick else 3000), source="engine")
    path = out / "frf.png"
    plots.plot_frf(fr.frequencies_hz, fr.displacement, fr.modes_hz, path, input_unit=fr.input_unit,
                   title=f"{MODEL}: response to the engine torque, meshes on the drive flank")
    return [path]


def time_history_figure(out: Path, quick: bool) -> list[Path]:
    res = Simulation(MODEL).solve(0.05 if quick else 0.5)
    path = out / "time_history.png"
    plots.plot_result(res, ["mesh1.s", "mesh2.s", "flywheel.w"], path)
    return [path]


def energy_figure(out: Path, quick: bool) -> list[Path]:
    res = Simulation(MODEL, energy=True).solve(0.05 if quick else 0.5, rtol=1e-9)
    path = out / "energy_budget.png"
    plots.plot_energy_budget(energy_budget(res), path, title=MODEL)
    return [path]


def runup_figures(out: Path, quick: bool) -> list[Path]:
    sim = Simulation(MODEL)
    n_to, duration = (900.0, 1.0) if quick else (3000.0, 20.0)
    setup = runup_setup(sim.system, sim.model, sim.p, 700.0, n_to, duration)
    record = simulate_runup(sim.system, setup, duration, mesh_signals(sim.system), sample_rate=1e4)
    rows = analyse_meshes(sim.system, setup.p, record, window=0.1 if quick else 0.2)
    paths = [out / "runup_waterfall_mesh1.png", out / "runup_order_cuts.png", out / "runup_rattle_vs_speed.png"]
    plots.plot_waterfall(rows, "mesh1", paths[0], title=f"{MODEL}, mesh1: s'' over the run-up (orders dashed)")
    plots.plot_order_cuts(rows, paths[1], title=f"{MODEL}: order cuts of s''")
    plots.plot_rattle_vs_speed(rows, paths[2], title=f"{MODEL}: rattle over the run-up")
    return paths


FIGURES = {"driveline": driveline_figure, "campbell": campbell_figure, "frf": frf_figure, "time_history": time_history_figure,
           "energy": energy_figure, "runup": runup_figures}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"folder for the figures (default {DEFAULT_OUT})")
    ap.add_argument("--quick", action="store_true", help="short runs and coarse grids (for CI)")
    ap.add_argument("--only", default=",".join(FIGURES), help=f"comma separated, of {', '.join(FIGURES)}")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        ap.error(f"--only {unknown[0]!r}: choose from {', '.join(FIGURES)}")
    args.out.mkdir(parents=True, exist_ok=True)
    for name in names:
        for path in FIGURES[name](args.out, args.quick):
            print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
