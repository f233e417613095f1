"""Malformed model files never crash: one ModelFileError line naming the file, or a valid model.

A property-based fuzz (hypothesis) mutates the paper's model file: lines dropped or duplicated,
values replaced by garbage (wrong types, wrong units, NaN, infinities, out-of-range numbers), keys
renamed, bytes flipped, hostile model and component names (code injection, reserved names, dots,
control characters, overlong, non-ASCII). Every outcome must be either a model that passes the
wiring checks (and whose names pass the name rules) or a ModelFileError whose message is one line
and names the file.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gearrattle.assembly import ModelError, check_ports, merge_bodies, select_states
from gearrattle.assembly.model import check_model_name
from gearrattle.components.base import ParameterError, check_component_name
from gearrattle.assembly.model_file import ModelFileError, load_model
from gearrattle.cli import main

PAPER = Path(__file__).resolve().parent.parent / "models" / "paper_idle.toml"
LINES = PAPER.read_text().splitlines()
VALUE_LINES = [i for i, l in enumerate(LINES) if re.match(r'^\s*"?[\w.]+"?\s*=', l)]

GARBAGE = st.one_of(
    st.sampled_from(['"abc"', "nan", "inf", "-inf", "-1", "0", "1e308", "-1e-300", "true", "[]", "{}",
                     '"1 furlong"', '"0.1 m"', '"nan N*m"', '"inf mm"', '"-5 deg"', '"1e400 kg*m^2"',
                     '"1 N*m/deg/"', '"((mm"', '[1, "a"]', '{value = "x"}', '{value = 1, unit = "s"}',
                     '"stickslip"', '"smooth"', '"balance"', '"clutch.flange_a"', '[["a.b", "c.d"]]',
                     "1.5", "3", "2e-6", '"750 rpm"']),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**6, 10**6).map(str),
    st.text(max_size=12).map(lambda s: '"' + s.replace("\\", "").replace('"', "") + '"'),
)


@st.composite
def mutated_file(draw):
    lines = list(LINES)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["value", "drop", "dup", "rename", "bytes", "type"]))
        i = draw(st.sampled_from(VALUE_LINES))
        if kind == "value":
            key = lines[i].split("=", 1)[0]
            lines[i] = f"{key}= {draw(GARBAGE)}"
        elif kind == "drop":
            lines[i] = ""
        elif kind == "dup":
            lines.insert(i, lines[i])
        elif kind == "rename":
            key, _, val = lines[i].partition("=")
            lines[i] = f"{key.strip()}{draw(st.sampled_from(['x', '_2', '.z']))} ={val}"
        elif kind == "type":
            j = draw(st.sampled_from([k for k, l in enumerate(lines) if l.startswith("type =")]))
            lines[j] = f'type = "{draw(st.sampled_from(["Inertia", "Clutch", "GearMesh", "Nope", "BearingDrag", "Fixed"]))}"'
        else:
            text = lines[i]
            pos = draw(st.integers(0, max(0, len(text) - 1)))
            lines[i] = text[:pos] + draw(st.sampled_from(["\x00", "[", "]", "=", "\"", "\\", "é", "#"])) + text[pos + 1:]
    text = "\n".join(lines) + "\n"
    if draw(st.integers(0, 4)) == 0:          # and a hostile component name
        text = renamed(text, draw(st.sampled_from(COMPONENTS)), draw(HOSTILE_NAMES))
    return text


# --- hostile names ------------------------------------------------------------------------------
INJECTION = '*/ __attribute__((constructor)) static void x(void){system("touch PWNED");} /*'
COMPONENTS = re.findall(r"^\[components\.(\w+)\]", PAPER.read_text(), flags=re.M)
HOSTILE_NAMES = st.one_of(
    st.sampled_from([INJECTION, "total", "energy", "w0", "t", "time", "a.b", "x" * 65, "x" * 64, "", " ", "naïve",
                     "a\nb", "*/", "??/", "\\", "a\x00b", "ok_name", "_A1", "1st", "a-b", "x" * 101, "Idle (v2)"]),
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=80),
    st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,70}", fullmatch=True),
)


def toml_str(s: str) -> str:
    """s as a TOML basic string."""
    esc = {'"': '\\"', "\\": "\\\\"}
    return '"' + "".join(esc.get(c) or (f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c) for c in s) + '"'


def renamed(text: str, old: str, new: str) -> str:
    """The paper's file with component ``old`` renamed to ``new`` everywhere it is referred to."""
    text = text.replace(f"[components.{old}]", f"[components.{toml_str(new)}]")
    return re.sub(rf'"{old}(\.\w+)?"', lambda m: toml_str(new + (m.group(1) or "")), text)


