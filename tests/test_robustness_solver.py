"""Solver faults stop with an error that names the time, the state and its component, and keep the
partial result; budgets are honoured; the CLI turns them into exit code 3 and keeps what it has."""
from __future__ import annotations

import numpy as np
import pytest

from gearrattle.assembly import Model, assemble
from gearrattle.cli import main
from gearrattle.components import Fixed, Inertia, SpringDamper
from gearrattle.solver import SolveError, solve
from gearrattle.solver.compiled import find_compiler

try:
    find_compiler()
    COMPILED = ["dopri5", "rodas4"]
except Exception:  # pragma: no cover - no compiler on this machine
    COMPILED = []


def _unstable_system():
    """An oscillator whose damping is overridden to a large negative value: it blows up."""
    m = Model("unstable", [Fixed("ground"), SpringDamper("shaft", k=1e4, d=1.0), Inertia("rotor", J=1e-3)],
              [("ground.flange", "shaft.flange_a"), ("shaft.flange_b", "rotor.flange_a")])
    s = assemble(m)
    p = s.parameter_vector({"shaft.d": -50.0})        # bypasses the component's validation on purpose
    x0 = s.x0.copy()
    x0[0] = 1e-3
    return s, p, x0


@pytest.mark.parametrize("method", COMPILED + ["scipy-DOP853", "scipy-Radau"])
def test_diverging_solve_names_time_state_component_and_keeps_partial_result(method):
    s, p, x0 = _unstable_system()
    with pytest.raises(SolveError) as e:
        solve(s, 20.0, sample_rate=100, method=method, p=p, x0=x0)
    msg = str(e.value)
    assert "solve failed at t =" in msg and "shaft" in msg and "\n" not in msg
    res = e.value.result
    assert res is not None and 0 < len(res.t) < 2001
    assert np.all(np.isfinite(res.x))                 # only valid rows are kept
    t_fail = float(msg.split("t = ")[1].split(" ")[0])
    assert res.t[-1] <= t_fail <= 20.0


@pytest.mark.parametrize("method", COMPILED + ["scipy-DOP853"])
def test_step_budget_is_honoured(method):
    s, _, x0 = _unstable_system()
    with pytest.raises(SolveError, match="budget|steps") as e:
        solve(s, 10.0, sample_rate=1000, method=method, x0=x0, max_steps=200)
    full = solve(s, 10.0, sample_rate=1000, method=method, x0=x0)
    part = e.value.result
    assert 0 < len(part.t) < len(full.t)
    np.testing.assert_allclose(part.x, full.x[:len(part.t)], rtol=1e-12, atol=1e-15)


@pytest.mark.skipif(not COMPILED, reason="needs a C compiler")
def test_cli_solve_failure_exit_code_3_keeps_partial_result(tmp_path, capsys):
    model = tmp_path / "unstable.toml"      # an undamped 500 Hz oscillation: ~10 steps a period
    model.write_text("""
[model]
name = "unstable"
connections = [["ground.flange", "shaft.flange_a"], ["shaft.flange_b", "rotor.flange_a"]]
[experiment]
t_end = 50.0
sample_rate = 1000.0
[components.ground]
type = "Fixed"
[components.shaft]
type = "SpringDamper"
k = 1e4
d = 0.0
[components.rotor]
type = "Inertia"
J = 1e-3
w_start = 10.0
""")
    out = tmp_path / "partial.npz"
    rc = main(["simulate", str(model), "--method", "dopri5", "--max-steps", "300", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 3
    assert "solve failed at t =" in err and "budget" in err
    data = np.load(out)
    assert 1 <= len(data["t"]) < 50001
    signals = [k for k in data.files if k not in ("t", "mode", "p", "meta")]
    assert "rotor.w" in signals or "shaft.w_rel" in signals
    assert all(np.all(np.isfinite(data[k])) for k in signals)
