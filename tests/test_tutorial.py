"""The documentation runs and is current.

- docs/tutorial.md: every ```python block runs, in order, in one namespace, in an empty directory
  in which the ```toml blocks marked ``<!-- file: NAME -->`` have been saved as NAME (as the
  tutorial tells the reader to do); what it prints must hold what the text claims.
- docs/components.md is what docs/build_docs.py generates from the component classes now.
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
import re
from pathlib import Path

import pytest

import chaos_stats  # tests/: margin records for chaotic runs

DOCS = Path(__file__).resolve().parent.parent / "docs"
BLOCK = re.compile(r"(?:<!--\s*file:\s*(?P<file>\S+)\s*-->\s*\n)?```(?P<lang>\w+)[^\n]*\n(?P<code>.*?)```", re.S)


def blocks(text):
    return [(m.group("lang"), m.group("file"), m.group("code")) for m in BLOCK.finditer(text)]


def test_tutorial_blocks_are_found():
    found = blocks((DOCS / "tutorial.md").read_text())
    langs = [lang for lang, _, _ in found]
    assert langs.count("python") >= 6
    assert any(lang == "toml" and f for lang, f, _ in found)


def test_tutorial_code_runs(tmp_path, monkeypatch):
    text = (DOCS / "tutorial.md").read_text()
    found = blocks(text)
    monkeypatch.chdir(tmp_path)
    for lang, fname, code in found:
        if lang == "toml" and fname:
            (tmp_path / fname).write_text(code)
    namespace: dict = {"__name__": "__tutorial__"}
    out = io.StringIO()
    for i, (lang, _, code) in enumerate(found):
        if lang != "python":
            continue
        with contextlib.redirect_stdout(out):
            try:
                exec(compile(code, f"docs/tutorial.md[python block {i}]", "exec"), namespace)
            except Exception as e:                      # name the block that failed
                pytest.fail(f"tutorial python block {i} failed: {type(e).__name__}: {e}\n{code}")
    printed = out.getvalue()
    ns = namespace
    # section 2: one mechanical degree of freedom; section 3: the pair rattles on both flanks
    assert ns["sim"].system.state_names == ["mesh.phi_rel", "mesh.w_rel"]
    assert ns["st"].drive.count > 0 and ns["st"].coast.count > 0
    # section 4: the analytic threshold separates rattle from no rattle
    assert "reaches the coast flank: True" in printed and "reaches the coast flank: False" in printed
    assert printed.index("reaches the coast flank: True") < printed.index("reaches the coast flank: False")
    # section 5: the model file declares the same system as the Python model
    assert ns["sim_file"].system.state_names == ns["sim"].system.state_names
    assert ns["sim_file"].system.param_names == ns["sim"].system.param_names
    # section 7: the new component with c_q = 0 is BearingDrag; its churning term raises the threshold
    diff = float(re.search(r"largest difference of the wheel speed \[rad/s\]: (\S+)", printed).group(1))
    chaos_stats.record("c_q = 0 vs BearingDrag: wheel speed difference over 20 ms", diff, 1e-6)
    assert diff < 1e-6
    churn = re.findall(r"c_q = (\S+): reaches the coast flank: (True|False)", printed)
    assert [(float(c) > 0, r) for c, r in churn] == [(False, "True"), (True, "False")]
    # section 9: the planetary's speed ratio and reflected inertia, the freewheel locked then free
    assert "carrier / sun speed: 0.25\n" in printed
    assert "locked, pushing: load speed == carrier speed: True" in printed
    a_sun, a_exact = map(float, re.search(r"sun acceleration \[rad/s\^2\]: (\S+) = (\S+)", printed).groups())
    assert a_sun == pytest.approx(a_exact, rel=1e-4)
    assert "free-wheeling: load speed constant: True" in printed


def _build_docs_module():
    spec = importlib.util.spec_from_file_location("build_docs", DOCS / "build_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_components_md_is_generated_and_current():
    mod = _build_docs_module()
    text = mod.render()
    assert (DOCS / "components.md").read_text() == text, "docs/components.md is stale: run python docs/build_docs.py"
    from gearrattle.components import COMPONENT_TYPES
    for name, cls in COMPONENT_TYPES.items():          # every registered type with every parameter
        assert f"### {name}" in text
        for p in cls.PARAMS:
            assert f"`{p}`" in text
    assert mod.main(["--check"]) == 0
