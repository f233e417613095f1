"""Bearing drag, harmonic torque source (with mean = "balance"), ideal gear and ground, on assembled
systems: the law at given states, analytic solutions of small models, the reflected inertia."""
import math

import numpy as np
import pytest

from gearrattle.assembly import Model, assemble
from gearrattle.assembly.model_file import load_model
from gearrattle.components import (
    BearingDrag,
    Fixed,
    HarmonicTorque,
    IdealGear,
    Inertia,
    ParameterError,
    PrescribedSpeed,
    Spring,
    SpringDamper,
)
from gearrattle.solver import solve

PAPER = "models/paper_idle.toml"


def _y(system, t, x, p=None):
    return dict(zip(system.output_names, system.outputs_at(t, x, p)))


# ------------------------------------------------------------------ BearingDrag
@pytest.fixture(scope="module")
def spinning():
    m = Model("spin", [Inertia("gear", J=1e-3), BearingDrag("drag", T_0=0.03, c_v=2e-4, sigma=1e3)],
              [("gear.flange_b", "drag.flange")])
    return assemble(m, w0=0.0)


def test_bearing_drag_opposes_rotation_and_dissipates(spinning):
    s = spinning
    for w in (-200.0, -3.0, -1e-2, -1e-4, 1e-4, 1e-2, 3.0, 200.0):
        x = np.array([0.0, w])
        y = _y(s, 0.0, x)
        T = 0.03 * (2 / math.pi) * math.atan(1e3 * w) + 2e-4 * w
        assert y["drag.tau"] == pytest.approx(-T, rel=1e-13)            # torque on the gear
        assert y["drag.tau"] * w < 0                                   # opposes the rotation
        assert y["drag.loss_power"] == pytest.approx(T * w, rel=1e-13)
        assert y["drag.loss_power"] > 0
        assert y["gear.a"] == pytest.approx(-T / 1e-3, rel=1e-13)
        if abs(w) >= 3.0:     # |w| >> 1/sigma: Coulomb + viscous
            assert abs(y["drag.tau"]) == pytest.approx(0.03 + 2e-4 * abs(w), abs=0.03 * 2 / (math.pi * 1e3 * abs(w)))
    y0 = _y(s, 0.0, np.array([0.0, 0.0]))
    assert y0["drag.tau"] == 0.0 and y0["drag.loss_power"] == 0.0


def test_bearing_drag_coast_down_matches_the_analytic_solution():
    """J w' = -T_0 - c w (w > 0): w(t) = (w0 + T_0/c) exp(-c t / J) - T_0 / c."""
    J, T0, c, w0 = 1e-3, 0.01, 1e-4, 50.0
    m = Model("coast", [Inertia("gear", J=J), BearingDrag("drag", T_0=T0, c_v=c, sigma=1e6)],
              [("gear.flange_b", "drag.flange")])
    s = assemble(m, w0=w0, energy=True)
    res = solve(s, 2.0, sample_rate=100, method="scipy-DOP853", rtol=1e-11)
    t = res.t
    w_exact = (w0 + T0 / c) * np.exp(-c * t / J) - T0 / c
    assert np.all(w_exact > 1.0)
    # (sigma = 1e6: the smoothed sgn differs from 1 by < 2/(pi sigma w) ~ 1e-7 relative)
    np.testing.assert_allclose(res["gear.w"], w_exact, rtol=1e-7)
    # all the kinetic energy lost went into the drag
    ke = res["total.kinetic_energy"]
    np.testing.assert_allclose(ke[0] - ke, res["energy.dissipated"], rtol=1e-7, atol=1e-12)


def test_bearing_drag_parameters_are_validated():
    with pytest.raises(ParameterError, match=r"drag\.T_0"):
        BearingDrag("drag", T_0=-0.1)
    with pytest.raises(ParameterError, match=r"drag\.c_v"):
        BearingDrag("drag", c_v=-1.0)
    with pytest.raises(ParameterError, match=r"drag\.sigma"):
        BearingDrag("drag", sigma=0.0)


# ------------------------------------------------------------------ HarmonicTorque
ORDERS, AMPS, PHASES = [2.0, 4.0, 6.5], [3.0, -1.2, 0.4], [0.3, -1.1, 2.0]
WC, JF, MEAN = 78.5, 0.1, 0.25


def _fourier(t):
    t = np.asarray(t, float)
    return MEAN + sum(A * np.cos(k * WC * t + ph) for k, A, ph in zip(ORDERS, AMPS, PHASES))


@pytest.fixture(scope="module")
def driven():
    m = Model("driven", [HarmonicTorque("src", mean=MEAN, w_c=WC, orders=ORDERS, amplitudes=AMPS, phases=PHASES),
                         Inertia("fly", J=JF)], [("src.flange", "fly.flange_a")])
    return assemble(m, w0=80.0, energy=True)


