"""Cutting a driveline model into two causal subsystems (for FMU export and co-simulation).

An acausal connection carries an angle (potential) and a torque (flow). Cutting it makes it
causal: one side receives the *motion* of the other (a :class:`~gearrattle.components.MotionInput`
with inputs ``<name>.phi`` and ``<name>.w``) and returns the *torque* that its element at the cut
transmits; the other side receives that torque (a :class:`~gearrattle.components.TorqueInput`
with input ``<name>.tau``) and returns the angle and speed of the body it acts on.

Where to cut
    ``cut_model(model, "clutch")`` cuts at the compliant component ``clutch``: the element stays
    on the side of its flange_a (``keep="a"``) and a MotionInput is attached to its flange_b in
    place of everything that was connected there; a TorqueInput takes the element's place on the
    other side.  ``keep="b"`` keeps it on the flange_b side instead; ``keep="auto"`` (the default)
    chooses the side on which a stick/slip element keeps exact stick phases (:func:`choose_keep`).
    ``cut_model(model, "pinion1.flange_b--mesh1.flange_a")`` cuts one connection; one of its two
    ports must belong to a force element (compliant or one-flange), which stays on its side, and
    that port must have no other connection (otherwise cut at the component).

For the paper's driveline ``cut_model(model, "clutch", keep="a")`` gives

    engine  : engine, flywheel, clutch, MotionInput ``input_shaft`` at clutch.flange_b
              inputs  input_shaft.phi [rad], input_shaft.w [rad/s]; outputs clutch.tau [N*m]
              and input_shaft.tau (the same torque, on the shaft) with its linearization
              input_shaft.stiffness / .damping / .tau_rate
    gearbox : pinion1, shaft, pinion2, mesh1, mesh2, wheel1, wheel2, drag1, drag2,
              TorqueInput ``clutch_torque`` (coupling="linearized") on pinion1
              inputs clutch_torque.tau [N*m] (+ .stiffness, .damping, .phi_ref, .w_ref);
              outputs pinion1.phi [rad], pinion1.w [rad/s]

with the pairing (``Cut.pairing``)::

    gearbox.clutch_torque.tau       := engine.input_shaft.tau         (d/dt: engine.input_shaft.tau_rate)
    engine.input_shaft.phi          := gearbox.pinion1.phi            (d/dt: gearbox.pinion1.w)
    engine.input_shaft.w            := gearbox.pinion1.w              (d/dt: gearbox.pinion1.a)
    gearbox.clutch_torque.stiffness := engine.input_shaft.stiffness   (held over the step)
    gearbox.clutch_torque.damping   := engine.input_shaft.damping     (held)
    gearbox.clutch_torque.phi_ref   := gearbox.pinion1.phi            (held)
    gearbox.clutch_torque.w_ref     := gearbox.pinion1.w              (held)

The last four rows are the linearized interface (``Interface.linearization``): the gearbox feels
``tau + stiffness (phi_ref - phi) + damping (w_ref - w)``, the engine's torque to first order in
the gearbox's own motion within a step (see TorqueInput and fmu_export/cosim.py).  Left at their
start values (stiffness = damping = 0) the gearbox FMU is a plain torque-driven part;
:func:`plain_pairing` is the pairing without them.

The part that holds the model's reference inertia (``analysis.reference``, the flywheel) is
called ``engine``, the other ``gearbox`` (for a model without a reference: the side of the
cut element's flange_a is ``engine``).

What the cut changes, and why
    * Stick/slip friction next to the cut.  A friction element with stick/slip modes at the cut
      keeps them when the body it moves on its own side is lighter than the body across the cut
      (the follower lighter than the leader): its MotionInput then also takes the leader's
      acceleration (input ``<motion input>.a``, paired with ``<leader>.a``), so the boundary roots
      the part's state tree like a prescribed speed, the element gets relative states, and its
      stick phases are exact: stuck, the follower moves with the input kinematically and the
      constraint torque (which holds the follower's inertia times the input's acceleration) is the
      output ``<motion input>.tau``.  The other way round (a stuck element making the heavier body
      follow the lighter one) that torque couples the parts explicitly through the heavier
      inertia, unstable at any step (added-mass ratio above 1): there the element gets the smooth
      (paper, xi-smoothed) formulation in its part, next to a boundary without acceleration, and
      ``Cut.notes`` says so; that part's FMU then needs a stiff integrator (RODAS4, see
      fmu_export/export.py), and it hardly sticks across the cut.  ``stick="joined"`` keeps the
      modes there too (experimental, docs/model_notes.md): the stuck torque is solved for the two
      bodies joined (MotionInput acceleration='joined'), the stuck inertia goes to the other part's
      TorqueInput (``<motion input>.inertia``, ``.a_ref``), and a slipping element's relative
      states take up the input's jumps at communication points (gr_model.h, the rebase table).
    * Reference speed and start state.  Each part is a new system whose free root may be another
      body (in the gearbox the largest inertia, wheel1).  Its reference speed ``w0`` is set to the
      speed that body has in the monolithic model at the reference rotation (so the states stay
      deviations from the mean motion), and its start states are computed from the monolithic
      start (absolute angles and speeds of the root bodies, relative coordinates copied):
      the gearbox starts resting on the drive flanks at the monolithic start speed, and the
      inputs start at their monolithic values.  ``Cut.start_values(x0)`` maps any monolithic
      start (e.g. a perturbed one) to the parts.
    * Balanced mean torque.  A source with ``mean = "balance"`` (capability ``balance``, e.g.
      HarmonicTorque) takes its mean from the losses of the *whole* driveline; in its part the
      mean is fixed to the monolithic value (a plain parameter: changing e.g. a drag torque in the
      gearbox FMU does not re-balance it).

Which side should keep the clutch?  ``keep="auto"`` (the default) picks the one below on which a
stick/slip clutch keeps exact stick phases (:func:`choose_keep`; for the paper's driveline "b").
``keep="a"`` gives
the gearbox a torque input on its smallest inertia; the clutch's stiffness acts across the FMU
boundary, which the linearized interface makes converge at 1e-4 s, but the clutch is smoothed
(the flywheel is the heavier body) and, with hysteresis, hardly sticks.  ``keep="b"`` (the gearbox
keeps the clutch with its stick/slip modes and receives the flywheel's angle, speed and
acceleration; the engine receives the clutch torque) keeps the stick phases exact: with
H = (0.2, 1) N*m the share of stuck samples and the gear index agree with the monolithic model
at 1e-4 s (fmu_export/cosim.py, Hysteresis).

The input model is never changed: the parts are new :class:`~gearrattle.assembly.Model` objects
built from copies of the components.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from functools import cached_property

import networkx as nx
import numpy as np

from ..assembly import Model, assemble
from ..assembly.assembler import merge_bodies
from ..assembly.model import ModelError
from ..components import MotionInput, TorqueInput
from ..components.base import PartialCompliant, PartialOneFlange
from .pairing import KEEP_CHOICES, Interface, plain_pairing  # noqa: F401  (the pairing of a cut; re-exported)

__all__ = ["Interface", "Cut", "CutError", "KEEP_CHOICES", "cut_model", "cut_points", "plain_pairing", "resolve_cut"]



class CutError(ModelError):
    """The requested cut is not possible (the message names the component/connection)."""


def cut_points(model: Model) -> list[str]:
    """Names of the components a model can be cut at (its force elements with two flanges)."""
    return [n for n, c in model.components.items() if isinstance(c, PartialCompliant)]


def _parse_connection(spec) -> tuple[str, str] | None:
    if isinstance(spec, (tuple, list)) and len(spec) == 2 and all(isinstance(s, str) for s in spec):
        return spec[0].strip(), spec[1].strip()
    if isinstance(spec, str):
        for sep in ("--", ":", ","):
            if sep in spec:
                a, _, b = spec.partition(sep)
                return a.strip(), b.strip()
    return None


@dataclass
class Cut:
    """Two causal parts of a model, their pairing and the mapping of start states.

    ``parts[name]`` is a new Model; :meth:`system` assembles it with the reference speed, start
    state, input start values and parameters that reproduce the monolithic model's start.
    """

    model: Model                          # the monolithic model (not modified)
    mono: object                          # its assembled System
    p_mono: np.ndarray                    # monolithic parameter vector (preset/overrides applied)
    parts: dict[str, Model]
    pairing: list[Interface]
    element: str                          # the force element at the cut
    element_part: str                     # the part that keeps it
    motion_input: str
    torque_input: str
    overrides: dict[str, dict[str, float]]    # per part: parameter values to apply
    notes: list[str] = field(default_factory=list)
    keep: str = "a"                       # the side that keeps a component cut at ("a" or "b", auto resolved)
    _port_paths: dict = field(default_factory=dict, repr=False)   # motion/torque: port info

    # --- systems ------------------------------------------------------------------------------
    @cached_property
    def _systems(self) -> dict:
        out = {}
        for name, m in self.parts.items():
            out[name] = assemble(m)
        return out

    def system(self, part: str):
        """The assembled part with p0 / x0 / u0 matching the monolithic start (cached)."""
        if part not in self.parts:
            raise CutError(f"{self.model.name}: no part {part!r} (parts: {', '.join(self.parts)})")
        s = self._systems[part]
        if not getattr(s, "_cut_prepared", False):
            self._prepare(part, s)
        return s

    @property
    def part_names(self) -> list[str]:
        return list(self.parts)

    def _prepare(self, part, s):
        ov = dict(self.overrides[part])
        # reference speed of the part's free root: the monolithic speed of that body at the
        # reference rotation (all deviations zero)
        p = s.parameter_vector({k: v for k, v in ov.items() if k in s.param_names})
        y_ref = self._mono_outputs(np.zeros(self.mono.nx))
        roots = s.info["roots"]
        if roots:
            w_refs = []
            for r in roots:
                c = r.split("+")[0]
                f = self._root_factor(s, p, r, c)
                w_refs.append(y_ref[self.mono.index("output", f"{c}.w")] / f)
            w0 = w_refs[0]
            if any(not math.isclose(w, w0, rel_tol=1e-9, abs_tol=1e-12) for w in w_refs[1:]):
                self.notes.append(f"{part}: free roots {', '.join(roots)} turn at different reference speeds; "
                                  f"w0 = {w0:g} rad/s is right for {roots[0]} only")
            ov["w0"] = w0
        s.p0 = s.parameter_vector({k: v for k, v in ov.items() if k in s.param_names})
        s._cut_prepared = True
        x0, u0 = self._part_start(part, s, self.mono.x0)
        s.x0 = x0
        # the part's own start inputs (the FMU's): the linearization off (stiffness = damping =
        # 0, a plain torque input) for masters that do not know it; start_values() has it on
        for k, n in enumerate(s.input_names):
            if n in (f"{self.torque_input}.stiffness", f"{self.torque_input}.damping"):
                u0[k] = 0.0
        s.u0 = u0

    def _root_factor(self, s, p, root, inertia):
        """d(<inertia>.phi)/d(<root>.dphi) in the part (the inertia's factor in its body)."""
        i = s.index("state", f"{root}.dphi")
        j = s.index("output", f"{inertia}.phi")
        x = np.zeros(s.nx)
        y0 = s.outputs_at(0.0, x, p, s.u0, [0] * s.nm)[j]
        x[i] = 1.0
        y1 = s.outputs_at(0.0, x, p, s.u0, [0] * s.nm)[j]
        f = y1 - y0
        if not math.isfinite(f) or f == 0:
            raise CutError(f"{s.name}: cannot relate {inertia}.phi to the root state {root}.dphi")
        return f

    def _mono_outputs(self, x):
        m = self.mono
        return m.outputs_at(0.0, x, self.p_mono, m.u0, m.init_modes(0.0, x, self.p_mono, m.u0))

    def _part_start(self, part, s, x_mono):
        """(x0, u0) of a part that reproduce the monolithic start x_mono (at t = 0)."""
        y = self._mono_outputs(np.asarray(x_mono, dtype=float))
        mono = self.mono
        x0 = np.array(s.x0, dtype=float)
        p = s.p0
        for i, n in enumerate(s.state_names):
            comp, _, q = n.rpartition(".")
            if q in ("phi_rel", "w_rel"):
                x0[i] = y[mono.index("output", n)]
            elif q in ("dphi", "dw"):
                c = comp.split("+")[0]
                f = self._root_factor(s, p, comp, c)
                if q == "dphi":
                    x0[i] = y[mono.index("output", f"{c}.phi")] / f        # t = 0: w0*t vanishes
                else:
                    x0[i] = y[mono.index("output", f"{c}.w")] / f - (
                        0.0 if s.info.get("absolute_roots") else p[s.index("param", "w0")])
        u0 = np.array(s.u0, dtype=float)
        info = self._port_paths
        # the removed port's angle and speed in the monolithic model (the motion at the cut)
        motion = {q: info["motion_factor_mono"] * y[mono.index("output", f"{info['motion_inertia_mono']}.{q}")]
                  for q in ("phi", "w", "a")}
        element_y = []                  # the element part's outputs at its start, computed once if needed
        for k, n in enumerate(s.input_names):
            comp, _, q = n.rpartition(".")
            if comp == self.motion_input and q in motion:
                u0[k] = motion[q]
            elif comp == self.torque_input and q in ("phi_ref", "w_ref"):
                u0[k] = motion[q[:-4]]
            elif comp == self.torque_input and q in ("tau", "stiffness", "damping"):
                if not element_y:
                    element_y.append(self._element_part_outputs(x_mono))
                e = self.system(self.element_part)
                u0[k] = float(element_y[0][e.index("output", f"{self.motion_input}.{q}")])
        return x0, u0

    def _element_part_outputs(self, x_mono):
        """The outputs of the part that keeps the cut element, at the start mapped from x_mono."""
        s = self.system(self.element_part)
        x0, u0 = self._part_start(self.element_part, s, x_mono)
        return s.outputs_at(0.0, x0, s.p0, u0, s.init_modes(0.0, x0, s.p0, u0))

    def start_values(self, x_mono=None, p_mono=None, linearized: bool = True) -> dict[str, dict[str, float]]:
        """{part: {state or input name: start value}} reproducing the monolithic start x_mono
        (default the monolithic x0), e.g. to start the part FMUs from a perturbed state.
        ``linearized=False``: the torque input's stiffness and damping start at 0 (for
        :func:`plain_pairing`).

        With ``p_mono`` (a monolithic parameter vector, e.g. of another preset) the parts'
        parameters of the same name are included (not ``w0``, which is the part's own reference
        speed; kinematic parameters must be those the cut was made with)."""
        x_mono = self.mono.x0 if x_mono is None else np.asarray(x_mono, dtype=float)
        out = {}
        for part in self.parts:
            s = self.system(part)
            x0, u0 = self._part_start(part, s, x_mono)
            out[part] = {**dict(zip(s.state_names, map(float, x0))), **dict(zip(s.input_names, map(float, u0)))}
            if not linearized:
                for k in ("stiffness", "damping"):
                    if f"{self.torque_input}.{k}" in out[part]:
                        out[part][f"{self.torque_input}.{k}"] = 0.0
            if p_mono is not None:
                out[part].update(self.part_parameters(p_mono)[part])
        return out

    def part_parameters(self, p_mono) -> dict[str, dict[str, float]]:
        """{part: {parameter: value}} of a monolithic parameter vector, by name (w0 excluded)."""
        p_mono = np.asarray(p_mono, dtype=float)
        out = {}
        for part in self.parts:
            s = self.system(part)
            out[part] = {n: float(p_mono[self.mono.index("param", n)]) for n in s.param_names
                         if n != "w0" and n in self.mono.param_names}
        return out

    def describe(self) -> str:
        lines = [f"{self.model.name} cut at {self.element} (kept in part {self.element_part!r}, keep={self.keep!r}):"]
        for name, m in self.parts.items():
            lines.append(f"  {name}: {', '.join(m.components)}")
        lines.append("pairing:")
        lines += [f"  {c}" for c in self.pairing]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)

    def pairing_dicts(self) -> list[dict]:
        return [c.to_dict() for c in self.pairing]

    def analysis_roles(self) -> dict:
        """What the analysis of the parts' co-simulation needs, from the model's declared roles (its
        [analysis] table and the cut element's capabilities, never from names): the transient, the
        reference inertia, the meshes and, for a friction element at the cut, the FMU variable of its
        slip speed and the part that has it.  Written beside the pairing (``export-fmu --pairing``)."""
        from .export import fmu_output_name
        exp, ana = self.mono.info.get("experiment", {}), self.mono.info.get("analysis", {})
        roles = {"transient": float(exp.get("transient", 0.0)), "reference": ana.get("reference"),
                 "meshes": list(ana.get("meshes", []))}
        if "friction" in type(self.model.components[self.element]).CAPABILITIES:
            part = self.system(self.element_part)
            roles["friction"] = {"element": self.element, "part": self.element_part,
                                 "slip_speed": fmu_output_name(part, f"{self.element}.w_rel")}
            if f"{self.motion_input}.stuck_time" in part.state_names:     # a joined boundary (stick="joined")
                roles["friction"]["stuck_time"] = f"{self.motion_input}.stuck_time"
            other = next(n for n in self.parts if n != self.element_part)
            if f"{self.torque_input}.slip_abs" in self.system(other).state_names:   # the other part's slip monitor
                roles["friction"]["across"] = {"part": other,
                                               "slip": f"{self.torque_input}.slip",
                                               "slip_abs": f"{self.torque_input}.slip_abs"}
        return roles


