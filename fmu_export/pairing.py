"""The pairing table of a cut driveline: which output of one FMU feeds which input of another
(:class:`Interface` rows, written by ``gearrattle export-fmu --cut ... --pairing FILE.json``).

A light module (no model code): the co-simulation of given FMUs and the SSP writer need only this."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from .errors import CosimUserError

__all__ = ["Interface", "plain_pairing", "load_pairing"]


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


    def __str__(self):
        f = "" if self.factor == 1.0 else f"{self.factor:.12g} * "
        d = ("held" if self.linearization else f"{self.source}.{self.derivative}" if self.derivative
             else "master extrapolates")
        return f"{self.target}.{self.input} := {f}{self.source}.{self.output}  [{self.unit}]  (d/dt: {d})"

    def to_dict(self) -> dict:
        return dict(source=self.source, output=self.output, target=self.target, input=self.input,
                    unit=self.unit, derivative=self.derivative, factor=self.factor,
                    linearization=self.linearization)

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


def load_pairing(pairing) -> list[Interface]:
    """A list of :class:`Interface` from Interfaces, dicts, (source, output, target, input) tuples or a JSON file."""
    if isinstance(pairing, (str, Path)):
        try:
            data = json.loads(Path(pairing).read_text())
        except OSError as e:
            raise CosimUserError(f"{pairing}: cannot read the pairing file ({e.strerror or e})") from None
        except json.JSONDecodeError as e:
            raise CosimUserError(f"{pairing}: not a JSON pairing table ({e})") from None
        pairing = data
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