def test_harmonic_torque_reproduces_its_fourier_series(driven):
    s = driven
    rng = np.random.default_rng(3)
    for t in rng.uniform(0, 2, 20):
        x = rng.normal(size=s.nx)
        y = _y(s, t, x)
        assert y["src.torque"] == pytest.approx(float(_fourier(t)), rel=1e-12, abs=1e-12)
        assert y["src.tau"] == pytest.approx(float(_fourier(t)), rel=1e-12, abs=1e-12)
        assert y["fly.a"] == pytest.approx(float(_fourier(t)) / JF, rel=1e-12, abs=1e-12)
        assert y["src.power"] == pytest.approx(float(_fourier(t)) * y["fly.w"], rel=1e-12, abs=1e-12)
    # the series over one crank period (order 6.5 repeats after 2 periods) has the given mean
    tt = np.linspace(0, 2 * 2 * math.pi / WC, 4001)[:-1]
    torques = [_y(s, t, np.zeros(s.nx))["src.torque"] for t in tt[::20]]
    assert np.mean(torques) == pytest.approx(MEAN, abs=0.05)


def test_harmonic_torque_integrates_to_the_analytic_speed_with_zero_mean_swing(driven):
    """J w' = T(t): w = w(0) + [mean t + sum A (sin(k wc t + ph) - sin ph)/(k wc)] / J. The start speed is
    set so that the oscillating part has zero mean (the idle speed holds at w0 on average)."""
    s = driven
    res = solve(s, 0.5, sample_rate=2000, method="scipy-DOP853", rtol=1e-11)
    t = res.t
    swing = sum(A * np.sin(k * WC * t + ph) / (k * WC) for k, A, ph in zip(ORDERS, AMPS, PHASES)) / JF
    w_exact = 80.0 + MEAN * t / JF + swing
    np.testing.assert_allclose(res["fly.w"], w_exact, rtol=1e-9)
    # input work = kinetic energy gained
    ke = res["total.kinetic_energy"]
    np.testing.assert_allclose(res["energy.input_work"], ke - ke[0], rtol=1e-7, atol=1e-9)


def test_harmonic_torque_validation():
    with pytest.raises(ParameterError, match=r"src\.amplitudes"):
        HarmonicTorque("src", w_c=10.0, orders=[1, 2], amplitudes=[1.0])
    with pytest.raises(ParameterError, match=r"src\.orders"):
        HarmonicTorque("src", w_c=10.0, orders=[0, 2], amplitudes=[1.0, 1.0])
    with pytest.raises(ParameterError, match=r"src\.w_c"):
        HarmonicTorque("src", w_c=0.0)


@pytest.fixture(scope="module")
def paper():
    model, presets = load_model(PAPER)
    return model, assemble(model)


def test_balance_mean_makes_the_paper_models_mean_input_power_equal_its_losses(paper):
    """At the reference state (the driveline turning rigidly at w0) the cycle-mean input power equals the loss."""
    model, s = paper
    x0 = s.reference_state()
    eng = model["engine"]
    period = 2 * math.pi / eng.values["w_c"]
    ts = np.linspace(0, period, 2001)[:-1]       # the orders are integers: one crank period
    y = [_y(s, t, x0) for t in ts]
    pin = np.mean([v["total.power_in"] for v in y])
    loss = y[0]["total.loss_power"]
    assert loss > 0
    assert pin == pytest.approx(loss, rel=1e-9)
    # independent: only the two bearing drags dissipate when the driveline turns rigidly
    w_f = y[0]["flywheel.w"]
    expect = 0.0
    for mesh, drag in (("mesh1", "drag1"), ("mesh2", "drag2")):
        w = w_f * model[mesh].values["r_P"] / model[mesh].values["r_S"]
        expect += model[drag].values["T_0"] * (2 / math.pi) * math.atan(model[drag].values["sigma"] * w) * w
    assert loss == pytest.approx(expect, rel=1e-12)
    i = s.param_names.index("engine.mean")
    assert s.p0[i] == pytest.approx(expect / w_f, rel=1e-12)


def test_balance_mean_is_re_resolved_when_the_losses_change(paper):
    model, s = paper
    i = s.param_names.index("engine.mean")
    p2 = s.parameter_vector({"drag1.T_0": 0.06, "drag2.T_0": 0.06})
    assert p2[i] == pytest.approx(2 * s.p0[i], rel=1e-9)


