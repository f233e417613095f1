"""LossyGear (Modelica's LossyGear with one constant efficiency, no bearing friction;
components/lossy_gear.py, the assembler's lossy constraints): eta = 1 is IdealGear; with eta < 1
the driven flange gets eta times the driving flange's power, whichever flange drives, with the
accelerations derived by hand for both; a speed reversal under load switches the direction of
the power flow; the loss always dissipates (the energy balance closes, the loss is (1 - eta)
times the driving power)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model, ModelError
from gearrattle.components import (Brake, Constant, IdealGear, Inertia, LossyGear, ParameterError, Sine,
                                   SpringDamper, Step, Torque)
from gearrattle.solver import solve

J1, J2, RATIO = 0.5, 2.0, 2.0


def gear_train(gear, *, drive_at="J1", signal=None, w_start=0.0, load=True, energy=True):
    """J1 -- gear -- J2 (-- spring-damper -- J3 when ``load``), a torque from ``signal`` on ``drive_at``
    (J1, or J2 without the load)."""
    m = Model("train")
    m.add(Inertia("J1", J=J1, w_start=w_start), Inertia("J2", J=J2), gear, Torque("drive"),
          signal if signal is not None else Constant("T", k=1.0))
    m.connect("J1.flange_b", f"{gear.name}.flange_a")
    m.connect(f"{gear.name}.flange_b", "J2.flange_a")
    if load:
        m.add(SpringDamper("sd", k=100.0, d=0.5), Inertia("J3", J=1.0))
        m.connect("J2.flange_b", "sd.flange_a")
        m.connect("sd.flange_b", "J3.flange_a")
    m.connect("drive.flange", {"J1": "J1.flange_a", "J2": "J2.flange_b"}[drive_at])
    m.connect(f"{signal.name if signal is not None else 'T'}.y", "drive.tau")
    return assemble(m, energy=energy)


def test_with_eta_one_it_is_the_ideal_gear():
    t = np.linspace(0, 2, 201)
    a, b = (gear_train(g, signal=Sine("T", amplitude=2.0, f=1.0), energy=False)
            for g in (LossyGear("g", ratio=RATIO, eta_mf1=1.0, eta_mf2=1.0), IdealGear("g", ratio=RATIO)))
    sa, sb = (solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-11) for s in (a, b))
    for key in ("J1.w", "J2.w", "J3.w", "J1.phi", "sd.tau"):    # rows from the dense output (4th order):
        np.testing.assert_allclose(sa[key], sb[key], atol=1e-9)  # 9e-10 apart at most, observed
    np.testing.assert_allclose(sa["g.loss_power"], 0.0, atol=1e-12)


@pytest.mark.parametrize("eta", [0.9, 0.6])
def test_driving_from_flange_a_the_output_power_is_eta_times_the_input(eta):
    """T = 1 N*m on J1 from rest: a_2 = eta r T / (J2 + eta r^2 J1), tau_b = -eta r tau_a."""
    s = gear_train(LossyGear("g", ratio=RATIO, eta_mf1=eta, eta_mf2=eta), load=False)
    t = np.linspace(0, 1, 51)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-11)
    a2 = eta * RATIO / (J2 + eta * RATIO ** 2 * J1)
    np.testing.assert_allclose(sol["J2.w"], a2 * t, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol["J1.w"], RATIO * a2 * t, rtol=1e-10, atol=1e-12)
    p_a, p_b = sol["g.tau_flange_a"] * sol["J1.w"], sol["g.tau_flange_b"] * sol["J2.w"]
    assert np.all(p_a[1:] > 0)
    np.testing.assert_allclose(-p_b[1:] / p_a[1:], eta, rtol=1e-10)
    np.testing.assert_allclose(sol["g.loss_power"], (1 - eta) * p_a, atol=1e-12)


@pytest.mark.parametrize("eta", [0.9, 0.6])
def test_driving_from_flange_b_the_output_power_is_eta_times_the_input(eta):
    """T = 1 N*m on J2: a_2 = T / (J2 + r^2 J1 / eta), tau_a = -eta tau_b / r."""
    s = gear_train(LossyGear("g", ratio=RATIO, eta_mf1=eta, eta_mf2=eta), drive_at="J2", load=False)
    t = np.linspace(0, 1, 51)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-11)
    a2 = 1.0 / (J2 + RATIO ** 2 * J1 / eta)
    np.testing.assert_allclose(sol["J2.w"], a2 * t, rtol=1e-10, atol=1e-12)
    p_a, p_b = sol["g.tau_flange_a"] * sol["J1.w"], sol["g.tau_flange_b"] * sol["J2.w"]
    assert np.all(p_b[1:] > 0)
    np.testing.assert_allclose(-p_a[1:] / p_b[1:], eta, rtol=1e-10)
    np.testing.assert_allclose(sol["g.loss_power"], (1 - eta) * p_b, atol=1e-12)


def test_a_reversal_under_load_switches_the_power_flow():
    """J1 at 3 rad/s braked by T = -1 N*m on J1: first J2 drives back through the gear (its energy goes to
    the brake): a_2 = T r / (J1 r^2 + eta J2); past w = 0 the torque drives J1 and J2 backwards:
    a_2 = eta r T / (J2 + eta r^2 J1)."""
    eta = 0.7
    s = gear_train(LossyGear("g", ratio=RATIO, eta_mf1=eta, eta_mf2=eta), signal=Constant("T", k=-1.0), w_start=3.0, load=False)
    t = np.linspace(0, 4, 401)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-11)
    back = -RATIO / (J1 * RATIO ** 2 + eta * J2)
    forward = -eta * RATIO / (J2 + eta * RATIO ** 2 * J1)
    w2_start = 3.0 / RATIO
    t_rest = -w2_start / back
    assert 0.5 < t_rest < 3.5
    expected = np.where(t < t_rest, w2_start + back * t, forward * (t - t_rest))
    np.testing.assert_allclose(sol["J2.w"], expected, atol=1e-9)
    p_a, p_b = sol["g.tau_flange_a"] * sol["J1.w"], sol["g.tau_flange_b"] * sol["J2.w"]
    before, after = (t > 0.01) & (t < t_rest - 0.01), t > t_rest + 0.01
    np.testing.assert_allclose(-p_a[before] / p_b[before], eta, rtol=1e-9)
    np.testing.assert_allclose(-p_b[after] / p_a[after], eta, rtol=1e-9)
    assert np.all(sol["g.loss_power"] >= -1e-12)


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_the_loss_always_dissipates_and_the_energy_balance_closes(method):
    """A sine torque on J1 with a compliant load: the power flows both ways; input work = kinetic +
    elastic + dissipated, and the gear's loss is (1 - eta) times the driving power, integrated apart."""
    eta = 0.75
    s = gear_train(LossyGear("g", ratio=RATIO, eta_mf1=eta, eta_mf2=eta), signal=Sine("T", amplitude=2.0, f=1.0))
    t = np.linspace(0, 3, 3001)
    sol = solve(s, t_out=t, x0=s.x0, method=method, rtol=1e-10)
    p_a, p_b = sol["g.tau_flange_a"] * sol["J1.w"], sol["g.tau_flange_b"] * sol["J2.w"]
    assert np.any(p_a > 0.05) and np.any(p_b > 0.05)            # both directions happen
    stored = sol["total.kinetic_energy"] + sol["total.potential_energy"]
    np.testing.assert_allclose(sol["energy.input_work"], stored + sol["energy.dissipated"], atol=1e-7)
    assert np.all(sol["g.loss_power"] >= -1e-12)
    np.testing.assert_allclose(sol["g.loss_power"], (1 - eta) * np.maximum(p_a, p_b), atol=1e-9)
    loss = np.concatenate([[0], np.cumsum(np.diff(t) * 0.5 * ((1 - eta) * np.maximum(p_a, p_b))[1:]
                                          + np.diff(t) * 0.5 * ((1 - eta) * np.maximum(p_a, p_b))[:-1])])
    np.testing.assert_allclose(sol["energy.loss.g"], loss, atol=1e-5)
    assert sol["energy.loss.g"][-1] > 0.05


