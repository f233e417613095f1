"""A stick/slip clutch kept with the heavier body across a cut (fmu_export/cut.py, stick="joined").

The engine keeps the clutch (keep="a"): stuck, the heavy flywheel follows the light pinion's
motion.  Its stuck torque is solved for the two bodies joined (MotionInput acceleration='joined':
the pinion's inertia and the torque it feels from the cut), the gearbox's TorqueInput takes the
stuck inertia (added to the pinion's own), and the relative states across a slipping clutch take
up the jumps of the input motion at communication points (the rebase table), so that the
flywheel keeps its own motion.
"""
from __future__ import annotations

import ctypes
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
HYSTERESIS = {"clutch.H_1": 0.2, "clutch.H_2": 1.0}


def _joined_cut():
    from gearrattle.fmu_export.cut import cut_model
    from gearrattle.fmu_export.export import load_for_export
    sim = load_for_export(str(ROOT / "models" / "paper_idle.toml"), preset="starved", parameters=HYSTERESIS)
    return cut_model(sim.model, "clutch", keep="a", stick="joined", system=sim.system, p=sim.p)


def test_added_inertia_of_a_torque_input_joins_the_body():
    """u = tau + inertia*(a_ref - a) on a body J on a spring: (J + inertia) a = tau + inertia*a_ref - k*phi."""
    from gearrattle.assembly import Model, assemble
    from gearrattle.components import Fixed, Inertia, SpringDamper, TorqueInput
    m = Model("added")
    m.add(Inertia("body", J=2.0))
    m.add(TorqueInput("ti", coupling="linearized"))
    m.add(SpringDamper("spring", k=10.0, d=0.0))
    m.add(Fixed("ground"))
    m.connect("ti.flange", "body.flange_a")
    m.connect("body.flange_b", "spring.flange_a")
    m.connect("spring.flange_b", "ground.flange")
    s = assemble(m)
    rng = np.random.default_rng(3)
    names, on = s.input_names, s.output_names
    for _ in range(5):
        tau, inertia, a_ref, phi = rng.normal(size=4)
        inertia = abs(inertia)
        u = s.u0.copy()
        u[names.index("ti.tau")], u[names.index("ti.inertia")], u[names.index("ti.a_ref")] = tau, inertia, a_ref
        x = np.array([-phi, 0.0])                   # spring.phi_rel = ground - body
        a = (tau + inertia * a_ref - 10.0 * phi) / (2.0 + inertia)
        out = s.outputs_at(0.0, x, u=u)
        assert out[on.index("body.a")] == pytest.approx(a, rel=1e-12, abs=1e-12)
        assert out[on.index("ti.torque")] == pytest.approx(tau + inertia * (a_ref - a), rel=1e-12, abs=1e-12)
        assert out[on.index("ti.load")] == pytest.approx(-10.0 * phi, rel=1e-12, abs=1e-12)   # the spring's torque


def test_slip_monitor_integrates_the_slip_against_the_other_body():
    """slip_monitor='input': states slip and slip_abs integrate w_other - w and |w_other - w| (the
    body's speed w at the flange); the dynamics are those without the monitor; a plain torque input
    refuses it."""
    from gearrattle.assembly import Model, assemble
    from gearrattle.components import Fixed, Inertia, SpringDamper, TorqueInput
    from gearrattle.components.errors import ParameterError

    def build(monitor):
        m = Model("monitored")
        m.add(Inertia("body", J=2.0))
        m.add(TorqueInput("ti", coupling="linearized", slip_monitor=monitor))
        m.add(SpringDamper("spring", k=10.0, d=0.5))
        m.add(Fixed("ground"))
        m.connect("ti.flange", "body.flange_a")
        m.connect("body.flange_b", "spring.flange_a")
        m.connect("spring.flange_b", "ground.flange")
        return assemble(m)
    s, plain = build("input"), build("none")
    assert s.state_names[-2:] == ["ti.slip", "ti.slip_abs"] and "ti.w_other" in s.input_names
    rng = np.random.default_rng(5)
    for _ in range(6):
        phi, w, w_other, tau = rng.normal(size=4) * (1.0, 3.0, 3.0, 1.0)
        u = s.u0.copy()
        u[s.input_names.index("ti.w_other")], u[s.input_names.index("ti.tau")] = w_other, tau
        up = plain.u0.copy()
        up[plain.input_names.index("ti.tau")] = tau
        x = np.array([-phi, -w, 0.3, 0.7])          # spring.phi_rel, spring.w_rel = ground - body
        dx = s.rhs(0.0, x, u=u)
        slip = w_other - s.outputs_at(0.0, x, u=u)[s.output_names.index("body.w")]
        assert abs(slip - (w_other - w)) < 1e-12
        assert dx[2] == pytest.approx(slip, abs=1e-12) and dx[3] == pytest.approx(abs(slip), abs=1e-12)
        assert np.array_equal(dx[:2], plain.rhs(0.0, x[:2], u=up))
    with pytest.raises(ParameterError, match="slip_monitor"):
        TorqueInput("ti", coupling="plain", slip_monitor="input")


