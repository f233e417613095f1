"""The numeric form of an assembled System: what a compiled run needs, without sympy.

A warm start reads it from the cache instead of assembling (sympy takes seconds; this takes
milliseconds).  Two verified entries (system/cache.py), JSON only (never pickle or eval):

    numeric/<structure key>.json   the layout: names, units, roles, x0, atol, p0, u0, info, and the
                                   parameter table (every component's runtime parameters with
                                   their ranges, and its parameters fixed at assembly)
    models/<file key>.json         a model file's structure key, model name, presets and every
                                   file it read (sha256)

The file key covers the code version, the model file's path and bytes, the formulation and the
energy flag; the files a model read (pressure CSVs) are re-hashed on load, so an edited file
misses.  Evaluation (start state, outputs, modes, balance speeds) goes through an evaluator
registered by the compiled solver (:meth:`NumericSystem.register_evaluator`), else through the
symbolic System, assembled on first use (:attr:`NumericSystem.symbolic`); anything the numeric
form does not hold (rhs, jac, expressions) is taken from the symbolic one as well.

:meth:`SystemBase.configure` is the one place a preset and runtime overrides are checked and turned
into a parameter vector, from the parameter table (the same data warm or cold, so the same message).
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import numbers
from pathlib import Path

import numpy as np

from ..components.files import shown, shown_key
from .cache import _read_regular, read_verified, store_verified, writable_cache_dir
from ..components.errors import ParameterError, UnknownNameError

FORMAT = 4          # 4: presets as [name, values] pairs (file order); 3: the table lists unused parameters; 2: no ranges
#: Largest model file or referenced file the warm start reads [bytes]; a larger one takes the slow
#: path, whose own limits (components/files.py) give the message.
READ_BOUND = 64 << 20
_CODE_VERSION: str | None = None


def code_version() -> str:
    """Hash of the code that turns a model into equations (components, assembly, system) and of
    the sympy release; a change invalidates every cached C source and numeric form."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        h = hashlib.sha256(b"gearrattle code version 2")
        spec = importlib.util.find_spec("sympy")             # its release file, without importing it
        release = Path(spec.origin).parent / "release.py" if spec and spec.origin else None
        h.update(release.read_bytes() if release and release.is_file() else b"no sympy")
        root = Path(__file__).resolve().parent.parent
        for pkg in ("components", "assembly", "system"):
            for f in sorted((root / pkg).glob("*.py")):
                h.update(f.name.encode() + b"\0" + f.read_bytes())
        _CODE_VERSION = h.hexdigest()
    return _CODE_VERSION


