"""Fast start (issue 12): a warm start reads the assembled system's numeric form from the verified
cache and never imports sympy; the numeric form agrees exactly with the symbolic System."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.assembler import assemble_numeric, structure_key
from gearrattle.assembly.model_file import load_model
from gearrattle.simulation import Simulation
from gearrattle.solver.build import find_compiler
from gearrattle.system import NumericSystem, System

MODELS = sorted((Path(__file__).resolve().parent.parent / "models").glob("*.toml"))

try:
    find_compiler()
    HAVE_CC = True
except Exception:
    HAVE_CC = False
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")

WARM = """
import json, sys
from gearrattle.simulation import Simulation
sim = Simulation(sys.argv[1], parameters=json.loads(sys.argv[2]))
res = sim.solve(0.02)
print(json.dumps({"sympy": "sympy" in sys.modules, "scipy": "scipy" in sys.modules,
                  "numeric": type(sim.system).__name__, "gi": res.gear_indices(),
                  "y_last": list(res.y[-1])}))
"""


def run_warm(model: str, cache: Path, parameters=None) -> dict:
    r = subprocess.run([sys.executable, "-c", WARM, model, json.dumps(parameters or {})], capture_output=True, text=True, timeout=900,
                       env={**os.environ, "GEARRATTLE_CACHE": str(cache)})
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.splitlines()[-1])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("GEARRATTLE_CACHE", str(d))
    return d


@needs_cc
def test_a_warm_start_never_imports_sympy_and_gives_the_same_run(cache):
    cold = run_warm("paper_idle", cache, {"clutch.H_1": 0.2})     # assembles, compiles, caches
    warm = run_warm("paper_idle", cache, {"clutch.H_1": 0.2})
    assert cold["sympy"] is True                   # the cold start did need it
    assert warm["sympy"] is False and warm["scipy"] is False and warm["numeric"] == "NumericSystem"
    assert warm["gi"] == cold["gi"] and warm["y_last"] == cold["y_last"]      # bitwise


def _entries(cache: Path, folder: str) -> list[Path]:
    return sorted(p for p in (cache / folder).glob("*.json"))


@needs_cc
def test_a_tampered_numeric_form_is_rebuilt_and_the_run_is_unchanged(cache):
    first = run_warm("single_pair", cache)
    (entry,) = _entries(cache, "numeric")
    rec = json.loads(entry.read_text())
    x0 = rec["x0"][0]
    rec["x0"][0] += 1.0                            # same size would pass a size check, not the hash
    entry.write_text(json.dumps(rec))
    again = run_warm("single_pair", cache)
    assert again["sympy"] is True                  # the damaged entry was not used: reassembled
    assert again["gi"] == first["gi"] and again["y_last"] == first["y_last"]
    assert json.loads(entry.read_text())["x0"][0] == x0                      # and replaced
    assert run_warm("single_pair", cache)["sympy"] is False


@needs_cc
def test_a_tampered_model_index_is_not_used(cache):
    run_warm("single_pair", cache)
    (entry,) = _entries(cache, "models")
    rec = json.loads(entry.read_text())
    rec["presets"].append(["extra", {"mesh.mu": 1.0}])
    entry.write_text(json.dumps(rec))
    assert run_warm("single_pair", cache)["sympy"] is True
    assert run_warm("single_pair", cache)["sympy"] is False


@needs_cc
def test_an_edited_model_file_misses_the_index(cache, tmp_path):
    src = (Path(__file__).resolve().parent.parent / "models" / "single_pair.toml").read_text()
    path = tmp_path / "m.toml"
    path.write_text(src)
    a = Simulation(str(path))
    assert Simulation(str(path)).system.structure_key == a.system.structure_key
    path.write_text(src.replace('name = "single_pair"', 'name = "single_pair_b"'))
    b = Simulation(str(path))
    assert b.system.name == "single_pair_b" and b.system.structure_key != a.system.structure_key


@needs_cc
@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.stem)
def test_numeric_equals_symbolic_on_every_shipped_model(path):
    model, presets = load_model(path)
    sym = assemble(model)
    NumericSystem.from_system(sym).store()
    assert sym.c_source                            # generated and cached, as a cold start does
    num = NumericSystem.load(sym.structure_key, lambda: sym)
    assert isinstance(sym, System) and num is not None
    backlash = {k: 1.25 * v for k, v in zip(sym.param_names, sym.p0) if k.endswith(".b")}
    for p_over in ({}, dict(next(iter(presets.values()), {})), backlash, {"w0": 0.9 * sym.p0[0]}):
        p_sym, p_num = sym.parameter_vector(p_over), num.parameter_vector(p_over)
        assert np.array_equal(p_sym, p_num), p_over
        x_sym, x_num = sym.start_state(p_sym), num.start_state(p_num)
        assert np.array_equal(x_sym, x_num), p_over
        m = sym.init_modes(0.0, x_sym, p_sym)
        assert list(num.init_modes(0.0, x_num, p_num)) == m
        y_sym = sym.outputs_at(0.0, x_sym, p_sym, None, m)
        y_num = num.outputs_at(0.0, x_num, p_num, None, m)
        np.testing.assert_allclose(y_num, y_sym, rtol=1e-13, atol=1e-300)
    for name in ("state_names", "param_names", "output_names", "event_names", "mode_names", "state_roles"):
        assert list(getattr(num, name)) == list(getattr(sym, name)), name
    assert np.array_equal(num.x0, sym.x0) and np.array_equal(num.p0, sym.p0) and np.array_equal(num.atol, sym.atol)
    assert num.describe() == sym.describe()
    assert num._symbolic is None                   # none of that needed the symbolic form
    assert num.rhs_exprs == sym.rhs_exprs          # what the numeric form does not hold comes from it


def test_the_structure_key_follows_construction_values_and_component_source(tmp_path, monkeypatch):
    import inspect
    path = Path(__file__).resolve().parent.parent / "models" / "single_pair.toml"
    m1, _ = load_model(path)
    m2, _ = load_model(path)
    assert structure_key(m1, False) == structure_key(m2, False)
    c = m2.components["mesh"]
    k = next(k for k, v in c.values.items() if isinstance(v, float) and v)
    c.values[k] *= 2                                          # a construction value
    assert structure_key(m1, False) != structure_key(m2, False)
    before = structure_key(m1, False)
    cls = type(m1.components["mesh"])
    edited = tmp_path / "edited.py"
    edited.write_bytes(Path(inspect.getsourcefile(cls)).read_bytes() + b"\n# an edited law\n")
    real = inspect.getsourcefile
    monkeypatch.setattr(inspect, "getsourcefile", lambda c: str(edited) if c is cls else real(c))
    assert structure_key(m1, False) != before                  # the component's source changed


def test_an_argument_error_does_not_import_numpy_or_sympy():
    code = ("import sys\nfrom gearrattle.cli import main\n"
            "try:\n    rc = main(['simulate', 'paper_idle', '--t-end', 'abc'])\n"
            "except SystemExit as e:\n    rc = e.code\n"
            "print(rc, 'numpy' in sys.modules, 'sympy' in sys.modules, 'scipy' in sys.modules, file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    *message, modules = r.stderr.strip().splitlines()
    assert modules.split() == ["2", "False", "False", "False"], r.stderr
    assert len(message) == 1 and "--t-end" in message[0] and "Traceback" not in r.stderr


def _on_a_terminal(cache: Path) -> str:
    """stderr of `gearrattle simulate single_pair` when stderr is a terminal."""
    import pty
    import select
    master, slave = pty.openpty()
    try:
        r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "simulate", "single_pair", "--t-end", "0.01"],
                           stdout=subprocess.PIPE, stderr=slave, timeout=900,
                           env={**os.environ, "GEARRATTLE_CACHE": str(cache)})
        assert r.returncode == 0
        out = b""
        while select.select([master], [], [], 0.5)[0]:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
        return out.decode(errors="replace")
    finally:
        os.close(slave)
        os.close(master)


@needs_cc
def test_a_cold_start_says_what_it_does_on_a_terminal_and_a_warm_one_is_quiet(cache):
    cold = _on_a_terminal(cache)
    assert "gearrattle: assembling single_pair" in cold and "compiling the model (first run, cached)" in cold
    assert _on_a_terminal(cache).strip() == ""


@needs_cc
def test_a_numeric_system_travels_to_a_worker_process_by_pickle():
    import pickle
    sim = Simulation("single_pair", parameters={"mesh.mu": 0.01})
    assert isinstance(sim.system, NumericSystem)
    copy = pickle.loads(pickle.dumps(sim.system))
    assert np.array_equal(copy.parameter_vector({"mesh.mu": 0.01}), sim.p)
    assert np.array_equal(copy.start_state(sim.p), sim.system.start_state(sim.p))
    assert copy.rhs_exprs == sim.system.rhs_exprs          # its symbolic form assembles there too
