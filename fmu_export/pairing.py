"""The pairing table of a cut driveline: which output of one FMU feeds which input of another
(:class:`Interface` rows, written by ``gearrattle export-fmu --cut ... --pairing FILE.json``).

The file is ``{"pairing": [rows], "analysis": {roles}}``: the rows, and the analysis roles of the
cut model (``Cut.analysis_roles``: transient, reference inertia, meshes, the friction element at
the cut and its slip-speed variable) so that ``gearrattle cosim --fmus`` rates the run from
declared roles, not from variable names.  A plain list of rows (older files) has no roles.

A light module (no model code): the co-simulation of given FMUs and the SSP writer need only this."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from .errors import CosimUserError

__all__ = ["Interface", "KEEP_CHOICES", "plain_pairing", "load_pairing", "load_cut_file", "cut_file_text"]

#: which side keeps a component cut at: auto (the side on which a stick/slip element keeps exact
#: stick phases, cut.choose_keep; else a), a (the side of its flange_a), b (of its flange_b)
KEEP_CHOICES = ("auto", "a", "b")


@dataclass(frozen=True)
class Interface:
    """One row of the pairing table: ``target.input := factor * source.output``.

    ``derivative`` is the source output that is the time derivative of ``output`` (handed to the
    target as a first-order input derivative); ``None``: the master extrapolates it.
    """

    source: str
    output: str
    target: str
    input: str
    unit: str
    derivative: str | None = None
    factor: float = 1.0
    linearization: bool = False     # a row of the linearized interface: held over the step
    held: bool = False              # held in the corrector passes too (an added inertia and its acceleration:
    #                                 ramped from a stuck to a slipping end it would mix the two)


    def __str__(self):
        f = "" if self.factor == 1.0 else f"{self.factor:.12g} * "
        d = ("held" if self.linearization else f"{self.source}.{self.derivative}" if self.derivative
             else "master extrapolates")
        return f"{self.target}.{self.input} := {f}{self.source}.{self.output}  [{self.unit}]  (d/dt: {d})"

    def to_dict(self) -> dict:
        return dict(source=self.source, output=self.output, target=self.target, input=self.input,
                    unit=self.unit, derivative=self.derivative, factor=self.factor,
                    linearization=self.linearization, **({"held": True} if self.held else {}))

    @classmethod
    def from_dict(cls, d) -> "Interface":
        return cls(**d)


def plain_pairing(pairing) -> list[Interface]:
    """The pairing without the linearized interface: only torque and motion are exchanged.

    For masters that hand over no input derivatives (fmpy's SSP runner): the linearization is
    right only together with the torque's rate (``<motion input>.tau_rate``, the slope of the
    torque with the other side's motion frozen) as the torque input's derivative; held constant
    over a step it would pull the shaft back to its angle at the step's start.  Here the torque's
    derivative is left to the master (extrapolated), and the TorqueInput's stiffness and damping
    stay at their start values, 0: the plain torque input.
    """
    out = []
    for c in pairing:
        if c.linearization:
            continue
        if c.derivative and c.derivative.endswith(".tau_rate"):
            c = dataclasses.replace(c, derivative=None)
        out.append(c)
    return out


def cut_file_text(pairing, analysis: dict) -> str:
    """The JSON of a pairing file (module docstring)."""
    return json.dumps({"pairing": [c.to_dict() for c in pairing], "analysis": analysis}, indent=2) + "\n"


def _read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except OSError as e:
        raise CosimUserError(f"{path}: cannot read the pairing file ({e.strerror or e})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CosimUserError(f"{path}: not a JSON pairing table ({e})") from None


def _check_roles(path, roles) -> None:
    """One line naming the file and the role that is not what Cut.analysis_roles writes."""
    def bad(what):
        raise CosimUserError(f"{path}: analysis.{what}")
    if not isinstance(roles, dict):
        bad(f" must be a table of roles, got {type(roles).__name__}")
    if not isinstance(roles.get("transient", 0.0), (int, float)) or isinstance(roles.get("transient"), bool):
        bad("transient must be a time in s")
    if not isinstance(roles.get("reference") or "", str):
        bad("reference must be the name of an inertia")
    meshes = roles.get("meshes", [])
    if not (isinstance(meshes, list) and all(isinstance(m, str) for m in meshes)):
        bad("meshes must be a list of component names")
    fr = roles.get("friction")
    if fr is not None and not (isinstance(fr, dict) and all(isinstance(fr.get(k), str)
                                                             for k in ("element", "part", "slip_speed"))):
        bad("friction must be {element, part, slip_speed} (names)")
    if fr is not None and not isinstance(fr.get("stuck_time", ""), str):
        bad("friction.stuck_time must be the name of a state")
    across = (fr or {}).get("across")
    if across is not None and not (isinstance(across, dict) and all(isinstance(across.get(k), str)
                                                                     for k in ("part", "slip", "slip_abs"))):
        bad("friction.across must be {part, slip, slip_abs} (names)")


def load_cut_file(path) -> tuple[list[Interface], dict]:
    """(pairing, analysis roles) of a pairing file; the roles are {} in a file without them."""
    data = _read_json(path)
    if isinstance(data, dict):
        analysis = data.get("analysis", {})
        _check_roles(path, analysis)
        return load_pairing(data.get("pairing")), analysis
    return load_pairing(data), {}


def load_pairing(pairing) -> list[Interface]:
    """A list of :class:`Interface` from Interfaces, dicts, (source, output, target, input) tuples or a JSON file."""
    if isinstance(pairing, (str, Path)):
        return load_cut_file(pairing)[0]
    out = []
    if not isinstance(pairing, (list, tuple)) or not pairing:
        raise CosimUserError("pairing: must be a non-empty list of connections")
    for i, c in enumerate(pairing):
        if isinstance(c, Interface):
            out.append(c)
        elif isinstance(c, dict):
            try:
                out.append(Interface(**{"unit": "", **c}))
            except TypeError as e:
                raise CosimUserError(f"pairing[{i}]: {e}") from None
        elif isinstance(c, (list, tuple)) and len(c) in (4, 5, 6, 7):
            src, o, tgt, inp, *rest = c
            out.append(Interface(src, o, tgt, inp, "", *rest))
        else:
            raise CosimUserError(f"pairing[{i}]: {c!r} is not a connection (source, output, target, input)")
    return out
