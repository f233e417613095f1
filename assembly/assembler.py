"""The assembler: acausal connections -> one ODE system object.

Steps (each a function below, each inspectable on its own):
1. ``check_ports``: every required flange is connected.
2. ``merge_bodies``: connected flanges and rigid constraints (Inertia's two flanges, IdealGear)
   merge into rigid bodies, each flange at a fixed factor of its body's angle; inconsistent rigid
   loops are over-constrained; Fixed / kinematic sources make a body kinematic.
3. ``select_states``: a spanning forest of the body graph whose edges are the compliant elements.
   States are each free root's angle and speed as deviations from the reference rotation
   ``w0*t`` and the relative angle and speed across every tree edge (the paper's Eq. 3 in
   general form), so that every state is small and the backlash stays resolvable.  A kinematic
   constraint among several bodies (PartialConstraint: a planetary) makes one of them follow the
   others: its tree hangs from it in place of a root.
4. ``build_equations``: the component laws, the body torque balances J*a = sum of torques, the
   state derivatives, the stick/slip friction constraint, outputs and event indicators.
"""
from __future__ import annotations

import functools
import hashlib
import inspect
import itertools
import math
import numbers
import sys
import types
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import networkx as nx
import sympy as sp

from ..components.base import (LAW_OUTPUT_UNITS, FrictionSpec, ParameterError, PartialCompliant, PartialConstraint,
                               PartialOneFlange, PartialRigid, check_component_name)
from ..system.cache import announce
from ..system.numeric import NumericSystem, code_version, parameter_table
from ..system.system import System
from .friction import RUNTIME_GROUP, resolve_frictions
from .signals import signal_inputs
from .starts import declared_starts
from .model import Model, ModelError


# --- 1. ports ------------------------------------------------------------------------------
def check_names(model: Model):
    """Every component name is valid and none is reserved (checked again here: a name attribute
    may have been changed after the component was made)."""
    for name, c in model.components.items():
        try:
            check_component_name(c.name)
        except ParameterError as e:
            raise ModelError(f"{model.name}: {e}") from None
        if c.name != name:
            raise ModelError(f"{model.name}: component {name!r} was renamed to {c.name!r} after it was added")


def check_ports(model: Model):
    connected = set()
    for a, b in model.port_connections():
        connected.add(a.path)
        connected.add(b.path)
    missing = [p.path for c in model.components.values() for p in c.ports if p.required and p.path not in connected]
    if missing:
        raise ModelError(f"{model.name}: unconnected flange(s) {', '.join(missing)} must be connected")
    if not model.components:
        raise ModelError(f"{model.name}: the model has no components")


# --- 2. rigid bodies ------------------------------------------------------------------------
class _WeightedUnionFind:
    """phi_p = factor(p) * phi_root(p)."""

    def __init__(self):
        self.parent, self.w = {}, {}
        self.links = nx.Graph()          # rigid relations imposed so far, to name a loop

    def add(self, p):
        self.parent.setdefault(p, p)
        self.w.setdefault(p, 1.0)

    def find(self, p):
        if self.parent[p] == p:
            return p, 1.0
        r, f = self.find(self.parent[p])
        self.parent[p], self.w[p] = r, self.w[p] * f
        return r, self.w[p]

    def union(self, a, b, c, why):
        """Impose phi_a = c * phi_b."""
        ra, fa = self.find(a)
        rb, fb = self.find(b)
        if ra == rb:
            if not math.isclose(fa, c * fb, rel_tol=1e-12):
                path = nx.shortest_path(self.links, a, b)
                loop = [self.links.edges[u, v]["why"] for u, v in zip(path, path[1:])] + [why]
                raise ModelError(f"over-constrained rigid loop through {'; '.join(dict.fromkeys(loop))}: "
                                 f"its ratios disagree ({fa:g} vs {c * fb:g})")
            return
        self.parent[ra], self.w[ra] = rb, c * fb / fa
        self.links.add_edge(a, b, why=why)


@dataclass
class Body:
    name: str
    ports: list                    # [(Port, factor)]  phi_port = factor * Phi_body
    inertias: list                 # [(Inertia, factor)]
    kinematic: tuple | None = None  # (component, factor) imposing the motion
    index: int = 0


def merge_bodies(model: Model) -> tuple[list[Body], dict]:
    uf = _WeightedUnionFind()
    comps = model.components
    for c in comps.values():
        for p in c.flanges:
            uf.add(p.path)
    for a, b in model.port_connections():
        if a.kind == "rotational":           # signal connections join no bodies (assembly/signals.py)
            uf.union(a.path, b.path, 1.0, f"connection {a.path} -- {b.path}")
    for c in comps.values():
        if isinstance(c, PartialRigid):
            for a, b, ratio, why in c.rigid_links():
                uf.union(a.path, b.path, ratio, why)
    groups = defaultdict(list)
    for c in comps.values():
        for p in c.flanges:
            root, f = uf.find(p.path)
            groups[root].append((p, f))
    bodies, where = [], {}
    for i, (root, members) in enumerate(sorted(groups.items())):
        members.sort(key=lambda pf: pf[0].path)
        inertias, kin = [], []
        for p, f in members:
            c = p.component
            if isinstance(c, PartialRigid) and c.INERTIA is not None and p.name == c.INERTIA[1]:
                inertias.append((c, f))
            if isinstance(c, PartialRigid) and hasattr(c, "kinematics"):
                kin.append((c, f))
        if len(kin) > 1:
            raise ModelError(f"{model.name}: over-constrained: {', '.join(k.name for k, _ in kin)} all impose the "
                             f"motion of one rigid body ({', '.join(p.path for p, _ in members)})")
        names = [c.name for c, _ in inertias] or [k.name for k, _ in kin] or [members[0][0].path]
        body = Body("+".join(names), members, inertias, kin[0] if kin else None, i)
        if not inertias and not kin:
            raise ModelError(f"{model.name}: degree of freedom with no inertia at "
                             f"{', '.join(p.path for p, _ in members)}: add an Inertia there or connect it to "
                             f"ground (Fixed)")
        bodies.append(body)
        for p, f in members:
            where[p.path] = (body, f)
    return bodies, where


# --- 3. states --------------------------------------------------------------------------------
@dataclass
class StateSelection:
    roots: list                    # free root bodies (Body)
    tree_edges: list               # [(component, parent Body, child Body)]
    loop_edges: list               # compliant elements not in the forest
    order: list                    # bodies in BFS order
    parent: dict = field(default_factory=dict)   # body index -> (component, parent Body)
    dependent: dict = field(default_factory=dict)  # body index -> the constraint (PartialConstraint) it follows
    absolute: bool = False         # roots measured absolutely (a LossyGear's rest is at zero speed), not from w0


def _declares_start(body) -> bool:
    return any(c.start_speed() is not None or c.start_angle() is not None for c, _ in body.inertias)


