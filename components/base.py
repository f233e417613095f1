"""Ports, parameters and the partial base classes of every component.

Sign convention (Modelica.Mechanics.Rotational): a flange carries an angle ``phi`` (potential)
and a torque ``tau`` (flow), positive *into* the component.  The body a flange is connected to
therefore feels ``-tau``.

A component is declared with validated SI parameters and writes its constitutive law exactly
once, as sympy expressions.  The assembler (gearrattle.assembly) turns those expressions into the
system object, from which the numeric (Python) evaluation and the C source are both generated.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, ClassVar

import sympy as sp

from .files import shown


class ParameterError(ValueError):
    """An unphysical or malformed component parameter (the message names component and parameter)."""


#: A component name forms the signal keys "name.param" and appears in generated code: an ASCII
#: identifier of at most 64 characters.
COMPONENT_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
#: Names the assembler emits its own signals under (total.loss_power, energy.dissipated, the
#: parameter w0, the time t): a component of that name would be confused with them.
RESERVED_NAMES = frozenset({"total", "energy", "w0", "t", "time"})


def shown(text, limit: int = 40) -> str:
    """repr() of user text for a one-line message: escaped, and cut to ``limit`` characters."""
    r = repr(text)
    return r if len(r) <= limit else r[:limit - 4] + "...'"


def check_component_name(name) -> str:
    """``name`` if it may name a component, else ParameterError (one line)."""
    if not isinstance(name, str) or not COMPONENT_NAME.fullmatch(name):
        raise ParameterError(f"component name {shown(name)} must be a letter or _ followed by letters, digits "
                             f"or _ (ASCII, at most 64 characters)")
    if name in RESERVED_NAMES:
        raise ParameterError(f"component name {name!r} is reserved: the assembler names its own signals "
                             f"{', '.join(sorted(RESERVED_NAMES))} (choose another name)")
    return name


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter: SI unit, default, admissible range and meaning.

    ``structural`` parameters change the structure of the equations (tooth count, formulation)
    and are baked in at assembly; the others become entries of the runtime parameter vector.
    """
    unit: str
    default: Any = None
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    structural: bool = False
    choices: tuple | None = None
    kind: type = float

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = "-inf" if self.lo is None else repr(self.lo)
        hi = "inf" if self.hi is None else repr(self.hi)
        return f"{'(' if self.lo_open or self.lo is None else '['}{lo}, {hi}{')' if self.hi_open or self.hi is None else ']'}"

    def check(self, comp: str, name: str, value):
        if self.choices is not None:
            if value not in self.choices:
                raise ParameterError(f"{comp}.{name} = {shown(value)}: must be {self.range_text()}")
            return value
        if self.kind is int:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
                raise ParameterError(f"{comp}.{name} = {shown(value)}: must be an integer")
            value = int(value)
        elif self.kind is list:
            if not isinstance(value, (list, tuple)) or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
                raise ParameterError(f"{comp}.{name} = {shown(value)}: must be a list of finite numbers")
            return [float(v) for v in value]
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{comp}.{name} = {shown(value)}: must be a number [{self.unit}]")
            value = float(value)
        if not math.isfinite(value):
            raise ParameterError(f"{comp}.{name} = {shown(value)}: must be finite")
        bad = ((self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)))
               or (self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi))))
        if bad:
            raise ParameterError(f"{comp}.{name} = {shown(value)} {self.unit}: out of range, allowed {self.range_text()}")
        return value


POSITIVE = dict(lo=0.0, lo_open=True)
NONNEG = dict(lo=0.0)


@dataclass(frozen=True)
class Port:
    """A rotational flange of a component. ``required`` ports must be connected."""
    component: "Component"
    name: str
    kind: str = "rotational"
    required: bool = True

    @property
    def path(self) -> str:
        return f"{self.component.name}.{self.name}"

    def __repr__(self):
        return f"<Port {self.path}>"


def xi(x, sigma):
    """Smoothed sign, xi(x, sigma) = (2/pi) atan(sigma x) (the paper's replacement of sgn)."""
    return 2 / sp.pi * sp.atan(sigma * x)


def sgn(x):
    """Sharp sign as a Piecewise (prints to C ternaries; used where events locate the switch)."""
    return sp.Piecewise((1, x > 0), (-1, x < 0), (0, True))


class Wrap(sp.Function):
    """x mod P in [0, P) (pair phase in the meshing cycle); d/dx = 1 almost everywhere."""
    nargs = 2
    is_real = True

    def _ccode(self, printer):
        return f"gr_wrap({printer._print(self.args[0])}, {printer._print(self.args[1])})"

    def fdiff(self, argindex=1):
        x, P = self.args
        if argindex == 1:
            return sp.Integer(1)
        return -sp.floor(x / P)


