"""The generated C computes a costly subexpression used only inside Piecewise branches (a contact
force's mesh stiffness) in those branches, and prints half-integer powers with sqrt: the compiled
functions still equal the Python evaluation, in contact and in free flight, in every mode."""
import re

import numpy as np
import pytest
import sympy as sp

from gearrattle import Simulation
from gearrattle.solver.compiled_methods import compiled_model
from gearrattle.system.codegen import _Printer, _sink_conditional


def test_a_costly_temp_used_only_in_branches_is_sunk_and_a_cheap_one_stays():
    x, y, z = sp.symbols("x y z", real=True)
    stiffness = sp.exp(x ** 2)
    exprs = [sp.Piecewise((stiffness * y, x > 1), (stiffness * z, x < -1), (0, True)) + (y + z) * x,
             (y + z) ** 2]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"), optimizations=None)
    assert any(v.has(sp.exp) for _, v in subs)              # cse hoists the exp out of the branches
    kept, reduced2 = _sink_conditional(subs, reduced)
    assert not any(v.has(sp.exp) for _, v in kept)          # ... and it is put back into them
    assert any(v == y + z for _, v in kept)                 # the cheap shared temp stays
    back = {s: v for s, v in kept}
    for a, b in zip(exprs, reduced2):                       # the same expressions
        for xv in (-2.0, 0.3, 1.7):
            vals = {x: xv, y: 0.4, z: -1.1}
            assert float(b.subs(back).subs(vals)) == pytest.approx(float(a.subs(vals)), rel=1e-14)


def test_a_temp_also_used_outside_a_branch_is_computed_once():
    x, y = sp.symbols("x y", real=True)
    e = sp.exp(x)
    exprs = [sp.Piecewise((e * y, x > 0), (0, True)), e + y]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"), optimizations=None)
    kept, _ = _sink_conditional(subs, reduced)
    assert any(v == sp.exp(x) for _, v in kept)


def test_a_costly_temp_needed_under_one_condition_is_computed_once_under_it():
    x, y, z, m = sp.symbols("x y z m", real=True)
    stuck = sp.Eq(m, 0)
    torque = sp.exp(x) * (y + 1)
    exprs = [sp.Piecewise((torque - y, stuck), (z, True)), sp.Piecewise((torque + y, stuck), (z, True))]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"), optimizations=None)
    kept, reduced2 = _sink_conditional(subs, reduced)
    costly = [v for _, v in kept if v.has(sp.exp)]
    assert len(costly) == 1 and isinstance(costly[0], sp.Piecewise) and costly[0].args[0][1] == stuck
    back = {}
    for sym, v in kept:
        back[sym] = v.xreplace(back)
    for a, b in zip(exprs, reduced2):
        for mv in (0.0, 1.0):
            vals = {x: 0.3, y: 0.4, z: -1.1, m: mv}
            assert float(b.xreplace(back).subs(vals)) == pytest.approx(float(a.subs(vals)), rel=1e-14)


def test_half_integer_and_small_integer_powers_print_without_pow():
    a = sp.Symbol("a", positive=True)
    pr = _Printer()
    assert "pow" not in pr.doprint(a ** sp.Rational(3, 2)) and "sqrt" in pr.doprint(a ** sp.Rational(3, 2))
    assert "pow" not in pr.doprint(a ** sp.Rational(-3, 2))
    assert "pow" not in pr.doprint(a ** 3)
    assert "pow" in pr.doprint(a ** sp.Rational(2, 5))      # other exponents keep pow


@pytest.fixture(scope="module")
def paper():
    sim = Simulation("models/paper_idle.toml", parameters={"clutch.H_1": 0.2, "clutch.H_2": 1.0})
    return sim.system


def _rhs_top_level_lines(c_source):
    body = c_source.split("static void rhs(", 1)[1].split("\n}\n", 1)[0]
    return [ln for ln in body.splitlines() if ln.startswith("    const double ")]


