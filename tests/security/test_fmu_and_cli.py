"""Issue 11, FMU export and the command line: hostile names never reach the FMU's XML or C
unescaped, an export never deletes what it did not create nor leaves a .part file, and every CLI
error path is one line with its exit code (no traceback, also for a closed stdout)."""
import ctypes
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

from gearrattle.cli import EXIT_SOLVE, EXIT_USER, main, run_command
from gearrattle.cli_fmu import export_main
from gearrattle.fmu_export.export import _identifier, export_fmu
from gearrattle.fmu_export.fmu import MAX_IDENTIFIER, FmuBuildError, build_fmu

# y = k * u: no states, compiles in well under a second
GAIN_C = r"""
#include "gr_model.h"
static void rhs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)x; (void)p; (void)u; (void)m; (void)o; }
static void outs(double t, const double *x, const double *p, const double *u, const int *m, double *o)
{ (void)t; (void)x; (void)m; o[0] = p[0] * u[0]; }
const gr_model GR_MODEL = {0, 1, 1, 1, 0, 0, rhs, 0, outs, 0, 0, 0, 0, "gain"};
"""


def gain_meta(**kw):
    return {"outputs": [("y", "N.m")], "inputs": [("u", "N.m", 2.0)],
            "parameters": [("k", "1", 3.0, "gain", True)], **kw}


#: every hostile fragment of the brief: XML markup, entity, quote, C comment end, line break,
#: control character, trigraph, backslash
HOSTILE = 'x</fmiModelDescription>&"*/\n\x01??/\\'
#: if `*/` closed a C comment, this would define an exported function in the FMU binary
INJECTED = '*/ __attribute__((visibility("default"))) int gr_injected_probe(void) { return 42; } /*'


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".part") or p.suffix == ".fmu")