class SystemBase:
    """Names, sizes, parameter handling and the C cache entry, shared by the symbolic System and
    its numeric form.  Subclasses evaluate: outputs_at, init_modes, _start_positions, _balance_speeds."""

    name: str
    structure_key: str | None

    # --- sizes and names -------------------------------------------------------------------
    nx = property(lambda self: len(self.state_names))
    np_ = property(lambda self: len(self.param_names))
    nu = property(lambda self: len(self.input_names))
    ny = property(lambda self: len(self.output_names))
    ng = property(lambda self: len(self.event_names))
    nm = property(lambda self: len(self.mode_names))

    def __repr__(self):
        return (f"<System {self.name}: {self.nx} states, {self.np_} parameters, {self.nu} inputs, "
                f"{self.ny} outputs, {self.ng} event indicators, {self.nm} modes>")

    def describe(self) -> str:
        lines = [repr(self), "states:"]
        lines += [f"  {n} [{u}] start={s:g} atol={a:g}" for n, u, s, a in
                  zip(self.state_names, self.state_units, self.x0, self.atol)]
        lines.append("parameters:")
        lines += [f"  {n} = {v:g} {u}  {d}" for n, v, u, d in zip(self.param_names, self.p0, self.param_units,
                                                                  self.param_docs)]
        lines.append(f"bodies: {', '.join(self.info['bodies'])}; roots: {', '.join(self.info['roots'])}; "
                     f"relative coordinates: {', '.join(self.info['tree_edges'])}")
        return "\n".join(lines)

    def index(self, kind: str, name: str) -> int:
        table = {"state": self.state_names, "param": self.param_names, "output": self.output_names,
                 "input": self.input_names, "event": self.event_names}[kind]
        try:
            return table.index(name)
        except ValueError:
            raise UnknownNameError(f"{self.name}: no {kind} named {name!r}") from None

    # --- parameters -------------------------------------------------------------------------
    def parameter_vector(self, overrides: dict | None = None, base=None) -> np.ndarray:
        """p0 with named overrides (SI), derived parameters (mean='balance') re-resolved."""
        p = np.array(self.p0 if base is None else base, dtype=float)
        for k, v in (overrides or {}).items():
            i = self.index("param", k)
            v = float(v)
            if not math.isfinite(v):
                raise ParameterError(f"{self.name}: parameter {k} = {v!r} must be finite")
            p[i] = v
        return self.resolve_parameters(p)

    def start_state(self, p=None) -> np.ndarray:
        """x0 for the parameter vector ``p`` (e.g. meshes resting on their drive flanks for the run's
        backlash); speed starts are those computed at assembly."""
        x = self.x0.copy()
        if p is None or not self.n_start:
            return x
        x[:self.n_start] = self._start_positions(p)
        return x

    def reference_state(self) -> np.ndarray:
        """x0 with every speed state at its reference (all bodies at w0 times their ratios)."""
        x = self.x0.copy()
        x[self.n_dof:2 * self.n_dof] = 0.0
        return x

    def resolve_parameters(self, p):
        """Set each balancing source's mean to the losses at the start state / its speed."""
        if not self.balance_names:
            return p
        p = np.array(p, dtype=float)
        for name in self.balance_names:
            p[self.index("param", f"{name}.mean")] = 0.0
        x_ref = self.reference_state()
        y = self.outputs_at(0.0, x_ref, p, self.u0, self.init_modes(0.0, x_ref, p))
        loss = y[self.index("output", "total.loss_power")]
        for name, w in zip(self.balance_names, self._balance_speeds(x_ref, p)):
            if w == 0:
                raise ParameterError(f"{self.name}: {name}.mean = 'balance' needs a non-zero start speed (w0)")
            p[self.index("param", f"{name}.mean")] = loss / w / len(self.balance_names)
        return p

    # --- configure: the one check of presets and runtime overrides --------------------------------
    parameter_table: dict = {}

    def configure(self, preset: str | None = None, overrides: dict | None = None, *, presets: dict | None = None,
                  source: str | None = None) -> np.ndarray:
        """The parameter vector of ``preset`` (one of ``presets``, {name: {parameter: SI value}}) with
        ``overrides`` on top, every name and value checked (:meth:`checked_overrides`)."""
        return self.parameter_vector(self.checked_overrides(preset, overrides, presets=presets, source=source))

    def checked_overrides(self, preset: str | None = None, overrides: dict | None = None, *,
                          presets: dict | None = None, source: str | None = None) -> dict[str, float]:
        """{parameter: SI value} of ``preset`` then ``overrides``.  An unknown preset or parameter, a
        parameter fixed at assembly (structural) and a value that is not a finite number inside the
        component's range each raise ParameterError: one line naming ``source`` (the model file;
        default the model's name), the component and the parameter."""
        where = source or self.name
        presets = presets or {}
        out: dict[str, float] = {}
        if preset is not None:
            if preset not in presets:
                _refuse(f"{where}: no preset {shown_key(preset)!r} (available: {', '.join(sorted(presets)) or 'none'})")
            # a preset may name a parameter that only another formulation uses: no refusal for that
            out.update({k: self._checked(k, v, where, in_preset=True) for k, v in presets[preset].items()})
        out.update({k: self._checked(k, v, where) for k, v in (overrides or {}).items()})
        return out

    def refusal(self, key, source: str | None = None, *, in_preset: bool = False) -> str | None:
        """Why ``key`` cannot be set at run time (one line), or None if it is a runtime parameter
        (one that no equation uses is refused too, except in a preset)."""
        if key in self.param_names:
            cname, _, par = key.partition(".")
            if in_preset or par not in self.parameter_table.get(cname, {}).get("unused", ()):
                return None
        return refusal(self.parameter_table, key, source or self.name, in_preset=in_preset)

    def _checked(self, key, value, where: str, *, in_preset: bool = False) -> float:
        why = self.refusal(key, where, in_preset=in_preset)
        if why is not None:
            _refuse(why)
        cname, _, par = key.partition(".")
        bounds = self.parameter_table.get(cname, {}).get("runtime", {}).get(par)
        unit = self.param_units[self.param_names.index(key)]
        return checked_value(key, value, where, unit, bounds)

    # --- the generated C, cached by structure key -----------------------------------------------
    @property
    def _c_cache_name(self) -> str:
        return f"csrc/{self.structure_key}.c"

    def _cached_c(self) -> str | None:
        """The cached C source of this system, if its entry is intact and states this system."""
        if not self.structure_key:
            return None
        data = read_verified(writable_cache_dir() / self._c_cache_name, self.structure_key)
        if data is None:
            return None
        text = data.decode("utf-8", errors="replace")
        return text if self._c_matches(text) else None

    def _c_matches(self, text: str) -> bool:
        """Whether C source states this system's content hash and sizes (a cache entry recorded
        under the right key may still hold another system's C)."""
        sizes = dict(NX=self.nx, NP=self.np_, NU=self.nu, NY=self.ny, NG=self.ng, NM=self.nm, NDOF=self.n_dof)
        return (f'    "{self.content_hash}",\n' in text
                and all(f"\n#define GR_{k} {v}\n" in text for k, v in sizes.items()))


