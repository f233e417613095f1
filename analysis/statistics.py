"""Statistics of ensemble results on plain numbers: verdicts on differences, trend checks over a
grid of cases, rank correlation.

A statement "A > B" is judged from the difference ``d = A - B`` and its standard error ``se``
(ensemble standard errors combined as ``sqrt(se_A^2 + se_B^2)`` for independent ensembles, or the
standard error of the per-run differences when A and B come from the same runs) by :func:`classify`:

* ``d > 2 se``   -> "holds beyond the spread"
* ``d < -2 se``  -> "contradicted"
* otherwise      -> "within the spread" (the data cannot tell at this ensemble size)

An *apparent exception* is a comparison whose mean difference has the wrong sign; it is a real
exception only when it is "contradicted", otherwise it is within the spread.

Grid layout of the trend checks (the seed paper's Fig. 6 observations and the minimum of Figs. 9/10)
    ``gi[(lub, H_1, H_2)][mesh] = (mean, sem)`` and optionally
    ``gi_runs[(lub, H_1, H_2)][mesh] = array of the per-run G.I.`` (same runs for both meshes).

Only numpy (scipy for :func:`spearman`).  The statistics of one scalar over an ensemble are
:func:`gearrattle.analysis.rattle.ensemble_stats`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = [
    "HOLDS", "WITHIN", "CONTRADICTED", "UNDETERMINED", "K_SPREAD", "VERDICTS", "CHANCE_BEYOND",
    "classify", "combined_se", "difference", "paired_difference", "ratio", "spearman", "Comparison", "TrendCheck",
    "grid_axes", "check_pair_order", "check_falls_with_h1", "check_h2_dip", "check_oil_lowers", "check_minimum_at",
]

HOLDS = "holds beyond the spread"
WITHIN = "within the spread"
CONTRADICTED = "contradicted"
UNDETERMINED = "undetermined (no error estimate)"
#: A difference counts as beyond the spread when it exceeds this many combined standard errors.
K_SPREAD = 2.0

VERDICTS = (HOLDS, WITHIN, CONTRADICTED, UNDETERMINED)
#: probability that a normal difference of true mean 0 falls below -K_SPREAD standard errors
CHANCE_BEYOND = 0.5 * math.erfc(K_SPREAD / math.sqrt(2.0))


def classify(diff: float, se: float, k: float = K_SPREAD) -> str:
    """Verdict on the statement "diff > 0" given its standard error (see the module docstring)."""
    if not (math.isfinite(diff) and math.isfinite(se)) or se < 0:
        return UNDETERMINED
    if diff > k * se:
        return HOLDS
    if diff < -k * se:
        return CONTRADICTED
    return WITHIN


def combined_se(*sems: float) -> float:
    """Standard error of a sum/difference of independent estimates."""
    return float(math.sqrt(sum(s * s for s in sems)))


def difference(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
    """a - b and its standard error from (mean, sem) pairs of independent estimates."""
    return a[0] - b[0], combined_se(a[1], b[1])


def paired_difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the per-run differences a_i - b_i (runs paired by index)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if d.size < 2:
        return float(np.mean(d)) if d.size else math.nan, math.nan
    return float(np.mean(d)), float(np.std(d, ddof=1) / math.sqrt(d.size))


@dataclass(frozen=True)
class Comparison:
    """One tested instance of a trend: where, the expected-positive difference, its s.e., verdict."""

    where: str
    diff: float
    se: float
    verdict: str
    kind: str = ""
    meta: Mapping[str, Any] = field(default_factory=dict)

    @property
    def apparent_exception(self) -> bool:
        """The mean goes the wrong way (whether or not beyond the spread)."""
        return math.isfinite(self.diff) and self.diff < 0

    @property
    def z(self) -> float:
        return self.diff / self.se if self.se and math.isfinite(self.se) else math.nan


@dataclass
class TrendCheck:
    """The comparisons that test one of the paper's statements, and their tally."""

    key: str
    statement: str
    comparisons: list[Comparison]
    note: str = ""

    def counts(self, kind: str | None = None) -> dict[str, int]:
        c = {v: 0 for v in VERDICTS}
        for cmp in self.comparisons:
            if kind is None or cmp.kind == kind:
                c[cmp.verdict] += 1
        return c

    @property
    def n(self) -> int:
        return len(self.comparisons)

    def kinds(self) -> list[str]:
        return list(dict.fromkeys(c.kind for c in self.comparisons))

    def exceptions(self) -> list[Comparison]:
        """Apparent exceptions (mean difference of the wrong sign)."""
        return [c for c in self.comparisons if c.apparent_exception]

    def verdict(self, kind: str | None = None) -> str:
        """Overall: contradicted if any instance is contradicted beyond the spread; holds if every
        instance holds beyond the spread; else within the spread (or undetermined)."""
        c = self.counts(kind)
        tot = sum(c.values())
        if tot == 0:
            return UNDETERMINED
        if c[CONTRADICTED]:
            return CONTRADICTED
        if c[HOLDS] == tot:
            return HOLDS
        if c[UNDETERMINED] == tot:
            return UNDETERMINED
        return WITHIN

    def tally(self, kind: str | None = None) -> str:
        c = self.counts(kind)
        tot = sum(c.values())
        parts = [f"{c[HOLDS]} of {tot} hold beyond the spread", f"{c[WITHIN]} within the spread",
                 f"{c[CONTRADICTED]} contradicted"]
        if c[UNDETERMINED]:
            parts.append(f"{c[UNDETERMINED]} undetermined")
        return ", ".join(parts)


