"""LossyGear's bearing friction and its stuck mode (Modelica's LossyGear, components/lossy_gear.py),
against solutions derived by hand for J1 -- gear -- J2 with constant torques T1 on J1 and T2 on J2.

Stuck (both at rest): J1 holds tau_a = T1, J2 holds tau_b = T2, so the gear holds the loss torque
tau_loss = tau_a + tau_b / r = T1 + T2 / r, which it can while that lies between the backward and
the forward loss at w = 0 (Modelica's quadrant values at flange_a.tau = T1).  Rolling, the
accelerations follow from J1 a1 = T1 - tau_a, J2 a2 = T2 - tau_b, a1 = r a2 and the quadrant's
tau_b = -r (tau_a - tau_loss(tau_a)).  Every check holds at every output sample."""
from __future__ import annotations

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model, ModelError
from gearrattle.components import Constant, Inertia, LossyGear, ParameterError, Ramp, SpringDamper, Torque
from gearrattle.solver import solve

J1, J2, R = 0.5, 2.0, 2.0


def train(gear, T1, T2, w_start=0.0, energy=False, ramp=None):
    """J1 (torque T1, or a Ramp signal) -- gear -- J2 (torque T2), J1 starting at w_start."""
    m = Model("train")
    m.add(Inertia("J1", J=J1, w_start=w_start), Inertia("J2", J=J2), gear, Torque("drive1"), Torque("drive2"),
          ramp if ramp is not None else Constant("T1", k=T1), Constant("T2", k=T2))
    m.connect("J1.flange_b", f"{gear.name}.flange_a")
    m.connect(f"{gear.name}.flange_b", "J2.flange_a")
    m.connect("drive1.flange", "J1.flange_a")
    m.connect("drive2.flange", "J2.flange_b")
    m.connect(f"{ramp.name if ramp is not None else 'T1'}.y", "drive1.tau")
    m.connect("T2.y", "drive2.tau")
    return assemble(m, energy=energy)


def run(system, t_end, n=201, rtol=1e-11, method="dopri5"):
    t = np.linspace(0, t_end, n)
    return t, solve(system, t_out=t, x0=system.x0, method=method, rtol=rtol)


@pytest.mark.parametrize("method", ["dopri5", "scipy-DOP853"])      # the generated C and the Python System
@pytest.mark.parametrize("T2, stuck", [(-3.0, True), (-1.5, True), (-5.0, False), (-0.5, False)])
def test_a_gear_of_low_efficiency_locks_between_opposing_torques(T2, stuck, method):
    """eta = 0.5, T1 = 1: stuck iff (1 - 1/eta) T1 <= T1 + T2/r <= (1 - eta) T1, i.e. -4 <= T2 <= -1.
    Beyond -4, J2 drives backwards through the gear (flange_b drives, Modelica's quadrant 4):
    a1 = (T2 + r T1/eta) / (J2/r + r J1/eta); above -1, J1 drives forward (quadrant 1):
    a1 = (T1 + T2/(r eta)) / (J1 + J2/(r^2 eta))."""
    eta = 0.5
    t, sol = run(train(LossyGear("g", ratio=R, eta_mf1=eta, eta_mf2=eta), 1.0, T2), 2.0, method=method)
    if stuck:
        assert np.all(sol["J1.w"] == 0.0) and np.all(sol["J2.w"] == 0.0) and np.all(sol.mode[:, 0] == 0)
        np.testing.assert_allclose(sol["g.loss_torque"], 1.0 + T2 / R, rtol=1e-12)
        np.testing.assert_allclose(sol["g.tau_flange_a"], 1.0, rtol=1e-12)
    else:
        a1 = ((T2 + R * 1.0 / eta) / (J2 / R + R * J1 / eta) if T2 < -4 else
              (1.0 + T2 / (R * eta)) / (J1 + J2 / (R ** 2 * eta)))
        np.testing.assert_allclose(sol["J1.w"], a1 * t, rtol=1e-10, atol=1e-12)
        assert np.all(sol["g.loss_power"][1:] > 0)


