"""Plots of one run from Python (issue 15): ``Result.plot`` on what Simulation.solve returns and on a
saved run loaded back, the same figure as ``plot_result``."""
from __future__ import annotations

import numpy as np
import pytest

import gearrattle
from gearrattle import Simulation


@pytest.fixture(scope="module")
def run():
    return Simulation("paper_idle").solve(t_end=0.05)


def test_a_run_plots_itself_with_a_panel_per_signal_and_its_units(run, tmp_path):
    out = tmp_path / "run.png"
    fig = run.plot(["mesh1.s", "flywheel.w"], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert len(labels) == 2 and "µm" in labels[0] and "rad/s" in labels[1]
    line = fig.axes[0].lines[0]
    np.testing.assert_allclose(line.get_ydata(), run["mesh1.s"] * 1e6)      # the data, in display units


def test_a_saved_run_loads_back_as_a_result_that_plots(run, tmp_path):
    run.to_npz(tmp_path / "run.npz")
    loaded = gearrattle.Result.load(tmp_path / "run.npz")
    assert isinstance(loaded, gearrattle.Result)
    fig = loaded.plot(["mesh2.s"])
    np.testing.assert_array_equal(fig.axes[0].lines[0].get_ydata(), run["mesh2.s"] * 1e6)


def test_an_unknown_signal_is_one_clear_error(run):
    from gearrattle.components.errors import UserError
    with pytest.raises(UserError, match="mesh9"):
        run.plot(["mesh9.s"])
