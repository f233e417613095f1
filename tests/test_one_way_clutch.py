"""OneWayClutch (a freewheel, Modelica's OneWayClutch without its plate clutch; components/one_way_clutch.py):
w_rel = flange_b.w - flange_a.w, free-wheeling for w_rel > 0, locked otherwise.  Runs against
hand-derived motion: a driver J1 pushes J2 through the locked freewheel (both at T/(J1+J2)), then
brakes and J2 overruns at constant speed; a drag while free-wheeling; the lock's strength tau_max."""
from __future__ import annotations

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model
from gearrattle.components import Inertia, OneWayClutch, ParameterError, Step, Torque
from gearrattle.solver import solve

J1, J2 = 2.0, 3.0


def overtaking(T1=5.0, T2=-4.0, t_switch=1.0, *, energy=False, **clutch):
    """J1 (flange_a side) driven by T1 up to t_switch, then by T2 (braking); J2 behind the freewheel."""
    m = Model("freewheel")
    m.add(Inertia("J1", J=J1, w_start=0.0), Inertia("J2", J=J2, w_start=0.0), OneWayClutch("fw", **clutch),
          Torque("drive"), Step("T", offset=T1, height=T2 - T1, startTime=t_switch))
    m.connect("J1.flange_b", "fw.flange_a")
    m.connect("fw.flange_b", "J2.flange_a")
    m.connect("drive.flange", "J1.flange_a")
    m.connect("T.y", "drive.tau")
    return assemble(m, energy=energy)


@pytest.mark.parametrize("method, tol", [("dopri5", 1e-9), ("rodas4", 1e-9), ("scipy-DOP853", 2e-5)])
def test_the_driver_pushes_both_at_T_over_J1_plus_J2_then_the_second_free_wheels_at_constant_speed(method, tol):
    """T = 5 N*m for 1 s: both at 5/5 = 1 rad/s^2, w = t (the locked freewheel transmits J2*1 = 3 N*m);
    then T = -4 N*m: J1 decelerates at -2 rad/s^2 and J2 keeps 1 rad/s (no drag).  The compiled methods
    run the generated C mode logic, scipy's its Python twin (System.update_modes), whose event times
    scipy locates more coarsely."""
    s = overtaking()
    t = np.linspace(0, 2, 201)
    sol = solve(s, t_out=t, x0=s.x0, method=method, rtol=1e-9)
    before, after = t <= 0.999, t >= 1.001
    a_locked = 5.0 / (J1 + J2)
    np.testing.assert_allclose(sol["J1.w"][before], a_locked * t[before], atol=1e-9)
    np.testing.assert_allclose(sol["J2.w"][before], a_locked * t[before], atol=1e-9)
    np.testing.assert_allclose(sol["J1.a"][before], a_locked, rtol=1e-12)
    np.testing.assert_allclose(sol["fw.tau"][before], J2 * a_locked, rtol=1e-9)      # transmitted a -> b
    assert np.all(sol["fw.w_rel"][before] == 0.0)
    np.testing.assert_allclose(sol["J2.w"][after], a_locked * 1.0, atol=tol)
    np.testing.assert_allclose(sol["J1.w"][after], a_locked - 4.0 / J1 * (t[after] - 1.0), atol=2 * tol)
    np.testing.assert_allclose(sol["fw.tau"][after], 0.0, atol=1e-12)
    # never the locked sign beyond the tolerance: flange_b never lags flange_a
    assert sol["fw.w_rel"].min() >= -1e-9
    assert np.all(sol["fw.w_rel"][t > 1.01] > 0) and np.all(sol.mode[t > 1.01, 0] == 1)


