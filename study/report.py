"""The Markdown report of the paper's study (``report.md`` of ``gearrattle reproduce``).

Every statement of the report is computed from the data: the verdicts ("holds beyond the spread",
"within the spread", "contradicted") are those of :mod:`gearrattle.analysis.statistics`, the cases
and what the paper reports are :mod:`gearrattle.study.study_data`, the figures it shows are written
by :func:`gearrattle.study.figures.make_figures` (drawn by :mod:`gearrattle.analysis.plots`).
The entry points :func:`run_checks`, :func:`make_figures` and :func:`write_markdown` are importable
from here.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from ..analysis.statistics import (CHANCE_BEYOND, CONTRADICTED, HOLDS, K_SPREAD, UNDETERMINED, WITHIN,
                                   TrendCheck, classify, difference, ratio, spearman)
from .figures import make_figures
from .study_data import (FIGURE_CASES, LUB_LABEL, PAPER_GI, PSD_CASES, CaseData, Study, engine_cycle_of,
                         run_checks)

__all__ = ["CaseData", "Study", "make_figures", "open_parameters", "run_checks", "write_markdown"]


def _pm(mean: float, sem: float, digits: int = 2) -> str:
    if not math.isfinite(mean):
        return "—"
    if not math.isfinite(sem):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {sem:.{digits}f}"


def _si(text: Any) -> str:
    return "—" if text is None else str(text)


def open_parameters(study: Study) -> list[tuple[str, str, str]]:
    """(what the paper leaves open, what it says, the value used here) -- read from the model file
    and the assembled system (its parameter vector and start state)."""
    import tomllib

    from ..components.files import MODEL_FILE_LIMIT, read_bounded

    sim = study.sim
    system = sim.system
    try:  # the file was read once to assemble; read it again bounded, for the values as written
        raw = tomllib.loads(read_bounded(study.model_path, MODEL_FILE_LIMIT, "model file").decode("utf-8"))
    except (OSError, ValueError):  # the table then shows only the system's values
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


#: the observations' names in the report's tables
CHECK_LABELS = {"pair_order": "(1) 2nd pair above 1st", "falls_with_h1": "(2) G.I. falls with H_1",
                  "h2_dip": "(3) with H_2 first falls, then rises", "oil_lowers": "(4) oil lowers the G.I.",
                  "minimum_at": "(Figs. 9–10) minimum at (0.2, 1)"}
#: what the instances of each observation are
CHECK_UNITS = {"pair_order": "cases (lubrication × H_1 × H_2)", "falls_with_h1": "",
               "h2_dip": "curves over H_2 (lubrication × pair × H_1)", "oil_lowers": "cases (pair × H_1 × H_2)",
               "minimum_at": "lubrication × pair"}


def _section(heading: str, *paragraphs: str) -> list[str]:
    """The lines that open a report section: the heading, then each paragraph and a blank line."""
    L = ["", heading, ""]
    for paragraph in paragraphs:
        L += [paragraph, ""]
    return L


def _check_label(ch: TrendCheck, kind: str = "") -> str:
    """A check's name in the report, with the kind of instance where its instances have kinds."""
    return CHECK_LABELS.get(ch.key, ch.key) + (f" ({kind})" if kind else "")


