"""Issue 13's accuracy pin for the fast path: the default solver's ensemble G.I. agrees with a
converged reference (rtol and atol 10x tighter) on the three H cases (starved), and a run is bitwise
reproducible on this machine.  A faster default must keep this passing.

The agreement is tests/chaos_stats.agreement: the members' G.I. (and impact rates) differ by no
more than 2 % beyond a Welch-t bound sized so that the test (3 cases x 2 meshes x 2 statistics = 12
comparisons) fails by chance with P <= 1e-3 when the true difference is within 2 %.  (A plain "within 2 combined s.e." per comparison
fails by chance in ~25 % of runs over 6 comparisons; with 8 runs it missed on today's default:
H = (0, 0), mesh2, 14.67 ± 0.45 against 16.30 ± 0.40.)  Seeds follow GEARRATTLE_TEST_SEED.
(Measured, not adopted: sampling only the analysis window, ``output_grid="window"``, saved ~3 % CPU.)

Cost: 3 x (16 + 16) runs of 1.5 s on 2 workers (~1 min on 2 shared cores).
"""
import chaos_stats
import pytest

from gearrattle.runs.runner import ensemble_cases, run_case

pytestmark = pytest.mark.slow

H_CASES = ((0.0, 0.0), (0.2, 1.0), (0.0, 10.0))
N = 16
P_FAIL, COMPARISONS = 1e-3, 12          # 3 cases x 2 meshes x (G.I., impact rate)
BASE = {"model": "paper_idle", "preset": "starved", "t_end": 1.5, "window": (0.5, 1.5)}


def _spec(h, **kw):
    return {**BASE, "parameters": {"clutch.H_1": h[0], "clutch.H_2": h[1]}, **kw}


@pytest.fixture(scope="module")
def ensembles():
    seed = chaos_stats.seed(13)
    _, fast = ensemble_cases([_spec(h) for h in H_CASES], n=N, seed=seed, workers=2, progress=False)
    _, ref = ensemble_cases([_spec(h, rtol=1e-7, atol_scale=0.1) for h in H_CASES], n=N, seed=seed + 1, workers=2, progress=False)
    return dict(zip(H_CASES, fast)), dict(zip(H_CASES, ref))


@pytest.mark.parametrize("h", H_CASES)
def test_default_gi_and_impact_rate_agree_with_the_converged_reference(ensembles, h):
    """The G.I. and the impact rate (the two statistics paper_idle's speed tolerances were chosen
    by: docs/model_notes.md, Numerics) of each mesh, within 2 % beyond the Welch-t bound."""
    fast, ref = ensembles[0][h], ensembles[1][h]
    for mesh in ref[0]["gi"]:
        for what, get in (("G.I.", lambda r: r["gi"][mesh]), ("impact rate", lambda r: r["impacts"][mesh]["rate"])):
            a, b = [get(r) for r in fast], [get(r) for r in ref]
            stat, bound, text = chaos_stats.agreement(a, b, p_fail=P_FAIL, comparisons=COMPARISONS)
            chaos_stats.record(f"converged reference, {what}", stat, bound, case=str(h), mesh=mesh)
            assert stat <= bound, f"{h} {mesh} {what}: {text}"


def test_a_run_is_bitwise_reproducible():
    one = [run_case({**_spec((0.2, 1.0)), "t_end": 1.0, "window": (0.5, 1.0), "member": 1}) for _ in range(2)]
    assert all(r["ok"] for r in one)
    assert one[0]["gi"] == one[1]["gi"]
    assert one[0]["stats"]["steps"] == one[1]["stats"]["steps"]
