"""analysis/plots.py: what the figures show, not only that a file appears.

Each figure is built from small arrays with known values and inspected through the returned
matplotlib Figure: the panels match the meshes given, s is drawn in µm with the flanks at ±b,
every labelled axis names its unit, no legend covers a panel, the PNG has the size of the
figure at the shared DPI, and no pyplot state is created."""
from __future__ import annotations

import math
import re
import struct
import subprocess
import sys

import numpy as np
import pytest

from gearrattle.analysis import plots
from gearrattle.analysis.rattle import impacts, psd

FS = 10_000.0
B = {"mesh1": 40e-6, "mesh2": 25e-6, "mesh3": 60e-6}
UNIT = re.compile(r"\[[^\]]+\]")


def _history(n=2000, amp=50e-6, f0=25.0):
    t = np.arange(n) / FS
    return t, amp * np.sin(2 * math.pi * f0 * t)


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _grid(meshes=("mesh1", "mesh2"), lubs=("starved", "full"), h1s=(0.0, 0.2), h2s=(0.0, 1.0, 10.0)):
    """{(lub, h1, h2): {mesh: (value, sem)}} with value = 1 + 10 h1 + h2 + mesh index."""
    return {(lub, h1, h2): {m: (1.0 + 10 * h1 + h2 + i, 0.1) for i, m in enumerate(meshes)}
            for lub in lubs for h1 in h1s for h2 in h2s}


class _Cycle:
    """The part of an EngineCycle that plot_harmonics samples (two cylinders of cos, one order)."""

    speed_rpm = 750.0

    @staticmethod
    def cycle_grid(n):
        return 4 * math.pi * np.arange(n) / n

    def cylinder_torques(self, th):
        return np.stack([100 * np.cos(2 * th), 50 * np.cos(2 * th + 1.0)])

    def torque(self, th):
        return self.cylinder_torques(th).sum(axis=0)

    def orders(self, n):
        from types import SimpleNamespace
        return SimpleNamespace(order=np.array([1.0, 2.0]), amplitude=np.array([0.0, 130.0]))

    def indicated_mean_torque(self):
        return 0.0


def every_figure(tmp_path):
    """(name, Figure) of every plot function, on small known data."""
    t, s = _history()
    sd = np.gradient(s, t)
    f, P = psd(s, FS)
    st = impacts(s, sd, B["mesh1"], fs=FS)
    flanks = {m: {"drive": (np.array([0.01, 0.02]), 2.0), "coast": (np.array([0.03]), 1.0)} for m in ("mesh1", "mesh2")}
    figs = [
        ("time_history", plots.plot_time_history(t, s, B["mesh1"], tmp_path / "a.png", "s")),
        ("psd", plots.plot_psd(f, P, tmp_path / "b.png", "PSD")),
        ("impact_histogram", plots.plot_impact_histogram(st, tmp_path / "c.png", "impacts")),
        ("comparison", plots.plot_time_history_comparison([(t, s, "one"), (t, 0.5 * s, "two", "--")], B["mesh1"],
                                                           tmp_path / "d.png", mesh="mesh1")),
        ("mesh_histories", plots.plot_mesh_histories(t, {"mesh1": s, "mesh2": s}, B, tmp_path / "e.png")),
        ("mesh_psds", plots.plot_mesh_psds(f, {"mesh1": P, "mesh2": P}, tmp_path / "f.png")),
        ("speed_histograms", plots.plot_impact_speed_histograms([("A", flanks), ("B", flanks)], ["mesh1", "mesh2"],
                                                               tmp_path / "g.png")),
        ("gi_vs_h1", plots.plot_gi_vs_h1(_grid(), ["mesh1", "mesh2"], tmp_path / "h.png", n_runs=4)),
        ("heatmaps", plots.plot_heatmaps(_grid(), ["mesh1", "mesh2"], tmp_path / "i.png", label="G.I. [-]")),
        ("harmonics", plots.plot_harmonics(_Cycle(), tmp_path / "j.png", n_orders=2)),
    ]
    return figs


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    return every_figure(tmp_path_factory.mktemp("figs"))