def test_bearing_friction_alone_is_coulomb_friction_of_the_geared_train():
    """eta = 1, tau_bf = 0.4: the train J_eff = J1 + J2/r^2 accelerates at (T1 + T2/r - tau_bf)/J_eff;
    below the friction (T1 = 0.3) it stays at rest holding tau_loss = 0.3."""
    gear = LossyGear("g", ratio=R, tau_bf1=0.4, tau_bf2=0.4)
    j_eff = J1 + J2 / R ** 2
    t, sol = run(train(gear, 1.0, 0.0), 1.0)
    np.testing.assert_allclose(sol["J1.w"], (1.0 - 0.4) / j_eff * t, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol["g.loss_torque"][1:], 0.4, rtol=1e-10)
    t, sol = run(train(LossyGear("g", ratio=R, tau_bf1=0.4, tau_bf2=0.4), 0.3, 0.0), 1.0)
    assert np.all(sol["J1.w"] == 0.0)
    np.testing.assert_allclose(sol["g.loss_torque"], 0.3, rtol=1e-12)


def test_mesh_efficiency_and_bearing_friction_together_drive_by_the_quadrant():
    """eta_mf1 = eta_mf2 = 0.8, bearing friction tau_bf_a = 0.05 on flange_a's side and tau_bf_b = 0.1
    on flange_b's: tau_bf1 = eta tau_bf_a + tau_bf_b/r = 0.09, tau_bf2 = tau_bf_a/eta + tau_bf_b/r = 0.1125.
    Driven from flange_a (T1 = 2): tau_b = -r (eta tau_a - tau_bf1), a1 = (T1 - tau_bf1/eta)/(J1 + J2/(r^2 eta)).
    Driven from flange_b (T2 = 3; quadrant 2: tau_loss = (1 - 1/eta) tau_a + tau_bf2, so
    tau_b = -r (tau_a/eta - tau_bf2)): a1 = (T2 - r tau_bf2)/(J2/r + r J1/eta)."""
    eta, b1, b2 = 0.8, 0.09, 0.1125
    gear = LossyGear("g", ratio=R, eta_mf1=eta, eta_mf2=eta, tau_bf1=b1, tau_bf2=b2)
    t, sol = run(train(gear, 2.0, 0.0), 1.0)
    np.testing.assert_allclose(sol["J1.w"], (2.0 - b1 / eta) / (J1 + J2 / (R ** 2 * eta)) * t, rtol=1e-10)
    gear = LossyGear("g", ratio=R, eta_mf1=eta, eta_mf2=eta, tau_bf1=b1, tau_bf2=b2)
    t, sol = run(train(gear, 0.0, 3.0), 1.0)
    a1 = (3.0 - R * b2) / (J2 / R + R * J1 / eta)
    np.testing.assert_allclose(sol["J1.w"], a1 * t, rtol=1e-10)
    tau_a = -J1 * a1                                 # J1 is driven by the gear alone
    np.testing.assert_allclose(sol["g.loss_torque"][1:], (1 - 1 / eta) * tau_a + b2, rtol=1e-9)


@pytest.mark.parametrize("method", ["dopri5", "scipy-DOP853"])
def test_a_rolling_gear_comes_to_rest_and_stays_locked_exactly(method):
    """J1 at 1 rad/s, no torque, tau_bf = 0.4: w1 = 1 - tau_bf/J_eff t until rest at t = J_eff/tau_bf
    = 2.5 s, then exactly 0 (stuck, holding no torque), not chattering about zero."""
    j_eff = J1 + J2 / R ** 2
    t, sol = run(train(LossyGear("g", ratio=R, tau_bf1=0.4, tau_bf2=0.4), 0.0, 0.0, w_start=1.0), 4.0, n=401,
                 method=method)
    t_rest = j_eff / 0.4
    np.testing.assert_allclose(sol["J1.w"], np.maximum(1.0 - 0.4 / j_eff * t, 0.0), atol=1e-10)
    after = t > t_rest + 1e-6
    assert np.all(sol["J1.w"][after] == 0.0) and np.all(sol.mode[after, 0] == 0)
    assert sol.stats["mode_switches"] == 1            # one stick, no chatter


