"""Signal sources (components/signals.py; Modelica.Blocks.Sources) and the signal ports that read
them: each law against Modelica's definition at chosen times, the events at its discontinuities,
and a signal-driven Torque on an inertia against the integral of the signal."""
from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from gearrattle.assembly import assemble
from gearrattle.assembly.model import Model, ModelError
from gearrattle.components import Constant, Inertia, ParameterError, Ramp, Sine, Step, TimeTable, Torque
from gearrattle.solver import solve

_t = sp.Symbol("t", real=True)


def evaluate(cls, times, **params):
    """(y at ``times``, event indicators at ``times``) of the source with these parameters."""
    c = cls("s", **params)
    sig = c.signal(_t, c.values)
    y = np.array([float(sp.sympify(sig.value).subs(_t, x)) for x in times])
    ev = {k: np.array([float(sp.sympify(e).subs(_t, x)) for x in times]) for k, e in sig.events.items()}
    return y, ev


def test_constant():
    y, ev = evaluate(Constant, [0.0, 3.0], k=2.5)
    assert list(y) == [2.5, 2.5] and ev == {}


def test_step_is_offset_up_to_and_offset_plus_height_after_the_start_time():
    """At the instant itself the value from before: the event is the first instant past it."""
    y, ev = evaluate(Step, [0.0, 0.4, 0.4 + 1e-12, 1.0], height=2.0, offset=-1.0, startTime=0.4)
    assert list(y) == [-1.0, -1.0, 1.0, 1.0]
    assert np.sign(ev["step"]).tolist() == [-1, 0, 1, 1]           # the event indicator crosses at 0.4


def test_sine_follows_modelica_and_is_offset_before_its_start():
    times = [0.1, 0.5, 0.73, 1.9]
    y, _ = evaluate(Sine, times, amplitude=2.0, f=0.7, phase=0.3, offset=0.5, startTime=0.5)
    expect = [0.5, 0.5] + [0.5 + 2.0 * math.sin(2 * math.pi * 0.7 * (x - 0.5) + 0.3) for x in times[2:]]
    np.testing.assert_allclose(y, expect, rtol=1e-14)


def test_ramp_rises_linearly_over_its_duration_and_holds():
    y, ev = evaluate(Ramp, [0.0, 1.0, 1.5, 2.0, 5.0], height=4.0, duration=1.0, offset=1.0, startTime=1.0)
    np.testing.assert_allclose(y, [1.0, 1.0, 3.0, 5.0, 5.0])
    assert set(ev) == {"start", "end"}


def test_time_table_interpolates_and_extrapolates_through_the_last_two_rows():
    table = [0.0, 0.0, 1.0, 2.0, 3.0, 1.0]
    y, ev = evaluate(TimeTable, [0.5, 1.0, 2.0, 4.0], table=table)
    np.testing.assert_allclose(y, [1.0, 2.0, 1.5, 0.5])
    assert {"row0", "row1", "row2"} <= set(ev)


@pytest.mark.parametrize("table, text", [([0.0, 1.0, 2.0], "even number"), ([0.0, 1.0, 0.0, 2.0], "increase strictly")])
def test_a_bad_table_is_one_line_naming_it(table, text):
    with pytest.raises(ParameterError, match=rf"s\.table.*{text}"):
        TimeTable("s", table=table)


def _driven(source):
    m = Model("driven")
    J = m.add(Inertia("J", J=2.0, w_start=1.0))
    tq = m.add(Torque("torque"))
    m.add(source)
    m.connect(tq.flange, J.flange_a)
    m.connect(f"{source.name}.y", "torque.tau")
    return m


def test_a_ramp_driven_torque_accelerates_an_inertia_by_its_integral():
    """J = 2 from w = 1 rad/s, tau a ramp of 4 N*m over 1 s from 0.5 s: w = 1 + (1/J) * integral of tau."""
    s = assemble(_driven(Ramp("ramp", height=4.0, duration=1.0, startTime=0.5)))
    t = np.linspace(0, 2, 41)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    tau_integral = np.where(t < 0.5, 0, np.where(t < 1.5, 2 * (t - 0.5) ** 2, 2.0 + 4 * (t - 1.5)))
    np.testing.assert_allclose(sol["J.w"], 1 + tau_integral / 2.0, atol=1e-8)
    assert sol.stats["events"] >= 2                      # the ramp's corners are events


def test_signal_input_connected_to_a_flange_is_rejected():
    m = Model("bad")
    m.add(Inertia("J", J=1.0), Torque("torque"))
    with pytest.raises(ModelError, match=r"cannot connect torque\.tau \(signal\) to J\.flange_a \(rotational\)"):
        m.connect("torque.tau", "J.flange_a")


def test_a_signal_input_with_two_sources_is_rejected():
    m = _driven(Constant("c1", k=1.0))
    m.add(Constant("c2", k=2.0))
    m.connect("c2.y", "torque.tau")
    with pytest.raises(ModelError, match=r"signal input torque\.tau is connected to two sources"):
        assemble(m)


def test_an_unconnected_signal_input_is_named():
    m = Model("open")
    J = m.add(Inertia("J", J=1.0))
    tq = m.add(Torque("torque"))
    m.connect(tq.flange, J.flange_a)
    with pytest.raises(ModelError, match=r"torque\.tau must be connected"):
        assemble(m)


def test_a_product_of_signals_drives_a_torque_and_a_signal_loop_is_rejected():
    """Product reads two sources: tau = 3 * (1 before 0.5 s, 0 after), so J = 2 from 1 rad/s
    reaches 1 + 3 * 0.5 / 2 = 1.75 rad/s and stays there."""
    from gearrattle.components import Product
    m = _driven(Product("product"))
    m.add(Constant("c", k=3.0), Step("s", height=-1.0, offset=1.0, startTime=0.5))
    m.connect("c.y", "product.u1")
    m.connect("s.y", "product.u2")
    s = assemble(m)
    t = np.linspace(0, 1, 11)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    np.testing.assert_allclose(sol["J.w"], 1 + 1.5 * np.minimum(t, 0.5), atol=1e-9)
    loop = Model("loop")
    loop.add(Product("p"), Constant("c", k=1.0))
    loop.connect("p.y", "p.u1")
    loop.connect("c.y", "p.u2")
    with pytest.raises(ModelError, match=r"signals form a loop through p"):
        assemble(loop)
