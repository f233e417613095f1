"""Issue 11, files and sweeps: only regular files of bounded size are read, deep or huge input is
refused with one line, a mistyped path is not a shipped model, sweeps import nothing from the
working directory and nothing from a shared temp path, every case ends (per-case timeout), a case
id covers every file the model reads, the results lock holds through symlinks, a full disk keeps
what was recorded.

Everything that could hang if the behaviour regressed (FIFOs, devices, a case that never ends)
runs in a subprocess with a timeout, so the test fails instead of hanging.
"""
from __future__ import annotations

import dataclasses
import errno
import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent.parent
if str(TESTS_DIR) not in sys.path:  # sweep_helpers must be importable here and in the workers
    sys.path.insert(0, str(TESTS_DIR))

import sweep_helpers  # noqa: E402

from gearrattle.assembly.model_file import ModelFileError, load_model  # noqa: E402
from gearrattle.components.files import MODEL_FILE_LIMIT, shown  # noqa: E402
from gearrattle.runs import store as store_mod, sweep_spec as spec_mod  # noqa: E402
from gearrattle.cli_sweep import sweep_main  # noqa: E402
from gearrattle.runs.sweep import run_sweep  # noqa: E402
from gearrattle.runs.sweep_spec import SweepError, SweepSpecError, load_sweep  # noqa: E402

#: the CLI of this checkout, started like the installed console script (its own directory, not the
#: working directory, first on sys.path)
LAUNCHER = "import sys\nfrom gearrattle.cli import main\nif __name__ == '__main__':\n    sys.exit(main(sys.argv[1:]))\n"
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS_DIR), *[p for p in sys.path if p]]))
DUMMY_MODEL = 'name = "not a gearrattle model: the helper case functions ignore it"\n'


