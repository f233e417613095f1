"""The driveline as a schematic, laid out from the model graph (gearrattle draw): the rigid bodies of
the assembler (:func:`gearrattle.assembly.assembler.merge_bodies`) at grid positions, the compliant
elements between them, the one-flange elements attached to them.

Layout: the body the excitation source drives (or the analysis reference, else the first body) sits
at the left; a depth-first walk over the compliant elements puts the far body of a shaft, spring or
clutch one column to the right and the wheel of a gear mesh one row below its pinion (the paper's
Fig. 1); a taken place moves the body half a column right (twice), then a row down.  What each symbol is comes from the declared
capabilities (``mesh``, ``friction``, ``periodic``, ``periodic_motion``), never from names; the
labels are each component's name and its first declared parameters (a body's: every rigid component
in it, inertias, gears and imposed motions).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..assembly.assembler import merge_bodies
from ..components.base import PartialCompliant, PartialOneFlange, PartialRigid
from .frf import motion_sources, torque_sources

#: parameters shown per component (the first ones its class declares)
LABEL_PARAMS = 3


@dataclass
class BodyBox:
    name: str
    x: float
    y: float
    inertia: float | None          # kg*m^2 (None: kinematic)
    kind: str                      # "inertia", "ground" or "motion"
    label: str


@dataclass
class Link:
    name: str
    kind: str                      # "mesh", "clutch" or "spring"
    a: str                         # body names at flange_a and flange_b
    b: str
    label: str


@dataclass
class Attachment:
    name: str
    kind: str                      # "engine" (periodic torque) or "load" (any other one-flange element)
    body: str
    label: str


@dataclass
class Schematic:
    model: str
    bodies: dict[str, BodyBox] = field(default_factory=dict)
    links: list[Link] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)


def _value_text(value, unit: str) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return f"{value:.3g} {unit}".rstrip() if unit not in ("", "1") else f"{value:.3g}"
    return ""


def component_label(c) -> str:
    """The component's name and its first :data:`LABEL_PARAMS` numeric parameters with units."""
    shown = []
    for key, spec in type(c).PARAMS.items():
        # a balancing source's mean is set from the losses (System.resolve_parameters), not its stored 0
        text = "balance" if key == "mean" and c.balanced() else _value_text(c.values.get(key), spec.unit)
        if text:
            shown.append(f"{key} = {text}")
        if len(shown) == LABEL_PARAMS:
            break
    return "\n".join([c.name, *shown])


def _body_kind(body) -> str:
    if body.kinematic is None:
        return "inertia"
    return "motion" if "periodic_motion" in body.kinematic[0].CAPABILITIES else "ground"


def driveline_schematic(model) -> Schematic:
    """The :class:`Schematic` of ``model`` (a Model)."""
    bodies, where = merge_bodies(model)
    out = Schematic(model.name)
    links, attached = [], []
    for c in model.components.values():
        if isinstance(c, PartialCompliant):
            kind = "mesh" if "mesh" in c.CAPABILITIES else "clutch" if "friction" in c.CAPABILITIES else "spring"
            links.append(Link(c.name, kind, where[c.flange_a.path][0].name, where[c.flange_b.path][0].name,
                              component_label(c)))
        elif isinstance(c, PartialOneFlange):
            kind = "engine" if c.name in torque_sources(model) else "load"
            attached.append(Attachment(c.name, kind, where[c.flange.path][0].name, component_label(c)))
    start = _start_body(model, bodies, where, attached)
    places = _place(start, [b.name for b in bodies], links)
    for b in bodies:
        x, y = places[b.name]
        inertia = sum(c.values[c.INERTIA[0]] * f * f for c, f in b.inertias) if b.inertias else None
        comps = list(dict.fromkeys(pt.component for pt, _ in b.ports if isinstance(pt.component, PartialRigid)))
        label = "\n".join(component_label(c) for c in comps) if comps else b.name
        out.bodies[b.name] = BodyBox(b.name, x, y, inertia, _body_kind(b), label)
    out.links, out.attachments = links, attached
    return out


def _start_body(model, bodies, where, attached) -> str:
    engines = [a.body for a in attached if a.kind == "engine"]
    motions = [where[model.components[n].flange.path][0].name for n in motion_sources(model)]
    ref = model.analysis.get("reference")
    if engines or motions:
        return (engines + motions)[0]
    for b in bodies:
        if ref is not None and any(c.name == ref for c, _ in b.inertias):
            return b.name
    return bodies[0].name


def _place(start: str, names: list[str], links: list[Link]) -> dict[str, tuple[float, float]]:
    """Grid places: depth-first from ``start``; a mesh's far body one row below, any other one column
    to the right; a taken place moves the body right, then down.  Bodies not reached start new columns."""
    adjacent = {n: [] for n in names}
    for link in links:
        adjacent[link.a].append((link, link.b))
        adjacent[link.b].append((link, link.a))
    places, taken = {}, set()

    def put(name, x, y):
        step = 0
        while (x, y) in taken:                 # along the row by half columns, then a row down
            step += 1
            x, y = (x + 0.5, y) if step % 3 else (x - 1.0, y - 1)
        places[name] = (x, y)
        taken.add((x, y))

    def walk(name):
        x, y = places[name]
        for link, other in adjacent[name]:
            if other in places:
                continue
            put(other, x, y - 1) if link.kind == "mesh" else put(other, x + 1, y)
            walk(other)

    for root in [start] + [n for n in names if n != start]:
        if root not in places:
            put(root, max((p[0] for p in places.values()), default=-1) + 1 if places else 0, 0)
            walk(root)
    return places


def disc_height(inertia: float | None, smallest: float, largest: float) -> float:
    """A body's drawn height (grid rows): 0.25 to 0.8, growing with log J (a kinematic body 0.5)."""
    if inertia is None or not inertia > 0 or not largest > smallest:
        return 0.5
    return 0.25 + 0.55 * (math.log(inertia) - math.log(smallest)) / (math.log(largest) - math.log(smallest))
