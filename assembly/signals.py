"""Signal connections (Modelica's RealOutput -> RealInput): a component's signal port reads the
value of the signal source connected to it, passed to its law under the port's name."""
from __future__ import annotations

import sympy as sp

from ..components.base import PartialSignalSource
from .model import Model, ModelError


def signal_inputs(model: Model, t, psyms) -> tuple[dict, list]:
    """({component name: {signal port: value expression}}, the sources' event indicators)."""
    outputs, events = {}, []
    for c in model.components.values():
        if isinstance(c, PartialSignalSource):
            sig = c.signal(t, psyms[c.name])
            outputs[c.y.path] = sig.value
            events += [(f"{c.name}.{k}", e) for k, e in sig.events.items()]
    values = {}
    for a, b in model.port_connections():
        if a.kind != "signal":
            continue
        src, dst = (a, b) if a.path in outputs else (b, a)
        if src.path not in outputs or dst.path in outputs:
            raise ModelError(f"{model.name}: the signal connection {a.path} -- {b.path} must join the output y of a "
                             f"signal source to a signal input")
        inputs = values.setdefault(dst.component.name, {})
        if dst.name in inputs:
            raise ModelError(f"{model.name}: the signal input {dst.path} is connected to two sources")
        inputs[dst.name] = outputs[src.path]
    return values, events


def start_speeds(sel, W, vel, starts: list, n_states: int, known: dict) -> None:
    """Speed starts from the inertias that declare one (Inertia.w_start, Modelica's w(start=...)),
    in place: the speed state of each such body (a root's deviation from w0, or the relative speed
    of the tree edge to its parent) solves W_body = w_start.  A body without a declared start keeps
    its default (it turns rigidly with its parent).  ``W``: body index -> speed expression in the
    ``vel`` symbols; ``known``: numbers for the parameters, w0 and t (= 0)."""
    declared = {b.index: w / f for b in sel.order for c, f in b.inertias if (w := c.start_speed()) is not None}
    if not declared:
        return
    own = {r.index: i for i, r in enumerate(sel.roots)}
    own.update({child.index: len(sel.roots) + k for k, (_, _, child) in enumerate(sel.tree_edges)})
    known = dict(known)
    for b in sel.order:
        if b.index not in own:                  # imposed motion
            continue
        i = own[b.index]
        if b.index in declared:                 # W is linear in the body's own speed state
            e = sp.sympify(W[b.index]).subs(known)
            slope, at_zero = float(sp.diff(e, vel[i])), float(e.subs(vel[i], 0))
            starts[n_states + i] = (declared[b.index] - at_zero) / slope
        known[vel[i]] = starts[n_states + i]