def resolve_cut(model: Model, at, keep: str = "a"):
    """(element, port) of a cut specification; raises CutError naming the problem (cheap: no assembly)."""
    if not isinstance(model, Model):
        raise CutError(f"cut_model needs a gearrattle Model, got {type(model).__name__}")
    comps = model.components
    conns = model.port_connections()
    pair = _parse_connection(at)
    if pair is not None:
        paths = set(pair)
        hit = [(a, b) for a, b in conns if {a.path, b.path} == paths]
        if not hit:
            raise CutError(f"{model.name}: no connection {pair[0]} -- {pair[1]} to cut")
        a, b = hit[0]
        cands = [pt for pt in (a, b) if isinstance(pt.component, (PartialCompliant, PartialOneFlange))]
        if not cands:
            raise CutError(f"{model.name}: cannot cut {a.path} -- {b.path}: neither port belongs to a force element "
                           f"(cut at a compliant component instead: {', '.join(cut_points(model))})")
        port = cands[0]
        n_conn = sum(1 for x, y in conns if port.path in (x.path, y.path))
        if n_conn != 1:
            raise CutError(f"{model.name}: cannot cut {a.path} -- {b.path}: {port.path} has {n_conn} connections; "
                           f"cut at the component {port.component.name} instead")
        elem = port.component
    else:
        if not isinstance(at, str) or at not in comps:
            raise CutError(f"{model.name}: cannot cut at {at!r}: not a component or a connection "
                           f"(components to cut at: {', '.join(cut_points(model))}; or 'comp.port--comp.port')")
        elem = comps[at]
        if not isinstance(elem, PartialCompliant):
            raise CutError(f"{model.name}: cannot cut at {at!r} ({type(elem).__name__}): only compliant elements "
                           f"with two flanges ({', '.join(cut_points(model))}) or connections can be cut")
        if keep not in KEEP_CHOICES:
            raise CutError(f"keep must be one of {', '.join(KEEP_CHOICES)}, got {keep!r}")
        port = elem.flange_b if keep in ("a", "auto") else elem.flange_a     # auto: checked as a here
    if not any(port.path in (x.path, y.path) for x, y in conns):
        raise CutError(f"{model.name}: {port.path} is not connected; nothing to cut")
    return elem, port


