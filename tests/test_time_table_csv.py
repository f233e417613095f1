"""TimeTable from a CSV time series (``from = "csv"``; components/signals.py, files.read_csv_columns):
a model file whose torque comes from a CSV beside it runs to the hand-integrated speed; columns are
chosen by header name whatever their order or separator; the sweep sees the file as an input; and
every hostile file (missing, non-numeric, NaN/inf, non-increasing time, a missing or repeated
column, no data, too many rows, too large) is one line naming the model file, the component's
parameter, the CSV and, where there is one, the line."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gearrattle.assembly import assemble
from gearrattle.assembly.assembler import structure_key
from gearrattle.assembly.model_file import ModelFileError, load_model, referenced_files
from gearrattle.components import ParameterError, TimeTable
from gearrattle.components.files import CSV_LIMIT
from gearrattle.components.signals import MAX_TABLE_ROWS
from gearrattle.solver import solve

MODEL = """\
[model]
name = "csv_driven"
connections = [["torque.flange", "shaft.flange_a"], ["load.y", "torque.tau"]]

[experiment]
t_end = "3 s"
sample_rate = "10 Hz"

[components.shaft]
type = "Inertia"
J = "2 kg*m^2"
w_start = 0.0

[components.torque]
type = "Torque"

[components.load]
type = "TimeTable"
from = "csv"
file = "data/drive.csv"
column = "torque_Nm"
time = "t_s"
offset = 0.5
"""
#: time [s] and torque [N*m]: a triangle 0 -> 4 -> 0 over 2 s, then -2 N*m held
TIMES, TORQUES = [0.0, 1.0, 2.0, 2.5], [0.0, 4.0, 0.0, -2.0]


def write_case(tmp_path, csv_text=None, model_text=MODEL) -> Path:
    (tmp_path / "data").mkdir(exist_ok=True)
    if csv_text is None:
        csv_text = "# drive torque, measured\nt_s,speed,torque_Nm\n" + "".join(
            f"{t},{9.9},{y}\n" for t, y in zip(TIMES, TORQUES))
    (tmp_path / "data" / "drive.csv").write_text(csv_text, encoding="utf-8")
    path = tmp_path / "model.toml"
    path.write_text(model_text, encoding="utf-8")
    return path


def hand_speed(t):
    """w = (1/J) int_0^t (offset + table) ds for the piecewise linear table, extrapolated through its
    last two rows (slope -4 N*m/s after 2.5 s: Modelica's LastTwoPoints); exact, since the trapezoid
    rule is exact on each linear piece."""
    def table(s):
        return np.interp(s, TIMES, TORQUES) + (-4.0 * (s - 2.5) if s > 2.5 else 0.0)
    knots = [k for k in TIMES if k < t] + [t]
    area = sum((b - a) * (table(a) + table(b)) / 2 for a, b in zip(knots, knots[1:]))
    return (0.5 * t + area) / 2.0


def test_a_model_file_driven_by_a_csv_runs_to_the_hand_integrated_speed(tmp_path):
    model, _ = load_model(write_case(tmp_path))
    s = assemble(model)
    t = np.linspace(0, 3, 31)
    sol = solve(s, t_out=t, x0=s.x0, method="dopri5", rtol=1e-10)
    np.testing.assert_allclose(sol["shaft.w"], [hand_speed(x) for x in t], atol=1e-6)
    np.testing.assert_allclose(sol["torque.torque"][t <= 1.0], 0.5 + 4.0 * t[t <= 1.0], atol=1e-9)


@pytest.mark.parametrize("text", [
    "torque_Nm;t_s\n" + "".join(f"{y};{t}\n" for t, y in zip(TIMES, TORQUES)),           # swapped, semicolons
    '"t_s"\t"torque_Nm"\n' + "".join(f"{t}\t{y}\n" for t, y in zip(TIMES, TORQUES)),     # quoted, tabs
    "x t_s torque_Nm\n\n" + "".join(f"7  {t}   {y}\n" for t, y in zip(TIMES, TORQUES)),  # white space
])
def test_columns_are_chosen_by_header_name_whatever_their_order_and_separator(tmp_path, text):
    model, _ = load_model(write_case(tmp_path, text))
    assert model.components["load"].rows == list(zip(TIMES, TORQUES))
    assert model.components["load"].values["offset"] == 0.5


def test_the_sweep_sees_the_csv_as_an_input_and_its_content_keys_the_cache(tmp_path):
    path = write_case(tmp_path)
    assert referenced_files(MODEL, str(path)) == [("components.load.file", tmp_path / "data" / "drive.csv")]
    first = structure_key(load_model(path)[0], False)
    (tmp_path / "data" / "drive.csv").write_text("t_s,torque_Nm\n0,0\n1,5\n", encoding="utf-8")
    assert structure_key(load_model(path)[0], False) != first


def test_from_python_the_path_is_as_given(tmp_path):
    (tmp_path / "d.csv").write_text("time,y\n0,1\n2,3\n", encoding="utf-8")
    src = TimeTable.from_csv("load", file=tmp_path / "d.csv", column="y", startTime=0.1)
    assert src.rows == [(0.0, 1.0), (2.0, 3.0)] and src.values["startTime"] == 0.1


ROWS = "t_s,torque_Nm\n0,0\n"
HOSTILE = [
    ("t_s,torque_Nm\n0,0\n1,abc\n", r"line 3: column 'torque_Nm': cannot read 'abc' as a number"),
    ("t_s,torque_Nm\n0,0\n1,\n", r"line 3: column 'torque_Nm': cannot read '' as a number"),
    ("t_s,torque_Nm\n0,0\n1\n", r"line 3: column 'torque_Nm': cannot read ''"),
    (ROWS + "1,nan\n", r"line 3: column 'torque_Nm': 'nan' is not a finite number"),
    (ROWS + "inf,1\n", r"line 3: column 't_s': 'inf' is not a finite number"),
    (ROWS + "1,1\n1,2\n", r"line 4: column 't_s': 1\.0 is not greater than the previous 1\.0"),
    (ROWS + "1,1\n0.5,2\n", r"line 4: column 't_s': 0\.5 is not greater"),
    ("t_s,torque\n0,0\n", r"line 1: no column named 'torque_Nm' \(load\.column\); the header has 't_s', 'torque'"),
    ("time,torque_Nm\n0,0\n", r"no column named 't_s' \(load\.time\)"),
    ("t_s,torque_Nm,torque_Nm\n0,0,0\n", r"more than one column named 'torque_Nm'"),
    ("0,1\n1,2\n", r"line 1: no column named 't_s'"),                       # no header: numbers are no names
    ("t_s,torque_Nm\n# nothing measured\n", r"no data rows"),
    ("# only a comment\n\n", r"no header line"),
    (b"t_s,torque_Nm\n0,\xff\n", r"not UTF-8 text"),
    ("t_s,torque_Nm\n" + "".join(f"{i},0\n" for i in range(MAX_TABLE_ROWS + 1)),
     rf"{MAX_TABLE_ROWS + 1} data rows, more than the limit of {MAX_TABLE_ROWS}"),
]


def load_error(tmp_path, csv_text=None, spoil=None) -> str:
    """The message of loading the model with this CSV text, or with its CSV changed by ``spoil(path)``."""
    path = write_case(tmp_path)
    target = tmp_path / "data" / "drive.csv"
    if isinstance(csv_text, bytes):
        target.write_bytes(csv_text)
    elif csv_text is not None:
        target.write_text(csv_text, encoding="utf-8")
    if spoil is not None:
        spoil(target)
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: load.file: ")
    return message


@pytest.mark.parametrize("text, expect", HOSTILE)
def test_a_hostile_csv_is_one_line_naming_the_model_file_the_parameter_the_csv_and_the_line(tmp_path, text, expect):
    import re
    message = load_error(tmp_path, text)
    assert str(tmp_path / "data" / "drive.csv") in message
    assert re.search(expect, message), message


def test_a_missing_file_is_one_line(tmp_path):
    message = load_error(tmp_path, spoil=Path.unlink)
    assert "drive.csv: cannot read (No such file or directory)" in message


def test_a_huge_file_is_refused_before_it_is_read(tmp_path):
    def grow(path):
        with open(path, "r+b") as fh:     # sparse: no 64 MiB written
            fh.truncate(CSV_LIMIT + 1)
    message = load_error(tmp_path, spoil=grow)
    assert f"more than the limit of {CSV_LIMIT} bytes" in message


def test_a_directory_in_place_of_the_file_is_one_line(tmp_path):
    def replace(path):
        path.unlink()
        path.mkdir()
    assert "is a directory" in load_error(tmp_path, spoil=replace)


def test_an_inline_table_has_the_same_row_limit():
    table = [v for i in range(MAX_TABLE_ROWS + 1) for v in (float(i), 0.0)]
    with pytest.raises(ParameterError, match=rf"s\.table: {MAX_TABLE_ROWS + 1} rows, more than the limit"):
        TimeTable("s", table=table)


def test_the_constructor_requires_file_and_column(tmp_path):
    path = write_case(tmp_path, model_text=MODEL.replace('column = "torque_Nm"\n', ""))
    with pytest.raises(ModelFileError, match=r"missing key\(s\) column for TimeTable from = 'csv'"):
        load_model(path)