def test_mesh_histories_one_panel_per_mesh_with_flanks_at_plus_minus_b(tmp_path):
    t, s = _history()
    meshes = {"mesh1": s, "mesh2": 0.5 * s, "mesh3": 0.25 * s}
    fig = plots.plot_mesh_histories(t, meshes, B, tmp_path / "h.png", panel_titles={"mesh2": "second"}, title="T")
    axes = fig.axes
    assert len(axes) == 3
    for ax, (m, sm) in zip(axes, meshes.items()):
        data = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == t.size]
        flanks = sorted(float(ln.get_ydata()[0]) for ln in ax.get_lines() if len(ln.get_xdata()) == 2)
        assert len(data) == 1
        np.testing.assert_allclose(data[0].get_ydata(), sm * 1e6)               # SI in, µm on the axis
        assert flanks == pytest.approx([-B[m] * 1e6, B[m] * 1e6])                # the flanks of that mesh
        assert "[µm]" in ax.get_ylabel()
    assert axes[1].get_title() == "(b) second" and axes[0].get_title() == "(a) mesh1"
    assert axes[-1].get_xlabel() == "time [s]"


def test_a_mesh_without_samples_keeps_its_panel_and_flanks(tmp_path):
    t, s = _history()
    fig = plots.plot_mesh_histories(t, {"mesh1": s, "mesh2": None}, B, tmp_path / "h.png")
    ax = fig.axes[1]
    assert [len(ln.get_xdata()) for ln in ax.get_lines()] == [2, 2]


def test_every_labelled_axis_names_its_unit(figures):
    for name, fig in figures:
        labels = [(lab, ax) for ax in fig.axes if ax.axison for lab in (ax.get_xlabel(), ax.get_ylabel()) if lab]
        assert labels, name
        for lab, _ in labels:
            assert UNIT.search(lab), f"{name}: axis label {lab!r} has no [unit]"


def test_no_legend_covers_a_panel(figures):
    for name, fig in figures:
        renderer = fig.canvas.get_renderer()
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)
        boxes = [ax.get_window_extent(renderer) for ax in fig.axes if ax.axison]
        for leg in legends:
            lb = leg.get_window_extent(renderer)
            for box in boxes:
                assert not lb.overlaps(box), f"{name}: a legend lies over a panel"


def test_the_png_has_the_figure_size_at_the_shared_dpi(tmp_path):
    t, s = _history()
    fig = plots.plot_mesh_histories(t, {"mesh1": s, "mesh2": s}, B, tmp_path / "h.png")
    w, h = fig.get_size_inches()
    assert _png_size(tmp_path / "h.png") == (round(w * plots.DPI), round(h * plots.DPI)) == (1000, 620)
    fig = plots.plot_mesh_histories(t, {m: s for m in B}, B, tmp_path / "h3.png")
    height = plots.PANEL_HEIGHT * 3 + plots.FRAME_HEIGHT
    assert _png_size(tmp_path / "h3.png") == (round(plots.PANEL_WIDTH * plots.DPI), round(height * plots.DPI))


def test_save_figure_writes_the_format_of_the_suffix_and_leaves_no_temporary(tmp_path):
    t, s = _history()
    plots.plot_time_history(t, s, B["mesh1"], tmp_path / "s.svg")
    assert (tmp_path / "s.svg").read_text().lstrip().startswith("<?xml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.svg"]
    with pytest.raises(OSError):
        plots.plot_time_history(t, s, B["mesh1"], tmp_path / "missing" / "s.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.svg"]


