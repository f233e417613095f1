"""The layer contract (docs/architecture.md), checked from the source: a module imports only from its
own layer or a lower one, function-local imports included.

Every ``import`` / ``from ... import`` of every module of the package (relative or absolute
``gearrattle.*``, at any depth of the syntax tree) and every ``importlib.import_module("gearrattle...")``
with a literal name is resolved to the module it names and both ends are mapped to their layer."""
from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: lowest first; a module may import from its own rank or a lower one (study and fmu_export share one)
LAYERS = ["components", "system", "assembly", "solver", "results", "analysis", "runs", "study", "api"]
RANK = {name: i for i, name in enumerate(LAYERS)}
RANK["fmu_export"] = RANK["study"]
#: sub-packages that are not a layer of their folder's name
PACKAGE_LAYER = {"gearrattle": "api", "gearrattle.models": "components"}
#: modules of another folder that belong to the runs layer (none since study/sweep.py was split into runs/)
RUNS_MODULES: set[str] = set()


def package_dirs() -> dict[str, Path]:
    """import name of each sub-package -> its folder (pyproject.toml's package-dir)."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {pkg: ROOT / folder for pkg, folder in cfg["package-dir"].items() if pkg in cfg["packages"]}


def modules() -> dict[str, Path]:
    """Every module of the installed package: dotted name -> source file."""
    out = {}
    for pkg, folder in package_dirs().items():
        for f in sorted(folder.glob("*.py")):
            out[pkg if f.stem == "__init__" else f"{pkg}.{f.stem}"] = f
    return out


def layer_of(module: str) -> str:
    """The layer of a dotted module name under gearrattle."""
    if module in RUNS_MODULES:
        return "runs"
    parts = module.split(".")
    pkg = ".".join(parts[:2])
    if pkg in PACKAGE_LAYER:
        return PACKAGE_LAYER[pkg]
    if pkg in package_dirs():
        return parts[1]
    return "api"            # gearrattle.cli, gearrattle.simulation ...: modules of api/


def _package_of(module: str, path: Path) -> str:
    return module if path.stem == "__init__" else module.rpartition(".")[0]


def imported(module: str, path: Path):
    """(line, imported module) for every import of a gearrattle module in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = _package_of(module, path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "gearrattle":
                    yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "gearrattle":
                continue
            if node.module is None or target in ("gearrattle",):  # `from .. import x`: x may be a module
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    yield node.lineno, sub if _is_module(sub) else target
            else:
                yield node.lineno, target
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "find_spec") and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str) and node.args[0].value.startswith("gearrattle.")):
            yield node.lineno, node.args[0].value


def _is_module(name: str) -> bool:
    return name in modules() or name in package_dirs()


def violations() -> list[str]:
    out = []
    for module, path in modules().items():
        mine = layer_of(module)
        for line, target in imported(module, path):
            theirs = layer_of(target)
            if RANK[theirs] > RANK[mine]:
                out.append(f"{path.relative_to(ROOT)}:{line}: {mine} imports {target} ({theirs}, a higher layer)")
    return out


def test_every_module_is_mapped_to_a_layer():
    for module in modules():
        assert layer_of(module) in RANK, module


def test_imports_only_go_down_the_layers():
    bad = violations()
    assert not bad, f"{len(bad)} upward import(s):\n" + "\n".join(bad)


def test_the_checker_sees_function_local_and_relative_imports(tmp_path):
    """The checker itself: a function-local relative import from the solver into the api is found."""
    src = tmp_path / "probe.py"
    src.write_text("def f():\n    from ..simulation import Simulation\n    import gearrattle.analysis.rattle\n")
    found = list(imported("gearrattle.solver.probe", src))
    assert found == [(2, "gearrattle.simulation"), (3, "gearrattle.analysis.rattle")]
    assert [layer_of(t) for _, t in found] == ["api", "analysis"]
    assert RANK["api"] > RANK["solver"] and RANK["analysis"] > RANK["solver"]


@pytest.mark.parametrize("module, layer", [
    ("gearrattle.components.base", "components"), ("gearrattle.system.system", "system"),
    ("gearrattle.assembly.assembler", "assembly"), ("gearrattle.solver.base", "solver"),
    ("gearrattle.analysis.rattle", "analysis"), ("gearrattle.runs.cases", "runs"),
    ("gearrattle.study.report", "study"), ("gearrattle.fmu_export.fmu", "fmu_export"),
    ("gearrattle.cli", "api"), ("gearrattle", "api")])
def test_layer_map(module, layer):
    assert layer_of(module) == layer