def test_a_stick_slip_friction_on_a_gear_body_is_refused_in_one_line():
    m = Model("braked")
    m.add(Inertia("J1", J=J1), Inertia("J2", J=J2), LossyGear("g", ratio=RATIO, eta_mf1=0.9, eta_mf2=0.9), Brake("brake", fn_max=10.0),
          Step("on"), Inertia("J0", J=1.0), Torque("drive"), Constant("T", k=1.0))
    m.connect("J1.flange_b", "g.flange_a")
    m.connect("g.flange_b", "J2.flange_a")
    m.connect("J0.flange_b", "brake.flange_a")
    m.connect("brake.flange_b", "J1.flange_a")
    m.connect("on.y", "brake.f_normalized")
    m.connect("drive.flange", "J0.flange_a")
    m.connect("T.y", "drive.tau")
    with pytest.raises(ModelError, match=r"g: the direction of its power flow would depend on the stick/slip "
                                         r"friction of brake") as e:
        assemble(m)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("params, text", [
    (dict(eta_mf1=0.0), r"g\.eta_mf1 = 0\.0 1: out of range"),
    (dict(eta_mf2=1.2), r"g\.eta_mf2 = 1\.2 1: out of range"),
    (dict(ratio=0.0), r"g\.ratio = 0: must be non-zero"),
])
def test_bad_parameters_are_one_line_naming_them(params, text):
    with pytest.raises(ParameterError, match=text) as info:
        LossyGear("g", **params)
    assert "\n" not in str(info.value)


