"""HarmonicSum: a Fourier series in one angle evaluated with one cos and one sin (angle-addition
recurrence), in Python and in the generated C, against the direct sum of cosines."""
import math

import numpy as np
import pytest
import sympy as sp

from gearrattle.assembly import Model, assemble
from gearrattle.components import HarmonicTorque, Inertia
from gearrattle.components.base import MAX_MULTIPLE, HarmonicSum, _common_step, harmonic_sum


def _direct(theta, coeffs):
    return sum(a * math.cos(m * theta) + b * math.sin(m * theta)
               for m, a, b in zip(coeffs[0::3], coeffs[1::3], coeffs[2::3]))


def test_recurrence_equals_the_direct_sum_for_random_series():
    rng = np.random.default_rng(11)
    for _ in range(50):
        ms = np.sort(rng.choice(np.arange(1, 40), size=rng.integers(1, 8), replace=False))
        coeffs = [x for m in ms for x in (float(m), rng.normal(), rng.normal())]
        scale = sum(abs(c) for c in coeffs[1::3]) + sum(abs(c) for c in coeffs[2::3])
        for theta in rng.uniform(-50.0, 50.0, 10):
            # the recurrence's rounding grows about linearly with the highest multiple (here < 40)
            assert harmonic_sum(theta, coeffs) == pytest.approx(_direct(theta, coeffs), abs=1e-13 * scale * 40)


def test_common_step_of_orders():
    assert _common_step([2.0, 4.0, 6.5]) == 0.5
    assert _common_step([2.0, 4.0, 6.0]) == 2.0
    assert _common_step([1.5]) == 1.5
    assert _common_step([1.0, math.sqrt(2.0)]) is None          # incommensurate
    assert _common_step([1.0, MAX_MULTIPLE + 1.0]) is None       # too many multiples of the step
    assert _common_step([0.0, 2.0]) is None and _common_step([]) is None


def test_of_reproduces_amplitude_and_phase_form():
    th = sp.Symbol("th")
    orders, amps, phases = [2.0, 4.0, 6.5, 4.0], [3.0, -1.2, 0.4, 0.7], [0.3, -1.1, 2.0, 0.5]
    h = HarmonicSum.of(th, orders, amps, phases)
    assert isinstance(h, HarmonicSum)
    assert [int(m) for m in h.coefficients[0::3]] == [4, 8, 13]      # multiples of 0.5; order 4 merged
    for value in (-3.3, 0.0, 0.7, 12.9):
        exact = sum(A * math.cos(k * value + ph) for k, A, ph in zip(orders, amps, phases))
        assert float(h.subs(th, value).evalf()) == pytest.approx(exact, abs=1e-12)
    assert HarmonicSum.of(th, [1.0, math.sqrt(2.0)], [1.0, 1.0], [0.0, 0.0]) is None


def test_derivative_is_the_analytic_derivative():
    th = sp.Symbol("th")
    orders, amps, phases = [1.0, 3.0], [2.0, 0.5], [0.4, -0.9]
    d = sp.diff(HarmonicSum.of(2 * th, orders, amps, phases), th)
    for value in (-1.0, 0.3, 2.2):
        exact = sum(-2 * k * A * math.sin(k * 2 * value + ph) for k, A, ph in zip(orders, amps, phases))
        assert float(d.subs(th, value).evalf()) == pytest.approx(exact, rel=1e-12, abs=1e-12)


def test_generated_c_equals_python_on_a_driven_inertia():
    from gearrattle.solver.compiled_methods import compiled_model
    m = Model("driven_h", [HarmonicTorque("src", mean=0.25, w_c=78.5, orders=[2.0, 4.0, 6.5],
                                          amplitudes=[3.0, -1.2, 0.4], phases=[0.3, -1.1, 2.0]),
                           Inertia("fly", J=0.1)], [("src.flange", "fly.flange_a")])
    s = assemble(m, w0=80.0, energy=True)
    assert s.c_source.count("cos(") == 1                       # one series, not one cos per order
    cm = compiled_model(s)
    p = s.parameter_vector()
    rng = np.random.default_rng(5)
    for t in rng.uniform(0.0, 3.0, 20):
        x = rng.normal(size=s.nx)
        np.testing.assert_allclose(cm.rhs(t, x, p), s.rhs(t, x, p), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(cm.outputs(t, x, p), s.outputs_at(t, x, p), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(cm.jac(t, x, p), s.jac(t, x, p), rtol=1e-13, atol=1e-12)