def _body_inertia(body, system, p) -> float:
    """The moment of inertia of a merged body [kg*m^2] with the parameter values p (inf: imposed motion)."""
    if body.kinematic is not None:
        return math.inf
    return sum(float(p[system.index("param", f"{c.name}.{c.INERTIA[0]}")]) * f * f for c, f in body.inertias)


def own_port(elem, port):
    """The element's flange that stays in its part (the other one is cut)."""
    return elem.flange_a if port is elem.flange_b else elem.flange_b


def _stick_across_the_cut(elem, port, others, where, system, p) -> tuple[bool, str]:
    """Whether the stick/slip element at the cut keeps its modes, and why not.

    Stuck, the element makes its own body (the follower, at its other flange) move with the motion
    input, and returns the constraint torque, which holds the follower's inertia times the input's
    acceleration.  The other part sees that torque only at the communication points: an explicit
    coupling through an inertia, stable only if the follower is lighter than the body that
    drives the input (the leader; added-mass ratio below 1).  Otherwise the element is smoothed, as
    an element next to a boundary without acceleration must be.  (Tried for the flywheel following
    the pinion: a torque input that also carries the follower's inertia keeps the stuck phase
    stable, but the element's stick test then sees the light leader's rattling acceleration
    instead of the joined bodies' and never sticks again: 0 % stuck samples.  Also tried: the same
    relative states with the stick test solved for the two bodies joined (the input body given the
    leader's inertia, about the torque the other side already feels): at 1e-4 s the co-simulation
    diverges within 25 ms while slipping, since relative states make the heavy follower ride on
    the light leader's extrapolated motion, whose error each communication point hands it; stable
    at 2e-5 s, but 0.6 % stuck over the first 0.1 s.  cut_model's stick="joined" combines the two
    with the rebase of the relative states at communication points and the added inertia held over
    the step: stable, exact stick phases; with the other part's slip monitor (the short lock-ups
    inside a step) the gear index within ~5 % of the monolithic: docs/model_notes.md.)"""
    follower = _body_inertia(where[own_port(elem, port).path][0], system, p)
    leader = _body_inertia(where[others[0].path][0], system, p)
    if follower < leader:
        return True, ""
    return False, (f"stuck, it would move its own body ({follower:.3g} kg*m^2) with the motion across the cut "
                   f"({leader:.3g} kg*m^2): an explicit coupling through the heavier inertia is unstable; "
                   f"cut with the other side keeping {elem.name} (keep='auto' does) for exact stick phases")


