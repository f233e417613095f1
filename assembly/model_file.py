"""Declarative model files (TOML): components with parameters and units, connections, presets.

    [model]
    name = "paper_idle"
    connections = [["engine.flange", "flywheel.flange_a"], ...]
    [experiment]                # t_end, sample_rate, speed, transient, speed_atol, mesh_speed_atol, friction_runtime
    [analysis]                  # reference = "flywheel", meshes = ["mesh1", "mesh2"]
    [components.flywheel]
    type = "Inertia"
    J = "0.1 kg*m^2"            # a number is SI; a string "value unit" is converted once, here
    [components.mesh1]
    type = "GearMesh"
    from = "gear_data"          # an alternate constructor the class declares (Component.constructors)
    [presets.starved]           # runtime parameter overrides, no re-assembly
    "mesh1.mu" = "0.004 Pa*s"

Every problem is reported as one :class:`ModelFileError` line naming the file and the key.
"""
from __future__ import annotations

import hashlib
import inspect
import math
import tomllib
import weakref
from pathlib import Path

from ..components import COMPONENT_TYPES
from ..components.base import ParameterError
from ..components.files import MODEL_FILE_LIMIT, FileReadError, note_read, read_bounded, shown, shown_key
from ..components.units import UnitError, to_si
from .model import Model, ModelError
from ..components.errors import UserError


class ModelFileError(UserError):
    """A problem in a model file; str() is one line: 'file: key: problem'."""


_EXPERIMENT_UNITS = {"t_end": "s", "sample_rate": "Hz", "speed": "rad/s", "transient": "s", "window": "s",
                     "speed_atol": "rad/s", "mesh_speed_atol": "rad/s", "friction_runtime": "1"}


def parse_value(value, si_unit: str, where: str):
    """A number (SI), a string 'value unit', a {value, unit} table, or a list of those."""
    try:
        if isinstance(value, bool):
            raise ModelFileError(f"{where}: expected a number, got {shown(value)}")
        if isinstance(value, (int, float)):
            return value
        if isinstance(value, list):
            return [parse_value(v, si_unit, f"{where}[{i}]") for i, v in enumerate(value)]
        if isinstance(value, dict):
            if set(value) - {"value", "unit"} or "value" not in value:
                raise ModelFileError(f"{where}: a table value needs exactly 'value' and optionally 'unit'")
            v, unit = value["value"], value.get("unit", si_unit)
            if isinstance(v, list):
                return [_convert(x, unit, si_unit, where) for x in v]
            return _convert(v, unit, si_unit, where)
        if isinstance(value, str):
            parts = value.strip().split(None, 1)
            try:
                number = float(parts[0])
            except (ValueError, IndexError):
                return value                      # a non-numeric string (a choice, e.g. 'smooth')
            return _convert(number, parts[1] if len(parts) > 1 else si_unit, si_unit, where)
    except UnitError as e:
        raise ModelFileError(f"{where}: {e}") from None
    raise ModelFileError(f"{where}: cannot read value {shown(value)}")


def _convert(v, unit, si_unit, where):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ModelFileError(f"{where}: expected a number, got {shown(v)}")
    if not si_unit:
        return v
    return to_si(v, unit, si_unit)


def _build_component(cname, table, where, base_dir="."):
    if not isinstance(table, dict):
        raise ModelFileError(f"{where}: must be a table with at least 'type'")
    table = dict(table)
    ctype = table.pop("type", None)
    if ctype is None:
        raise ModelFileError(f"{where}.type: missing (one of {', '.join(COMPONENT_TYPES)})")
    if not isinstance(ctype, str):
        raise ModelFileError(f"{where}.type: must be a string naming a component type, got {shown(ctype)}")
    cls = COMPONENT_TYPES.get(ctype)
    if cls is None:
        raise ModelFileError(f"{where}.type: unknown component type {shown(ctype)} (known: {', '.join(COMPONENT_TYPES)})")
    _note_class_sources(cls)
    ctor = table.pop("from", None)
    if ctor is not None:
        return _from_constructor(cls, ctype, ctor, cname, table, where, base_dir)
    kwargs = {}
    for k, v in table.items():
        spec = cls.PARAMS.get(k)
        if spec is None:
            raise ModelFileError(f"{where}.{shown_key(k)}: unknown parameter for {ctype} (known: {', '.join(cls.PARAMS)})")
        if spec.kind is str or _is_word(spec, v):
            kwargs[k] = v
        else:
            kwargs[k] = parse_value(v, "" if spec.kind is int else spec.unit, f"{where}.{k}")
    return cls(cname, **kwargs)


