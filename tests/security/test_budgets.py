"""Issue 11, unbounded work: every run ends by itself.

* default step and wall budgets (solver.base.default_budgets), settable, "no budget" = math.inf;
  an exhausted budget is a SolveError that keeps the partial result and names the option;
* DOPRI5's stiffness test (Hairer's, only observing) stops a run its budget cannot finish, and
  method "auto" reruns it with rodas4: the tiny-inertia single_pair case that ran ~33 hours;
* Ctrl-C stops a solve that is inside C;
* output sizes are checked before anything is allocated (t_end = 1e308, 1e5);
* a non-finite output is a solver failure, not a NaN row.

Whatever would hang if the behaviour regressed runs in a subprocess with a hard timeout, so the
test fails instead of blocking the suite.
"""
from __future__ import annotations

import json
import math
import selectors
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from gearrattle.simulation import Simulation
from gearrattle.solver import SolveError, base, solve
from gearrattle.solver.compiled import (
    C_CALL_THREAD,
    CompiledModel,
    CompilerNotFoundError,
    find_compiler,
)

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="the compiled solver needs a C compiler")

TOY = Path(__file__).resolve().parent.parent / "data" / "toy_models"
TINY_J = ["single_pair", "--t-end", "0.1", "--set", "wheel.J=1e-12"]
#: generous bound for a run that must *end* (the regressions run for hours)
HARD_TIMEOUT = 300


def run_cli(*args, timeout=HARD_TIMEOUT) -> subprocess.CompletedProcess:
    code = "import sys\nfrom gearrattle.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout)


def one_line(stderr: str) -> str:
    err = stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


@pytest.fixture(scope="module")
def single_pair():
    return Simulation("single_pair")


# ---------------------------------------------------------------------------------------------
# budgets
# ---------------------------------------------------------------------------------------------
def test_default_budgets_follow_the_documented_rule():
    assert base.default_budgets(0.1, 1001) == (10_000_000, 60.0)            # the floors
    assert base.default_budgets(3.0, 30001) == (30_300_010, 300.0)          # 1e7/s + 10/sample, 100 s/s
    assert base.resolve_budgets(0, None, 3.0, 30001) == base.default_budgets(3.0, 30001)
    assert base.resolve_budgets(math.inf, math.inf, 3.0, 30001) == (math.inf, math.inf)
    assert base.resolve_budgets(1234.5, 2.5, 3.0, 30001) == (1235, 2.5)
    for bad in (-1, math.nan, "many", True):
        with pytest.raises(ValueError, match="max_steps"):
            base.resolve_budgets(bad, 0, 1.0, 1)
    with pytest.raises(ValueError, match="max_wall"):
        base.resolve_budgets(0, -5.0, 1.0, 1)


@pytest.mark.parametrize("method", [pytest.param("dopri5", marks=needs_cc), "scipy-DOP853"])
def test_the_default_step_budget_applies_and_math_inf_lifts_it(single_pair, method, monkeypatch):
    monkeypatch.setattr(base, "MIN_STEPS", 40)
    monkeypatch.setattr(base, "STEPS_PER_SECOND", 0)
    monkeypatch.setattr(base, "STEPS_PER_SAMPLE", 0)
    with pytest.raises(SolveError, match="--max-steps") as e:
        single_pair.solve(0.05, method=method)                   # max_steps=0: the default (40)
    assert 0 < len(e.value.result.t) < 501
    assert len(single_pair.solve(0.05, method=method, max_steps=math.inf).t) == 501