def _constrained_components(model: Model, ccs, comp_of, by_index, where):
    """For the kinematic constraints (PartialConstraint): which body of which connected component of
    compliant elements follows each (cc index -> (constraint, body)), and the order of the components
    (the bodies a constraint's follower depends on first).  A constraint must join separate drivelines:
    two of its bodies already joined (by compliant elements or another constraint) close a loop."""
    joined = list(range(len(ccs)))

    def root(k):
        while joined[k] != k:
            k = joined[k]
        return k

    def imposed(k):
        return any(by_index[i].kinematic is not None for i in ccs[k])

    deps = nx.DiGraph()
    deps.add_nodes_from(range(len(ccs)))
    dependent = {}
    for c in model.components.values():
        if not isinstance(c, PartialConstraint):
            continue
        members = [(port, where[port.path][0]) for port, _ in c.constraint(c.values)]
        tops = [root(comp_of[b.index]) for _, b in members]
        if len(set(tops)) < len(tops):
            raise ModelError(f"{model.name}: {c.name}: its flanges {', '.join(p.path for p, _ in members)} are "
                             f"joined otherwise (rigidly, through compliant elements or another constraint): the "
                             f"loop through the constraint is not supported, connect each flange to its own driveline")
        for port, b in members:
            if b.kinematic is not None and not b.kinematic[0].exact_acceleration:
                raise ModelError(f"{model.name}: {c.name}: {port.path} is on an input-driven boundary "
                                 f"({b.kinematic[0].name}); a kinematic constraint needs its acceleration")
        free = [(port, b) for port, b in members if not imposed(comp_of[b.index]) and comp_of[b.index] not in dependent]
        if not free:
            raise ModelError(f"{model.name}: {c.name}: over-constrained: the motion of every flange "
                             f"({', '.join(p.path for p, _ in members)}) is imposed already")
        # the follower: a body without a declared start, the last flange among equals
        port, X = min(reversed(free), key=lambda pb: _declares_start(pb[1]))
        if _declares_start(X):
            inertias = ", ".join(i.name for i, _ in X.inertias)
            raise ModelError(f"{model.name}: {c.name}: the motion of {port.path} follows from its other flanges, "
                             f"so {inertias} may declare no w_start / phi_start (leave them 'free')")
        k = comp_of[X.index]
        dependent[k] = (c, X)
        for _, b in members:
            if b is not X:
                deps.add_edge(comp_of[b.index], k)
        for top in tops:
            joined[top] = tops[0]
    return dependent, list(nx.lexicographical_topological_sort(deps))


def select_states(model: Model, bodies, where) -> StateSelection:
    comps = model.components
    g = nx.MultiGraph()
    g.add_nodes_from(b.index for b in bodies)
    for c in comps.values():
        if isinstance(c, PartialCompliant):
            A, B = where[c.flange_a.path][0], where[c.flange_b.path][0]
            g.add_edge(A.index, B.index, key=c.name, comp=c)
    by_index = {b.index: b for b in bodies}
    roots, tree, order, parent, used, followers = [], [], [], {}, set(), {}
    ccs = sorted(nx.connected_components(g), key=min)
    comp_of = {i: k for k, cc in enumerate(ccs) for i in cc}
    dependent, sequence = _constrained_components(model, ccs, comp_of, by_index, where)
    # a lossy gear's stuck mode needs its speed to be one body's speed state: root there if possible
    lossy = [c for c in comps.values() if isinstance(c, PartialConstraint) and c.losses(c.values) is not None]
    followers_of = {c.name: X.index for c, X in dependent.values()}
    lossy_bodies = {where[port.path][0].index for c in lossy for port, _ in c.constraint(c.values)
                    if where[port.path][0].index != followers_of.get(c.name)}
    for k in sequence:
        members = [by_index[i] for i in sorted(ccs[k])]
        # bodies whose motion is imposed with its acceleration (Fixed, PrescribedSpeed) root the forest;
        # input-driven ones (MotionInput) stay boundaries reached through loop edges, so that no
        # state derivative needs the acceleration of an input
        kin = [b for b in members if b.kinematic is not None and b.kinematic[0].exact_acceleration]
        boundary = [b for b in members if b.kinematic is not None and b not in kin]
        free = [b for b in members if b.kinematic is None]
        if k in dependent:                       # follows a constraint: its tree hangs from that body
            constraint, X = dependent[k]
            followers[X.index] = constraint
            frontier = [X]
        elif kin:
            frontier = kin
        elif free:
            root = max([b for b in free if b.index in lossy_bodies] or free,
                       key=lambda b: sum(_inertia(c, c.values) * f * f for c, f in b.inertias))
            roots.append(root)
            frontier = [root]
        else:
            frontier = []
        order.extend(boundary)
        seen = {b.index for b in frontier} | {b.index for b in boundary}
        order.extend(frontier)
        queue = list(frontier)
        while queue:
            nxt = []
            for body in queue:
                for _, other, key, data in sorted(g.edges(body.index, keys=True, data=True), key=lambda e: e[2]):
                    if other in seen or key in used:
                        continue
                    seen.add(other)
                    used.add(key)
                    child = by_index[other]
                    tree.append((data["comp"], body, child))
                    parent[child.index] = (data["comp"], body)
                    order.append(child)
                    nxt.append(child)
            queue = nxt
    loops = [d["comp"] for _, _, k, d in g.edges(keys=True, data=True) if k not in used]
    return StateSelection(roots, tree, loops, order, parent, followers, absolute=bool(lossy))