#: the folder of the shipped component modules: the code version covers their files
_COMPONENTS = Path(__file__).resolve().parent.parent / "components"
#: component class from outside gearrattle -> {source file: sha256 hex} when the loader first saw it
_SOURCES_SEEN: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _note_class_sources(cls) -> None:
    """Count the source files of a registered component class from outside gearrattle as files
    the model read, so that a warm start re-checks them (an edited law is not served from the
    cache).  The digests are those of the files when this class object was first seen: a file
    edited since, but not re-imported, does not match the law in memory and keeps starts cold."""
    if cls not in _SOURCES_SEEN:
        _SOURCES_SEEN[cls] = _outside_sources(cls)
    for path, digest in _SOURCES_SEEN[cls].items():
        note_read(path, digest)


def _outside_sources(cls) -> dict[str, str]:
    out = {}
    for klass in cls.__mro__[:-1]:
        try:
            path = inspect.getsourcefile(klass)
            if path is not None and Path(path).resolve().parent != _COMPONENTS:
                out[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        except (TypeError, OSError):          # no source file: its system is not cached on disk
            continue
    return out


def _constructor(cls, ctype: str, name, where: str):
    """The alternate constructor ``name`` (a model file's ``from``) that ``cls`` declares."""
    known = cls.constructors()
    if not isinstance(name, str):
        raise ModelFileError(f"{where}.from: must be a string, got {shown(name)}")
    if name not in known:
        raise ModelFileError(f"{where}.from: unknown constructor {shown(name)} for {ctype} "
                             f"(known: {', '.join(known) or 'none'})")
    return known[name]


def _from_constructor(cls, ctype: str, name, cname: str, table: dict, where: str, base_dir):
    """The component built by the class's constructor ``name`` from the keys of its table, each
    read as the constructor's declaration says (unit, kind); a key it does not declare, or a
    missing required one, is a ModelFileError naming it."""
    ctor = _constructor(cls, ctype, name, where)
    specs = ctor.specs(cls)
    kwargs = {}
    for k, v in table.items():
        spec = specs.get(k)
        if spec is None:
            raise ModelFileError(f"{where}.{shown_key(k)}: unknown key for {ctype} from = {name!r} "
                                 f"(known: {', '.join(sorted(specs))})")
        kwargs[k] = _key_value(spec, k, v, where, base_dir)
    missing = sorted(set(ctor.required) - set(kwargs))
    if missing:
        raise ModelFileError(f"{where}: missing key(s) {', '.join(missing)} for {ctype} from = {name!r}")
    return ctor.build(cls, cname, **kwargs)


def _is_word(spec, v) -> bool:
    """Whether ``v`` is one of the strings ``spec`` takes in place of a number (mean = "balance")."""
    return isinstance(v, str) and v in spec.words


def _key_value(spec, key: str, v, where: str, base_dir):
    """A constructor key's value as its spec declares it: converted to its unit and checked
    (ParameterError naming ``where.key``); a file path resolved against the model's folder."""
    if _is_word(spec, v):
        return v
    if spec.kind not in (str, bool, Path):
        v = parse_value(v, spec.unit, f"{where}.{key}")
    v = spec.check(where, key, v)
    return str(Path(base_dir) / v) if spec.kind is Path else v


def load_model(path) -> tuple[Model, dict]:
    """Read a model file. Returns the declared Model and its presets {name: {param: SI value}}.

    Only a regular file of at most :data:`~gearrattle.components.files.MODEL_FILE_LIMIT` bytes
    is read (a FIFO or device is refused, not waited on)."""
    fname = str(path)
    try:
        raw = read_bounded(path, MODEL_FILE_LIMIT, "model file")
    except FileReadError as e:
        raise ModelFileError(str(e)) from None
    except OSError as e:
        raise ModelFileError(f"{fname}: cannot read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeError as e:
        raise ModelFileError(f"{fname}: not valid UTF-8 text ({e.reason} at byte {e.start})") from None
    return parse_model(text, fname)


def parse_model(text: str, fname: str) -> tuple[Model, dict]:
    """The Model and presets of a model file's text; ``fname`` names it in messages and is where
    relative references (``pressure_csv``) resolve."""
    data = _toml(text, fname)
    try:
        return _from_dict(data, fname)
    except (ParameterError, ModelError, ModelFileError) as e:
        raise ModelFileError(_printable(f"{fname}: {e}")) from None
    except RecursionError:
        raise ModelFileError(f"{fname}: structure nested too deeply") from None


def _toml(text: str, fname: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ModelFileError(f"{fname}: TOML syntax error: {e}") from None
    except RecursionError:  # tomllib recurses once per nesting level of arrays and inline tables
        raise ModelFileError(f"{fname}: TOML nested too deeply") from None



def referenced_files(text: str, fname: str) -> list[tuple[str, Path]]:
    """[(where, path)] of the files a model file's text refers to (its components' keys of kind
    Path), resolved against the model file's directory; [] if the text is not a model file (the
    sweep runner also runs other case functions on other files)."""
    try:
        comps = tomllib.loads(text).get("components")
    except (tomllib.TOMLDecodeError, RecursionError):
        return []
    out = []
    for cname, table in (comps.items() if isinstance(comps, dict) else ()):
        for k, v in (table.items() if isinstance(table, dict) else ()):
            if isinstance(v, str) and getattr(_table_specs(table).get(k), "kind", None) is Path:
                out.append((f"components.{shown_key(cname)}.{k}", Path(fname).parent / v))
    return out


def _table_specs(table: dict) -> dict:
    """The specs of the keys a component table may give (by its type and ``from``); {} if unknown."""
    cls = COMPONENT_TYPES.get(table.get("type")) if isinstance(table.get("type"), str) else None
    if cls is None:
        return {}
    ctor = cls.constructors().get(table.get("from")) if isinstance(table.get("from"), str) else None
    return ctor.specs(cls) if ctor is not None else dict(cls.PARAMS)


def _printable(msg: str, limit: int = 500) -> str:
    """Backstop for messages built elsewhere: control characters escaped, length bounded."""
    msg = "".join(c if c.isprintable() else repr(c)[1:-1] for c in msg[:4 * limit])
    return msg if len(msg) <= limit else msg[:limit - 3] + "..."


def _from_dict(data: dict, fname: str):
    known = {"model", "experiment", "analysis", "components", "presets"}
    extra = set(data) - known
    if extra:
        raise ModelFileError(f"{shown_key(sorted(extra)[0])}: unknown top-level key (known: {', '.join(sorted(known))})")
    head = data.get("model", {})
    if not isinstance(head, dict):
        raise ModelFileError("model: must be a table")
    for k in set(head) - {"name", "description", "connections"}:
        raise ModelFileError(f"model.{shown_key(k)}: unknown key (known: name, description, connections)")
    name = head.get("name", Path(fname).stem)
    if not isinstance(name, str):
        raise ModelFileError("model.name: must be a string")
    model = Model(name)
    model.source = fname
    comps = data.get("components")
    if not isinstance(comps, dict) or not comps:
        raise ModelFileError("components: the model needs a [components.<name>] table per component")
    for cname, table in comps.items():
        model.add(_build_component(cname, table, f"components.{shown_key(cname)}", Path(fname).parent))
    conns = head.get("connections", [])
    if not isinstance(conns, list):
        raise ModelFileError("model.connections: must be a list of [\"comp.port\", \"comp.port\"] pairs")
    for i, c in enumerate(conns):
        if not (isinstance(c, list) and len(c) == 2 and all(isinstance(s, str) for s in c)):
            raise ModelFileError(f"model.connections[{i}]: must be a pair of \"component.port\" strings, got {shown(c)}")
        try:
            model.connect(c[0], c[1])
        except ModelError as e:
            raise ModelFileError(f"model.connections[{i}]: {str(e).split(': ', 1)[-1]}") from None
    exp = data.get("experiment", {})
    if not isinstance(exp, dict):
        raise ModelFileError("experiment: must be a table")
    for k, v in exp.items():
        if k not in _EXPERIMENT_UNITS:
            raise ModelFileError(f"experiment.{shown_key(k)}: unknown key (known: {', '.join(_EXPERIMENT_UNITS)})")
        val = parse_value(v, _EXPERIMENT_UNITS[k], f"experiment.{k}")
        if not isinstance(val, (int, float)) or not math.isfinite(val) or val < 0 or (k != "speed" and k != "transient" and val == 0):
            raise ModelFileError(f"experiment.{k}: must be a positive number, got {shown(v)}")
        if k == "friction_runtime" and val != int(val):
            raise ModelFileError(f"experiment.{k}: must be a whole number of friction elements, got {shown(v)}")
        model.experiment[k] = float(val)
    ana = data.get("analysis", {})
    if not isinstance(ana, dict):
        raise ModelFileError("analysis: must be a table")
    for k, v in ana.items():
        if k == "reference":
            if not isinstance(v, str) or v not in model.components:
                raise ModelFileError(f"analysis.reference: no component named {shown(v)}")
            if "a" not in type(model.components[v]).output_units():       # the G.I. divides by its rms
                bodies = ", ".join(n for n, c in COMPONENT_TYPES.items() if "a" in c.output_units())
                raise ModelFileError(f"analysis.reference: {v!r} has no acceleration output 'a': name a rigid body "
                                     f"(a component of type {bodies})")
        elif k == "meshes":
            if not isinstance(v, list) or not all(isinstance(m, str) and "mesh" in getattr(
                    model.components.get(m), "CAPABILITIES", ()) for m in v):
                kinds = ", ".join(n for n, c in COMPONENT_TYPES.items() if "mesh" in c.CAPABILITIES)
                raise ModelFileError(f"analysis.meshes: must list gear meshes (components of type {kinds}), got {shown(v)}")
        else:
            raise ModelFileError(f"analysis.{shown_key(k)}: unknown key (known: reference, meshes)")
        model.analysis[k] = v
    presets = {}
    raw = data.get("presets", {})
    if not isinstance(raw, dict):
        raise ModelFileError("presets: must be a table of tables")
    for pname, table in raw.items():
        if not isinstance(table, dict):
            raise ModelFileError(f"presets.{shown_key(pname)}: must be a table of \"component.parameter\" = value")
        presets[pname] = {}
        for key, v in table.items():
            cname, _, par = key.partition(".")
            comp = model.components.get(cname)
            spec = comp.PARAMS.get(par) if comp is not None else None
            if spec is None or spec.structural or spec.kind is not float:
                raise ModelFileError(f"presets.{shown_key(pname)}.{shown_key(key)}: not a runtime parameter of the model")
            val = parse_value(v, spec.unit, f"presets.{shown_key(pname)}.{shown_key(key)}")
            if not isinstance(val, (int, float)):
                raise ModelFileError(f"presets.{shown_key(pname)}.{shown_key(key)}: must be a number")
            try:
                spec.check(cname, par, val)
            except ParameterError as e:
                raise ModelFileError(f"presets.{shown_key(pname)}.{shown_key(key)}: {e}") from None
            presets[pname][key] = float(val)
    return model, presets
