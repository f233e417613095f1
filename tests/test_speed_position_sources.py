"""Speed and Position: kinematic sources driven by a signal (Modelica's Sources.Speed and
Sources.Position with exact = true; components/speed.py, components/position.py).

A source drives an inertia J through a spring k (and damper d); the source's angle is read as
J.phi - sd.phi_rel (the spring's relative angle is phi_J - phi_source)."""
from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from gearrattle import Model, Simulation
from gearrattle.components import Constant, Inertia, ParameterError, Position, Ramp, Sine, Speed, SpringDamper, TimeTable
from gearrattle.components.base import PartialSignalSource, Signal

K, JJ = 100.0, 0.1


def driven(source, signal, port, d=0.0, w_start=None, t_end=2.0, energy=False):
    J = Inertia("J", J=JJ, **({} if w_start is None else {"w_start": w_start}))
    sd = SpringDamper("sd", k=K, d=d)
    m = Model("driven", [source, signal, sd, J], [(signal.y, getattr(source, port)), (source.flange, sd.flange_a),
                                                   (sd.flange_b, J.flange_a)])
    sim = Simulation(m, energy=energy) if energy else Simulation(m)
    return sim.solve(t_end, sample_rate=1000)


def source_angle(res):
    return res["J.phi"] - res["sd.phi_rel"]


def test_speed_integrates_a_ramp_into_the_angle():
    """w_ref: 0 until 0.2 s, rising 10 rad/s over 1 s, then 10: phi = 5 (t - 0.2)^2, then 5 + 10 (t - 1.2)."""
    res = driven(Speed("src"), Ramp("r", height=10.0, duration=1.0, startTime=0.2), "w_ref")
    t = res.t
    phi = np.where(t < 0.2, 0.0, np.where(t < 1.2, 5 * (t - 0.2) ** 2, 5.0 + 10 * (t - 1.2)))
    np.testing.assert_allclose(source_angle(res), phi, atol=1e-9)


def test_speed_from_a_table_is_piecewise_linear_speed_and_quadratic_angle():
    res = driven(Speed("src"), TimeTable("tt", table=[0, 0, 1, 2, 2, 2]), "w_ref")
    t = res.t
    np.testing.assert_allclose(source_angle(res), np.where(t < 1, t ** 2, 1 + 2 * (t - 1)), atol=1e-9)


def test_an_inertia_started_at_rest_oscillates_about_a_constant_speed_source():
    """w_ref = 5 rad/s, J at rest: q = phi_J - phi_src starts at q' = -5, so q = -(5/omega) sin(omega t)."""
    res = driven(Speed("src"), Constant("c", k=5.0), "w_ref", w_start=0.0, t_end=1.0)
    omega = np.sqrt(K / JJ)
    np.testing.assert_allclose(res["sd.phi_rel"], -5.0 / omega * np.sin(omega * res.t), atol=1e-7)


def test_position_follows_a_sine_and_its_power_balances_the_energy():
    """phi_ref = -0.5 sin(4 pi t) (a sine started half a period before t = 0, so that its speed is
    continuous from the start) with damping: the source's work = the change of kinetic + elastic
    energy + dissipated (J starts turning with the source at -2 pi rad/s)."""
    res = driven(Position("src"), Sine("s", amplitude=0.5, f=2.0, startTime=-0.25), "phi_ref", d=0.3, energy=True)
    np.testing.assert_allclose(source_angle(res), -0.5 * np.sin(4 * np.pi * res.t), atol=1e-12)
    np.testing.assert_allclose(res["J.w"][0], -2 * np.pi, rtol=1e-12)
    stored = res["total.kinetic_energy"] + res["total.potential_energy"]
    np.testing.assert_allclose(res["energy.input_work"], stored - stored[0] + res["energy.dissipated"], atol=1e-7)
    assert res["energy.dissipated"][-1] > 0.01


class _NoClosedForm(PartialSignalSource):
    DOC = "exp(sin(t)): no elementary antiderivative"

    def signal(self, t, p):
        return Signal(sp.exp(sp.sin(t)))


def test_a_speed_whose_angle_has_no_closed_form_is_one_line_naming_it():
    with pytest.raises(ParameterError, match=r"src\.w_ref: the angle of this signal has no closed form") as e:
        driven(Speed("src"), _NoClosedForm("odd"), "w_ref")
    assert "\n" not in str(e.value)
