"""The structure key covers the source of every component class used, the user's own too: a law
edited in the user's file and re-imported (importlib.reload or a fresh process) gets a new key
and its own result from the numeric cache, never the stale one; a file edited but not re-imported
keys neither the old nor the new law."""
from __future__ import annotations

import importlib
import os
import subprocess
import sys

import numpy as np
import pytest

from gearrattle.assembly.assembler import assemble_numeric, structure_key
from gearrattle.solver.build import find_compiler

try:
    find_compiler()
    HAVE_CC = True
except Exception:
    HAVE_CC = False

USER_MODULE = '''
from gearrattle.assembly import Model
from gearrattle.components import Inertia, Spring


class Stiffer(Spring):
    def law(self, phi_rel, w_rel, phi_a, t, p):
        law = super().law(phi_rel, w_rel, phi_a, t, p)
        law.tau = {factor} * law.tau
        return law


def model():
    return Model("user", [Inertia("J1", J=0.1), Stiffer("k", k=100.0), Inertia("J2", J=0.2)],
                 [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")])
'''

FRESH_KEY = """
import sys
sys.path.insert(0, sys.argv[1])
from usercomponent import model
from gearrattle.assembly.assembler import structure_key
print(structure_key(model(), False))
"""


def fresh_process_key(folder) -> str:
    r = subprocess.run([sys.executable, "-c", FRESH_KEY, str(folder)], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONHASHSEED": "12345", "PYTHONDONTWRITEBYTECODE": "1"})
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.split()[-1]


def spring_torque(system) -> float:
    x = np.zeros(system.nx)
    x[system.state_names.index("k.phi_rel")] = 0.01
    return float(system.outputs_at(0.0, x)[system.output_names.index("k.tau")])


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_an_edited_user_law_gets_a_new_key_and_its_own_result(tmp_path, monkeypatch):
    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)     # reload reads the edited source
    monkeypatch.setattr(sys, "modules", dict(sys.modules))
    monkeypatch.syspath_prepend(str(tmp_path))
    src = tmp_path / "usercomponent.py"
    src.write_text(USER_MODULE.format(factor="3.0"))
    user = importlib.import_module("usercomponent")

    first = assemble_numeric(user.model())
    assert type(first).__name__ == "NumericSystem"              # stored in the cache by its key
    again = assemble_numeric(user.model())                       # served from the cache
    assert again.structure_key == first.structure_key
    assert spring_torque(again) == pytest.approx(-3.0 * 100.0 * 0.01, rel=1e-12)

    src.write_text(USER_MODULE.format(factor="5.0"))
    unreloaded = structure_key(user.model(), False)              # new file, old law still loaded
    importlib.reload(user)
    edited = assemble_numeric(user.model())
    assert edited.structure_key not in (first.structure_key, unreloaded)
    assert spring_torque(edited) == pytest.approx(-5.0 * 100.0 * 0.01, rel=1e-12)   # not the stale 3x
    assert unreloaded != first.structure_key

    # a new process that imports the edited file computes the same key: it is served the 5x law
    assert fresh_process_key(tmp_path) == edited.structure_key
    assert spring_torque(assemble_numeric(user.model())) == pytest.approx(-5.0, rel=1e-12)


def test_the_key_of_a_users_class_does_not_depend_on_the_process(tmp_path):
    (tmp_path / "usercomponent.py").write_text(USER_MODULE.format(factor="2.0"))
    keys = set()
    for seed in ("1", "2"):
        r = subprocess.run([sys.executable, "-c", FRESH_KEY, str(tmp_path)], capture_output=True, text=True,
                           timeout=300, env={**os.environ, "PYTHONHASHSEED": seed})
        assert r.returncode == 0, r.stderr[-2000:]
        keys.add(r.stdout.split()[-1])
    assert len(keys) == 1


MODEL_FILE = """\
[model]
name = "user_file"
connections = [["J1.flange_b", "k.flange_a"], ["k.flange_b", "J2.flange_a"]]
[components.J1]
type = "Inertia"
J = 0.1
[components.k]
type = "Stiffer"
k = 100.0
[components.J2]
type = "Inertia"
J = 0.2
"""


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_a_model_file_with_a_registered_user_class_is_not_warm_started_on_a_stale_law(tmp_path, monkeypatch):
    """The warm start skips the components; the user's source counts as a file the model read, so
    an edit invalidates the model file's cache entry (and one not re-imported keeps it invalid)."""
    from gearrattle.assembly.model_file import load_model
    from gearrattle.components import COMPONENT_TYPES
    from gearrattle.components.files import recording_reads
    from gearrattle.simulation import Simulation

    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    monkeypatch.setattr(sys, "modules", dict(sys.modules))
    monkeypatch.syspath_prepend(str(tmp_path))
    src = tmp_path / "usercomponent.py"
    src.write_text(USER_MODULE.format(factor="3.0"))
    user = importlib.import_module("usercomponent")
    monkeypatch.setitem(COMPONENT_TYPES, "Stiffer", user.Stiffer)
    model = tmp_path / "user.toml"
    model.write_text(MODEL_FILE)

    with recording_reads() as reads:
        load_model(model)
    first = reads[os.path.realpath(src)]
    assert spring_torque(Simulation(str(model)).system) == pytest.approx(-3.0, rel=1e-12)   # cold, remembered
    assert spring_torque(Simulation(str(model)).system) == pytest.approx(-3.0, rel=1e-12)   # warm

    src.write_text(USER_MODULE.format(factor="5.0"))
    with recording_reads() as reads:                 # not re-imported: still the digest of the 3x file
        load_model(model)
    assert reads[os.path.realpath(src)] == first
    importlib.reload(user)
    monkeypatch.setitem(COMPONENT_TYPES, "Stiffer", user.Stiffer)
    assert spring_torque(Simulation(str(model)).system) == pytest.approx(-5.0, rel=1e-12)   # not the cached 3x
    assert spring_torque(Simulation(str(model)).system) == pytest.approx(-5.0, rel=1e-12)
