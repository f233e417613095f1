"""A driveline model: components wired by acausal flange connections in a networkx graph.

Declaring (this module) is separate from compiling (:func:`gearrattle.assembly.assemble`):
the graph can be inspected, drawn and checked before any equation is formed.
"""
from __future__ import annotations

import re

import networkx as nx

from ..components.base import Component, ParameterError, Port, check_component_name, shown
from ..components.errors import UserError


class ModelError(UserError):
    """A wiring error: the message names the components and ports involved."""


#: Longest model name (it names files, FMUs and messages).
MODEL_NAME_MAX = 100
#: Letters and digits of any script, space and _ - . , + ( ) [ ]: no quote, slash, star, brace,
#: backslash or control character that could end a comment or string in generated code or XML.
_MODEL_NAME = re.compile(r"[\w .,+()\[\]-]{1,%d}" % MODEL_NAME_MAX)


def check_model_name(name) -> str:
    """``name`` if it may name a model, else ModelError (one line)."""
    if not isinstance(name, str) or not _MODEL_NAME.fullmatch(name) or not name.strip():
        raise ModelError(f"model name {shown(name)} must be 1 to {MODEL_NAME_MAX} letters, digits, spaces "
                         f"or _ - . , + ( ) [ ]")
    return name


class Model:
    """Components (graph nodes) and flange connections (graph edges, with the two port names)."""

    def __init__(self, name: str = "model", components=(), connections=()):
        self.name = name                  # validated (property)
        self.graph = nx.MultiGraph()
        self.analysis: dict = {}          # e.g. {"reference": "flywheel", "meshes": [...]}
        self.experiment: dict = {}        # e.g. {"t_end": 3.0, "sample_rate": 1e4, "speed": 78.5}
        self.source: str | None = None    # file the model was read from, for messages
        for c in components:
            self.add(c)
        for a, b in connections:
            self.connect(a, b)

    @property
    def name(self) -> str:
        return self._name

    @name.setter
    def name(self, value):
        self._name = check_model_name(value)

    # --- declaring ---------------------------------------------------------------------
    def add(self, *components: Component):
        for c in components:
            if not isinstance(c, Component):
                raise ModelError(f"{self.name}: {c!r} is not a component")
            try:
                check_component_name(c.name)           # again: the attribute may have changed
            except ParameterError as e:
                raise ModelError(f"{self.name}: {e}") from None
            if c.name in self.graph:
                raise ModelError(f"{self.name}: duplicate component name {c.name!r}")
            self.graph.add_node(c.name, component=c)
        return components[0] if len(components) == 1 else components

    def _port(self, ref) -> Port:
        if isinstance(ref, Port):
            if ref.component.name not in self.graph or self.graph.nodes[ref.component.name]["component"] is not ref.component:
                raise ModelError(f"{self.name}: port {ref.path} belongs to a component not in the model")
            return ref
        if isinstance(ref, str) and ref.count(".") == 1:
            cname, pname = ref.split(".")
            if cname not in self.graph:
                raise ModelError(f"{self.name}: connection to unknown component {cname!r} ({ref})")
            comp = self.graph.nodes[cname]["component"]
            if pname not in comp.PORTS:
                raise ModelError(f"{self.name}: {type(comp).__name__} {cname!r} has no port {pname!r} "
                                 f"(ports: {', '.join(comp.PORTS)})")
            return getattr(comp, pname)
        raise ModelError(f"{self.name}: {ref!r} is not a port (write 'component.port')")

    def connect(self, a, b):
        """Acausal connection: equal angles, torques summing to zero."""
        pa, pb = self._port(a), self._port(b)
        if pa.kind != pb.kind:
            raise ModelError(f"{self.name}: cannot connect {pa.path} ({pa.kind}) to {pb.path} ({pb.kind})")
        if pa is pb:
            raise ModelError(f"{self.name}: cannot connect {pa.path} to itself")
        self.graph.add_edge(pa.component.name, pb.component.name, ports=(pa, pb),
                            key=f"{pa.path}--{pb.path}")

    # --- inspecting --------------------------------------------------------------------
    @property
    def components(self) -> dict[str, Component]:
        return {n: d["component"] for n, d in self.graph.nodes(data=True)}

    def __getitem__(self, name) -> Component:
        try:
            return self.graph.nodes[name]["component"]
        except KeyError:
            raise ModelError(f"{self.name}: no component named {name!r}") from None

    def connections(self) -> list[tuple[str, str]]:
        return [(a.path, b.path) for a, b in self.port_connections()]

    def port_connections(self) -> list[tuple[Port, Port]]:
        return [d["ports"] for _, _, d in self.graph.edges(data=True)]

    def inertia_on(self, port: str) -> str | None:
        """The component with an inertia parameter ``J`` connected to ``port`` ("mesh1.flange_b"), or None."""
        for a, b in self.connections():
            for mine, other in ((a, b), (b, a)):
                comp = self.components.get(other.split(".")[0]) if mine == port else None
                if comp is not None and "J" in comp.PARAMS:
                    return comp.name
        return None

    def __repr__(self):
        return f"<Model {self.name}: {self.graph.number_of_nodes()} components, {self.graph.number_of_edges()} connections>"