@dataclass
class FrictionSpec:
    """A Coulomb friction torque inside a compliant law, for the stick/slip formulation.

    The law's torque is ``tau_without_friction + F`` where the assembler chooses F by mode:
    slipping, ``F = limit * sign(w_rel)``; stuck, the constraint torque that keeps ``w_rel = 0``
    while ``|F| <= limit``.  ``limit`` may depend on the relative angle (stage-dependent hysteresis).
    """
    limit: Any


@dataclass
class Law:
    """What a component's law returns to the assembler (all sympy expressions)."""
    tau: Any                                  # flange torque (see the base class for which flange)
    loss_power: Any = 0                       # power dissipated (>= 0)
    power_in: Any = 0                         # power delivered into the system (sources)
    potential: Any = 0                        # stored elastic energy, if defined
    events: dict = field(default_factory=dict)      # name -> zero-crossing expression
    outputs: dict = field(default_factory=dict)     # extra named outputs
    friction: FrictionSpec | None = None


class Component:
    """Base class. Subclasses declare ``PARAMS`` and ``PORTS`` and implement one law."""
    PARAMS: ClassVar[dict[str, ParamSpec]] = {}
    PORTS: ClassVar[tuple[str, ...]] = ()
    OPTIONAL_PORTS: ClassVar[tuple[str, ...]] = ()
    DOC: ClassVar[str] = ""

    def __init__(self, name: str, **params):
        self.name = check_component_name(name)
        unknown = set(params) - set(self.PARAMS)
        if unknown:
            raise ParameterError(f"{name}: unknown parameter(s) {', '.join(sorted(unknown))} for "
                                 f"{type(self).__name__} (known: {', '.join(self.PARAMS)})")
        self.values: dict[str, Any] = {}
        for pname, spec in self.PARAMS.items():
            if pname in params:
                v = params[pname]
            elif spec.default is not None:
                v = spec.default
            else:
                raise ParameterError(f"{name}.{pname}: missing parameter [{spec.unit}] ({spec.doc})")
            self.values[pname] = spec.check(name, pname, v)
        self.validate()
        for p in self.PORTS:
            setattr(self, p, Port(self, p, required=p not in self.OPTIONAL_PORTS))

    # --- hooks ----------------------------------------------------------------------------
    def validate(self):
        """Cross-parameter consistency checks; raise ParameterError naming the parameter."""

    @property
    def ports(self) -> list[Port]:
        return [getattr(self, p) for p in self.PORTS]

    def param_symbols(self) -> dict[str, Any]:
        """Runtime parameters as sympy symbols named 'comp.param'; structural ones as numbers."""
        out = {}
        for pname, spec in self.PARAMS.items():
            if spec.structural or spec.kind is not float:
                out[pname] = self.values[pname]
            else:
                out[pname] = sp.Symbol(f"{self.name}.{pname}", real=True)
        return out

    def runtime_parameters(self) -> list[tuple[str, float, str, str]]:
        return [(f"{self.name}.{p}", self.values[p], s.unit, s.doc)
                for p, s in self.PARAMS.items() if not s.structural and s.kind is float]

    def __repr__(self):
        return f"{type(self).__name__}({self.name!r})"


class PartialTwoFlanges(Component):
    PORTS = ("flange_a", "flange_b")


class PartialCompliant(PartialTwoFlanges):
    """Compliant element between flange_a and flange_b.

    Relative coordinate ``phi_rel = phi_b - n*phi_a`` (n = 1 for shafts, r_P/r_S for a mesh),
    ``flange_b.tau = tau`` and ``flange_a.tau = -n*tau`` (Modelica's PartialCompliant with a
    kinematic ratio).  ``tau`` is what :meth:`law` returns.  The output ``<name>.tau`` reported
    to users is the *transmitted* torque ``-tau`` (positive when flange_a drives flange_b).
    """

    def ratio(self, p) -> Any:
        return 1

    def start_phi_rel(self, p) -> float:
        """Relative angle at the start, in terms of the parameters ``p`` (numbers or symbols)."""
        return 0

    def state_atol(self) -> tuple[float, float]:
        """Absolute tolerances suggested for (phi_rel, w_rel)."""
        return 1e-9, 1e-6

    def law(self, phi_rel, w_rel, phi_a, t, p) -> Law:
        raise NotImplementedError


class PartialOneFlange(Component):
    """Element acting on one flange (sources, drags). ``law`` returns ``flange.tau``."""
    PORTS = ("flange",)

    def law(self, phi, w, t, p, u) -> Law:
        raise NotImplementedError

    def inputs(self) -> list[tuple[str, str, float]]:
        """External inputs (name, unit, start) this element reads (FMU cut interfaces)."""
        return []


class PartialRigid(Component):
    """Rigid constraints and bodies, handled structurally by the assembler (no law)."""
