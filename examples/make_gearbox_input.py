"""Write examples/gearbox_input.csv: what drives the gearbox FMU, taken from a monolithic run.

    python examples/make_gearbox_input.py                 # 2 s at 5 kHz, the shipped file (~20 s)
    python examples/make_gearbox_input.py --t-end 3 --sample-rate 10000 --out my_input.csv

The gearbox FMU is the paper's driveline cut at the clutch with the gearbox keeping the clutch
(``gearrattle export-fmu models/paper_idle.toml --cut clutch --keep b --side gearbox``): its
inputs are the flywheel's angle, speed and acceleration (``input_shaft.phi``, ``.w``, ``.a``),
and the clutch keeps its stick/slip modes next to them.  The flywheel (0.1 kg*m^2) hardly feels
the gearbox, so its motion from the monolithic model drives the gearbox FMU alone as the engine
would: the gears rattle (README, FMU export), where the FMU with its inputs left at their start
values just spins down.  The columns are the gearbox part's inputs that the pairing feeds from
the engine part (``Cut.pairing``: ``input := factor * engine output``), computed from the
monolithic run's signals of the same names; the first column is ``time`` (fmpy's input file).
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "paper_idle.toml"


def gearbox_inputs(t_end: float, sample_rate: float, model=MODEL, preset=None) -> tuple[list[str], list[list[float]]]:
    """(column names, rows) of the gearbox part's inputs over [0, t_end] from a monolithic run."""
    from gearrattle import Simulation
    from gearrattle.fmu_export.cut import cut_model
    sim = Simulation(str(model), preset=preset)
    cut = cut_model(sim.model, "clutch", keep="b", system=sim.system, p=sim.p)
    part = cut.element_part
    rows = [c for c in cut.pairing if c.target == part and c.source != part and not c.linearization]
    res = sim.solve(t_end, sample_rate=sample_rate)
    columns = [[c.factor * v for v in res[c.output]] for c in rows]
    return ["time"] + [c.input for c in rows], [list(r) for r in zip(res.t, *columns)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="The gearbox FMU's inputs from a monolithic run, as fmpy's input CSV")
    ap.add_argument("--t-end", type=float, default=2.0, help="simulated time [s] (default 2)")
    ap.add_argument("--sample-rate", type=float, default=5000.0, help="rows per second [Hz] (default 5000)")
    ap.add_argument("--out", default=str(ROOT / "examples" / "gearbox_input.csv"))
    args = ap.parse_args(argv)
    header, rows = gearbox_inputs(args.t_end, args.sample_rate)
    with open(args.out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows([f"{v:.12g}" for v in r] for r in rows)
    print(f"wrote {args.out}: {', '.join(header[1:])} at {len(rows)} instants")
    return 0


if __name__ == "__main__":
    sys.exit(main())
