"""Plots of one run (gearrattle.analysis.plots.plot_result, simulate --plot, gearrattle plot): what the
figure shows, not only that a file exists."""
import subprocess
import sys

import numpy as np
import pytest

from gearrattle import Simulation
from gearrattle.analysis.plots import DPI, FRAME_HEIGHT, MAX_SIGNALS, PANEL_HEIGHT, plot_result
from gearrattle.components.errors import UnknownNameError, UserError
from gearrattle.results import Result

B = 3.0e-5          # a half backlash other than the model's 4e-5 m: the lines must follow the run


@pytest.fixture(scope="module")
def run():
    return Simulation("paper_idle", parameters={"mesh1.b": B}).solve(0.05)


def _flanks(ax):
    return sorted(line.get_ydata()[0] for line in ax.get_lines() if "flank" in str(line.get_label()))


def test_panels_labels_units_and_flanks_from_the_run_parameters(run, tmp_path):
    signals = ["mesh1.s", "flywheel.w", "mesh2.phi_rel", "mesh1.s_dot"]
    fig = plot_result(run, signals, tmp_path / "run.png")
    axes = fig.axes
    assert len(axes) == len(signals)
    assert [ax.get_ylabel() for ax in axes] == ["mesh1.s [µm]", "flywheel.w [rad/s]", "mesh2.phi_rel [rad]",
                                                "mesh1.s_dot [mm/s]"]
    assert axes[-1].get_xlabel() == "time [s]"
    p = run.parameters
    assert p["mesh1.b"] == B
    assert _flanks(axes[0]) == pytest.approx([-B * 1e6, B * 1e6])                       # µm
    b2 = p["mesh2.b"] / p["mesh2.r_S"]
    assert _flanks(axes[2]) == pytest.approx([-b2, b2]) and b2 != pytest.approx(B / p["mesh1.r_S"])
    assert _flanks(axes[1]) == [] and _flanks(axes[3]) == []                               # no flanks
    data = axes[0].get_lines()[0]
    np.testing.assert_allclose(data.get_xdata(), run.t)
    np.testing.assert_allclose(data.get_ydata(), run["mesh1.s"] * 1e6)
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_saved_run_plots_the_same_and_defaults_to_the_meshes(run, tmp_path):
    run.to_npz(tmp_path / "run.npz")
    loaded = Result.load(tmp_path / "run.npz")
    fig = plot_result(loaded)                                   # no path: returned, not written
    assert [ax.get_ylabel() for ax in fig.axes] == ["mesh1.s [µm]", "mesh2.s [µm]"]
    assert _flanks(fig.axes[0]) == pytest.approx([-B * 1e6, B * 1e6])
    b2 = loaded.parameters["mesh2.b"] * 1e6
    assert _flanks(fig.axes[1]) == pytest.approx([-b2, b2])
    assert list(tmp_path.iterdir()) == [tmp_path / "run.npz"]


def test_bad_requests_are_one_line_user_errors(run, tmp_path):
    with pytest.raises(UnknownNameError, match="no signal 'nope'"):
        plot_result(run, ["mesh1.s", "nope"], tmp_path / "x.png")
    with pytest.raises(UserError, match=r"\.png, \.svg, \.pdf"):
        plot_result(run, ["mesh1.s"], tmp_path / "x.jpg")
    with pytest.raises(UserError, match="1 to"):
        plot_result(run, ["mesh1.s"] * (MAX_SIGNALS + 1), tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "gearrattle.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_simulate_plot_and_plot_of_a_saved_run(tmp_path):
    from matplotlib.image import imread
    r = _cli("simulate", "paper_idle", "--t-end", "0.05", "--out", "run.npz", "--plot", "run.png",
             "--signals", "mesh1.s,flywheel.w,mesh2.s", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    img = imread(tmp_path / "run.png")
    assert img.shape[0] == round(DPI * (3 * PANEL_HEIGHT + FRAME_HEIGHT))     # three panels stacked
    r = _cli("plot", "run.npz", "--out", "again.svg", "--signals", "mesh2.s", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    svg = (tmp_path / "again.svg").read_text()
    assert "mesh2.s [µm]" in svg and "drive flanks" in svg and "mesh1.s" not in svg
    for bad in (["simulate", "paper_idle", "--t-end", "0.05", "--plot", "run.jpg"],
                ["simulate", "paper_idle", "--t-end", "0.05", "--plot", "x.png", "--signals", "mesh9.s"],
                ["simulate", "paper_idle", "--t-end", "0.05", "--plot", "no/such/dir/x.png"],
                ["plot", "run.npz", "--out", "x.png", "--signals", "nope"],
                ["plot", "missing.npz", "--out", "x.png"],
                ["plot", "run.npz"]):
        r = _cli(*bad, cwd=tmp_path)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
            (bad, r.stderr)
    assert not (tmp_path / "x.png").exists() and not (tmp_path / "run.jpg").exists()
