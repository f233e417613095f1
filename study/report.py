"""The paper study's statistics, trend checks, figures and Markdown report.

Everything here works on the *data* of a study (ensemble means and standard errors per case) and
knows nothing about how it was computed; :mod:`gearrattle.study.reproduce` runs the cases.

Trend checks
    Every statement of the report is computed from the data.  A statement "A > B" is judged from
    the difference ``d = A - B`` and its standard error ``se`` (ensemble standard errors combined
    as ``sqrt(se_A^2 + se_B^2)`` for independent ensembles, or the standard error of the per-run
    differences when A and B come from the same runs) by :func:`classify`:

    * ``d > 2 se``   -> "holds beyond the spread"
    * ``d < -2 se``  -> "contradicted"
    * otherwise      -> "within the spread" (the data cannot tell at this ensemble size)

    An *apparent exception* is a comparison whose mean difference has the wrong sign; it is a real
    exception only when it is "contradicted", otherwise it is within the spread.

Data layout
    ``gi[(lub, H_1, H_2)][mesh] = (mean, sem)`` and optionally
    ``gi_runs[(lub, H_1, H_2)][mesh] = array of the per-run G.I.`` (same runs for both meshes).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = [
    "HOLDS", "WITHIN", "CONTRADICTED", "UNDETERMINED", "K_SPREAD",
    "classify", "combined_se", "Comparison", "TrendCheck",
    "check_pair_order", "check_falls_with_h1", "check_h2_dip", "check_oil_lowers", "check_minimum_at",
    "paired_difference",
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
def _axes(gi) -> tuple[list, list, list]:
    lubs = list(dict.fromkeys(k[0] for k in gi))
    h1s = sorted({k[1] for k in gi})
    h2s = sorted({k[2] for k in gi})
    return lubs, h1s, h2s


def _fmt(x: float) -> str:
    return f"{x:g}"


def _diff(gi, ka, kb, mesh_a, mesh_b=None) -> tuple[float, float]:
    mesh_b = mesh_a if mesh_b is None else mesh_b
    ma, sa = gi[ka][mesh_a]
    mb, sb = gi[kb][mesh_b]
    return ma - mb, combined_se(sa, sb)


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
    lubs, h1s, h2s = _axes(gi)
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
    lubs, h1s, h2s = _axes(gi)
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
    _, h1s, h2s = _axes(gi)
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
    lubs, _, _ = _axes(gi)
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


# ---------------------------------------------------------------------------------------------
# Study data
# ---------------------------------------------------------------------------------------------
#: the paper's reported G.I. (pair 1, pair 2) and where: (figure, lubrication, H_1, H_2)
PAPER_GI = (
    ("Fig. 7", "starved", 0.0, 0.0, 10.1, 17.7),
    ("Fig. 8", "full", 0.0, 0.0, 8.0, 14.4),
    ("Fig. 9", "starved", 0.2, 1.0, 6.2, 11.5),
    ("Fig. 10", "full", 0.2, 1.0, 3.9, 5.9),
    ("Fig. 12", "full_cold", 0.0, 0.0, 5.51, 6.20),
)

LUB_LABEL = {"starved": "starved", "full": "full", "full_cold": "full and cold (μ = 0.5 Pa·s)"}


@dataclass
class CaseData:
    """One case of the study: where in the grid, its scalar outputs and (optional) arrays."""

    lub: str
    h1: float
    h2: float
    status: str = "missing"
    outputs: dict = field(default_factory=dict)
    arrays: dict = field(default_factory=dict)
    error: str | None = None
    case_id: str = ""
    wall_time: float = math.nan

    @property
    def key(self) -> tuple:
        return (self.lub, self.h1, self.h2)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def gi(self, mesh: str) -> tuple[float, float]:
        return (float(self.outputs.get(f"gi_{mesh}", math.nan)), float(self.outputs.get(f"gi_{mesh}_sem", math.nan)))


def gi_table(cases: Sequence[CaseData], meshes: Sequence[str], lubs: Sequence[str] | None = None):
    """``(gi, gi_runs)`` of the ok cases (see the module docstring), optionally only some lubrications."""
    gi, runs = {}, {}
    for c in cases:
        if not c.ok or (lubs is not None and c.lub not in lubs):
            continue
        gi[c.key] = {m: c.gi(m) for m in meshes if f"gi_{m}" in c.outputs}
        r = {m: np.asarray(c.arrays[f"gi_runs.{m}"]) for m in meshes if f"gi_runs.{m}" in c.arrays}
        if r:
            runs[c.key] = r
    return gi, runs


def run_checks(cases: Sequence[CaseData], meshes: Sequence[str]) -> list[TrendCheck]:
    """The paper's four Fig. 6 observations (and the Figs. 9/10 minimum) on the starved/full grid."""
    gi, runs = gi_table(cases, meshes, lubs=("starved", "full"))
    return [
        check_pair_order(gi, meshes, runs),
        check_falls_with_h1(gi, meshes),
        check_h2_dip(gi, meshes),
        check_oil_lowers(gi, meshes),
        check_minimum_at(gi, meshes, 0.2, 1.0),
    ]


# ---------------------------------------------------------------------------------------------
# Figures (matplotlib, Agg canvas)
# ---------------------------------------------------------------------------------------------
def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


_SERIES = (  # (lubrication, mesh index, marker, colour, paper's legend)
    ("starved", 0, "D", "C0", "1st pair, starved"),
    ("starved", 1, "s", "C1", "2nd pair, starved"),
    ("full", 0, "^", "C2", "1st pair, full"),
    ("full", 1, "x", "C3", "2nd pair, full"),
)