@pytest.mark.parametrize("method", [pytest.param("dopri5", marks=needs_cc), "scipy-DOP853"])
def test_exhausted_step_budget_keeps_the_partial_result(single_pair, method):
    full = single_pair.solve(0.05, method=method)
    with pytest.raises(SolveError) as e:
        single_pair.solve(0.05, method=method, max_steps=max(20, full.stats["steps"] // 3))
    msg, part = str(e.value), e.value.result
    assert "single_pair" in msg and "--max-steps" in msg and "samples kept" in msg
    n = len(part.t)
    assert 0 < n < len(full.t) and part.status == 3 and not part.ok
    np.testing.assert_array_equal(part.t, full.t[:n])
    np.testing.assert_array_equal(part.x, full.x[:n])             # the rows kept are the run's own
    assert np.all(np.isfinite(part.y))


@needs_cc
def test_exhausted_wall_budget_names_its_option(single_pair):
    with pytest.raises(SolveError, match="--max-wall") as e:
        single_pair.solve(0.5, method="dopri5", max_wall=1e-9)   # checked every 1024 step attempts
    assert e.value.result.status == 4 and len(e.value.result.t) < 5001


# ---------------------------------------------------------------------------------------------
# stiffness: the tiny-inertia case, and the test on a stiff linear toy
# ---------------------------------------------------------------------------------------------
@needs_cc
def test_tiny_inertia_with_auto_switches_to_rodas4_and_ends():
    proc = run_cli("simulate", *TINY_J)
    assert proc.returncode == 0, proc.stderr
    assert "simulated by rodas4" in proc.stdout
    note = one_line(proc.stderr)
    assert "stiff" in note and "rodas4" in note and note.startswith("gearrattle: note:")


@needs_cc
def test_tiny_inertia_with_dopri5_is_a_one_line_error_naming_rodas4():
    proc = run_cli("simulate", *TINY_J, "--method", "dopri5")
    assert proc.returncode == 3, proc.stderr
    err = one_line(proc.stderr)
    assert "stiff" in err and "--method rodas4" in err and "single_pair" in err


@pytest.fixture(scope="module")
def build_toy(tmp_path_factory):
    """CompiledModel from C source, built in a private cache."""
    if not HAVE_CC:
        pytest.skip("no C compiler")
    mp = pytest.MonkeyPatch()
    mp.setenv("GEARRATTLE_CACHE", str(tmp_path_factory.mktemp("gr_cache")))
    yield CompiledModel.from_source
    mp.undo()


@pytest.fixture(scope="module")
def stiff_toy(build_toy):
    return build_toy((TOY / "stiff.c").read_text())


STIFF_P, STIFF_X0, STIFF_T = [-1.0, -1e6], [2.0, 0.0], [0.0, 0.5, 1.0]   # h*|lambda| <= 3.3: h ~ 3.3e-6


def test_stiffness_test_only_observes_when_the_budget_suffices(stiff_toy):
    default = stiff_toy.solve(0.0, STIFF_X0, STIFF_P, STIFF_T, method="dopri5")
    free = stiff_toy.solve(0.0, STIFF_X0, STIFF_P, STIFF_T, method="dopri5", max_steps=math.inf)
    st = default["stats"]
    assert st["status_name"] == "ok" and 0 < st["t_stiff"] < 0.01      # detected early ...
    for k in ("steps", "rejected", "n_rhs"):                              # ... and nothing changed
        assert st[k] == free["stats"][k]
    np.testing.assert_array_equal(default["x"], free["x"])


def test_stiff_run_that_its_budget_cannot_finish_stops_early(stiff_toy):
    budget = 100_000                      # ~3e5 steps needed at the stability limit
    r = stiff_toy.solve(0.0, STIFF_X0, STIFF_P, STIFF_T, method="dopri5", max_steps=budget)
    st = r["stats"]
    assert st["status_name"] == "stiff" and "stiff" in st["message"]
    assert st["steps"] + st["rejected"] < budget // 10                   # stopped at the test, not at the budget
    assert st["rows"] == 1 and np.all(np.isfinite(r["x"]))
    ro = stiff_toy.solve(0.0, STIFF_X0, STIFF_P, STIFF_T, method="rodas4", max_steps=budget)
    assert ro["stats"]["status_name"] == "ok" and math.isnan(ro["stats"]["t_stiff"])


# ---------------------------------------------------------------------------------------------
# Ctrl-C inside C
# ---------------------------------------------------------------------------------------------
#: The child announces "IN-C" once the worker thread that runs the C solve exists (a handshake,
#: not a sleep); it restores SIGINT (a child inherits an ignored or blocked signal).
CHILD_PRELUDE = f"""
import json, math, signal, sys, threading, time
signal.pthread_sigmask(signal.SIG_UNBLOCK, {{signal.SIGINT}})
signal.signal(signal.SIGINT, signal.default_int_handler)

def announce():
    while not any(t.name == {C_CALL_THREAD!r} for t in threading.enumerate()):
        time.sleep(0.005)
    print("IN-C", flush=True)

threading.Thread(target=announce, daemon=True).start()
"""
CHILD_CLI = CHILD_PRELUDE + """
from gearrattle.cli import main
sys.exit(main(sys.argv[1:]))
"""
CHILD_API = CHILD_PRELUDE + """
import numpy as np
from gearrattle.simulation import Simulation
sim = Simulation("single_pair", parameters={"wheel.J": 1e-12})
try:
    sim.solve(0.1, method="dopri5", max_steps=math.inf, max_wall=math.inf)
except KeyboardInterrupt as e:
    st, x = e.partial["stats"], e.partial["x"]
    print(json.dumps({"status": st["status_name"], "rows": st["rows"], "finite": bool(np.isfinite(x).all())}),
          flush=True)
    sys.exit(130)
"""
NO_BUDGET = ["--method", "dopri5", "--max-steps", "inf", "--max-wall", "inf"]   # ~33 h of DOPRI5


def interrupt_in_c(code: str, *args) -> tuple[subprocess.CompletedProcess, float]:
    proc = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        with selectors.DefaultSelector() as sel:        # wait for the handshake, but not for ever
            sel.register(proc.stdout, selectors.EVENT_READ)
            assert sel.select(timeout=HARD_TIMEOUT), "the child never started the C solve"
        line = proc.stdout.readline()
        assert line.strip() == "IN-C", (line, proc.stderr.read())
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=HARD_TIMEOUT)
        return subprocess.CompletedProcess(proc.args, proc.returncode, out, err), time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@needs_cc
def test_ctrl_c_stops_the_cli_inside_a_c_solve():
    proc, after = interrupt_in_c(CHILD_CLI, "simulate", *TINY_J, *NO_BUDGET)
    assert proc.returncode == 130, proc.stderr
    assert "interrupted" in one_line(proc.stderr)
    assert after < 60                                   # the solve itself would take hours


@needs_cc
def test_ctrl_c_in_a_c_solve_raises_keyboardinterrupt_with_the_rows_so_far():
    proc, _ = interrupt_in_c(CHILD_API)
    assert proc.returncode == 130, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["status"] == "interrupted" and report["rows"] >= 1 and report["finite"]


def test_integrator_stop_makes_advance_return_interrupted(stiff_toy):
    it = stiff_toy.integrator(method="dopri5")
    assert it.reset(0.0, STIFF_X0, STIFF_P) == 0
    it.stop()
    assert it.advance(0.1) == 8 and it.t == 0.0 and it.stats["status_name"] == "interrupted"
    assert it.reset(0.0, STIFF_X0, STIFF_P) == 0 and it.advance(1e-3) == 0 and it.t == 1e-3


# ---------------------------------------------------------------------------------------------
# sizes before allocation
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("t_end, needle", [("1e308", "unbounded"), ("1e5", "GiB")])
def test_huge_t_end_is_a_one_line_user_error(t_end, needle):
    proc = run_cli("simulate", "single_pair", "--t-end", t_end, "--method", "scipy-DOP853", timeout=120)
    assert proc.returncode == 2, proc.stderr
    err = one_line(proc.stderr)
    assert "t_end" in err and needle in err and "2 GiB" in err and "sample_rate" in err


def test_output_size_limit_counts_every_output_array(single_pair, monkeypatch):
    s = single_pair.system
    row = 8 * (1 + 2 * s.nx + s.ny + s.nm)            # t, x, dx, y, mode per sample
    monkeypatch.setattr(base, "MAX_OUTPUT_BYTES", 101 * row)
    assert len(single_pair.solve(0.01, sample_rate=1e4, method="scipy-DOP853").t) == 101
    with pytest.raises(ValueError, match="102 output rows"):
        single_pair.solve(0.0101, sample_rate=1e4, method="scipy-DOP853")
    with pytest.raises(ValueError, match="t_out"):
        solve(s, t_out=np.linspace(0.0, 0.01, 102), method="scipy-DOP853")


@pytest.mark.parametrize("bad", [dict(sample_rate=math.inf), dict(sample_rate=-1.0), dict(rtol=math.nan),
                                 dict(t_out=[0.0, math.nan, 1.0]), dict(atol_scale=0.0)])
def test_bad_solve_arguments_are_value_errors(single_pair, bad):
    with pytest.raises(ValueError):
        single_pair.solve(0.01, method="scipy-DOP853", **bad)


def test_compiled_solve_checks_event_log_size_before_allocating(stiff_toy):
    for cap in (-1, 1.5, 10**13):
        with pytest.raises(ValueError, match="max_events"):
            stiff_toy.solve(0.0, STIFF_X0, STIFF_P, STIFF_T, max_events=cap)


# ---------------------------------------------------------------------------------------------
# no silent NaN
# ---------------------------------------------------------------------------------------------
NAN_OUTPUT_MODEL = textwrap.dedent("""
    /* x' = -x; outputs x and sqrt(p0 - t): finite states, an output that goes NaN after p0 */
    #include <math.h>
    #include "gr_model.h"
    static void rhs(double t, const double *x, const double *p, const double *u, const int *m, double *dx)
    { (void)t; (void)p; (void)u; (void)m; dx[0] = -x[0]; }
    static void out(double t, const double *x, const double *p, const double *u, const int *m, double *y)
    { (void)u; (void)m; y[0] = x[0]; y[1] = sqrt(p[0] - t); }
    static const double atol[1] = {1e-9};
    const gr_model GR_MODEL = {1, 1, 0, 2, 0, 0, rhs, 0, out, 0, 0, 0, atol, "toy-nan-output-1"};
""")


@pytest.mark.parametrize("method", ["dopri5", "rodas4"])
def test_non_finite_output_is_a_failure_not_a_nan_row(build_toy, method):
    m = build_toy(NAN_OUTPUT_MODEL)
    r = m.solve(0.0, [1.0], [0.55], np.linspace(0.0, 1.0, 11), method=method)
    st = r["stats"]
    assert st["status_name"] == "nonfinite" and st["worst_output"] == 1 and "output 1" in st["message"]
    assert st["rows"] == 6 and np.all(np.isfinite(r["y"]))           # t = 0 ... 0.5 kept
