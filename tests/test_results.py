"""Results users can open: unique signal names, .npz keyed by signal name with Result.load, CSV with
units in the header (gearrattle.results)."""
import csv
import math

import numpy as np
import pytest

import gearrattle
from gearrattle.cli import main
from gearrattle.results import Result, ResultFileError
from gearrattle.solver import SolveError, Solution, solve


@pytest.fixture(scope="module")
def sim():
    return gearrattle.Simulation("paper_idle", preset="full", parameters={"clutch.H_1": 0.2})


@pytest.fixture(scope="module")
def res(sim):
    return sim.solve(0.05)


def test_names_are_unique_and_cover_every_state_and_output(res, sim):
    names = res.names
    assert len(names) == len(set(names))
    assert set(names) == set(sim.system.state_names) | set(sim.system.output_names)
    # a compliant element's relative angle is a state and an output: listed once, same values
    assert names.count("shaft.phi_rel") == 1
    i = sim.system.state_names.index("shaft.phi_rel")
    np.testing.assert_array_equal(res["shaft.phi_rel"], res.x[:, i])


def test_units_come_from_the_system(res):
    u = res.units
    assert set(u) == set(res.names)
    assert (u["mesh1.s"], u["flywheel.a"], u["clutch.phi_rel"], u["mesh1.F"]) == ("m", "rad/s^2", "rad", "N")


def test_npz_round_trip(res, tmp_path):
    path = tmp_path / "run.dat"              # any name: no suffix is added
    res.to_npz(path)
    back = Result.load(path)
    assert back.system is None
    assert back.names == res.names and back.units == res.units
    np.testing.assert_array_equal(back.t, res.t)
    for n in res.names:
        np.testing.assert_array_equal(back[n], res[n])
    np.testing.assert_array_equal(back.x, res.x)
    np.testing.assert_array_equal(back.y, res.y)
    np.testing.assert_array_equal(back.mode, res.mode)
    assert back.parameters == res.parameters and back.parameters["clutch.H_1"] == 0.2
    assert back.method == res.method and back.ok
    assert back.stats["steps"] == res.stats["steps"]
    assert back.gear_indices(start=0.02) == res.gear_indices(start=0.02)


def test_npz_opens_without_gearrattle_keyed_by_signal_name(res, tmp_path):
    path = tmp_path / "run.npz"
    res.to_npz(path)
    with np.load(path, allow_pickle=False) as f:
        np.testing.assert_array_equal(f["mesh1.s"], res["mesh1.s"])
        np.testing.assert_array_equal(f["t"], res.t)
        assert set(res.names) <= set(f.files)


def test_load_refuses_what_is_not_a_result(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ResultFileError, match="other.npz: no 't' array"):
        Result.load(other)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(ResultFileError, match="junk.npz: not a readable .npz file"):
        Result.load(junk)


def test_load_refuses_a_file_that_unpacks_too_large(tmp_path, monkeypatch):
    import gearrattle.results.result as result_mod
    path = tmp_path / "big.npz"
    np.savez_compressed(path, t=np.zeros(200_000))          # 1.6 MB unpacked, a few kB on disk
    monkeypatch.setattr(result_mod, "LOAD_LIMIT", 1_000_000)
    with pytest.raises(ResultFileError, match="big.npz: unpacks to .* GiB, more than"):
        Result.load(path)


def test_load_refuses_a_truncated_signal(res, tmp_path):
    path = tmp_path / "run.npz"
    res.to_npz(path)
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    data["mesh1.s"] = data["mesh1.s"][:-1]
    np.savez(tmp_path / "cut.npz", **data)
    with pytest.raises(ResultFileError, match="signal 'mesh1.s' has shape"):
        Result.load(tmp_path / "cut.npz")


def test_csv_of_chosen_signals_with_units(res, tmp_path):
    path = tmp_path / "run.csv"
    res.to_csv(path, signals=["mesh1.s", "flywheel.a"], start=0.01, stop=0.02)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t [s]", "mesh1.s [m]", "flywheel.a [rad/s^2]"]
    table = np.array(rows[1:], dtype=float)
    keep = (res.t >= 0.01) & (res.t <= 0.02)
    np.testing.assert_array_equal(table[:, 0], res.t[keep])          # 17 digits: exact floats
    np.testing.assert_array_equal(table[:, 1], res["mesh1.s"][keep])
    np.testing.assert_array_equal(table[:, 2], res["flywheel.a"][keep])


def test_csv_refuses_an_unknown_signal_before_writing(res, tmp_path):
    path = tmp_path / "run.csv"
    with pytest.raises(KeyError, match="no signal 'mesh9.s'"):
        res.to_csv(path, signals=["mesh9.s"])
    assert not path.exists()


def test_a_failed_solve_keeps_a_partial_result_that_saves(sim, tmp_path):
    with pytest.raises(SolveError) as e:
        solve(sim.system, 0.05, p=sim.p, method="dopri5", max_steps=50)
    part = e.value.result
    assert isinstance(part, Solution) and not part.ok and 0 < len(part.t) < 101
    Result.of(part).to_npz(tmp_path / "part.npz")
    back = Result.load(tmp_path / "part.npz")
    assert not back.ok and back.status == part.status and back.message == part.message
    np.testing.assert_array_equal(back["mesh1.s"], part["mesh1.s"])


def test_cli_out_file_loads(tmp_path, capsys):
    out = tmp_path / "sim.npz"
    assert main(["simulate", "paper_idle", "--t-end", "0.05", "--out", str(out)]) == 0
    back = Result.load(out)
    assert back.layout.name == "paper_idle" and math.isclose(back.t[-1], 0.05)
    assert "flywheel.a" in back.names
