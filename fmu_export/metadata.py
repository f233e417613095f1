"""The variables of an FMU's model description: names, causality, start values and units, in the
order of the model arrays.

Value references (all ``Real`` except the modes), one block after the other in the order of the
model arrays (:class:`FmuLayout`; the same numbers are compiled into the binary via ``fmu_layout.h``)::

    0          .. nx-1        states x            causality=local     variability=continuous initial=exact
    nx         .. 2nx-1       derivatives dx/dt   causality=local     variability=continuous initial=calculated
    2nx        .. +ny         outputs y           causality=output    variability=continuous initial=calculated
    2nx+ny     .. +nu         inputs u            causality=input     variability=continuous
    2nx+ny+nu  .. +np         parameters p        causality=parameter variability=fixed|tunable initial=exact
    then       .. +nm         modes (Integer)     causality=local     variability=discrete   initial=calculated

Metadata: :class:`FmuMetadata` or a dict ``{"states": [...], "outputs": [...], "inputs": [...],
"parameters": [...], "modes": [...], "model_name": ..., "description": ...}`` whose entries are
dicts with the field names of :class:`StateVar` / :class:`OutputVar` / :class:`InputVar` /
:class:`ParameterVar` / :class:`ModeVar`, or tuples in field order, e.g.
``("d", "rad", 0.0, "relative angle", "der(d)")`` for a state,
``("T_c", "N.m")`` for an output, ``("T_drive", "N.m", 0.0)`` for an input and
``("k", "N.m/rad", 2e4, "stiffness")`` for a parameter.  Lists must be in the order of the model
arrays x / y / u / p / mode and have the model's sizes (checked against the compiled model).

Units are written in the Modelica/FMI spelling (``"N.m"``, ``"kg.m2"``, ``"rad/s2"``,
:func:`fmi_unit`); their SI base units come from the project's one unit table
(:func:`gearrattle.components.units.si_base`).
"""
from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping, Sequence

from ..components.units import UnitError, si_base

__all__ = ["StateVar", "OutputVar", "InputVar", "ParameterVar", "ModeVar", "FmuMetadata", "FmuLayout",
           "fmi_unit", "from_fmi_unit", "base_unit", "check_name"]


def check_name(name: Any, what: str) -> str:
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what}: name must be a non-empty string, got {name!r}")
    if not name.isprintable():        # names must be exact in XML and C: refuse, never strip
        raise ValueError(f"{what}: name {name[:60]!r} contains a control or unprintable character")
    return name



