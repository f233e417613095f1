"""study/figures.py: the study's figure set follows its data, and its progress goes to stderr.

A constructed study (no solver): which figures are written depends on what the cases hold
(histories, spectra, rattle power, an engine cycle), the panels show the case's numbers, and
Progress prints its plain start and end lines when stderr is not a terminal."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from gearrattle.study.figures import figure_jobs, make_figures
from gearrattle.study.study_data import CaseData, Study

MESHES = ["mesh1", "mesh2"]


def _case(lub, h1, h2, **arrays):
    out = {}
    for i, m in enumerate(MESHES):
        out[f"gi_{m}"], out[f"gi_{m}_sem"] = 10.0 + i - 5 * h1, 0.5
        out[f"impact_rate_{m}"], out[f"impact_rate_{m}_sem"] = 300.0, 10.0
        out[f"impact_rate_{m}_drive"], out[f"impact_rate_{m}_coast"] = 120.0, 180.0
    return CaseData(lub, h1, h2, status="ok", outputs=out, arrays=dict(arrays))


def _study(cases, engine=None):
    comps = {"engine": SimpleNamespace(cycle=engine)} if engine is not None else {}
    return Study(cases=cases, meshes=MESHES, b={"mesh1": 40e-6, "mesh2": 30e-6}, m_eq={}, options={"ensemble": 4},
                 model_path="m.toml", sim=SimpleNamespace(model=SimpleNamespace(components=comps)),
                 h1s=[0.0, 0.2], h2s=[0.0, 1.0])


def _grid(**first_arrays):
    cases = [_case(lub, h1, h2) for lub in ("starved", "full") for h1 in (0.0, 0.2) for h2 in (0.0, 1.0)]
    cases[0].arrays.update(first_arrays)  # starved, (0, 0): Fig. 7
    return cases


def test_the_figure_set_follows_the_data_and_progress_is_reported(tmp_path, capsys):
    t = np.arange(100) / 1e4
    s = 30e-6 * np.sin(2 * np.pi * 25 * t)
    cases = _grid(**{"t": t, "mesh1.s": s, "mesh2.s": s, "gi_runs.mesh1": np.array([9.5, 10.5]),
                     "impact_v.mesh1.drive": np.array([0.1, 0.2])})
    f = np.arange(0.0, 500.0)
    cold = _case("full_cold", 0.0, 0.0, **{"psd.f": f, "psd.mesh1": 1e-12 / (1 + f), "psd.mesh2": 1e-12 / (1 + f)})
    written = make_figures(_study(cases + [cold]), tmp_path, progress=True)
    assert set(written) == {"fig06", "fig06_heat", "fig07", "fig12", "impact_hist", "heat_rate"}
    for name in written.values():
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(written.values())
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0] == "gearrattle: figures: 0/6 figures"
    assert lines[-1].startswith("gearrattle: figures: 6/6 figures")


def test_no_progress_lines_when_disabled_and_optional_figures_appear_with_their_data(tmp_path, capsys):
    from gearrattle.components.source_engine_cycle import EngineCycle

    cases = _grid()
    for c in cases:
        c.outputs["rattle_power_mesh1"] = 1e-3
    written = make_figures(_study(cases, engine=EngineCycle()), tmp_path)
    assert capsys.readouterr().err == ""
    assert {"engine", "heat_power"} <= set(written) and "fig07" not in written  # no histories: no Fig. 7
    assert written["engine"] == "engine_harmonics.png"


def test_time_history_panels_carry_the_case_numbers(tmp_path):
    t = np.arange(50) / 1e4
    cases = _grid(**{"t": t, "mesh1.s": 0 * t, "mesh2.s": 0 * t, "gi_runs.mesh1": np.array([9.25, 10.75])})
    jobs = {key: draw for key, _, draw in figure_jobs(_study(cases))}
    fig = jobs["fig07"](tmp_path / "f7.png")
    assert [ax.get_title() for ax in fig.axes] == ["(a) mesh1: G.I. = 10.00 ± 0.50, this run 9.25",
                                                   "(b) mesh2: G.I. = 11.00 ± 0.50"]
    flanks = sorted(float(ln.get_ydata()[0]) for ln in fig.axes[1].get_lines() if len(ln.get_xdata()) == 2)
    assert flanks == pytest.approx([-30.0, 30.0])                                # mesh2's b in µm