# ---------------------------------------------------------------------------------------------
# The parameter table: what configure knows of each component (JSON, cached with the numeric form)
# ---------------------------------------------------------------------------------------------
def parameter_table(components, used: set[str] | None = None) -> dict:
    """{component: {"type": class name, "runtime": {parameter: [lo, hi, lo_open, hi_open]},
    "fixed": [parameters fixed at assembly], "unused": [runtime parameters no equation uses]}} of a
    model's components (None: unbounded).  The runtime ones are those of the parameter vector
    (``Component.runtime_parameters``); ``used``: the "component.parameter" names the assembled
    equations depend on (None: all)."""
    table = {}
    for c in components:
        runtime, fixed = {}, []
        for name, spec in c.PARAMS.items():
            if spec.structural or spec.kind is not float:
                fixed.append(name)
            else:
                runtime[name] = [_bound(spec.lo), _bound(spec.hi), bool(spec.lo_open), bool(spec.hi_open)]
        unused = [] if used is None else sorted(k for k in runtime if f"{c.name}.{k}" not in used)
        table[c.name] = {"type": type(c).__name__, "runtime": runtime, "fixed": fixed, "unused": unused}
    return table


def _bound(v):
    return float(v) if v is not None and math.isfinite(v) else None


def refusal(table: dict, key, where: str, *, in_preset: bool = False) -> str | None:
    """Why ``key`` is not a runtime parameter of the components in ``table`` (one line naming
    ``where``, the component and the parameter), None if it is one.  A runtime parameter that no
    equation uses is refused (setting it would silently change nothing), except in a preset."""
    text = shown_key(key)
    cname, _, par = key.partition(".") if isinstance(key, str) else ("", "", "")
    entry = table.get(cname)
    if entry is None:
        return f"{where}: no parameter {text!r}: no component {shown_key(cname)!r} (components: {', '.join(sorted(table))})"
    if par in entry["runtime"]:
        if in_preset or par not in entry.get("unused", ()):
            return None
        return (f"{where}: {text} has no effect in this model: no equation of {entry['type']} {cname} uses it "
                f"(it belongs to another formulation or setting of the component; see gearrattle components)")
    if par in entry["fixed"]:
        hint = " (or choose the clutch law with the formulation option)" if par == "formulation" else ""
        return (f"{where}: {text} is a structural parameter of {entry['type']} (it changes the equations, fixed at "
                f"assembly; only runtime parameters can be set per run): change {par} in the "
                f"[components.{cname}] table of the model file{hint}")
    return (f"{where}: {text}: {entry['type']} has no parameter {shown_key(par)!r} (runtime: "
            f"{', '.join(sorted(entry['runtime'])) or 'none'}); a model-file key such as a from = \"gear_data\" key is "
            f"changed in the [components.{cname}] table of the model file")


