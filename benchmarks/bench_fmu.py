"""FMU benchmark and validation on the paper model (issue 5): the exported FMUs in fmpy against the
in-process solver, the two-FMU co-simulation (engine | clutch cut | gearbox) against the monolithic
model, its convergence in the communication step, and the time per simulated second.

    python benchmarks/bench_fmu.py                      # everything (~1-2 h on 2 busy cores)
    python benchmarks/bench_fmu.py --only gi,speed      # sections: gi, conv, alt, speed
    python benchmarks/bench_fmu.py --quick              # n = 4 runs, fewer steps (~15 min)
    python benchmarks/bench_fmu.py --out bench_fmu.md   # also write the markdown report

Sections
  gi    G.I. ensembles (n runs from starts perturbed by 1e-9 rad, window [2, 3] s of 3 s runs) for
        (H_1, H_2) = (0, 0) starved and full, and (0.2, 1) starved: in-process (stick/slip clutch,
        DOPRI5; for H > 0 also the smooth law on RODAS4), CS in fmpy (the FMU's DOPRI5), ME in fmpy
        (CVode, H = 0 only), the co-simulation at 1e-4 s with the linearized clutch interface (2
        corrector passes = the master's default, 1 pass, explicit) and, as the baseline, with the
        plain torque/motion interface (2 passes).  Each FMU ensemble is compared with the
        in-process one: difference / combined standard error.
  conv  co-simulation G.I. over communication steps 1e-3 ... 1e-5 s for (0, 0) and (0.2, 1),
        starved, 2 corrector passes and explicit.  A run that fails (the coupling goes unstable)
        is reported with the time it failed.
  speed wall time per simulated second of one 3 s case (starved, H = 0): in-process, CS and ME in
        fmpy, the co-simulation at 1e-4 / 5e-5 / 1e-5 s, fmpy's SSP runner.
  alt   the same clutch cut with the clutch kept in the gearbox part (``keep="b"``: the gearbox
        receives the flywheel's angle and speed, the engine the clutch torque): G.I. ensembles at
        1e-4 s (2 passes, explicit) and 1e-3 s (explicit) for H = 0 starved and full, and one
        hysteresis run under a wall-time budget (its gearbox FMU crawls: the clutch slip speed is
        no state of that part and RODAS4 cannot resolve it to 1/sigma).

Every FMU runs in this process (a crash ends the benchmark; the tests use subprocesses).  The
machine's load average is printed: on a shared machine every time is inflated.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MODEL = str(ROOT / "models" / "paper_idle.toml")
T_SIM = 3.0
WINDOW = (2.0, 3.0)
DT = 1e-4
GI_CASES = [("starved", (0.0, 0.0)), ("full", (0.0, 0.0)), ("starved", (0.2, 1.0))]
CONV_CASES = [("starved", (0.0, 0.0)), ("starved", (0.2, 1.0))]
STEPS = [1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5]
QUICK_STEPS = [1e-3, 2e-4, 1e-4, 5e-5, 1e-5]
MESHES = ("mesh1", "mesh2")
ALT_CASES = [("starved", (0.0, 0.0)), ("full", (0.0, 0.0))]
ALT_H_BUDGET = 120.0
CONV_BUDGET = 40.0        # wall s per run in the convergence table (an unstable coupling crawls)


def _case_label(lub, h):
    return f"{lub}, H = ({h[0]:g}, {h[1]:g})"


def _overrides(sim, lub, h):
    return {**sim.presets[lub], "clutch.H_1": h[0], "clutch.H_2": h[1]}


def _stats(gis):
    from gearrattle.analysis.rattle import ensemble_stats
    ok = [g for g in gis if g is not None]
    if len(ok) < 2:
        return None
    return {m: ensemble_stats([g[m] for g in ok]) for m in MESHES}


def _fmt_stats(st, ref=None):
    if st is None:
        return ["–"] * len(MESHES) + ["–"]
    cells = [f"{st[m].mean:.2f} ± {st[m].sem:.2f}" for m in MESHES]
    if ref is None:
        cells.append("")
    else:
        z = [(st[m].mean - ref[m].mean) / math.hypot(st[m].sem, ref[m].sem) for m in MESHES]
        cells.append(", ".join(f"{v:+.1f}" for v in z))
    return cells


def _fmt_wall(w):
    return "–" if not math.isfinite(w) else f"{w / T_SIM:.2f}"


class Bench:
    def __init__(self, args):
        self.args = args
        self.n = args.n
        self.work = Path(args.work or tempfile.mkdtemp(prefix="gr_bench_fmu_"))
        self.report = []
        self.data = {}
        from gearrattle import Simulation
        self.sims = {f: Simulation(MODEL, formulation=f) for f in ("stickslip", "smooth")}
        self.sim = self.sims["stickslip"]

    def out(self, line=""):
        print(line, flush=True)
        self.report.append(line)

    def table(self, header, rows):
        self.out("| " + " | ".join(header) + " |")
        self.out("|" + "|".join("---" for _ in header) + "|")
        for r in rows:
            self.out("| " + " | ".join(str(c) for c in r) + " |")
        self.out()

    # --- FMUs -------------------------------------------------------------------------------------
    def build(self, alt=False):
        from gearrattle.fmu_export.export import export_cut_fmus, export_fmu
        t0 = time.perf_counter()
        self.mono_fmu = export_fmu(self.sim.system, self.work / "PaperIdle.fmu")
        self.parts, self.cut, _ = export_cut_fmus(MODEL, self.work, cut="clutch", keep="a")
        self.main_parts, self.main_cut = self.parts, self.cut
        if alt:
            self.alt_parts, self.alt_cut, _ = export_cut_fmus(MODEL, self.work, cut="clutch", keep="b",
                                                              prefix="paper_idle_keepb")
        self.out(f"FMUs built in {time.perf_counter() - t0:.1f} s in {self.work}")
        self.out()

    # --- single runs ------------------------------------------------------------------------------
    def mono_run(self, formulation, lub, h, x0):
        sim = self.sims[formulation]
        p = sim.system.parameter_vector(_overrides(sim, lub, h))
        from gearrattle.solver import solve
        res = solve(sim.system, T_SIM, p=p, x0=x0)
        return res.gear_indices(start=WINDOW[0], stop=WINDOW[1]), res.stats["wall"]

    def fmpy_run(self, kind, lub, h, x0):
        import fmpy

        from gearrattle.analysis.rattle import gear_index
        sv = dict(zip(self.sim.system.state_names, map(float, x0)))
        sv.update(_overrides(self.sim, lub, h))
        kw = {"fmi_type": "CoSimulation"} if kind == "CS" else {"fmi_type": "ModelExchange", "solver": "CVode"}
        t0 = time.perf_counter()
        r = fmpy.simulate_fmu(str(self.mono_fmu), stop_time=T_SIM, output_interval=DT, start_values=sv,
                              output=["mesh1.a_rel", "mesh2.a_rel", "flywheel.a"], record_events=False, **kw)
        wall = time.perf_counter() - t0
        w = (r["time"] >= WINDOW[0] - 1e-9) & (r["time"] <= WINDOW[1] + 1e-9)
        return {m: float(gear_index(r[f"{m}.a_rel"][w], r["flywheel.a"][w])) for m in MESHES}, wall

    def cosim_run(self, lub, h, x0, step, iterations, t_end=T_SIM, max_wall=0.0, linearized=True):
        from gearrattle.fmu_export.cosim import CosimError, cosim, cosim_info
        from gearrattle.fmu_export.cut import plain_pairing
        p = self.sim.system.parameter_vector(_overrides(self.sim, lub, h))
        sv = self.cut.start_values(x0, p_mono=p, linearized=linearized)
        pairing = self.cut.pairing if linearized else plain_pairing(self.cut.pairing)
        t0 = time.perf_counter()
        try:
            r = cosim(self.parts["engine"], self.parts["gearbox"], pairing, t_end, step, start_values=sv,
                      iterations=iterations, info=cosim_info(self.cut), max_wall=max_wall)
        except CosimError as e:
            msg = str(e)
            t_fail = float(msg.split("t = ")[1].split(" s")[0]) if "t = " in msg else math.nan
            return None, time.perf_counter() - t0, t_fail
        return r.gear_indices(start=WINDOW[0], stop=WINDOW[1]), r.stats["wall"], None

    # --- sections ---------------------------------------------------------------------------------
    def ensemble(self, label, fn, starts, bar):
        gis, walls, fails = [], [], []
        for x0 in starts:
            res = fn(x0)
            g, w = res[0], res[1]
            gis.append(g)
            if g is not None:
                walls.append(w)
            if len(res) > 2 and res[2] is not None:
                fails.append(res[2])
            bar.update(1)
        self.data[label] = {"gi": gis, "wall": walls, "fail": fails}
        return _stats(gis), (float(np.mean(walls)) if walls else math.nan), fails

    def reference(self, lub, h, bar):
        """The in-process ensemble statistics of a case (from the gi section if it ran)."""
        key = f"gi/{lub}/{h}/inproc"
        if key in self.data:
            return _stats(self.data[key]["gi"])
        ref, _, _ = self.ensemble(key, lambda x: self.mono_run("stickslip", lub, h, x),
                                  self.sim.perturbed_starts(self.n, seed=0), bar)
        return ref

    def section_gi(self, bar):
        self.out(f"### G.I. ensembles: {self.n} runs each, 3 s, window [2, 3] s, mean ± standard error; "
                 f"z = difference / combined s.e. vs in-process")
        self.out()
        rows = []
        for lub, h in GI_CASES:
            ref, wall_ref, _ = self.ensemble(f"gi/{lub}/{h}/inproc", lambda x: self.mono_run("stickslip", lub, h, x),
                                             self.sim.perturbed_starts(self.n, seed=0), bar)
            rows.append([_case_label(lub, h), "in-process, stick/slip clutch, DOPRI5", *_fmt_stats(ref),
                         f"{wall_ref / T_SIM:.2f}"])
            if h != (0.0, 0.0):
                st, w, _ = self.ensemble(f"gi/{lub}/{h}/smooth", lambda x: self.mono_run("smooth", lub, h, x),
                                         self.sims["smooth"].perturbed_starts(self.n, seed=3), bar)
                rows.append(["", "in-process, smooth clutch law, RODAS4", *_fmt_stats(st, ref), f"{w / T_SIM:.2f}"])
            st, w, _ = self.ensemble(f"gi/{lub}/{h}/cs", lambda x: self.fmpy_run("CS", lub, h, x),
                                     self.sim.perturbed_starts(self.n, seed=1), bar)
            rows.append(["", "CS FMU in fmpy (DOPRI5 inside)", *_fmt_stats(st, ref), f"{w / T_SIM:.2f}"])
            if h == (0.0, 0.0):
                st, w, _ = self.ensemble(f"gi/{lub}/{h}/me", lambda x: self.fmpy_run("ME", lub, h, x),
                                         self.sim.perturbed_starts(self.n, seed=4), bar)
                rows.append(["", "ME FMU in fmpy (CVode, rtol 1e-6)", *_fmt_stats(st, ref), f"{w / T_SIM:.2f}"])
            for it, name, lin in ((2, "2 corrector passes (default)", True), (1, "1 corrector pass", True),
                                  (0, "explicit", True), (2, "2 passes, plain interface (baseline)", False)):
                key = f"gi/{lub}/{h}/cosim{it}" + ("" if lin else "/plain")
                st, w, fails = self.ensemble(key, lambda x: self.cosim_run(lub, h, x, 1e-4, it, linearized=lin),
                                             self.sim.perturbed_starts(self.n, seed=2), bar)
                note = f" ({len(fails)} failed)" if fails else ""
                rows.append(["", f"co-simulation 1e-4 s, {name}{note}", *_fmt_stats(st, ref), _fmt_wall(w)])
        self.table(["case", "solver", "G.I. mesh1", "G.I. mesh2", "z (mesh1, mesh2)", "s per sim. s"], rows)

    def section_conv(self, bar, steps):
        self.out(f"### Co-simulation convergence in the communication step: {self.n} runs each, 3 s, "
                 f"window [2, 3] s (starved); z vs the in-process ensemble")
        self.out()
        for lub, h in CONV_CASES:
            ref = self.reference(lub, h, bar)
            self.out(f"{_case_label(lub, h)}: in-process G.I. " +
                     ", ".join(f"{m} {ref[m].mean:.2f} ± {ref[m].sem:.2f}" for m in MESHES))
            self.out()
            rows = []
            for step in steps:
                for it, name in ((2, "2 passes"), (0, "explicit")):
                    same = self.data.get(f"gi/{lub}/{h}/cosim{it}") if step == 1e-4 else None
                    if same is not None:          # the same runs as in the gi section
                        st, fails = _stats(same["gi"]), same["fail"]
                        w = float(np.mean(same["wall"])) if same["wall"] else math.nan
                        bar.update(self.n)
                    else:
                        st, w, fails = self.ensemble(f"conv/{lub}/{h}/{step}/{it}",
                                                     lambda x: self.cosim_run(lub, h, x, step, it,
                                                                              max_wall=CONV_BUDGET),
                                                     self.sim.perturbed_starts(self.n, seed=2), bar)
                    fail = (f"{len(fails)}/{self.n} failed (t = {min(fails):.3f}–{max(fails):.3f} s)"
                            if fails else "")
                    rows.append([f"{step:g}", name, *_fmt_stats(st, ref), _fmt_wall(w), fail])
            self.table(["step [s]", "master", "G.I. mesh1", "G.I. mesh2", "z (mesh1, mesh2)", "s per sim. s",
                        "failures"], rows)

    def section_alt(self, bar):
        self.out(f"### Clutch cut with the clutch kept in the gearbox part (keep=\"b\"): {self.n} runs each, 3 s, "
                 f"window [2, 3] s; z vs in-process")
        self.out()
        rows = []
        self.parts, self.cut = self.alt_parts, self.alt_cut
        try:
            for lub, h in ALT_CASES:
                ref = self.reference(lub, h, bar)
                rows.append([_case_label(lub, h), "in-process", *_fmt_stats(ref), ""])
                for step, it, name in ((1e-4, 2, "2 corrector passes"), (1e-4, 0, "explicit"), (1e-3, 0, "explicit")):
                    st, w, fails = self.ensemble(f"alt/{lub}/{h}/{step}/{it}",
                                                 lambda x: self.cosim_run(lub, h, x, step, it),
                                                 self.sim.perturbed_starts(self.n, seed=2), bar)
                    note = f" ({len(fails)} failed)" if fails else ""
                    rows.append(["", f"co-simulation {step:g} s, {name}{note}", *_fmt_stats(st, ref), _fmt_wall(w)])
            # with hysteresis the gearbox part's RODAS4 crawls (the clutch slip speed is no state there)
            lub, h = "starved", (0.2, 1.0)
            t0 = time.perf_counter()
            g, w, fail = self.cosim_run(lub, h, self.sim.system.x0, 1e-4, 2, max_wall=ALT_H_BUDGET)
            bar.update(1)
            rows.append([_case_label(lub, h), f"co-simulation 1e-4 s, 2 corrector passes, one run, budget "
                         f"{ALT_H_BUDGET:g} s wall", "–" if g is None else f"{g['mesh1']:.2f}",
                         "–" if g is None else f"{g['mesh2']:.2f}",
                         f"reached t = {fail:.3f} s" if fail is not None else "finished",
                         f"{(time.perf_counter() - t0) / (fail if fail else T_SIM):.1f}"])
        finally:
            self.parts, self.cut = self.main_parts, self.main_cut
        self.table(["case", "solver", "G.I. mesh1", "G.I. mesh2", "z (mesh1, mesh2)", "s per sim. s"], rows)

    def section_speed(self, bar):
        from fmpy.ssp.simulation import simulate_ssp

        from gearrattle.fmu_export.ssp import write_ssp
        self.out("### Wall time per simulated second (starved, H = 0, one 3 s run each)")
        self.out()
        lub, h = "starved", (0.0, 0.0)
        x0 = self.sim.system.x0
        rows = []
        _, w = self.mono_run("stickslip", lub, h, x0)
        rows.append(["in-process, stick/slip clutch, compiled DOPRI5", f"{w / T_SIM:.3f}"])
        bar.update(1)
        _, w = self.mono_run("smooth", lub, h, self.sims["smooth"].system.x0)
        rows.append(["in-process, smooth clutch law, compiled RODAS4", f"{w / T_SIM:.3f}"])
        bar.update(1)
        _, w = self.fmpy_run("CS", lub, h, x0)
        rows.append(["CS FMU in fmpy (simulate_fmu, output every 1e-4 s)", f"{w / T_SIM:.3f}"])
        bar.update(1)
        me = self.data.get(f"gi/{lub}/{h}/me")
        if me:
            rows.append(["ME FMU in fmpy (CVode, rtol 1e-6; mean of the G.I. runs)", f"{np.mean(me['wall']) / T_SIM:.3f}"])
        else:
            _, w = self.fmpy_run("ME", lub, h, x0)
            rows.append(["ME FMU in fmpy (CVode, rtol 1e-6)", f"{w / T_SIM:.3f}"])
        bar.update(1)
        for step, it, lin in ((1e-4, 2, True), (1e-4, 1, True), (1e-4, 0, True), (1e-4, 2, False), (5e-5, 2, True),
                              (1e-5, 2, True)):
            g, w, fail = self.cosim_run(lub, h, x0, step, it, linearized=lin)
            name = (f"{it} corrector passes" if it else "explicit") + ("" if lin else ", plain interface")
            rows.append([f"two-FMU co-simulation, {step:g} s, {name}" + (f" (failed at t = {fail:.3g} s)" if fail else ""),
                         "–" if fail else f"{w / T_SIM:.3f}"])
            bar.update(1)
        ssp = self.work / "Driveline.ssp"
        write_ssp(ssp, self.parts, self.cut.pairing, stop_time=T_SIM, step_size=1e-4,
                  record={"gearbox": ["mesh1.a_rel", "mesh2.a_rel"], "engine": ["flywheel.a"]})
        for step, t_end in ((1e-4, T_SIM), (1e-5, 0.3)):
            t0 = time.perf_counter()
            try:
                r = simulate_ssp(str(ssp), stop_time=t_end, step_size=step)
                ok = np.all(np.isfinite(r["gearbox.pinion1.w"])) and np.max(np.abs(r["engine.input_shaft.tau"])) < 1e3
                note = "" if ok else f" (diverged: max |clutch.tau| {np.nanmax(np.abs(r['engine.input_shaft.tau'])):.3g} N*m)"
            except Exception as e:        # fmpy raises plain Exceptions when an FMU step fails
                ok, note = False, f" (failed: {str(e).splitlines()[0][:60]})"
            w = time.perf_counter() - t0
            rows.append([f"fmpy.ssp simulate_ssp, {step:g} s staircase (over {t_end:g} s){note}",
                         f"{w / t_end:.3f}" if ok else "–"])
            bar.update(1)
        self.table(["run", "s per simulated s"], rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", default="gi,conv,speed,alt", help="sections to run: gi, conv, speed, alt (comma separated)")
    ap.add_argument("--quick", action="store_true", help="n = 4 and fewer communication steps")
    ap.add_argument("--n", type=int, default=None, help="ensemble size (default 8, --quick 4)")
    ap.add_argument("--work", default=None, help="folder for the FMUs (default: a temporary one)")
    ap.add_argument("--out", default=None, help="write the markdown report here (and <out>.json with the runs)")
    args = ap.parse_args(argv)
    args.n = args.n or (4 if args.quick else 8)
    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = set(sections) - {"gi", "conv", "speed", "alt"}
    if bad:
        print(f"bench_fmu: error: unknown section(s) {', '.join(sorted(bad))}", file=sys.stderr)
        return 2
    from gearrattle.runs.progress import Progress
    b = Bench(args)
    b.out(f"# gearrattle FMU benchmark ({time.strftime('%Y-%m-%d %H:%M')}, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores)")
    b.out(f"command: python benchmarks/bench_fmu.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    b.out()
    b.build(alt="alt" in sections)
    steps = QUICK_STEPS if args.quick else STEPS
    n = args.n
    total = 0
    if "gi" in sections:
        total += sum(n * (1 + (h != (0, 0)) + 1 + (h == (0, 0)) + 4) for _, h in GI_CASES)
    if "conv" in sections:
        total += len(CONV_CASES) * len(steps) * 2 * n
    if "speed" in sections:
        total += 12
    if "alt" in sections:
        total += len(ALT_CASES) * 4 * n + 1
    with Progress(total, "bench_fmu", unit="run") as bar:
        if "gi" in sections:
            b.section_gi(bar)
        if "conv" in sections:
            b.section_conv(bar, steps)
        if "alt" in sections:
            b.section_alt(bar)
        if "speed" in sections:
            b.section_speed(bar)
    if args.out:
        Path(args.out).write_text("\n".join(b.report) + "\n")
        Path(args.out + ".json").write_text(json.dumps(b.data, indent=1, default=float))
        print(f"report written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