def test_balance_mean_holds_the_idle_speed_with_a_viscous_drag():
    """J w' = mean + A cos(wc t + ph) - c w: the periodic solution has mean speed mean/c exactly, so the
    idle speed holds at w0 only with mean = c*w0."""
    c, w0 = 0.02, 10.0
    m = Model("bal", [HarmonicTorque("src", mean="balance", w_c=20.0, orders=[1], amplitudes=[2.0], phases=[1.2]),
                      Inertia("fly", J=0.05), BearingDrag("drag", T_0=0.0, c_v=c)],
              [("src.flange", "fly.flange_a"), ("fly.flange_b", "drag.flange")])
    s = assemble(m, w0=w0)
    assert s.p0[s.param_names.index("src.mean")] == pytest.approx(c * w0, rel=1e-9)


# ------------------------------------------------------------------ IdealGear and Fixed
@pytest.mark.parametrize("ratio", [3.0, 0.4, -2.0])
def test_ideal_gear_reflects_an_inertia_as_J_ratio_squared(ratio):
    """ground -- spring k -- gear.flange_b | gear.flange_a -- J: phi_J = ratio * phi_b, so the spring
    sees J*ratio^2 and omega = sqrt(k / (J ratio^2))."""
    k, J = 1000.0, 0.01
    m = Model("g", [Fixed("ground"), Spring("k", k=k), IdealGear("gear", ratio=ratio), Inertia("J", J=J)],
              [("ground.flange", "k.flange_a"), ("k.flange_b", "gear.flange_b"), ("gear.flange_a", "J.flange_a")])
    s = assemble(m)
    assert s.state_names == ["k.phi_rel", "k.w_rel"]
    ev = np.linalg.eigvals(s.jac(0.0, s.x0))
    assert np.max(np.abs(ev.real)) < 1e-9
    assert np.max(ev.imag) == pytest.approx(math.sqrt(k / (J * ratio ** 2)), rel=1e-12)
    # speed scales by the ratio, torque by 1/ratio: the gear transmits the power unchanged
    x = np.array([0.013, -0.7])
    y = _y(s, 0.0, x)
    assert y["J.w"] == pytest.approx(ratio * y["k.w_rel"], rel=1e-14)
    assert y["J.phi"] == pytest.approx(ratio * y["k.phi_rel"], rel=1e-14)
    torque_J = J * y["J.a"]
    assert torque_J == pytest.approx(-k * 0.013 / ratio, rel=1e-12)       # the spring pulls back, / ratio
    assert torque_J * y["J.w"] == pytest.approx(y["k.tau"] * y["k.w_rel"], rel=1e-12)


def test_ideal_gear_the_other_way_round_reflects_J_over_ratio_squared():
    k, J, ratio = 1000.0, 0.01, 3.0
    m = Model("g", [Fixed("ground"), Spring("k", k=k), IdealGear("gear", ratio=ratio), Inertia("J", J=J)],
              [("ground.flange", "k.flange_a"), ("k.flange_b", "gear.flange_a"), ("gear.flange_b", "J.flange_a")])
    s = assemble(m)
    ev = np.linalg.eigvals(s.jac(0.0, s.x0))
    assert np.max(ev.imag) == pytest.approx(math.sqrt(k * ratio ** 2 / J), rel=1e-12)


def test_two_masses_across_an_ideal_gear():
    """J1 -- spring -- J2a, with J2b rigidly behind a gear of ratio r: J2 = J2a + J2b r^2 (phi_a = r phi_b)."""
    k, J1, J2a, J2b, r = 500.0, 0.05, 0.01, 0.002, 2.5
    m = Model("g2", [Inertia("J1", J=J1), Spring("k", k=k), Inertia("J2a", J=J2a), IdealGear("gear", ratio=r),
                     Inertia("J2b", J=J2b)],
              [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2a.flange_a"), ("J2a.flange_b", "gear.flange_b"),
               ("gear.flange_a", "J2b.flange_a")])
    s = assemble(m)
    J2 = J2a + J2b * r ** 2
    ev = np.linalg.eigvals(s.jac(0.0, s.x0))
    assert np.max(ev.imag) == pytest.approx(math.sqrt(k * (J1 + J2) / (J1 * J2)), rel=1e-12)


def test_ideal_gear_ratio_zero_is_rejected():
    with pytest.raises(ParameterError, match=r"gear\.ratio"):
        IdealGear("gear", ratio=0.0)