# --- 4. equations ---------------------------------------------------------------------------------
def assemble(model: Model, *, energy: bool = False, w0: float | None = None,
             friction_runtime: int | None = None) -> System:
    """Compile a declared model into a :class:`~gearrattle.system.System`.

    ``w0`` is the start (and reference) speed of every free root body [rad/s]; default the
    model's ``experiment.speed`` or 0. ``energy=True`` appends quadrature states for energy-balance
    checks: each component's dissipated energy ``energy.loss.<name>``; for an element whose potential
    depends on its angle or time (a mesh), its potential as the output ``energy.potential.<name>`` and
    the quadratures ``energy.elastic.<name>`` and ``energy.parametric.<name>`` (:func:`potential_rates`);
    then the dissipated energy and the input work (``energy.dissipated``, ``energy.input_work``, the last two).
    ``friction_runtime``: coupled stick/slip groups of at least this many elements are solved at run
    time (default: the model's ``experiment.friction_runtime``, else
    :data:`~gearrattle.assembly.friction.RUNTIME_GROUP`; assembly/friction.py).
    """
    if friction_runtime is None and "friction_runtime" in model.experiment:
        friction_runtime = int(model.experiment["friction_runtime"])
    runtime_from = RUNTIME_GROUP if friction_runtime is None else friction_runtime
    if isinstance(runtime_from, bool) or not isinstance(runtime_from, numbers.Integral) or runtime_from < 1:
        raise ModelError(f"{model.name}: friction_runtime = {runtime_from!r}: must be an integer >= 1 (the smallest "
                         f"coupled group of stick/slip elements solved at run time)")
    runtime_from = int(runtime_from)
    check_names(model)
    check_ports(model)
    bodies, where = merge_bodies(model)
    sel = select_states(model, bodies, where)
    comps = model.components
    t = sp.Symbol("t", real=True)
    w0_sym = sp.Symbol("w0", real=True)
    w0_val = float(w0 if w0 is not None else model.experiment.get("speed", 0.0))

    # parameters and inputs
    psyms = {}
    params = [("w0", w0_val, "rad/s", "start and reference speed of every free root body")]
    for c in comps.values():
        psyms[c.name] = c.param_symbols()
        params += c.runtime_parameters()
    inputs = [inp for c in comps.values() for inp in c.inputs()]
    usyms = {name: sp.Symbol(name, real=True) for name, _, _ in inputs}
    signals, signal_events = signal_inputs(model, t, psyms)
    # what a kinematic source's motion reads: its parameters and the signals at its signal ports
    kin_p = {c.name: {**psyms[c.name], **signals.get(c.name, {})} for c in comps.values() if hasattr(c, "kinematics")}

    # state symbols
    pos, vel, states = [], [], []   # states: (name, unit_pos, start, atol_pos, atol_vel)
    for r in sel.roots:
        pos.append(sp.Symbol(f"{r.name}.dphi", real=True))
        vel.append(sp.Symbol(f"{r.name}.dw", real=True))
        states.append((r.name, "dphi", "dw", 0.0, 1e-8, 1e-6))
    edge_state = {}
    for c, _, _ in sel.tree_edges:
        edge_state[c.name] = len(pos)
        pos.append(sp.Symbol(f"{c.name}.phi_rel", real=True))
        vel.append(sp.Symbol(f"{c.name}.w_rel", real=True))
        atol_q, atol_v = c.state_atol()
        states.append((c.name, "phi_rel", "w_rel", c.start_phi_rel(psyms[c.name]), atol_q, atol_v))
    root_state = {r.index: i for i, r in enumerate(sel.roots)}

    # absolute angle and speed of every body
    Phi, W = {}, {}
    for b in sel.order:
        if b.kinematic is not None:
            kc, f = b.kinematic
            ph, w, a = kc.kinematics(t, kin_p[kc.name], usyms)
            Phi[b.index], W[b.index] = ph / f, w / f
        elif b.index in root_state:
            i = root_state[b.index]
            if sel.absolute:
                Phi[b.index], W[b.index] = pos[i], vel[i]
            else:
                Phi[b.index], W[b.index] = w0_sym * t + pos[i], w0_sym + vel[i]
        elif b.index in sel.dependent:             # sum c_i f_i Phi_i = 0 solved for this body
            c = sel.dependent[b.index]
            terms = [(where[port.path], coef) for port, coef in c.constraint(psyms[c.name])]
            (_, fx), cx = next(((B, f), coef) for (B, f), coef in terms if B is b)
            others = [(B, f, coef) for (B, f), coef in terms if B is not b]
            Phi[b.index] = -sum(coef * f * Phi[B.index] for B, f, coef in others) / (cx * fx)
            W[b.index] = -sum(coef * f * W[B.index] for B, f, coef in others) / (cx * fx)
        else:
            c, par = sel.parent[b.index]
            i = edge_state[c.name]
            n = c.ratio(psyms[c.name])
            fa, fb = where[c.flange_a.path][1], where[c.flange_b.path][1]
            if where[c.flange_b.path][0] is b:      # child at flange_b
                Phi[b.index] = (pos[i] + n * fa * Phi[par.index]) / fb
                W[b.index] = (vel[i] + n * fa * W[par.index]) / fb
            else:
                Phi[b.index] = (fb * Phi[par.index] - pos[i]) / (n * fa)
                W[b.index] = (fb * W[par.index] - vel[i]) / (n * fa)

    # component laws
    torque = defaultdict(lambda: sp.Integer(0))     # body index -> sum of torques on it
    outputs, events, laws = [], [], {}
    events += signal_events
    loss_terms, power_terms, potential_terms = [], [], []
    frictions = []
    added = defaultdict(list)                       # body index -> [(component, f, inertia, a_ref)] added at a flange
    rel = {}                                        # compliant name -> (q, v, n, fa, fb, A, B)
    losses_of, parametric_of = {}, {}               # component -> its loss terms, its parametric power
    for c in comps.values():
        p = {**psyms[c.name], **signals.get(c.name, {})}
        first_loss = len(loss_terms)
        if isinstance(c, PartialCompliant):
            (A, fa), (B, fb) = where[c.flange_a.path], where[c.flange_b.path]
            n = c.ratio(p)
            if c.name in edge_state:
                q, v = pos[edge_state[c.name]], vel[edge_state[c.name]]
            else:
                q = fb * Phi[B.index] - n * fa * Phi[A.index]
                v = fb * W[B.index] - n * fa * W[A.index]
            law = c.law(q, v, fa * Phi[A.index], t, p)
            if energy:
                elastic, parametric = potential_rates(c, p, t, q, v, fa * Phi[A.index], fa * W[A.index])
                if parametric != 0:
                    parametric_of[c.name] = (law.potential, elastic, parametric)
            tau = law.tau
            if law.friction is not None:
                if "friction" not in c.CAPABILITIES:
                    raise ModelError(f"{model.name}: {c.name}: the law of {type(c).__qualname__} returns a stick/slip "
                                     f"friction but the class does not declare the capability 'friction'")
                if c.name not in edge_state:
                    raise ModelError(f"{model.name}: stick/slip friction in {c.name} closes a loop of compliant "
                                     f"elements; use formulation='smooth' there")
                F = sp.Symbol(f"__F_{c.name}", real=True)
                tau = tau + F
                frictions.append((c, F, law.friction, edge_state[c.name]))
                loss_terms.append(F * v)
                outputs.append(output(model, c, "friction_torque", F, of_law=True))
            torque[B.index] += -fb * tau
            torque[A.index] += n * fa * tau      # flange_a.tau = -n*tau, so body A feels +n*fa*tau
            rel[c.name] = (q, v, n, fa, fb, A, B)
            laws[c.name] = law
            outputs += [output(model, c, "tau", -tau), output(model, c, "phi_rel", q), output(model, c, "w_rel", v)]
        elif isinstance(c, PartialOneFlange):
            B, f = where[c.flange.path]
            law = c.law(f * Phi[B.index], f * W[B.index], t, p, usyms)
            torque[B.index] += -f * law.tau
            extra = c.added_inertia(usyms) if hasattr(c, "added_inertia") else None
            if extra is not None:               # inertia*(a_ref - a) at the flange (TorqueInput, linearized)
                if B.kinematic is not None:
                    raise ModelError(f"{model.name}: {c.name}: an added inertia on a body whose motion is imposed "
                                     f"({B.kinematic[0].name}) has no effect; use coupling='plain'")
                added[B.index].append((c, f, *extra))
            laws[c.name] = law
            outputs.append(output(model, c, "tau", -law.tau))
        else:
            continue
        if law.loss_power != 0:
            outputs.append(output(model, c, "loss_power", law.loss_power, of_law=True))
            loss_terms.append(law.loss_power)
        if law.power_in != 0:
            outputs.append(output(model, c, "power", law.power_in, of_law=True))
            power_terms.append(law.power_in)
        potential_terms.append(law.potential)
        for k, e in law.events.items():
            events.append((f"{c.name}.{k}", e))
        for k, e in law.outputs.items():
            outputs.append(output(model, c, k, e))
        losses_of[c.name] = loss_terms[first_loss:]

    # kinematic constraints: their flange torques, solved from the bodies' accelerations (a lossy one's
    # by the direction of the power flow through it)
    constrained = [c for c in comps.values() if isinstance(c, PartialConstraint)]
    if constrained:
        rolling = _lossy_slip_states(model, constrained, where, W, vel, comps, psyms, first_mode=len(frictions))
        flange_torques, flow_events, lossy_specs = solve_constraints(
            model, constrained, where, torque, W, t, {**psyms, **kin_p}, usyms, [(c.name, F) for c, F, _, _ in frictions],
            rolling)
        for c in constrained:
            if c.name in lossy_specs:        # the gear's stuck/rolling mode: a stick/slip element on w_a
                frictions.append((c, rolling[c.name].F, lossy_specs[c.name], rolling[c.name].state))
            lost = sp.Integer(0)
            for port, _ in c.constraint(psyms[c.name]):
                B, f = where[port.path]
                tau = flange_torques[port.path]
                torque[B.index] += -f * tau              # the body feels minus the flange torque
                outputs.append(output(model, c, f"tau_{port.name}", tau))
                lost += tau * f * W[B.index]             # the flange powers into the gear: its loss
            if c.losses(psyms[c.name]) is not None:
                outputs.append(output(model, c, "loss_power", lost, of_law=True))
                outputs.append(output(model, c, "loss_torque", _loss_torque(c, psyms[c.name], flange_torques)))
                loss_terms.append(lost)
                losses_of[c.name] = [lost]
        events += flow_events

    # Newton for every free body, imposed motion for kinematic ones
    accel = {}
    for b in bodies:
        if b.kinematic is not None:
            kc, f = b.kinematic
            accel[b.index] = kc.kinematics(t, kin_p[kc.name], usyms)[2] / f
            # a body held still does no work; an input-driven one has no acceleration to weigh
            if W[b.index] != 0 and not sp.sympify(accel[b.index]).has(sp.nan):
                # the source supplies what the body's inertia needs beyond the element torques
                J = sum(_inertia(c, psyms[c.name]) * f * f for c, f in b.inertias)
                power = (J * accel[b.index] - torque[b.index]) * W[b.index]
                outputs.append(output(model, kc, "power", power, of_law=True))
                power_terms.append(power)
        else:
            J = sum(_inertia(c, psyms[c.name]) * f * f for c, f in b.inertias)
            J_add = sum((f * f * ja for _, f, ja, _ in added[b.index]), sp.Integer(0))
            T_add = sum((f * ja * a_ref for _, f, ja, a_ref in added[b.index]), sp.Integer(0))
            accel[b.index] = (torque[b.index] + T_add) / (J + J_add)
    for b_index, terms in added.items():        # the added inertia's torque in its outputs and the power
        for c, f, ja, a_ref in terms:
            # the torque the rest of the part applies to the body (the load a joined boundary across the cut needs)
            outputs.append(output(model, c, "load", (torque[b_index] + f * laws[c.name].tau) / f))
            extra = ja * (a_ref - f * accel[b_index])
            for k, (n, e, u) in enumerate(outputs):
                if n in (f"{c.name}.tau", f"{c.name}.torque"):
                    outputs[k] = (n, e + extra, u)
                elif n == f"{c.name}.power":
                    outputs[k] = (n, e + extra * f * W[b_index], u)
            power_terms.append(extra * f * W[b_index])

    def rel_acc(name):
        q, v, n, fa, fb, A, B = rel[name]
        return fb * accel[B.index] - n * fa * accel[A.index]

    dpos = list(vel)
    dvel = [accel[r.index] for r in sel.roots] + [rel_acc(c.name) for c, _, _ in sel.tree_edges]
    # a boundary joined to the body across a cut (MotionInput, acceleration='joined'): a stuck element's
    # torque is solved with that body's inertia joined to its own (the state equations keep the input's
    # acceleration: stuck, the element's body follows the input)
    joined = {}                                     # body index -> flange acceleration of the joined bodies
    for b in bodies:
        jd = b.kinematic[0].joined(psyms[b.kinematic[0].name], usyms) if b.kinematic is not None and hasattr(
            b.kinematic[0], "joined") else None
        if jd is not None:
            (mi, f), (J_lead, tau_load) = b.kinematic, jd
            # the leader's acceleration under its own part's torques and this part's torque at the cut
            joined[b.index] = (tau_load + torque[b.index] / f) / J_lead
    rebase = _rebase_table(model, bodies, joined, sel, where, psyms, edge_state, states, frictions)
    stuck_rows = None
    if joined:
        accel_kin = accel
        accel = {**accel, **{i: a / b_f for i, a, b_f in ((i, a, bodies[i].kinematic[1]) for i, a in joined.items())}}
        stuck_rows = [accel[r.index] for r in sel.roots] + [rel_acc(c.name) for c, _, _ in sel.tree_edges]
        accel = accel_kin

    # stick/slip friction: the coupled constraint torques, resolved by mode (assembly/friction.py)
    kinematic_rows = list(dvel)
    friction_elems, modes, dvel, friction_events, friction_groups = resolve_frictions(
        model.name, frictions, dvel, vel, len(pos), runtime_from, stuck_rows=stuck_rows)
    for fg in friction_groups:          # the run-time solve (and its Jacobian) takes A as constant in x
        if any(e.has(*pos, *vel) for row in fg.A for e in row):
            raise ModelError(f"{model.name}: the coupling of the stick/slip elements "
                             f"{', '.join(friction_elems[j].name for j in fg.members)} depends on the state; "
                             f"use formulation='smooth' for some")
    events += friction_events
    subs_F = {fe.F: fe.F_expr for fe in friction_elems}

    def final(e):
        return sp.sympify(e).subs(subs_F) if subs_F else sp.sympify(e)

    # outputs that need the accelerations
    for b in bodies:
        for c, f in b.inertias:
            outputs += [output(model, c, "phi", f * Phi[b.index]), output(model, c, "w", f * W[b.index]),
                        output(model, c, "a", f * accel[b.index])]
    for c, _, _ in sel.tree_edges:
        outputs.append(output(model, c, "a_rel", dvel[edge_state[c.name]] if c.name in edge_state else rel_acc(c.name)))
    for c in sel.loop_edges:
        a_rel = rel_acc(c.name)
        if not a_rel.has(sp.nan):            # not defined next to an input-driven boundary
            outputs.append(output(model, c, "a_rel", a_rel))
    kinetic = sum(sp.Rational(1, 2) * _inertia(c, psyms[c.name]) * (f * W[b.index]) ** 2
                  for b in bodies for c, f in b.inertias)
    outputs += [("total.loss_power", sum(loss_terms), "W"), ("total.power_in", sum(power_terms), "W"),
                ("total.kinetic_energy", kinetic, "J"), ("total.potential_energy", sum(potential_terms), "J")]

    xs = pos + vel
    rhs = [final(e) for e in dpos + dvel]
    outputs += _boundary_outputs(model, bodies, torque, usyms, t, xs, rhs, final, rebase)
    outputs = _joined_outputs(model, bodies, joined, torque, usyms, frictions, friction_elems, kinematic_rows,
                              final, outputs, t, xs, rhs)
    names = ([f"{n}.{a}" for n, a, *_ in states] + [f"{n}.{b}" for n, _, b, *_ in states])
    roles = [(n, a) for n, a, *_ in states] + [(n, b) for n, _, b, *_ in states]   # (body or element, kind)
    numeric = {sym: c.values[k] for c in comps.values() for k, sym in psyms[c.name].items()
               if isinstance(sym, sp.Symbol)}
    start_exprs = [sp.sympify(s[3]) for s in states]          # depend on parameters (e.g. the backlash)
    starts = [float(e.subs(numeric)) for e in start_exprs] + [0.0] * len(states)
    for i, r in enumerate(sel.roots):
        starts[len(states) + i] = _periodic_start_speed(r, sel, bodies, where, comps, psyms, W, w0_val, vel) + (
            w0_val if sel.absolute else 0.0)
    declared_starts(sel, Phi, W, pos, vel, start_exprs, starts, {**numeric, w0_sym: w0_val, t: 0})
    atols = [s[4] for s in states] + [s[5] for s in states]
    speed_atol = model.experiment.get("speed_atol")
    if speed_atol is not None:      # the model's own choice for its speeds (not a smoothed friction law's slip speed)
        for i, (name, *_) in enumerate(states):
            c = comps.get(name)
            if not (c is not None and c.smoothed()):
                atols[len(states) + i] = float(speed_atol)
    mesh_speed_atol = model.experiment.get("mesh_speed_atol")
    if mesh_speed_atol is not None:  # the gear meshes' relative speeds, whose errors the impact counts see
        for i, (name, *_) in enumerate(states):
            if "mesh" in getattr(comps.get(name), "CAPABILITIES", ()):
                atols[len(states) + i] = float(mesh_speed_atol)
    units = ["rad"] * len(states) + ["rad/s"] * len(states)
    def add_quadrature(name, integrand, unit):
        xs.append(sp.Symbol(name, real=True))
        rhs.append(integrand)
        names.append(name)
        roles.append(("", "quadrature"))
        starts.append(0.0)
        atols.append(1e-9)
        units.append(unit)

    if energy:
        # per component its losses and parametric work, then the totals (the last two states)
        budget = [(f"energy.loss.{n}", sum(terms)) for n, terms in losses_of.items() if terms]
        for n, (V, elastic, parametric) in parametric_of.items():
            budget += [(f"energy.elastic.{n}", elastic), (f"energy.parametric.{n}", parametric)]
            outputs.append((f"energy.potential.{n}", V, "J"))
        for nm, e in (*budget, ("energy.dissipated", sum(loss_terms)), ("energy.input_work", sum(power_terms))):
            add_quadrature(nm, final(e), "J")

    for i in joined:        # how long the elements at a joined boundary were stuck (the master's lock-up monitor)
        mi = bodies[i].kinematic[0]
        stuck = [sp.Eq(fe.mode, 0) for (c, F, _, _), fe in zip(frictions, friction_elems) if (torque[i]).has(F)]
        if stuck:
            add_quadrature(f"{mi.name}.stuck_time", sp.Piecewise((1, sp.Or(*stuck)), (0, True)), "s")

    for b_index, terms in added.items():     # the slip against the body across a cut (TorqueInput, slip_monitor)
        for c, f, _, _ in terms:
            w_other = c.other_speed(usyms)
            if w_other is None:
                continue
            slip = w_other - final(f * W[b_index])
            add_quadrature(f"{c.name}.slip", slip, "rad")
            add_quadrature(f"{c.name}.slip_abs", sp.Abs(slip), "rad")

    balance = [c.name for c in comps.values() if c.balanced()]
    bal_speed = {}
    for name in balance:
        B, f = where[comps[name].flange.path]
        bal_speed[name] = final(f * W[B.index])
    p_syms = [w0_sym] + [sp.Symbol(n, real=True) for n, *_ in params[1:]]
    check_unique_signals(model.name, states=names, outputs=[o[0] for o in outputs], parameters=[p[0] for p in params],
                         inputs=[i[0] for i in inputs], events=[e[0] for e in events],
                         symbols=[s.name for s in [t, *xs, *p_syms, *usyms.values(), *modes]])
    exprs = [*rhs, *(e for _, e, _ in outputs), *(e for _, e in events), *start_exprs, *bal_speed.values(),
             *(x for f in friction_elems for x in (f.Fstar, f.limit, f.sliding, f.F_expr, *f.impulse))]
    used = {sym.name for e in exprs for sym in sp.sympify(e).free_symbols}
    return System(
        structure_key=structure_key(model, energy, runtime_from),
        name=model.name, t=t, n_dof=len(pos), state_roles=roles, states=xs, state_names=names, state_units=units,
        x0=starts, atol=atols,
        start_exprs=start_exprs,
        params=params, param_symbols=p_syms,
        inputs=inputs, input_symbols=[usyms[n] for n, _, _ in inputs],
        rhs=rhs, outputs=[(n, final(e), u) for n, e, u in outputs], events=[(n, final(e)) for n, e in events],
        frictions=friction_elems, friction_groups=friction_groups, balance={n: bal_speed[n] for n in balance},
        parameter_table=parameter_table(comps.values(), used),
        info=dict(smooth_friction=any(c.smoothed() for c in comps.values()),
                  bodies=[b.name for b in bodies], roots=[r.name for r in sel.roots], absolute_roots=sel.absolute,
                  tree_edges=[c.name for c, _, _ in sel.tree_edges], loop_edges=[c.name for c in sel.loop_edges],
                  analysis=dict(model.analysis), experiment=dict(model.experiment), source=model.source,
                  rebase=rebase,
                  mesh_wheels={c.name: model.inertia_on(f"{c.name}.flange_b")
                               for c in comps.values() if "mesh" in c.CAPABILITIES}),
    )