def test_breakaway_from_rest_when_a_rising_torque_reaches_the_friction():
    """T1 = 0.2 t from rest, tau_bf = 0.4: stuck until t* = 2 s, then w1 = 0.2 (t - t*)^2 / (2 J_eff)."""
    j_eff = J1 + J2 / R ** 2
    ramp = Ramp("T1", height=1.0, duration=5.0)
    t, sol = run(train(LossyGear("g", ratio=R, tau_bf1=0.4, tau_bf2=0.4), 0.0, 0.0, ramp=ramp), 4.0, n=401)
    expected = np.where(t < 2.0, 0.0, 0.2 * (t - 2.0) ** 2 / (2 * j_eff))
    np.testing.assert_allclose(sol["J1.w"], expected, atol=1e-10)
    assert np.all(sol["J1.w"][t <= 2.0] == 0.0)


def test_the_loss_dissipates_through_stuck_and_rolling_phases_and_the_energy_balance_closes():
    """A sine torque on J1 with a compliant load: the gear sticks and rolls both ways; input work =
    stored + dissipated to 1e-7 J and the gear's loss power is never negative."""
    from gearrattle.components import Sine
    m = Model("sine_train")
    m.add(Inertia("J1", J=J1), Inertia("J2", J=J2), LossyGear("g", ratio=R, eta_mf1=0.7, eta_mf2=0.6, tau_bf1=0.3,
                                                              tau_bf2=0.3 * 0.6 / 0.7 + 0.05),
          Torque("drive"), Sine("T", amplitude=2.0, f=1.0), SpringDamper("sd", k=50.0, d=0.5), Inertia("J3", J=1.0))
    m.connect("J1.flange_b", "g.flange_a")
    m.connect("g.flange_b", "J2.flange_a")
    m.connect("J2.flange_b", "sd.flange_a")
    m.connect("sd.flange_b", "J3.flange_a")
    m.connect("drive.flange", "J1.flange_a")
    m.connect("T.y", "drive.tau")
    s = assemble(m, energy=True)
    t = np.linspace(0, 3, 3001)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    assert np.any(sol.mode[:, 0] == 0) and np.any(sol.mode[:, 0] == 1) and np.any(sol.mode[:, 0] == -1)
    stored = sol["total.kinetic_energy"] + sol["total.potential_energy"]
    np.testing.assert_allclose(sol["energy.input_work"], stored + sol["energy.dissipated"], atol=1e-7)
    assert np.all(sol["g.loss_power"] >= -1e-12) and sol["energy.loss.g"][-1] > 0.05
    stuck = sol.mode[:, 0] == 0
    assert np.all(sol["J1.w"][stuck] == 0.0)


def test_a_gear_behind_a_spring_has_no_stuck_mode_to_offer_and_says_so():
    m = Model("sprung")
    m.add(Inertia("J0", J=5.0), SpringDamper("sd", k=10.0, d=0.1), Inertia("J1", J=J1),
          LossyGear("g", ratio=R, eta_mf1=0.9, eta_mf2=0.9), Inertia("J2", J=J2), Inertia("J3", J=9.0),
          SpringDamper("sd2", k=10.0, d=0.1))
    m.connect("J0.flange_b", "sd.flange_a")
    m.connect("sd.flange_b", "J1.flange_a")
    m.connect("J1.flange_b", "g.flange_a")
    m.connect("g.flange_b", "J2.flange_a")
    m.connect("J2.flange_b", "sd2.flange_a")
    m.connect("sd2.flange_b", "J3.flange_a")
    s = assemble(m)          # J1 is chosen as the root of its driveline: the gear's speed is a state
    assert s.mode_names == ["g"] and "J1.dw" in s.state_names


