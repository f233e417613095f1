"""Issue 11, names: a model or component name never reaches generated C unescaped, never changes
the structure of the equations, and a name the assembler uses itself is rejected.

Each hostile case is tried at model read (one-line ModelFileError naming the file) and, where it
matters, with the validation bypassed (the generated C must still be safe, the structure right).
"""
from __future__ import annotations

import importlib.util
import re
import sys
import textwrap

import numpy as np
import pytest
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

from gearrattle.assembly import Model, ModelError, assemble
from gearrattle.assembly.assembler import structure_key
from gearrattle.assembly.model_file import ModelFileError, load_model
from gearrattle.cli import main
from gearrattle.components import BearingDrag, Clutch, HarmonicTorque, Inertia, Spring
from gearrattle.components import base
from gearrattle.components.base import Law, ParameterError
from gearrattle.solver.compiled import CompiledModel, CompilerNotFoundError, build_library, find_compiler
from gearrattle.system.codegen import comment_text, generate_c

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
needs_cc = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")

EVIL = '*/ __attribute__((constructor)) static void x(void){system("touch PWNED");} /*'


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GEARRATTLE_CACHE", str(tmp_path / "cache"))


def two_mass(name="two", spring="k"):
    return Model(name, [Inertia("J1", J=0.1), Spring(spring, k=100.0), Inertia("J2", J=0.2)],
                 [("J1.flange_b", f"{spring}.flange_a"), (f"{spring}.flange_b", "J2.flange_a")])


def toml_str(s: str) -> str:
    """s as a TOML basic string."""
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def model_file(model_name="m", comp="k", comp_type="Spring", extra=""):
    q = toml_str(comp)
    return textwrap.dedent(f"""\
        [model]
        name = {toml_str(model_name)}
        connections = [["a.flange_b", {toml_str(comp + ".flange_a")}], [{toml_str(comp + ".flange_b")}, "b.flange_a"]]
        [components.a]
        type = "Inertia"
        J = 0.1
        [components.b]
        type = "Inertia"
        J = 0.2
        [components.{q}]
        type = "{comp_type}"
        """) + extra


def assert_one_line_file_error(path, *needles):
    with pytest.raises(ModelFileError) as e:
        load_model(path)
    msg = str(e.value)
    assert "\n" not in msg and "\r" not in msg and str(path) in msg, msg
    for n in needles:
        assert n in msg, msg
    return msg


# --- 1. names are validated when a model is read -----------------------------------------------
def test_the_injection_as_model_name_is_rejected_at_model_read(tmp_path):
    path = tmp_path / "evil.toml"
    path.write_text(model_file(model_name=EVIL, extra="k = 100.0\n"))
    assert_one_line_file_error(path, "model name")


def test_the_injection_as_component_name_is_rejected_at_model_read(tmp_path):
    path = tmp_path / "evil.toml"
    path.write_text(model_file(comp=EVIL, extra="k = 100.0\n"))
    assert_one_line_file_error(path, "component name")