def test_fixed_holds_its_flange_and_removes_the_degree_of_freedom():
    """Spring to a ground held at phi0: the inertia oscillates about phi0 with omega = sqrt(k/J)."""
    k, J, phi0 = 200.0, 0.02, 0.3
    m = Model("f", [Fixed("ground", phi0=phi0), SpringDamper("sd", k=k, d=0.0), Inertia("J", J=J)],
              [("ground.flange", "sd.flange_a"), ("sd.flange_b", "J.flange_a")])
    s = assemble(m)
    assert s.state_names == ["sd.phi_rel", "sd.w_rel"]
    y = _y(s, 1.7, np.array([0.05, 0.0]))
    assert y["J.phi"] == pytest.approx(phi0 + 0.05, rel=1e-14)
    assert y["J.a"] == pytest.approx(-k * 0.05 / J, rel=1e-14)
    ev = np.linalg.eigvals(s.jac(0.0, s.x0))
    assert np.max(ev.imag) == pytest.approx(math.sqrt(k / J), rel=1e-12)


def test_prescribed_speed_imposes_its_motion():
    """PrescribedSpeed -- spring -- J: the spring sees the imposed angle w0 t + sum dw/(k wc)(cos ph - cos(.))."""
    w0, wc, dw, ph = 5.0, 3.0, 0.8, 0.4
    m = Model("p", [PrescribedSpeed("drive", w0=w0, w_c=wc, orders=[2.0], amplitudes=[dw], phases=[ph]),
                    Spring("k", k=50.0), Inertia("J", J=0.1)],
              [("drive.flange", "k.flange_a"), ("k.flange_b", "J.flange_a")])
    s = assemble(m)
    t = 0.37
    x = np.array([0.02, 0.1])
    y = _y(s, t, x)
    phi_d = w0 * t + dw / (2 * wc) * (math.cos(ph) - math.cos(2 * wc * t + ph))
    w_d = w0 + dw * math.sin(2 * wc * t + ph)
    assert y["J.phi"] == pytest.approx(phi_d + 0.02, rel=1e-13)
    assert y["J.w"] == pytest.approx(w_d + 0.1, rel=1e-13)
    # relative acceleration = -k q / J - (imposed acceleration)
    a_d = 2 * wc * dw * math.cos(2 * wc * t + ph)
    assert y["k.a_rel"] == pytest.approx(-50.0 * 0.02 / 0.1 - a_d, rel=1e-12)


def test_prescribed_speed_source_power_closes_the_energy_balance():
    """PrescribedSpeed on an inertia -- damped spring -- inertia -- drag: the work the kinematic
    source does (its reaction torque times its speed, <name>.power) equals the change of kinetic
    and elastic energy plus the dissipated energy."""
    from gearrattle.components import Damper
    m = Model("pe", [PrescribedSpeed("drive", w0=40.0, w_c=40.0, orders=[1.0, 2.0], amplitudes=[3.0, 1.0]),
                     Inertia("J0", J=0.02), SpringDamper("sd", k=400.0, d=0.3), Inertia("J1", J=0.05),
                     Damper("loss", d=0.05), Fixed("ground")],
              [("drive.flange", "J0.flange_a"), ("J0.flange_b", "sd.flange_a"), ("sd.flange_b", "J1.flange_a"),
               ("J1.flange_b", "loss.flange_a"), ("loss.flange_b", "ground.flange")])
    s = assemble(m, energy=True, w0=40.0)
    assert "drive.power" in s.output_names
    res = solve(s, 1.0, sample_rate=200, method="scipy-DOP853", rtol=1e-11)
    E = res["total.kinetic_energy"] + res["total.potential_energy"]
    W, D = res["energy.input_work"], res["energy.dissipated"]
    # J1 starts at rest (its tree edge is the drag to ground): the source spins it up and drives the losses
    assert E[-1] - E[0] > 10.0 and D[-1] > 10.0
    np.testing.assert_allclose(E - E[0] + D, W, rtol=0, atol=1e-7 * W[-1])


def test_periodic_start_speed_only_counts_the_roots_own_subsystem():
    """Two independent drivelines in one model: a source on J1, nothing on J2--k--J3. J1 starts at
    w0 + A sin(ph)/(J1 wc) (zero-mean swing); J2 has no excitation and must start at w0."""
    m = Model("two", [HarmonicTorque("src", mean=0.0, w_c=20.0, orders=[1], amplitudes=[2.0], phases=[1.2]),
                      Inertia("J1", J=0.05), Inertia("J2", J=0.5), Spring("k", k=10.0), Inertia("J3", J=0.1)],
              [("src.flange", "J1.flange_a"), ("J2.flange_b", "k.flange_a"), ("k.flange_b", "J3.flange_a")])
    s = assemble(m, w0=10.0)
    x0 = dict(zip(s.state_names, s.x0))
    assert x0["J2.dw"] == 0.0
    assert x0["J1.dw"] == pytest.approx(2.0 * math.sin(1.2) / (0.05 * 20.0), rel=1e-12)