@pytest.mark.parametrize("params, text", [
    (dict(tau_bf1=-0.1), r"g\.tau_bf1 = -0\.1 N\*m: out of range"),
    (dict(tau_bf1=0.2, tau_bf2=0.3), r"g\.tau_bf2 = 0\.3: with both efficiencies 1 the bearing friction cannot depend"),
])
def test_bad_loss_parameters_are_one_line_naming_them(params, text):
    with pytest.raises(ParameterError, match=text) as info:
        LossyGear("g", **params)
    assert "\n" not in str(info.value)


def test_two_lossy_gears_in_one_rigid_train_are_refused_in_one_line():
    m = Model("two")
    m.add(Inertia("J1", J=J1), LossyGear("g1", ratio=2.0, eta_mf1=0.9, eta_mf2=0.9), Inertia("J2", J=J2),
          LossyGear("g2", ratio=3.0, eta_mf1=0.9, eta_mf2=0.9), Inertia("J3", J=1.0))
    m.connect("J1.flange_b", "g1.flange_a")
    m.connect("g1.flange_b", "J2.flange_a")
    m.connect("J2.flange_b", "g2.flange_a")
    m.connect("g2.flange_b", "J3.flange_a")
    with pytest.raises(ModelError, match=r"g2 and g1 turn in one rigid train: one lossy gear per rigid train") as e:
        assemble(m)
    assert "\n" not in str(e.value)


def _speed_driven(ramp_from, ramp_to, eta1, eta2):
    """Speed source (w from ramp_from to ramp_to over 2 s) -- gear -- J2: flange_a's speed is imposed."""
    from gearrattle.components import Speed
    m = Model("imposed")
    src, r = Speed("src"), Ramp("w", height=ramp_to - ramp_from, duration=2.0, offset=ramp_from)
    m.add(src, r, LossyGear("g", ratio=R, eta_mf1=eta1, eta_mf2=eta2), Inertia("J2", J=J2))
    m.connect("w.y", "src.w_ref")
    m.connect("src.flange", "g.flange_a")
    m.connect("g.flange_b", "J2.flange_a")
    return assemble(m, energy=True)


def test_an_imposed_speed_rolls_by_its_sign_and_the_driving_side_by_the_power():
    """w_a ramps from -2 to 2 rad/s (a = 2 rad/s^2), J2 is driven through the gear: tau_b = -J2 a/r.
    Backward (w < 0) J2 slows down and drives back: tau_a = eta2 J2 a/r^2; forward flange_a drives:
    tau_a = J2 a/(r^2 eta1).  The gear has no stuck mode (its speed is imposed); the loss never
    becomes negative and the energy balance closes."""
    eta1, eta2, a = 0.8, 0.6, 2.0
    s = _speed_driven(-2.0, 2.0, eta1, eta2)
    assert s.mode_names == []
    t = np.linspace(0, 2, 401)
    sol = solve(s, t_out=t, method="dopri5", rtol=1e-11)
    back, fwd = (t > 0) & (t < 0.999), (t > 1.001) & (t < 2.0)
    np.testing.assert_allclose(sol["g.tau_flange_a"][back], eta2 * J2 * a / R ** 2, rtol=1e-9)
    np.testing.assert_allclose(sol["g.tau_flange_a"][fwd], J2 * a / (R ** 2 * eta1), rtol=1e-9)
    assert np.all(sol["g.loss_power"] >= -1e-12)
    stored = sol["total.kinetic_energy"] - sol["total.kinetic_energy"][0]
    np.testing.assert_allclose(sol["energy.input_work"], stored + sol["energy.dissipated"], atol=1e-8)