#: largest number of lossy gears coupled through kinematic constraints (their modes and quadrants make
#: 5**n cases of the constraint torques)
MAX_LOSSY = 2


@dataclass
class _GearDirection:
    """How a lossy gear's rolling direction and stuck mode are decided: by its stick/slip mode (F,
    state: its friction torque symbol and speed state) or, without a stuck mode, by the sign of w_a."""
    forward: object                 # condition: rolling forward (w_a > 0)
    backward: object                # condition: rolling backward
    stuck: object = None            # condition: stuck (mode 0), None without a stuck mode
    F: object = None
    state: int | None = None
    w_a: object = None              # the speed of its loss flange


def _lossy_slip_states(model, constrained, where, W, vel, comps, psyms, first_mode):
    """{gear: _GearDirection} for every lossy constraint.

    The gear's stuck/rolling mode is a stick/slip element whose slip speed is w_a, the speed of its
    loss flange; that needs w_a = sigma * k * x_i for one speed state x_i (k > 0 a number): the
    mode's sign is that of x_i, the rolling direction that of w_a (sigma * mode).  Where w_a is not
    (it is imposed, or tied to an imposed motion through a compliant element) the gear has no stuck
    mode: it rolls in the direction of w_a, with an event where w_a changes sign."""
    out, taken = {}, {}
    numeric = {sym: c.values[k] for c in comps.values() for k, sym in psyms[c.name].items()
               if isinstance(sym, sp.Symbol)}
    for c in constrained:
        loss = c.losses(psyms[c.name])
        if loss is None:
            continue
        B, f = where[loss.port.path]
        w_a = sp.expand(f * W[B.index])
        speeds = [v for v in vel if w_a.has(v)]
        k = sp.diff(w_a, speeds[0]) if len(speeds) == 1 else None
        if k is None or sp.simplify(w_a - k * speeds[0]) != 0 or not k.subs(numeric).is_number or k.subs(numeric) == 0:
            out[c.name] = _GearDirection(forward=w_a >= 0, backward=w_a < 0, w_a=w_a)
            continue
        i = vel.index(speeds[0])
        if i in taken:
            raise ModelError(f"{model.name}: {c.name} and {taken[i]} turn in one rigid train: one lossy gear per "
                             f"rigid train (combine their losses in one)")
        taken[i] = c.name
        mode = sp.Symbol(f"__mode_{first_mode + len(taken) - 1}", integer=True)
        sigma = 1 if float(k.subs(numeric)) > 0 else -1
        out[c.name] = _GearDirection(forward=sp.Eq(mode, sigma), backward=sp.Eq(mode, -sigma), stuck=sp.Eq(mode, 0),
                                     F=sp.Symbol(f"__F_{c.name}", real=True), state=i, w_a=w_a)
    return out