@pytest.mark.skipif(not shutil.which("gcc"), reason="no gcc")
def test_its_generated_c_is_strict_c99_and_the_fmu_runs_as_the_model(tmp_path):
    """The power-flow Piecewise (and the planetary's constraint behind it) in an exported FMU: its sources
    build with -std=c99 -pedantic -Wall -Wextra -Werror, and fmpy runs it as the native solver does."""
    from test_fmu_portable import STRICT, build_from_sources, unzip
    from gearrattle.fmu_export.export import export_fmu
    from gearrattle.components import Fixed, IdealPlanetary
    m = Model("lossy_fmu")
    m.add(Inertia("J1", J=J1, w_start=0.0), Inertia("J2", J=J2), LossyGear("g", ratio=RATIO, eta_mf1=0.8, eta_mf2=0.8),
          IdealPlanetary("pg", ratio=3.0), Inertia("carrier", J=1.0), Fixed("ground"), Torque("drive"),
          Sine("T", amplitude=2.0, f=1.0, offset=0.3))
    m.connect("J1.flange_b", "g.flange_a")
    m.connect("g.flange_b", "J2.flange_a")
    m.connect("J2.flange_b", "pg.sun")
    m.connect("pg.carrier", "carrier.flange_a")
    m.connect("pg.ring", "ground.flange")
    m.connect("drive.flange", "J1.flange_a")
    m.connect("T.y", "drive.tau")
    fmu = export_fmu(m, tmp_path / "lossy.fmu")
    build_from_sources(unzip(fmu, tmp_path / "u"), tmp_path / "strict.so", *STRICT)
    fmpy = pytest.importorskip("fmpy")
    s = assemble(m)
    t = np.linspace(0, 2, 201)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    res = fmpy.simulate_fmu(str(fmu), stop_time=2.0, output_interval=0.01, output=["carrier.w", "J1.w"])
    for key in ("carrier.w", "J1.w"):
        np.testing.assert_allclose(np.interp(t, res["time"], res[key]), sol[key], atol=1e-6)