def test_stuck_clutch_torque_is_solved_for_the_joined_bodies():
    """Stuck: the clutch holds the flywheel (J_f) to the pinion (J_L) with the torque of the joined
    bodies, (J_L tau_eng - J_f T_o) / (J_f + J_L), T_o (input tau_load) the pinion's other
    torques; outputs the stuck inertia J_f (0 slipping) and the joined acceleration."""
    cut = _joined_cut()
    eng = cut.system("engine")
    assert eng.mode_names == ["clutch"] and "clutch.w_rel" in eng.state_names
    p = eng.parameter_vector(cut.part_parameters(cut.p_mono)["engine"])
    J_f = float(p[eng.param_names.index("flywheel.J")])
    J_L = float(p[eng.param_names.index("input_shaft.leader_inertia")])
    assert J_L == pytest.approx(1.38e-5) and J_f == pytest.approx(0.1)
    names, on = eng.input_names, eng.output_names
    x = np.array(eng.x0, float)
    u = eng.u0.copy()
    u[names.index("input_shaft.w")], u[names.index("input_shaft.a")] = 80.0, 50.0
    u[names.index("input_shaft.tau_load")] = -0.3
    out = eng.outputs_at(0.01, x, p, u, [0])
    tau_eng = out[on.index("engine.tau")]
    T_o = -0.3
    assert out[on.index("input_shaft.tau")] == pytest.approx((J_L * tau_eng - J_f * T_o) / (J_f + J_L), rel=1e-10)
    assert out[on.index("input_shaft.inertia")] == pytest.approx(J_f, rel=1e-12)
    assert out[on.index("input_shaft.a_ref")] == pytest.approx((tau_eng + T_o) / (J_f + J_L), rel=1e-10)
    dx = eng.rhs(0.01, x, p, u, [0])
    assert np.all(dx[:2] == 0.0)                    # stuck: the flywheel follows the input exactly
    assert eng.state_names[2] == "input_shaft.stuck_time" and dx[2] == 1.0   # the master's lock-up monitor
    # tau_rate is the slope of tau + inertia*a_ref, the torque that drives the joined bodies: stuck, the
    # engine's (a central difference in time, the inputs frozen)
    dt = 1e-7
    d_eng = (eng.outputs_at(0.01 + dt, x, p, u, [0])[on.index("engine.tau")]
             - eng.outputs_at(0.01 - dt, x, p, u, [0])[on.index("engine.tau")]) / (2 * dt)
    assert abs(d_eng) > 1e3 and out[on.index("input_shaft.tau_rate")] == pytest.approx(d_eng, rel=1e-6)
    slipping = eng.outputs_at(0.01, x, p, u, [1])
    assert slipping[on.index("input_shaft.inertia")] == 0.0
    assert slipping[on.index("input_shaft.a_ref")] == 50.0     # the input's own acceleration while slipping
    assert eng.rhs(0.01, x, p, u, [1])[2] == 0.0


def test_the_gearbox_watches_its_slip_against_the_flywheel():
    """The joined cut hands the flywheel's speed (and acceleration) to the gearbox's torque input,
    whose slip integrals the master watches (analysis roles: friction.across)."""
    cut = _joined_cut()
    rows = [c for c in cut.pairing if c.input == "clutch_torque.w_other"]
    assert [(c.source, c.output, c.target, c.derivative, c.factor) for c in rows] == [
        ("engine", "flywheel.w", "gearbox", "flywheel.a", 1.0)]
    across = cut.analysis_roles()["friction"]["across"]
    assert across == {"part": "gearbox", "slip": "clutch_torque.slip", "slip_abs": "clutch_torque.slip_abs"}
    gb = cut.system("gearbox")
    assert {across["slip"], across["slip_abs"]} <= set(gb.state_names)
    from gearrattle.fmu_export.cut import cut_model
    smooth = cut_model(cut.model, "clutch", keep="a", system=cut.mono, p=cut.p_mono)
    assert "across" not in smooth.analysis_roles()["friction"]
    assert not any(c.input.endswith(".w_other") for c in smooth.pairing)


@pytest.fixture(scope="module")
def joined_fmus(tmp_path_factory):
    from gearrattle.fmu_export.export import export_cut_fmus
    d = tmp_path_factory.mktemp("joined")
    return export_cut_fmus(str(ROOT / "models" / "paper_idle.toml"), d, preset="starved", parameters=HYSTERESIS,
                           keep="a", stick="joined")


