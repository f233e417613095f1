"""Sweeps at solve speed (issue 12): a sweep whose model the cache has indexed starts its parent and
its workers without the model code (no sympy, no networkx), and gives the same case results as the
cold start that indexed it; what the index holds is used only for the same text and input files."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gearrattle.runs.sweep_spec import with_inputs, read_sweep
from gearrattle.solver.build import find_compiler
from gearrattle.system.numeric import model_entry, store_model_entry

try:
    find_compiler()
    HAVE_CC = True
except Exception:
    HAVE_CC = False

MODEL = Path(__file__).resolve().parent.parent / "models" / "single_pair.toml"

#: one case of a sweep file run in a fresh process as a worker runs it: the spec from the parent's
#: reading (with_inputs), sent without its cases, then run_case; what each step imported
CASE = """
import dataclasses, json, sys
from gearrattle.runs.sweep_spec import read_sweep, with_inputs
spec = with_inputs(read_sweep(sys.argv[1]), sys.argv[1])
parent_sympy = "sympy" in sys.modules
case = spec.cases()[0]
from gearrattle.runs.cases import run_case
out = run_case(case, dataclasses.replace(spec, grid={}, extra_cases=[]))
print(json.dumps({"parent_sympy": parent_sympy, "sympy": "sympy" in sys.modules,
                  "networkx": "networkx" in sys.modules, "build_time": out["build_time"],
                  "outputs": {k: v for k, v in out.items() if k.startswith(("gi_", "impact_rate", "solver_"))}}))
"""


def write_sweep(folder: Path, model: Path) -> Path:
    path = folder / "sweep.toml"
    path.write_text(f'model = {json.dumps(str(model))}\n[options]\nt_end = 0.05\ntransient = 0.02\n'
                    '[grid]\n"mesh.mu" = [0.01]\n', encoding="utf-8")
    return path


def run_one_case(sweep: Path, cache: Path) -> dict:
    r = subprocess.run([sys.executable, "-c", CASE, str(sweep)], capture_output=True, text=True, timeout=900,
                       env={**os.environ, "GEARRATTLE_CACHE": str(cache)})
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.splitlines()[-1])


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_a_warm_sweep_case_loads_no_model_code_and_gives_the_cold_result(tmp_path):
    sweep = write_sweep(tmp_path, MODEL)
    cache = tmp_path / "cache"
    cold = run_one_case(sweep, cache)                 # parses, assembles, compiles, indexes
    warm = run_one_case(sweep, cache)
    assert cold["sympy"] is True and cold["parent_sympy"] is True
    assert warm["parent_sympy"] is False               # the parent's file references came from the cache
    assert warm["sympy"] is False and warm["networkx"] is False
    assert warm["outputs"] == cold["outputs"] and len(cold["outputs"]) >= 4   # same machine: bitwise
    assert cold["build_time"] > warm["build_time"]


def test_the_model_index_is_used_only_for_the_inputs_it_was_made_from(tmp_path, monkeypatch):
    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    model, data = str(tmp_path / "m.toml"), b"[model]\nname = 'm'\n"
    csv = str(tmp_path / "trace.csv")
    store_model_entry(model, None, False, data=data, structure_key="k" * 64, model_name="m",
                      presets={"a": {"x.J": 1.0}}, reads={csv: "1" * 64})
    assert model_entry(model, None, False, data=data, inputs={csv: "1" * 64})["structure_key"] == "k" * 64
    assert model_entry(model, None, False, data=data, inputs={csv: "2" * 64}) is None     # the file changed
    assert model_entry(model, None, False, data=data, inputs={}) is None                  # not vouched for
    assert model_entry(model, None, False, data=data + b"# edited\n", inputs={csv: "1" * 64}) is None
    assert model_entry(model, "smooth", False, data=data, inputs={csv: "1" * 64}) is None  # other formulation


def test_the_model_index_keeps_the_presets_in_the_file_order(tmp_path, monkeypatch):
    """`gearrattle info` lists the presets in the same order warm and cold."""
    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    model, data = str(tmp_path / "m.toml"), b"[model]\n"
    presets = {"starved": {"m.mu": 0.0}, "full": {"m.mu": 1.0}, "full_cold": {"m.mu": 2.0}}
    store_model_entry(model, None, False, data=data, structure_key="k" * 64, model_name="m", presets=presets,
                      reads={})
    got = model_entry(model, None, False, data=data)["presets"]
    assert list(got) == ["starved", "full", "full_cold"] and got == presets


def test_the_cached_file_references_follow_the_model_text_and_the_files(tmp_path, monkeypatch):
    """The parent's list of the files a model reads comes from the cache only for the same text;
    the files' hashes are always taken afresh."""
    from gearrattle.components.source_engine_cycle import EngineCycle
    from gearrattle.components.source_pressure_trace import write_pressure_csv

    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    engine = EngineCycle()
    for name in ("a.csv", "b.csv"):
        write_pressure_csv(engine.combustion.pressure_trace(engine.geometry), tmp_path / name)
    text = MODEL.read_text(encoding="utf-8") + (
        '\n[components.engine]\ntype = "HarmonicTorque"\nfrom = "engine_cycle"\npressure_csv = "a.csv"\n')
    model = tmp_path / "with_trace.toml"
    model.write_text(text, encoding="utf-8")
    sweep = write_sweep(tmp_path, model)

    def inputs():
        return with_inputs(read_sweep(sweep), sweep).inputs

    first = inputs()
    assert [(w, Path(p).name) for w, p, _ in first] == [("components.engine.pressure_csv", "a.csv")]
    assert inputs() == first                                        # from the cache: the same answer
    with open(tmp_path / "a.csv", "a", encoding="utf-8") as fh:
        fh.write("\n")
    assert inputs()[0][2] != first[0][2]                            # the content is hashed again
    model.write_text(text.replace('"a.csv"', '"b.csv"'), encoding="utf-8")
    assert [Path(p).name for _, p, _ in inputs()] == ["b.csv"]      # another text: found again