# ---------------------------------------------------------------------------------------------
# The paper's four Fig. 6 observations (and the minimum of Figs. 9/10)
# ---------------------------------------------------------------------------------------------
def grid_axes(gi) -> tuple[list, list, list]:
    """(lubrications in order of appearance, sorted H_1 values, sorted H_2 values) of a grid table."""
    lubs = list(dict.fromkeys(k[0] for k in gi))
    h1s = sorted({k[1] for k in gi})
    h2s = sorted({k[2] for k in gi})
    return lubs, h1s, h2s


def _fmt(x: float) -> str:
    return f"{x:g}"


def _diff(gi, ka, kb, mesh_a, mesh_b=None) -> tuple[float, float]:
    mesh_b = mesh_a if mesh_b is None else mesh_b
    return difference(gi[ka][mesh_a], gi[kb][mesh_b])


def check_pair_order(gi, meshes: Sequence[str], gi_runs=None, k: float = K_SPREAD) -> TrendCheck:
    """"The G.I. of the second gear is always greater than the first": G.I.(meshes[1]) - G.I.(meshes[0])
    per case; paired by run when ``gi_runs`` has both meshes of the case."""
    first, second = meshes[0], meshes[1]
    out = []
    for key in gi:
        if first not in gi[key] or second not in gi[key]:
            continue
        runs = (gi_runs or {}).get(key) or {}
        if first in runs and second in runs and len(runs[first]) == len(runs[second]) >= 2:
            d, se = paired_difference(runs[second], runs[first])
        else:
            d, se = _diff(gi, key, key, second, first)
        lub, h1, h2 = key
        out.append(Comparison(f"{lub}, H_1 = {_fmt(h1)}, H_2 = {_fmt(h2)}", d, se, classify(d, se, k),
                              "case", {"key": key}))
    return TrendCheck("pair_order", f"the G.I. of the second pair ({second}) is greater than that of the "
                      f"first ({first})", out)


def check_falls_with_h1(gi, meshes: Sequence[str], k: float = K_SPREAD) -> TrendCheck:
    """"For the same H_2, increasing H_1 reduces the G.I.": every step H_1(i) -> H_1(i+1) ("step") and
    the whole range H_1 min -> max ("range"), per lubrication, H_2 and pair."""
    lubs, h1s, h2s = grid_axes(gi)
    out = []
    for lub in lubs:
        for h2 in h2s:
            line = [h1 for h1 in h1s if (lub, h1, h2) in gi]
            for m in meshes:
                pts = [h1 for h1 in line if m in gi[(lub, h1, h2)]]
                for a, b in zip(pts, pts[1:]):
                    d, se = _diff(gi, (lub, a, h2), (lub, b, h2), m)
                    out.append(Comparison(f"{lub}, {m}, H_2 = {_fmt(h2)}: H_1 {_fmt(a)} -> {_fmt(b)}", d, se,
                                          classify(d, se, k), "step", {"lub": lub, "mesh": m, "h2": h2}))
                if len(pts) >= 3:
                    a, b = pts[0], pts[-1]
                    d, se = _diff(gi, (lub, a, h2), (lub, b, h2), m)
                    out.append(Comparison(f"{lub}, {m}, H_2 = {_fmt(h2)}: H_1 {_fmt(a)} -> {_fmt(b)}", d, se,
                                          classify(d, se, k), "range", {"lub": lub, "mesh": m, "h2": h2}))
                elif len(pts) == 2:  # the step is the range
                    c = out[-1]
                    out.append(Comparison(c.where, c.diff, c.se, c.verdict, "range", c.meta))
    return TrendCheck("falls_with_h1", "for the same H_2, increasing H_1 reduces the G.I.", out)


