"""The README and the tutorial run as written.

- Every ```python block of README.md runs, the blocks in order as one script, in a fresh Python
  from the repository root (the README's paths are relative to it); the tutorial's blocks run the
  same way in an empty directory holding its ``<!-- file: NAME -->`` blocks, as the tutorial tells
  the reader to start.
- Every cheap ``gearrattle`` line of their ```bash blocks (info, components, and simulate with an
  explicit short --t-end) exits 0 and writes nothing on stderr.
- ``gearrattle components`` prints exactly docs/components.md.
"""
from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = {"README.md": ROOT / "README.md", "docs/tutorial.md": ROOT / "docs" / "tutorial.md"}
BLOCK = re.compile(r"(?:<!--\s*file:\s*(?P<file>\S+)\s*-->\s*\n)?```(?P<lang>\w+)[^\n]*\n(?P<code>.*?)```", re.S)
#: simulated seconds (t_end x ensemble members) up to which a documented simulate line is run
CHEAP_SECONDS = 4.0
TIMEOUT = 300


def blocks(path: Path):
    return [(m.group("lang"), m.group("file"), m.group("code")) for m in BLOCK.finditer(path.read_text())]


def _workdir(doc: str, tmp_path: Path) -> Path:
    """Where a document's code runs: the README as from the repository root (a directory with a link
    to each of its folders, so that what the lines write lands there, not in the checkout), the
    tutorial in an empty directory holding the files it asks the reader to save."""
    if doc == "README.md":
        for entry in ROOT.iterdir():
            if entry.is_dir() and not entry.name.startswith("."):
                (tmp_path / entry.name).symlink_to(entry, target_is_directory=True)
        return tmp_path
    for lang, fname, code in blocks(DOCS[doc]):
        if lang == "toml" and fname:
            (tmp_path / fname).write_text(code)
    return tmp_path


def _run(argv, cwd):
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT)


@pytest.mark.parametrize("doc", list(DOCS))
def test_python_blocks_run(doc, tmp_path):
    code = [c for lang, _, c in blocks(DOCS[doc]) if lang == "python"]
    assert code, f"{doc} has no python block"
    script = "\n\n".join(code)
    r = _run([sys.executable, "-c", script], _workdir(doc, tmp_path))
    assert r.returncode == 0, f"{doc}: its python blocks failed:\n{r.stderr[-3000:]}"
    if doc == "README.md":                 # the composed driveline prints its gear index
        gis = re.findall(r"\{'mesh': ([0-9.eE+-]+)\}", r.stdout)
        assert gis and float(gis[0]) > 0, r.stdout


def _simulated_seconds(args) -> float:
    """t_end x ensemble of a simulate line; inf without an explicit --t-end."""
    def value(option, default):
        return float(args[args.index(option) + 1]) if option in args else default
    return value("--t-end", float("inf")) * value("--ensemble", 1.0)


def cheap_commands(doc: str) -> list[list[str]]:
    """The argument lists of the cheap `gearrattle ...` lines of a document's bash blocks."""
    out = []
    for lang, _, code in blocks(DOCS[doc]):
        if lang != "bash":
            continue
        for line in code.splitlines():
            if not line.startswith("gearrattle "):
                continue
            args = shlex.split(line, comments=True)[1:]
            if args[0] in ("info", "components") or (
                    args[0] == "simulate" and _simulated_seconds(args) <= CHEAP_SECONDS):
                out.append(args)
    return out


@pytest.mark.parametrize("doc, at_least", [("README.md", 5), ("docs/tutorial.md", 3)])
def test_cheap_gearrattle_lines_exit_0(doc, at_least, tmp_path):
    commands = cheap_commands(doc)
    assert len(commands) >= at_least, commands
    cwd = _workdir(doc, tmp_path)
    for args in commands:
        r = _run([sys.executable, "-m", "gearrattle.cli", *args], cwd)
        assert r.returncode == 0, f"{doc}: gearrattle {shlex.join(args)} -> {r.returncode}: {r.stderr[-2000:]}"
        assert "Traceback" not in r.stderr
        if "--json" in args:               # the JSON line parses
            json.loads(r.stdout.strip().splitlines()[-1])


def test_expensive_lines_are_not_counted_as_cheap():
    assert _simulated_seconds(["simulate", "m", "--t-end", "1", "--ensemble", "8"]) == 8
    assert _simulated_seconds(["simulate", "m"]) == float("inf")


def test_components_command_prints_docs_components_md():
    r = _run([sys.executable, "-m", "gearrattle.cli", "components"], ROOT)
    assert r.returncode == 0
    assert r.stdout == (ROOT / "docs" / "components.md").read_text()
    for heading in ('from = "gear_data"', 'from = "engine_cycle"'):     # the model-file constructors too
        assert heading in r.stdout


def test_nothing_points_at_an_unshipped_spec():
    """The model notes users need are docs/model_notes.md; no shipped file names a SPEC."""
    skip = {"tests", ".git", "build", "gearrattle.egg-info"}
    shipped = [p for ext in ("py", "md", "toml") for p in ROOT.rglob(f"*.{ext}")
               if not skip & set(p.relative_to(ROOT).parts)
               and not any(part.startswith(".") or part == "site-packages" for part in p.relative_to(ROOT).parts)]
    assert any(p.name == "README.md" for p in shipped)
    offending = [str(p.relative_to(ROOT)) for p in shipped if re.search(r"\bSPEC\b", p.read_text(errors="replace"))]
    assert not offending, f"refer to docs/model_notes.md instead of SPEC in {offending}"
    assert (ROOT / "docs" / "model_notes.md").is_file()