def _loss_torque(c, p, flange_torques):
    """tau_loss of a lossy constraint: its loss flange's torque minus the lossless one, that is what
    the other flanges' torques would need without losses (tau_a + tau_b / ratio for LossyGear)."""
    (pa, ca), (pb, cb) = c.constraint(p)[:2]
    return flange_torques[pa.path] - ca / cb * flange_torques[pb.path]


def solve_constraints(model, constrained, where, torque, W, t, psyms, usyms, friction_symbols, rolling):
    """The flange torques of the kinematic constraints sum_i c_ki f_i Phi_i = 0 (PartialConstraint).

    Lossless, the flange torques are tau_i = -c_i lambda_k.  At the loss flange of a lossy gear (its
    GearLosses, components/lossy_gear.py) tau = kappa (c - lambda): with the loss torque linear in
    that flange's torque, tau_loss = s tau + c, kappa = 1/(1 - s): stuck (the gear's mode 0) kappa = 1
    and c = F, the holding torque of its stick/slip element; rolling (mode +-1, direction sigma*mode
    of w_a) the quadrant's kappa and c, chosen by the sign of tau_eta = tau -+ tau_bf_a (one test per
    direction: the torque through the gear keeps its sign in both candidates).  With every free body
    at J a = its torques and imposed bodies at their acceleration, the constraints differentiated
    twice are linear in the lambdas.  ``rolling``: _lossy_slip_states.  Returns ({flange path: tau},
    events, {gear: FrictionSpec of its stuck mode})."""
    lams, gears, taus = [], [], {}
    for c in constrained:
        lam = sp.Symbol(f"__lambda_{c.name}", real=True)
        lams.append(lam)
        loss = c.losses(psyms[c.name])
        for port, coef in c.constraint(psyms[c.name]):
            if loss is not None and port is loss.port:
                kappa, bf = sp.Symbol(f"__kappa_{c.name}", real=True), sp.Symbol(f"__bf_{c.name}", real=True)
                gears.append((c, loss, kappa, bf, lam))
                taus[port.path] = kappa * (bf - coef * lam)
            else:
                taus[port.path] = -coef * lam
    total = defaultdict(lambda: sp.Integer(0), torque)
    for c in constrained:
        for port, _ in c.constraint(psyms[c.name]):
            B, f = where[port.path]
            total[B.index] += -f * taus[port.path]

    def acc(B, values):
        if B.kinematic is not None:
            kc, f = B.kinematic
            return kc.kinematics(t, psyms[kc.name], usyms)[2] / f
        return sp.sympify(total[B.index]).xreplace(values) / sum(_inertia(c, psyms[c.name]) * f * f
                                                                 for c, f in B.inertias)
    eqs = [sum(coef * where[port.path][1] * acc(where[port.path][0], {}) for port, coef in c.constraint(psyms[c.name]))
           for c in constrained]
    M = sp.Matrix([[sp.diff(e, lam) for lam in lams] for e in eqs])
    b = sp.Matrix([-sp.sympify(e).subs({lam: 0 for lam in lams}) for e in eqs])
    solution = dict(zip(lams, M.LUsolve(b) if len(lams) > 1 else [b[0] / M[0, 0]]))
    # the lossy gears coupled through the constraints (a nonzero entry of M) share their cases
    group = {c.name: k for k, c in enumerate(constrained)}
    for a in range(len(constrained)):
        for bb in range(len(constrained)):
            if a != bb and sp.simplify(M[a, bb]) != 0:
                ga, gb = group[constrained[a].name], group[constrained[bb].name]
                group = {n: (ga if g == gb else g) for n, g in group.items()}
    out, events, specs = {}, [], {}
    lossless = {lam: e for lam, e in solution.items()}
    done = set()
    for c in constrained:
        g = group[c.name]
        if g in done:
            continue
        done.add(g)
        members = [x for x in constrained if group[x.name] == g]
        mine = [gear for gear in gears if group[gear[0].name] == g]
        paths = [port.path for x in members for port, _ in x.constraint(psyms[x.name])]
        if not mine:
            for path in paths:
                out[path] = taus[path].xreplace(lossless)
            continue
        if len(mine) > MAX_LOSSY:
            raise ModelError(f"{model.name}: {len(mine)} lossy gears ({', '.join(x[0].name for x in mine)}) are coupled "
                             f"through constraints; at most {MAX_LOSSY} are supported")
        pieces = _lossy_pieces(model, mine, taus, solution, rolling, friction_symbols)
        for path in paths:
            expr = [(taus[path].xreplace(values), cond) for values, cond in pieces]
            out[path] = sp.Piecewise(*expr[:-1], (expr[-1][0], True))
        for x, loss, kappa, bf, lam in mine:
            d = rolling[x.name]
            tau = out[loss.port.path]
            tau_bf_a = loss.tau_bf_a()
            side = [(tau - tau_bf_a, d.forward), (tau + tau_bf_a, True)]
            events.append((f"{x.name}.driving_side", sp.Piecewise(*([(1, d.stuck)] if d.stuck is not None else []), *side)))
            if d.stuck is None:                        # rolling only: the direction changes where w_a does
                events.append((f"{x.name}.reverse", d.w_a))
                continue
            # stuck: held while tauLossMin(tau) <= F <= tauLossMax(tau) at w_a = 0 (Modelica's quadrant*_p/_m)
            stuck = {kappa: 1, bf: d.F}
            stuck.update({lm: e.xreplace(stuck) for lm, e in solution.items()})
            tau0 = taus[loss.port.path].xreplace(stuck)
            q1, q2, q4, q3 = loss.quadrants(tau0)
            upper = sp.Piecewise((q1, tau0 - tau_bf_a > 0), (q2, True))
            lower = sp.Piecewise((q4, tau0 + tau_bf_a > 0), (q3, True))
            specs[x.name] = FrictionSpec(limit=upper, sliding=sp.Integer(0), limit_neg=-lower, sliding_neg=sp.Integer(0))
    return out, events, specs


