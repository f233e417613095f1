"""A cylinder's pressure over one 720 deg cycle, and its CSV files (a source model, not a component).

:class:`PressureTrace` is the absolute pressure of one cylinder over its local crank angle (0 = its
firing TDC), periodic in 720 deg and evaluated by a periodic cubic spline.
:func:`load_pressure_csv` reads a measured trace through :func:`gearrattle.components.files.read_bounded`
(a regular file of at most ``CSV_LIMIT`` = 64 MiB; every problem one :class:`PressureTraceError` line
naming the file and the row); :func:`write_pressure_csv` writes one.
:class:`gearrattle.components.source_engine_cycle.EngineCycle` turns traces into crank torque.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from .files import CSV_LIMIT, FileReadError, read_bounded, shown
from .errors import UserError

__all__ = ["CYCLE_DEG", "PressureTrace", "PressureTraceError", "load_pressure_csv", "write_pressure_csv"]

#: one four-stroke cycle, crank degrees
CYCLE_DEG = 720.0


class PressureTraceError(UserError):
    """A malformed pressure trace; the message is one line naming the file and the row."""


@dataclass(frozen=True, eq=False)
class PressureTrace:
    """Absolute cylinder pressure over one 720 deg cycle.

    ``angle_deg`` is the cylinder's local crank angle (0 = its firing TDC), strictly increasing
    over less than one cycle; the trace is periodic with period 720 deg and is evaluated with a
    periodic cubic spline, so any angle (rad, any range) is accepted by :meth:`__call__`.
    """

    angle_deg: np.ndarray
    pressure_Pa: np.ndarray
    source: str = "<array>"

    def __post_init__(self):
        a = np.asarray(self.angle_deg, dtype=float)
        p = np.asarray(self.pressure_Pa, dtype=float)
        if a.ndim != 1 or a.shape != p.shape or a.size < 8:
            raise PressureTraceError(f"{self.source}: need matching 1-D angle/pressure arrays of >= 8 points")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(p))):
            raise PressureTraceError(f"{self.source}: non-finite angle or pressure")
        if np.any(np.diff(a) <= 0.0):
            raise PressureTraceError(f"{self.source}: angles must be strictly increasing")
        if a[-1] - a[0] >= CYCLE_DEG:
            raise PressureTraceError(f"{self.source}: angles span {a[-1] - a[0]:g} deg >= one 720 deg cycle")
        if np.any(p <= 0.0):
            raise PressureTraceError(f"{self.source}: absolute pressure must be > 0")
        object.__setattr__(self, "angle_deg", a)
        object.__setattr__(self, "pressure_Pa", p)
        x = np.append(a, a[0] + CYCLE_DEG)
        y = np.append(p, p[0])
        object.__setattr__(self, "_spline", CubicSpline(x, y, bc_type="periodic"))

    def __call__(self, theta_local):
        """Absolute pressure, Pa, at local crank angle(s) in rad (periodic in 4*pi)."""
        deg = np.degrees(np.asarray(theta_local, dtype=float))
        a0 = self.angle_deg[0]
        return self._spline(np.mod(deg - a0, CYCLE_DEG) + a0)

    def shifted(self, firing_tdc_deg: float) -> "PressureTrace":
        """Re-reference a trace whose firing TDC sits at ``firing_tdc_deg`` to local angles."""
        a = np.mod(self.angle_deg - firing_tdc_deg, CYCLE_DEG)
        order = np.argsort(a, kind="stable")
        return PressureTrace(a[order], self.pressure_Pa[order], self.source)



_UNIT_RE = re.compile(r"(?<![a-z])(bara|bar|kpa|mpa|pa)(?![a-z])")
_UNIT_FACTOR = {"bar": 1e5, "bara": 1e5, "pa": 1.0, "kpa": 1e3, "mpa": 1e6}
_SPLIT_RE = re.compile(r"[,;\s]+")



def load_pressure_csv(path, *, unit: str | None = None, column: int = 1,
                      firing_tdc_deg: float = 0.0) -> PressureTrace:
    """Load one cylinder's pressure cycle from a CSV file.

    Format: one sample per line, columns separated by commas, semicolons or white space; column
    0 is the crank angle in deg (strictly increasing, covering one 720 deg cycle: the span must
    be 720 deg -- the last row then repeats the first and is dropped -- or fall short of it by at
    most 1.5 sampling steps); column ``column`` is the *absolute* cylinder pressure.
    Blank lines and lines starting with ``#`` are skipped.  An optional first line is a header.

    The pressure unit comes from the header (``bar``, ``bara``, ``Pa``, ``kPa``, ``MPa``, e.g.
    ``crank_angle_deg,pressure_bar`` or ``angle [deg]; p [Pa]``) or from ``unit`` (same names);
    if both are given they must agree, if neither the load fails.  ``firing_tdc_deg`` is the
    file angle at which the cylinder is at its firing TDC (0 for 0..720 files with firing at 0,
    360 for the common 0..720 files with firing in the middle).

    Every problem raises :class:`PressureTraceError` with a one-line message
    ``"<path>: line <n>: <problem>"``.
    """
    src = os.fspath(path)
    if unit is not None and unit.strip().lower() not in _UNIT_FACTOR:
        _fail(src, f"unknown pressure unit {shown(unit)}; use 'bar', 'Pa', 'kPa' or 'MPa'")
    header_unit, angles, pressures, last_line = _parse_rows(src, _read_lines(src), column)
    if len(angles) < 8:
        _fail(src, f"only {len(angles)} data rows; at least 8 are needed for one 720 deg cycle")
    u = _pressure_unit(src, unit, header_unit)
    a, p = _one_cycle(src, np.asarray(angles), np.asarray(pressures) * _UNIT_FACTOR[u], last_line)
    if p.max() > 5e7 or p.max() < 1e4:
        _fail(src, f"peak pressure {p.max():.4g} Pa is implausible for a cylinder; check the unit ({u!r})")
    return PressureTrace(a, p, src).shifted(firing_tdc_deg)


def _fail(src: str, msg: str, lineno: int | None = None):
    where = f"{src}: line {lineno}: " if lineno is not None else f"{src}: "
    raise PressureTraceError(where + msg)


def _read_lines(src: str) -> list[str]:
    """The file's text lines, read bounded (CSV_LIMIT) as UTF-8."""
    try:
        return read_bounded(src, CSV_LIMIT, "pressure CSV").decode("utf-8-sig").splitlines()
    except FileReadError as exc:
        raise PressureTraceError(str(exc)) from None
    except OSError as exc:
        _fail(src, f"cannot read file ({exc.strerror or exc})")
    except UnicodeDecodeError as exc:
        _fail(src, f"not UTF-8 text ({exc.reason} at byte {exc.start})")


