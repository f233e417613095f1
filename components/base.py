"""Ports, parameters and the partial base classes of every component.

Sign convention (Modelica.Mechanics.Rotational): a flange carries an angle ``phi`` (potential)
and a torque ``tau`` (flow), positive *into* the component.  The body a flange is connected to
therefore feels ``-tau``.

A component is declared with validated SI parameters and writes its constitutive law exactly
once, as sympy expressions.  The assembler (gearrattle.assembly) turns those expressions into the
system object, from which the numeric (Python) evaluation and the C source are both generated.
"""
from __future__ import annotations

import ast
import inspect
import math
import re
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import sympy as sp

from .errors import ParameterError  # noqa: F401  (re-exported: gearrattle.components.base.ParameterError)

from .files import shown




#: A component name forms the signal keys "name.param" and appears in generated code: an ASCII
#: identifier of at most 64 characters.
COMPONENT_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
#: Names the assembler emits its own signals under (total.loss_power, energy.dissipated, the
#: parameter w0, the time t): a component of that name would be confused with them.
RESERVED_NAMES = frozenset({"total", "energy", "w0", "t", "time"})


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
    ``kind`` is float, int, list, str, bool or Path (a file, relative to the model file);
    ``words`` are strings a model file may give in place of the number (e.g. mean = "balance"),
    passed on to the class as they are.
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
    words: tuple[str, ...] = ()

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind in (str, bool, Path):
            return {str: "a string", bool: "true or false", Path: "a file path"}[self.kind]
        lo = "-inf" if self.lo is None else repr(self.lo)
        hi = "inf" if self.hi is None else repr(self.hi)
        text = f"{'(' if self.lo_open or self.lo is None else '['}{lo}, {hi}{')' if self.hi_open or self.hi is None else ']'}"
        return text + "".join(f" or {w!r}" for w in self.words)

    def check(self, comp: str, name: str, value):
        if isinstance(value, str) and value in self.words:
            return value
        if self.choices is not None:
            if value not in self.choices:
                raise ParameterError(f"{comp}.{name} = {shown(value)}: must be {self.range_text()}")
            return value
        if self.kind in (str, Path):
            if not isinstance(value, str):
                raise ParameterError(f"{comp}.{name} = {shown(value)}: must be a string")
            return value
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ParameterError(f"{comp}.{name} = {shown(value)}: must be true or false")
            return value
        if self.kind is int:
            if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                    or float(value) != int(value)):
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


def harmonic_sum(theta, coeffs):
    """sum_i a_i cos(m_i theta) + b_i sin(m_i theta) for ``coeffs`` = (m_1, a_1, b_1, m_2, ...) with
    increasing integers m_i >= 1: one cos and one sin, then the multiples by the angle-addition
    recurrence (what the generated C's series function (system/codegen.py _series_function) does, operation for operation)."""
    c1, s1 = math.cos(theta), math.sin(theta)
    c, s, k, total = 1.0, 0.0, 0, 0.0
    for i in range(0, len(coeffs), 3):
        m, a, b = int(coeffs[i]), float(coeffs[i + 1]), float(coeffs[i + 2])
        while k < m:
            c, s = c * c1 - s * s1, s * c1 + c * s1
            k += 1
        total += a * c + b * s
    return total


class HarmonicSum(sp.Function):
    """``HarmonicSum(theta, m_1, a_1, b_1, ...)`` = sum_i a_i cos(m_i theta) + b_i sin(m_i theta): a
    Fourier series in one angle with integer multiples m_1 < m_2 < ... and number coefficients.
    Written as one function so the C (solver/csrc via system/codegen.py) evaluates it with one
    cos and one sin instead of one cos per order."""
    is_real = True

    @classmethod
    def of(cls, angle, orders, amplitudes, phases):
        """sum_k A_k cos(k angle + phase_k) as a HarmonicSum of a common base angle, or None when the
        orders have no common step that makes them multiples up to MAX_MULTIPLE."""
        base = _common_step([float(k) for k in orders])
        if base is None:
            return None
        terms = {}
        for k, A, ph in zip(orders, amplitudes, phases):
            m = int(round(float(k) / base))
            a, b = terms.get(m, (0.0, 0.0))
            terms[m] = (a + float(A) * math.cos(float(ph)), b - float(A) * math.sin(float(ph)))
        args = [x for m in sorted(terms) for x in (sp.Integer(m), sp.Float(terms[m][0], 17), sp.Float(terms[m][1], 17))]
        return cls(base * angle, *args)

    @property
    def coefficients(self):
        return self.args[1:]

    def fdiff(self, argindex=1):
        if argindex != 1:
            raise sp.ArgumentIndexError(self, argindex)
        c = self.coefficients
        args = [x for i in range(0, len(c), 3)
                for x in (c[i], sp.Float(float(c[i]) * float(c[i + 2]), 17), sp.Float(-float(c[i]) * float(c[i + 1]), 17))]
        return HarmonicSum(self.args[0], *args)

    def _eval_evalf(self, prec):
        theta = self.args[0].evalf(prec)
        if theta.is_Number:
            return sp.Float(harmonic_sum(float(theta), [float(x) for x in self.coefficients]), prec)
        return None


