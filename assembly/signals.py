"""Signal connections (Modelica's RealOutput -> RealInput): a component's signal port reads the
value of the signal source connected to it, passed to its law under the port's name."""
from __future__ import annotations

import sympy as sp

from ..components.base import PartialSignalSource
from .model import Model, ModelError


def signal_inputs(model: Model, t, psyms) -> tuple[dict, list]:
    """({component name: {signal input port: value expression}}, the sources' event indicators).
    A source may read signals itself (Product): values are resolved source by source, upstream first."""
    sources = {c.name: c for c in model.components.values() if isinstance(c, PartialSignalSource)}
    feeds = {}                                   # input port path -> the output port that feeds it
    for a, b in model.port_connections():
        if a.kind != "signal":
            continue
        src, dst = (a, b) if _is_output(a) else (b, a)
        if not _is_output(src) or _is_output(dst):
            raise ModelError(f"{model.name}: the signal connection {a.path} -- {b.path} must join the output of a "
                             f"signal source to a signal input")
        if dst.path in feeds:
            raise ModelError(f"{model.name}: the signal input {dst.path} is connected to two sources")
        feeds[dst.path] = src
    outputs, events = {}, []

    def output(c, chain=()):
        if c.name in chain:
            raise ModelError(f"{model.name}: the signals form a loop through {', '.join(chain)}")
        if c.name not in outputs:
            sig = c.signal(t, {**psyms[c.name], **inputs_of(c, (*chain, c.name))})
            outputs[c.name] = sig.value
            events.extend((f"{c.name}.{k}", e) for k, e in sig.events.items())
        return outputs[c.name]

    def inputs_of(c, chain=()):
        return {p.name: output(feeds[p.path].component, chain) for p in c.ports
                if p.kind == "signal" and p.path in feeds}
    for c in sources.values():
        output(c)
    values = {c.name: inputs_of(c) for c in model.components.values() if not isinstance(c, PartialSignalSource)}
    return {k: v for k, v in values.items() if v}, events


def _is_output(port) -> bool:
    return port.name in port.component.SIGNAL_OUTPUTS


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
