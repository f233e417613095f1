"""Signal connections (Modelica's RealOutput -> RealInput): a component's signal port reads the
value of the signal source connected to it, passed to its law under the port's name."""
from __future__ import annotations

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