def _header_unit(src: str, text: str, column: int, lineno: int) -> str:
    """The pressure unit named in a header line ('' if none)."""
    parts = re.split(r"[,;\t]", text) if re.search(r"[,;\t]", text) else text.split()
    hdr = [f.strip().strip('"').lower() for f in parts]
    if len(hdr) <= column:
        _fail(src, f"header has {len(hdr)} columns, pressure column {column} missing", lineno)
    if re.search(r"(?<![a-z])rad(?![a-z])", hdr[0]):
        _fail(src, "angle column is in rad; crank angle in deg is required", lineno)
    m = _UNIT_RE.search(hdr[column])
    return m.group(1) if m else ""


def _parse_rows(src: str, lines: list[str], column: int):
    """(header unit or None, angles in deg, pressures in the file's unit, line of the last row)."""
    header_unit = None
    angles, pressures, linenos = [], [], []
    for lineno, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f for f in _SPLIT_RE.split(text) if f != ""]
        if len(fields) <= column:
            _fail(src, f"expected at least {column + 1} columns, found {len(fields)}", lineno)
        try:
            a = float(fields[0])
            p = float(fields[column])
        except ValueError:
            if not linenos:  # the first data-like line may be a header
                header_unit = _header_unit(src, text, column, lineno)
                linenos.append(lineno)  # mark header consumed
                continue
            _fail(src, f"cannot read {shown(fields[0])}, {shown(fields[column])} as numbers", lineno)
        if not (math.isfinite(a) and math.isfinite(p)):
            _fail(src, f"non-finite value (angle {a!r}, pressure {p!r})", lineno)
        if p <= 0.0:
            _fail(src, f"pressure {p:g} is not positive (absolute pressure required)", lineno)
        if angles and a <= angles[-1]:
            _fail(src, f"angle {a:g} deg is not greater than the previous {angles[-1]:g} deg", lineno)
        angles.append(a)
        pressures.append(p)
        linenos.append(lineno)
    return header_unit, angles, pressures, (linenos[-1] if linenos else None)


def _pressure_unit(src: str, unit: str | None, header_unit: str | None) -> str:
    """The unit of the pressure column: the header's, or ``unit``; they must agree if both are given."""
    u = unit.strip().lower() if unit is not None else None
    if header_unit:
        if u is not None and _UNIT_FACTOR[u] != _UNIT_FACTOR[header_unit]:
            _fail(src, f"header says pressure in {header_unit!r} but unit={shown(unit)} was passed")
        u = header_unit
    if u is None:
        _fail(src, "pressure unit unknown: name it in the header (e.g. 'pressure_bar') or pass unit='bar'/'Pa'")
    return u


def _one_cycle(src: str, a: np.ndarray, p: np.ndarray, last_line: int):
    """The samples of exactly one cycle: a closing row that repeats the first is dropped."""
    span = a[-1] - a[0]
    step = float(np.median(np.diff(a)))
    if span > CYCLE_DEG + 1e-9 * CYCLE_DEG:
        _fail(src, f"angles span {span:g} deg, more than one 720 deg cycle", last_line)
    if span >= CYCLE_DEG - 1e-9 * CYCLE_DEG:
        a, p = a[:-1], p[:-1]  # last row is the first one again
    elif CYCLE_DEG - span > 1.5 * step:
        _fail(src, f"angles {a[0]:g}..{a[-1]:g} deg do not cover the 720 deg cycle", last_line)
    return a, p


def write_pressure_csv(trace: PressureTrace, path, *, unit: str = "bar") -> None:
    """Write a trace as ``crank_angle_deg,pressure_<unit>`` (full double precision)."""
    fac = _UNIT_FACTOR[unit.lower()]
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"crank_angle_deg,pressure_{unit}\n")
        for a, p in zip(trace.angle_deg, trace.pressure_Pa):
            fh.write(f"{float(a)!r},{float(p) / fac!r}\n")