def cli(*argv, env=None, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "gearrattle.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})}, **kw)


# ----------------------------------------------------------------------------------------------
# build_dir and the .part file

def test_a_non_empty_build_dir_is_refused_and_left_as_it_was(tmp_path):
    build = tmp_path / "build"
    build.mkdir()
    (build / "precious.txt").write_text("mine")
    with pytest.raises(ValueError, match="not an empty directory"):
        build_fmu(GAIN_C, gain_meta(), tmp_path / "g.fmu", model_identifier="gain", build_dir=build)
    assert [p.name for p in build.iterdir()] == ["precious.txt"]
    assert (build / "precious.txt").read_text() == "mine"
    assert leftovers(tmp_path) == []


def test_a_new_relative_build_dir_keeps_the_build_tree(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                 # a relative build_dir (the compiler runs in it)
    path = build_fmu(GAIN_C, gain_meta(), "g.fmu", model_identifier="gain", build_dir="b/tree")
    assert zipfile.is_zipfile(path)
    assert (tmp_path / "b" / "tree" / "fmu" / "modelDescription.xml").is_file()


def test_an_existing_directory_as_output_is_refused_without_leftovers(tmp_path):
    out = tmp_path / "dir.fmu"
    out.mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        build_fmu(GAIN_C, gain_meta(), out, model_identifier="gain")
    assert out.is_dir() and list(out.iterdir()) == []
    assert [p.name for p in tmp_path.iterdir()] == ["dir.fmu"]


def test_the_part_file_and_created_folders_are_removed_when_compiling_fails(tmp_path):
    out = tmp_path / "new" / "sub" / "g.fmu"
    with pytest.raises(FmuBuildError):
        build_fmu(GAIN_C.replace("o[0] =", "o[0] = undeclared +"), gain_meta(), out, model_identifier="gain")
    assert list(tmp_path.iterdir()) == []


def test_the_part_file_is_removed_when_writing_the_archive_fails(tmp_path, monkeypatch):
    def full_disk(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(zipfile.ZipFile, "write", full_disk)
    monkeypatch.setattr(zipfile.ZipFile, "writestr", full_disk)
    with pytest.raises(OSError, match="No space"):
        build_fmu(GAIN_C, gain_meta(), tmp_path / "g.fmu", model_identifier="gain")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------------
# user text in modelDescription.xml and in the FMU's C

def _layout_names(fmu: Path, tmp_path: Path) -> list[str]:
    """FMU_NAMES as the C compiler reads fmu_layout.h (the string literals, decoded)."""
    with zipfile.ZipFile(fmu) as z:
        (tmp_path / "fmu_layout.h").write_bytes(z.read("sources/fmu_layout.h"))
        n = len(ET.fromstring(z.read("modelDescription.xml")).find("ModelVariables"))
    (tmp_path / "names.c").write_text(
        '#include <stdio.h>\n#include "fmu_layout.h"\n'
        'int main(void) { int i; for (i = 0; i < FMU_VR_END; i++) { fputs(FMU_NAMES[i], stdout); putchar(0); } '
        'return 0; }\n')
    exe = tmp_path / "names"
    subprocess.run(["cc", "-I", str(tmp_path), str(tmp_path / "names.c"), "-o", str(exe)], check=True, timeout=120)
    out = subprocess.run([str(exe)], capture_output=True, check=True, timeout=60).stdout
    names = out.decode("utf-8").split("\0")[:-1]
    assert len(names) == n
    return names


def test_hostile_metadata_text_gives_parsable_xml_and_exact_c_strings(tmp_path):
    name = 'k</fmiModelDescription>&"*/??/\\'       # printable: allowed as a variable name, exactly
    meta = gain_meta(model_name=HOSTILE + "m" * 300, description=HOSTILE)
    meta["parameters"] = [(name, "1", 3.0, HOSTILE, True)]
    fmu = build_fmu(GAIN_C, meta, tmp_path / "g.fmu", model_identifier="gain", description=HOSTILE)
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))       # parses
    stripped = HOSTILE.replace("\x01", "")       # the one character XML 1.0 cannot carry
    assert root.get("modelName") == stripped + "m" * 300
    assert root.get("description") == stripped
    var = [v for v in root.iter("ScalarVariable") if v.get("causality") == "parameter"][0]
    assert var.get("name") == name and var.get("description") == stripped
    assert _layout_names(fmu, tmp_path) == ["y", "u", name]


@pytest.mark.parametrize("bad", ["k\x01", "k\n", "k\x7f", "k\ud800"])
def test_a_variable_name_xml_or_c_cannot_carry_exactly_is_refused(tmp_path, bad):
    meta = gain_meta()
    meta["parameters"] = [(bad, "1", 3.0)]
    with pytest.raises(ValueError, match="control or unprintable"):
        build_fmu(GAIN_C, meta, tmp_path / "g.fmu", model_identifier="gain")
    assert list(tmp_path.iterdir()) == []


def test_model_identifiers_are_identifier_safe_bounded_and_distinct(tmp_path):
    a, b = _identifier("x" * 300 + "a"), _identifier("x" * 300 + "b")
    for ident in (a, b, _identifier(HOSTILE), _identifier("9lives"), _identifier("")):
        assert ident.isidentifier() and ident.isascii() and len(ident) <= MAX_IDENTIFIER
    assert a != b
    with pytest.raises(ValueError, match="longer than"):
        build_fmu(GAIN_C, gain_meta(), tmp_path / "g.fmu", model_identifier="m" * (MAX_IDENTIFIER + 1))


@pytest.mark.parametrize("comp", ["../evil", "a/b", "x\x01"])
def test_an_ssp_component_name_that_is_no_plain_file_name_is_refused(tmp_path, comp):
    from gearrattle.fmu_export.ssp import write_ssp
    fmu = build_fmu(GAIN_C, gain_meta(), tmp_path / "g.fmu", model_identifier="gain")
    with pytest.raises(ValueError, match="component"):        # resources/<name>.fmu in the archive
        write_ssp(tmp_path / "s.ssp", {comp: fmu}, [(comp, "y", comp, "u")])
    assert leftovers(tmp_path) == ["g.fmu"]


def test_an_ssp_over_an_existing_directory_is_refused_without_leftovers(tmp_path):
    from gearrattle.fmu_export.ssp import write_ssp
    fmu = build_fmu(GAIN_C, gain_meta(), tmp_path / "g.fmu", model_identifier="gain")
    (tmp_path / "s.ssp").mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        write_ssp(tmp_path / "s.ssp", {"gain": fmu}, [("gain", "y", "gain", "u")])
    assert leftovers(tmp_path) == ["g.fmu"]


def _hostile_model(name):
    """A shipped model renamed after it was built (past any validation when a model is read)."""
    from gearrattle.assembly.model_file import load_model
    from gearrattle.simulation import find_model_file
    model, _ = load_model(find_model_file("single_pair"))
    model.name = name
    return model


@pytest.mark.parametrize("name", [HOSTILE, "n" * 300, INJECTED, 'a</fmiModelDescription>&"*/??/\\'])
def test_a_hostile_model_name_is_refused_or_exported_safely(tmp_path, name, monkeypatch):
    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "m.fmu"
    try:
        export_fmu(_hostile_model(name), out)
    except FmuBuildError as e:                  # generated C broken by the name: the unsafe outcome
        pytest.fail(f"the name broke the generated C: {str(e).splitlines()[0]}")
    except ValueError as e:                     # refused: with one line
        assert "\n" not in str(e) and str(e)
        assert leftovers(tmp_path) == []
        return
    with zipfile.ZipFile(out) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
        so = [n for n in z.namelist() if n.startswith("binaries/")][0]
        (tmp_path / "m.so").write_bytes(z.read(so))
    ident = root.find("CoSimulation").get("modelIdentifier")
    assert ident.isidentifier() and len(ident) <= MAX_IDENTIFIER
    assert root.get("modelName") == name.replace("\x01", "")
    lib = ctypes.CDLL(str(tmp_path / "m.so"))
    assert not hasattr(lib, "gr_injected_probe"), "the model name was compiled as C"


def test_export_fmu_cli_with_a_hostile_model_file_name(tmp_path):
    model = tmp_path / "hostile.toml"
    from gearrattle.simulation import find_model_file
    text = find_model_file("single_pair").read_text()
    assert 'name = "single_pair"' in text
    model.write_text(text.replace('name = "single_pair"', 'name = "a</fmiModelDescription>&\\"*/ \\u0001"'))
    r = cli("export-fmu", str(model), "--out", str(tmp_path / "h.fmu"),
            env={"GEARRATTLE_CACHE": str(tmp_path / "cache")})
    if r.returncode == 0:
        with zipfile.ZipFile(tmp_path / "h.fmu") as z:
            ET.fromstring(z.read("modelDescription.xml"))
    else:
        assert r.returncode == EXIT_USER
        one_line(r.stderr)
        assert leftovers(tmp_path) == []


# ----------------------------------------------------------------------------------------------
# the command line

def test_export_fmu_to_an_existing_directory_is_one_line_exit_2_without_leftovers(tmp_path):
    (tmp_path / "dir.fmu").mkdir()
    r = cli("export-fmu", "single_pair", "--out", str(tmp_path / "dir.fmu"),
            env={"GEARRATTLE_CACHE": str(tmp_path / "cache")})
    assert r.returncode == EXIT_USER
    assert "is a directory" in one_line(r.stderr)
    assert leftovers(tmp_path) == ["dir.fmu"] and list((tmp_path / "dir.fmu").iterdir()) == []


def test_export_fmu_error_paths_are_one_line_exit_2(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("")
    cases = [
        (["single_pair", "--out", str(afile / "x.fmu")], "afile"),               # unwritable --out
        ([str(tmp_path / "none" / "m.toml"), "--out", str(tmp_path / "x.fmu")], "m.toml"),
        (["single_pair", "--out", str(tmp_path / "x.fmu"), "--set", "mesh.b"], "mesh.b"),
        (["single_pair", "--out", str(tmp_path / "x.fmu"), "--cs-method", "euler"], "euler"),
        (["single_pair", "--out", str(tmp_path / "x.fmu"), "--model-identifier", "a b"], "a b"),
    ]
    for argv, fragment in cases:
        assert main(["export-fmu", *argv]) == EXIT_USER, argv
        assert fragment in one_line(capsys.readouterr().err), argv
    assert leftovers(tmp_path) == [] and afile.read_text() == ""


@pytest.mark.parametrize("argv", [["simulate", "single_pair", "--t-end", "0.01"], ["cosim", "single_pair"],
                                  ["export-fmu", "single_pair", "--out", "x.fmu", "--cut", "mesh"]])
def test_an_unwritable_output_is_refused_before_the_work(tmp_path, argv, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    afile = tmp_path / "afile"
    afile.write_text("")
    option = "--pairing" if argv[0] == "export-fmu" else "--out"
    assert main([*argv, option, str(afile / "x.out")]) == EXIT_USER
    out, err = capsys.readouterr()
    assert out == ""                             # nothing was simulated or exported first
    assert f"{option} {afile / 'x.out'}" in one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_export_fmu_compiler_failure_is_one_line_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CC", "false")            # a "compiler" that fails every time
    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))
    rc = export_main(["single_pair", "--out", str(tmp_path / "x.fmu")])
    err = capsys.readouterr().err
    assert rc == EXIT_USER
    assert one_line(err).startswith("gearrattle export-fmu: ")
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("env", [{"CC": "false"}, {"CC": "/no/such/cc"}])
def test_simulate_compiler_problems_are_one_line_exit_2(tmp_path, env):
    r = cli("simulate", "single_pair", "--method", "dopri5", "--t-end", "0.01",
            env={**env, "GEARRATTLE_CACHE": str(tmp_path / "cache")})
    assert r.returncode == EXIT_USER, r.stderr
    one_line(r.stderr)


def test_a_closed_stdout_ends_quietly():
    r_fd, w_fd = os.pipe()
    os.close(r_fd)                               # the reader is gone before anything is written
    try:
        p = subprocess.run([sys.executable, "-m", "gearrattle.cli", "info", "single_pair"], stdout=w_fd,
                           stderr=subprocess.PIPE, text=True, timeout=300)
    finally:
        os.close(w_fd)
    assert p.stderr == ""
    assert p.returncode == 1                     # Python's exit code for EPIPE


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "single_pair", "--ensemble", "0"], "--ensemble"),
    (["simulate", "single_pair", "--ensemble", "two"], "--ensemble"),
    (["simulate", "single_pair", "--t-end", "abc"], "--t-end"),
    (["simulate"], "model"),
    (["cosim", "single_pair", "--ensemble", "0"], "--ensemble"),
    (["cosim", "single_pair", "--refine", "0"], "--refine"),
    (["export-fmu", "single_pair"], "--out"),
])
def test_argument_errors_are_one_line_exit_2(argv, fragment, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:                      # the top-level parser exits, as argparse does
        rc = e.code
    assert rc == EXIT_USER
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"gearrattle {argv[0]}") and fragment in line