def test_gi_vs_h1_draws_one_series_per_lubrication_and_pair(tmp_path):
    gi = _grid()
    fig = plots.plot_gi_vs_h1(gi, ["mesh1", "mesh2"], tmp_path / "g.png", n_runs=4)
    panels = [ax for ax in fig.axes if ax.axison]
    assert len(panels) == 3                                                     # one per H_2
    for ax, h2 in zip(panels, (0.0, 1.0, 10.0)):
        assert len(ax.containers) == 4                                          # 2 lubrications x 2 pairs
        for cont in ax.containers:
            x, y = cont.lines[0].get_data()
            np.testing.assert_allclose(x, [0.0, 0.2])
            assert y[1] - y[0] == pytest.approx(2.0)                            # 10 * 0.2
        assert ax.get_title().endswith(f"H_2 = {h2:g} N·m")
    # one pair only: two series per panel
    one = plots.plot_gi_vs_h1(_grid(meshes=("mesh1",)), ["mesh1"], tmp_path / "g1.png", n_runs=4)
    assert all(len(ax.containers) == 2 for ax in one.axes if ax.axison)


def test_heatmap_cells_show_the_value_and_a_missing_case_stays_empty(tmp_path):
    gi = _grid()
    del gi[("full", 0.2, 10.0)]                                                 # one failed case
    fig = plots.plot_heatmaps(gi, ["mesh1", "mesh2"], tmp_path / "h.png", label="G.I. [-]")
    maps = [ax for ax in fig.axes if ax.images]
    assert [ax.get_title() for ax in maps] == ["mesh1, starved", "mesh1, full", "mesh2, starved", "mesh2, full"]
    full = maps[1].images[0].get_array()
    assert np.ma.is_masked(full[2, 1]) or math.isnan(full[2, 1])               # not starved's value
    assert float(maps[0].images[0].get_array()[2, 1]) == pytest.approx(1 + 2 + 10)
    texts = [tx.get_text() for tx in maps[1].texts]
    assert len(texts) == 5 and "3\n±0.1" in texts                              # (0.2, 0): 1 + 2 + 0


def test_heatmaps_without_a_finished_case_say_so(tmp_path, recwarn):
    fig = plots.plot_heatmaps({}, ["mesh1"], tmp_path / "h.png", label="G.I. [-]")
    assert [tx.get_text() for ax in fig.axes for tx in ax.texts] == ["no finished case"] * 2
    assert not [w for w in recwarn if "singular" in str(w.message)]


def test_impact_speed_histograms_one_panel_per_mesh_and_case(tmp_path):
    flanks = {m: {"drive": (np.array([0.01, 0.02, 0.02]), 3.0), "coast": (np.array([0.03]), 1.0)}
              for m in ("mesh1", "mesh2", "mesh3")}
    fig = plots.plot_impact_speed_histograms([("A", flanks), ("B", flanks)], ["mesh1", "mesh2", "mesh3"],
                                             tmp_path / "i.png")
    panels = [ax for ax in fig.axes if ax.axison]
    assert len(panels) == 6
    heights = [b.get_height() for b in panels[0].patches]                     # drive bins, then coast bins
    n = len(heights) // 2
    assert (sum(heights[:n]), sum(heights[n:])) == (3, 1)
    assert "drive 3/s, coast 1/s" in panels[0].get_title()


def test_harmonics_shows_each_cylinder_the_total_and_the_orders(tmp_path):
    fig = plots.plot_harmonics(_Cycle(), tmp_path / "e.png", n_orders=2)
    ax1, ax2 = fig.axes
    labels = [ln.get_label() for ln in ax1.get_lines()]
    assert labels == ["cyl 1", "cyl 2", "total", "mean"]
    total = ax1.get_lines()[2].get_ydata()
    assert float(np.max(total)) == pytest.approx(abs(100 + 50 * np.exp(1j)), rel=1e-3)
    assert [b.get_height() for b in ax2.patches] == [0.0, 130.0]
    assert _png_size(tmp_path / "e.png") == (900, 700)


def test_plots_leave_no_pyplot_state_and_import_matplotlib_only_when_drawing():
    code = ("import sys, numpy as np\n"
            "import gearrattle.analysis.plots as p\n"
            "assert 'matplotlib' not in sys.modules\n"
            "t = np.arange(100) / 1e4\n"
            "p.plot_time_history(t, 1e-5 * np.sin(t), 2e-5, sys.argv[1])\n"
            "assert 'matplotlib' in sys.modules and 'matplotlib.pyplot' not in sys.modules\n")
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([sys.executable, "-c", code, f"{d}/x.png"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