def test_the_freewheel_re_locks_when_the_driver_catches_up():
    """T = -4 N*m, then +12 N*m from t = 1.5 s: J1 falls to 1 - 2*0.5 = 0 rad/s and rises at 6 rad/s^2,
    catching J2 (1 rad/s) at t = 1.5 + 1/6; from there both at 12/5 rad/s^2, with momentum conserved
    (the speeds are equal at the lock: no jump)."""
    m = Model("relock")
    m.add(Inertia("J1", J=J1, w_start=1.0), Inertia("J2", J=J2, w_start=1.0), OneWayClutch("fw"),
          Torque("drive"), Step("T", offset=-4.0, height=16.0, startTime=0.5))
    m.connect("J1.flange_b", "fw.flange_a")
    m.connect("fw.flange_b", "J2.flange_a")
    m.connect("drive.flange", "J1.flange_a")
    m.connect("T.y", "drive.tau")
    s = assemble(m)
    t = np.linspace(0, 1.5, 151)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    t_lock = 0.5 + 1.0 / 6.0
    w1 = np.where(t < 0.5, 1 - 2 * t, 6 * (t - 0.5))
    w1 = np.where(t < t_lock, w1, 1 + 12 / (J1 + J2) * (t - t_lock))
    w2 = np.where(t < t_lock, 1.0, w1)
    np.testing.assert_allclose(sol["J1.w"], w1, atol=1e-8)
    np.testing.assert_allclose(sol["J2.w"], w2, atol=1e-8)
    assert sol["fw.w_rel"].min() >= -1e-9


def test_a_drag_decelerates_the_free_wheeling_body_and_is_dissipated():
    """tau_drag = 0.6 N*m: after the switch J2 slows at 0.6/3 = 0.2 rad/s^2 and J1 is braked by
    4 - 0.6 (the drag pulls it forward); input work = kinetic energy + dissipated energy."""
    s = overtaking(tau_drag=0.6, energy=True)
    t = np.linspace(0, 2, 201)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    after = t >= 1.001
    np.testing.assert_allclose(sol["J2.w"][after], 1.0 - 0.2 * (t[after] - 1.0), atol=1e-8)
    np.testing.assert_allclose(sol["J1.w"][after], 1.0 - (4.0 - 0.6) / J1 * (t[after] - 1.0), atol=1e-8)
    np.testing.assert_allclose(sol["fw.friction_torque"][after], 0.6)
    kinetic = 0.5 * J1 * sol["J1.w"] ** 2 + 0.5 * J2 * sol["J2.w"] ** 2
    np.testing.assert_allclose(sol["energy.input_work"], kinetic + sol["energy.dissipated"], atol=1e-7)
    w_rel = sol["J2.w"][after] - sol["J1.w"][after]
    assert sol["energy.dissipated"][-1] == pytest.approx(np.trapezoid(0.6 * w_rel, t[after]), rel=1e-3)
    assert sol["energy.dissipated"][-1] > 0.1


def test_beyond_tau_max_the_lock_slips_at_tau_max():
    """tau_max = 1 N*m below the 3 N*m that would carry J2 along: J2 accelerates at 1/3 rad/s^2 and J1 at
    (5 - 1)/2 rad/s^2, w_rel < 0 (the only way it gets the locked sign)."""
    s = overtaking(tau_max=1.0)
    t = np.linspace(0, 0.9, 91)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    np.testing.assert_allclose(sol["J2.w"], t / 3.0, atol=1e-9)
    np.testing.assert_allclose(sol["J1.w"], 2.0 * t, atol=1e-9)
    np.testing.assert_allclose(sol["fw.friction_torque"][1:], -1.0)


@pytest.mark.parametrize("params, text", [
    (dict(tau_max=0.0), r"fw\.tau_max = 0\.0 N\*m: out of range"),
    (dict(tau_drag=-1.0), r"fw\.tau_drag = -1\.0 N\*m: out of range"),
    (dict(tau_max=2.0, tau_drag=2.0), r"fw\.tau_drag = 2\.0 N\*m: must be below tau_max"),
])
def test_bad_parameters_are_one_line_naming_them(params, text):
    with pytest.raises(ParameterError, match=text) as info:
        OneWayClutch("fw", **params)
    assert "\n" not in str(info.value)