@st.composite
def hostile_name_file(draw):
    """(file text, 'model' or the renamed component, the new name)."""
    name = draw(HOSTILE_NAMES)
    text = PAPER.read_text()
    if draw(st.booleans()):
        return re.sub(r'^name = ".*"$', lambda _: f"name = {toml_str(name)}", text, count=1, flags=re.M), "model", name
    old = draw(st.sampled_from(COMPONENTS))
    return renamed(text, old, name), old, name


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                    HealthCheck.too_slow])
@given(case=hostile_name_file())
def test_hostile_model_and_component_names_are_rejected_in_one_line_or_kept_exactly(tmp_path_factory, case):
    text, where, name = case
    path = tmp_path_factory.mktemp("names") / "model.toml"
    path.write_text(text, encoding="utf-8")
    try:
        (check_model_name if where == "model" else check_component_name)(name)
        valid = where == "model" or name == where or name not in COMPONENTS
    except (ModelError, ParameterError):
        valid = False
    try:
        model, _ = load_model(path)
    except ModelFileError as e:
        msg = str(e)
        assert not valid, (name, msg)
        assert "\n" not in msg and "\r" not in msg and str(path) in msg and len(msg) < 1000, msg
        return
    assert valid, name
    if where == "model":
        assert model.name == name
    else:
        assert name in model.components and (name == where or where not in model.components)


def _outcome(path: Path):
    try:
        model, presets = load_model(path)
    except ModelFileError as e:
        msg = str(e)
        assert "\n" not in msg, msg
        assert str(path) in msg, msg
        return "error"
    for values in presets.values():
        assert all(math.isfinite(v) for v in values.values())
    check_model_name(model.name)
    for name, c in model.components.items():
        assert check_component_name(c.name) == name
    for c in model.components.values():
        for k, v in c.values.items():
            if isinstance(v, float):
                assert math.isfinite(v), (c.name, k, v)
    try:
        check_ports(model)
        bodies, where = merge_bodies(model)
        select_states(model, bodies, where)
    except ModelError as e:
        assert "\n" not in str(e)
        return "wiring"
    return "ok"


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                     HealthCheck.too_slow])
@given(text=mutated_file())
def test_fuzzed_model_files_fail_cleanly(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "model.toml"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    _outcome(path)


@pytest.mark.parametrize("text, needle", [
    ("[model\nname = 'x'", "TOML syntax error"),
    ("[components.a]\ntype = 'Warp'\n", "unknown component type"),
    ("[components.a]\ntype = 'Inertia'\nJ = '0.1 m'\n", "components.a.J"),
    ("[components.a]\ntype = 'Inertia'\n", "a.J: missing"),
    ("[components.a]\ntype = 'Inertia'\nJ = -1\n", "out of range"),
    ("[components.a]\ntype = 'Inertia'\nJ = 1\nfoo = 2\n", "components.a.foo"),
    ("[model]\nconnections = [['a.flange_a', 'b.x']]\n[components.a]\ntype = 'Inertia'\nJ = 1\n", "connections[0]"),
])
def test_each_model_file_error_names_file_and_key(tmp_path, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ModelFileError) as e:
        load_model(path)
    assert str(path) in str(e.value) and needle in str(e.value) and "\n" not in str(e.value)


def test_cli_exit_code_2_and_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[components.a]\ntype = 'Inertia'\nJ = 'fast'\n")
    rc = main(["simulate", str(path), "--t-end", "0.01"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and str(path) in err and "Traceback" not in err


# --- physical consistency checks -------------------------------------------------------------------
from gearrattle.components import GearMesh  # noqa: E402
from gearrattle.components.gear_mesh import contact_ratios  # noqa: E402

DEG = math.pi / 180
PAIR1 = dict(z_P=11, z_S=43, pitch_radius_P=13.24e-3, pitch_radius_S=51.76e-3, module=2.41e-3, addendum=2.41e-3,
             pressure_angle=24.1 * DEG, helix_angle=23.5 * DEG, face_width_P=17e-3, face_width_S=13.8e-3,
             eps_alpha=1.413, eps=2.223, backlash=0.08e-3)


def test_paper_contact_ratios_agree_with_the_tooth_geometry():
    """Independent involute formulas reproduce Table 2's (damaged, re-read) contact ratios."""
    ea, et = contact_ratios(11, 43, 2.41e-3, 2.41e-3, 24.1 * DEG, 23.5 * DEG, 13.24e-3, 51.76e-3, 13.8e-3)
    assert ea == pytest.approx(1.413, rel=0.02) and et == pytest.approx(2.223, rel=0.01)
    ea, et = contact_ratios(19, 41, 2.17e-3, 2.17e-3, 17.5 * DEG, 32.25 * DEG, 20.58e-3, 44.42e-3, 12.8e-3)
    assert ea == pytest.approx(1.75, rel=0.01) and et == pytest.approx(2.93, rel=0.01)


@pytest.mark.parametrize("change, key", [
    (dict(eps_alpha=1.1), "mesh.eps_alpha"), (dict(eps=3.5), "mesh.eps"), (dict(module=3.0e-3), "mesh.module"),
    (dict(backlash=1e-6, h_min=1e-6), "mesh.b"), (dict(a=6e-3), "mesh.a"), (dict(eps_alpha=2.5), "mesh.eps_alpha"),
])
def test_inconsistent_gear_data_is_rejected_naming_the_parameter(change, key):
    GearMesh.from_gear_data("mesh", **PAIR1)                      # the paper's data pass
    with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
        GearMesh.from_gear_data("mesh", **{**PAIR1, **change})
