"""Issue 11, the cache heals itself: every cached artifact (generated C, compiled library) is checked
against a record of its size and sha256 before use, and a loaded library against the system it is
for; a damaged or foreign entry is rebuilt.  An unusable cache directory falls back to a private
one with a one-line note; compiler problems are one-line errors (or, for method "auto", the scipy
path with a one-line note); temporary files of a killed build are cleaned by the next build.

Damaged libraries are loaded by a fresh interpreter: a truncated one crashed it with SIGBUS, and
a process never loads one file twice.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from gearrattle.assembly import Model, assemble
from gearrattle.components import Inertia, Spring, SpringDamper
from gearrattle.solver import build, compiled_methods, default_method, solve
from gearrattle.solver.build import BuildError, CompilerNotFoundError, build_library, read_verified
from gearrattle.solver.compiled import CompiledModel
from gearrattle.system import cache as cache_store

try:
    build.find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")

TOY = Path(__file__).resolve().parent.parent / "data" / "toy_models"
X = [0.01, -0.02, 0.3, 0.1]

# model A (two masses, a spring) or B (a spring-damper instead): same sizes, other equations
SCRIPT = r"""
import json, os, sys
from gearrattle.assembly import Model, assemble
from gearrattle.components import Inertia, Spring, SpringDamper
from gearrattle.solver.compiled_methods import compiled_model
kind = sys.argv[1]
el = Spring("k", k=100.0) if kind == "A" else SpringDamper("k", k=100.0, d=3.0)
s = assemble(Model(kind, [Inertia("J1", J=0.1), el, Inertia("J2", J=0.2)],
                   [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")]))
cm = compiled_model(s)
x = [0.01, -0.02, 0.3, 0.1]
print(json.dumps({"lib": str(cm.path), "mode": os.stat(cm.path.parent).st_mode & 0o777,
                  "rhs": list(cm.rhs(0.0, x, s.p0)), "ref": list(s.rhs(0.0, x, s.p0))}))
"""


def model(kind="A"):
    el = Spring("k", k=100.0) if kind == "A" else SpringDamper("k", k=100.0, d=3.0)
    return Model(kind, [Inertia("J1", J=0.1), el, Inertia("J2", J=0.2)],
                 [("J1.flange_b", "k.flange_a"), ("k.flange_b", "J2.flange_a")])


def run(kind, cache, **env):
    """Build and evaluate model `kind` in a fresh interpreter; its JSON report and stderr."""
    r = subprocess.run([sys.executable, "-c", SCRIPT, kind], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "GEARRATTLE_CACHE": str(cache), **env})
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    return json.loads(r.stdout.splitlines()[-1]), r.stderr


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """A private cache and a process state as if nothing had been built or noted yet."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("GEARRATTLE_CACHE", str(cache))
    monkeypatch.setattr(cache_store, "_FALLBACK", {})
    monkeypatch.setattr(cache_store, "_CHECKED", set())
    monkeypatch.setattr(cache_store, "_NOTED", set())
    monkeypatch.setattr(compiled_methods, "_LOADED", {})
    build._probe.cache_clear()
    yield cache
    build._probe.cache_clear()


def record(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def digest_of(lib: Path) -> str:
    return lib.name[len("gr_"):-len(lib.suffix)]


# --- damaged or foreign compiled libraries ---------------------------------------------------
@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A cache holding models A and B, built once; each test damages a copy."""
    cache = tmp_path_factory.mktemp("built")
    a, _ = run("A", cache)
    b, _ = run("B", cache)
    assert a["lib"] != b["lib"] and np.allclose(a["rhs"], a["ref"], rtol=1e-13)
    return cache, a, b


def _damage(kind, lib_a: Path, lib_b: Path):
    data = lib_a.read_bytes()
    if kind == "truncated":
        lib_a.write_bytes(data[: len(data) // 2])
    elif kind == "empty":
        lib_a.write_bytes(b"")
    elif kind == "garbage":
        lib_a.write_bytes(os.urandom(len(data)))
    elif kind == "other model":
        lib_a.write_bytes(lib_b.read_bytes())
    elif kind == "other model with its record":
        lib_a.write_bytes(lib_b.read_bytes())
        record(lib_a).write_bytes(record(lib_b).read_bytes())
    elif kind == "other model with a forged record":
        other = lib_b.read_bytes()
        lib_a.write_bytes(other)
        record(lib_a).write_bytes(build._record(other, digest_of(lib_a)))
    elif kind == "record missing":
        record(lib_a).unlink()


@pytest.mark.parametrize("kind", ["truncated", "empty", "garbage", "other model", "other model with its record",
                                  "other model with a forged record", "record missing"])
def test_a_damaged_or_foreign_library_is_rebuilt(built, tmp_path, kind):
    import shutil
    cache = tmp_path / "cache"
    shutil.copytree(built[0], cache)
    a, b = built[1], built[2]
    lib_a, lib_b = cache / Path(a["lib"]).name, cache / Path(b["lib"]).name
    _damage(kind, lib_a, lib_b)
    out, err = run("A", cache)
    assert Path(out["lib"]) == lib_a
    np.testing.assert_allclose(out["rhs"], out["ref"], rtol=1e-13)
    assert out["rhs"] == a["rhs"]
    assert read_verified(lib_a, digest_of(lib_a)) is not None        # healed: verified again
    assert "Traceback" not in err


def test_a_loaded_library_of_another_system_is_discarded_and_rebuilt(fresh, monkeypatch):
    sa, sb = assemble(model("A")), assemble(model("B"))
    lib_b = compiled_methods.compiled_model(sb).path
    real = compiled_methods.build_library
    calls = []

    def hand_out_b_first(src, **kw):     # a cache that serves B's library for A, once
        calls.append(1)
        return lib_b if len(calls) == 1 else real(src, **kw)

    monkeypatch.setattr(compiled_methods, "build_library", hand_out_b_first)
    cm = compiled_methods.compiled_model(sa)
    assert cm.content_hash == sa.content_hash and cm.path != lib_b and not lib_b.exists()
    np.testing.assert_allclose(cm.rhs(0.0, X, sa.p0), sa.rhs(0.0, X, sa.p0), rtol=1e-13)


def test_a_library_that_stays_foreign_is_a_one_line_build_error(fresh, monkeypatch):
    sa, sb = assemble(model("A")), assemble(model("B"))
    lib_b = compiled_methods.compiled_model(sb).path
    monkeypatch.setattr(compiled_methods, "build_library", lambda src, **kw: lib_b)
    with pytest.raises(BuildError) as e:
        compiled_methods.compiled_model(sa)
    assert "not the one built for system 'A'" in str(e.value) and "\n" not in str(e.value)


def test_a_file_that_is_not_a_library_is_a_one_line_build_error(tmp_path):
    bad = tmp_path / "gr_bad.so"
    bad.write_bytes(b"\x7fELF garbage")
    with pytest.raises(BuildError) as e:
        CompiledModel(bad)
    assert "not a loadable gearrattle model library" in str(e.value) and "\n" not in str(e.value)


# --- damaged cached C ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["truncated", "garbage", "other model's C with its record",
                                  "other model's C with a forged record"])
def test_a_damaged_or_foreign_cached_c_source_is_regenerated(fresh, kind):
    from gearrattle.system.codegen import generate_c
    sa, sb = assemble(model("A")), assemble(model("B"))
    src_b = sb.c_source
    entry = fresh / "csrc" / f"{sa.structure_key}.c"
    sa.c_source
    assert read_verified(entry, sa.structure_key) is not None
    entry_b = fresh / "csrc" / f"{sb.structure_key}.c"
    if kind == "truncated":
        entry.write_text(entry.read_text()[:100])
    elif kind == "garbage":
        entry.write_bytes(os.urandom(2000))
    elif kind == "other model's C with its record":
        entry.write_bytes(entry_b.read_bytes())
        record(entry).write_bytes(record(entry_b).read_bytes())
    else:
        entry.write_text(src_b)
        record(entry).write_bytes(build._record(src_b.encode(), sa.structure_key))
    again = assemble(model("A"))
    assert again.c_source == generate_c(again)
    assert read_verified(entry, sa.structure_key) == again.c_source.encode()
    cm = compiled_methods.compiled_model(again)
    np.testing.assert_allclose(cm.rhs(0.0, X, again.p0), again.rhs(0.0, X, again.p0), rtol=1e-13)


# --- an unusable cache directory ------------------------------------------------------------
def test_an_unwritable_cache_falls_back_to_a_private_one_with_one_note(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    out, err = run("A", blocker / "cache")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "not usable" in lines[0] and "private temporary cache" in lines[0], err
    private = Path(out["lib"]).parent
    assert private != blocker / "cache" and out["mode"] == 0o700
    np.testing.assert_allclose(out["rhs"], out["ref"], rtol=1e-13)
    assert not private.exists()                       # removed when the process ended


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes to a read-only directory")
def test_a_read_only_cache_falls_back(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        out, err = run("A", ro)
    finally:
        ro.chmod(0o755)
    assert "not usable" in err and Path(out["lib"]).parent != ro


def test_a_cache_other_users_can_write_is_neither_read_nor_written(fresh, built):
    import shutil
    shutil.copytree(built[0], fresh)                 # valid entries, but anyone could have put them there
    before = sorted(p.name for p in fresh.rglob("*"))
    fresh.chmod(0o777)
    cm = compiled_methods.compiled_model(assemble(model("A")))
    assert cm.path.parent != fresh and sorted(p.name for p in fresh.rglob("*")) == before


def test_a_full_cache_falls_back_to_a_private_one(fresh, monkeypatch, capsys):
    """No space in the configured cache: every write there fails with ENOSPC."""
    import errno
    real_bytes, real_text = Path.write_bytes, Path.write_text

    def full(real):
        def write(self, *a, **kw):
            if str(self).startswith(str(fresh)):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
            return real(self, *a, **kw)
        return write

    monkeypatch.setattr(Path, "write_bytes", full(real_bytes))
    monkeypatch.setattr(Path, "write_text", full(real_text))
    s = assemble(model("A"))
    cm = compiled_methods.compiled_model(s)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "private temporary cache" in err[0]
    assert not str(cm.path).startswith(str(fresh))
    np.testing.assert_allclose(cm.rhs(0.0, X, s.p0), s.rhs(0.0, X, s.p0), rtol=1e-13)


# --- compiler problems ------------------------------------------------------------------------
def test_cc_false_is_a_one_line_build_error_with_the_output_in_a_log(fresh, monkeypatch):
    monkeypatch.setenv("CC", "false")
    with pytest.raises(BuildError) as e:
        build_library((TOY / "oscillator.c").read_text())
    msg = str(e.value)
    assert "\n" not in msg and "failed" in msg and e.value.log_path is not None
    assert str(e.value.log_path) in msg and "false" in e.value.log_path.read_text()


def test_a_compiler_failing_on_our_code_names_its_first_error(fresh, monkeypatch, tmp_path):
    cc = tmp_path / "badcc"
    cc.write_text("#!/bin/sh\necho 'model.c:3:1: error: boom' >&2\necho 'more detail' >&2\nexit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    with pytest.raises(BuildError) as e:
        build_library((TOY / "oscillator.c").read_text())
    assert "error: boom" in str(e.value) and "\n" not in str(e.value)
    assert "more detail" in e.value.output and "more detail" in e.value.log_path.read_text()


@pytest.mark.parametrize("cc", ["false", "/no/such/cc"])
def test_method_auto_falls_back_to_scipy_with_one_note(fresh, monkeypatch, capsys, cc):
    monkeypatch.setenv("CC", cc)
    s = assemble(model("A"))
    assert default_method(s) == "scipy-DOP853"
    res = solve(s, 0.05, sample_rate=100)
    assert res.ok and res.method.startswith("scipy-")
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "using the scipy path" in err[0], err


def test_a_missing_compiler_is_a_one_line_error(fresh, monkeypatch):
    monkeypatch.setenv("CC", "/no/such/cc")
    with pytest.raises(CompilerNotFoundError) as e:
        build_library("/* never compiled */")
    assert "\n" not in str(e.value) and "/no/such/cc" in str(e.value)


# --- temporary files of builds that did not finish ---------------------------------------------
def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_build_killed_while_compiling_leaves_nothing_after_the_next_build(fresh, tmp_path):
    marker = tmp_path / "compiling"
    cc = tmp_path / "slowcc"
    cc.write_text(f'#!/bin/sh\n[ "$1" = --version ] && {{ echo slowcc 1.0; exit 0; }}\ntouch {marker}\nsleep 60\n')
    cc.chmod(0o755)
    code = (f"from gearrattle.solver.build import build_library\n"
            f"build_library(open({str(TOY / 'oscillator.c')!r}).read())\n")
    p = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "GEARRATTLE_CACHE": str(fresh),
                                                            "CC": str(cc)}, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not marker.exists() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.05)
        assert marker.exists()
    finally:
        os.killpg(p.pid, signal.SIGKILL)          # the build and its compiler, as a crash would
        p.wait()
    leftovers = [e.name for e in fresh.iterdir() if e.name.startswith(".")]
    assert leftovers                              # the killed build left its folder
    # synthetic leftovers: an older release's temp library of a dead process, one of another host
    # older than an hour, and two that must stay (this process's, another host's recent one)
    dead = fresh / f".gr_{'0' * 64}.{_dead_pid()}.{uuid.uuid4().hex}.so"
    foreign_old = fresh / f".x.c.deadbeef-1.{uuid.uuid4().hex}.tmp"
    foreign_new = fresh / f".y.c.deadbeef-1.{uuid.uuid4().hex}.tmp"
    mine = fresh / build._temp_name("z.c")
    unrelated = fresh / "notes.txt"
    for f in (dead, foreign_old, foreign_new, mine, unrelated):
        f.write_bytes(b"x")
    os.utime(foreign_old, (time.time() - 2 * build.STALE_SECONDS,) * 2)
    build_library((TOY / "oscillator.c").read_text())
    names = {e.name for e in fresh.iterdir()}
    assert not set(leftovers) & names and dead.name not in names and foreign_old.name not in names
    assert {foreign_new.name, mine.name, unrelated.name} <= names
