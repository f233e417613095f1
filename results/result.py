"""Results users can open: a run's signals saved as ``.npz`` keyed by signal name (read back with
:meth:`Result.load`) or as CSV with units in the header.

``.npz`` layout (``numpy.load(path)`` works without gearrattle)::

    t                 sample times [s]
    <signal name>     one array per signal of Result.names ("mesh1.s", "flywheel.a", ...)
    mode              (samples, modes) friction modes, as integers in float64
    p                 parameter values, in the order of meta["param_names"]
    meta              JSON text: format, model name, state/output names and units, parameter
                      names, mode names, method, status, message, scalar stats, model info

Every key but ``t``, ``mode``, ``p`` and ``meta`` holds a dot (signal names are ``component.variable``),
so signal names and the reserved keys cannot collide.
"""
from __future__ import annotations

import csv
import json
import math
import os
import zipfile

import numpy as np

from ..components.errors import UnknownNameError, UserError
from ..solver.base import MAX_OUTPUT_BYTES
from ..solver.solution import Layout, Solution

#: written into meta["format"]; a file of another format is refused
FORMAT = "gearrattle-result-1"
#: the most a result file may unpack to: what one solve may produce (solver.base.MAX_OUTPUT_BYTES),
#: plus 64 MiB for the metadata and the parameters
LOAD_LIMIT = MAX_OUTPUT_BYTES + (64 << 20)
_RESERVED = ("t", "mode", "p", "meta")


class ResultFileError(UserError):
    """A file that is not a readable gearrattle result (one line naming the file)."""