def _intro(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """The heading, how it was made, the timing, the method and failed cases."""
    L: list[str] = []
    o = study.options
    n = int(o.get("ensemble", 1))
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
    return L


def _paper_values(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """1. The reproduced G.I. beside the paper's, and the ratios to Fig. 7."""
    meshes = study.meshes
    L = _section("## 1. Gear index: reproduced beside the paper")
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
            r1, s1 = ratio(g1, ref[0].gi(meshes[0]))
            r2, s2 = ratio(g2, ref[0].gi(meshes[1]))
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
    return L


def _fig6(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """2. Fig. 6 and the G.I. of every case."""
    meshes = study.meshes
    L = _section("## 2. Fig. 6: G.I. versus the clutch hysteresis")
    if "fig06" in figures:
        L.append(f"![Fig. 6]({figures['fig06']})")
        L.append("")
    if "fig06_heat" in figures:
        L.append(f"![G.I. heat maps]({figures['fig06_heat']})")
        L.append("")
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
    return L


def _observations(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """2. The paper's observations, checked (one row per observation)."""
    L = _section("### The paper's observations, checked",
                 "The paper: *\"Apart from a few exceptions, probably of a numerical nature\"*, (1) the G.I. of the "
                 "second pair is always greater than the first one; (2) for the same H_2, increasing H_1 reduces the "
                 "G.I.; (3) for the same H_1, increasing H_2 first reduces and then increases the G.I.; (4) oil always "
                 "lowers the G.I. And (Figs. 9–10) (H_1, H_2) = (0.2, 1) gives the minimum G.I.")
    trows = []
    for ch in checks:
        if ch.key == "falls_with_h1":
            for kind, what in (("range", "whole range H_1 min → max, per lubrication × pair × H_2"),
                               ("step", "single steps of H_1")):
                trows.append((CHECK_LABELS[ch.key] + f" — {kind}", _verdict_word(ch.verdict(kind)), ch.tally(kind), what))
        else:
            trows.append((CHECK_LABELS.get(ch.key, ch.key), _verdict_word(ch.verdict()),
                          ch.tally() if ch.n else (ch.note or "nothing to compare"), CHECK_UNITS.get(ch.key, "")))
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
    return L


def _exceptions(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """2. The apparent exceptions, and how many chance alone explains."""
    L = _section("### The apparent exceptions",
                 "Every instance whose mean goes against the statement. *Within the spread* means it is what the "
                 "paper's \"exceptions of a numerical nature\" look like: not distinguishable from the trend at this "
                 "ensemble size. *Contradicted* means a real exception, beyond the spread.")
    erows = []
    for ch in checks:
        if ch.key == "minimum_at":
            continue
        for c in ch.exceptions():
            erows.append((_check_label(ch, c.kind),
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
                    chance.append(f"{_check_label(ch, kind)}: "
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
    return L


def _time_histories(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """3. Figs. 7-10."""
    meshes = study.meshes
    L = _section("## 3. Figs. 7–10: relative motion of the teeth")
    L.append(f"s = r_S·Δθ of run 0 over the analysis window, with the flanks at ±b "
             f"(b = {', '.join(f'{study.b[m] * 1e6:.0f} µm' for m in meshes)}); titles: ensemble G.I. "
             f"and that of the run shown.")
    for key, lub, h1, h2, title in FIGURE_CASES:
        if key in figures:
            L += ["", f"![{title}]({figures[key]})"]
    return L


def _spectra(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """4. Figs. 11-12 and the shares of power at 25 and 50 Hz."""
    o = study.options
    n = int(o.get("ensemble", 1))
    meshes = study.meshes
    L = _section("## 4. Figs. 11–12: power spectra of the relative motion",
                 f"Welch PSD of s over the {o.get('t_end') - o.get('transient'):g} s window (1 Hz resolution), mean "
                 f"over the {n} runs; dotted lines at 25 Hz (firing) and 50 Hz. Share of the power within ±2 Hz:")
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
            d, se = difference(cc.pm(f"psd_share_{m}_50hz"), cs.pm(f"psd_share_{m}_50hz"))
            parts.append(f"{m}: {d:+.3f} ± {se:.3f} → {classify(d, se)}")
        L.append("The paper's Fig. 12 claim — a stronger 50 Hz component under full-and-cold lubrication than "
                 "starved — as the difference of the 50 Hz shares (full and cold − starved): " + "; ".join(parts) + ".")
    for key, *_ in PSD_CASES:
        if key in figures:
            L += ["", f"![{key}]({figures[key]})"]
    return L


def _engine(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """5. The engine excitation's orders."""
    _, cycle = engine_cycle_of(study.sim)
    L = _section("## 5. The engine excitation")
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
    return L


def _impacts(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """6. Impacts per flank, the paper's claims on them, rank correlation with the G.I."""
    o = study.options
    meshes = study.meshes
    L = _section("## 6. Beyond the paper: impacts per flank")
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
                d, se = difference(a.pm(f"{q}_{m}"), b_.pm(f"{q}_{m}"))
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
    return L


def _parameters(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """7. What the paper leaves open."""
    L = _section("## 7. What the paper leaves open, and the values used",
                 f"Read from `{study.model_path}` and the assembled system (docs/model_notes.md, \"What the paper "
                 f"leaves open, and what we chose\").")
    L.append(_table(["quantity", "the paper", "used here"], open_parameters(study)))
    return L


def _run_statistics(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str]) -> list[str]:
    """8. Steps, events and times per case."""
    L = _section("## 8. Run statistics")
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
    return L


SECTIONS = (_intro, _paper_values, _fig6, _observations, _exceptions, _time_histories, _spectra, _engine, _impacts,
            _parameters, _run_statistics)


def write_markdown(study: Study, checks: Sequence[TrendCheck], figures: Mapping[str, str], out_dir) -> Any:
    """Write ``report.md`` (the sections of SECTIONS in order) into ``out_dir`` and return its path."""
    from pathlib import Path

    out = Path(out_dir)
    L: list[str] = []
    for section in SECTIONS:
        L += section(study, checks, figures)
    path = out / "report.md"
    tmp = out / ".report.md.tmp"
    tmp.write_text("\n".join(L) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path