def test_one_table_maps_exceptions_to_exit_codes(capsys, monkeypatch):
    import gearrattle.cli as cli
    from gearrattle.components.errors import UnknownNameError
    from gearrattle.fmu_export.cosim import CosimError
    from gearrattle.solver import SolveError
    from gearrattle.solver.compiled import BuildError, CompilerNotFoundError

    def raising(e):
        def f():
            raise e
        return f

    cases = [(SolveError("solve failed at t = 1 s"), EXIT_SOLVE), (CosimError("step failed"), EXIT_SOLVE),
             (BuildError("compiling m.c failed (exit 1):\ncc ...\nm.c:1: error"), EXIT_USER),
             (CompilerNotFoundError("no C compiler"), EXIT_USER),
             (FmuBuildError("linking failed (cc ...):\nld: error"), EXIT_USER),
             (PermissionError(13, "Permission denied", "/x.fmu"), EXIT_USER),
             (UnknownNameError("no signal 'nope'"), EXIT_USER), (KeyboardInterrupt(), 130),
             (KeyError("nope"), 1), (ValueError("operands could not be broadcast"), 1)]   # bare: a bug
    for e, code in cases:
        assert run_command("gearrattle t", raising(e)) == code, e
        line = one_line(capsys.readouterr().err)
        assert line.startswith("gearrattle t: ")
    monkeypatch.setattr(cli, "DEBUG", True)     # a bug is not a user error: --debug shows its traceback
    with pytest.raises(ZeroDivisionError):
        run_command("gearrattle t", raising(ZeroDivisionError()))


@pytest.mark.parametrize("ensemble", ["1", "2"])
def test_the_step_budget_holds_for_single_runs_and_ensembles(ensemble, capsys):
    rc = main(["simulate", "single_pair", "--t-end", "0.01", "--ensemble", ensemble, "--max-steps", "10"])
    assert rc == EXIT_SOLVE
    assert "budget" in one_line(capsys.readouterr().err)
