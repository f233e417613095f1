"""The figure set of the paper's study: which figure shows which case, under what file name.

The drawing is :mod:`gearrattle.analysis.plots`; this module only turns the study's cases
(:mod:`gearrattle.study.study_data`) into the plain arrays and tables those functions take.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from ..analysis import plots
from ..runs.progress import Progress
from .study_data import FIGURE_CASES, PSD_CASES, CaseData, Study, engine_cycle_of, gi_table

__all__ = ["make_figures", "figure_jobs"]

GRID_LUBS = ("starved", "full")


def _grid_table(cases: Sequence[CaseData], meshes: Sequence[str], quantity: str, scale: float = 1.0) -> dict:
    """``{(lub, H_1, H_2): {mesh: (value, sem)}}`` of ``<quantity>_<mesh>`` over the finished grid cases."""
    return {c.key: {m: tuple(v * scale for v in c.pm(f"{quantity}_{m}")) for m in meshes}
            for c in cases if c.ok and c.lub in GRID_LUBS}


def _gi_title(case: CaseData, m: str, with_run0: bool) -> str:
    g, se = case.gi(m)
    run0 = case.arrays.get(f"gi_runs.{m}") if with_run0 else None
    extra = f", this run {float(run0[0]):.2f}" if run0 is not None and len(run0) else ""
    return f"{m}: G.I. = {g:.2f} ± {se:.2f}{extra}"


def _time_histories(case: CaseData, study: Study, path, title: str):
    m_all = study.meshes
    return plots.plot_mesh_histories(case.arrays.get("t"), {m: case.arrays.get(f"{m}.s") for m in m_all}, study.b,
                                     path, panel_titles={m: _gi_title(case, m, True) for m in m_all}, title=title)


def _psds(case: CaseData, study: Study, path, title: str):
    m_all = study.meshes
    return plots.plot_mesh_psds(case.arrays.get("psd.f"), {m: case.arrays.get(f"psd.{m}") for m in m_all}, path,
                                panel_titles={m: _gi_title(case, m, False) for m in m_all}, title=title)


def _flanks(case: CaseData, meshes: Sequence[str]) -> dict:
    return {m: {f: (case.arrays.get(f"impact_v.{m}.{f}"), case.outputs.get(f"impact_rate_{m}_{f}", math.nan))
                for f in ("drive", "coast")} for m in meshes}


def figure_jobs(study: Study) -> list[tuple[str, str, object]]:
    """``(key, file name, draw(path))`` of every figure the study's data allow, in report order."""
    meshes, cases = study.meshes, study.cases
    n = int(study.options.get("ensemble", 1))
    jobs = [
        ("fig06", "fig06_gi_vs_H1.png",
         lambda p: plots.plot_gi_vs_h1(gi_table(cases, meshes, lubs=GRID_LUBS)[0], meshes, p, n_runs=n)),
        ("fig06_heat", "fig06_gi_heatmaps.png",
         lambda p: plots.plot_heatmaps(_grid_table(cases, meshes, "gi"), meshes, p, label="G.I. [-]")),
    ]
    for key, lub, h1, h2, title in FIGURE_CASES:
        c = study.case(lub, h1, h2)
        if c is not None and c.ok and "t" in c.arrays:
            jobs.append((key, f"{key}_time_history_{lub}_H1_{h1:g}_H2_{h2:g}.png",
                         lambda p, c=c, title=title: _time_histories(c, study, p, title)))
    for key, lub, h1, h2, title in PSD_CASES:
        c = study.case(lub, h1, h2)
        if c is not None and c.ok and "psd.f" in c.arrays:
            jobs.append((key, f"{key}_psd_{lub}_H1_{h1:g}_H2_{h2:g}.png",
                         lambda p, c=c, title=title: _psds(c, study, p, title)))
    _, cycle = engine_cycle_of(study.sim)
    if cycle is not None:
        jobs.append(("engine", "engine_harmonics.png", lambda p: plots.plot_harmonics(cycle, p, n_orders=16)))
    hist = [(f"{lub}, ({h1:g}, {h2:g})", study.case(lub, h1, h2)) for _, lub, h1, h2, _ in FIGURE_CASES]
    hist = [(label, _flanks(c, meshes)) for label, c in hist if c is not None and c.ok]
    if hist:
        jobs.append(("impact_hist", "impact_speed_histograms.png",
                     lambda p: plots.plot_impact_speed_histograms(
                         hist, meshes, p, title="Impact-speed distributions per pair and flank "
                                                "(all ensemble runs pooled)")))
    if any(f"rattle_power_{m}" in c.outputs for c in cases for m in meshes):
        jobs.append(("heat_power", "rattle_power_heatmaps.png",
                     lambda p: plots.plot_heatmaps(_grid_table(cases, meshes, "rattle_power", 1e3), meshes, p,
                                                   label="rattle power [mW]")))
    jobs.append(("heat_rate", "impact_rate_heatmaps.png",
                 lambda p: plots.plot_heatmaps(_grid_table(cases, meshes, "impact_rate"), meshes, p,
                                               label="impact rate [1/s]")))
    return jobs


def make_figures(study: Study, out_dir, progress: bool = False) -> dict[str, str]:
    """Write every figure into ``out_dir`` (progress on stderr if ``progress``); returns
    {key: file name} of those written."""
    out = Path(out_dir)
    jobs = figure_jobs(study)
    written = {}
    with Progress(len(jobs), "figures", unit="figure", enabled=progress) as bar:
        for key, fname, draw in jobs:
            draw(out / fname)
            written[key] = fname
            bar.update()
    return written