def checked_value(key: str, value, where: str, unit: str, bounds=None) -> float:
    """``value`` as a float if it is a finite number inside ``bounds`` ([lo, hi, lo_open, hi_open],
    None unbounded); else ParameterError (one line naming ``where`` and ``key``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        _refuse(f"{where}: {key} = {shown(value)}: must be a number [{unit}]")
    v = float(value)
    if not math.isfinite(v):
        _refuse(f"{where}: {key} = {v!r}: must be finite")
    if bounds is not None:
        lo, hi, lo_open, hi_open = bounds
        if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and (v > hi or (hi_open and v == hi))):
            _refuse(f"{where}: {key} = {v!r} {unit}: out of range, allowed {_range_text(bounds)}")
    return v


def _range_text(bounds) -> str:
    lo, hi, lo_open, hi_open = bounds
    return (f"{'(' if lo_open or lo is None else '['}{'-inf' if lo is None else repr(lo)}, "
            f"{'inf' if hi is None else repr(hi)}{')' if hi_open or hi is None else ']'}")


def _refuse(message: str):
    raise ParameterError(message)


def _valid_table(table) -> bool:
    """A parameter table of the shape :func:`parameter_table` makes."""
    def bounds(b):
        return (isinstance(b, list) and len(b) == 4 and all(v is None or isinstance(v, (int, float)) for v in b[:2])
                and all(isinstance(v, bool) for v in b[2:]))
    return isinstance(table, dict) and all(
        isinstance(e, dict) and isinstance(e.get("type"), str) and isinstance(e.get("runtime"), dict)
        and all(isinstance(k, str) and bounds(b) for k, b in e["runtime"].items())
        and isinstance(e.get("fixed"), list) and all(isinstance(k, str) for k in e["fixed"]) for e in table.values())


# ---------------------------------------------------------------------------------------------
# The numeric form
# ---------------------------------------------------------------------------------------------
_LISTS = ("state_names", "state_units", "param_names", "param_units", "param_docs", "input_names", "input_units",
          "output_names", "output_units", "event_names", "mode_names", "balance_names")
_ARRAYS = ("x0", "atol", "p0", "u0")


def numeric_record(system) -> dict:
    """The JSON-able numeric form of an assembled System."""
    rec = {"format": FORMAT, "name": system.name, "structure_key": system.structure_key,
           "n_dof": int(system.n_dof), "n_start": int(system.n_start),
           "state_roles": [list(r) for r in system.state_roles], "info": system.info,
           "parameter_table": system.parameter_table}
    rec.update({k: [str(v) for v in getattr(system, k)] for k in _LISTS})
    rec.update({k: [float(v) for v in getattr(system, k)] for k in _ARRAYS})
    return rec


def _valid(rec, key: str) -> bool:
    """A record of the expected shape for ``key`` (a verified entry may still be a foreign one)."""
    try:
        sizes = {"x0": len(rec["state_names"]), "atol": len(rec["state_names"]), "p0": len(rec["param_names"]),
                 "u0": len(rec["input_names"])}
        return (rec.get("format") == FORMAT and rec.get("structure_key") == key and isinstance(rec["name"], str)
                and all(isinstance(rec[k], list) and all(isinstance(v, str) for v in rec[k]) for k in _LISTS)
                and all(isinstance(rec[k], list) and len(rec[k]) == n
                        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in rec[k])
                        for k, n in sizes.items())
                and len(rec["state_roles"]) == sizes["x0"] and isinstance(rec["info"], dict)
                and _valid_table(rec.get("parameter_table"))
                and 0 <= 2 * rec["n_dof"] <= sizes["x0"] and 0 <= rec["n_start"] <= sizes["x0"])
    except (KeyError, TypeError):
        return False


class NumericSystem(SystemBase):
    """An assembled system's numeric form (see the module docstring).  ``loader()`` assembles the
    symbolic System when something needs it; ``symbolic`` may hand it over when it is at hand."""

    _evaluator_factories: list = []

    def __init__(self, record: dict, loader=None, symbolic=None):
        self.name = record["name"]
        self.structure_key = record["structure_key"]
        self.n_dof = int(record["n_dof"])
        self.n_start = int(record["n_start"])
        self.state_roles = [tuple(r) for r in record["state_roles"]]
        for k in _LISTS:
            setattr(self, k, list(record[k]))
        for k in _ARRAYS:
            setattr(self, k, np.array(record[k], dtype=float))
        self.info = record["info"]
        self.parameter_table = record["parameter_table"]
        self._loader = loader
        self._symbolic = symbolic
        self._evaluator = None

    content_hash = property(lambda self: self.structure_key)

    def __getstate__(self):
        # for a worker process: the compiled evaluator (ctypes) and the symbolic form are rebuilt there
        return {**self.__dict__, "_evaluator": None, "_symbolic": None}

    @classmethod
    def from_system(cls, system, loader=None) -> "NumericSystem":
        """The numeric form of ``system`` (which stays at hand as its symbolic form)."""
        return cls(json.loads(json.dumps(numeric_record(system))), loader, symbolic=system)

    @classmethod
    def load(cls, key: str, loader=None) -> "NumericSystem | None":
        """The cached numeric form of structure ``key``; None if it is missing or damaged."""
        rec = _load_json(f"numeric/{key}.json", key)
        return cls(rec, loader) if rec is not None and _valid(rec, key) else None

    def store(self) -> None:
        _store_json(f"numeric/{self.structure_key}.json", numeric_record(self), self.structure_key)

    # --- the symbolic form, on first use -------------------------------------------------------
    @property
    def symbolic(self):
        """The symbolic System (assembled on first use), checked to be this system's."""
        if self._symbolic is None:
            if self._loader is None:
                raise RuntimeError(f"{self.name}: the symbolic system is not available (no model to assemble)")
            sym = self._loader()
            if sym.structure_key != self.structure_key or numeric_record(sym)["state_names"] != self.state_names:
                raise RuntimeError(f"{self.name}: the assembled system does not match its cached numeric form")
            self._symbolic = sym
        return self._symbolic

    def __getattr__(self, name):
        # only what the numeric form does not hold (rhs, jac, expressions, ...); never private names
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.symbolic, name)

    # --- evaluation: the compiled library when one is registered and usable, else sympy ----------
    @classmethod
    def register_evaluator(cls, factory) -> None:
        """``factory(system)`` -> an object with outputs(t, x, p, u, mode), init_modes(t, x, p, u),
        start_positions(p) and balance_speeds(x, p, u), or None where it cannot serve."""
        if factory not in cls._evaluator_factories:
            cls._evaluator_factories.append(factory)

    def _numeric(self):
        if self._evaluator is None:
            self._evaluator = next((e for e in (f(self) for f in self._evaluator_factories) if e is not None),
                                   False)
        return self._evaluator or None

    def outputs_at(self, t, x, p=None, u=None, mode=None) -> np.ndarray:
        ev = self._numeric()
        if ev is None:
            return self.symbolic.outputs_at(t, x, p, u, mode)
        p = self.p0 if p is None else p
        u = self.u0 if u is None else u
        return ev.outputs(t, x, p, u, self.init_modes(t, x, p, u) if mode is None else mode)

    def init_modes(self, t, x, p=None, u=None) -> list[int]:
        ev = self._numeric()
        if ev is None:
            return self.symbolic.init_modes(t, x, p, u)
        return [int(m) for m in ev.init_modes(t, x, self.p0 if p is None else p, self.u0 if u is None else u)]

    def _start_positions(self, p):
        ev = self._numeric()
        return ev.start_positions(p) if ev is not None else self.symbolic._start_positions(p)

    def _balance_speeds(self, x, p):
        ev = self._numeric()
        return ev.balance_speeds(x, p, self.u0) if ev is not None else self.symbolic._balance_speeds(x, p)

    # --- the generated C -------------------------------------------------------------------------
    @property
    def c_source(self) -> str:
        return self._cached_c() or self.symbolic.c_source

    def forget_c_source(self) -> None:
        from .cache import discard
        self.symbolic.forget_c_source() if self._symbolic is not None else discard(
            writable_cache_dir() / self._c_cache_name)


