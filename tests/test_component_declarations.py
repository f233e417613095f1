"""A component is its file (issue 12): its output units, capabilities and alternate constructors
are declared by its class; the assembler and the model-file loader dispatch on those
declarations and name no component class; mesh.d_contact is structural."""
from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import math
import tokenize
from pathlib import Path

import numpy as np
import pytest

from gearrattle.assembly import Model, assemble
from gearrattle.assembly.model import ModelError
from gearrattle.assembly.model_file import ModelFileError, load_model, referenced_files
from gearrattle.components import (COMPONENT_TYPES, BearingDrag, Clutch, GearMesh, HarmonicTorque, Inertia,
                                   ParameterError, ParamSpec, PrescribedSpeed, Spring)
from gearrattle.components.base import CAPABILITIES, POSITIVE, Constructor
from gearrattle.components.harmonic_torque import ENGINE_CYCLE_FIELD_UNITS
from component_doubles import Pulsator

ROOT = Path(__file__).resolve().parent.parent
DISPATCHERS = [ROOT / "assembly" / "assembler.py", ROOT / "assembly" / "model_file.py"]
MODELS = sorted((ROOT / "models").glob("*.toml"))


# --------------------------------------------------------------------------- no component names
def component_names_in(source: str) -> list[str]:
    """Where code names a registered component class: an identifier, a string that is exactly a
    class name (a name comparison), or any use of __name__ (type(c).__name__ == ...)."""
    found = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.NAME and (tok.string in COMPONENT_TYPES or tok.string == "__name__"):
            found.append(f"line {tok.start[0]}: {tok.string}")
        elif tok.type == tokenize.STRING:
            try:
                value = ast.literal_eval(tok.string)
            except (ValueError, SyntaxError):          # f-strings
                continue
            if value in COMPONENT_TYPES:
                found.append(f"line {tok.start[0]}: {tok.string}")
    return found


def test_the_checker_finds_a_component_name():
    assert component_names_in("from ..components.clutch import Clutch\n")
    assert component_names_in("ok = isinstance(c, HarmonicTorque)\n")
    assert component_names_in('ok = type(c).__name__ == "Clutch"\n')
    assert component_names_in('ok = kind == "GearMesh"\n')
    assert not component_names_in('msg = "add an Inertia there"  # Fixed, Clutch in a comment\n')


@pytest.mark.parametrize("path", DISPATCHERS, ids=lambda p: p.name)
def test_the_assembler_and_the_loader_name_no_component_class(path):
    """No exceptions: structural kinds are declared too (PartialRigid.INERTIA, rigid_links,
    kinematics), so the graph logic needs no concrete class either."""
    assert component_names_in(path.read_text()) == []


# --------------------------------------------------------------------------- output units
@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.stem)
def test_every_output_unit_is_the_one_its_class_declares(path):
    model, _ = load_model(path)
    s = assemble(model)
    own = {"total.loss_power": "W", "total.power_in": "W", "total.kinetic_energy": "J", "total.potential_energy": "J"}
    for name, unit in zip(s.output_names, s.output_units):
        comp, _, key = name.partition(".")
        expect = own[name] if name in own else type(model.components[comp]).output_units()[key]
        assert unit == expect, name
    assert {"s", "F", "K", "penetration"} <= {n.split(".")[1] for n in s.output_names if n.startswith("mesh")}


class Pointer(Spring):
    """A spring that reports its relative angle twice: once declared, once not."""
    OUTPUTS = {"angle_deg": "deg"}

    def law(self, phi_rel, w_rel, phi_a, t, p):
        law = super().law(phi_rel, w_rel, phi_a, t, p)
        law.outputs = {"angle_deg": 180 / math.pi * phi_rel, **self.extra}
        return law

    extra = {}


