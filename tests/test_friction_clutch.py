"""FrictionClutch and Brake (Modelica's Clutch and Brake; components/friction_clutch.py, brake.py):
the law's limits, and runs against hand-derived motion: a brake stopping an inertia and holding it
exactly, a speed-dependent mu (an exponential solution), the breakaway peak, the free clutch."""
from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model
from gearrattle.components import (Brake, Constant, Fixed, FrictionClutch, Inertia, ParameterError, Ramp, Torque)
from gearrattle.solver import solve


def law_values(w_rel, f_normalized, **params):
    """(breakaway limit, sliding magnitude) of the law at this slip speed and normal-force signal."""
    c = FrictionClutch("c", **params)
    law = c.law(sp.Integer(0), sp.Float(w_rel), sp.Integer(0), sp.Integer(0), {**c.values, "f_normalized": f_normalized})
    return float(law.friction.limit), float(law.friction.sliding)


def test_sliding_torque_is_cgeo_fn_mu_and_breakaway_adds_the_peak():
    lim, slide = law_values(-4.0, 0.5, mu_pos=[0.0, 0.5, 10.0, 0.3], peak=1.2, cgeo=2.0, fn_max=30.0)
    fn = 30.0 * 0.5
    assert slide == pytest.approx(2.0 * fn * (0.5 - 0.2 * 4.0 / 10.0))     # mu at |w_rel| = 4
    assert lim == pytest.approx(1.2 * 2.0 * fn * 0.5)


def test_the_clutch_is_free_for_a_normal_force_signal_at_or_below_zero():
    for f in (0.0, -0.7):
        assert law_values(1.0, f, fn_max=20.0) == (0.0, 0.0)


@pytest.mark.parametrize("params, text", [
    (dict(mu_pos=[0.0, 0.5, 1.0]), "even number"),
    (dict(mu_pos=[0.0, 0.5, 1.0, -0.1]), ">= 0"),
    (dict(peak=0.9), r"c\.peak = 0\.9 1: out of range"),
    (dict(fn_max=-1.0), r"c\.fn_max"),
])
def test_bad_parameters_are_one_line_naming_them(params, text):
    with pytest.raises(ParameterError, match=text):
        FrictionClutch("c", **{"fn_max": 20.0, **params})


def braked(J, w_start, k=1.0, **brake):
    m = Model("braked")
    ground, body = m.add(Fixed("ground")), m.add(Inertia("J", J=J, w_start=w_start))
    b, force = m.add(Brake("brake", **brake)), m.add(Constant("force", k=k))
    m.connect(ground.flange, b.flange_a)
    m.connect(b.flange_b, body.flange_a)
    m.connect(force.y, "brake.f_normalized")
    return assemble(m)


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_a_brake_stops_an_inertia_at_the_hand_derived_instant_and_holds_it_exactly(method):
    """J = 2 at 5 rad/s, fn = 20 N, mu = 0.5: 10 N*m decelerate it at 5 rad/s^2, to rest at 1 s; then
    no torque remains and it stays stuck, w exactly 0."""
    s = braked(2.0, 5.0, fn_max=20.0)
    t = np.linspace(0, 2, 201)
    sol = solve(s, t_out=t, x0=s.x0, method=method, rtol=1e-9)
    np.testing.assert_allclose(sol["J.w"], np.maximum(5 - 5 * t, 0), atol=1e-9)
    assert np.all(sol["J.w"][t > 1.001] == 0.0) and np.all(sol.mode[t > 1.001, 0] == 0)
    np.testing.assert_allclose(sol["brake.friction_torque"][t < 0.999], 10.0)


def test_a_speed_dependent_mu_gives_the_exponential_deceleration():
    """mu falls linearly from 0.5 at rest to 0.3 at 10 rad/s; fn = 20 N, J = 1 from 10 rad/s:
    w' = -20 (0.5 - 0.02 w), so w = 25 - 15 exp(0.4 t), at rest at ln(5/3)/0.4 = 1.277 s."""
    s = braked(1.0, 10.0, fn_max=20.0, mu_pos=[0.0, 0.5, 10.0, 0.3])
    t = np.linspace(0, 1.5, 151)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    t_stop = math.log(25 / 15) / 0.4
    np.testing.assert_allclose(sol["J.w"], np.where(t < t_stop, 25 - 15 * np.exp(0.4 * t), 0.0), atol=1e-7)


def test_the_breakaway_peak_holds_the_clutch_until_peak_times_the_sliding_torque():
    """J1 = J2 = 1 at rest, J1 driven by tau = t (a ramp); clutch fn = 10 N, mu0 = 0.5, peak = 1.5:
    stuck it carries tau/2 and breaks away when tau/2 = 1.5 * 5, at 15 s (w = t^2/4 = 56.25); then it
    slips at the sliding 5 N*m: w2 = 56.25 + 5 (t - 15), w1 = 56.25 + int_15^t (tau - 5)."""
    m = Model("peak")
    J1, J2 = m.add(Inertia("J1", J=1.0, w_start=0.0)), m.add(Inertia("J2", J=1.0, w_start=0.0))
    c, tq = m.add(FrictionClutch("clutch", fn_max=10.0, peak=1.5)), m.add(Torque("torque"))
    m.add(Ramp("ramp", height=20.0, duration=20.0), Constant("force", k=1.0))
    for a, b in (("torque.flange", "J1.flange_a"), ("J1.flange_b", "clutch.flange_a"), ("clutch.flange_b", "J2.flange_a"),
                 ("ramp.y", "torque.tau"), ("force.y", "clutch.f_normalized")):
        m.connect(a, b)
    s = assemble(m)
    t = np.linspace(0, 16, 161)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    w1 = np.where(t < 15, t ** 2 / 4, 56.25 + (t ** 2 / 2 - 5 * t) - (15 ** 2 / 2 - 75))
    w2 = np.where(t < 15, t ** 2 / 4, 56.25 + 5 * (t - 15))
    np.testing.assert_allclose(sol["J1.w"], w1, atol=1e-7)
    np.testing.assert_allclose(sol["J2.w"], w2, atol=1e-7)
    assert np.all(sol["clutch.w_rel"][t < 14.99] == 0.0)
    np.testing.assert_allclose(sol["clutch.friction_torque"][t > 15.01], -5.0)