class Result(Solution):
    """A run's signals by name, with saving (:meth:`to_npz`, :meth:`to_csv`) and :meth:`load`."""

    @classmethod
    def of(cls, solution: Solution) -> Result:
        """The Result of a Solution (shares its arrays; a Result is returned as it is)."""
        if isinstance(solution, cls):
            return solution
        s = solution
        return cls(s.layout, s.t, s.x, s.y, s.mode, p=s.p, stats=s.stats, method=s.method, status=s.status,
                   message=s.message, system=s.system)

    def __getitem__(self, name) -> np.ndarray:
        """A signal by name; in a result of several parts (a co-simulation, ``info["parts"]``) also by
        its name within its part when one part has it (``res["mesh1.s"]`` for ``"gearbox.mesh1.s"``)."""
        if name not in self._columns:
            hits = [f"{part}.{name}" for part in self.info.get("parts", ()) if f"{part}.{name}" in self._columns]
            if len(hits) > 1:
                raise UnknownNameError(f"{name!r} is ambiguous: {', '.join(hits)}")
            name = hits[0] if hits else name
        return super().__getitem__(name)

    # ---- .npz --------------------------------------------------------------------------------
    def _meta(self) -> dict:
        lay = self.layout
        return {"format": FORMAT, "name": lay.name, "state_names": list(lay.state_names),
                "state_units": list(lay.state_units), "output_names": list(lay.output_names),
                "output_units": list(lay.output_units), "param_names": list(lay.param_names),
                "mode_names": list(lay.mode_names), "method": self.method, "status": int(self.status),
                "message": self.message, "info": _plain(lay.info),
                "stats": {k: v for k, v in self.stats.items() if isinstance(v, (bool, int, float, str))}}

    def to_npz(self, path) -> None:
        """Write every signal, the times, modes, parameters and metadata to ``path`` (exactly that
        name: no suffix is added)."""
        arrays = {"t": np.asarray(self.t), "mode": np.asarray(self.mode, dtype=float),
                  "p": np.asarray(self.p, dtype=float), "meta": np.array(json.dumps(self._meta()))}
        arrays.update({n: np.asarray(self[n]) for n in self.names})
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path) -> Result:
        """The Result written by :meth:`to_npz` (no System attached: ``res.system`` is None)."""
        where = os.fspath(path)
        try:
            _check_unpacked_size(where, path)
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            if isinstance(e, FileNotFoundError):
                raise
            raise ResultFileError(f"{where}: not a readable .npz file ({' '.join(str(e).split())})") from None
        return cls._from_arrays(where, data)

    @classmethod
    def _from_arrays(cls, where: str, data: dict) -> Result:
        missing = [k for k in _RESERVED if k not in data]
        if missing:
            raise ResultFileError(f"{where}: no {missing[0]!r} array: not a gearrattle result file")
        try:
            meta = json.loads(str(data["meta"]))
        except ValueError:
            raise ResultFileError(f"{where}: its meta entry is not JSON") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ResultFileError(f"{where}: format {meta.get('format') if isinstance(meta, dict) else None!r}, "
                                  f"expected {FORMAT!r}")
        try:
            layout = Layout(str(meta["name"]), *(tuple(str(v) for v in meta[k]) for k in (
                "state_names", "state_units", "output_names", "output_units", "param_names", "mode_names")),
                info=dict(meta["info"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ResultFileError(f"{where}: incomplete metadata ({type(e).__name__}: {e})") from None
        t = np.asarray(data["t"], dtype=float)
        x = _stack(where, data, layout.state_names, len(t))
        y = _stack(where, data, layout.output_names, len(t))
        mode = np.asarray(data["mode"], dtype=float).reshape(len(t), len(layout.mode_names))
        p = np.asarray(data["p"], dtype=float)
        if p.shape != (len(layout.param_names),):
            raise ResultFileError(f"{where}: {p.size} parameter values for {len(layout.param_names)} names")
        return cls(layout, t, x, y, mode, p=p, stats=dict(meta.get("stats", {})), method=str(meta.get("method", "")),
                   status=int(meta.get("status", 0)), message=str(meta.get("message", "")))

    # ---- CSV ---------------------------------------------------------------------------------
    def to_csv(self, path, signals=None, *, start=None, stop=None) -> None:
        """Write ``t`` and the chosen ``signals`` (default: every signal) as CSV columns, the header
        ``t [s],mesh1.s [m],...`` carrying each unit; ``start``/``stop`` [s] select a time span."""
        names = list(self.names if signals is None else signals)
        for n in names:
            self[n]                                   # KeyError naming an unknown signal
        keep = np.ones(len(self.t), dtype=bool)
        if start is not None or stop is not None:
            keep = (self.t >= (-math.inf if start is None else start)) & (self.t <= (math.inf if stop is None else stop))
        units = self.units
        table = np.column_stack([self.t[keep]] + [self[n][keep] for n in names])
        with open(path, "w", newline="") as fh:
            csv.writer(fh).writerow(["t [s]"] + [f"{n} [{units[n]}]" for n in names])
            np.savetxt(fh, table, delimiter=",", fmt="%.17g")


def _check_unpacked_size(where: str, path) -> None:
    """Refuse a file that would unpack to more than LOAD_LIMIT bytes, before reading it."""
    with zipfile.ZipFile(path) as zf:
        size = sum(info.file_size for info in zf.infolist())
    if size > LOAD_LIMIT:
        raise ResultFileError(f"{where}: unpacks to {size / 2**30:.3g} GiB, more than the "
                              f"{LOAD_LIMIT / 2**30:.3g} GiB a result can hold")


def _stack(where: str, data: dict, names, n: int) -> np.ndarray:
    """The (n, len(names)) matrix of the named columns (an output that repeats a state is saved
    once, under its name, and read back into both)."""
    cols = []
    for name in names:
        col = data.get(name)
        if col is None:
            raise ResultFileError(f"{where}: no array for signal {name!r}")
        col = np.asarray(col, dtype=float)
        if col.shape != (n,):
            raise ResultFileError(f"{where}: signal {name!r} has shape {col.shape}, expected ({n},)")
        cols.append(col)
    return np.column_stack(cols) if cols else np.zeros((n, 0))


def _plain(value):
    """JSON-ready copy of the model info (numpy scalars as numbers, tuples as lists)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)