def _lossy_pieces(model, gears, taus, solution, rolling, friction_symbols):
    """[(values of the kappas, c's and lambdas, condition)] over the modes and quadrants of coupled lossy
    gears; the last is the default (the conditions partition the modes and the quadrant tests)."""
    per_gear = []
    for c, loss, kappa, bf, lam in gears:
        d = rolling[c.name]
        e1, e2, b1, b2 = loss.eta_mf1, loss.eta_mf2, loss.tau_bf1, loss.tau_bf2
        tau_bf_a = loss.tau_bf_a()
        forward_a, backward_b = {kappa: 1 / e1, bf: b1}, {kappa: e2, bf: -b2}
        # (values, direction condition, quadrant test: (values it is evaluated with, offset, >= 0 or < 0))
        per_gear.append([
            *([({kappa: 1, bf: d.F}, d.stuck, None)] if d.stuck is not None else []),    # stuck
            (forward_a, d.forward, (forward_a, -tau_bf_a, True)),                        # forward, a drives
            ({kappa: e2, bf: b2}, d.forward, (forward_a, -tau_bf_a, False)),             # forward, b drives
            (backward_b, d.backward, (backward_b, tau_bf_a, True)),                      # backward, b drives
            ({kappa: 1 / e1, bf: -b1}, d.backward, (backward_b, tau_bf_a, False)),       # backward, a drives
        ])
    pieces = []
    for combo in itertools.product(*per_gear):
        values = {}
        for v, _, _ in combo:
            values.update(v)
        conds = []
        for (v, mode_cond, test), (c, loss, *_) in zip(combo, gears):
            conds.append(mode_cond)
            if test is None:
                continue
            probe_values, offset, nonnegative = test
            # the quadrant test: tau_eta of this direction's first candidate, the other gears as in this case
            probe = {**values, **probe_values}
            probe.update({lam: e.xreplace(probe) for lam, e in solution.items()})
            tau_eta = taus[loss.port.path].xreplace(probe) + offset
            coupled = [name for name, F in friction_symbols if tau_eta.has(F)]
            if coupled:
                raise ModelError(f"{model.name}: {c.name}: the direction of its power flow would depend on the "
                                 f"stick/slip friction of {', '.join(coupled)} (coupled without compliance); put a "
                                 f"compliant element between them")
            conds.append(tau_eta >= 0 if nonnegative else tau_eta < 0)
        values.update({lam: e.xreplace(values) for lam, e in solution.items()})
        pieces.append((values, sp.And(*conds)))
    return pieces