def plot_fig6(cases: Sequence[CaseData], meshes: Sequence[str], path, n_runs: int) -> None:
    """Fig. 6: G.I. vs H_1, one panel per H_2 ((a)-(e)), error bars = ensemble s.e.; (f) the grid."""
    gi, _ = gi_table(cases, meshes, lubs=("starved", "full"))
    _, h1s, h2s = _axes(gi) if gi else ([], [], [])
    fig = _figure((13.0, 8.0))
    axes = fig.subplots(2, 3).ravel()
    letters = "abcdefghijklmnop"
    for i, h2 in enumerate(h2s[:5]):
        ax = axes[i]
        for lub, mi, mk, col, label in _SERIES:
            if mi >= len(meshes):
                continue
            pts = [(h1, *gi[(lub, h1, h2)][meshes[mi]]) for h1 in h1s
                   if (lub, h1, h2) in gi and meshes[mi] in gi[(lub, h1, h2)]]
            if not pts:
                continue
            x, y, e = (np.array(v, dtype=float) for v in zip(*pts))
            ax.errorbar(x, y, yerr=np.where(np.isfinite(e), e, 0.0), marker=mk, color=col, ms=5, lw=1.0,
                        capsize=3, label=label, mfc="none" if mk == "s" else col)
        ax.set_title(f"({letters[i]}) H_2 = {h2:g} N·m")
        ax.set_xlabel("H_1 [N·m]")
        ax.set_ylabel("G.I. [-]")
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    # (f): the prospect of the numerical experimentation
    axf = axes[5]
    axf.axis("off")
    axf.set_title(f"({letters[min(len(h2s), 5)]}) prospect of the numerical experimentation", fontsize=10)
    if h1s and h2s:
        done = {c.key: c for c in cases}
        cell = []
        for h2 in h2s:
            row = []
            for h1 in h1s:
                marks = []
                for lub, tag in (("starved", "S"), ("full", "F")):
                    c = done.get((lub, h1, h2))
                    marks.append(tag if c is not None and c.ok else "–")
                row.append("".join(marks))
            cell.append(row)
        tab = axf.table(cellText=cell, rowLabels=[f"H_2 = {h:g}" for h in h2s],
                        colLabels=[f"H_1 = {h:g}" for h in h1s], loc="center", cellLoc="center")
        tab.auto_set_font_size(False)
        tab.set_fontsize(8)
        tab.scale(1.0, 1.4)
        axf.text(0.5, 0.02, f"S = starved, F = full; {n_runs} perturbed runs per case", ha="center",
                 transform=axf.transAxes, fontsize=8)
    for j in range(len(h2s[:5]), 5):
        axes[j].axis("off")
    fig.suptitle("Fig. 6 reproduced: gear index vs H_1 (ensemble mean ± s.e.)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_heatmaps(cases: Sequence[CaseData], meshes: Sequence[str], path, quantity: str = "gi",
                  label: str = "G.I. [-]", log: bool = False, scale: float = 1.0) -> None:
    """One heat map per pair (rows) and lubrication (columns) of ``<quantity>_<mesh>`` over (H_1, H_2)."""
    lubs = ["starved", "full"]
    ok = [c for c in cases if c.ok and c.lub in lubs]
    h1s = sorted({c.h1 for c in ok})
    h2s = sorted({c.h2 for c in ok})
    fig = _figure((4.2 * len(lubs) + 1.0, 3.4 * len(meshes) + 0.6))
    axes = np.atleast_2d(fig.subplots(len(meshes), len(lubs), squeeze=False))
    by = {c.key: c for c in ok}
    for i, m in enumerate(meshes):
        vals = np.full((len(h2s), len(h1s)), np.nan)
        sems = np.full_like(vals, np.nan)
        for j, lub in enumerate(lubs):
            for a, h2 in enumerate(h2s):
                for b_, h1 in enumerate(h1s):
                    c = by.get((lub, h1, h2))
                    if c is not None:
                        vals[a, b_] = c.outputs.get(f"{quantity}_{m}", np.nan) * scale
                        sems[a, b_] = c.outputs.get(f"{quantity}_{m}_sem", np.nan) * scale
            ax = axes[i, j]
            show = np.log10(vals) if log else vals
            im = ax.imshow(show, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(h1s)), [f"{h:g}" for h in h1s])
            ax.set_yticks(range(len(h2s)), [f"{h:g}" for h in h2s])
            ax.set_xlabel("H_1 [N·m]")
            ax.set_ylabel("H_2 [N·m]")
            ax.set_title(f"{m}, {lub}", fontsize=10)
            finite = show[np.isfinite(show)]
            mid = float(np.mean([finite.min(), finite.max()])) if finite.size else 0.0
            for a in range(len(h2s)):
                for b_ in range(len(h1s)):
                    if np.isfinite(vals[a, b_]):
                        txt = f"{vals[a, b_]:.3g}"
                        if np.isfinite(sems[a, b_]):
                            txt += f"\n±{sems[a, b_]:.2g}"
                        ax.text(b_, a, txt, ha="center", va="center", fontsize=6.5,
                                color="w" if show[a, b_] < mid else "k")
            cb = fig.colorbar(im, ax=ax, shrink=0.85)
            cb.set_label(f"log10 {label}" if log else label, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_time_histories(case: CaseData, meshes: Sequence[str], b: Mapping[str, float], path, title: str) -> None:
    """Figs. 7-10: s = r_S Δθ of both pairs (µm) over the analysis window with the ±b flank lines."""
    t = np.asarray(case.arrays.get("t", []), dtype=float)
    fig = _figure((10.0, 2.8 * len(meshes) + 0.6))
    axes = fig.subplots(len(meshes), 1, squeeze=False)[:, 0]
    for ax, m, letter in zip(axes, meshes, "abcdefgh"):
        s = np.asarray(case.arrays.get(f"{m}.s", []), dtype=float)
        if t.size and s.size == t.size:
            ax.plot(t, s * 1e6, lw=0.6, color="C0")
            ax.set_xlim(t[0], t[-1])
        ax.axhline(-b[m] * 1e6, color="C3", ls="--", lw=0.9, label="drive flanks (s = -b)")
        ax.axhline(+b[m] * 1e6, color="C2", ls="--", lw=0.9, label="coast flanks (s = +b)")
        g, se = case.gi(m)
        run0 = case.arrays.get(f"gi_runs.{m}")
        extra = f", this run {float(run0[0]):.2f}" if run0 is not None and len(run0) else ""
        ax.set_title(f"({letter}) {m}: G.I. = {g:.2f} ± {se:.2f}{extra}", fontsize=10)
        ax.set_ylabel("s = r_S Δθ [µm]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def band_fraction(f, P, centre: float, half_width: float = 2.0) -> float:
    """Share of the PSD's total power within centre ± half_width Hz."""
    f = np.asarray(f, dtype=float)
    P = np.asarray(P, dtype=float)
    tot = float(np.sum(P))
    if tot <= 0:
        return math.nan
    return float(np.sum(P[np.abs(f - centre) <= half_width])) / tot


def plot_psds(case: CaseData, meshes: Sequence[str], path, title: str, mark=(25.0, 50.0), fmax: float = 500.0) -> None:
    """Figs. 11-12: PSD of s of both pairs over the analysis window (mean over the ensemble runs)."""
    f = np.asarray(case.arrays.get("psd.f", []), dtype=float)
    fig = _figure((10.0, 2.9 * len(meshes) + 0.6))
    axes = fig.subplots(len(meshes), 1, squeeze=False)[:, 0]
    for ax, m, letter in zip(axes, meshes, "abcdefgh"):
        P = np.asarray(case.arrays.get(f"psd.{m}", []), dtype=float)
        if f.size and P.size == f.size:
            pos = P > 0
            ax.semilogy(f[pos], P[pos] * 1e12, lw=0.8, color="C0")
        for fm in mark:
            ax.axvline(fm, color="C3", ls=":", lw=1.0)
            ax.text(fm, 0.97, f" {fm:g} Hz", color="C3", fontsize=8, va="top", transform=ax.get_xaxis_transform())
        g, se = case.gi(m)
        ax.set_title(f"({letter}) {m}: G.I. = {g:.2f} ± {se:.2f}", fontsize=10)
        ax.set_xlim(0.0, fmax)
        ax.set_ylabel("PSD of s [µm²/Hz]")
        ax.grid(True, which="both", alpha=0.3)
    axes[-1].set_xlabel("frequency [Hz]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_impact_histograms(cases: Sequence[tuple[str, CaseData]], meshes: Sequence[str], path, bins: int = 30) -> None:
    """Impact (approach) speed distributions per pair (rows), flank (colours) and case (columns)."""
    fig = _figure((3.6 * len(cases) + 0.5, 2.9 * len(meshes) + 0.6))
    axes = fig.subplots(len(meshes), len(cases), squeeze=False)
    for j, (label, c) in enumerate(cases):
        for i, m in enumerate(meshes):
            ax = axes[i, j]
            vd = np.asarray(c.arrays.get(f"impact_v.{m}.drive", []), dtype=float) * 1e3
            vc = np.asarray(c.arrays.get(f"impact_v.{m}.coast", []), dtype=float) * 1e3
            both = np.concatenate([vd, vc])
            edges = np.histogram_bin_edges(both if both.size else np.array([0.0, 1.0]), bins=bins)
            rd = c.outputs.get(f"impact_rate_{m}_drive", math.nan)
            rc = c.outputs.get(f"impact_rate_{m}_coast", math.nan)
            ax.hist(vd, bins=edges, alpha=0.6, color="C3", label=f"drive {rd:.0f}/s")
            ax.hist(vc, bins=edges, alpha=0.6, color="C2", label=f"coast {rc:.0f}/s")
            ax.set_yscale("log")
            ax.set_title(f"{m}, {label}", fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
            if i == len(meshes) - 1:
                ax.set_xlabel("impact speed [mm/s]")
            if j == 0:
                ax.set_ylabel("impacts (all runs)")
    fig.suptitle("Impact-speed distributions per pair and flank (all ensemble runs pooled)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation (ties get average ranks)."""
    from scipy.stats import spearmanr

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return math.nan
    return float(spearmanr(x[ok], y[ok]).statistic)


# ---------------------------------------------------------------------------------------------
# The study and its report
# ---------------------------------------------------------------------------------------------
@dataclass
class Study:
    """What :func:`make_figures` and :func:`write_markdown` need."""

    cases: list[CaseData]
    meshes: list[str]
    b: dict                      # half backlash per mesh, m
    m_eq: dict                   # impact equivalent mass per mesh, kg (None: no energies)
    options: dict                # ensemble, t_end, transient, perturbation, seed, formulation, method, rtol
    model_path: Any
    sim: Any                     # the model's Simulation (no preset): parameters, start state, engine
    h1s: list
    h2s: list
    timing: dict = field(default_factory=dict)
    command: str = ""
    quick: bool = False
    results_file: str = ""
    csv_file: str = ""
    notes: list = field(default_factory=list)

    def case(self, lub: str, h1: float, h2: float) -> CaseData | None:
        for c in self.cases:
            if c.key == (lub, float(h1), float(h2)):
                return c
        return None

    @property
    def failed(self) -> list[CaseData]:
        return [c for c in self.cases if not c.ok]


FIGURE_CASES = (  # (figure key, lubrication, H_1, H_2, title)
    ("fig07", "starved", 0.0, 0.0, "Fig. 7: H_1 = 0, H_2 = 0, starved lubrication"),
    ("fig08", "full", 0.0, 0.0, "Fig. 8: H_1 = 0, H_2 = 0, full lubrication"),
    ("fig09", "starved", 0.2, 1.0, "Fig. 9: H_1 = 0.2, H_2 = 1, starved lubrication"),
    ("fig10", "full", 0.2, 1.0, "Fig. 10: H_1 = 0.2, H_2 = 1, full lubrication"),
)
PSD_CASES = (
    ("fig11", "starved", 0.0, 0.0, "Fig. 11: PSD, H_1 = 0, H_2 = 0, starved lubrication"),
    ("fig12", "full_cold", 0.0, 0.0, "Fig. 12: PSD, H_1 = 0, H_2 = 0, full and cold (μ = 0.5 Pa·s)"),
)


def engine_cycle_of(sim):
    """(component name, EngineCycle) of the first engine-cycle torque source of the model, or (None, None)."""
    for name, comp in sim.model.components.items():
        cyc = getattr(comp, "cycle", None)
        if cyc is not None and hasattr(cyc, "orders"):
            return name, cyc
    return None, None


def make_figures(study: Study, out_dir, progress: bool = False) -> dict[str, str]:
    """Write every figure into ``out_dir``; returns {key: file name} of those written."""
    from pathlib import Path

    from tqdm.auto import tqdm

    out = Path(out_dir)
    jobs = []
    n = int(study.options.get("ensemble", 1))
    jobs.append(("fig06", "fig06_gi_vs_H1.png", lambda p: plot_fig6(study.cases, study.meshes, p, n)))
    jobs.append(("fig06_heat", "fig06_gi_heatmaps.png",
                 lambda p: plot_heatmaps(study.cases, study.meshes, p, "gi", "G.I. [-]")))
    for key, lub, h1, h2, title in FIGURE_CASES:
        c = study.case(lub, h1, h2)
        if c is not None and c.ok and "t" in c.arrays:
            jobs.append((key, f"{key}_time_history_{lub}_H1_{h1:g}_H2_{h2:g}.png",
                         lambda p, c=c, title=title: plot_time_histories(c, study.meshes, study.b, p, title)))
    for key, lub, h1, h2, title in PSD_CASES:
        c = study.case(lub, h1, h2)
        if c is not None and c.ok and "psd.f" in c.arrays:
            jobs.append((key, f"{key}_psd_{lub}_H1_{h1:g}_H2_{h2:g}.png",
                         lambda p, c=c, title=title: plot_psds(c, study.meshes, p, title)))
    ename, cycle = engine_cycle_of(study.sim)
    if cycle is not None:
        from ..components.engine_cycle import plot_harmonics

        jobs.append(("engine", "engine_harmonics.png", lambda p: plot_harmonics(cycle, p, n_orders=16)))
    hist_cases = [(f"{lub}, ({h1:g}, {h2:g})", study.case(lub, h1, h2)) for _, lub, h1, h2, _ in FIGURE_CASES]
    hist_cases = [(lab, c) for lab, c in hist_cases if c is not None and c.ok]
    if hist_cases:
        jobs.append(("impact_hist", "impact_speed_histograms.png",
                     lambda p: plot_impact_histograms(hist_cases, study.meshes, p)))
    if any(f"rattle_power_{m}" in c.outputs for c in study.cases for m in study.meshes):
        jobs.append(("heat_power", "rattle_power_heatmaps.png",
                     lambda p: plot_heatmaps(study.cases, study.meshes, p, "rattle_power", "rattle power [mW]",
                                             scale=1e3)))
    jobs.append(("heat_rate", "impact_rate_heatmaps.png",
                 lambda p: plot_heatmaps(study.cases, study.meshes, p, "impact_rate", "impacts per second")))
    written = {}
    for key, fname, fn in tqdm(jobs, desc="figures", unit="fig", disable=not progress):
        fn(out / fname)
        written[key] = fname
    return written


def _pm(mean: float, sem: float, digits: int = 2) -> str:
    if not math.isfinite(mean):
        return "—"
    if not math.isfinite(sem):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {sem:.{digits}f}"


def _ratio(a: tuple, b: tuple) -> tuple[float, float]:
    (ma, sa), (mb, sb) = a, b
    if not (math.isfinite(ma) and math.isfinite(mb)) or mb == 0:
        return math.nan, math.nan
    r = ma / mb
    if not (math.isfinite(sa) and math.isfinite(sb)):
        return r, math.nan
    return r, abs(r) * math.sqrt((sa / ma) ** 2 + (sb / mb) ** 2) if ma else math.nan


def _si(text: Any) -> str:
    return "—" if text is None else str(text)


def open_parameters(study: Study) -> list[tuple[str, str, str]]:
    """(what the paper leaves open, what it says, the value used here) -- read from the model file
    and the assembled system (its parameter vector and start state)."""
    import tomllib

    sim = study.sim
    system = sim.system
    try:
        raw = tomllib.loads(open(study.model_path, encoding="utf-8").read())
    except Exception:  # noqa: BLE001 - the table then shows only the system's values
        raw = {}
    comps = raw.get("components", {})

    def pv(name: str) -> float:
        try:
            return float(system.p0[system.index("param", name)])
        except KeyError:
            return math.nan

    rows = []
    meshes = study.meshes
    m1 = comps.get(meshes[0], {}) if meshes else {}
    for m in meshes:
        c = comps.get(m, {})
        kp = pv(f"{m}.k_p")
        rows.append((f"k_p of {m} (Cai pair stiffness)", "from ref. [16], not printed",
                     f"{kp:.4g} N/m: mean mesh stiffness = c_γ·Z with c_γ = {_si(c.get('c_gamma'))} (ISO 6336-1) "
                     f"over Cai's mean shape factor"))
    rows.append(("C_a (Cai shape coefficient)", "not printed",
                 ", ".join(f"{m}: {pv(f'{m}.C_a'):g}" for m in meshes) + " (a pair is soft entering and leaving)"))
    for m in meshes:
        c = comps.get(m, {})
        rows.append((f"Z of {m} (oil-film width)", "which face width is not said",
                     f"{pv(f'{m}.Z') * 1e3:.4g} mm, the narrower of {_si(c.get('face_width_P'))} / "
                     f"{_si(c.get('face_width_S'))}"))
    drags = [n for n, c in comps.items() if c.get("type") == "BearingDrag"]
    for i, d in enumerate(drags, 1):
        rows.append((f"T_b{i} (bearing drag, {d})", "SKF formulas, values not printed",
                     f"{pv(f'{d}.T_0'):g} N·m constant, sign of the wheel speed (unloaded needle bearings: 0.005–0.1 N·m, docs/model_notes.md)"))
    eng = comps.get("engine", {})
    ename, cycle = engine_cycle_of(sim)
    if eng:
        keys = ("bore_m", "stroke_m", "conrod_m", "compression_ratio", "reciprocating_mass_kg", "fuel_mass_kg",
                "n_orders", "speed_rpm")
        desc = ", ".join(f"{k} = {eng[k]}" for k in keys if k in eng)
        mean = pv(f"{ename or 'engine'}.mean")
        rows.append(("engine torque", "from a measured pressure cycle, not available",
                     f"{eng.get('from', eng.get('type'))}: slider crank over a synthetic diesel cycle "
                     f"(polytropic, Wiebe), firing 1-3-4-2; {desc}; mean torque balanced to the losses = "
                     f"{mean:.4g} N·m" + (f" (indicated mean of the cycle {cycle.indicated_mean_torque():.1f} N·m)"
                                           if cycle is not None else "")))
    shaft = comps.get("shaft", {})
    rows.append(("σ_t (primary-shaft damping)", "Table 1: 0.31 N·m·s; text: 1/1000 of critical (≈ 1e-3)",
                 f"{pv('shaft.d'):g} N·m·s/rad (the table; {_si(shaft.get('d'))})"))
    h2s = ", ".join(f"{h:g}" for h in study.h2s)
    rows.append(("H_2 values", "Table 3: 0, 0.1, 1, 10, 20 N·m; Fig. 6: 0, 0.1, 1, 5, 10 N·m",
                 f"{h2s} N·m (the figure's)"))
    if m1:
        rows.append(("Table 2 readings (scan splits digits)", "2.4|1, 24|1, 1.4|13, 2.2|23",
                     f"module {_si(m1.get('module'))}, pressure angle {_si(m1.get('pressure_angle'))}, "
                     f"ε_α = {_si(m1.get('eps_alpha'))}, ε = {_si(m1.get('eps'))}"))
    for m in meshes:
        rows.append((f"radii of {m}", "r in Eq. 2 not defined",
                     f"base radii r = r_pitch·cos α: r_P = {pv(f'{m}.r_P') * 1e3:.3f} mm, "
                     f"r_S = {pv(f'{m}.r_S') * 1e3:.3f} mm; half backlash b = {pv(f'{m}.b') * 1e6:.1f} µm"))
    x0 = dict(zip(system.state_names, system.x0))
    w0 = pv("w0")
    start = [f"w0 = {w0:.4f} rad/s ({w0 * 30 / math.pi:.1f} rev/min)"]
    for nm, v in x0.items():
        if nm.endswith(".dw") and v:
            start.append(f"{nm} = {v:+.4g} rad/s (periodic start: the idle speed holds on average)")
        if nm.endswith(".phi_rel") and v and any(nm.startswith(m + ".") for m in meshes):
            start.append(f"{nm} = {v:.4g} rad (on the drive flanks)")
    rows.append(("start state", "not given", "; ".join(start)))
    clutch = comps.get("clutch", {})
    form = study.options.get("formulation") or clutch.get("formulation", "—")
    rows.append(("clutch friction law", "Eq. 4 damaged; sgn smoothed by ξ = (2/π)atan(σx), σ = 1e6",
                 f"'{form}'" + (" (event-located stick/slip modes, agrees with the smoothed law's statistics "
                                "and is 5–100× faster; docs/model_notes.md, Numerics)" if form == "stickslip" else "")))
    rows.append(("solver", "Matlab Dormand–Prince 4(5), tolerances not given",
                 f"method {study.options.get('method', 'auto')} (compiled DOPRI5 with event location for "
                 f"stick/slip), rtol = {study.options.get('rtol', 1e-6):g}"))
    rows.append(("analysis window", "10 kHz, after a transient (length not said)",
                 f"[{study.options.get('transient'):g}, {study.options.get('t_end'):g}] s at "
                 f"{sim.system.info.get('experiment', {}).get('sample_rate', 1e4):g} Hz"))
    rows.append(("ensemble", "single runs", f"{study.options.get('ensemble')} runs per case, mesh relative angles "
                 f"perturbed by ±{study.options.get('perturbation', 1e-9):g} rad (run 0 unperturbed), "
                 f"seed {study.options.get('seed', 0)}"))
    rows.append(("impact energy mass", "— (beyond the paper)",
                 ", ".join(f"{m}: m_eq = J_wheel/r_S² = {v:.4g} kg" for m, v in study.m_eq.items() if v)))
    return rows


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def esc(x):
        return str(x).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(map(esc, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(map(esc, r)) + " |" for r in rows]
    return "\n".join(lines)


def _verdict_word(v: str) -> str:
    return {HOLDS: "**holds beyond the spread**", WITHIN: "within the spread", CONTRADICTED: "**contradicted**",
            UNDETERMINED: "undetermined"}.get(v, v)


def write_markdown(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str], out_dir) -> Any:
    """Write ``report.md`` into ``out_dir`` and return its path."""
    from pathlib import Path

    out = Path(out_dir)
    L: list[str] = []
    o = study.options
    n = int(o.get("ensemble", 1))
    meshes = study.meshes
    L.append("# The seed paper's numerical study, reproduced")
    L.append("")
    L.append(f"Made by `{study.command}`" + (" (**quick mode: reduced grid, short runs — not the study**)"
                                              if study.quick else "") + ".")
    tm = study.timing
    if tm:
        L.append("")
        L.append(f"Wall time **{tm.get('wall', math.nan):.1f} s** (cases {tm.get('sweep', math.nan):.1f} s, "
                 f"figures and report {tm.get('figures', math.nan):.1f} s) on {tm.get('cpus', '?')} CPUs with "
                 f"{tm.get('workers', '?')} workers; {tm.get('n_run', 0)} cases run now, {tm.get('n_skipped', 0)} "
                 f"taken from an earlier run of the same settings; time in the case function (summed over cases) "
                 f"{tm.get('cpu', math.nan):.1f} s ({tm.get('runs', 0)} runs of {o.get('t_end'):g} s"
                 f"{', %.2f s per run' % (tm['cpu'] / tm['runs']) if tm.get('runs') else ''}), of which the "
                 f"worker processes were on a CPU for {tm.get('cpu_process', math.nan):.1f} s. "
                 f"Load average at the start {tm.get('load', '?')}: the machine is shared, timings are inflated; "
                 f"on {tm.get('workers', '?')} otherwise idle cores the cases would take about "
                 f"{tm.get('cpu_process', math.nan) / max(1, int(tm.get('workers', 1) or 1)):.0f} s (CPU seconds / "
                 f"workers).")
    L.append("")
    L.append(f"Every G.I. is the mean ± standard error over an ensemble of {n} runs whose starts differ by "
             f"~{o.get('perturbation', 1e-9):g} rad (the motion is chaotic: single runs scatter by several per cent). "
             f"Window [{o.get('transient'):g}, {o.get('t_end'):g}] s, sampled at "
             f"{study.sim.system.info.get('experiment', {}).get('sample_rate', 1e4):g} Hz. "
             f"A statement is said to hold *beyond the spread* when the difference exceeds {K_SPREAD:g} combined "
             f"standard errors, to be *contradicted* when it goes the other way by as much, and to be *within the "
             f"spread* otherwise.")
    for note in study.notes:
        L += ["", note]
    if study.failed:
        L.append("")
        L.append(f"**{len(study.failed)} case(s) failed** and are missing from the figures and checks:")
        for c in study.failed:
            L.append(f"- {c.lub}, H_1 = {c.h1:g}, H_2 = {c.h2:g}: {c.error or c.status}")
    L.append("")
    L.append(f"Results: `{study.results_file}` (SQLite, resumable), `{study.csv_file}` (one row per case).")

    # --- 1. paper values -----------------------------------------------------------------
    L += ["", "## 1. Gear index: reproduced beside the paper", ""]
    rows = []
    ref = None
    ratio_rows = []
    for fig, lub, h1, h2, p1, p2 in PAPER_GI:
        c = study.case(lub, h1, h2)
        if c is None or not c.ok or len(meshes) < 2:
            rows.append((fig, f"{LUB_LABEL.get(lub, lub)}, ({h1:g}, {h2:g})", p1, "—", p2, "—", "—"))
            continue
        g1, g2 = c.gi(meshes[0]), c.gi(meshes[1])
        rows.append((fig, f"{LUB_LABEL.get(lub, lub)}, ({h1:g}, {h2:g})", f"{p1:g}", _pm(*g1), f"{p2:g}", _pm(*g2),
                     f"{g1[0] / p1:.2f} / {g2[0] / p2:.2f}"))
        if ref is None and fig == "Fig. 7":
            ref = (c, p1, p2)
        elif ref is not None:
            r1, s1 = _ratio(g1, ref[0].gi(meshes[0]))
            r2, s2 = _ratio(g2, ref[0].gi(meshes[1]))
            ratio_rows.append((f"{fig} / Fig. 7", f"{p1 / ref[1]:.2f}", _pm(r1, s1), f"{p2 / ref[2]:.2f}",
                               _pm(r2, s2)))
    L.append(_table(["figure", "case (H_1, H_2) [N·m]", "paper G.I.₁", "reproduced G.I.₁", "paper G.I.₂",
                     "reproduced G.I.₂", "reproduced / paper (1 / 2)"], rows))
    L.append("")
    L.append("The absolute level depends on what the paper leaves open (mesh stiffness, bearing drags, the engine "
             "cycle: section 7); the ratios to the undamped starved case (Fig. 7) are the more telling comparison:")
    L.append("")
    if ratio_rows:
        L.append(_table(["ratio", "paper pair 1", "reproduced pair 1", "paper pair 2", "reproduced pair 2"],
                        ratio_rows))

    # --- 2. Fig. 6 ---------------------------------------------------------------------------
    L += ["", "## 2. Fig. 6: G.I. versus the clutch hysteresis", ""]
    if "fig06" in figures:
        L.append(f"![Fig. 6]({figures['fig06']})")
        L.append("")
    if "fig06_heat" in figures:
        L.append(f"![G.I. heat maps]({figures['fig06_heat']})")
        L.append("")
    gi, _ = gi_table(study.cases, meshes, lubs=("starved", "full"))
    grid_rows = []
    for c in sorted((c for c in study.cases if c.ok and c.lub in ("starved", "full")),
                    key=lambda c: (c.lub != "starved", c.h2, c.h1)):
        grid_rows.append((c.lub, f"{c.h1:g}", f"{c.h2:g}", *(_pm(*c.gi(m)) for m in meshes)))
    if grid_rows:
        L.append("<details><summary>G.I. of every case (mean ± s.e.)</summary>")
        L.append("")
        L.append(_table(["lubrication", "H_1", "H_2", *(f"G.I. {m}" for m in meshes)], grid_rows))
        L.append("")
        L.append("</details>")

    L += ["", "### The paper's observations, checked", ""]
    L.append("The paper: *\"Apart from a few exceptions, probably of a numerical nature\"*, (1) the G.I. of the "
             "second pair is always greater than the first one; (2) for the same H_2, increasing H_1 reduces the "
             "G.I.; (3) for the same H_1, increasing H_2 first reduces and then increases the G.I.; (4) oil always "
             "lowers the G.I. And (Figs. 9–10) (H_1, H_2) = (0.2, 1) gives the minimum G.I.")
    L.append("")
    trows = []
    labels = {"pair_order": "(1) 2nd pair above 1st", "falls_with_h1": "(2) G.I. falls with H_1",
              "h2_dip": "(3) with H_2 first falls, then rises", "oil_lowers": "(4) oil lowers the G.I.",
              "minimum_at": "(Figs. 9–10) minimum at (0.2, 1)"}
    units = {"pair_order": "cases (lubrication × H_1 × H_2)", "falls_with_h1": "",
             "h2_dip": "curves over H_2 (lubrication × pair × H_1)", "oil_lowers": "cases (pair × H_1 × H_2)",
             "minimum_at": "lubrication × pair"}
    for ch in checks:
        if ch.key == "falls_with_h1":
            for kind, what in (("range", "whole range H_1 min → max, per lubrication × pair × H_2"),
                               ("step", "single steps of H_1")):
                trows.append((labels[ch.key] + f" — {kind}", _verdict_word(ch.verdict(kind)), ch.tally(kind), what))
        else:
            trows.append((labels.get(ch.key, ch.key), _verdict_word(ch.verdict()),
                          ch.tally() if ch.n else (ch.note or "nothing to compare"), units.get(ch.key, "")))
    L.append(_table(["observation", "overall", "instances", "over"], trows))
    L.append("")
    L.append("*Overall* is *contradicted* if any instance is contradicted beyond the spread, *holds* if every "
             "instance holds beyond the spread, else *within the spread*. The differences of (1) are per-run "
             "differences of the two pairs of the same runs (paired); all others combine the standard errors of "
             "independent ensembles.")
    for ch in checks:
        if ch.key == "h2_dip" and ch.comparisons:
            mins: dict = {}
            for c in ch.comparisons:
                mins[c.meta["h2_min"]] = mins.get(c.meta["h2_min"], 0) + 1
            limits = sum(1 for c in ch.comparisons if c.verdict != HOLDS and c.meta.get("limit") == "rises")
            L.append("")
            L.append("Observation (3) in detail: the lowest mean G.I. of a curve over H_2 lies at " +
                     ", ".join(f"H_2 = {h:g} in {k} of {ch.n} curves" for h, k in sorted(mins.items())) +
                     f"; where the dip does not hold beyond the spread, the missing part is the rise towards the "
                     f"largest H_2 in {limits} curve(s) and the initial fall in "
                     f"{sum(1 for c in ch.comparisons if c.verdict != HOLDS) - limits}.")
        if ch.key == "minimum_at" and ch.comparisons:
            L.append("")
            L.append("Figs. 9–10 minimum in detail: " + "; ".join(
                f"{c.where}: other − (0.2, 1) = {c.diff:+.2f} ± {c.se:.2f} → {c.verdict}" for c in ch.comparisons))

    L += ["", "### The apparent exceptions", ""]
    L.append("Every instance whose mean goes against the statement. *Within the spread* means it is what the "
             "paper's \"exceptions of a numerical nature\" look like: not distinguishable from the trend at this "
             "ensemble size. *Contradicted* means a real exception, beyond the spread.")
    L.append("")
    erows = []
    for ch in checks:
        if ch.key == "minimum_at":
            continue
        for c in ch.exceptions():
            erows.append((labels.get(ch.key, ch.key) + (f" ({c.kind})" if ch.key == "falls_with_h1" else ""),
                          c.where, f"{c.diff:+.3f} ± {c.se:.3f}", f"{c.z:+.1f}" if math.isfinite(c.z) else "—",
                          c.verdict))
    if erows:
        n_within = sum(1 for r in erows if r[-1] == WITHIN)
        L.append(f"{len(erows)} apparent exceptions: {n_within} within the spread, "
                 f"{sum(1 for r in erows if r[-1] == CONTRADICTED)} contradicted (beyond the spread).")
        chance = []
        for ch in checks:
            if ch.key == "minimum_at":
                continue
            for kind in ch.kinds():
                c = ch.counts(kind)
                tot = sum(c.values())
                if c[CONTRADICTED] and tot:
                    chance.append(f"{labels.get(ch.key, ch.key)}{' (' + kind + ')' if len(ch.kinds()) > 1 else ''}: "
                                  f"{c[CONTRADICTED]} of {tot} contradicted, chance alone "
                                  f"~{CHANCE_BEYOND * tot:.1f}")
        if chance:
            L.append(f"Even with a true difference of zero, about {100 * CHANCE_BEYOND:.1f} % of instances fall "
                     f"below −{K_SPREAD:g} s.e. by chance (normal approximation; a little more with standard errors "
                     f"estimated from a few runs, fewer when the trend is real): " + "; ".join(chance) + ".")
        L.append("")
        L.append(_table(["observation", "where", "difference ± s.e.", "z", "verdict"], erows))
    else:
        L.append("None: every instance goes the paper's way.")

    # --- 3. time histories ------------------------------------------------------------------------
    L += ["", "## 3. Figs. 7–10: relative motion of the teeth", ""]
    L.append(f"s = r_S·Δθ of run 0 over the analysis window, with the flanks at ±b "
             f"(b = {', '.join(f'{study.b[m] * 1e6:.0f} µm' for m in meshes)}); titles: ensemble G.I. "
             f"and that of the run shown.")
    for key, lub, h1, h2, title in FIGURE_CASES:
        if key in figures:
            L += ["", f"![{title}]({figures[key]})"]

    # --- 4. PSD -------------------------------------------------------------------------------------
    L += ["", "## 4. Figs. 11–12: power spectra of the relative motion", ""]
    L.append(f"Welch PSD of s over the {o.get('t_end') - o.get('transient'):g} s window (1 Hz resolution), mean "
             f"over the {n} runs; dotted lines at 25 Hz (firing) and 50 Hz. Share of the power within ±2 Hz:")
    L.append("")
    prow = []
    for key, lub, h1, h2, title in PSD_CASES:
        c = study.case(lub, h1, h2)
        if c is None or not c.ok:
            continue
        for m in meshes:
            prow.append((key.replace("fig", "Fig. "), LUB_LABEL.get(lub, lub), m,
                         _pm(c.outputs.get(f"psd_share_{m}_25hz", math.nan),
                             c.outputs.get(f"psd_share_{m}_25hz_sem", math.nan), 3),
                         _pm(c.outputs.get(f"psd_share_{m}_50hz", math.nan),
                             c.outputs.get(f"psd_share_{m}_50hz_sem", math.nan), 3)))
    if prow:
        L.append(_table(["figure", "lubrication", "pair", "share at 25 Hz", "share at 50 Hz"], prow))
    cs, cc = study.case("starved", 0.0, 0.0), study.case("full_cold", 0.0, 0.0)
    if cs is not None and cc is not None and cs.ok and cc.ok:
        L.append("")
        parts = []
        for m in meshes:
            a = (cc.outputs.get(f"psd_share_{m}_50hz", math.nan), cc.outputs.get(f"psd_share_{m}_50hz_sem", math.nan))
            b_ = (cs.outputs.get(f"psd_share_{m}_50hz", math.nan), cs.outputs.get(f"psd_share_{m}_50hz_sem", math.nan))
            d, se = a[0] - b_[0], combined_se(a[1], b_[1])
            parts.append(f"{m}: {d:+.3f} ± {se:.3f} → {classify(d, se)}")
        L.append("The paper's Fig. 12 claim — a stronger 50 Hz component under full-and-cold lubrication than "
                 "starved — as the difference of the 50 Hz shares (full and cold − starved): " + "; ".join(parts) + ".")
    for key, *_ in PSD_CASES:
        if key in figures:
            L += ["", f"![{key}]({figures[key]})"]

    # --- 5. engine ------------------------------------------------------------------------------------
    ename, cycle = engine_cycle_of(study.sim)
    L += ["", "## 5. The engine excitation", ""]
    if cycle is None:
        L.append("The model's excitation is not an engine cycle; no harmonic content to show.")
    else:
        spec = cycle.orders(16)
        rpm = cycle.speed_rpm
        L.append(f"Synthetic four-cylinder diesel cycle at {rpm:g} rev/min (slider crank, gas + reciprocating "
                 f"inertia, firing 1-3-4-2), indicated mean torque {cycle.indicated_mean_torque():.1f} N·m, "
                 f"IMEP {cycle.imep_Pa() / 1e5:.2f} bar; the model uses orders up to 16 with the mean replaced by "
                 f"the balance of the losses. Order amplitudes (orders with < 0.1 % of the largest omitted):")
        L.append("")
        amax = float(np.max(spec.amplitude))
        orows = [(f"{k:g}", f"{k * rpm / 60:g}", f"{a:.2f}") for k, a in zip(spec.order, spec.amplitude)
                 if a >= 1e-3 * amax]
        L.append(_table(["order", "frequency at idle [Hz]", "amplitude [N·m]"], orows))
        if "engine" in figures:
            L += ["", f"![engine harmonics]({figures['engine']})"]

    # --- 6. impacts --------------------------------------------------------------------------------------
    L += ["", "## 6. Beyond the paper: impacts per flank", ""]
    fs_imp = float(study.sim.system.info.get("experiment", {}).get("sample_rate", 1e4)) * int(
        o.get("impact_oversample", 1))
    L.append("Impacts are contact entries on each flank (s crossing −b: drive flanks, +b: coast flanks), found in "
             f"s and ṡ of every run sampled at {fs_imp / 1e3:g} kHz (a tooth contact lasts ~60 µs: at the paper's "
             "10 kHz the rattle power comes out 3–6× too low, see `gearrattle.runs.cases`); the approach speed is "
             "interpolated at the crossing. "
             "The impact energy is ½·m_eq·v² with m_eq = J_wheel/r_S² (" +
             ", ".join(f"{m}: {v:.3g} kg" for m, v in study.m_eq.items() if v) +
             "), the kinetic energy of the idling wheel's relative motion; the rattle power is the impact energy "
             "per second. Micro-rebounds during a contact phase count as impacts (with small speeds), which is why "
             "the rate is far above the 25 Hz firing rate; the power weights them by v².")
    L.append("")
    irows = []
    for key, lub, h1, h2, title in FIGURE_CASES + (("fig12", "full_cold", 0.0, 0.0, ""),):
        c = study.case(lub, h1, h2)
        if c is None or not c.ok:
            continue
        for m in meshes:
            oo = c.outputs
            irows.append((f"{LUB_LABEL.get(lub, lub)}, ({h1:g}, {h2:g})", m,
                          _pm(oo.get(f"impact_rate_{m}_drive", math.nan), oo.get(f"impact_rate_{m}_drive_sem", math.nan), 0),
                          _pm(oo.get(f"impact_rate_{m}_coast", math.nan), oo.get(f"impact_rate_{m}_coast_sem", math.nan), 0),
                          _pm(1e3 * oo.get(f"rattle_power_{m}_drive", math.nan),
                              1e3 * oo.get(f"rattle_power_{m}_drive_sem", math.nan), 1),
                          _pm(1e3 * oo.get(f"rattle_power_{m}_coast", math.nan),
                              1e3 * oo.get(f"rattle_power_{m}_coast_sem", math.nan), 1),
                          f"{1e6 * oo.get(f'impact_energy_{m}_drive', math.nan):.0f} / "
                          f"{1e6 * oo.get(f'impact_energy_{m}_coast', math.nan):.0f}"))
    if irows:
        L.append(_table(["case (H_1, H_2)", "pair", "drive impacts /s", "coast impacts /s", "drive power [mW]",
                         "coast power [mW]", "mean impact energy drive / coast [µJ]"], irows))
    # the paper's text on Figs. 7-10: oil reduces the number of impacts and their intensity
    claims = []
    for h1, h2 in ((0.0, 0.0), (0.2, 1.0)):
        a, b_ = study.case("starved", h1, h2), study.case("full", h1, h2)
        if a is None or b_ is None or not (a.ok and b_.ok):
            continue
        for m in meshes:
            for q, name, sc, unit in (("impact_rate", "impacts/s", 1.0, ""), ("rattle_power", "rattle power", 1e3, " mW")):
                x = (a.outputs.get(f"{q}_{m}", math.nan), a.outputs.get(f"{q}_{m}_sem", math.nan))
                y = (b_.outputs.get(f"{q}_{m}", math.nan), b_.outputs.get(f"{q}_{m}_sem", math.nan))
                d, se = x[0] - y[0], combined_se(x[1], y[1])
                claims.append((f"({h1:g}, {h2:g})", m, name, f"{sc * d:+.3g} ± {sc * se:.2g}{unit}", classify(d, se)))
    if claims:
        L += ["", "The paper's reading of Figs. 7–10, \"the presence of the oil, besides reducing the total number of "
              "impacts, reduces also their intensity\", as starved − full:", ""]
        L.append(_table(["case", "pair", "measure", "starved − full", "oil reduces it"], claims))
    corr = []
    for lub in ("starved", "full"):
        cs_ = [c for c in study.cases if c.ok and c.lub == lub]
        for m in meshes:
            g = [c.outputs.get(f"gi_{m}", math.nan) for c in cs_]
            pw = [c.outputs.get(f"rattle_power_{m}", math.nan) for c in cs_]
            rt = [c.outputs.get(f"impact_rate_{m}", math.nan) for c in cs_]
            corr.append((lub, m, len(cs_), f"{spearman(g, pw):+.2f}", f"{spearman(g, rt):+.2f}"))
    if corr:
        L += ["", "How well the G.I. ranks the cases like the impact measures do (Spearman rank correlation over "
              "the grid; +1: same order):", ""]
        L.append(_table(["lubrication", "pair", "cases", "G.I. vs rattle power", "G.I. vs impact rate"], corr))
    for key, alt in (("impact_hist", "impact-speed histograms"), ("heat_power", "rattle power"),
                     ("heat_rate", "impact rate")):
        if key in figures:
            L += ["", f"![{alt}]({figures[key]})"]

    # --- 7. parameters --------------------------------------------------------------------------------------
    L += ["", "## 7. What the paper leaves open, and the values used", ""]
    L.append(f"Read from `{study.model_path}` and the assembled system (docs/model_notes.md, \"What the paper "
             f"leaves open, and what we chose\").")
    L.append("")
    L.append(_table(["quantity", "the paper", "used here"], open_parameters(study)))

    # --- 8. run statistics -------------------------------------------------------------------------------------
    L += ["", "## 8. Run statistics", ""]
    srows = []
    for c in study.cases:
        if c.ok:
            oo = c.outputs
            srows.append((c.lub, f"{c.h1:g}", f"{c.h2:g}", f"{oo.get('solver_steps', math.nan):.0f}",
                          f"{oo.get('solver_events', math.nan):.0f}", f"{oo.get('solve_time', math.nan):.2f}",
                          f"{c.wall_time:.2f}"))
    if srows:
        tot_solve = sum(c.outputs.get("solve_time", 0.0) for c in study.cases if c.ok)
        L.append(f"{len(srows)} cases, {sum(int(c.outputs.get('n_runs', 0)) for c in study.cases if c.ok)} runs, "
                 f"{tot_solve:.1f} s in the solver.")
        L.append("")
        L.append("<details><summary>per case</summary>")
        L.append("")
        L.append(_table(["lubrication", "H_1", "H_2", "steps per run", "events per run", "solver s (all runs)",
                         "case wall s"], srows))
        L.append("")
        L.append("</details>")
    path = out / "report.md"
    tmp = out / ".report.md.tmp"
    tmp.write_text("\n".join(L) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path
