"""Signal sources (Modelica.Blocks.Sources, same names, parameters and laws): y as a function of time;
and the block Product (Modelica.Blocks.Math.Product), a source computed from two signals.

Connect ``<source>.y`` to a component's signal port (FrictionClutch.f_normalized, Torque.tau).
TimeTable's rows may come from a CSV file (``from = "csv"``: the columns named ``time`` and
``column`` in its header; :meth:`TimeTable.from_csv`).
Every discontinuity (a step, the corners of a ramp or table) is an event, so the integrator
restarts there instead of stepping across it.  At the instant itself a source gives its value
from before (Modelica: after the event iteration): the integrator's event is the first instant
past the switch, and a step that ends on the switch must integrate the old value to its end.
"""
from pathlib import Path

import sympy as sp

from .base import POSITIVE, Constructor, ParameterError, ParamSpec, PartialSignalSource, Signal, check_table, interpolate
from .files import FileReadError, read_csv_columns

#: most rows of a TimeTable: each row is a piece of the generated equations and an event
MAX_TABLE_ROWS = 1000


def _after(t, start, value):
    """0 up to ``start``, ``value`` after it (Modelica: if time < startTime then 0 else ...)."""
    return sp.Piecewise((0, t <= start), (value, True))


_OFFSET = ParamSpec("1", 0.0, "offset of the output")
_START = ParamSpec("s", 0.0, "output = offset up to startTime")


class Constant(PartialSignalSource):
    DOC = "Constant signal: y = k."
    PARAMS = {"k": ParamSpec("1", 1.0, "constant output value")}

    def signal(self, t, p):
        return Signal(p["k"])


class Step(PartialSignalSource):
    DOC = "Step signal: y = offset + (0 if time <= startTime else height)."
    PARAMS = {"height": ParamSpec("1", 1.0, "height of the step"), "offset": _OFFSET, "startTime": _START}

    def signal(self, t, p):
        return Signal(p["offset"] + _after(t, p["startTime"], p["height"]), {"step": t - p["startTime"]})


class Sine(PartialSignalSource):
    DOC = "Sine signal: y = offset + (0 if time <= startTime else amplitude*sin(2*pi*f*(time - startTime) + phase))."
    PARAMS = {"amplitude": ParamSpec("1", 1.0, "amplitude of the sine wave"),
              "f": ParamSpec("Hz", doc="frequency of the sine wave", **POSITIVE),
              "phase": ParamSpec("rad", 0.0, "phase of the sine wave"), "offset": _OFFSET, "startTime": _START}

    def signal(self, t, p):
        wave = p["amplitude"] * sp.sin(2 * sp.pi * p["f"] * (t - p["startTime"]) + p["phase"])
        return Signal(p["offset"] + _after(t, p["startTime"], wave), {"start": t - p["startTime"]})


class Ramp(PartialSignalSource):
    DOC = ("Ramp signal: y = offset, then rising linearly by height over duration from startTime, then "
           "offset + height.")
    PARAMS = {"height": ParamSpec("1", 1.0, "height of the ramp"),
              "duration": ParamSpec("s", doc="duration of the ramp", **POSITIVE), "offset": _OFFSET,
              "startTime": _START}

    def signal(self, t, p):
        t0, T, h = p["startTime"], p["duration"], p["height"]
        ramp = sp.Piecewise((0, t <= t0), ((t - t0) * h / T, t <= t0 + T), (h, True))
        return Signal(p["offset"] + ramp, {"start": t - t0, "end": t - t0 - T})


#: the keys of TimeTable's from = "csv" besides offset and startTime
CSV_KEYS = {
    "file": ParamSpec("", None, "the CSV file (relative to the model file), its first line a header naming "
                      "the columns", kind=Path),
    "column": ParamSpec("", None, "header name of the column of y", kind=str),
    "time": ParamSpec("", "time", "header name of the column of time in s", kind=str),
}


class TimeTable(PartialSignalSource):
    DOC = ("Table signal: y = offset before startTime, then offset + the table [time, y] interpolated "
           "linearly (extrapolated through its first or last two rows); from = \"csv\": the table read from "
           "the columns time and column of a CSV file.")
    PARAMS = {"table": ParamSpec("1", doc="rows [time in s, y] flattened: [t_1, y_1, t_2, y_2, ...]",
                                 structural=True, kind=list),
              "offset": _OFFSET, "startTime": _START}

    @classmethod
    def constructors(cls):
        return {"csv": Constructor("from_csv", CSV_KEYS, required=("file", "column"),
                                   component_params=("offset", "startTime"))}

    @classmethod
    def from_csv(cls, name, *, file, column, time="time", **params):
        """The table of the columns ``time`` [s] and ``column`` of the CSV ``file`` (by their header
        names); ``params``: offset, startTime.  Every problem with the file is one ParameterError
        naming ``<name>.file``, the file and the line."""
        try:
            times, values = read_csv_columns(file, {f"{name}.time": time, f"{name}.column": column},
                                             f"time series of {name}", max_rows=MAX_TABLE_ROWS,
                                             increasing=f"{name}.time")
        except FileReadError as e:
            raise ParameterError(f"{name}.file: {e}") from None
        except OSError as e:
            raise ParameterError(f"{name}.file: {file}: cannot read ({e.strerror or e})") from None
        if len(times) < 1:
            raise ParameterError(f"{name}.file: {file}: no data rows below the header")
        src = cls(name, table=[v for row in zip(times, values) for v in row], **params)
        src.file = str(file)
        return src

    def validate(self):
        self.rows = check_table(self.name, "table", self.values["table"])
        if len(self.rows) > MAX_TABLE_ROWS:
            raise ParameterError(f"{self.name}.table: {len(self.rows)} rows, more than the limit of {MAX_TABLE_ROWS} "
                                 f"(each row is a piece of the equations and an event; resample it)")

    def signal(self, t, p):
        events = {"start": t - p["startTime"]}
        events.update({f"row{i}": t - row[0] for i, row in enumerate(self.rows)})
        return Signal(p["offset"] + _after(t, p["startTime"], interpolate(t, self.rows)), events)


class Product(PartialSignalSource):
    DOC = "Product of two signals: y = u1*u2 (Modelica.Blocks.Math.Product)."
    PORTS = ("u1", "u2", "y")
    OPTIONAL_PORTS = ("y",)
    PORT_KINDS = {"u1": "signal", "u2": "signal", "y": "signal"}

    def signal(self, t, p):
        return Signal(p["u1"] * p["u2"])
