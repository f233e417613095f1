"""Unit conversion at the edge: model files may give values in the paper's units
(N·m/deg, deg, mm, µm, rev/min); everything inside gearrattle is SI with angles in rad.

A unit string is a product/quotient of known symbols with optional integer powers, e.g.
``"N*m/deg"``, ``"kg*m^2"``, ``"Pa*s"``, ``"rev/min"``, ``"N/(mm*um)"``.
"""
from __future__ import annotations

import math
import re

from .files import shown
from .errors import UserError

# dimension vector: (kg, m, s); rad is dimensionless (but "deg" scales by pi/180)
_BASE = {
    "1": (1.0, (0, 0, 0)),
    "kg": (1.0, (1, 0, 0)), "g": (1e-3, (1, 0, 0)),
    "m": (1.0, (0, 1, 0)), "mm": (1e-3, (0, 1, 0)), "um": (1e-6, (0, 1, 0)),
    "µm": (1e-6, (0, 1, 0)), "cm": (1e-2, (0, 1, 0)),
    "s": (1.0, (0, 0, 1)), "ms": (1e-3, (0, 0, 1)), "min": (60.0, (0, 0, 1)),
    "Hz": (1.0, (0, 0, -1)),
    "N": (1.0, (1, 1, -2)), "Pa": (1.0, (1, -1, -2)), "bar": (1e5, (1, -1, -2)),
    "J": (1.0, (1, 2, -2)), "W": (1.0, (1, 2, -3)),
    "rad": (1.0, (0, 0, 0)), "deg": (math.pi / 180.0, (0, 0, 0)),
    "rev": (2.0 * math.pi, (0, 0, 0)), "rpm": (2.0 * math.pi / 60.0, (0, 0, -1)),
}


class UnitError(UserError):
    """A unit string that cannot be parsed or does not match the expected dimension."""


# "N.m", "kg.m2", "s-1": the Modelica/FMI spelling ("." multiplies, a bare integer is a power);
# "**2" before "*" (alternatives are tried in order)
_TOKEN = re.compile(r"\s*([A-Za-zµ]+|-?\d+|\(|\)|\*\*-?\d+|\*|/|\.|\^-?\d+|·)\s*")


def _parse(unit: str, table=_BASE):
    """Return (factor, dims) of a unit string (dims as in ``table``)."""
    tokens = []
    pos = 0
    u = unit.strip()
    while pos < len(u):
        m = _TOKEN.match(u, pos)
        if not m:
            raise UnitError(f"cannot read unit {shown(unit)} at {shown(u[pos:])}")
        tokens.append(m.group(1))
        pos = m.end()

    def expr(i):
        f, d, i = term(i)
        while i < len(tokens) and tokens[i] in ("*", "/", "·", "."):
            op = tokens[i]
            f2, d2, i = term(i + 1)
            if op == "/":
                f, d = f / f2, tuple(a - b for a, b in zip(d, d2))
            else:
                f, d = f * f2, tuple(a + b for a, b in zip(d, d2))
        return f, d, i

    def term(i):
        if i >= len(tokens):
            raise UnitError(f"unit {shown(unit)} ends unexpectedly")
        t = tokens[i]
        if t == "(":
            f, d, i = expr(i + 1)
            if i >= len(tokens) or tokens[i] != ")":
                raise UnitError(f"unbalanced parenthesis in unit {shown(unit)}")
            i += 1
        elif t in table:
            f, d = table[t]
            i += 1
        else:
            raise UnitError(f"unknown unit {shown(t)} in {shown(unit)} (known: {', '.join(sorted(table))})")
        if i < len(tokens) and (tokens[i].startswith(("^", "**")) or tokens[i].lstrip("-").isdigit()):
            n = int(tokens[i].lstrip("*^"))
            f, d = f ** n, tuple(a * n for a in d)
            i += 1
        return f, d, i

    f, d, i = expr(0)
    if i != len(tokens):
        raise UnitError(f"cannot read unit {shown(unit)}")
    return f, d


#: the plane angle's power in each symbol: FMI's BaseUnit counts rad as a base unit (here it is 1)
_ANGLE = {"rad": 1, "deg": 1, "rev": 1, "rpm": 1}
_WITH_ANGLE = {k: (f, d + (_ANGLE.get(k, 0),)) for k, (f, d) in _BASE.items()}
SI_BASE = ("kg", "m", "s", "rad")


def si_base(unit: str) -> tuple[float, dict[str, int]]:
    """(factor, {base unit: power}) of ``unit`` over SI_BASE, rad counted (FMI's BaseUnit):
    a value in ``unit`` is ``factor`` times the value in the base units.  UnitError if unreadable."""
    f, d = _parse(unit, _WITH_ANGLE)
    return f, {b: e for b, e in zip(SI_BASE, d) if e}


def dimension(unit: str):
    return _parse(unit)[1]


def to_si(value: float, unit: str, si_unit: str) -> float:
    """Convert ``value`` given in ``unit`` to the SI unit ``si_unit`` (checks the dimension)."""
    f, d = _parse(unit)
    fs, ds = _parse(si_unit)
    if d != ds:
        raise UnitError(f"unit {shown(unit)} is not compatible with {shown(si_unit)}")
    return float(value) * f / fs