@pytest.fixture(scope="module")
def launcher(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("bin") / "gearrattle_cli.py"
    p.write_text(LAUNCHER)
    return p


def cli(launcher: Path, *args, cwd=None, timeout=120) -> subprocess.CompletedProcess:
    """Run the CLI in a subprocess; a hang fails the test (TimeoutExpired) instead of blocking it."""
    return subprocess.run([sys.executable, str(launcher), *map(str, args)], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=timeout)


def assert_one_line_error(proc, *needles, code=2):
    err = proc.stderr.strip()
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err


def write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


# --------------------------------------------------------------------------- file types and sizes
@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_device_as_model_file_is_refused(launcher, device):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    assert_one_line_error(cli(launcher, "simulate", device, timeout=60), device, "device")


@pytest.fixture
def fifo(tmp_path) -> Path:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this platform")
    p = tmp_path / "model.toml"
    os.mkfifo(p)
    return p


def test_a_fifo_as_model_file_is_refused(launcher, fifo):
    assert_one_line_error(cli(launcher, "simulate", fifo, timeout=60), str(fifo), "FIFO")


def test_a_fifo_as_sweep_file_or_its_model_is_refused(launcher, fifo, tmp_path):
    assert_one_line_error(cli(launcher, "sweep", fifo, timeout=60), str(fifo), "FIFO")
    s = write(tmp_path / "s.toml", f'model = "{fifo.name}"\n[grid]\nx = [1]\n')
    assert_one_line_error(cli(launcher, "sweep", s, timeout=60), "FIFO", "key 'model'")


ENGINE_MODEL = """\
    [model]
    name = "csv_engine"
    connections = [["engine.flange", "flywheel.flange_a"]]
    [components.flywheel]
    type = "Inertia"
    J = 0.1
    [components.engine]
    type = "HarmonicTorque"
    from = "engine_cycle"
    pressure_csv = "trace.csv"
    n_orders = 4
    mean = 0.0
"""


def pressure_csv(path: Path, peak_bar: float = 50.0) -> Path:
    """One cylinder's 720 deg cycle in 10 deg steps (absolute pressure in bar), peak 15 deg after
    the firing TDC (file angle 0): positive work per cycle, growing with the peak."""
    import math

    def p(a):
        return 1.0 + peak_bar * math.exp(-(((a - 15.0 + 360.0) % 720.0 - 360.0) / 40.0) ** 2)

    rows = [f"{10.0 * i:g},{p(10.0 * i):.6f}" for i in range(72)]
    path.write_text("crank_angle_deg,pressure_bar\n" + "\n".join(rows) + "\n")
    return path


def test_a_fifo_as_pressure_csv_is_refused(launcher, tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this platform")
    os.mkfifo(tmp_path / "trace.csv")
    model = write(tmp_path / "engine.toml", ENGINE_MODEL)
    assert_one_line_error(cli(launcher, "info", model, timeout=60), "trace.csv", "FIFO", "engine")
    s = write(tmp_path / "s.toml", 'model = "engine.toml"\n[grid]\nx = [1]\n')
    assert_one_line_error(cli(launcher, "sweep", s, timeout=60), "trace.csv", "FIFO", "pressure_csv")


def test_a_pressure_csv_larger_than_the_limit_is_refused(tmp_path, monkeypatch):
    from gearrattle.components import source_pressure_trace

    pressure_csv(tmp_path / "trace.csv")
    model = write(tmp_path / "engine.toml", ENGINE_MODEL)
    load_model(model)  # the real file is fine ...
    monkeypatch.setattr(source_pressure_trace, "CSV_LIMIT", 100)
    with pytest.raises(ModelFileError, match=r"trace\.csv: pressure CSV is \d+ bytes, more than the limit of 100"):
        load_model(model)  # ... and refused by size, not read


def test_a_52_mb_model_file_is_refused_by_size(launcher, tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "w") as fh:
        fh.write('[model]\nname = "big"\n')
        line = "# " + "x" * 998 + "\n"
        fh.write(line * 52_000)
    assert big.stat().st_size > 52e6 > 40 * MODEL_FILE_LIMIT
    assert_one_line_error(cli(launcher, "info", big, timeout=60), str(big), "more than the limit of 1048576 bytes")


@pytest.mark.parametrize("nested", ["[" * 100_000 + "]" * 100_000, "{a = " * 100_000 + "1" + "}" * 100_000])
def test_deeply_nested_toml_is_one_line(tmp_path, nested):
    p = tmp_path / "deep.toml"
    p.write_text(f"a = {nested}\n")
    with pytest.raises(ModelFileError, match="nested too deeply"):
        load_model(p)
    s = tmp_path / "deep_sweep.toml"
    s.write_text(f'model = "deep.toml"\nx = {nested}\n')
    with pytest.raises(SweepSpecError, match="nested too deeply"):
        load_sweep(s)


def test_twenty_thousand_harmonic_orders_are_refused(tmp_path):
    n = 20_000
    p = write(tmp_path / "orders.toml", f"""\
        [model]
        name = "many_orders"
        connections = [["src.flange", "fly.flange_a"]]
        [components.fly]
        type = "Inertia"
        J = 0.1
        [components.src]
        type = "HarmonicTorque"
        w_c = 78.5
        orders = {list(range(1, n + 1))}
        amplitudes = {[1.0] * n}
        """)
    with pytest.raises(ModelFileError, match=f"src.orders: {n} orders, more than the limit of 200"):
        load_model(p)
    p.write_text(p.read_text().replace(str(list(range(1, n + 1))), str(list(range(1, 201))))
                 .replace(str([1.0] * n), str([1.0] * 200)))
    assert len(load_model(p)[0].components["src"].values["orders"]) == 200  # the limit itself is fine


def test_error_messages_do_not_echo_file_contents(tmp_path):
    secret = "\x1b[2J" + "S" * 5000
    p = write(tmp_path / "m.toml", f"""\
        [model]
        name = "m"
        [components.fly]
        type = {json.dumps(secret)}
        """)
    with pytest.raises(ModelFileError) as err:
        load_model(p)
    msg = str(err.value)
    assert "\x1b" not in msg and "S" * 50 not in msg and len(msg.splitlines()) == 1
    assert shown(secret) in msg
    assert len(shown(list(range(10**6)))) <= 40 and shown("a\nb") == "'a\\nb'"
    # values quoted by the component and unit checks are bounded too, and keep the reason
    head = '[model]\nname = "m"\n[components.fly]\ntype = "Inertia"\n'
    for body, reason in ((f'J = {json.dumps("1 " + "kg" * 5000)}\n', "unit"),
                         ('J = 0.1\n[components.src]\ntype = "HarmonicTorque"\nw_c = 1.0\n'
                          f'orders = {json.dumps(list(range(1, 5000)) + ["x"])}\namplitudes = [1.0]\n',
                          "list of finite numbers")):
        p.write_text(head + body)
        with pytest.raises(ModelFileError) as err:
            load_model(p)
        msg = str(err.value)
        assert len(msg) < 300 and reason in msg, msg


# --------------------------------------------------------------------------- model names and paths
def test_an_explicit_missing_path_is_not_the_shipped_model(launcher, tmp_path):
    from gearrattle.simulation import find_model_file

    assert_one_line_error(cli(launcher, "simulate", "/no/such/dir/single_pair.toml", timeout=60),
                          "/no/such/dir/single_pair.toml", "no such model file")
    for explicit in ("single_pair.toml", str(tmp_path / "single_pair"), "./single_pair"):
        with pytest.raises(ModelFileError, match="no such model file"):
            find_model_file(explicit)
    assert find_model_file("single_pair").name == "single_pair.toml"  # a bare name still is one


# --------------------------------------------------------------------------- imports of sweeps
def test_the_working_directory_is_not_imported_by_a_sweep(launcher, tmp_path):
    """A fcntl.py / socket.py in the working directory is imported by neither the sweep nor its
    workers (nor the fork server and resource tracker that start them)."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    for mod in ("fcntl", "socket", "selectors", "sweep_helpers"):
        (cwd / f"{mod}.py").write_text(
            f"import os\nopen(os.path.join({str(cwd)!r}, 'IMPORTED-{mod}-%d' % os.getpid()), 'w').close()\n")
    (cwd / "model.toml").write_text(DUMMY_MODEL)
    write(cwd / "s.toml", 'model = "model.toml"\noutputs = ["gi_1"]\n[grid]\n"clutch.H1" = [0.0, 0.1]\n')
    env_path = ENV["PYTHONPATH"]
    # sweep_helpers comes from tests/ (PYTHONPATH), not from the decoy in cwd
    proc = cli(launcher, "sweep", "s.toml", "--case-fn", "sweep_helpers:oscillator", "--no-progress",
               "-o", tmp_path / "r.sqlite", cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    assert not list(cwd.glob("IMPORTED-*")), sorted(p.name for p in cwd.glob("IMPORTED-*"))
    # a module of the working directory is not found by name; a file is named by its path
    (cwd / "mycase.py").write_text("def run(case, spec):\n    return {'gi_1': 1.5}\n")
    proc = cli(launcher, "sweep", "s.toml", "--case-fn", "mycase:run", "--no-progress", "-o", tmp_path / "r2.sqlite",
               cwd=cwd)
    assert_one_line_error(proc, "No module named 'mycase'", "path/to/file.py:function")
    proc = cli(launcher, "sweep", "s.toml", "--case-fn", "./mycase.py:run", "--no-progress", "-o",
               tmp_path / "r3.sqlite", cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    with sqlite3.connect(tmp_path / "r3.sqlite") as con:
        assert [json.loads(r[0]) for r in con.execute("SELECT outputs FROM cases")] == [{"gi_1": 1.5}] * 2
    assert not list(cwd.glob("IMPORTED-*")) and ENV["PYTHONPATH"] == env_path


def test_workers_never_read_the_old_shared_temp_path(tmp_path):
    """The worker reads the model from the text the spec carries (hash-checked), not from a file
    planted at the predictable path the sweep used to trust (gearrattle-models-<uid>/<sha16>-<name>)."""
    from gearrattle.runs.cases import verified_model

    pressure_csv(tmp_path / "trace.csv")
    model = write(tmp_path / "engine.toml", ENGINE_MODEL)
    spec = load_sweep(write(tmp_path / "s.toml", 'model = "engine.toml"\n[grid]\nx = [1]\n'))
    planted_dir = Path(tempfile.gettempdir()) / f"gearrattle-models-{os.getuid() if hasattr(os, 'getuid') else 0}"
    planted = planted_dir / f"{spec.model_sha256[:16]}-{model.name}"
    planted_dir.mkdir(exist_ok=True)
    existed = planted.exists()
    try:
        if not existed:
            planted.write_text(ENGINE_MODEL.replace("J = 0.1", "J = 99.0"))
        model.unlink()  # the worker's own view of the model file is gone
        m, _ = verified_model(spec)
        assert m.components["flywheel"].values["J"] == 0.1
        tampered = dataclasses.replace(spec, model_text=spec.model_text.replace("J = 0.1", "J = 99.0"))
        with pytest.raises(ModelFileError, match="does not match its hash"):
            verified_model(tampered)
    finally:
        if not existed:
            planted.unlink(missing_ok=True)


# --------------------------------------------------------------------------- per-case timeout
def hanging_sweep(tmp_path: Path, options: str = "") -> Path:
    (tmp_path / "model.toml").write_text(DUMMY_MODEL)
    return write(tmp_path / "hang.toml", f"""\
        model = "model.toml"
        outputs = ["gi_1"]
        [options]
        hang_h1 = [0.05]
        log_dir = "{(tmp_path / 'log').as_posix()}"
        {options}
        [grid]
        "clutch.H1" = [0.0, 0.05, 0.1]
        """)


def worker_pids(log_dir: Path) -> set[int]:
    return {int(p.name.split(".")[1]) for p in log_dir.iterdir()}


def assert_gone(pid: int) -> None:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return
    except PermissionError:  # pragma: no cover - pid reused by another user's process
        return
    with open(f"/proc/{pid}/status") as fh:  # a zombie is gone too (it runs nothing)
        assert "zombie" in fh.read(), f"worker {pid} still running"


@pytest.mark.parametrize("how", ["options", "cli", "cli-ignoring-sigterm"])
def test_a_case_that_never_ends_times_out_and_the_sweep_goes_on(launcher, tmp_path, how):
    options = "case_timeout = 2" if how == "options" else ""
    if how == "cli-ignoring-sigterm":
        options += "\nignore_sigterm = true"
    sweep = hanging_sweep(tmp_path, options)
    (tmp_path / "log").mkdir()
    out = tmp_path / "r.sqlite"
    args = ["sweep", sweep, "--case-fn", "sweep_helpers:hangs_for", "--no-progress", "-j", "2", "-o", out]
    if how != "options":
        args += ["--case-timeout", "2"]
    proc = cli(launcher, *args, timeout=180)
    assert proc.returncode == 1, proc.stderr  # some cases failed
    assert "Traceback" not in proc.stderr and "timed out after 2 s" in proc.stderr
    with sqlite3.connect(out) as con:
        rows = {json.loads(p)["clutch.H1"]: (s, e) for p, s, e in con.execute("SELECT params, status, error FROM cases")}
        runs = [r[0] for r in con.execute("SELECT status FROM runs")]
    assert rows[0.0][0] == rows[0.1][0] == "ok"
    assert rows[0.05][0] == "failed" and rows[0.05][1].startswith("CaseTimeout: timed out after 2 s")
    assert runs == ["finished"]  # not left 'running'
    for pid in worker_pids(tmp_path / "log"):
        assert_gone(pid)


def test_the_default_case_timeout_grows_with_the_work(tmp_path):
    assert spec_mod.default_case_timeout({}) == 600.0
    assert spec_mod.default_case_timeout({"t_end": 3.0, "ensemble": 8}) == 600.0 + 60.0 * 24
    spec = load_sweep(hanging_sweep(tmp_path, "case_timeout = 7.5\nt_end = 2.0"))
    assert spec.case_timeout == 7.5 and "case_timeout" not in spec.options  # not an option of the case
    bad = hanging_sweep(tmp_path, "case_timeout = -1")
    with pytest.raises(SweepSpecError, match="case_timeout"):
        load_sweep(bad)
    assert sweep_main([str(hanging_sweep(tmp_path)), "--case-timeout", "0"]) == 2


def test_a_case_in_process_gets_what_is_left_of_its_timeout_as_solver_budget():
    import time

    from gearrattle.runs.cases import OPTION_DEFAULTS, _run_budget

    spec = dataclasses.make_dataclass("S", [("case_timeout", float)])(100.0)
    opts = dict(OPTION_DEFAULTS, max_wall=1e6)
    started = time.perf_counter() - 40.0  # 40 s of the case used already
    assert 0 < _run_budget(spec, opts, started, 1.0, 10) <= 60.0
    assert _run_budget(spec, dict(opts, max_wall=5.0), started, 1.0, 10) == 5.0
    with pytest.raises(TimeoutError, match="case timeout of 100 s"):
        _run_budget(spec, opts, time.perf_counter() - 101.0, 1.0, 10)


# --------------------------------------------------------------------------- case identity
def engine_sweep(tmp_path: Path) -> Path:
    pressure_csv(tmp_path / "trace.csv")
    write(tmp_path / "engine.toml", ENGINE_MODEL)
    return write(tmp_path / "s.toml", f"""\
        model = "engine.toml"
        outputs = ["indicated_mean"]
        [options]
        log_dir = "{(tmp_path / 'log').as_posix()}"
        [grid]
        x = [1]
        """)


def test_a_changed_pressure_csv_makes_the_case_run_again(tmp_path):
    sweep = engine_sweep(tmp_path)
    (tmp_path / "log").mkdir()
    out = tmp_path / "r.sqlite"
    first = run_sweep(sweep, sweep_helpers.engine_mean, out, workers=1, progress=False)
    assert first.ok and first.n_run == 1
    again = run_sweep(sweep, sweep_helpers.engine_mean, out, workers=1, progress=False)
    assert again.ok and again.n_skipped == 1 and again.n_run == 0
    pressure_csv(tmp_path / "trace.csv", peak_bar=80.0)  # the measured trace was replaced
    changed = run_sweep(sweep, sweep_helpers.engine_mean, out, workers=1, progress=False)
    assert changed.ok and changed.n_run == 1 and changed.n_skipped == 0
    means = [r["outputs"]["indicated_mean"] for r in (first.rows()[0], changed.rows()[0])]
    assert means[1] > means[0]  # the new result is the new trace's, not the stale one


def test_a_file_changed_after_the_sweep_started_fails_its_case(tmp_path):
    from gearrattle.runs.cases import verified_model

    spec = load_sweep(engine_sweep(tmp_path))
    assert [w for w, _, _ in spec.inputs] == ["components.engine.pressure_csv"]
    verified_model(spec)
    pressure_csv(tmp_path / "trace.csv", peak_bar=80.0)
    with pytest.raises(ModelFileError, match=r"trace\.csv: changed since the sweep started"):
        verified_model(spec)


def test_the_case_id_covers_the_version_and_every_input(tmp_path, monkeypatch):
    sweep = engine_sweep(tmp_path)
    base = load_sweep(sweep).cases()[0]["id"]
    monkeypatch.setattr(spec_mod, "_code_version", lambda: "9.9.9+0000000000000000")
    assert load_sweep(sweep).cases()[0]["id"] != base
    monkeypatch.undo()
    assert load_sweep(sweep).cases()[0]["id"] == base
    (tmp_path / "trace.csv").write_text((tmp_path / "trace.csv").read_text() + "\n")  # same data, other bytes
    assert load_sweep(sweep).cases()[0]["id"] != base


# --------------------------------------------------------------------------- the results file
def small_sweep(tmp_path: Path) -> Path:
    (tmp_path / "model.toml").write_text(DUMMY_MODEL)
    return write(tmp_path / "small.toml", """\
        model = "model.toml"
        outputs = ["gi_1"]
        [grid]
        "clutch.H1" = [0.0, 0.05, 0.1, 0.15]
        """)


def test_the_results_lock_holds_through_a_symlink(tmp_path):
    spec = load_sweep(small_sweep(tmp_path))
    real = tmp_path / "data" / "r.sqlite"
    real.parent.mkdir()
    (tmp_path / "link.sqlite").symlink_to(real)
    (tmp_path / "linkdir").symlink_to(real.parent, target_is_directory=True)
    with store_mod.results_lock(real):
        for other in (tmp_path / "link.sqlite", tmp_path / "linkdir" / "r.sqlite"):
            with pytest.raises(SweepError, match="in use by another sweep run"):
                run_sweep(spec, sweep_helpers.oscillator, other, workers=1, progress=False)
    res = run_sweep(spec, sweep_helpers.oscillator, tmp_path / "link.sqlite", workers=1, progress=False)
    assert res.ok and real.exists() and (tmp_path / "link.sqlite").is_symlink()


@pytest.mark.parametrize("error", [sqlite3.OperationalError("database or disk is full"),
                                   OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))])
def test_a_full_disk_mid_sweep_is_one_line_and_keeps_the_results(tmp_path, monkeypatch, capsys, error):
    sweep = small_sweep(tmp_path)
    out = tmp_path / "r.sqlite"
    real_record = store_mod.ResultStore.record
    calls = []

    def record_until_full(self, *args, **kwargs):
        calls.append(1)
        if len(calls) > 2:
            raise error
        return real_record(self, *args, **kwargs)

    monkeypatch.setattr(store_mod.ResultStore, "record", record_until_full)
    rc = sweep_main([str(sweep), "-o", str(out), "--case-fn", "sweep_helpers:oscillator", "--no-progress", "-j", "1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert str(error.strerror if isinstance(error, OSError) else error) in err and "2 case(s)" in err
    with sqlite3.connect(out) as con:
        assert con.execute("SELECT COUNT(*) FROM cases WHERE status = 'ok'").fetchone()[0] == 2
    monkeypatch.undo()
    res = run_sweep(sweep, sweep_helpers.oscillator, out, workers=1, progress=False)
    assert res.ok and res.n_skipped == 2 and res.n_run == 2  # the kept results are reused
