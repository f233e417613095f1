"""The data of the paper's study: its cases (loaded from the sweep store), what the paper reports,
and the paper's statements checked on the cases.

:mod:`gearrattle.study.reproduce` runs the cases; :mod:`gearrattle.study.figures` draws them and
:mod:`gearrattle.study.report` writes the Markdown.  The statistics are in
:mod:`gearrattle.analysis.statistics`, on plain numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..analysis.statistics import (TrendCheck, check_falls_with_h1, check_h2_dip, check_minimum_at,
                                   check_oil_lowers, check_pair_order)

__all__ = ["PAPER_GI", "LUB_LABEL", "FIGURE_CASES", "PSD_CASES", "CaseData", "Study", "gi_table", "run_checks",
           "engine_cycle_of", "cases_from_sweep"]

#: the paper's reported G.I. (pair 1, pair 2) and where: (figure, lubrication, H_1, H_2)
PAPER_GI = (
    ("Fig. 7", "starved", 0.0, 0.0, 10.1, 17.7),
    ("Fig. 8", "full", 0.0, 0.0, 8.0, 14.4),
    ("Fig. 9", "starved", 0.2, 1.0, 6.2, 11.5),
    ("Fig. 10", "full", 0.2, 1.0, 3.9, 5.9),
    ("Fig. 12", "full_cold", 0.0, 0.0, 5.51, 6.20),
)

LUB_LABEL = {"starved": "starved", "full": "full", "full_cold": "full and cold (μ = 0.5 Pa·s)"}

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

    def pm(self, name: str) -> tuple[float, float]:
        """(mean, standard error) of the output ``name`` (NaN where missing)."""
        return (float(self.outputs.get(name, math.nan)), float(self.outputs.get(f"{name}_sem", math.nan)))


@dataclass
class Study:
    """What the figures and the report need."""

    cases: list[CaseData]
    meshes: list[str]
    b: dict                      # half backlash per mesh, m
    m_eq: dict                   # impact equivalent mass per mesh, kg (None: no energies)
    options: dict                # ensemble, t_end, transient, perturbation, seed, formulation, method, rtol
    model_path: Any
    sim: Any                     # the model's AssembledModel (no preset): parameters, start state, engine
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


def cases_from_sweep(result, spec, planned: Sequence[tuple]) -> list[CaseData]:
    """The planned cases ``(lubrication, H_1, H_2, sweep parameters)`` with what the sweep store
    (``result`` of :func:`gearrattle.runs.sweep.run_sweep`) holds for them: status, outputs, error,
    wall time and, for finished cases with stored histories, the arrays.  A case the store lacks is
    "missing"; a history that cannot be read leaves the case's arrays empty."""
    rows = {r["case_id"]: r for r in result.rows()}
    data = []
    for lub, h1, h2, params in planned:
        cid = spec.case_id(params)
        r = rows.get(cid)
        c = CaseData(lub, h1, h2, case_id=cid)
        if r is not None:
            c.status = r["status"]
            c.outputs = dict(r["outputs"] or {})
            c.error = r["error"]
            c.wall_time = float(r["wall_time"]) if r["wall_time"] is not None else math.nan
            if r["status"] == "ok" and r["history"]:
                try:
                    c.arrays = result.history(cid)
                except (KeyError, OSError, ValueError):
                    c.arrays = {}
        data.append(c)
    return data


def gi_table(cases: Sequence[CaseData], meshes: Sequence[str], lubs: Sequence[str] | None = None):
    """``(gi, gi_runs)`` of the ok cases in the grid layout of :mod:`gearrattle.analysis.statistics`,
    optionally only some lubrications."""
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


def engine_cycle_of(sim):
    """(component name, EngineCycle) of the first engine-cycle torque source of the model, or (None, None)."""
    for name, comp in sim.model.components.items():
        cyc = getattr(comp, "cycle", None)
        if cyc is not None and hasattr(cyc, "orders"):
            return name, cyc
    return None, None