def _two_masses(spring):
    return Model("two", [Inertia("J1", J=0.1), spring, Inertia("J2", J=0.2)],
                 [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")])


class LossySpring(Spring):
    """Dissipates without declaring loss_power: Law fixes that output's unit."""

    def law(self, phi_rel, w_rel, phi_a, t, p):
        law = super().law(phi_rel, w_rel, phi_a, t, p)
        law.loss_power = 0.5 * w_rel ** 2
        return law


def test_a_law_output_takes_its_declared_unit_and_an_undeclared_one_is_refused(monkeypatch):
    s = assemble(_two_masses(Pointer("k", k=10.0)))
    assert s.output_units[s.output_names.index("k.angle_deg")] == "deg"
    assert s.output_units[s.output_names.index("k.phi_rel")] == "rad"       # from PartialCompliant
    s = assemble(_two_masses(LossySpring("k", k=10.0)))
    assert s.output_units[s.output_names.index("k.loss_power")] == "W"
    monkeypatch.setattr(Pointer, "extra", {"mystery": 1})
    with pytest.raises(ModelError, match=r"k gives the output 'mystery', but Pointer declares no unit"):
        assemble(_two_masses(Pointer("k", k=10.0)))


# --------------------------------------------------------------------------- capabilities
def test_a_capability_is_declared_exactly_when_its_hook_is_defined():
    with pytest.raises(TypeError, match="'smoothing'.*smoothed"):
        type("Hidden", (Spring,), {"smoothed": lambda self: True})
    with pytest.raises(TypeError, match="'balance'.*balanced"):
        type("Claimed", (Spring,), {"CAPABILITIES": frozenset({"balance"})})
    with pytest.raises(TypeError, match="unknown capabilities"):
        type("Odd", (Spring,), {"CAPABILITIES": frozenset({"teleport"})})
    for cls in COMPONENT_TYPES.values():
        assert set(cls.CAPABILITIES) <= set(CAPABILITIES), cls


class SmoothSpring(Spring):
    CAPABILITIES = frozenset({"smoothing"})

    def smoothed(self):
        return True


def test_the_smoothed_formulation_is_read_from_the_declaration():
    assert assemble(_two_masses(SmoothSpring("k", k=10.0))).info["smooth_friction"] is True
    assert assemble(_two_masses(Spring("k", k=10.0))).info["smooth_friction"] is False
    m, _ = load_model(ROOT / "models" / "paper_idle.toml")
    assert m.components["clutch"].values["formulation"] == "stickslip"
    assert assemble(m).info["smooth_friction"] is False
    m.components["clutch"].values["formulation"] = "smooth"
    assert assemble(m).info["smooth_friction"] is True


class GrippySpring(Spring):
    def law(self, phi_rel, w_rel, phi_a, t, p):
        law = super().law(phi_rel, w_rel, phi_a, t, p)
        law.friction = Clutch("c", k_c1=1.0, k_c2=2.0, phi=0.1, formulation="stickslip").law(phi_rel, w_rel, phi_a, t,
                                                                     {"k_c1": 1.0, "k_c2": 2.0, "phi": 0.1, "H_1": 1.0,
                                                                      "H_2": 1.0, "sigma": 1.0}).friction
        return law


def test_a_stick_slip_friction_needs_the_declared_capability():
    assert "friction" in Clutch.CAPABILITIES
    with pytest.raises(ModelError, match="GrippySpring returns a stick/slip friction.*'friction'"):
        assemble(_two_masses(GrippySpring("k", k=10.0)))
    Declared = type("DeclaredGrippy", (GrippySpring,), {"CAPABILITIES": frozenset({"friction"}),
                                                         "OUTPUTS": {"friction_torque": "N*m"}})
    s = assemble(_two_masses(Declared("k", k=10.0)))
    assert [f.name for f in s.frictions] == ["k"]


def _engine_model(cls):
    src = dict(w_c=20.0, orders=[1.0, 2.0], amplitudes=[2.0, 0.5], phases=[1.2, 0.3])
    m = Model("src", [cls("src", mean="balance", **src), Inertia("fly", J=0.1), BearingDrag("drag", c_v=0.01)],
              [("src.flange", "fly.flange_a"), ("fly.flange_b", "drag.flange")])
    m.experiment["speed"] = 20.0
    return m


def test_balance_and_the_periodic_start_speed_follow_the_declarations_not_the_class():
    a, b = assemble(_engine_model(HarmonicTorque)), assemble(_engine_model(Pulsator))
    assert a.balance_names == b.balance_names == ["src"]
    assert a.x0[a.state_names.index("fly.dw")] != 0.0                  # the periodic offset applies
    assert np.array_equal(a.x0, b.x0) and np.array_equal(a.p0, b.p0)
    assert a.p0[a.param_names.index("src.mean")] > 0                  # balanced: the drag's loss
    assert [str(e) for e in a.rhs_exprs] == [str(e) for e in b.rhs_exprs]


# --------------------------------------------------------------------------- constructors
def _keyword_defaults(func) -> dict:
    return {n: (None if p.default is inspect.Parameter.empty else p.default)
            for n, p in inspect.signature(func).parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY}


def test_the_gear_data_declaration_is_the_constructors_signature():
    ctor = GearMesh.constructors()["gear_data"]
    sig = _keyword_defaults(GearMesh.from_gear_data)
    assert {k: s.default for k, s in ctor.params.items()} == sig
    required = {n for n, p in inspect.signature(GearMesh.from_gear_data).parameters.items()
                if p.kind is inspect.Parameter.KEYWORD_ONLY and p.default is inspect.Parameter.empty}
    assert set(ctor.required) == required
    assert set(ctor.component_params) <= set(GearMesh.PARAMS) - set(sig)


def test_the_engine_cycle_declaration_is_the_constructors_signature_and_the_cycles_fields():
    from gearrattle.components.source_engine_cycle import CrankGeometry, DieselCycle, EngineCycle
    ctor = HarmonicTorque.constructors()["engine_cycle"]
    fields = {f.name: f.default for cls in (CrankGeometry, DieselCycle) for f in dataclasses.fields(cls)}
    fields.update({f.name: f.default for f in dataclasses.fields(EngineCycle)
                   if f.name in ("crankcase_pressure_Pa", "include_inertia")})
    assert set(ENGINE_CYCLE_FIELD_UNITS) == set(fields)                # a new field needs its unit
    expect = {**_keyword_defaults(HarmonicTorque.from_engine_cycle), **fields}
    assert {k: s.default for k, s in ctor.params.items()} == expect
    assert ctor.params["wiebe_m"].unit == "1" and ctor.params["bore_m"].unit == "m"


class Disc(Inertia):
    """An inertia built from its mass and radius, J = m r^2 / 2."""

    @classmethod
    def constructors(cls):
        return {"mass_radius": Constructor("from_mass_radius", {
            "mass": ParamSpec("kg", doc="mass", **POSITIVE), "radius": ParamSpec("m", doc="radius", **POSITIVE),
            "drawing": ParamSpec("", None, "a drawing of it", kind=Path)}, required=("mass", "radius"))}

    @classmethod
    def from_mass_radius(cls, name, *, mass, radius, drawing=None):
        disc = cls(name, J=mass * radius ** 2 / 2)
        disc.drawing = drawing
        return disc


DISC_MODEL = """\
[model]
name = "disc"
connections = [["src.flange", "disc.flange_a"]]
[components.src]
type = "HarmonicTorque"
w_c = 10.0
[components.disc]
type = "Disc"
from = "mass_radius"
{keys}
"""


def test_the_loader_builds_any_declared_constructor_with_its_units(tmp_path, monkeypatch):
    monkeypatch.setitem(COMPONENT_TYPES, "Disc", Disc)
    f = tmp_path / "disc.toml"
    f.write_text(DISC_MODEL.format(keys='mass = "2000 g"\nradius = "100 mm"\ndrawing = "disc.pdf"'))
    model, _ = load_model(f)
    disc = model.components["disc"]
    assert disc.values["J"] == pytest.approx(2.0 * 0.1 ** 2 / 2, rel=1e-15)
    assert disc.drawing == str(tmp_path / "disc.pdf")                 # a Path key: beside the model file
    assert referenced_files(f.read_text(), str(f)) == [("components.disc.drawing", tmp_path / "disc.pdf")]
    for keys, pattern in (('mass = "2 kg"', r"components\.disc: missing key\(s\) radius for Disc from = 'mass_radius'"),
                          ('mass = "2 kg"\nradius = "1 s"', r"components\.disc\.radius: unit 's'"),
                          ('mass = "2 kg"\nradius = 0.1\ncolour = 3', r"components\.disc\.colour: unknown key.*"
                                                                       r"known: drawing, mass, radius"),
                          ('mass = -2.0\nradius = 0.1', r"components\.disc\.mass = -2\.0 kg: out of range"),
                          ('mass = 2.0\nradius = 0.1\ndrawing = 3', r"components\.disc\.drawing = 3: must be a string")):
        f.write_text(DISC_MODEL.format(keys=keys))
        with pytest.raises(ModelFileError, match=pattern) as e:
            load_model(f)
        assert "\n" not in str(e.value)
    f.write_text(DISC_MODEL.format(keys='mass = 2.0\nradius = 0.1').replace("mass_radius", "cad"))
    with pytest.raises(ModelFileError, match=r"disc\.from: unknown constructor 'cad' for Disc \(known: mass_radius\)"):
        load_model(f)


def test_the_analysis_names_a_body_and_meshes_by_their_declarations(tmp_path):
    text = (ROOT / "models" / "paper_idle.toml").read_text()
    f = tmp_path / "a.toml"
    f.write_text(text.replace('reference = "flywheel"', 'reference = "clutch"', 1))
    with pytest.raises(ModelFileError, match=r"analysis\.reference: 'clutch' has no acceleration output 'a'.*Inertia"):
        load_model(f)
    f.write_text(text.replace('meshes = ["mesh1", "mesh2"]', 'meshes = ["mesh1", "shaft"]', 1))
    with pytest.raises(ModelFileError, match=r"analysis\.meshes: must list gear meshes \(components of type GearMesh\)"):
        load_model(f)


def test_a_gear_data_table_refuses_a_parameter_the_constructor_computes(tmp_path):
    """r_P is computed from the gear data: giving it too was a TypeError traceback."""
    text = (ROOT / "models" / "paper_idle.toml").read_text().replace("z_P = 11\n", 'z_P = 11\nr_P = "12 mm"\n', 1)
    f = tmp_path / "gd.toml"
    f.write_text(text)
    with pytest.raises(ModelFileError, match=r"components\.mesh1\.r_P: unknown key for GearMesh from = 'gear_data'"):
        load_model(f)


def test_engine_cycle_keys_are_read_in_their_declared_units(tmp_path):
    text = (ROOT / "models" / "paper_idle.toml").read_text()
    f = tmp_path / "e.toml"
    f.write_text(text.replace('bore_m = "82 mm"', 'bore_m = "8.2 cm"', 1))
    assert load_model(f)[0].components["engine"].cycle.geometry.bore_m == pytest.approx(0.082, rel=1e-15)
    for old, new, pattern in (('n_orders = 16', 'n_orders = 500', r"engine\.n_orders = 500.*allowed \[1, 200\]"),
                              ('n_orders = 16', 'n_orders = 16.5', r"engine\.n_orders = 16\.5: must be an integer"),
                              ('fuel_mass_kg = 5.0e-6', 'fuel_mass_kg = 5.0e-6\nwiebe_m = "2 mm"',
                               r"engine\.wiebe_m: unit 'mm' is not compatible with '1'"),
                              ('fuel_mass_kg = 5.0e-6', 'fuel_mass_kg = 5.0e-6\ninclude_inertia = 1',
                               r"engine\.include_inertia = 1: must be true or false")):
        assert old in text
        f.write_text(text.replace(old, new, 1))
        with pytest.raises(ModelFileError, match=pattern):
            load_model(f)


def test_the_reference_lists_what_each_class_declares():
    from gearrattle.docs import components_document
    doc = components_document()
    assert "`s` [m]" in doc and "`torque` [N*m]" in doc and "Capability `balance`" in doc
    assert "| `wiebe_m` | 1 |" in doc and "| `pressure_csv` | - | - |" in doc
    for cls in COMPONENT_TYPES.values():
        for name in cls.constructors():
            assert f'`from = "{name}"`' in doc


# --------------------------------------------------------------------------- d_contact
def _pair(**mesh):
    base = dict(r_P=0.012, r_S=0.047, b=4e-5, k_p=1e8, Z=0.0138, R=0.0107, z_P=11, eps=2.2, eps_alpha=1.4, mu=0.0)
    return Model("pair", [PrescribedSpeed("drv", w0=78.5, w_c=39.3), GearMesh("mesh", **{**base, **mesh}),
                          Inertia("wheel", J=1.36e-3)],
                 [("drv.flange", "mesh.flange_a"), ("mesh.flange_b", "wheel.flange_a")])


def test_d_contact_is_structural_and_the_law_honours_the_value_it_was_built_with():
    assert GearMesh.PARAMS["d_contact"].structural
    off, on = assemble(_pair()), assemble(_pair(d_contact=2e3))
    assert "mesh.d_contact" not in off.param_names and "mesh.d_contact" not in on.param_names
    assert off.structure_key != on.structure_key
    b, rS = 4e-5, 0.047
    x = np.zeros(off.nx)
    x[off.state_names.index("mesh.phi_rel")] = (-b - 1e-7) / rS          # in contact on the drive flanks
    x[off.state_names.index("mesh.w_rel")] = -0.1 / rS                   # approaching at 0.1 m/s
    F = [s.outputs_at(0.0, x)[s.output_names.index("mesh.F")] for s in (off, on)]
    assert F[1] - F[0] == pytest.approx(2e3 * 0.1, rel=1e-6)
    with pytest.raises(ParameterError, match=r"mesh\.d_contact is a structural parameter"):
        off.checked_overrides(overrides={"mesh.d_contact": 2e3})


def test_no_runtime_parameter_of_a_mesh_is_left_out_of_its_law():
    s = assemble(_pair(d_contact=2e3))
    used = {x.name for e in [*s.rhs_exprs, *s.output_exprs] for x in e.free_symbols}
    assert [n for n in s.param_names if n.startswith("mesh.") and n not in used] == []