#: largest multiple of the common step that HarmonicSum.of accepts (beyond: one cos per order)
MAX_MULTIPLE = 1024


def _common_step(orders):
    """The largest d with every order an integer multiple of d (at most MAX_MULTIPLE), or None."""
    from fractions import Fraction
    if not orders or any(not (math.isfinite(k) and k > 0) for k in orders):
        return None
    fracs = [Fraction(k).limit_denominator(64) for k in orders]
    if any(abs(float(f) - k) > 1e-12 * k for f, k in zip(fracs, orders)):
        return None
    num = math.gcd(*[f.numerator * (math.lcm(*[g.denominator for g in fracs]) // f.denominator) for f in fracs])
    base = Fraction(num, math.lcm(*[f.denominator for f in fracs]))
    if max(fracs) / base > MAX_MULTIPLE:
        return None
    return float(base)


@dataclass
class FrictionSpec:
    """A Coulomb friction torque inside a compliant law, for the stick/slip formulation.

    The law's torque is ``tau_without_friction + F`` where the assembler chooses F by mode:
    slipping, ``F = limit * sign(w_rel)``; stuck, the constraint torque that keeps ``w_rel = 0``
    while ``|F| <= limit``.  ``limit`` may depend on the relative angle (stage-dependent hysteresis).
    ``sliding``, if given, is the magnitude while slipping where it differs from the stuck limit
    (Modelica's friction: a breakaway peak above the sliding friction, a speed-dependent mu).
    ``limit_neg`` and ``sliding_neg``, if given, are the bound and the slipping magnitude on the
    negative side where they differ from the positive one (a one-way clutch: stuck while
    ``-limit_neg <= F <= limit``, slipping at ``F = -sliding_neg`` for ``w_rel < 0``);
    ``sliding_neg`` defaults to ``limit_neg`` when that is given, else to the positive side's.
    """
    limit: Any
    sliding: Any = None
    limit_neg: Any = None
    sliding_neg: Any = None


@dataclass
class Law:
    """What a component's law returns to the assembler (all sympy expressions)."""
    tau: Any                                  # flange torque (see the base class for which flange)
    loss_power: Any = 0                       # power dissipated (>= 0)
    power_in: Any = 0                         # power delivered into the system (sources)
    potential: Any = 0                        # stored elastic energy, if defined
    events: dict = field(default_factory=dict)      # name -> zero-crossing expression
    outputs: dict = field(default_factory=dict)     # extra named outputs (units: the class's OUTPUTS)
    friction: FrictionSpec | None = None


#: units of the outputs the assembler makes of every law's energy terms and friction
#: ("<name>.loss_power", ".power", ".friction_torque"): fixed by Law, a class need not declare them
LAW_OUTPUT_UNITS = {"loss_power": "W", "power": "W", "friction_torque": "N*m"}


@dataclass(frozen=True)
class Constructor:
    """An alternate constructor of a component class: a model file's ``from = "<name>"`` table
    calls ``cls.<method>(component name, **keys)``, each key read as its spec says (unit, kind).

    ``required`` keys must be given; ``component_params`` are parameters of the component itself
    that the constructor passes on (their specs are the class's ``PARAMS``)."""
    method: str
    params: dict[str, ParamSpec]
    required: tuple[str, ...] = ()
    component_params: tuple[str, ...] = ()

    def specs(self, cls) -> dict[str, ParamSpec]:
        """Every key a model file may give: the constructor's own, then the passed-on ones."""
        return {**self.params, **{k: cls.PARAMS[k] for k in self.component_params}}

    def build(self, cls, name: str, **keys):
        return getattr(cls, self.method)(name, **keys)


#: The special treatments a component class may ask for in ``CAPABILITIES``.  The assembler and
#: the documentation read them from the class, never from its name; a capability with a hook
#: (the method named second) is declared exactly when the class defines that hook.
CAPABILITIES = {
    "friction": ("its law may return a stick/slip Coulomb friction (Law.friction): the assembler resolves "
                 "the stick and slip modes (any number, coupled through the driveline; assembly/friction.py)", None),
    "balance": ("its mean torque can balance the driveline's losses at the start speed (mean = 'balance')",
                "balanced"),
    "periodic": ("a periodic torque source: the start speed of its free body is offset so that the mean "
                 "speed holds at w0", "periodic_torque"),
    "smoothing": ("it has a smoothed formulation (xi with a large sigma): a model using it is stiff, "
                  "solved with an implicit method", "smoothed"),
    "periodic_motion": ("an imposed periodic motion: the speed is a sum of orders of w_c (the uncoupled "
                        "analysis expands in those orders)", "periodic_speed"),
    "mesh": ("a gear pair with backlash: the rattle analysis rates it (analysis.meshes, gear index)", None),
    "cut": ("its motion comes from inputs (a co-simulation cut): the assembler adds the torque on it and "
            "its linearization", "motion_inputs"),
}


def dataclass_field_docs(cls) -> dict[str, str]:
    """Attribute docstrings (a string right after a field) of a dataclass, read from its source."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body
    out = {}
    for a, b in zip(body, body[1:]):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            out[a.target.id] = " ".join(b.value.value.split())
    return out


class Component:
    """Base class. Subclasses declare ``PARAMS`` and ``PORTS`` and implement one law.

    A component is its file: besides its parameters and ports it declares the outputs it
    contributes with their SI units (``OUTPUTS``, merged over its bases by :meth:`output_units`),
    what the assembler must treat specially (``CAPABILITIES``, see :data:`CAPABILITIES`) and its
    alternate constructors (:meth:`constructors`)."""
    PARAMS: ClassVar[dict[str, ParamSpec]] = {}
    PORTS: ClassVar[tuple[str, ...]] = ()
    OPTIONAL_PORTS: ClassVar[tuple[str, ...]] = ()
    #: port name -> kind for the ports that are not rotational flanges ("signal": a real-valued
    #: signal, Modelica's RealInput/RealOutput; see PartialSignalSource)
    PORT_KINDS: ClassVar[dict[str, str]] = {}
    #: the signal ports that are outputs (the other signal ports are inputs; the assembler passes
    #: their values to the law, or to PartialSignalSource.signal, in ``p`` under the port name)
    SIGNAL_OUTPUTS: ClassVar[tuple[str, ...]] = ()
    DOC: ClassVar[str] = ""
    #: output name (the signal is "<component>.<name>") -> SI unit, for the outputs this class adds
    OUTPUTS: ClassVar[dict[str, str]] = {}
    #: keys of :data:`CAPABILITIES`
    CAPABILITIES: ClassVar[frozenset[str]] = frozenset()
    #: how ``gearrattle draw`` shows it (gearrattle.analysis.schematic.SYMBOLS); "box": a labelled box
    SYMBOL: ClassVar[str] = "box"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        unknown = set(cls.CAPABILITIES) - set(CAPABILITIES)
        if unknown:
            raise TypeError(f"{cls.__qualname__}: unknown capabilities {sorted(unknown)} (known: {', '.join(CAPABILITIES)})")
        for cap, (_, hook) in CAPABILITIES.items():
            if hook is not None and (cap in cls.CAPABILITIES) != (getattr(cls, hook) is not getattr(Component, hook)):
                raise TypeError(f"{cls.__qualname__}: declare the capability {cap!r} in CAPABILITIES exactly when "
                                f"the class defines {hook}()")

    @classmethod
    def output_units(cls) -> dict[str, str]:
        """Every output the class may contribute, name -> SI unit (its own and its bases')."""
        units = {}
        for klass in reversed(cls.__mro__):
            units.update(vars(klass).get("OUTPUTS", {}))
        return units

    @classmethod
    def constructors(cls) -> dict[str, Constructor]:
        """The alternate constructors, by the name a model file gives in ``from``."""
        return {}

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
            setattr(self, p, Port(self, p, kind=self.PORT_KINDS.get(p, "rotational"),
                                  required=p not in self.OPTIONAL_PORTS))

    # --- hooks ----------------------------------------------------------------------------
    def validate(self):
        """Cross-parameter consistency checks; raise ParameterError naming the parameter."""

    def inputs(self) -> list[tuple[str, str, float]]:
        """External inputs (name, unit, start) this element reads (FMU cut interfaces)."""
        return []

    # capability hooks (see CAPABILITIES): defined by the classes that declare the capability
    def balanced(self) -> bool:
        """Whether the assembler sets this source's mean torque to balance the losses."""
        return False

    def periodic_torque(self) -> tuple[float, list[tuple[float, float, float]]] | None:
        """(w_c, [(order k, amplitude A, phase)]) of the torque sum A cos(k w_c t + phase) it applies."""
        return None

    def periodic_speed(self) -> tuple[float, list[tuple[float, float, float]]] | None:
        """(w_c, [(order k, amplitude dw, phase)]) of the speed fluctuation sum dw sin(k w_c t + phase) it imposes."""
        return None

    def smoothed(self) -> bool:
        """Whether this instance uses its smoothed formulation."""
        return False

    def motion_inputs(self) -> tuple[str, str] | None:
        """The names of the inputs that are the angle and the speed of its flange."""
        return None

    @property
    def ports(self) -> list[Port]:
        return [getattr(self, p) for p in self.PORTS]

    @property
    def flanges(self) -> list[Port]:
        """The rotational ports (those that join rigid bodies)."""
        return [p for p in self.ports if p.kind == "rotational"]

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

    OUTPUTS = {"tau": "N*m", "phi_rel": "rad", "w_rel": "rad/s", "a_rel": "rad/s^2"}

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
    OUTPUTS = {"tau": "N*m"}

    def law(self, phi, w, t, p, u) -> Law:
        raise NotImplementedError


class PartialRigid(Component):
    """Rigid constraints and bodies, handled structurally by the assembler (no law): a body
    (``INERTIA``), rigid links between flanges (:meth:`rigid_links`) or an imposed motion
    (a ``kinematics(t, p, u) -> (phi, w, a)`` method)."""
    #: (parameter, port): the moment of inertia of a rigid body and the flange it is counted at
    INERTIA: ClassVar[tuple[str, str] | None] = None
    #: False where the imposed motion has no acceleration (input driven): the body stays a boundary
    exact_acceleration: ClassVar[bool] = True

    def start_speed(self) -> float | None:
        """A body's declared start speed [rad/s] at its INERTIA flange, or None (the assembler's)."""
        return None

    def start_angle(self) -> float | None:
        """A body's declared start angle [rad] at its INERTIA flange, or None (the assembler's)."""
        return None

    def rigid_links(self) -> list[tuple[Port, Port, float, str]]:
        """(port a, port b, c, description): the constraints phi_a = c * phi_b it imposes."""
        return []


class PartialConstraint(Component):
    """A rigid kinematic constraint among several flanges that merges none of them (an ideal planetary
    gear: three flanges, one constraint).  :meth:`constraint` gives coefficients c_i with

        sum_i c_i * phi_i = 0,   flange torques tau_i = -c_i * lambda,

    lambda the constraint torque the assembler solves for (a Lagrange multiplier: the flange powers
    sum to -lambda * sum c_i w_i = 0).  The assembler makes one of the flanges' bodies follow the
    others (its speed is no state), solves lambda from the bodies' accelerations and reports the flange
    torques as the outputs ``<name>.tau_<port>``."""

    def constraint(self, p) -> list[tuple[Port, Any]]:
        """[(flange, c_i)] in the order the ports are declared."""
        raise NotImplementedError

    def losses(self, p) -> "GearLosses | None":
        """The mesh efficiencies and bearing friction of a lossy constraint (:class:`GearLosses`), with
        its stuck mode at rest; None: lossless.  The assembler (solve_constraints) takes the flange
        torque at ``GearLosses.port`` as tau = (lossless torque + tau_loss) with Modelica's LossyGear
        law for tau_loss, and the loss, the sum of the flange powers, is ``<name>.loss_power``."""
        return None


@dataclass
class GearLosses:
    """Losses of a lossy constraint, referred to its flange ``port`` (flange_a), as in one row of
    Modelica's LossyGear lossTable: ``eta_mf1`` / ``eta_mf2`` the mesh efficiency while that flange /
    the other one drives, ``tau_bf1`` / ``tau_bf2`` the resultant bearing friction torque at that
    flange in the two cases (sympy expressions)."""
    port: Any
    eta_mf1: Any
    eta_mf2: Any
    tau_bf1: Any
    tau_bf2: Any

    def tau_bf_a(self):
        """The bearing friction on the flange's own side, Modelica's tau_bf_a: from
        tau_bf1 = eta_mf1 tau_bf_a + tau_bf_b/i and tau_bf2 = tau_bf_a/eta_mf2 + tau_bf_b/i; with
        both efficiencies 1 the split is not determined and half is taken (as Modelica does)."""
        product = self.eta_mf1 * self.eta_mf2          # 1 exactly when both are 1 (each in (0, 1])
        # the denominator kept off 0 so that an eager evaluation of the unused branch cannot divide by 0
        split = self.eta_mf2 * (self.tau_bf1 - self.tau_bf2) / sp.Min(product - 1, -1e-300)
        return sp.Piecewise((self.tau_bf1 / 2, sp.Eq(product, 1)), (split, True))

    def quadrants(self, tau):
        """Modelica's four torque losses at the flange torque ``tau``: (forward and ``tau`` drives,
        forward and the other flange drives, backward and the other drives, backward and ``tau``
        drives), i.e. its quadrant1, quadrant2, quadrant4, quadrant3."""
        return ((1 - self.eta_mf1) * tau + self.tau_bf1, (1 - 1 / self.eta_mf2) * tau + self.tau_bf2,
                (1 - 1 / self.eta_mf2) * tau - self.tau_bf2, (1 - self.eta_mf1) * tau - self.tau_bf1)


@dataclass
class Signal:
    """What a signal source gives the assembler: its value as a sympy expression of time and its
    parameters, and event indicators at its discontinuities (a step's start time)."""
    value: Any
    events: dict = field(default_factory=dict)      # name -> zero-crossing expression


class PartialSignalSource(Component):
    """A signal source (Modelica.Blocks.Sources): one output port ``y`` of kind "signal", a function
    of time.  A component reads a connected signal through its signal port: the assembler passes
    the signal's value in the law's parameter mapping under the port's name."""
    PORTS = ("y",)
    OPTIONAL_PORTS = ("y",)
    SYMBOL = "signal"
    PORT_KINDS = {"y": "signal"}
    SIGNAL_OUTPUTS = ("y",)

    def signal(self, t, p) -> Signal:
        raise NotImplementedError


def check_table(comp: str, name: str, table: list, *, x_from_zero: bool = False) -> list[tuple[float, float]]:
    """The rows (x, y) of a table given flattened, [x_1, y_1, x_2, y_2, ...] (Modelica's [x, y]
    matrix row by row), x strictly increasing; ParameterError (one line) otherwise."""
    if len(table) < 2 or len(table) % 2:
        raise ParameterError(f"{comp}.{name} = {table!r}: must be rows [x, y] flattened, an even number "
                             f"(at least 2) of values")
    rows = list(zip(table[0::2], table[1::2]))
    if any(b[0] <= a[0] for a, b in zip(rows, rows[1:])):
        raise ParameterError(f"{comp}.{name}: its first column must increase strictly, got "
                             f"{[r[0] for r in rows]!r}")
    if x_from_zero and rows[0][0] != 0:
        raise ParameterError(f"{comp}.{name}: its first row must be at 0, got {rows[0][0]!r}")
    return rows


def check_slip_table(comp: str, name: str, table: list, what: str) -> list[tuple[float, float]]:
    """check_table for a friction characteristic over |w_rel| (mirrored for w_rel < 0): speeds and
    ``what`` (the second column, e.g. "torques") must be >= 0."""
    rows = check_table(comp, name, table)
    if rows[0][0] < 0 or any(y < 0 for _, y in rows):
        raise ParameterError(f"{comp}.{name}: speeds and {what} must be >= 0 (the table is mirrored "
                             f"for w_rel < 0), got {table!r}")
    return rows


def interpolate(x, rows):
    """Piecewise-linear y(x) through ``rows`` [(x, y)], extrapolated linearly through the first or
    last two rows (Modelica.Math.Vectors.interpolate, CombiTable's LastTwoPoints); one row: constant."""
    if len(rows) == 1:
        return sp.Float(rows[0][1])
    pieces = []
    for i, ((x0, y0), (x1, y1)) in enumerate(zip(rows, rows[1:])):
        line = y0 + (y1 - y0) / (x1 - x0) * (x - x0)
        pieces.append((line, True if i == len(rows) - 2 else x < x1))
    return sp.Piecewise(*pieces)