def _check_float(v: Any, what: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: {v!r} is not a number") from None
    if not math.isfinite(f):
        raise ValueError(f"{what}: {v!r} is not finite")
    return f


@dataclass(frozen=True)
class _ValuedVar:
    """The fields every variable with a start value has, in the order tuples give them."""

    name: str
    unit: str = ""
    start: float = 0.0
    description: str = ""


@dataclass(frozen=True)
class StateVar(_ValuedVar):
    """A continuous state x[i]."""

    derivative: str | None = None       #: name of the derivative variable, default "der(<name>)"
    derivative_unit: str | None = None  #: default: unit + "/s"
    nominal: float | None = None        #: default: model atol[i] / default tolerance

    @property
    def derivative_name(self) -> str:
        return self.derivative or f"der({self.name})"

    @property
    def derivative_unit_name(self) -> str:
        if self.derivative_unit is not None:
            return self.derivative_unit
        return _time_derivative_unit(self.unit)


@dataclass(frozen=True)
class OutputVar:
    """A model output y[i] (gr_model.outputs)."""

    name: str
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class InputVar(_ValuedVar):
    """An input u[i]."""


@dataclass(frozen=True)
class ParameterVar(_ValuedVar):
    """A parameter p[i]; ``tunable`` ones may change during the simulation (event mode / between steps)."""

    tunable: bool = False


@dataclass(frozen=True)
class ModeVar:
    """A discrete mode mode[i] (exposed as a calculated Integer)."""

    name: str
    description: str = ""


def _coerce(cls, entry: Any, what: str):
    if isinstance(entry, cls):
        return entry
    names = [f.name for f in fields(cls)]
    if isinstance(entry, str):
        kw = {"name": entry}
    elif isinstance(entry, Mapping):
        kw = dict(entry)
        if "derivative_name" in kw and cls is StateVar:   # accepted alias
            kw["derivative"] = kw.pop("derivative_name")
        unknown = set(kw) - set(names)
        if unknown:
            raise ValueError(f"{what}: unknown field(s) {sorted(unknown)}; allowed: {names}")
    elif isinstance(entry, Sequence):
        if len(entry) > len(names):
            raise ValueError(f"{what}: too many fields in {entry!r} (fields: {names})")
        kw = dict(zip(names, entry))
    else:
        raise ValueError(f"{what}: cannot interpret {entry!r}")
    if "name" not in kw:
        raise ValueError(f"{what}: missing name")
    obj = cls(**kw)
    check_name(obj.name, what)
    for f in ("unit", "description"):
        if hasattr(obj, f) and not isinstance(getattr(obj, f), str):
            raise ValueError(f"{what} {obj.name!r}: {f} must be a string")
    if getattr(obj, "unit", ""):
        check_name(obj.unit, f"{what} {obj.name!r} unit")
    if hasattr(obj, "start"):
        object.__setattr__(obj, "start", _check_float(obj.start, f"{what} {obj.name!r} start"))
    if cls is StateVar:
        if obj.derivative is not None:
            check_name(obj.derivative, f"{what} {obj.name!r} derivative")
        if obj.nominal is not None:
            nom = _check_float(obj.nominal, f"{what} {obj.name!r} nominal")
            if nom <= 0:
                raise ValueError(f"{what} {obj.name!r}: nominal must be > 0")
            object.__setattr__(obj, "nominal", nom)
    if cls is ParameterVar:
        object.__setattr__(obj, "tunable", bool(obj.tunable))
    return obj


#: the variable lists of FmuMetadata: field, entry type, what a message calls an entry
_VARIABLE_LISTS = (("states", StateVar, "state"), ("outputs", OutputVar, "output"), ("inputs", InputVar, "input"),
                   ("parameters", ParameterVar, "parameter"), ("modes", ModeVar, "mode"))
_VARIABLE_KEYS = tuple(key for key, _, _ in _VARIABLE_LISTS)


@dataclass
class FmuMetadata:
    """Names, units, start values and descriptions of the model arrays, in array order."""

    states: list[StateVar] = field(default_factory=list)
    outputs: list[OutputVar] = field(default_factory=list)
    inputs: list[InputVar] = field(default_factory=list)
    parameters: list[ParameterVar] = field(default_factory=list)
    modes: list[ModeVar] = field(default_factory=list)  #: optional; default names "mode[i]"
    model_name: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        for key, cls, what in _VARIABLE_LISTS:
            setattr(self, key, [_coerce(cls, e, f"{what} {i}") for i, e in enumerate(getattr(self, key))])
        names = self.variable_names(len(self.modes))
        seen: set[str] = set()
        for n in names:
            if n in seen:
                raise ValueError(f"variable name {n!r} is used twice")
            seen.add(n)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FmuMetadata":
        allowed = {f.name for f in fields(cls)}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"metadata: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**{k: (list(v) if k in _VARIABLE_KEYS else v)
                      for k, v in d.items()})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def mode_vars(self, nm: int) -> list[ModeVar]:
        if self.modes and len(self.modes) != nm:
            raise ValueError(f"metadata has {len(self.modes)} modes, the model has {nm}")
        return self.modes or [ModeVar(f"mode[{i}]") for i in range(nm)]

    def variable_names(self, nm: int | None = None) -> list[str]:
        """All FMU variable names in value-reference order."""
        nm = len(self.modes) if nm is None else nm
        return ([s.name for s in self.states] + [s.derivative_name for s in self.states]
                + [o.name for o in self.outputs] + [i.name for i in self.inputs]
                + [p.name for p in self.parameters] + [m.name for m in self.mode_vars(nm)])


@dataclass(frozen=True)
class FmuLayout:
    """Value-reference blocks of an FMU with the given sizes (see the module docstring)."""

    nx: int
    ny: int
    nu: int
    np: int
    nm: int

    @property
    def vr_x(self) -> int: return 0
    @property
    def vr_dx(self) -> int: return self.nx
    @property
    def vr_y(self) -> int: return 2 * self.nx
    @property
    def vr_u(self) -> int: return 2 * self.nx + self.ny
    @property
    def vr_p(self) -> int: return 2 * self.nx + self.ny + self.nu
    @property
    def vr_mode(self) -> int: return 2 * self.nx + self.ny + self.nu + self.np
    @property
    def vr_end(self) -> int: return self.vr_mode + self.nm



# ----------------------------------------------------------------------------------------------
# units

def fmi_unit(unit: str) -> str:
    """gearrattle unit string ("N*m", "kg*m^2", "rad/s^2") -> Modelica/FMI style ("N.m", "kg.m2", "rad/s2")."""
    if not unit:
        return ""
    u = unit.replace(" ", "").replace("·", ".").replace("*", ".")
    u = re.sub(r"\^(-?\d+)", r"\1", u)
    return u


def from_fmi_unit(unit: str) -> str:
    """Modelica/FMI unit string ("N.m", "kg.m2") -> gearrattle's ("N*m", "kg*m^2"): the inverse of fmi_unit."""
    return re.sub(r"([A-Za-zµ)])(-?\d+)", r"\1^\2", unit.replace(".", "*"))


def base_unit(unit: str) -> tuple[float, dict[str, int]] | None:
    """(factor, {base unit: power}) of a unit for an FMI/SSP BaseUnit, or None if the unit table
    does not know it (the Unit is then written without its base units)."""
    try:
        return si_base(unit)
    except UnitError:
        return None


def _time_derivative_unit(unit: str) -> str:
    if not unit or unit == "1":
        return "1/s"
    m = re.match(r"^(.*)/s(\d*)$", unit)
    if m:
        n = int(m.group(2) or 1) + 1
        return f"{m.group(1)}/s{n}"
    return unit + "/s"