def potential_rates(c, p, t, q, v, phi_a, w_a):
    """The two parts of the rate of ``c``'s potential V(q, phi_a, t), differentiated from its law (the
    potential with the coordinates as placeholders): the elastic power dV/dq q' its force takes from
    the bodies, and the parametric power dV/dphi_a w_a + dV/dt fed in by its explicit angle and time
    dependence (a mesh stiffness K(phi_P): 1/2 K'(phi_P) w_P delta^2).  The jumps of V in phi_a (a pair
    entering or leaving the mesh) are in neither: V(t) - V(0) - the elastic work holds them."""
    Q, Qd, Pa = sp.Dummy("q", real=True), sp.Dummy("v", real=True), sp.Dummy("phi_a", real=True)
    V = sp.sympify(c.law(Q, Qd, Pa, t, p).potential)
    at = {Q: q, Qd: v, Pa: phi_a}
    rates = [sp.diff(V, Q).xreplace(at) * v, (sp.diff(V, Pa) * w_a + sp.diff(V, t)).xreplace(at)]
    # d|x|/dx = sign(x) as a step whose own derivative (in the Jacobian) is 0, not a DiracDelta
    return [r.replace(sp.sign, lambda x: sp.Piecewise((1, x > 0), (-1, x < 0), (0, True))) for r in rates]


def assemble_numeric(model: Model, *, energy: bool = False):
    """The model's system in its numeric form: from the cache by structure key when it is there
    (no sympy), else assembled now and cached; the symbolic System assembles on first use.  A
    model without a structure key (a component class without source) gives the symbolic System."""
    key = structure_key(model, energy)
    symbolic = functools.partial(assemble, model, energy=energy)     # picklable, for worker processes
    cached = NumericSystem.load(key, symbolic) if key else None
    if cached is not None:
        return cached
    announce(f"assembling {model.name}")
    system = symbolic()
    if not system.structure_key:
        return system
    try:
        numeric = NumericSystem.from_system(system, symbolic)
    except (TypeError, ValueError):          # info that JSON cannot hold: not cached
        return system
    numeric.store()
    return numeric


def check_unique_signals(model_name: str, **kinds):
    """Each kind of signal (states, outputs, ...) and the symbol names are free of duplicates:
    a second ``total.loss_power`` would silently shadow the first."""
    for kind, names in kinds.items():
        dup = [n for n, k in Counter(names).items() if k > 1]
        if dup:
            raise ModelError(f"{model_name}: duplicate {kind[:-1]} name {dup[0]!r} (two components or a component "
                             f"and the assembler emit it); rename one")


def _class_sources(model: Model) -> bytes | None:
    """The defining files of every component class used (and their bases), and the code loaded
    from them: an edited or subclassed law outside the package gets a new key, re-imported or not
    (a file edited after its import must not key the old law); None when a class has no source file."""
    files, modules = {}, {}
    for c in model.components.values():
        for cls in type(c).__mro__[:-1]:                  # all but object
            try:
                path = inspect.getsourcefile(cls)
            except (TypeError, OSError):                  # OSError: defined in a REPL or python -c
                return None
            if path is None:
                return None
            if path not in files:
                try:
                    files[path] = Path(path).read_bytes()
                except OSError:
                    return None
            modules.setdefault(cls.__module__, path)
    loaded = [_loaded_code(sys.modules.get(name), name, path) for name, path in sorted(modules.items())]
    return b"".join(hashlib.sha256(files[p]).digest() for p in sorted(files)) + b"".join(loaded)


def _loaded_code(module, module_name: str, path: str) -> bytes:
    """sha256 of what ``module`` holds as loaded from ``path``: the byte code of its functions and
    of its classes' methods, and the plain constants of both (no line numbers, no addresses)."""
    h = hashlib.sha256(path.encode())
    for name, value in sorted(vars(module).items()) if module is not None else ():
        own_class = isinstance(value, type) and value.__module__ == module_name
        for member_name, member in sorted(vars(value).items()) if own_class else [("", value)]:
            key = f"{name}.{member_name}"
            code = getattr(getattr(member, "__func__", getattr(member, "fget", member)), "__code__", None)
            if code is not None and code.co_filename == path:
                h.update(key.encode())
                _feed_code(h, code)
            elif isinstance(member, _PLAIN) and not (member_name or name).startswith("__"):
                h.update(f"{key}={_stable_repr(member)}".encode())
    return h.digest()


_PLAIN = (int, float, str, bytes, bool, type(None), tuple, frozenset)


def _feed_code(h, code: types.CodeType):
    h.update(code.co_code)
    h.update(repr((code.co_names, code.co_varnames, code.co_freevars, code.co_cellvars)).encode())
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            _feed_code(h, const)
        else:
            h.update(_stable_repr(const).encode())


def _stable_repr(value) -> str:
    """repr that does not depend on the process (set order follows the string hash seed)."""
    if isinstance(value, frozenset):
        return "frozenset(" + repr(sorted(_stable_repr(v) for v in value)) + ")"
    if isinstance(value, tuple):
        return "(" + ",".join(_stable_repr(v) for v in value) + ")"
    text = repr(value)
    return "" if " at 0x" in text else text          # an object's address differs by process


def structure_key(model: Model, energy: bool, friction_runtime: int | None = None) -> str | None:
    """Identifies the generated C: the model name, component types, names and construction values,
    connections, options, the source of every component class and the code version (runtime
    parameter changes keep the key).  None when a component class has no source to hash (its C
    is then not cached on disk)."""
    sources = _class_sources(model)
    if sources is None:
        return None
    h = hashlib.sha256(code_version().encode())
    h.update(sources)
    h.update(repr(("model", model.name)).encode())
    # in declaration order: the order of components and connections fixes the state, parameter and
    # output layout of the generated code
    for name, c in model.components.items():
        h.update(repr((type(c).__module__, type(c).__qualname__, name,
                       sorted((k, repr(v)) for k, v in c.values.items()), c.balanced())).encode())
    h.update(repr(model.connections()).encode())
    h.update(repr(("energy", energy)).encode())
    if friction_runtime is None:                    # the model's own, as assemble takes it
        friction_runtime = int(model.experiment.get("friction_runtime", RUNTIME_GROUP))
    if friction_runtime != RUNTIME_GROUP:          # the default leaves the key as it was
        h.update(repr(("friction_runtime", friction_runtime)).encode())
    for key in ("speed_atol", "mesh_speed_atol"):   # in the C (the model's atol vector)
        if key in model.experiment:
            h.update(repr((key, model.experiment[key])).encode())
    return h.hexdigest()


def _subsystem(root, sel) -> set:
    """Indices of the bodies of the tree rooted at ``root``."""
    out, changed = {root.index}, True
    while changed:
        changed = False
        for _, par, child in sel.tree_edges:
            if par.index in out and child.index not in out:
                out.add(child.index)
                changed = True
    return out


def _periodic_start_speed(root, sel, bodies, where, comps, psyms, W, w0_val, vel) -> float:
    """Start speed deviation of a free root such that, for the driveline taken as rigid, the speed
    oscillation caused by the harmonic sources has zero mean (the idle speed holds at w0 on average
    instead of drifting by half a swing).  ``vel``: the speed state symbols (set to zero)."""
    numeric = {sym: c.values[k] for c in comps.values() for k, sym in psyms[c.name].items() if isinstance(sym, sp.Symbol)}
    numeric[sp.Symbol("w0", real=True)] = w0_val
    zero = {s: 0 for s in vel}
    members = _subsystem(root, sel)                 # only bodies reached from this root count
    ratio = {}
    for b in bodies:
        if b.kinematic is None and b.index in W:
            wb = float(sp.sympify(W[b.index]).subs(zero).subs(numeric)) if w0_val else 0.0
            ratio[b.index] = wb / w0_val if w0_val else 0.0
    j_eff = sum(_inertia(c, c.values) * f * f * ratio.get(b.index, 0.0) ** 2 for b in bodies for c, f in b.inertias
                if b.index in members)
    offset = 0.0
    for c in comps.values():
        periodic = c.periodic_torque()
        if periodic is not None and j_eff > 0:
            B, f = where[c.flange.path]
            if B.index not in members or B.index not in ratio:
                continue
            w_c, terms = periodic
            # speed of the flange swings by sum A sin(k w t + ph)/(J k w); reflected to the root
            offset += f * ratio[B.index] * sum(A * math.sin(ph) / (j_eff * k * w_c) for k, A, ph in terms)
    return offset