def check_h2_dip(gi, meshes: Sequence[str], k: float = K_SPREAD) -> TrendCheck:
    """"For the same H_1, increasing H_2 first reduces and then increases the G.I.": per lubrication,
    H_1 and pair, the curve over H_2 needs an interior point below both ends.

    For each interior point the limiting side is the end closer to it in units of its standard
    error (z = d/se smaller); the point with the largest such z decides: holds if it is below both
    ends beyond the spread, contradicted if even it is above one end beyond the spread (no dip is
    possible), within the spread otherwise.  Needs at least three H_2 values.
    """
    lubs, h1s, h2s = grid_axes(gi)
    out = []
    note = ""
    for lub in lubs:
        for h1 in h1s:
            line = [h2 for h2 in h2s if (lub, h1, h2) in gi]
            for m in meshes:
                pts = [h2 for h2 in line if m in gi[(lub, h1, h2)]]
                if len(pts) < 3:
                    note = "needs at least three H_2 values per curve"
                    continue
                best = None
                for j in range(1, len(pts) - 1):
                    mid = (lub, h1, pts[j])
                    d0, s0 = _diff(gi, (lub, h1, pts[0]), mid, m)
                    d1, s1 = _diff(gi, (lub, h1, pts[-1]), mid, m)
                    z0 = d0 / s0 if s0 > 0 else math.copysign(math.inf, d0) if d0 else 0.0
                    z1 = d1 / s1 if s1 > 0 else math.copysign(math.inf, d1) if d1 else 0.0
                    side = (d0, s0, z0, "falls") if z0 <= z1 else (d1, s1, z1, "rises")
                    if best is None or side[2] > best[0][2]:
                        best = (side, pts[j])
                (d, se, _z, which), h2_mid = best
                means = [gi[(lub, h1, h2)][m][0] for h2 in pts]
                h2_min = pts[int(np.argmin(means))]
                out.append(Comparison(
                    f"{lub}, {m}, H_1 = {_fmt(h1)}: dip at H_2 = {_fmt(h2_mid)} (limiting side: {which}); "
                    f"lowest mean at H_2 = {_fmt(h2_min)}",
                    d, se, classify(d, se, k), "curve",
                    {"lub": lub, "mesh": m, "h1": h1, "h2_dip": h2_mid, "h2_min": h2_min, "limit": which}))
    return TrendCheck("h2_dip", "for the same H_1, increasing H_2 first reduces and then increases the G.I.",
                      out, note if not out else "")


def check_oil_lowers(gi, meshes: Sequence[str], starved: str = "starved", full: str = "full",
                     k: float = K_SPREAD) -> TrendCheck:
    """"The presence of oil between the teeth always decreases the G.I.": starved - full per H_1, H_2, pair."""
    _, h1s, h2s = grid_axes(gi)
    out = []
    for h1 in h1s:
        for h2 in h2s:
            a, b = (starved, h1, h2), (full, h1, h2)
            if a not in gi or b not in gi:
                continue
            for m in meshes:
                if m in gi[a] and m in gi[b]:
                    d, se = _diff(gi, a, b, m)
                    out.append(Comparison(f"{m}, H_1 = {_fmt(h1)}, H_2 = {_fmt(h2)}", d, se, classify(d, se, k),
                                          "case", {"mesh": m, "h1": h1, "h2": h2}))
    return TrendCheck("oil_lowers", f"oil ({full}) lowers the G.I. compared with {starved} lubrication", out)


def check_minimum_at(gi, meshes: Sequence[str], h1: float, h2: float, k: float = K_SPREAD) -> TrendCheck:
    """"(H_1, H_2) gives the minimum G.I." (Figs. 9/10): for each lubrication and pair, every other
    case minus the named one (positive where the named case is lower)."""
    lubs, _, _ = grid_axes(gi)
    out = []
    for lub in lubs:
        ref = (lub, h1, h2)
        if ref not in gi:
            continue
        for m in meshes:
            others = [key for key in gi if key[0] == lub and key != ref and m in gi[key]]
            if not others or m not in gi[ref]:
                continue
            # the most challenging competitor: lowest z of (other - ref)
            worst = None
            for key in others:
                d, se = _diff(gi, key, ref, m)
                z = d / se if se > 0 else (math.inf if d > 0 else -math.inf if d < 0 else 0.0)
                if worst is None or z < worst[2]:
                    worst = (d, se, z, key)
            d, se, _z, key = worst
            out.append(Comparison(f"{lub}, {m}: closest competitor H_1 = {_fmt(key[1])}, H_2 = {_fmt(key[2])}",
                                  d, se, classify(d, se, k), "case", {"lub": lub, "mesh": m, "other": key}))
    return TrendCheck("minimum_at", f"(H_1, H_2) = ({_fmt(h1)}, {_fmt(h2)}) gives the lowest G.I. of its "
                      f"lubrication", out)


def ratio(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
    """a / b and its standard error (first order, independent) from (mean, sem) pairs; NaN where undefined."""
    (ma, sa), (mb, sb) = a, b
    if not (math.isfinite(ma) and math.isfinite(mb)) or mb == 0:
        return math.nan, math.nan
    r = ma / mb
    if not (math.isfinite(sa) and math.isfinite(sb)):
        return r, math.nan
    return r, abs(r) * math.sqrt((sa / ma) ** 2 + (sb / mb) ** 2) if ma else math.nan


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation (ties get average ranks)."""
    from scipy.stats import spearmanr

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return math.nan
    return float(spearmanr(x[ok], y[ok]).statistic)
