"""The driveline drawn: a model's component graph laid out as a torsional schematic.

:func:`layout` places every component of a :class:`~gearrattle.assembly.Model` on a grid, the way
driveline schematics are drawn (the seed paper's Fig. 1): the driving source on the left, the
shaft line running right through the bodies and compliant elements, each gear mesh going down to a
parallel shaft that runs right again, one-flange elements (drags, further sources) after the body
they act on.  It reads only the graph and what each component declares (its ports and its
``SYMBOL``), never the names.  :func:`gearrattle.analysis.plots.plot_schematic` draws the result;
``gearrattle draw MODEL --out FILE.svg`` is the command line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["SYMBOLS", "Placed", "Schematic", "disc_heights", "label_lines", "layout"]

#: the symbols a component may declare (Component.SYMBOL) and what they show
SYMBOLS = {
    "disc": "a rigid body (inertia) as a disc seen edge-on",
    "spring": "a torsional spring", "damper": "a torsional damper", "spring_damper": "spring and damper in parallel",
    "clutch": "a spring with a friction element (a clutch damper: hysteresis, stick/slip)",
    "friction": "a friction element alone (a clutch or brake: Coulomb friction, stick/slip)",
    "mesh": "a gear pair with backlash between two shafts",
    "gear": "an ideal (rigid) gear between two shafts",
    "drag": "a drag (damper) to ground", "ground": "the ground (fixed flange)",
    "torque": "a torque source", "motion": "an imposed motion (speed source)",
    "signal": "a signal source (Modelica.Blocks.Sources), drawn above what it drives",
    "box": "any other element, a labelled box",
}
#: symbols that lead to a parallel shaft one row down
_DOWN = frozenset({"mesh", "gear"})
#: how many parameters of a component its label shows (the first ones it declares)
LABEL_PARAMS = 2


@dataclass
class Placed:
    """One component on the grid: column ``x``, row ``y`` (down is +), ``vertical`` for a mesh or
    gear drawn between two shafts."""
    name: str
    symbol: str
    x: int
    y: int
    vertical: bool = False


@dataclass
class Schematic:
    """Where every component sits, and the connections between them as (component, port) pairs."""
    title: str
    placed: dict[str, Placed] = field(default_factory=dict)
    connections: list[tuple[tuple[str, str], tuple[str, str]]] = field(default_factory=list)
    #: (component, port) of the signal ports (PORT_KINDS "signal"): their connections are drawn dashed
    signal_ports: set[tuple[str, str]] = field(default_factory=set)
    labels: dict[str, list[str]] = field(default_factory=dict)

    @property
    def size(self) -> tuple[int, int]:
        """(columns, rows) the drawing spans."""
        xs = [p.x for p in self.placed.values()] or [0]
        ys = [p.y for p in self.placed.values()] or [0]
        return max(xs) - min(xs) + 1, max(ys) - min(ys) + 1


def _symbol(comp) -> str:
    sym = getattr(type(comp), "SYMBOL", "box")
    return sym if sym in SYMBOLS else "box"


def _is_signal(comp, port: str) -> bool:
    return getattr(comp, "PORT_KINDS", {}).get(port) == "signal"


def _neighbours(model) -> dict[str, dict[str, list[tuple[str, str]]]]:
    """{component: {port: [(other component, other port)]}}, in the order of the connections."""
    out = {name: {port: [] for port in comp.PORTS} for name, comp in model.components.items()}
    for pa, pb in model.port_connections():
        a, b = (pa.component.name, pa.name), (pb.component.name, pb.name)
        out[a[0]][a[1]].append(b)
        out[b[0]][b[1]].append(a)
    return out


def _root(model, nbrs) -> str:
    """The component drawn leftmost: the source (torque, else motion) on the analysis reference
    body, else the first source, else the reference body, else the first component."""
    comps = model.components
    ref = (getattr(model, "analysis", None) or {}).get("reference")
    on_ref = {o for lst in nbrs.get(ref, {}).values() for o, _ in lst}
    for symbol in ("torque", "motion"):
        sources = [n for n, c in comps.items() if _symbol(c) == symbol]
        if sources:
            return next((n for n in sources if n in on_ref), sources[0])
    return ref if ref in comps else next(iter(comps))


def label_lines(comp) -> list[str]:
    """The name, the type and the first declared numeric parameters with their SI units."""
    lines = [comp.name, type(comp).__name__]
    for pname, spec in comp.PARAMS.items():
        v = comp.values.get(pname)
        if len(lines) >= 2 + LABEL_PARAMS:
            break
        # a parameter that also takes words ("balance") may hold a placeholder number: not shown
        if isinstance(v, (int, float)) and not isinstance(v, bool) and not getattr(spec, "words", None):
            unit = "" if spec.unit in ("", "1") else f" {spec.unit}"
            lines.append(f"{pname} = {v:.3g}{unit}")
    return lines


def disc_heights(model, *, low: float = 0.3, high: float = 0.9) -> dict[str, float]:
    """Drawn height of each body (its declared inertia parameter, Component.INERTIA), from ``low``
    for the lightest to ``high`` for the heaviest on a log scale (the paper's Fig. 1 shows sizes)."""
    J = {n: c.values.get(c.INERTIA[0]) for n, c in model.components.items() if getattr(c, "INERTIA", None)}
    J = {n: float(v) for n, v in J.items() if isinstance(v, (int, float)) and v > 0}
    if not J:
        return {}
    lo, hi = math.log10(min(J.values())), math.log10(max(J.values()))
    return {n: low + (high - low) * ((math.log10(v) - lo) / (hi - lo) if hi > lo else 1.0) for n, v in J.items()}


def layout(model) -> Schematic:
    """Every component of ``model`` on the grid (see the module docstring); components not
    reachable from the root (a second, unconnected chain) start new rows below."""
    nbrs = _neighbours(model)
    comps = model.components
    sch = Schematic(title=model.name)
    taken: set[tuple[int, int]] = set()

    def place(name: str, x: int, y: int, vertical: bool = False, step: int = 1) -> Placed:
        while (x, y) in taken:                  # the next free row below (above for step -1)
            y += step
        p = Placed(name, _symbol(comps[name]), x, y, vertical)
        sch.placed[name] = p
        taken.add((x, y))
        return p

    def walk(name: str, entry: str | None) -> None:
        here = sch.placed[name]
        first = True
        for port in comps[name].PORTS:
            if port == entry:
                continue
            signal = _is_signal(comps[name], port)
            for other, _ in nbrs[name][port]:
                if other in sch.placed:
                    continue
                if signal:                          # a signal source sits above what it drives
                    place(other, here.x, here.y - 1, step=-1)
                elif _symbol(comps[other]) in _DOWN:
                    # a mesh hangs below the body it meshes with, its other side a row further down
                    place(other, here.x, here.y + 1, vertical=True)
                elif here.vertical:
                    place(other, here.x, here.y + 1)
                elif first or len(comps[other].PORTS) == 1:
                    place(other, here.x + 1, here.y)
                    first = False
                else:
                    place(other, here.x + 1, here.y + 1)
                walk(other, _entry(name, other))

    def _entry(src: str, dst: str) -> str | None:
        """The port of ``dst`` through which the walk reached it from ``src``."""
        for port, lst in nbrs[dst].items():
            if any(o == src for o, _ in lst):
                return port
        return None

    for start in [_root(model, nbrs)] + list(comps):
        if start in sch.placed:
            continue
        row = 0 if not taken else max(y for _, y in taken) + 2    # a chain of its own, below
        place(start, 0, row)
        walk(start, None)
    sch.connections = [((pa.component.name, pa.name), (pb.component.name, pb.name))
                       for pa, pb in model.port_connections()]
    sch.labels = {name: label_lines(comp) for name, comp in comps.items()}
    sch.signal_ports = {(name, port) for name, comp in comps.items() for port in comp.PORTS if _is_signal(comp, port)}
    return sch