def test_a_slipping_flywheel_keeps_its_speed_when_the_input_jumps(joined_fmus):
    """Between steps, a jump of the input speed moves the clutch's relative speed state, not the
    flywheel (slipping); stuck, the flywheel follows the input."""
    from gearrattle.fmu_export.slave import Slave
    paths, cut, _ = joined_fmus
    s = Slave("engine", paths["engine"], tolerance=1e-6, start_values=cut.start_values()["engine"], t_end=1.0,
              record=None)
    fmu = s.fmu

    def get(*names):
        vrs = (ctypes.c_uint * len(names))(*[s.vr(n) for n in names])
        vals = (ctypes.c_double * len(names))()
        fmu.fmi2GetReal(fmu.component, vrs, len(names), vals)
        return list(vals)

    def put(name, value):
        vrs, vals = (ctypes.c_uint * 1)(s.vr(name)), (ctypes.c_double * 1)(value)
        fmu.fmi2SetReal(fmu.component, vrs, 1, vals)
    try:
        assert get("input_shaft.inertia") == [pytest.approx(0.1)]          # starts stuck
        w_in = get("input_shaft.w")[0]
        put("input_shaft.w", w_in + 5.0)
        assert get("flywheel.w", "clutch.w_rel_out") == [pytest.approx(w_in + 5.0, abs=1e-12), 0.0]
        put("input_shaft.tau_load", -100.0)         # the pinion's other torques beyond what the clutch holds
        t = 0.0
        for _ in range(3):
            fmu.fmi2DoStep(fmu.component, t, 1e-4, 1)
            t += 1e-4
        w_fly, w_rel = get("flywheel.w", "clutch.w_rel_out")
        assert get("input_shaft.inertia") == [0.0] and abs(w_rel) > 1e-3                # slipping
        w_in = get("input_shaft.w")[0]
        put("input_shaft.w", w_in + 3.0)
        w_fly2, w_rel2 = get("flywheel.w", "clutch.w_rel_out")
        assert w_fly2 == pytest.approx(w_fly, abs=1e-12) and w_rel2 == pytest.approx(w_rel + 3.0, abs=1e-12)
    finally:
        s.free()


def test_joined_cosim_sticks_exactly_and_keeps_the_flywheel_speed(joined_fmus):
    """0.5 s of co-simulation at 1e-4 s: the clutch sticks with its slip speed exactly 0 while stuck,
    and the flywheel's mean speed stays that of the monolithic run (before the held added inertia
    and the rebase it climbed from 60 to 200 rad/s within 0.5 s: the heavy flywheel took the light
    pinion's errors).  Trajectory-free (the run is chaotic): the mean speed within 10 % of the idle
    speed (observed: see the closing note), the stuck share between 2 and 50 %."""
    from gearrattle.fmu_export.cosim import cosim_fmus, cosim_info
    paths, cut, sim = joined_fmus
    res = cosim_fmus(paths, cut.pairing, t_end=0.5, step=1e-4, start_values=cut.start_values(), info=cosim_info(cut))
    stuck = res["engine.input_shaft.inertia"] > 0
    assert 0.02 < stuck.mean() < 0.5
    assert np.all(res["engine.clutch.w_rel_out"][stuck] == 0.0)
    w = res["engine.flywheel.w"][res.t >= 0.1]
    w_idle = float(sim.system.p0[sim.system.param_names.index("w0")])   # the mean speed the engine balances at
    assert abs(w.mean() - w_idle) < 0.02 * w_idle                          # observed: 0.1 %
    # slipping over a whole step, the flywheel's speed changes by its own acceleration only (trapezoid
    # rule on the samples): the rebase and the consistent ramps (observed rms 1.6e-4 rad/s; before:
    # 0.5 rad/s, the pinion's corrections handed to the flywheel)
    fly_w, fly_a, h = res["engine.flywheel.w"], res["engine.flywheel.a"], res.t[1] - res.t[0]
    slipping = ~stuck[:-1] & ~stuck[1:]
    err = np.diff(fly_w) - 0.5 * (fly_a[1:] + fly_a[:-1]) * h
    assert slipping.sum() > 1000 and np.sqrt(np.mean(err[slipping] ** 2)) < 2e-3


def test_joined_cut_matches_the_monolithic_ensemble(tmp_path):
    """6 co-simulation runs with the engine keeping the clutch (keep a, stick joined; starved,
    H = (0.2, 1) N*m, 1e-4 s, 1.6 s, window [0.8, 1.6] s) against 6 monolithic ones, through
    ``gearrattle cosim --json --compare``.  The stuck share must agree to 20 %, each G.I. to 10 %,
    up to the sampling error: Welch-t bounds of P = 1e-3 / 3 (chaos_stats.agreement), so the test
    fails by chance with probability below 1e-3 for true differences within those margins.
    Measured at 3 s (8 co-simulation runs against 32 monolithic): stuck 10.8 +- 0.6 % vs
    10.3 +- 0.2 %, G.I. mesh1 +4.5 %, mesh2 +7.8 % (before the gearbox's slip monitor: +14 %, the
    short lock-ups inside a step missed); the smoothed clutch gave 0.06 % stuck samples, which
    fails by > 10 s.e."""
    from cosim_ensemble import disagreements, run_compare
    report, _ = run_compare(["--keep", "a", "--stick", "joined"], HYSTERESIS, 6, tmp_path)
    assert len(report["runs"]) == len(report["monolithic"]["runs"]) == 6
    bad = disagreements(report, 0.1, "across the joined cut")
    assert not bad, "joined co-simulation vs monolithic: " + "; ".join(bad)