def choose_keep(model: Model, elem, system, p) -> str:
    """The side keep='auto' keeps the component ``elem`` with: for a stick/slip friction element, the
    one whose own body (the body the element moves when stuck, at the flange it keeps) is the lighter
    of its two bodies, so its stick phases stay exact across the cut (_stick_across_the_cut); "a"
    otherwise (no stick/slip at the cut, or both bodies equally heavy)."""
    if "friction" not in type(elem).CAPABILITIES or elem.smoothed():
        return "a"
    _, where = merge_bodies(model)
    if elem.flange_a.path not in where or elem.flange_b.path not in where:
        return "a"
    j_a = _body_inertia(where[elem.flange_a.path][0], system, p)
    j_b = _body_inertia(where[elem.flange_b.path][0], system, p)
    return "b" if j_b < j_a else "a"


STICK_CHOICES = ("smooth", "joined")


def cut_model(model: Model, at, *, keep: str = "auto", system=None, p=None, parameters: dict | None = None,
              motion_input: str | None = None, torque_input: str | None = None, stick: str = "smooth") -> Cut:
    """Cut ``model`` at a compliant component (name) or one connection ("comp.port--comp.port").

    ``keep`` ("auto", "a" or "b"): for a component cut, the element stays with the side of its
    flange_a ("a") or flange_b ("b"); "auto" (default) picks the side on which a stick/slip element
    keeps exact stick phases (:func:`choose_keep`: for the paper's clutch, "b", the gearbox), else "a".  ``system``/``p``: the monolithic System and parameter vector if already
    assembled (default: assembled here, with ``parameters`` applied).  ``motion_input`` /
    ``torque_input``: names of the interface components (defaults: "input_shaft" when the element
    is a friction element (capability 'friction': the clutch), else "<element>_motion"; "<element>_torque").
    ``stick``: a stick/slip element kept with the heavier of its two bodies (the follower heavier than
    the leader across the cut): "smooth" (default) gives it the smoothed law; "joined" keeps its
    stick/slip modes, its stuck torque solved for the two bodies joined and the stuck inertia handed
    to the other part (MotionInput acceleration='joined', TorqueInput's added inertia and slip
    monitor; the master refines the step of a lock-up, a breakaway or a slip reversal,
    cosim_fmus(refine_stick=...)).  Experimental: see docs/model_notes.md, co-simulation.
    """
    if stick not in STICK_CHOICES:
        raise CutError(f"stick must be one of {', '.join(STICK_CHOICES)}, got {stick!r}")
    comps = model.components
    conns = model.port_connections()
    elem, port = resolve_cut(model, at, keep)
    if system is None:
        system = assemble(model)
    p_mono = system.parameter_vector(parameters) if p is None else np.asarray(p, dtype=float)
    if keep == "auto":
        keep = choose_keep(model, elem, system, p_mono) if _parse_connection(at) is None else "a"
        elem, port = resolve_cut(model, at, keep)
    removed = [(x, y) for x, y in conns if port.path in (x.path, y.path)]
    if not removed:
        raise CutError(f"{model.name}: {port.path} is not connected; nothing to cut")
    others = [y if x.path == port.path else x for x, y in removed]

    # --- split the component graph ----------------------------------------------------------------
    g = nx.MultiGraph()
    g.add_nodes_from(comps)
    for x, y in conns:
        if (x, y) not in removed:
            g.add_edge(x.component.name, y.component.name)
    side_e = nx.node_connected_component(g, elem.name)
    other_comps = {pt.component.name for pt in others}
    if other_comps & side_e:
        path = nx.shortest_path(g, elem.name, sorted(other_comps & side_e)[0])
        raise CutError(f"{model.name}: cutting at {port.path} does not separate the model: "
                       f"{' - '.join(path)} still connects the two sides")
    side_t = set().union(*(nx.node_connected_component(g, c) for c in other_comps))
    rest = set(comps) - side_e - side_t
    if rest:
        raise CutError(f"{model.name}: components {', '.join(sorted(rest))} are connected to neither side of the cut")

    # --- names ----------------------------------------------------------------------------------------
    ref = model.analysis.get("reference")
    if ref in side_t:
        names = {"t": "engine", "e": "gearbox"}
    elif ref in side_e or isinstance(elem, PartialOneFlange) or port.name == "flange_b":
        names = {"e": "engine", "t": "gearbox"}
    else:
        names = {"e": "gearbox", "t": "engine"}
    at_clutch = "friction" in type(elem).CAPABILITIES      # a friction element at the cut: the clutch
    motion_input = motion_input or ("input_shaft" if at_clutch else f"{elem.name}_motion")
    torque_input = torque_input or f"{elem.name}_torque"
    for n in (motion_input, torque_input):
        if n in comps:
            raise CutError(f"{model.name}: interface name {n!r} is already a component name; pass another name")

    # --- stick/slip at the cut ----------------------------------------------------------------------
    notes = []
    _, where_m = merge_bodies(model)
    stick_slip = at_clutch and not elem.smoothed()
    light_follower = stick_slip and _stick_across_the_cut(elem, port, others, where_m, system, p_mono)[0]
    joined = stick_slip and not light_follower and stick == "joined"
    exact_friction = light_follower or joined      # stick/slip modes kept (joined: the follower is the heavier)
    body_l, f_l = where_m[others[0].path]
    leader_inertia = _body_inertia(body_l, system, p_mono) / (f_l * f_l)
    if stick_slip and not exact_friction:
        why = _stick_across_the_cut(elem, port, others, where_m, system, p_mono)[1]
        if "smoothing" not in type(elem).CAPABILITIES:
            raise CutError(f"{model.name}: cannot cut at {elem.name}: {why}")
        notes.append(f"{names['e']}: {elem.name} uses formulation='smooth' ({why}; or stick='joined')")

    # --- build the parts --------------------------------------------------------------------------
    parts, overrides = {}, {}
    for key, members in (("e", side_e), ("t", side_t)):
        part = names[key]
        m = Model(f"{model.name}_{part}")
        m.source = model.source
        m.experiment = dict(model.experiment)
        m.analysis = {}
        ov = {}
        for cname in sorted(members, key=list(comps).index):
            c = copy.deepcopy(comps[cname])
            if cname == elem.name and stick_slip and not exact_friction:
                c.values["formulation"] = "smooth"
            if cname == elem.name and exact_friction:
                notes.append(f"{part}: {cname} keeps its stick/slip modes: {motion_input} also takes the "
                             f"acceleration of the body across the cut (input {motion_input}.a), so {cname} "
                             f"has relative states; stuck, its flange follows the input")
            if cname == elem.name and joined:
                notes.append(f"{part}: its body is the heavier one ({_body_inertia(where_m[own_port(elem, port).path][0], system, p_mono):.3g} "
                             f"against {leader_inertia:.3g} kg*m^2): stuck, {cname}'s torque is solved for the two "
                             f"bodies joined ({motion_input}.tau_load: the torque on the body across the cut from its own part), "
                             f"and the other part's {torque_input} takes the stuck inertia ({motion_input}.inertia, "
                             f".a_ref), so that its body moves with the joined inertia")
            if c.balanced():   # capability 'balance': built again with a plain mean (its value goes in ov)
                c = type(c)(cname, **dict(c.values, mean=0.0))
                ov[f"{cname}.mean"] = float(p_mono[system.index("param", f"{cname}.mean")])
                notes.append(f"{part}: {cname}.mean fixed to the monolithic balanced value "
                             f"{ov[f'{cname}.mean']:.6g} N*m")
            m.add(c)
            for k, c0 in comps[cname].PARAMS.items():
                pn = f"{cname}.{k}"
                if pn in system.param_names and pn not in ov:
                    ov[pn] = float(p_mono[system.index("param", pn)])
        for x, y in conns:
            if (x, y) in removed:
                continue
            if x.component.name in members:
                m.connect(x.path, y.path)
        if ref in members:
            m.analysis["reference"] = ref
        meshes = [n for n in model.analysis.get("meshes", []) if n in members]
        if meshes:
            m.analysis["meshes"] = meshes
        parts[part] = m
        overrides[part] = ov
    pe, pt = parts[names["e"]], parts[names["t"]]
    pe.add(MotionInput(motion_input, acceleration="joined" if joined else "input" if exact_friction else "none",
                       **({"leader_inertia": leader_inertia} if joined else {})))
    pe.connect(f"{motion_input}.flange", port.path)
    # joined: the torque side also integrates its slip against the element's own body (the master's
    # monitor of a slip reversal inside a step; a friction element at the cut turns 1:1)
    pt.add(TorqueInput(torque_input, coupling="linearized", slip_monitor="input" if joined else "none"))
    for o in others:
        pt.connect(f"{torque_input}.flange", o.path)

    # --- interface signals and factors -----------------------------------------------------------------
    # torque: the body on the torque side feels +u = the torque the element part applies to its
    # boundary flange (<motion input>.tau).  In terms of the element's output <elem>.tau = -tau:
    # the body felt -fb*tau (flange_b, fb folded into the body factor below), n*fa*tau (flange_a)
    # or -f*tau (one flange), so u = torque_factor * <elem>.tau for directly connected ports.
    if isinstance(elem, PartialOneFlange) or port.name == "flange_b":
        torque_factor = 1.0
    else:
        n = elem.ratio({k: p_mono[system.index("param", f"{elem.name}.{k}")] if f"{elem.name}.{k}" in system.param_names
                        else v for k, v in elem.values.items()})
        torque_factor = -float(n)
    # motion: angle of the removed port = angle of the body the torque input acts on
    bodies_t, where_t = merge_bodies(pt)
    body_t, f_t = where_t[f"{torque_input}.flange"]
    if not body_t.inertias:
        raise CutError(f"{model.name}: the body at {', '.join(o.path for o in others)} has no inertia; "
                       f"its angle cannot be an output of part {names['t']}")
    c_t, f_c = body_t.inertias[0]
    motion_factor = f_t / f_c
    body_m, f_pm = where_m[others[0].path]
    if not body_m.inertias:
        raise CutError(f"{model.name}: the body at {others[0].path} has no inertia")
    c_m, f_cm = body_m.inertias[0]
    elem_unit = "N*m"
    E, T, mi, ti = names["e"], names["t"], motion_input, torque_input
    if joined:      # the speed of the element's own flange (its body's inertia output, scaled to the flange)
        body_o, f_o = merge_bodies(pe)[1][own_port(elem, port).path]
        if not body_o.inertias:
            raise CutError(f"{model.name}: the body at {own_port(elem, port).path} has no inertia")
        c_o, f_co = body_o.inertias[0]
        other_rows = [Interface(E, f"{c_o.name}.w", T, f"{ti}.w_other", "rad/s", f"{c_o.name}.a", f_o / f_co)]
    else:
        other_rows = []
    pairing = [
        Interface(E, f"{mi}.tau", T, f"{ti}.tau", elem_unit, f"{mi}.tau_rate"),
        Interface(T, f"{c_t.name}.phi", E, f"{mi}.phi", "rad", f"{c_t.name}.w", motion_factor),
        Interface(T, f"{c_t.name}.w", E, f"{mi}.w", "rad/s", f"{c_t.name}.a", motion_factor),
        *([Interface(T, f"{c_t.name}.a", E, f"{mi}.a", "rad/s^2", None, motion_factor)] if exact_friction else []),
        *([Interface(T, f"{ti}.load", E, f"{mi}.tau_load", elem_unit)] if joined else []),
        # the engine side's linearization at the cut, about the motion it was evaluated at
        Interface(E, f"{mi}.stiffness", T, f"{ti}.stiffness", "N*m/rad", linearization=True),
        Interface(E, f"{mi}.damping", T, f"{ti}.damping", "N*m*s/rad", linearization=True),
        Interface(T, f"{c_t.name}.phi", T, f"{ti}.phi_ref", "rad", factor=motion_factor, linearization=True),
        Interface(T, f"{c_t.name}.w", T, f"{ti}.w_ref", "rad/s", factor=motion_factor, linearization=True),
        # a stuck element holding the heavier body: its inertia, added to the other side's body
        *([Interface(E, f"{mi}.inertia", T, f"{ti}.inertia", "kg*m^2", linearization=True, held=True),
           Interface(E, f"{mi}.a_ref", T, f"{ti}.a_ref", "rad/s^2", linearization=True, held=True)] if joined else []),
        *other_rows,
    ]
    cut = Cut(model=model, mono=system, p_mono=p_mono, parts=parts, pairing=pairing, element=elem.name,
              element_part=names["e"], motion_input=motion_input, torque_input=torque_input,
              overrides=overrides, notes=notes, keep=keep if _parse_connection(at) is None else "a",
              _port_paths=dict(motion_inertia_mono=c_m.name, motion_factor_mono=f_pm / f_cm,
                               torque_factor=torque_factor))
    return cut