def _boundary_outputs(model, bodies, torque, usyms, t, xs, rhs, final, rebase=()):
    """Torque on every input-driven boundary flange (capability 'cut') and its linearization.

    ``<mi>.tau``: torque the part applies to the boundary flange; ``<mi>.stiffness`` and
    ``<mi>.damping``: minus its partial derivatives with respect to the inputs ``<mi>.phi`` and
    ``<mi>.w``; ``<mi>.tau_rate``: its time derivative with the inputs frozen.  A co-simulation
    master hands these to a TorqueInput with coupling='linearized' on the other side.  The
    derivatives hold the smoothed switches atan(sigma*x) of a law (xi, the smoothed sgn) fixed:
    their slope ~sigma holds only within 1/sigma of the switch, far less than a communication
    step moves (the clutch's xi would give stiffness spikes of 1e5 N*m/rad at the stage change).
    A joined boundary's derivatives hold the bodies hanging from it at their absolute motion (the
    relative states move with the input, as the rebase table says): the other part's body moves
    against a flywheel that keeps its own motion.
    """
    out = []
    for b in bodies:
        cut = b.kinematic[0].motion_inputs() if b.kinematic is not None else None
        if cut is None:
            continue
        mi, f = b.kinematic
        T = final(torque[b.index] / f)
        held = {a: sp.Dummy() for a in T.atoms(sp.atan)}
        back = {v: k for k, v in held.items()}
        Th = T.xreplace(held)

        def d(x):
            return sp.diff(Th, x).xreplace(back)
        u_phi, u_w = (usyms[name] for name in cut)
        rate = d(t) + sum(d(x) * dx for x, dx in zip(xs, rhs) if T.has(x))
        d_phi, d_w = d(u_phi), d(u_w)
        u_a = usyms.get(mi.acceleration_input() or "", None)
        for name, state, coef, _ in rebase:            # (a stuck element's torque does not depend on them)
            if name == cut[0]:
                d_phi += coef * d(xs[state])
                rate -= coef * d(xs[state]) * u_w       # the rate with the input frozen: not its speed
            elif name == cut[1]:
                d_w += coef * d(xs[state])
                rate -= coef * d(xs[state]) * u_a
        out += [output(model, mi, "tau", T), output(model, mi, "stiffness", -d_phi),
                output(model, mi, "damping", -d_w), output(model, mi, "tau_rate", rate)]
    return out


def _rebase_table(model, bodies, joined, sel, where, psyms, edge_state, states, frictions) -> list[tuple]:
    """What a co-simulation step's start does with the jumps of a joined boundary's inputs.

    The bodies hanging from such a boundary (MotionInput, acceleration='joined') have relative
    states; when the master sets the boundary's angle and speed at a communication point, they
    jump by the other part's correction of its own motion.  A slipping element's body must not
    jump with them (its own inertia carries its motion: it would take the other body's error,
    the heavier body riding on the lighter one's), so the relative states across it take up the
    jump; a stuck one's body follows the input.  Rows (input, state, coefficient, mode index or -1):
    ``x[state] += coefficient * jump of u[input]`` unless that mode is 0 (stuck)."""
    rows = []
    mode_of = {c.name: j for j, (c, *_) in enumerate(frictions)}
    n_pos = len(states)
    for c, parent, child in sel.tree_edges:
        if parent.index not in joined:
            continue
        mi, f = parent.kinematic
        n = sp.sympify(c.ratio(psyms[c.name]))
        fa, fb = where[c.flange_a.path][1], where[c.flange_b.path][1]
        coef = (-n * fa if where[c.flange_b.path][0] is child else sp.sympify(fb)) / f
        if not coef.is_number:
            raise ModelError(f"{model.name}: {c.name}: its ratio depends on a parameter; it cannot hang from "
                             f"the joined boundary {mi.name} (use acceleration='input')")
        i = edge_state[c.name]
        m = mode_of.get(c.name, -1)
        phi_in, w_in = mi.motion_inputs()
        rows += [(phi_in, i, float(coef), m), (w_in, n_pos + i, float(coef), m)]
    return rows


def _joined_outputs(model, bodies, joined, torque, usyms, frictions, friction_elems, kinematic_rows, final,
                    outputs, t, xs, rhs):
    """``outputs`` with ``<mi>.inertia`` and ``<mi>.a_ref`` of every joined boundary (MotionInput,
    acceleration='joined') and its ``<mi>.tau_rate`` made the slope of ``tau + inertia*a_ref``.

    ``inertia``: minus the derivative of the boundary torque by the input acceleration, with the stuck
    elements' torques solved kinematically (their bodies following the input): the inertia a stuck
    element holds at the cut (0 while every element slips).  ``a_ref``: the joined acceleration the
    torque ``<mi>.tau`` was solved at.  A TorqueInput across the cut applies
    ``tau + inertia*(a_ref - a)``: its body then moves with the joined inertia, driven by
    ``tau + inertia*a_ref`` (stuck: the engine's torque), whose slope ``tau_rate`` carries over the
    step while ``inertia`` and ``a_ref`` are held (the predictor's ramps)."""
    out = list(outputs)
    for i, a_joined in joined.items():
        mi, f = bodies[i].kinematic
        a_in = usyms[mi.acceleration_input()]
        T = torque[i] / f
        held, stuck = sp.Integer(0), []
        for (c, F, _, k), fe in zip(frictions, friction_elems):
            if not T.has(F):
                continue
            row = kinematic_rows[k]            # the element's relative acceleration, its body following the input
            F_kin = -row.subs(F, 0) / sp.diff(row, F)
            held += sp.Piecewise((-sp.diff(T.subs(F, F_kin), a_in), sp.Eq(fe.mode, 0)), (0, True))
            stuck.append(sp.Eq(fe.mode, 0))
        # while every element slips (inertia 0) the input's own acceleration, not the joined one
        a_ref = sp.Piecewise((a_joined, sp.Or(*stuck)), (a_in, True)) if stuck else a_in
        held, a_ref = final(held), final(a_ref)
        out += [output(model, mi, "inertia", held), output(model, mi, "a_ref", a_ref)]
        atans = {a: sp.Dummy() for a in a_ref.atoms(sp.atan)}       # held switches, as _boundary_outputs
        a_h, back = a_ref.xreplace(atans), {v: k for k, v in atans.items()}
        rate_a = (sp.diff(a_h, t) + sum(sp.diff(a_h, x) * dx for x, dx in zip(xs, rhs) if a_h.has(x))).xreplace(back)
        k = next(j for j, o in enumerate(out) if o[0] == f"{mi.name}.tau_rate")
        out[k] = (out[k][0], out[k][1] + held * rate_a, out[k][2])
    return out


def output(model: Model, c, key: str, expr, *, of_law: bool = False) -> tuple:
    """The output ``<c>.<key>`` with the SI unit its class declares (Component.OUTPUTS); ``of_law``:
    one the assembler makes of a law's energy terms or friction, whose unit Law fixes otherwise."""
    unit = type(c).output_units().get(key) or (LAW_OUTPUT_UNITS.get(key) if of_law else None)
    if unit is None:
        raise ModelError(f"{model.name}: {c.name} gives the output {key!r}, but {type(c).__qualname__} declares no "
                         f"unit for it: add it to the class's OUTPUTS")
    return f"{c.name}.{key}", expr, unit


def _inertia(c, values):
    """The moment of inertia of the rigid body ``c`` in ``values`` (numbers or symbols)."""
    return values[c.INERTIA[0]]
