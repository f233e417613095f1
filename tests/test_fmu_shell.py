"""Issue 12 for fmu_export: the FMU build uses solver/build.py's compiler finder, the model
description's units are components/units.py's, a co-simulation's result is a Result, and the CLI's
exception table imports nothing (a usage error answers before the exporter loads)."""
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from gearrattle.cli import ERROR_TABLE, EXIT_USER
from gearrattle.components.units import si_base, to_si
from gearrattle.fmu_export.fmu import build_fmu
from gearrattle.fmu_export.metadata import fmi_unit, from_fmi_unit
from gearrattle.results import Result
from gearrattle.solver.build import CompilerNotFoundError, find_compiler

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")

# y = k * u: no states, compiles in well under a second
GAIN_C = r"""
#include "gr_model.h"
static void rhs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)x; (void)p; (void)u; (void)m; (void)o; }
static void outs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)x; (void)m; o[0] = p[0] * u[0]; }
const gr_model GR_MODEL = {0, 1, 1, 1, 0, 0, rhs, 0, outs, 0, 0, 0, 0, "gain", 0, 0};
"""


def gain_meta(k: float, u0: float) -> dict:
    return {"outputs": [("y", "N.m")], "inputs": [("u", "N.m", u0)], "parameters": [("k", "1", k, "gain", True)]}


def cli(*argv, env=None):
    return subprocess.run([sys.executable, "-m", "gearrattle.cli", *argv], capture_output=True, text=True,
                          timeout=600, env={**os.environ, **(env or {})})


def error_text(stderr: str, prog: str) -> str:
    """The message of a one-line error of ``prog`` (after "<prog>: error: ")."""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    head = f"gearrattle {prog}: error: "
    assert lines[0].startswith(head), lines[0]
    return lines[0][len(head):]


# ----------------------------------------------------------------------------------------------
# one compiler finder

def test_export_fmu_reports_a_missing_compiler_as_the_solver_does(tmp_path):
    env = {"CC": "/nonexistent", "GEARRATTLE_CACHE": str(tmp_path / "cache")}
    out = tmp_path / "x.fmu"
    exp = cli("export-fmu", "single_pair", "--out", str(out), env=env)
    sim = cli("simulate", "single_pair", "--method", "dopri5", "--t-end", "0.01", env=env)
    assert exp.returncode == sim.returncode == EXIT_USER, (exp.stderr, sim.stderr)
    message = error_text(exp.stderr, "export-fmu")
    assert message == error_text(sim.stderr, "simulate")
    assert message.startswith("$CC='/nonexistent' is not an executable C compiler: install one")
    assert not out.exists() and exp.stdout == ""


def test_export_fmu_checks_the_compiler_with_solver_builds_test_build(tmp_path):
    """A "compiler" that fails is found by solver/build.py's probe, before the model is assembled."""
    env = {"CC": "false", "GEARRATTLE_CACHE": str(tmp_path / "cache")}
    exp = cli("export-fmu", "single_pair", "--out", str(tmp_path / "x.fmu"), env=env)
    assert exp.returncode == EXIT_USER
    assert error_text(exp.stderr, "export-fmu").startswith("the C compiler is not usable: ")
    assert "false cannot compile a test file" in exp.stderr
    assert "assembling" not in exp.stderr and sorted(p.name for p in tmp_path.iterdir()) == ["cache"]


def test_build_fmu_takes_an_explicit_compiler_through_solver_build(tmp_path):
    with pytest.raises(CompilerNotFoundError, match=r"cc='/no/such/cc' is not an executable C compiler"):
        build_fmu(GAIN_C, gain_meta(2.0, 1.0), tmp_path / "g.fmu", model_identifier="gain", cc="/no/such/cc")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------------
# one unit table

