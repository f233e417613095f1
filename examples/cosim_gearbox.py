"""Co-simulate the gearbox FMU with an engine-side FMU in fmpy and compare with the monolithic model.

    python examples/cosim_gearbox.py                      # 4 runs of 3 s, starved, H = 0 (~1-2 min)
    python examples/cosim_gearbox.py --n 8 --preset full  # the ensemble size of the validation
    python examples/cosim_gearbox.py --set clutch.H_1=0.2 --set clutch.H_2=1
    python examples/cosim_gearbox.py --plain-interface    # the baseline: torque and motion only
    python examples/cosim_gearbox.py --keep b             # the gearbox FMU keeps the clutch (gearrattle's default)

What it does, step by step:

1. Cuts the paper's driveline at the clutch (gearrattle.fmu_export.cut) and exports the two parts
   as standalone FMI 2.0 FMUs (Model Exchange + Co-Simulation; the physics is the same generated
   C as the in-process solver):
     engine  : engine torque, flywheel, clutch (smooth law: stuck, it would make the flywheel
               follow the far lighter pinion; --keep b keeps its stick phases), inputs input_shaft.phi / input_shaft.w,
               outputs clutch.tau (= input_shaft.tau) and its linearization input_shaft.stiffness / .damping /
               .tau_rate; RODAS4 inside
     gearbox : pinions, shaft, meshes with oil squeeze, wheels, bearing drags, input
               clutch_torque.tau (+ .stiffness, .damping, .phi_ref, .w_ref), outputs
               pinion1.phi / pinion1.w; DOPRI5 inside
   The same can be done from the shell:
     gearrattle export-fmu models/paper_idle.toml --cut clutch --keep a --side gearbox --out Gearbox.fmu --pairing pairing.json
     gearrattle export-fmu models/paper_idle.toml --cut clutch --keep a --side engine --out Engine.fmu
2. Writes an SSP 1.0 package of the two-FMU system (run it with fmpy.ssp.simulation.simulate_ssp;
   fmpy's SSP runner holds inputs constant over a step, so the package connects the plain
   interface only, and that is unstable at 1e-4 s here -- see fmu_export/ssp.py).
3. Co-simulates the two FMUs through fmpy's FMU2Slave API (gearrattle.fmu_export.cosim) at a fixed
   communication step (default 1e-4 s), with input derivatives (ramps), the linearized clutch
   interface and two predictor-corrector passes per step, from n starts perturbed by 1e-9 rad, and
   computes the gear index of each mesh over [2, 3] s.  Why the linearization: the engine FMU hands
   the tiny first-speed pinion (1.4e-5 kg*m^2) the torque of the clutch's second stage
   (61 N*m/deg); seen once per step that is a ~2.5 kHz oscillator sampled by the exchange, and at
   1e-4 s the starved H = 0 gear index is 15 % low with one corrector pass and doubled without
   (``--plain-interface``).  Handing over the clutch's stiffness too lets the gearbox FMU's own
   integrator resolve it (README: the measured table).
4. Runs the monolithic model in-process from n other perturbed starts and compares the ensemble
   means (the motion is chaotic: single runs differ by 2-8 %, so means are compared, with the
   combined standard error), and plots the first 20 ms of mesh 1 (co-simulation vs monolithic:
   they agree until the chaos separates them) to cosim_gearbox.png.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Two-FMU co-simulation of the paper's driveline vs the monolithic model")
    ap.add_argument("--model", default=str(ROOT / "models" / "paper_idle.toml"))
    ap.add_argument("--preset", default="starved")
    ap.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE")
    ap.add_argument("--n", type=int, default=4, help="ensemble size (default 4; the validation uses 8)")
    ap.add_argument("--t-end", type=float, default=3.0)
    ap.add_argument("--step", type=float, default=1e-4,
                    help="communication step [s] (default 1e-4: converged with the linearized interface)")
    ap.add_argument("--plain-interface", action="store_true",
                    help="exchange only torque and motion (the baseline without the clutch's linearization)")
    ap.add_argument("--keep", choices=("a", "b"), default="a",
                    help="a: the engine FMU keeps the clutch (default here: the linearized torque interface this "
                         "example shows); b: the gearbox FMU keeps it with exact stick phases and receives the "
                         "flywheel's motion (what export-fmu --keep auto picks for this driveline)")
    ap.add_argument("--out-dir", default="cosim_gearbox_out", help="folder for the FMUs, the SSP and the plot")
    args = ap.parse_args(argv)

    import numpy as np

    from gearrattle.analysis.plots import plot_time_history_comparison
    from gearrattle.analysis.rattle import ensemble_stats
    from gearrattle.fmu_export.cosim import cosim, cosim_info
    from gearrattle.fmu_export.cut import plain_pairing
    from gearrattle.cli_fmu import set_values
    from gearrattle.fmu_export.export import export_cut_fmus
    from gearrattle.fmu_export.ssp import write_ssp
    from gearrattle.runs.progress import Progress

    out = Path(args.out_dir)
    params = set_values(args.model, args.set)

    # 1. the two FMUs and the pairing table
    fmus, cut, sim = export_cut_fmus(args.model, out, cut="clutch", keep=args.keep, preset=args.preset,
                                     parameters=params, prefix=f"paper_idle_keep{args.keep}")
    print(cut.describe())
    print("FMUs:", ", ".join(str(p) for p in fmus.values()))

    # 2. the SSP package
    ssp = write_ssp(out / "Driveline.ssp", fmus, cut.pairing, stop_time=args.t_end, step_size=args.step,
                    record={"gearbox": ["mesh1.a_rel", "mesh2.a_rel"], "engine": ["flywheel.a"]})
    print(f"SSP package: {ssp}")

    # 3. + 4. co-simulation and monolithic ensembles
    lin = not args.plain_interface
    pairing = cut.pairing if lin else plain_pairing(cut.pairing)
    info = cosim_info(cut)
    co, mono, walls = [], [], []
    first = None
    with Progress(args.n, "co-simulation", unit="run") as bar:
        for x0 in sim.perturbed_starts(args.n + 1, seed=1)[1:]:
            r = cosim(fmus["engine"], fmus["gearbox"], pairing, args.t_end, args.step,
                      start_values=cut.start_values(x0, linearized=lin), info=info)
            co.append(r.gear_indices())
            walls.append(r.stats["wall"] / args.t_end)
            first = first or r
            bar.update()
    with Progress(args.n, "monolithic", unit="run") as bar:
        for x0 in sim.perturbed_starts(args.n, seed=0):
            mono.append(sim.solve(args.t_end, x0=x0).gear_indices())
            bar.update()

    start = info["transient"] if info["transient"] < args.t_end else args.t_end / 2   # as Result.window
    print(f"\nG.I. over [{start:g}, {args.t_end:g}] s, {args.n} runs each (mean ± standard error):")
    print(f"{'mesh':6} {'co-simulation':>16} {'monolithic':>16} {'difference / s.e.':>18}")
    ok = True
    for m in info["meshes"]:
        a = ensemble_stats([g[m] for g in co])
        b = ensemble_stats([g[m] for g in mono])
        z = (a.mean - b.mean) / math.hypot(a.sem, b.sem)
        ok &= abs(z) <= 2
        print(f"{m:6} {a.mean:9.3f} ± {a.sem:5.3f} {b.mean:9.3f} ± {b.sem:5.3f} {z:+18.2f}")
    print(f"co-simulation: {np.mean(walls):.2f} s wall per simulated second (communication step {args.step:g} s)")
    print("the ensemble means agree within 2 standard errors" if ok else
          "the ensemble means differ by more than 2 standard errors")

    # the first 20 ms of mesh 1, co-simulation vs monolithic (unperturbed start)
    T = min(0.02, args.t_end)
    ref = sim.solve(T, sample_rate=1e5)
    r = cosim(fmus["engine"], fmus["gearbox"], pairing, T, args.step, start_values=cut.start_values(linearized=lin),
              sample_interval=args.step, info=info)
    b = sim.system.p0[sim.system.index("param", "mesh1.b")]
    plot_time_history_comparison([(ref.t, ref["mesh1.s"], "monolithic (in-process)"),
                                  (r.t, r["gearbox.mesh1.s"], f"two FMUs, co-simulation at {args.step:g} s", "--")],
                                 b, out / "cosim_gearbox.png", mesh="mesh 1")
    print(f"plot: {out / 'cosim_gearbox.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
