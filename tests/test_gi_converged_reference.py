"""Issue 13's accuracy pin for the fast path: the default solver's ensemble G.I. equals a converged
reference (rtol 10x tighter) within 2 combined standard errors on the three H cases (starved), and a
run is bitwise reproducible.  A faster default must keep this passing.

Both ensembles have 24 runs: with 8 runs the criterion misses by chance on today's default (seed 0,
H = (0, 0), mesh2: 14.67 ± 0.45 against 16.30 ± 0.40, 2.7 SE), while 24 against 24 runs with seed 1
agree within 0.4-0.8 SE -- the G.I. of 8 runs is too skewed for a 2-SE test.
(Measured, not adopted: sampling only the analysis window, ``output_grid="window"``, saved ~3 % CPU.)

Cost: 3 x (24 + 24) runs of 1.5 s on 2 workers (~1.5 min on 2 shared cores).
"""
import math

import pytest

from gearrattle.runs.runner import ensemble_cases, run_case

pytestmark = pytest.mark.slow

H_CASES = ((0.0, 0.0), (0.2, 1.0), (0.0, 10.0))
N = 24
BASE = {"model": "paper_idle", "preset": "starved", "t_end": 1.5, "window": (0.5, 1.5)}


def _spec(h, **kw):
    return {**BASE, "parameters": {"clutch.H_1": h[0], "clutch.H_2": h[1]}, **kw}


@pytest.fixture(scope="module")
def ensembles():
    fast, _ = ensemble_cases([_spec(h) for h in H_CASES], n=N, workers=2, progress=False)
    ref, _ = ensemble_cases([_spec(h, rtol=1e-7) for h in H_CASES], n=N, workers=2, progress=False)
    return dict(zip(H_CASES, fast)), dict(zip(H_CASES, ref))


@pytest.mark.parametrize("h", H_CASES)
def test_default_gi_within_2_standard_errors_of_the_converged_reference(ensembles, h):
    fast, ref = ensembles[0][h], ensembles[1][h]
    for mesh in ref:
        a, b = fast[mesh], ref[mesh]
        se = math.hypot(a.sem, b.sem)
        assert abs(a.mean - b.mean) <= 2 * se, f"{h} {mesh}: {a.mean:.4g} ± {a.sem:.2g} vs {b.mean:.4g} ± {b.sem:.2g}"


def test_a_run_is_bitwise_reproducible():
    one = [run_case({**_spec((0.2, 1.0)), "t_end": 1.0, "window": (0.5, 1.0), "member": 1}) for _ in range(2)]
    assert all(r["ok"] for r in one)
    assert one[0]["gi"] == one[1]["gi"]
    assert one[0]["stats"]["steps"] == one[1]["stats"]["steps"]