@pytest.mark.parametrize("fmi, gearrattle_spelling, factor, powers", [
    ("N.m/rad", "N*m/rad", 1.0, {"kg": 1, "m": 2, "s": -2, "rad": -1}),
    ("kg.m2", "kg*m^2", 1.0, {"kg": 1, "m": 2}),
    ("rad/s2", "rad/s^2", 1.0, {"s": -2, "rad": 1}),
    ("N.m.s/rad", "N*m*s/rad", 1.0, {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    ("rpm", "rev/min", 2 * np.pi / 60, {"s": -1, "rad": 1}),
    ("deg", "deg", np.pi / 180, {"rad": 1}),
    ("1", "1", 1.0, {}),
])
def test_the_unit_table_reads_the_fmi_spelling(fmi, gearrattle_spelling, factor, powers):
    assert si_base(fmi) == (pytest.approx(factor, rel=1e-15), powers)
    assert si_base(gearrattle_spelling) == si_base(fmi)
    assert to_si(1.0, fmi, gearrattle_spelling) == pytest.approx(1.0, rel=1e-15)


@needs_cc
def test_the_model_description_units_are_the_unit_tables(tmp_path):
    from gearrattle import Simulation
    from gearrattle.fmu_export.export import export_fmu
    path = export_fmu("single_pair", tmp_path / "SinglePair.fmu")
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    defined = {u.get("name"): u.find("BaseUnit") for u in root.iter("Unit")}
    assert defined and all(b is not None for b in defined.values()), sorted(defined)
    for name, base in defined.items():
        factor, powers = si_base(name)
        attrs = dict(base.attrib)
        assert float(attrs.pop("factor", 1.0)) == factor, name
        assert {k: int(v) for k, v in attrs.items()} == powers, name
    # every variable's unit is the system's, in the FMI spelling, and means the same
    system = Simulation("single_pair").system
    ours = dict(zip(system.output_names, system.output_units)) | dict(zip(system.param_names, system.param_units))
    seen = 0
    for sv in root.iter("ScalarVariable"):
        unit = next(iter(sv)).get("unit")
        if sv.get("name") in ours and ours[sv.get("name")]:
            assert unit == fmi_unit(ours[sv.get("name")])
            assert from_fmi_unit(unit) == ours[sv.get("name")]
            assert si_base(unit) == si_base(ours[sv.get("name")])
            seen += 1
        if unit:
            assert unit in defined
    assert seen >= 5


# ----------------------------------------------------------------------------------------------
# one result type

@pytest.fixture(scope="module")
def gain_fmus(tmp_path_factory):
    if not HAVE_CC:
        pytest.skip("no C compiler")
    d = tmp_path_factory.mktemp("gain")
    return {"engine": str(build_fmu(GAIN_C, gain_meta(3.0, 2.0), d / "a.fmu", model_identifier="gain_a")),
            "gearbox": str(build_fmu(GAIN_C, gain_meta(-0.5, 0.0), d / "b.fmu", model_identifier="gain_b"))}


PAIRING = [{"source": "engine", "output": "y", "target": "gearbox", "input": "u", "unit": "N*m"}]


def test_a_cosim_result_is_a_result_that_saves_and_loads(gain_fmus, tmp_path):
    from gearrattle.fmu_export.cosim import cosim_fmus
    res = cosim_fmus(gain_fmus, PAIRING, 0.01, 1e-3, iterations=1, record={"gearbox": ["y", "u"]},
                     info={"transient": 0.004})
    assert isinstance(res, Result)
    assert res.names == ["engine.y", "gearbox.y", "gearbox.u"]
    assert res.units == {"engine.y": "N*m", "gearbox.y": "N*m", "gearbox.u": "N*m"}
    assert len(res.t) == 101 and res.t[-1] == pytest.approx(0.01)
    assert np.all(res["engine.y"] == 6.0) and np.all(res["gearbox.u"] == 6.0) and np.all(res["gearbox.y"] == -3.0)
    assert np.array_equal(res["u"], res["gearbox.u"])      # the name within the one part that has it
    with pytest.raises(KeyError, match="ambiguous"):
        res["y"]
    assert res.stats["n_steps"] == 10 and res.stats["wall"] > 0
    assert res.window().sum() == len(res.t[res.t >= 0.004 - 1e-12])
    res.to_npz(tmp_path / "c.npz")
    back = Result.load(tmp_path / "c.npz")
    assert back.names == res.names and back.units == res.units
    for n in res.names:
        assert np.array_equal(back[n], res[n])
    assert np.array_equal(back["u"], res["gearbox.u"])
    assert back.info["parts"] == ["engine", "gearbox"] and back.info["cosim"]["iterations"] == 1
    assert back.stats["n_steps"] == 10 and back.method == res.method == "cosim-consistent"
    res.to_csv(tmp_path / "c.csv", ["gearbox.y"])
    assert (tmp_path / "c.csv").read_text().splitlines()[0] == "t [s],gearbox.y [N*m]"


def test_cosim_out_writes_a_result_file(gain_fmus, tmp_path):
    (tmp_path / "p.json").write_text(json.dumps(PAIRING))
    out = tmp_path / "run.npz"
    r = cli("cosim", "--fmus", gain_fmus["engine"], gain_fmus["gearbox"], "--pairing", str(tmp_path / "p.json"),
            "--t-end", "0.01", "--step", "1e-3", "--iterations", "0", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    back = Result.load(out)
    assert np.all(back["gearbox.y"] == -3.0) and back.info["cosim"]["iterations"] == 0
    assert "gearrattle: co-simulation: 10/10 steps" in r.stderr      # the progress lines (not a terminal)


def test_the_wall_time_budget_ends_a_cosim_with_exit_3(gain_fmus, tmp_path):
    from gearrattle.fmu_export.cosim import CosimError, cosim_fmus
    with pytest.raises(CosimError, match="wall-time budget of 1e-09 s exceeded at t = 0 s"):
        cosim_fmus(gain_fmus, PAIRING, 1.0, 1e-3, max_wall=1e-9)
    (tmp_path / "p.json").write_text(json.dumps(PAIRING))
    r = cli("cosim", "--fmus", gain_fmus["engine"], gain_fmus["gearbox"], "--pairing", str(tmp_path / "p.json"),
            "--t-end", "1", "--step", "1e-3", "--max-wall", "1e-9")
    assert r.returncode == 3
    assert [ln for ln in r.stderr.splitlines() if not ln.startswith("gearrattle: co-simulation:")] == [
        "gearrattle cosim: co-simulation failed: wall-time budget of 1e-09 s exceeded at t = 0 s"]


# ----------------------------------------------------------------------------------------------
# the exception table imports nothing

def test_every_row_of_the_exception_table_names_an_exception_class():
    import importlib
    for refs, code, _, _ in ERROR_TABLE:
        assert code in (2, 3)
        for ref in refs:
            module, _, name = ref.partition(":")
            assert issubclass(getattr(importlib.import_module(module), name), Exception), ref


@pytest.mark.parametrize("argv, fragment", [
    (["cosim"], "give either a model file or --fmus"),
    (["cosim", "--fmus", "a.fmu", "b.fmu"], "--fmus needs --pairing"),
    (["export-fmu", "single_pair", "--out", "x.zip"], "must end in .fmu"),
])
def test_a_usage_error_loads_no_model_code(argv, fragment):
    code = ("import sys\nfrom gearrattle.cli import main\nrc = main(sys.argv[1:])\n"
            "heavy = sorted(m for m in ('numpy', 'sympy', 'gearrattle.fmu_export.export', 'gearrattle.solver')"
            " if m in sys.modules)\nprint(rc, heavy)\n")
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120)
    assert r.stdout.strip() == "2 []", (r.stdout, r.stderr)
    assert fragment in r.stderr and len(r.stderr.strip().splitlines()) == 1
