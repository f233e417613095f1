"""One base class of user errors (exit 2, one line); anything else is a bug (exit 1, one line, the
traceback behind --debug)."""
import subprocess
import sys

import pytest

import gearrattle.cli as cli
from gearrattle.components.errors import UnknownNameError, UserError


def _user_error_classes():
    from gearrattle.assembly.model import ModelError
    from gearrattle.assembly.model_file import ModelFileError
    from gearrattle.components.base import ParameterError
    from gearrattle.components.files import FileReadError
    from gearrattle.components.source_pressure_trace import PressureTraceError
    from gearrattle.components.units import UnitError
    from gearrattle.fmu_export.errors import CosimUserError, ExportError
    from gearrattle.results import ResultFileError
    from gearrattle.runs.sweep_spec import SweepSpecError
    return [ModelError, ModelFileError, ParameterError, FileReadError, PressureTraceError, UnitError,
            CosimUserError, ExportError, ResultFileError, SweepSpecError, UnknownNameError]


@pytest.mark.parametrize("cls", _user_error_classes(), ids=lambda c: c.__name__)
def test_domain_errors_are_user_errors_with_exit_2(cls, capsys):
    assert issubclass(cls, UserError) and issubclass(cls, ValueError)
    rc = cli.run_command("gearrattle x", lambda: (_ for _ in ()).throw(cls("model.toml: clutch.H_1: bad")))
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and err == ["gearrattle x: error: model.toml: clutch.H_1: bad"]


def test_unknown_signal_is_a_keyerror_and_a_user_error(capsys):
    e = UnknownNameError("no signal 'mesh9.s'; see Result.names")
    assert isinstance(e, KeyError) and str(e) == "no signal 'mesh9.s'; see Result.names"


def test_a_bare_valueerror_is_an_internal_error_not_a_user_error(monkeypatch, capsys):
    def broken(args):
        raise ValueError("operands could not be broadcast together")
    monkeypatch.setattr(cli, "cmd_info", broken)
    monkeypatch.setattr(cli, "DEBUG", False)
    rc = cli.main(["info", "paper_idle"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 1 and len(err) == 1
    assert err[0].startswith("gearrattle info: internal error: ValueError: operands could not be broadcast")
    assert "--debug" in err[0]


def test_debug_shows_the_traceback(monkeypatch):
    def broken(args):
        raise ZeroDivisionError("inside the law")
    monkeypatch.setattr(cli, "cmd_info", broken)
    monkeypatch.setattr(cli, "DEBUG", False)
    with pytest.raises(ZeroDivisionError):
        cli.main(["--debug", "info", "paper_idle"])


def test_user_error_from_the_process_is_one_line_exit_2():
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "simulate", "paper_idle", "--set", "clutch.H_1=abc"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and "Traceback" not in r.stderr


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "2.5"])
def test_a_non_integer_count_in_a_model_file_is_one_line_exit_2(value, tmp_path):
    """Found by the model-file fuzz test: n_orders = inf was an OverflowError traceback (nan a ValueError)."""
    import re
    from gearrattle.runs.assembled import find_model_file
    text = re.sub(r"^n_orders = .*$", f"n_orders = {value}", find_model_file("paper_idle").read_text(), flags=re.M)
    path = tmp_path / "m.toml"
    path.write_text(text)
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "info", str(path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and r.stderr.strip().endswith(f"components.engine.n_orders = {value}: must be an integer")
    assert len(r.stderr.splitlines()) == 1