# ---------------------------------------------------------------------------------------------
# JSON entries and the model-file index
# ---------------------------------------------------------------------------------------------
def _load_json(relpath: str, key: str):
    data = read_verified(writable_cache_dir() / relpath, key)
    if data is None:
        return None
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeError, ValueError, RecursionError):
        return None


def _store_json(relpath: str, obj, key: str) -> None:
    store_verified(relpath, json.dumps(obj, sort_keys=True, allow_nan=False).encode("utf-8"), key)


def file_key(path, data: bytes, formulation, energy: bool) -> str:
    """Identifies what a model file assembles to: code version, path, bytes and options."""
    h = hashlib.sha256(code_version().encode())
    h.update(repr(("model file", str(path), formulation, bool(energy), len(data))).encode())
    h.update(data)
    return h.hexdigest()


def read_file(path) -> bytes | None:
    """A regular file's bytes for the warm start (None: anything else, the slow path decides)."""
    return _read_regular(Path(path), READ_BOUND)


def model_entry(path, formulation, energy: bool, *, data: bytes | None = None,
                inputs: dict | None = None) -> dict | None:
    """The cached entry of a model file (see the module docstring), if the file and every file it
    read are unchanged; None otherwise.  ``data``: the model file's bytes as the caller has them
    (default: read at ``path``); ``inputs``: {path: sha256} of the files the caller vouches for
    (default: every file the entry records is read again and hashed)."""
    data = read_file(path) if data is None else data
    if data is None:
        return None
    key = file_key(path, data, formulation, energy)
    entry = _load_json(f"models/{key}.json", key)
    try:
        if entry is None or entry.get("format") != FORMAT or entry.get("file_key") != key:
            return None
        for read, digest in entry["reads"].items():
            if inputs is not None:
                if inputs.get(read) != digest:
                    return None
                continue
            content = read_file(read)
            if content is None or hashlib.sha256(content).hexdigest() != digest:
                return None
        presets = dict(entry["presets"])      # [name, values] pairs: the file's order survives sort_keys
        if not (isinstance(entry["structure_key"], str)
                and all(isinstance(k, str) and isinstance(v, dict) for k, v in presets.items())):
            return None
        entry["presets"] = presets
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    return entry


def store_model_entry(path, formulation, energy: bool, *, data: bytes, structure_key: str, model_name: str,
                      presets: dict, reads: dict) -> None:
    """Record what the model file at ``path`` (with ``data``, as read) assembled to; ``reads``:
    {path: sha256} of every file it read."""
    key = file_key(path, data, formulation, energy)
    _store_json(f"models/{key}.json", {"format": FORMAT, "file_key": key, "structure_key": structure_key,
                                        "model_name": model_name, "presets": list(presets.items()), "reads": reads}, key)