def test_a_gear_tied_to_an_imposed_motion_through_a_spring_rolls_without_a_stuck_mode():
    """PrescribedSpeed -- spring -- J1 -- gear -- J2: w_a = w_imposed + the spring's slip, no single speed state,
    so no stuck mode; the energy balance still closes and the loss stays non-negative."""
    from gearrattle.components import PrescribedSpeed
    m = Model("tied")
    m.add(PrescribedSpeed("src", w0=3.0, w_c=20.0, orders=[1.0], amplitudes=[2.0]), SpringDamper("sd", k=200.0, d=0.2),
          Inertia("J1", J=J1), LossyGear("g", ratio=R, eta_mf1=0.7, eta_mf2=0.7, tau_bf1=0.1, tau_bf2=0.1),
          Inertia("J2", J=J2))
    m.connect("src.flange", "sd.flange_a")
    m.connect("sd.flange_b", "J1.flange_a")
    m.connect("J1.flange_b", "g.flange_a")
    m.connect("g.flange_b", "J2.flange_a")
    s = assemble(m, energy=True)
    assert s.mode_names == []
    t = np.linspace(0, 2, 2001)
    sol = solve(s, t_out=t, method="dopri5", rtol=1e-10)
    assert np.all(sol["g.loss_power"] >= -1e-12) and sol["energy.loss.g"][-1] > 0
    stored = sol["total.kinetic_energy"] + sol["total.potential_energy"]
    np.testing.assert_allclose(sol["energy.input_work"], stored - stored[0] + sol["energy.dissipated"], atol=1e-7)


def test_the_fmu_of_a_gear_that_locks_runs_in_fmpy_as_the_native_solver(tmp_path):
    """The hoist of docs/tutorial.md section 10 (a motor lifts a weight, is switched off, the gear
    holds the weight): its FMU's sources build as strict C99, and fmpy (CS and ME) follows the
    native solve and holds the drum exactly at rest."""
    import shutil
    if not shutil.which("gcc"):
        pytest.skip("no gcc")
    fmpy = pytest.importorskip("fmpy")
    from test_fmu_portable import STRICT, build_from_sources, unzip
    from gearrattle.components import Step
    from gearrattle.fmu_export.export import export_fmu
    m = Model("hoist")
    m.add(Torque("motor"), Step("T", height=-2.0, offset=2.0, startTime=0.5), Torque("load"), Constant("G", k=-0.6),
          Inertia("shaft", J=0.02, w_start=0.0), Inertia("drum", J=0.5),
          LossyGear("gear", ratio=2.0, eta_mf1=0.8, eta_mf2=0.8, tau_bf1=0.5, tau_bf2=0.5))
    for a, b in (("T.y", "motor.tau"), ("motor.flange", "shaft.flange_a"), ("shaft.flange_b", "gear.flange_a"),
                 ("gear.flange_b", "drum.flange_a"), ("drum.flange_b", "load.flange"), ("G.y", "load.tau")):
        m.connect(a, b)
    fmu = export_fmu(m, tmp_path / "hoist.fmu")
    build_from_sources(unzip(fmu, tmp_path / "u"), tmp_path / "strict.so", *STRICT)
    s = assemble(m)
    t = np.linspace(0, 2, 201)
    native = solve(s, t_out=t, method="dopri5", rtol=1e-10)
    rest = t[np.argmax((t > 0.5) & (native["drum.w"] == 0.0))]
    assert 0.9 < rest < 1.1
    for kind in ("CoSimulation", "ModelExchange"):
        res = fmpy.simulate_fmu(str(fmu), fmi_type=kind, stop_time=2.0, output_interval=0.01, output=["drum.w"])
        np.testing.assert_allclose(np.interp(t, res["time"], res["drum.w"]), native["drum.w"], atol=1e-5)
        assert np.all(res["drum.w"][res["time"] > rest + 0.02] == 0.0), kind
