"""BearingFriction (Modelica's BearingFriction; components/bearing_friction.py): the law's limits,
and runs against hand-derived motion: a run-down under constant Coulomb torque that stops at
exactly w0*J/tau and stays stuck with w exactly 0 (either direction), a speed-dependent table
(an exponential solution), and the breakaway peak under a torque ramp."""
from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model
from gearrattle.components import BearingFriction, Fixed, Inertia, ParameterError, Ramp, Torque
from gearrattle.solver import solve


def law_values(w_rel, **params):
    """(breakaway limit, sliding magnitude) of the law at this slip speed."""
    c = BearingFriction("b", **params)
    law = c.law(sp.Integer(0), sp.Float(w_rel), sp.Integer(0), sp.Integer(0), dict(c.values))
    return float(law.friction.limit), float(law.friction.sliding)


def test_the_sliding_torque_is_the_mirrored_table_and_the_breakaway_adds_the_peak():
    for w in (-4.0, 4.0):
        lim, slide = law_values(w, tau_pos=[0.0, 2.0, 10.0, 3.0], peak=1.25)
        assert slide == pytest.approx(2.0 + 0.1 * 4.0)
        assert lim == pytest.approx(1.25 * 2.0)
    assert law_values(20.0, tau_pos=[0.0, 2.0, 10.0, 3.0]) == pytest.approx((2.0, 4.0))   # extrapolated


def test_modelicas_defaults_are_one_newton_metre_without_peak():
    assert law_values(3.0) == (1.0, 1.0)


@pytest.mark.parametrize("params, text", [
    (dict(tau_pos=[0.0, 0.5, 1.0]), "even number"),
    (dict(tau_pos=[0.0, 0.5, 1.0, -0.1]), ">= 0"),
    (dict(tau_pos=[1.0, 0.5, 0.5, 0.6]), "increase strictly"),
    (dict(peak=0.9), r"b\.peak = 0\.9 1: out of range"),
])
def test_bad_parameters_are_one_line_naming_them(params, text):
    with pytest.raises(ParameterError, match=text) as info:
        BearingFriction("b", **params)
    assert "\n" not in str(info.value)


def bearing(J, w_start, drive=None, **friction):
    """A shaft J in a bearing to ground; ``drive``: (Ramp parameters) of a torque on the shaft."""
    m = Model("bearing")
    ground, shaft = m.add(Fixed("ground")), m.add(Inertia("J", J=J, w_start=w_start))
    b = m.add(BearingFriction("bearing", **friction))
    m.connect(ground.flange, b.flange_a)
    m.connect(b.flange_b, shaft.flange_a)
    if drive is not None:
        m.add(Torque("torque"), Ramp("ramp", **drive))
        m.connect("torque.flange", "J.flange_b")
        m.connect("ramp.y", "torque.tau")
    return assemble(m)


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
@pytest.mark.parametrize("w0", [6.0, -6.0])
def test_a_run_down_stops_at_w0_J_over_tau_and_stays_stuck_with_w_exactly_zero(method, w0):
    """J = 2 at |w0| = 6 rad/s, tau_pos = 3 N*m: decelerated at 1.5 rad/s^2, at rest at 6*2/3 = 4 s;
    then no torque drives it and it stays stuck."""
    s = bearing(2.0, w0, tau_pos=[0.0, 3.0], peak=1.2)
    t = np.linspace(0, 6, 301)
    sol = solve(s, t_out=t, x0=s.x0, method=method, rtol=1e-9)
    np.testing.assert_allclose(sol["J.w"], np.sign(w0) * np.maximum(abs(w0) - 1.5 * t, 0), atol=1e-9)
    assert np.all(sol["J.w"][t > 4.001] == 0.0) and np.all(sol.mode[t > 4.001, 0] == 0)
    np.testing.assert_allclose(sol["bearing.friction_torque"][t < 3.999], 3.0 * np.sign(w0))
    np.testing.assert_allclose(sol["bearing.friction_torque"][t > 4.001], 0.0, atol=1e-12)


def test_a_speed_dependent_table_gives_the_exponential_run_down():
    """tau_pos rises from 2 N*m at rest by 0.2 N*m per rad/s; J = 1 from 10 rad/s: w' = -(2 + 0.2 w),
    so w = 20 exp(-0.2 t) - 10, at rest at 5 ln 2 = 3.466 s."""
    s = bearing(1.0, 10.0, tau_pos=[0.0, 2.0, 10.0, 4.0])
    t = np.linspace(0, 4.5, 181)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    t_stop = 5 * math.log(2)
    np.testing.assert_allclose(sol["J.w"], np.where(t < t_stop, 20 * np.exp(-0.2 * t) - 10, 0.0), atol=1e-7)


def test_the_breakaway_peak_holds_the_shaft_until_the_torque_reaches_peak_times_tau_pos_0():
    """A shaft J = 1 at rest, driven by tau = t; tau_pos = 2 N*m, peak = 1.5: stuck up to 3 N*m (t = 3 s),
    then slipping against the sliding 2 N*m: w = t^2/2 - 2 t + 3/2."""
    s = bearing(1.0, 0.0, drive=dict(height=10.0, duration=10.0), tau_pos=[0.0, 2.0], peak=1.5)
    t = np.linspace(0, 5, 201)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    np.testing.assert_allclose(sol["J.w"], np.where(t < 3, 0.0, t ** 2 / 2 - 2 * t + 1.5), atol=1e-7)
    assert np.all(sol["J.w"][t < 2.999] == 0.0)
    # stuck it takes the whole drive at flange_b (the shaft feels -tau = -t, balancing the drive)
    np.testing.assert_allclose(sol["bearing.friction_torque"][t < 2.999], t[t < 2.999], atol=1e-9)
    np.testing.assert_allclose(sol["bearing.friction_torque"][t > 3.001], 2.0)
