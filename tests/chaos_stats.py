"""Seeds, start perturbations and statistics for the tests that assert on chaotic runs (issue 11).

The motion is chaotic and bitwise reproducibility holds per machine only: another libm or CPU
follows another trajectory from the same start.  So every statistical assertion is sized to fail
by chance less than once in a thousand runs, and the suite can be rerun as if on other machines:

    GEARRATTLE_TEST_SEED=3 GEARRATTLE_TEST_PERTURBATION=1e-8 python -m pytest tests/test_solver_accuracy.py

* ``GEARRATTLE_TEST_SEED`` (default 0) offsets every ensemble seed by 1000 x its value and, when not
  0, starts the single-trajectory tests from a perturbed start (:func:`start`).
* ``GEARRATTLE_TEST_PERTURBATION`` (default 1e-9 rad) is the start perturbation of those runs.
* ``GEARRATTLE_TEST_MARGINS=FILE`` appends one JSON line per checked statistic (value, bound) to FILE.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np
from scipy import stats

TEST_SEED = int(os.environ.get("GEARRATTLE_TEST_SEED", "0"))
PERTURBATION = float(os.environ.get("GEARRATTLE_TEST_PERTURBATION", "1e-9"))


def seed(base: int = 0) -> int:
    """The ensemble seed to use for a test's ensemble number ``base`` (< 1000)."""
    return base + 1000 * TEST_SEED


def start(sim, p=None, base: int = 0):
    """Start state for a single chaotic run: None (the model's start) by default, else member 1 of
    the perturbed starts of :func:`seed` (``base``) -- another trajectory, as on another machine."""
    if TEST_SEED == 0:
        return None
    return sim.perturbed_starts(2, PERTURBATION, seed(base), p=p)[1]


def case_start(base: int = 0) -> dict:
    """The same as :func:`start` for a case of ``gearrattle.runs.runner.run_cases``."""
    if TEST_SEED == 0:
        return {}
    return {"member": 1, "seed": seed(base), "perturbation": PERTURBATION}


def record(check: str, value: float, bound: float, **info) -> None:
    """Log a checked statistic and its bound (GEARRATTLE_TEST_MARGINS) for the margin tables."""
    path = os.environ.get("GEARRATTLE_TEST_MARGINS")
    if not path:
        return
    row = {"test": os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0], "check": check,
           "value": float(value), "bound": float(bound), "seed": TEST_SEED, "perturbation": PERTURBATION, **info}
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


# ---------------------------------------------------------------------------------------------
# Two-sample statistics (Welch): the members of an ensemble are independent draws of the G.I.
# ---------------------------------------------------------------------------------------------
def welch(a, b) -> tuple[float, float, float]:
    """(mean(a) - mean(b), combined standard error, Welch-Satterthwaite degrees of freedom)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    va, vb = np.var(a, ddof=1) / a.size, np.var(b, ddof=1) / b.size
    df = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1))
    return float(a.mean() - b.mean()), math.sqrt(va + vb), float(df)


def t_bound(p: float, df: float) -> float:
    """The value a Student t with ``df`` degrees of freedom exceeds with probability ``p``."""
    return float(stats.t.isf(p, df))


def agreement(a, b, *, p_fail: float, comparisons: int, rel: float = 0.02) -> tuple[float, float, str]:
    """Do two samples of one quantity agree to ``rel`` of their mean?

    Returns (statistic, bound, text) with statistic = (|difference| - rel * mean) / combined s.e.;
    they disagree when statistic > bound.  For any true difference within ``rel`` this happens by
    chance with probability <= 2 P(t_df > bound) (both tails), so the bound is the t quantile of
    p_fail / (2 * comparisons): with ``comparisons`` such checks in one test the test fails by
    chance with probability <= p_fail (Bonferroni; df from Welch-Satterthwaite).
    """
    d, se, df = welch(a, b)
    mean = 0.5 * (np.mean(a) + np.mean(b))
    stat = (abs(d) - rel * abs(mean)) / se
    bound = t_bound(p_fail / (2 * comparisons), df)
    text = (f"{np.mean(a):.4f} vs {np.mean(b):.4f}: {d / se:+.2f} s.e., {100 * abs(d) / abs(mean):.1f} %; "
            f"excess over {100 * rel:g} % = {stat:+.2f} s.e. (bound {bound:.2f}, df {df:.1f})")
    return stat, bound, text