def test_the_cli_rejects_a_hostile_name_with_exit_2_and_one_line(tmp_path, capsys):
    path = tmp_path / "evil.toml"
    path.write_text(model_file(model_name=EVIL, extra="k = 100.0\n"))
    rc = main(["simulate", str(path), "--t-end", "0.01"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err and str(path) in err
    assert not (tmp_path / "PWNED").exists()


@pytest.mark.parametrize("name", ["a.b", "", "1st", "naïve", "x" * 65, "a b", "a\nb", "a-b", "a*/b", "ｆｕｌｌ",
                                  "total", "energy", "w0", "t", "time"])
def test_bad_or_reserved_component_names_are_one_line_errors(name):
    with pytest.raises(ParameterError) as e:
        Inertia(name, J=1.0)
    msg = str(e.value)
    assert "\n" not in msg and "component name" in msg and len(msg) < 200
    if name in base.RESERVED_NAMES:
        assert "reserved" in msg


@pytest.mark.parametrize("name", ["x", "_x", "J1", "x" * 64, "input_shaft", "Total", "energy2", "w0_shaft"])
def test_good_component_names_pass(name):
    assert Inertia(name, J=1.0).name == name


@pytest.mark.parametrize("name", ["", "   ", "x" * 101, "a\x00b", "tab\there", "a*/b", "q\"uote", "back\\slash",
                                  "a??/b", "line\u2028sep", "<xml>", "{brace}", "a;b"])
def test_bad_model_names_are_one_line_errors(name):
    with pytest.raises(ModelError) as e:
        Model(name)
    msg = str(e.value)
    assert "\n" not in msg and "model name" in msg and len(msg) < 200


@pytest.mark.parametrize("name", ["paper_idle", "test idle model", "Ünïcode (v1.2)", "x" * 100, "a-b+c, [d]"])
def test_good_model_names_pass(name):
    assert Model(name).name == name


def test_a_model_name_cannot_be_changed_to_a_bad_one():
    m = two_mass()
    with pytest.raises(ModelError):
        m.name = EVIL
    assert m.name == "two"


def test_shipped_models_pass_the_name_rules():
    from gearrattle.models import __file__ as models_init
    from pathlib import Path
    files = sorted(Path(models_init).parent.glob("*.toml"))
    assert files
    for f in files:
        load_model(f)


def test_a_component_renamed_after_it_was_added_is_an_assembly_error():
    m = two_mass()
    m["k"].name = EVIL
    with pytest.raises(ModelError) as e:
        assemble(m)
    assert "\n" not in str(e.value) and "component name" in str(e.value)


# --- 2. no user text reaches the generated C ---------------------------------------------------
def _code_outside_comments(src: str) -> str:
    return re.sub(r"/\*.*?\*/", " ", src, flags=re.S)


@given(st.text(max_size=300))
def test_comment_text_cannot_end_a_comment(text):
    safe = comment_text(text)
    assert re.fullmatch(r"[A-Za-z0-9_.+\-]*", safe) and len(safe) <= 80
    assert "*/" not in safe and "??" not in safe and "\\" not in safe


def _bypassed_system():
    """A valid system whose names are then replaced by hostile text (validation bypassed)."""
    s = assemble(two_mass())
    s.name = EVIL
    s.state_names[0] = EVIL + "\n#include </etc/passwd>\n"
    s.param_names[1] = "??/\n" + EVIL
    return s


def test_generated_c_has_no_comment_closer_of_user_text_with_validation_bypassed():
    src = generate_c(_bypassed_system())
    code = _code_outside_comments(src)
    assert "*/" not in code and "PWNED" not in code and "__attribute__" not in code and "#include </etc" not in code
    assert src.count("*/") == src.count("/*")          # only the comments codegen itself writes
    assert "??" not in src and "\\" not in src


@needs_cc
def test_compiling_and_loading_the_bypassed_system_runs_no_injected_code(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    s = _bypassed_system()
    cm = CompiledModel(build_library(generate_c(s)))
    x = np.array([0.01, -0.02, 0.3, 0.1])
    np.testing.assert_allclose(cm.rhs(0.0, x, s.p0), s.rhs(0.0, x, s.p0), rtol=1e-13)
    assert not (tmp_path / "PWNED").exists()


class _Leaky(Spring):
    """A law that uses a symbol the assembler never maps (its name would be printed as C)."""
    def law(self, phi_rel, w_rel, phi_a, t, p):
        law = super().law(phi_rel, w_rel, phi_a, t, p)
        law.tau = law.tau + sp.Symbol('0); system("touch PWNED"); (0', real=True)
        return law


def test_a_symbol_that_is_not_a_state_or_parameter_never_reaches_the_c():
    m = Model("leak", [Inertia("J1", J=0.1), _Leaky("k", k=100.0), Inertia("J2", J=0.2)],
              [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")])
    with pytest.raises(ValueError, match="cannot be written as C"):
        generate_c(assemble(m))


# --- 5. names never change the physics ---------------------------------------------------------
JF, JP, KC1, KC2, PHIC, HC1, HC2 = 0.1, 0.01, 5.0, 3500.0, 0.035, 0.2, 1.0


def clutch_pair(clutch_name, energy=False):
    m = Model("ss", [HarmonicTorque("src", mean=2.0, w_c=1.0), Inertia("fly", J=JF),
                     Clutch(clutch_name, k_c1=KC1, k_c2=KC2, phi=PHIC, H_1=HC1, H_2=HC2, formulation="stickslip"),
                     Inertia("pin", J=JP)],
              [("src.flange", "fly.flange_a"), ("fly.flange_b", f"{clutch_name}.flange_a"),
               (f"{clutch_name}.flange_b", "pin.flange_a")])
    return assemble(m, energy=energy)


def test_a_clutch_named_energy_is_rejected_at_model_read(tmp_path):
    path = tmp_path / "energy.toml"
    path.write_text(model_file(comp="energy", comp_type="Clutch",
                               extra='k_c1 = 5.0\nk_c2 = 3500.0\nphi = 0.035\nH_1 = 0.2\nH_2 = 1.0\n'
                                     'formulation = "stickslip"\n'))
    assert_one_line_file_error(path, "reserved", "energy")


@pytest.mark.parametrize("energy", [False, True])
def test_with_the_reservation_bypassed_a_clutch_named_energy_keeps_the_structure(monkeypatch, energy):
    ref = clutch_pair("clutch", energy)
    monkeypatch.setattr(base, "RESERVED_NAMES", frozenset())
    s = clutch_pair("energy", energy)
    assert s.n_dof == ref.n_dof == 2 and s.nx == ref.nx
    assert [k for _, k in s.state_roles] == [k for _, k in ref.state_roles]
    assert ([k for _, k in s.state_roles].count("quadrature") >= 2) == energy   # the energy totals (and per component)
    assert "#define GR_NDOF 2" in s.c_source


@needs_cc
def test_with_the_reservation_bypassed_the_compiled_stickslip_run_is_unchanged(monkeypatch):
    """The old n_dof (from names starting with 'energy.') gave GR_NDOF 1 here: the mode logic then
    overflowed its stack buffer.  Same equations, other name: bitwise the same run."""
    from gearrattle.solver import solve
    ref = solve(clutch_pair("clutch", True), 1.0, sample_rate=200, method="dopri5", rtol=1e-9)
    monkeypatch.setattr(base, "RESERVED_NAMES", frozenset())
    res = solve(clutch_pair("energy", True), 1.0, sample_rate=200, method="dopri5", rtol=1e-9)
    assert ref.ok and res.ok and set(ref.mode[:, 0]) >= {-1, 0}     # it slips and sticks
    np.testing.assert_array_equal(res.x, ref.x)


def test_a_component_named_total_is_rejected_at_model_read(tmp_path):
    path = tmp_path / "total.toml"
    path.write_text(model_file(comp="total", extra="k = 100.0\n"))
    assert_one_line_file_error(path, "reserved", "total")


def test_with_the_reservation_bypassed_a_second_total_loss_power_is_an_assembly_error(monkeypatch):
    monkeypatch.setattr(base, "RESERVED_NAMES", frozenset())
    m = Model("bal", [HarmonicTorque("src", mean="balance", w_c=10.0), Inertia("fly", J=0.1),
                      BearingDrag("total", T_0=0.03)],
              [("src.flange", "fly.flange_a"), ("fly.flange_b", "total.flange")])
    with pytest.raises(ModelError) as e:
        assemble(m, w0=10.0)
    assert "duplicate output name 'total.loss_power'" in str(e.value) and "\n" not in str(e.value)


class _Shadowing(Spring):
    """Emits an extra output under the name the assembler gives the element's torque."""
    def law(self, phi_rel, w_rel, phi_a, t, p):
        law = super().law(phi_rel, w_rel, phi_a, t, p)
        law.outputs["tau"] = 2 * law.tau
        return law


def test_a_duplicate_output_name_is_an_assembly_error():
    m = Model("dup", [Inertia("J1", J=0.1), _Shadowing("k", k=100.0), Inertia("J2", J=0.2)],
              [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")])
    with pytest.raises(ModelError, match=r"duplicate output name 'k\.tau'"):
        assemble(m)


# --- 3. the C-source cache key covers everything that goes into the C --------------------------
def test_the_structure_key_covers_the_model_name():
    assert structure_key(two_mass("a"), False) != structure_key(two_mass("b"), False)
    assert structure_key(two_mass("a"), False) == structure_key(two_mass("a"), False)
    s = assemble(two_mass("other name"))
    assert "other_name" in s.c_source and s.content_hash in s.c_source


LAW_MODULE = '''
from gearrattle.components import Spring


class Stiffer(Spring):
    def law(self, phi_rel, w_rel, phi_a, t, p):
        law = super().law(phi_rel, w_rel, phi_a, t, p)
        law.tau = {factor} * law.tau
        return law
'''


def _import_law(tmp_path, name, factor):
    path = tmp_path / f"{name}.py"
    path.write_text(LAW_MODULE.format(factor=factor))
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod.Stiffer


def _with(cls):
    return Model("user", [Inertia("J1", J=0.1), cls("k", k=100.0), Inertia("J2", J=0.2)],
                 [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")])


def test_an_edited_user_component_law_gets_new_c(tmp_path, monkeypatch):
    """Same class name, module name and values; only the law in the user's file changed."""
    monkeypatch.setattr(sys, "modules", dict(sys.modules))
    s1 = assemble(_with(_import_law(tmp_path, "userlaw", "3.0")))
    src1 = s1.c_source
    s2 = assemble(_with(_import_law(tmp_path, "userlaw", "5.0")))
    assert s1.structure_key != s2.structure_key
    x = np.array([0.01, -0.02, 0.3, 0.1])
    assert s2.rhs(0.0, x)[3] == pytest.approx(5.0 / 3.0 * s1.rhs(0.0, x)[3])
    assert s2.c_source != src1 and s2.c_source == generate_c(s2)


def test_a_component_class_without_source_is_not_cached_on_disk(tmp_path):
    ns = {}
    exec(LAW_MODULE.format(factor="2.0"), ns)          # no file: nothing to hash
    s = assemble(_with(ns["Stiffer"]))
    assert s.structure_key is None
    assert s.c_source == generate_c(s)
    assert not (tmp_path / "cache" / "csrc").exists()
