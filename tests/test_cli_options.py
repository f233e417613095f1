"""The options of `gearrattle simulate / info / uncoupled`: --set with units, structural --set,
--transient, --json with --ensemble, info --outputs / --preset, and fast argument errors."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from gearrattle.cli import EXIT_USER, main
from gearrattle.simulation import Simulation
from test_cli import METHOD, TINY     # tests/: the small one-pair model file and its fast method


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    f = tmp_path_factory.mktemp("cli_options") / "tiny.toml"
    f.write_text(TINY)
    return f


def _json_line(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def _one_line_error(err: str, *fragments) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


def _simulate_json(tiny, *extra, capsys):
    rc = main(["simulate", str(tiny), *METHOD, "--json", *extra])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return _json_line(out)


# --- --set with units ---------------------------------------------------------------------------

def test_set_with_a_unit_is_the_same_run_as_its_si_value(tiny, capsys):
    with_unit = _simulate_json(tiny, "--set", "mesh.b=0.05 mm", "--set", "drag.T_0=0.05 N*m", capsys=capsys)
    in_si = _simulate_json(tiny, "--set", "mesh.b=5e-5", "--set", "drag.T_0=0.05", capsys=capsys)
    default = _simulate_json(tiny, capsys=capsys)
    assert with_unit["gear_index"] == in_si["gear_index"]
    assert with_unit["gear_index"] != default["gear_index"]      # the override took effect


def test_set_converts_to_the_parameters_own_unit(tiny):
    from gearrattle.cli import _load_model, _parse_set, _si_overrides
    raw = _parse_set(["drag.T_0=20 N*mm", "mesh.b=40 um", "mesh.mu=0.5", "w0=750 rpm"])
    si = _si_overrides(_load_model(str(tiny)), raw)
    assert si["drag.T_0"] == pytest.approx(0.02, rel=1e-12)
    assert si["mesh.b"] == pytest.approx(4e-5, rel=1e-12)
    assert si["mesh.mu"] == 0.5                                   # a bare number is SI
    assert si["w0"] == pytest.approx(750 * 2 * 3.141592653589793 / 60, rel=1e-12)


@pytest.mark.parametrize("value, fragments", [
    ("mesh.b=0.05 N", ["mesh.b", "'N'"]),                  # wrong dimension
    ("mesh.b=0.05 furlong", ["mesh.b", "furlong"]),        # unknown unit
    ("mesh.b=0.05mm", ["0.05mm"]),                         # no space: not a number
])
def test_set_with_a_bad_unit_is_one_line_exit_2(tiny, value, fragments, capsys):
    rc = main(["simulate", str(tiny), *METHOD, "--set", value])
    _, err = capsys.readouterr()
    assert rc == EXIT_USER
    assert _one_line_error(err, *fragments).startswith("gearrattle simulate: error: ")


@pytest.mark.parametrize("value, fragments", [
    ("mesh.z_P=12", ["mesh.z_P", "structural", "[components.mesh]", "tiny.toml"]),
    ("mesh.eps=1.6", ["structural", "[components.mesh]"]),
    ("engine.orders=4", ["structural", "[components.engine]"]),
])
def test_structural_set_says_where_to_change_it(tiny, value, fragments, capsys):
    rc = main(["simulate", str(tiny), *METHOD, "--set", value])
    _, err = capsys.readouterr()
    assert rc == EXIT_USER
    _one_line_error(err, *fragments)


def test_a_constructor_key_in_set_names_the_model_file_table(tiny, capsys):
    rc = main(["simulate", str(tiny), *METHOD, "--set", "mesh.backlash=1e-4"])
    _, err = capsys.readouterr()
    assert rc == EXIT_USER
    _one_line_error(err, "backlash", "[components.mesh]", "runtime: ")


# --- --transient, --json with --ensemble --------------------------------------------------------

def test_transient_moves_the_gear_index_window(tiny, capsys):
    data = _simulate_json(tiny, "--transient", "0.02", capsys=capsys)
    res = Simulation(str(tiny)).solve(None, method="scipy-DOP853")
    assert data["gear_index"]["mesh"] == pytest.approx(res.gear_indices(start=0.02)["mesh"], rel=1e-9)
    assert data["gear_index"]["mesh"] != pytest.approx(res.gear_indices()["mesh"], rel=1e-6)
    assert data["transient"] == 0.02


@pytest.mark.parametrize("transient", ["0.05", "1", "-0.01"])
def test_transient_outside_the_run_is_one_line_exit_2(tiny, transient, capsys):
    rc = main(["simulate", str(tiny), *METHOD, "--transient", transient])
    out, err = capsys.readouterr()
    assert rc == EXIT_USER and out == ""
    _one_line_error(err, "--transient")


def test_json_with_ensemble_reports_mean_and_standard_error_per_mesh(tiny, capsys):
    data = _simulate_json(tiny, "--ensemble", "3", capsys=capsys)
    stats, _ = Simulation(str(tiny)).ensemble(3, method="scipy-DOP853")
    ens = data["ensemble"]["mesh"]
    assert ens["n"] == 3
    assert ens["mean"] == pytest.approx(stats["mesh"].mean, rel=1e-9)
    assert ens["sem"] == pytest.approx(stats["mesh"].sem, rel=1e-9)
    assert ens["sem"] > 0
    assert data["gear_index"]["mesh"] == ens["mean"]


def test_ensemble_members_run_under_the_step_budget(tiny, capsys):
    rc = main(["simulate", str(tiny), *METHOD, "--ensemble", "2", "--max-steps", "5"])
    _, err = capsys.readouterr()
    assert rc == 3                                  # the step budget stops the first member
    _one_line_error(err, "solve failed")


# --- info --outputs / --preset ------------------------------------------------------------------

def test_info_outputs_lists_every_output_with_its_unit(tiny, capsys):
    rc = main(["info", str(tiny), "--outputs"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""
    system = Simulation(str(tiny)).system
    assert out.splitlines() == [f"{n} [{u or '1'}]" for n, u in zip(system.output_names, system.output_units)]
    assert "mesh.a_rel" in system.output_names


def test_info_preset_shows_its_values_in_si(tiny, capsys):
    rc = main(["info", str(tiny), "--preset", "oily"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert lines[0] == "preset oily:"
    assert "  mesh.mu = 0.5 Pa*s" in lines and "  mesh.a = 0.003 m" in lines


def test_info_unknown_preset_is_one_line_exit_2(tiny, capsys):
    rc = main(["info", str(tiny), "--preset", "dry"])
    _, err = capsys.readouterr()
    assert rc == EXIT_USER
    _one_line_error(err, "dry", "oily")


# --- uncoupled ----------------------------------------------------------------------------------

def test_uncoupled_is_a_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        main(["uncoupled", "--help"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith("usage: gearrattle uncoupled")


def test_uncoupled_structural_set_is_one_line_exit_2(tiny, capsys):
    rc = main(["uncoupled", str(tiny), "--n", "2", "--set", "mesh.z_P=12"])
    _, err = capsys.readouterr()
    assert rc == EXIT_USER
    _one_line_error(err, "structural", "[components.mesh]")


def test_uncoupled_runs_and_reports_json(tiny, capsys):
    rc = main(["uncoupled", str(tiny), "--n", "2", "--t-end", "0.3", "--transient", "0.15", *METHOD, "--json"])
    out, _ = capsys.readouterr()
    assert rc == 0
    g = _json_line(out)["gear_index"]["mesh"]
    assert g["coupled"]["n"] == g["uncoupled"]["n"] == 2
    assert g["coupled"]["mean"] > 0 and g["uncoupled"]["mean"] > 0


# --- argument errors stay fast: nothing heavy is imported --------------------------------------

def test_argument_error_imports_no_numeric_library():
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "gearrattle.cli", "simulate", "x", "--t-end", "abc"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == EXIT_USER
    imported = {ln.split("|")[-1].strip() for ln in r.stderr.splitlines() if ln.startswith("import time:")}
    assert not {"numpy", "sympy", "scipy"} & imported, sorted({"numpy", "sympy", "scipy"} & imported)
    assert "invalid float value: 'abc'" in r.stderr


def test_the_unit_parser_imports_without_sympy():
    """--set with a unit converts through components/units.py, which must not pull in the component
    laws (sympy) on a warm start."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-c",
                        "from gearrattle.components.units import to_si; print(to_si(0.2, 'N*mm', 'N*m'))"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and float(r.stdout) == pytest.approx(2e-4, rel=1e-12)
    imported = {ln.split("|")[-1].strip() for ln in r.stderr.splitlines() if ln.startswith("import time:")}
    assert "sympy" not in imported