def test_the_mesh_stiffness_is_evaluated_only_in_contact(paper):
    lines = _rhs_top_level_lines(paper.c_source)
    assert lines
    assert not [ln for ln in lines if re.search(r"= [^?]*\bexp\(", ln.split("?")[0])]


def test_compiled_functions_equal_python_in_contact_and_free_flight(paper):
    s = paper
    cm = compiled_model(s)
    p = s.parameter_vector()
    res = cm.solve(0.0, s.start_state(p), p, np.linspace(0.0, 0.3, 3001))
    X, M = res["x"], res["mode"]
    i1 = s.state_names.index("mesh1.phi_rel")
    r1, b1 = p[s.param_names.index("mesh1.r_S")], p[s.param_names.index("mesh1.b")]
    contact = np.abs(r1 * X[:, i1]) >= b1
    assert contact.any() and (~contact).any()               # both regimes are sampled
    rng = np.random.default_rng(2)
    rows = np.concatenate([rng.choice(np.flatnonzero(contact), 40), rng.choice(np.flatnonzero(~contact), 40)])
    for k in rows:
        t, x = float(res["t"][k]), X[k]
        for mode in {tuple(M[k]), (0,), (1,), (-1,)}:
            mode = np.array(mode, dtype=np.intc)
            np.testing.assert_allclose(cm.rhs(t, x, p, mode=mode), s.rhs(t, x, p, mode=mode), rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(cm.events(t, x, p, mode=mode), s.events_at(t, x, p, mode=mode),
                                       rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(cm.outputs(t, x, p, mode=mode), s.outputs_at(t, x, p, mode=mode),
                                       rtol=1e-11, atol=1e-9)
            np.testing.assert_allclose(cm.jac(t, x, p, mode=mode), s.jac(t, x, p, mode=mode), rtol=1e-11, atol=1e-6)


def test_gr_atan_is_atan_to_an_ulp_at_every_magnitude(tmp_path):
    """The generated C's atan (a short path beyond |z| = 2^13, codegen._GR_ATAN) against the C
    library's (math.atan; numpy's own may differ by an ulp): at most one ulp apart anywhere (both
    round the true value), equal but for a few ties, and +-pi/2, nan at the ends.  It fails if the
    series or the two-part pi/2 lose a digit."""
    import ctypes
    import math
    import subprocess

    from gearrattle.solver.build import DEFAULT_CFLAGS, _compiler_command
    from gearrattle.system.codegen import _GR_ATAN
    src = tmp_path / "atan.c"
    src.write_text("#include <math.h>\n" + _GR_ATAN +
                   "\nvoid many(const double *z, double *out, int n) { for (int i = 0; i < n; i++) out[i] = gr_atan(z[i]); }\n")
    lib = tmp_path / "atan.so"
    subprocess.run([*_compiler_command(), *DEFAULT_CFLAGS, str(src), "-o", str(lib), "-lm"], check=True)
    many = ctypes.CDLL(str(lib)).many
    mag = np.concatenate([np.geomspace(1e-3, 1e15, 400_001), 8192.0 * (1 + np.arange(-50, 51) * 2.0 ** -52),
                          [8192.0, np.nextafter(8192.0, np.inf), 1e300, np.finfo(float).max]])
    z = np.concatenate([mag, -mag, [np.inf, -np.inf, 0.0, -0.0]])
    out = np.empty_like(z)
    dp = ctypes.POINTER(ctypes.c_double)
    many(z.ctypes.data_as(dp), out.ctypes.data_as(dp), ctypes.c_int(z.size))
    ref = np.array([math.atan(v) for v in z])
    assert np.all(np.abs(out - ref) <= np.spacing(np.abs(ref)))
    assert np.mean(out == ref) > 0.9999
    assert out[-4] == np.pi / 2 and out[-3] == -np.pi / 2 and np.signbit(out[-1])
    nan = np.array([np.nan])
    many(nan.ctypes.data_as(dp), out.ctypes.data_as(dp), ctypes.c_int(1))
    assert np.isnan(out[0])
