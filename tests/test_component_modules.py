"""docs/architecture.md's rule for components/, checked from the source: every module there is a
registered component module, a documented support module, or a documented source model
(``source_*.py``, no component class in it); nothing in components/ draws."""
from __future__ import annotations

import ast
import inspect
import re
from importlib import import_module
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")


def _paragraph() -> str:
    start = DOC.index("**What else lives in `components/`.**")
    return DOC[start:DOC.index("\n\n", start)]


def documented_support() -> set[str]:
    text = _paragraph()
    part = text[text.index("The support modules are"):text.index("A *source model*")]
    return set(re.findall(r"`([a-z_]+)\.py`", part))


def component_modules() -> set[str]:
    import gearrattle.components as comps

    return {inspect.getmodule(cls).__name__.rpartition(".")[2] for cls in comps.COMPONENT_TYPES.values()}


def modules() -> set[str]:
    return {p.stem for p in (ROOT / "components").glob("*.py") if p.stem != "__init__"}


def test_every_module_of_components_is_a_component_a_support_module_or_a_source_model():
    comp, support = component_modules(), documented_support()
    assert support, "the support modules are not listed in docs/architecture.md"
    sources = {m for m in modules() if m.startswith("source_")}
    unexplained = modules() - comp - support - sources
    assert not unexplained, f"components/ modules neither registered nor documented: {sorted(unexplained)}"
    assert support <= modules(), f"documented but missing: {sorted(support - modules())}"


def test_source_models_are_documented_and_hold_no_component():
    from gearrattle.components.base import Component

    para = _paragraph()
    sources = sorted(m for m in modules() if m.startswith("source_"))
    assert sources
    for name in sources:
        assert f"`{name}.py`" in para, f"{name}.py is not described in docs/architecture.md"
        mod = import_module(f"gearrattle.components.{name}")
        classes = [v for v in vars(mod).values() if isinstance(v, type) and v.__module__ == mod.__name__]
        assert not [c for c in classes if issubclass(c, Component)], name


def test_nothing_in_components_draws():
    for path in sorted((ROOT / "components").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.split(".")[0] == "matplotlib" for n in names), f"{path.name} imports matplotlib"
