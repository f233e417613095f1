"""FMU export of the paper's driveline and of its cut parts, run in fmpy (fmu_export/export.py,
cut.py, cosim.py, ssp.py).

Everything that loads an FMU binary (and the builds) runs in a subprocess -- this file run as a
script, ``python test_fmu_system.py <worker> <json args>`` -- so a crash in an FMU cannot take
pytest down.  The references are the in-process compiled solvers on the same model.

The motion is chaotic (SPEC, Numerics): trajectories are compared over 10 ms only, gear indices
as ensemble statistics: two ensemble means agree when their difference is within 2 % plus a
Welch-t bound sized for P(chance failure) < 1e-3 per test (each FMU ensemble: 8 runs from starts
perturbed by 1e-9 rad; the in-process reference: 24 runs, another seed; tests/chaos_stats.py).  The default set runs one representative
statistical case per FMU path (starved, H = 0, 3 s, window [2, 3] s): CS in fmpy, and the two-FMU co-simulation at the
issue's 1e-4 s communication step; benchmarks/bench_fmu.py runs the full set (ME too, full
lubrication, hysteresis, the step convergence table).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import chaos_stats  # tests/ (also when this file runs as a worker script): seeds and statistics

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MODEL = str(ROOT / "models" / "paper_idle.toml")

T_SHORT = 0.01        # trajectory horizon [s]
DT = 1e-4             # sample interval [s]
TOL_FMU = 1e-10       # relative tolerance of the FMU runs over the short horizon (atol: 1e-4 of the model's:
                      # paper_idle's speeds are at 100x the generic 1e-6 rad/s, ME at 1e-9 missed by 7 %)
N_ENS = 8
N_LIN = 12            # runs per interface in the plain-vs-linearized test


# ----------------------------------------------------------------------------------------------
# subprocess workers

def _start_worker(name: str, **kwargs) -> subprocess.Popen:
    cmd = [sys.executable, str(Path(__file__).resolve()), name, json.dumps(kwargs)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    p.worker_name = name
    return p


def _finish_worker(p: subprocess.Popen, timeout: float = 300.0):
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        pytest.fail(f"worker {p.worker_name} timed out after {timeout} s\n{err[-3000:]}")
    assert p.returncode == 0, (f"worker {p.worker_name} exited with {p.returncode}\nstdout:\n{out[-3000:]}\n"
                               f"stderr:\n{err[-3000:]}")
    lines = [ln for ln in out.splitlines() if ln.startswith("RESULT:")]
    assert lines, f"worker {p.worker_name} printed no result\n{out[-3000:]}\n{err[-3000:]}"
    return json.loads(lines[-1][len("RESULT:"):])


def _run_worker(name: str, timeout: float = 300.0, **kwargs):
    return _finish_worker(_start_worker(name, **kwargs), timeout)


def _w_build_mono(out_dir):
    """The monolithic FMU, through the command line."""
    from gearrattle.cli_fmu import export_main
    rc = export_main([MODEL, "--out", str(Path(out_dir) / "PaperIdle.fmu")])
    assert rc == 0
    return {"mono": str(Path(out_dir) / "PaperIdle.fmu")}


def _w_build(out_dir):
    """Both cut parts through export_cut_fmus; pairing + perturbed starts."""
    import gearrattle
    from gearrattle.fmu_export.export import export_cut_fmus
    out = Path(out_dir)
    paths, cut, sim = export_cut_fmus(MODEL, out, cut="clutch", keep="a")
    (out / "pairing.json").write_text(json.dumps(cut.pairing_dicts()))
    # FMU-side ensembles: other seeds than the in-process one, and without the unperturbed member 0
    pert = chaos_stats.PERTURBATION
    starts_mono = [list(map(float, x)) for x in sim.perturbed_starts(N_ENS + 1, pert, chaos_stats.seed(1))[1:]]
    starts_cut = [cut.start_values(x) for x in sim.perturbed_starts(N_LIN + 1, pert, chaos_stats.seed(2))[1:]]
    assert gearrattle
    return {"engine": str(paths["engine"]), "gearbox": str(paths["gearbox"]),
            "pairing": cut.pairing_dicts(), "starts_mono": starts_mono, "starts_cut": starts_cut,
            "start_cut0": cut.start_values(),
            "notes": cut.notes}


def _source_files(fmu):
    import xml.etree.ElementTree as ET
    import zipfile
    with zipfile.ZipFile(fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
        members = set(zf.namelist())
    files = [f.get("name") for f in root.find("CoSimulation").iter("File")]
    assert all(f"sources/{f}" in members for f in files)
    return files


def _w_describe(paths):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    out = {}
    for key, p in paths.items():
        md = read_model_description(p)
        vars_ = [{"name": v.name, "causality": v.causality, "variability": v.variability, "unit": v.unit or "",
                  "start": None if v.start is None else str(v.start), "vr": v.valueReference, "type": v.type,
                  "derivative": None if v.derivative is None else v.derivative.name}
                 for v in md.modelVariables]
        out[key] = {"problems": validate_fmu(p), "vars": vars_, "n_states": md.numberOfContinuousStates,
                    "n_events": md.numberOfEventIndicators,
                    "cs_interpolate": bool(md.coSimulation.canInterpolateInputs),
                    "cs_variable_step": bool(md.coSimulation.canHandleVariableCommunicationStepSize),
                    "state_get_set": bool(md.coSimulation.canGetAndSetFMUstate),
                    "experiment": [float(x) for x in (md.defaultExperiment.startTime, md.defaultExperiment.stopTime,
                                                      md.defaultExperiment.stepSize, md.defaultExperiment.tolerance)],
                    "sources": _source_files(p)}
    return out


def _w_short(fmu, t_end, tol, outputs):
    import fmpy
    res = {}
    for kind, kw in (("CS", {"fmi_type": "CoSimulation"}), ("ME", {"fmi_type": "ModelExchange", "solver": "CVode"})):
        r = fmpy.simulate_fmu(fmu, stop_time=t_end, output_interval=DT, output=outputs, relative_tolerance=tol,
                              record_events=False, **kw)
        res[kind] = {"t": r["time"].tolist(), **{o: r[o].tolist() for o in outputs}}
    return res


def _w_cs_ensemble(fmu, names, starts, t_end, window):
    import fmpy
    from gearrattle.analysis.rattle import gear_index
    out = []
    for x0 in starts:
        r = fmpy.simulate_fmu(fmu, fmi_type="CoSimulation", stop_time=t_end, output_interval=DT,
                              output=["mesh1.a_rel", "mesh2.a_rel", "flywheel.a"], start_values=dict(zip(names, x0)))
        w = (r["time"] >= window[0] - 1e-9) & (r["time"] <= window[1] + 1e-9)
        out.append({m: gear_index(r[f"{m}.a_rel"][w], r["flywheel.a"][w]) for m in ("mesh1", "mesh2")})
    return out


def _w_cosim(engine, gearbox, pairing, starts, t_end, step, window, iterations=2, input_derivatives=True,
             record=None, scheme="consistent", tolerance=None):
    from gearrattle.fmu_export.cosim import cosim
    out = []
    for sv in starts:
        r = cosim(engine, gearbox, pairing, t_end, step, start_values=sv, iterations=iterations,
                  input_derivatives=input_derivatives, scheme=scheme, record=record, tolerance=tolerance,
                  info={"reference": "flywheel", "meshes": ["mesh1", "mesh2"]})
        item = {"wall": r.stats["wall"]}
        if window is not None:
            item["gi"] = r.gear_indices(start=window[0], stop=window[1])
        else:
            item["t"] = r.t.tolist()
            item["data"] = {k: r[k].tolist() for k in r.names}
        out.append(item)
    return out


def _w_cosim_configs(engine, gearbox, pairing, start, t_end, configs, record, tolerance):
    """One short co-simulation per config {step, iterations, input_derivatives}: recorded signals."""
    from gearrattle.fmu_export.cosim import cosim
    out = []
    for c in configs:
        r = cosim(engine, gearbox, pairing, t_end, c["step"], start_values=start, iterations=c["iterations"],
                  input_derivatives=c.get("input_derivatives", True), record=record, tolerance=tolerance,
                  refine=c.get("refine", 1))
        out.append({**{k: r[k].tolist() for k in r.names}, "refined_steps": r.stats["refined_steps"]})
    return out


def _w_ssp(engine, gearbox, pairing, ssp, t_end, step):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd

    from gearrattle.fmu_export.cosim import cosim
    from gearrattle.fmu_export.ssp import write_ssp
    fmus = {"engine": engine, "gearbox": gearbox}
    write_ssp(ssp, fmus, pairing, stop_time=t_end, step_size=step,
              record={"gearbox": ["mesh1.s", "mesh1.a_rel"], "engine": ["flywheel.a"]})
    ssd = read_ssd(ssp, validate=True)          # validates against the SSP 1.0 schema
    r = simulate_ssp(ssp, stop_time=t_end, step_size=step)
    rec = {"gearbox": ["pinion1.w", "mesh1.s", "mesh1.a_rel", "clutch_torque.tau"], "engine": ["flywheel.a"]}
    from gearrattle.fmu_export.cosim import load_pairing
    from gearrattle.fmu_export.cut import plain_pairing
    m = cosim(engine, gearbox, plain_pairing(load_pairing(pairing)), t_end, step, scheme="jacobi",
              input_derivatives=False, iterations=0,
              sample_interval=None, record=rec)
    n = len(m.t) - 1
    cmp = {}
    # (accelerations are not compared: fmpy records them right after doStep, with the old inputs)
    for key in ("gearbox.pinion1.w", "gearbox.mesh1.s", "gearbox.clutch_torque.tau"):
        a = np.asarray(r[key][:n])
        b = m[key][1:n + 1]           # fmpy stamps row k with the start of the step it ends
        cmp[key] = float(np.max(np.abs(a - b)) / np.max(np.abs(b)))
    return {"components": [e.name for e in ssd.system.elements], "columns": list(r.dtype.names),
            "rows": len(r), "cmp": cmp}


WORKERS = {"build": _w_build, "build_mono": _w_build_mono, "describe": _w_describe, "short": _w_short, "cs_ensemble": _w_cs_ensemble,
           "cosim": _w_cosim, "cosim_configs": _w_cosim_configs, "ssp": _w_ssp}


# ----------------------------------------------------------------------------------------------
# fixtures and helpers

@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmu_system")
    jobs = [_start_worker("build_mono", out_dir=str(d)), _start_worker("build", out_dir=str(d))]
    out = {"dir": str(d)}
    for j in jobs:
        out.update(_finish_worker(j, timeout=600))
    return out


@pytest.fixture(scope="module")
def sim():
    import gearrattle
    return gearrattle.Simulation(MODEL)


#: the issue's criterion: the two-FMU co-simulation at a 1e-4 s communication step (the master's
#: default predictor-corrector, the linearized clutch interface), 3 s runs, window [2, 3] s
COSIM_T, COSIM_WINDOW = 3.0, (2.0, 3.0)
COSIM_STEP = 1e-4


@pytest.fixture(scope="module")
def statistics(built, sim):
    """G.I. ensembles: CS in fmpy (3 s, window [2, 3] s) and the co-simulation (COSIM_STEP) run in two
    worker processes while the in-process ensemble (seed 0) runs here."""
    cs = _start_worker("cs_ensemble", fmu=built["mono"], names=sim.system.state_names, starts=built["starts_mono"],
                       t_end=3.0, window=[2.0, 3.0])
    co = _start_worker("cosim", engine=built["engine"], gearbox=built["gearbox"], pairing=built["pairing"],
                       starts=built["starts_cut"][:N_ENS], t_end=COSIM_T, step=COSIM_STEP, window=list(COSIM_WINDOW))
    # the in-process reference: 3 x N_ENS runs (cheap), so that its own sampling error is small
    runs = [sim.solve(3.0, x0=x0)
            for x0 in sim.perturbed_starts(3 * N_ENS, chaos_stats.PERTURBATION, chaos_stats.seed(0))]
    mono = {"late": [r.gear_indices() for r in runs],
            "cosim": [r.gear_indices(start=COSIM_WINDOW[0], stop=COSIM_WINDOW[1]) for r in runs]}
    return {"mono": mono, "cs": _finish_worker(cs, 600), "cosim": [o["gi"] for o in _finish_worker(co, 900)]}


def _assert_same_mean(a, b, what):
    """The G.I. means agree to 2 % up to their sampling error: the test fails when |difference| - 2 %
    exceeds the Welch-t bound of P = 1e-3 / 4 (two meshes, both tails; 8 vs 24 runs: df ~12 for equal
    spreads, bound ~4.7 s.e.), so by chance less than once in 1e3 runs.  (The former |difference| <= 2 s.e.
    failed by chance in ~1 run of 8.)"""
    bad = []
    for m in ("mesh1", "mesh2"):
        stat, bound, text = chaos_stats.agreement([g[m] for g in a], [g[m] for g in b], p_fail=1e-3, comparisons=2)
        chaos_stats.record(f"{what} {m}: (|d| - 2 %) / se", stat, bound)
        if stat > bound:
            bad.append(f"{m}: {text}")
    assert not bad, f"{what} vs in-process: " + "; ".join(bad)


# ----------------------------------------------------------------------------------------------
# model description

def test_fmus_validate_and_variables_match_the_system(built, sim):
    from gearrattle.fmu_export.cut import cut_model
    from gearrattle.fmu_export.export import choose_cs_method, fmi_unit, fmu_output_name
    d = _run_worker("describe", paths={k: built[k] for k in ("mono", "engine", "gearbox")})
    cut = cut_model(sim.model, "clutch", keep="a", system=sim.system, p=sim.p)
    systems = {"mono": sim.system, "engine": cut.system("engine"), "gearbox": cut.system("gearbox")}
    for key, s in systems.items():
        info = d[key]
        assert info["problems"] == [], f"{key}: fmpy.validate_fmu: {info['problems']}"
        assert info["n_states"] == s.nx and info["n_events"] == s.ng
        assert info["cs_interpolate"] and info["cs_variable_step"] and info["state_get_set"]
        assert info["experiment"] == [0.0, 3.0, 1e-4, 1e-6]
        assert info["sources"] == ["gr_fmu.c", "gr_fmu_model.c"]    # they include integrators + wrapper, model
        by_name = {v["name"]: v for v in info["vars"]}
        expect = ([(n, u, "local") for n, u in zip(s.state_names, s.state_units)]
                  + [(fmu_output_name(s, n), u, "output") for n, u in zip(s.output_names, s.output_units)]
                  + [(n, u, "input") for n, u in zip(s.input_names, s.input_units)]
                  + [(n, u, "parameter") for n, u in zip(s.param_names, s.param_units)])
        names = [v["name"] for v in info["vars"]]
        assert len(names) == len(set(names))
        assert len(info["vars"]) == 2 * s.nx + s.ny + s.nu + s.np_ + s.nm
        for n, u, caus in expect:
            v = by_name.get(n)
            assert v is not None, f"{key}: FMU lacks {n}"
            assert v["causality"] == caus, (key, n, v["causality"])
            assert v["unit"] == fmi_unit(u), (key, n, v["unit"], u)
        # every state has its derivative, start values reproduce the system's start
        for i, n in enumerate(s.state_names):
            assert by_name[f"der({n})"]["derivative"] == n
            assert math.isclose(float(by_name[n]["start"]), s.x0[i], rel_tol=1e-15, abs_tol=1e-300)
        for i, n in enumerate(s.param_names):
            assert math.isclose(float(by_name[n]["start"]), s.p0[i], rel_tol=1e-15, abs_tol=1e-300)
        assert by_name["w0"]["variability"] == "fixed"
        for n in s.mode_names:
            assert by_name[f"{n}.mode"]["type"] == "Integer"
    # the smooth clutch at the cut needs the stiff integrator; the rest runs DOPRI5 as in-process
    assert choose_cs_method(systems["engine"]) == "rodas4"
    assert choose_cs_method(systems["gearbox"]) == choose_cs_method(sim.system) == "dopri5"
    # the pairing connects outputs to inputs of matching units
    for c in built["pairing"]:
        src = {v["name"]: v for v in d[c["source"]]["vars"]}[c["output"]]
        tgt = {v["name"]: v for v in d[c["target"]]["vars"]}[c["input"]]
        assert src["causality"] == "output" and tgt["causality"] == "input"
        assert src["unit"] == tgt["unit"] == fmi_unit(c["unit"])
    assert any("smooth" in n for n in built["notes"])


# ----------------------------------------------------------------------------------------------
# the cut itself (in-process, no FMU)

def _part_outputs(cut, part, sv):
    s = cut.system(part)
    xp = [sv[part][n] for n in s.state_names]
    up = [sv[part][n] for n in s.input_names]
    return dict(zip(s.output_names, s.outputs_at(0.0, xp, s.p0, up, s.init_modes(0.0, xp, s.p0, up))))


def _check_cut_exact(sim, cut, rng, trials=4):
    mono = sim.system
    checked = 0
    for _ in range(trials):
        x = mono.x0.copy()
        for i, n in enumerate(mono.state_names):
            if n.endswith(".phi_rel"):
                x[i] += rng.uniform(-1e-3, 1e-3) * (0.02 if n.startswith("mesh") else 1.0)
            else:
                x[i] += rng.uniform(-3.0, 3.0)
        ym = dict(zip(mono.output_names, mono.outputs_at(0.0, x, sim.p, mono.u0, mono.init_modes(0.0, x, sim.p))))
        sv = cut.start_values(x)
        yp = {part: _part_outputs(cut, part, sv) for part in cut.parts}
        for part, y in yp.items():
            for n, v in y.items():
                if n in ym and not n.startswith("total.") and abs(ym[n]) > 1e-9:
                    assert abs(v - ym[n]) <= 1e-8 * abs(ym[n]) + 1e-12, (cut.element, part, n, v, ym[n])
                    checked += 1
        # the interface: each input equals factor * the output that feeds it
        for c in cut.pairing:
            assert sv[c.target][c.input] == pytest.approx(c.factor * yp[c.source][c.output], rel=1e-9, abs=1e-12), c
    return checked


def test_cut_parts_reproduce_the_monolithic_model_at_any_state(sim):
    """Every output both parts share with the monolithic model agrees at random states (H = 0:
    the smooth clutch law at the cut equals the stick/slip one away from the stage corners), for
    the clutch cut and for cuts elsewhere (a mesh kept on its wheel side: torque factor -r_P/r_S;
    a connection)."""
    from gearrattle.fmu_export.cut import cut_model
    rng = np.random.default_rng(7)
    cut = cut_model(sim.model, "clutch", keep="a", system=sim.system, p=sim.p)
    assert _check_cut_exact(sim, cut, rng) > 100
    mono = sim.system
    others = {spec: cut_model(sim.model, spec, keep=keep, system=mono, p=sim.p)
              for spec, keep in (("mesh2", "b"), ("flywheel.flange_b--clutch.flange_a", "a"))}
    for other in others.values():
        assert _check_cut_exact(sim, other, rng, trials=2) > 50
    # the torque handed over is the element part's torque on its boundary flange: for a mesh
    # kept on its wheel side -r_P/r_S times the mesh torque, for a connection at flange_a -1 times
    n2 = mono.p0[mono.index("param", "mesh2.r_P")] / mono.p0[mono.index("param", "mesh2.r_S")]
    for other, elem, factor in ((others["mesh2"], "mesh2", -n2),
                                (others["flywheel.flange_b--clutch.flange_a"], "clutch", -1.0)):
        row = other.pairing[0]
        assert row.output == f"{other.motion_input}.tau" and row.factor == 1.0
        assert other._port_paths["torque_factor"] == pytest.approx(factor)
        x = mono.x0 + rng.uniform(-1e-6, 1e-6, mono.nx)
        sv = other.start_values(x)
        y = _part_outputs(other, other.element_part, sv)
        ym = dict(zip(mono.output_names, mono.outputs_at(0.0, x, sim.p, mono.u0, mono.init_modes(0.0, x, sim.p))))
        assert y[row.output] == pytest.approx(factor * ym[f"{elem}.tau"], rel=1e-9, abs=1e-12)
    # the model handed in is not modified
    assert sim.model["clutch"].values["formulation"] == "stickslip"
    assert set(sim.model.components) == {"engine", "flywheel", "clutch", "pinion1", "shaft", "pinion2", "mesh1",
                                          "mesh2", "wheel1", "wheel2", "drag1", "drag2"}
    # gearbox: reference speed of its root (wheel1) and start resting on the drive flanks
    gb = cut.system("gearbox")
    r = mono.p0[mono.index("param", "mesh1.r_P")] / mono.p0[mono.index("param", "mesh1.r_S")]
    assert gb.info["roots"] == ["wheel1"]
    assert math.isclose(gb.p0[gb.index("param", "w0")], mono.p0[0] * r, rel_tol=1e-12)
    for m in ("mesh1", "mesh2"):
        b, rs = mono.p0[mono.index("param", f"{m}.b")], mono.p0[mono.index("param", f"{m}.r_S")]
        assert gb.x0[gb.index("state", f"{m}.phi_rel")] == pytest.approx(-b / rs, rel=1e-14)


def test_boundary_linearization_is_the_clutch_law_with_held_switches(sim):
    """The engine part's interface outputs: input_shaft.tau is the clutch torque on the shaft;
    stiffness / damping are minus its input derivatives with the smoothed switches xi held: the
    blended stage stiffness k_c2 + (k_c2 - k_c1)/2 (xi(th - phi) - xi(th + phi)) (k_c1 / k_c2
    within the atan tails), no damping from the friction; tau_rate its time derivative with the
    inputs frozen (central differences along the flywheel's motion, same tails)."""
    import math as m
    from gearrattle.fmu_export.cut import cut_model
    cut = cut_model(sim.model, "clutch", keep="a", system=sim.system, p=sim.p)
    e = cut.system("engine")
    pe = e.p0.copy()
    pe[e.index("param", "clutch.H_1")], pe[e.index("param", "clutch.H_2")] = 0.2, 1.0
    k1, k2, ph, sg = (pe[e.index("param", f"clutch.{k}")] for k in ("k_c1", "k_c2", "phi", "sigma"))
    xi = lambda v: 2 / m.pi * m.atan(sg * v)      # noqa: E731
    ix = {n: e.index("output", n) for n in e.output_names}
    x = np.array(e.x0, dtype=float)
    u = np.array(e.u0, dtype=float)
    for theta, w_rel, k_sharp in ((0.5 * ph, 2.0, k1), (3 * ph, -1.5, k2), (-2 * ph, 0.7, k2)):
        # inputs: the shaft angle that gives this theta (= phi_flywheel - phi_shaft), a slip speed
        y = e.outputs_at(0.0, x, pe, u)
        u[0] = y[ix["flywheel.phi"]] - theta
        u[1] = y[ix["flywheel.w"]] - w_rel
        y = e.outputs_at(0.0, x, pe, u)
        assert y[ix["clutch.theta"]] == pytest.approx(theta, rel=1e-9)
        assert y[ix["input_shaft.tau"]] == pytest.approx(y[ix["clutch.tau"]], rel=1e-12)
        k = y[ix["input_shaft.stiffness"]]
        assert k == pytest.approx(k2 + (k2 - k1) / 2 * (xi(theta - ph) - xi(theta + ph)), rel=1e-9)
        assert k == pytest.approx(k_sharp, rel=0.03)
        assert y[ix["input_shaft.damping"]] == 0.0
        # tau_rate = stiffness * w_flywheel (+ damping * a_flywheel), and the torque's actual slope
        assert y[ix["input_shaft.tau_rate"]] == pytest.approx(k * y[ix["flywheel.w"]], rel=1e-9)
        dt = 1e-7
        f = e.rhs(0.0, x, pe, u)
        tp = e.outputs_at(dt, x + dt * f, pe, u)[ix["input_shaft.tau"]]
        tm = e.outputs_at(-dt, x - dt * f, pe, u)[ix["input_shaft.tau"]]
        assert y[ix["input_shaft.tau_rate"]] == pytest.approx((tp - tm) / (2 * dt), rel=0.03)


def test_linearized_torque_input_law(sim):
    """The gearbox's TorqueInput applies tau + stiffness*(phi_ref - phi) + damping*(w_ref - w);
    with stiffness = damping = 0 it is the plain torque input."""
    from gearrattle.fmu_export.cut import cut_model
    cut = cut_model(sim.model, "clutch", keep="a", system=sim.system, p=sim.p)
    g = cut.system("gearbox")
    ix = {n: g.index("output", n) for n in g.output_names}
    rng = np.random.default_rng(3)
    x = np.array(g.x0, dtype=float) + rng.uniform(-1e-6, 1e-6, g.nx)
    for _ in range(5):
        u = dict(zip(g.input_names, g.u0))
        u.update({"clutch_torque.tau": rng.uniform(-20, 20), "clutch_torque.stiffness": rng.uniform(0, 4e3),
                  "clutch_torque.damping": rng.uniform(0, 1.0)})
        y = g.outputs_at(0.01, x, g.p0, [u[n] for n in g.input_names])
        u["clutch_torque.phi_ref"] = y[ix["pinion1.phi"]] + rng.uniform(-1e-3, 1e-3)
        u["clutch_torque.w_ref"] = y[ix["pinion1.w"]] + rng.uniform(-1, 1)
        uv = [u[n] for n in g.input_names]
        y = g.outputs_at(0.01, x, g.p0, uv)
        expect = (u["clutch_torque.tau"] + u["clutch_torque.stiffness"] * (u["clutch_torque.phi_ref"] - y[ix["pinion1.phi"]])
                  + u["clutch_torque.damping"] * (u["clutch_torque.w_ref"] - y[ix["pinion1.w"]]))
        assert y[ix["clutch_torque.torque"]] == pytest.approx(expect, rel=1e-12, abs=1e-9)
        # the pinion feels it
        a0 = g.outputs_at(0.01, x, g.p0, uv)[ix["pinion1.a"]]
        u2 = dict(u, **{"clutch_torque.tau": u["clutch_torque.tau"] + 1.0})
        a1 = g.outputs_at(0.01, x, g.p0, [u2[n] for n in g.input_names])[ix["pinion1.a"]]
        assert a1 - a0 > 0
    zero = dict(zip(g.input_names, g.u0), **{"clutch_torque.stiffness": 0.0, "clutch_torque.damping": 0.0,
                                             "clutch_torque.tau": 7.0, "clutch_torque.phi_ref": 123.0})
    y = g.outputs_at(0.0, x, g.p0, [zero[n] for n in g.input_names])
    assert y[ix["clutch_torque.torque"]] == 7.0


# ----------------------------------------------------------------------------------------------
# short horizon: ME (CVode) and CS in fmpy against the in-process run

def test_me_and_cs_trajectories_match_in_process_over_10ms(built, sim):
    outputs = ["mesh1.s", "mesh2.s", "pinion1.w", "pinion2.w", "wheel1.w", "wheel2.w", "flywheel.w"]
    res = _run_worker("short", fmu=built["mono"], t_end=T_SHORT, tol=TOL_FMU, outputs=outputs)
    # reference: DOPRI5 at rtol 1e-10 with the absolute tolerances scaled alike (as the FMU does)
    ref = sim.solve(T_SHORT, method="dopri5", rtol=1e-10, atol_scale=1e-4, sample_rate=1 / DT)
    loose = sim.solve(T_SHORT, method="dopri5", rtol=1e-6, sample_rate=1 / DT)
    for kind in ("CS", "ME"):
        r = res[kind]
        assert np.allclose(r["t"], ref.t, rtol=0, atol=1e-12)
        for o in outputs:
            err = np.max(np.abs(np.asarray(r[o]) - ref[o])) / np.max(np.abs(ref[o]))
            chaos_stats.record(f"{kind} {o}: deviation over 10 ms", err, 1e-5)
            assert err < 1e-5, f"{kind} {o}: relative deviation {err:.2e} over {T_SHORT} s"
    # the comparison can fail: the model's default tolerance does not reach 1e-5 on mesh s here
    err_loose = np.max(np.abs(loose["mesh1.s"] - ref["mesh1.s"])) / np.max(np.abs(ref["mesh1.s"]))
    chaos_stats.record("default tolerance: mesh1.s deviation over 10 ms", err_loose, 1e-5)
    assert err_loose > 1e-5


# ----------------------------------------------------------------------------------------------
# co-simulation: short-horizon convergence in the communication step, SSP in fmpy

def test_cosim_converges_to_the_monolithic_trajectory(built, sim):
    """Over 5 ms the two-FMU co-simulation approaches the monolithic run: second order in the
    step with the predictor-corrector, below 1e-5 with explicit ramps at 1e-4 s, and a staircase
    (no input derivatives: the engine's torque rate is dropped) is far worse."""
    T = 0.005
    steps = (1e-4, 2.5e-5)
    ref = sim.solve(T, method="dopri5", rtol=1e-10, atol_scale=1e-4, sample_rate=1 / DT)
    kinds = {"ramp": {"iterations": 0, "input_derivatives": True}, "pc": {"iterations": 1, "input_derivatives": True},
             "stair": {"iterations": 0, "input_derivatives": False}}
    configs = [{"step": h, **kw} for kw in kinds.values() for h in steps]
    out = _run_worker("cosim_configs", engine=built["engine"], gearbox=built["gearbox"], pairing=built["pairing"],
                      start=built["start_cut0"], t_end=T, configs=configs, record={"gearbox": ["pinion1.w"]},
                      tolerance=1e-10)
    errs = {}
    for (label, h), data in zip([(k, h) for k in kinds for h in steps], out):
        a = np.asarray(data["gearbox.pinion1.w"])
        errs[label, h] = float(np.max(np.abs(a - ref["pinion1.w"])) / np.max(np.abs(ref["pinion1.w"])))
    ratio = errs["pc", 1e-4] / errs["pc", 2.5e-5]
    chaos_stats.record("error ratio 1e-4 / 2.5e-5 (pc)", ratio, 8, upper=32, errs={f"{k} {h:g}": v for (k, h), v in errs.items()})
    assert 8 < ratio < 32, (errs, ratio)                   # 4x smaller step: 16x smaller error
    assert errs["pc", 1e-4] < 1e-5 and errs["ramp", 1e-4] < 1e-5, errs
    assert errs["ramp", 2.5e-5] < errs["ramp", 1e-4] / 2, errs
    assert errs["stair", 1e-4] > 100 * errs["ramp", 1e-4], errs
    assert errs["stair", 2.5e-5] < errs["stair", 1e-4] / 2, errs


def test_refinement_at_clutch_stage_changes(built, sim):
    """Over the first 20 ms (two clutch stage changes) the error of the 1e-4 s co-simulation is
    dominated by the steps in which the stage changes; refining exactly those (the stiffness
    handed over jumps) cuts it at least 2x, explicit and with 2 corrector passes."""
    T = 0.02
    ref = sim.solve(T, method="dopri5", rtol=1e-10, atol_scale=1e-4, sample_rate=1 / DT)
    ph = sim.system.p0[sim.system.index("param", "clutch.phi")]
    assert np.sum(np.diff((np.abs(ref["clutch.theta"]) > ph).astype(int)) != 0) >= 2
    configs = [{"step": 1e-4, "iterations": it, "refine": rf} for it in (0, 2) for rf in (1, 8)]
    out = _run_worker("cosim_configs", engine=built["engine"], gearbox=built["gearbox"], pairing=built["pairing"],
                      start=built["start_cut0"], t_end=T, configs=configs, record={"gearbox": ["pinion1.w"]},
                      tolerance=1e-10)
    err = [float(np.max(np.abs(np.asarray(o["gearbox.pinion1.w"]) - ref["pinion1.w"])) / np.max(np.abs(ref["pinion1.w"])))
           for o in out]
    assert [o["refined_steps"] >= 2 for o in out] == [False, True, False, True]
    chaos_stats.record("refined / unrefined error (explicit, 2 passes)", max(err[1] / err[0], err[3] / err[2]), 0.5)
    assert err[1] < err[0] / 2 and err[3] < err[2] / 2, err


def test_linearized_interface_stabilizes_the_explicit_coupling(built, sim):
    """The plain torque interface (no stiffness / damping handed over, the torque's slope
    extrapolated by the master) with explicit ramps doubles the gear index at 1e-4 s (the second
    clutch stage is seen once per step) at the first pair and raises it by ~45 % at the second; the
    linearized interface leaves ~1/8 and ~1/5 of that excess.  Windows [0.1, 0.6] s of 0.6 s runs,
    12 runs each against 24 monolithic ones.  Failure by chance (normal draws with the means and
    spreads of 16 runs each): mesh1 plain > 1.35 x and linearized within half the excess, mesh2
    plain above and linearized closer: <= 2e-5 each.  (With 3 runs against 6 and mesh2 held to the
    mesh1 claims, as before: ~40 %; mesh2's plain / monolithic was 1.30-1.74 over 4 seeds.)"""
    from gearrattle.fmu_export.cut import Interface, plain_pairing
    pairing = [Interface.from_dict(c) for c in built["pairing"]]
    plain = plain_pairing(pairing)
    assert len(plain) == 3 and all(c.derivative != "input_shaft.tau_rate" for c in plain)
    starts = built["starts_cut"][:N_LIN]
    starts_plain = [{k: dict(v) for k, v in sv.items()} for sv in starts]
    for sv in starts_plain:
        sv["gearbox"]["clutch_torque.stiffness"] = 0.0
    kw = dict(engine=built["engine"], gearbox=built["gearbox"], t_end=0.6, step=1e-4, window=[0.1, 0.6], iterations=0)
    jobs = {"lin": _start_worker("cosim", pairing=[c.to_dict() for c in pairing], starts=starts, **kw),
            "plain": _start_worker("cosim", pairing=[c.to_dict() for c in plain], starts=starts_plain, **kw)}
    mono = [sim.solve(0.6, x0=x).gear_indices(start=0.1, stop=0.6)
            for x in sim.perturbed_starts(2 * N_LIN, chaos_stats.PERTURBATION, chaos_stats.seed(9))]
    gi = {k: [o["gi"] for o in _finish_worker(j, 300)] for k, j in jobs.items()}
    for m in ("mesh1", "mesh2"):
        ref = np.mean([g[m] for g in mono])
        lin = np.mean([g[m] for g in gi["lin"]])
        pl = np.mean([g[m] for g in gi["plain"]])
        rise, share = (1.35, 0.5) if m == "mesh1" else (1.0, 1.0)
        chaos_stats.record(f"{m}: plain / monolithic G.I.", pl / ref, rise)
        chaos_stats.record(f"{m}: |lin - mono| / |plain - mono|", abs(lin - ref) / abs(pl - ref), share,
                           lin=[g[m] for g in gi["lin"]], plain=[g[m] for g in gi["plain"]], mono=[g[m] for g in mono])
        assert pl > rise * ref, (m, pl, ref)
        assert abs(lin - ref) < share * abs(pl - ref), (m, lin, pl, ref)


def test_ssp_package_runs_in_fmpy_as_a_staircase_jacobi_master(built, tmp_path):
    out = _run_worker("ssp", engine=built["engine"], gearbox=built["gearbox"], pairing=built["pairing"],
                      ssp=str(tmp_path / "Driveline.ssp"), t_end=0.01, step=1e-4)
    assert out["components"] == ["engine", "gearbox"]
    assert "gearbox.mesh1.a_rel" in out["columns"] and "engine.input_shaft.tau" in out["columns"]
    # fmpy's runner = our master with scheme="jacobi", no input derivatives, no iterations (its
    # zero start inputs change the first step only by ~1e-9 rad)
    for k, v in out["cmp"].items():
        assert v < 1e-6, (k, v)


# ----------------------------------------------------------------------------------------------
# gear index statistics (the slow part; full set in benchmarks/bench_fmu.py)

def test_cs_gear_index_matches_the_in_process_ensemble(statistics):
    _assert_same_mean(statistics["cs"], statistics["mono"]["late"], "CS in fmpy (starved, H = 0, [2, 3] s)")


def test_cosim_gear_index_matches_the_monolithic_ensemble(statistics):
    _assert_same_mean(statistics["cosim"], statistics["mono"]["cosim"],
                      f"co-simulation at {COSIM_STEP:g} s (starved, H = 0, window {COSIM_WINDOW} s)")


# ----------------------------------------------------------------------------------------------
# command lines

def test_cli_user_errors_are_one_line_exit_2(capsys, tmp_path):
    from gearrattle.cli_fmu import cosim_main, export_main
    cases = [
        (export_main, [MODEL, "--out", str(tmp_path / "x.fmu"), "--cut", "nope"], "cannot cut at 'nope'"),
        (export_main, [MODEL, "--out", str(tmp_path / "x.fmu"), "--cut", "flywheel"], "only compliant"),
        (export_main, [MODEL, "--out", str(tmp_path / "x.fmu"), "--cut", "clutch", "--side", "hub"], "side 'hub'"),
        (export_main, [MODEL, "--out", str(tmp_path / "x.txt")], "must end in .fmu"),
        (export_main, [MODEL, "--out", str(tmp_path / "x.fmu"), "--set", "clutch.H_1=x"], "not a number"),
        (export_main, [str(tmp_path / "none.toml"), "--out", str(tmp_path / "x.fmu")], "no such model file"),
        (cosim_main, [], "give either a model file or --fmus"),
        (cosim_main, ["--fmus", "a.fmu", "b.fmu"], "--fmus needs --pairing"),
        (cosim_main, ["--fmus", str(tmp_path / "a.fmu"), str(tmp_path / "b.fmu"), "--pairing",
                      str(tmp_path / "p.json")], "cannot read the pairing file"),
    ]
    for fn, argv, text in cases:
        assert fn(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and text in err, (argv, err)
        assert "Traceback" not in err
    assert not (tmp_path / "x.fmu").exists()
    assert export_main(["--help"]) == 0 and "--cut" in capsys.readouterr().out
    assert cosim_main(["--help"]) == 0 and "--step" in capsys.readouterr().out


# ----------------------------------------------------------------------------------------------

if __name__ == "__main__":
    name, args = sys.argv[1], json.loads(sys.argv[2])
    sys.path.insert(0, str(ROOT))
    result = WORKERS[name](**args)
    print("RESULT:" + json.dumps(result))
