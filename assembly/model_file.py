"""Declarative model files (TOML): components with parameters and units, connections, presets.

    [model]
    name = "paper_idle"
    connections = [["engine.flange", "flywheel.flange_a"], ...]
    [experiment]                # t_end, sample_rate, speed, transient
    [analysis]                  # reference = "flywheel", meshes = ["mesh1", "mesh2"]
    [components.flywheel]
    type = "Inertia"
    J = "0.1 kg*m^2"            # a number is SI; a string "value unit" is converted once, here
    [components.mesh1]
    type = "GearMesh"
    from = "gear_data"          # build with GearMesh.from_gear_data (Table 2 style data)
    [presets.starved]           # runtime parameter overrides, no re-assembly
    "mesh1.mu" = "0.004 Pa*s"

Every problem is reported as one :class:`ModelFileError` line naming the file and the key.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

from ..components import COMPONENT_TYPES
from ..components.base import ParameterError
from ..components.files import MODEL_FILE_LIMIT, FileReadError, read_bounded, shown, shown_key
from ..components.gear_mesh import GearMesh
from ..components.harmonic_torque import MAX_ORDERS
from ..components.units import UnitError, to_si
from .model import Model, ModelError


class ModelFileError(ValueError):
    """A problem in a model file; str() is one line: 'file: key: problem'."""


#: SI units of the keys of GearMesh.from_gear_data
GEAR_DATA_UNITS = {
    "z_P": "1", "z_S": "1", "pressure_angle": "rad", "helix_angle": "rad", "face_width_P": "m",
    "face_width_S": "m", "eps_alpha": "1", "eps": "1", "backlash": "m", "pitch_radius_P": "m",
    "pitch_radius_S": "m", "module": "m", "addendum": "m", "tooth_height": "m", "c_gamma": "N/m^2", "C_a": "1", "k_p": "N/m",
}
_INT_KEYS = {"z_P", "z_S"}
#: keys of a component table that name a file the model reads, relative to the model file
FILE_KEYS = ("pressure_csv",)
_EXPERIMENT_UNITS = {"t_end": "s", "sample_rate": "Hz", "speed": "rad/s", "transient": "s", "window": "s"}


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
    ctor = table.pop("from", None)
    if ctor is not None and not isinstance(ctor, str):
        raise ModelFileError(f"{where}.from: must be a string, got {shown(ctor)}")
    kwargs = {}
    if ctor == "gear_data" and cls is GearMesh:
        units = dict(GEAR_DATA_UNITS)
        units.update({k: s.unit for k, s in cls.PARAMS.items() if k not in units})
        for k, v in table.items():
            if k not in units:
                raise ModelFileError(f"{where}.{shown_key(k)}: unknown gear-data key (known: {', '.join(sorted(units))})")
            val = parse_value(v, units[k], f"{where}.{k}")
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ModelFileError(f"{where}.{k}: must be a finite number [{units[k]}], got {shown(v)}")
            if k in _INT_KEYS:
                if not isinstance(val, (int, float)) or val != int(val):
                    raise ModelFileError(f"{where}.{k}: must be an integer, got {shown(v)}")
                val = int(val)
            kwargs[k] = val
        required = {"z_P", "z_S", "pressure_angle", "face_width_P", "face_width_S", "eps_alpha", "eps", "backlash"}
        missing = required - set(kwargs)
        if missing:
            raise ModelFileError(f"{where}: missing gear-data key(s) {', '.join(sorted(missing))}")
        return GearMesh.from_gear_data(cname, **kwargs)
    if ctor == "engine_cycle" and cls.__name__ == "HarmonicTorque":
        for k, v in table.items():
            if k in (*FILE_KEYS, "pressure_unit"):
                if not isinstance(v, str):
                    raise ModelFileError(f"{where}.{k}: must be a string")
                kwargs[k] = str(Path(base_dir) / v) if k in FILE_KEYS else v
            elif k == "mean":
                kwargs[k] = v if v == "balance" else parse_value(v, "N*m", f"{where}.{k}")
            else:
                unit = {"speed_rpm": "rpm", "n_orders": "", "firing_tdc_deg": "deg"}.get(k) or next(
                    (u for suf, u in (("_m", "m"), ("_kg", "kg"), ("_Pa", "Pa"), ("_deg", "deg"), ("_m2", "m^2"))
                     if k.endswith(suf)), "")
                val = parse_value(v, unit, f"{where}.{shown_key(k)}")
                if k == "include_inertia":
                    if not isinstance(v, bool):
                        raise ModelFileError(f"{where}.{k}: must be true or false")
                    val = v
                elif isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                    raise ModelFileError(f"{where}.{k}: must be a finite number, got {shown(v)}")
                elif k == "n_orders" and not 1 <= val <= MAX_ORDERS:
                    raise ModelFileError(f"{where}.n_orders = {shown(v)}: must be within [1, {MAX_ORDERS}]")
                kwargs[k] = val
        return cls.from_engine_cycle(cname, **kwargs)
    if ctor is not None:
        raise ModelFileError(f"{where}.from: unknown constructor {shown(ctor)} for {ctype}")
    for k, v in table.items():
        spec = cls.PARAMS.get(k)
        if spec is None:
            raise ModelFileError(f"{where}.{shown_key(k)}: unknown parameter for {ctype} (known: {', '.join(cls.PARAMS)})")
        if spec.kind is str or (k == "mean" and v == "balance"):
            kwargs[k] = v
        else:
            kwargs[k] = parse_value(v, "" if spec.kind is int else spec.unit, f"{where}.{k}")
    return cls(cname, **kwargs)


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
    """[(where, path)] of the files a model file's text refers to (``FILE_KEYS`` of its components),
    resolved against the model file's directory; [] if the text is not a model file (the sweep
    runner also runs other case functions on other files)."""
    try:
        comps = tomllib.loads(text).get("components")
    except (tomllib.TOMLDecodeError, RecursionError):
        return []
    out = []
    for cname, table in (comps.items() if isinstance(comps, dict) else ()):
        for k in FILE_KEYS:
            v = table.get(k) if isinstance(table, dict) else None
            if isinstance(v, str):
                out.append((f"components.{shown_key(cname)}.{k}", Path(fname).parent / v))
    return out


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
        model.experiment[k] = float(val)
    ana = data.get("analysis", {})
    if not isinstance(ana, dict):
        raise ModelFileError("analysis: must be a table")
    for k, v in ana.items():
        if k == "reference":
            if not isinstance(v, str) or v not in model.components:
                raise ModelFileError(f"analysis.reference: no component named {shown(v)}")
        elif k == "meshes":
            if not isinstance(v, list) or not all(isinstance(m, str) and isinstance(model.components.get(m), GearMesh)
                                                 for m in v):
                raise ModelFileError(f"analysis.meshes: must list GearMesh component names, got {shown(v)}")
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
