"""Issue 16: FMUs for every importer -- sources that are strict C99 (no POSIX constants), binaries
that export only the fmi2 functions (two FMUs in one process with RTLD_GLOBAL keep their own
models), the FMU determined by the model alone (same bytes from another folder, no path in it),
and fmi2GetReal discarding only when a requested value is non-finite."""
import json
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

from gearrattle.fmu_export.errors import ExportError
from gearrattle.fmu_export.fmu import build_fmu
from gearrattle.solver.build import CompilerNotFoundError, find_compiler

try:
    find_compiler()
    HAVE_CC = True
except CompilerNotFoundError:
    HAVE_CC = False
pytestmark = pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
needs_gcc = pytest.mark.skipif(not shutil.which("gcc"), reason="no gcc")
needs_nm = pytest.mark.skipif(not shutil.which("nm"), reason="no nm")

STRICT = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror"]
MODELS = Path(__file__).resolve().parent.parent / "models"


def toy_c(expr: str, tag: str) -> str:
    """A model without states: y0 = <expr> (of p[0], u[0]), y1 = sqrt(u[0]) (NaN for u < 0)."""
    return (
        '#include <math.h>\n#include "gr_model.h"\n'
        "static void rhs(double t, const double *x, const double *p, const double *u, const int *m, double *o)\n"
        "{ (void)t; (void)x; (void)p; (void)u; (void)m; (void)o; }\n"
        "static void outs(double t, const double *x, const double *p, const double *u, const int *m, double *o)\n"
        f"{{ (void)t; (void)x; (void)m; o[0] = {expr}; o[1] = sqrt(u[0]); }}\n"
        f'const gr_model GR_MODEL = {{0, 1, 1, 2, 0, 0, rhs, 0, outs, 0, 0, 0, 0, "{tag}", 0, 0}};\n')


TOY_META = {"outputs": [("y", "1"), ("root", "1")], "inputs": [("u", "1", 2.0)],
            "parameters": [("k", "1", 3.0, "gain", True)]}
#: value references of TOY_META (fmu_layout: outputs, inputs, parameters; no states)
VR_Y, VR_ROOT, VR_U, VR_K = 0, 1, 2, 3


def unzip(fmu: Path, where: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(where)
    return where


def source_files(root: Path) -> list[str]:
    md = ET.parse(root / "modelDescription.xml").getroot()
    return [f.get("name") for f in md.find("CoSimulation").iter("File")]


def build_from_sources(root: Path, lib: Path, *flags: str) -> Path:
    """The binary rebuilt from sources/ with plain gcc: every file in <SourceFiles>, nothing else."""
    src = root / "sources"
    r = subprocess.run(["gcc", *flags, "-shared", "-fPIC", *source_files(root), "-o", str(lib), "-lm"],
                       cwd=src, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return lib


def exported(lib: Path) -> set[str]:
    out = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True, text=True,
                         check=True, timeout=60).stdout
    return {ln.split()[-1] for ln in out.splitlines() if ln.strip()}


@pytest.fixture(scope="module")
def paper_fmu(tmp_path_factory):
    """The paper's model (its C uses pi: the case that needed M_PI), exported by the CLI."""
    out = tmp_path_factory.mktemp("paper") / "paper_idle.fmu"
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "export-fmu", str(MODELS / "paper_idle.toml"),
                        "--out", str(out)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    return out


# ----------------------------------------------------------------------------------------------
# 1. portable C99

@needs_gcc
def test_the_sources_compile_as_strict_c99(paper_fmu, tmp_path):
    root = unzip(paper_fmu, tmp_path / "u")
    src = root / "sources"
    model_c = (src / "paper_idle_model.c").read_text()
    assert "GR_PI" in model_c                  # the model does use pi ...
    for f in src.iterdir():                    # ... and no code (comments aside) names a POSIX-only constant
        code = re.sub(r"/\*.*?\*/", " ", f.read_text(), flags=re.S)
        assert not re.search(r"\bM_(PI|1_PI|E|LN2|LN10|SQRT2|SQRT1_2|2_PI|PI_2|PI_4|LOG2E|2_SQRTPI)\b", code), f.name
    build_from_sources(root, tmp_path / "strict.so", *STRICT)
    for f in sorted(src.glob("*.c")):          # each file on its own too (an importer may try)
        r = subprocess.run(["gcc", *STRICT, "-fPIC", "-c", f.name, "-o", str(tmp_path / (f.name + ".o"))],
                           cwd=src, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{f.name}: {r.stderr}"


# ----------------------------------------------------------------------------------------------
# 2. only the fmi2 functions leave the binary

@needs_gcc
@needs_nm
def test_a_binary_rebuilt_from_the_sources_exports_only_fmi2(paper_fmu, tmp_path):
    root = unzip(paper_fmu, tmp_path / "u")
    shipped = exported(root / "binaries" / "linux64" / "paper_idle.so")
    rebuilt = exported(build_from_sources(root, tmp_path / "plain.so"))
    assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetReal", "fmi2GetDerivatives"} <= rebuilt
    assert all(s.startswith("fmi2") for s in rebuilt), sorted(s for s in rebuilt if not s.startswith("fmi2"))
    assert shipped == rebuilt


_TWO_FMUS = r"""
import ctypes, json, sys
from ctypes import c_double, c_int, c_size_t, c_uint, c_void_p, c_char_p
LOGGER = ctypes.CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)
class Callbacks(ctypes.Structure):
    _fields_ = [("logger", LOGGER), ("allocate", c_void_p), ("free", c_void_p), ("step", c_void_p),
                ("env", c_void_p)]
log = LOGGER(lambda *a: None)
out = []
libs = [ctypes.CDLL(p, mode=ctypes.RTLD_GLOBAL) for p in sys.argv[1::2]]   # all loaded before any call
for lib, guid in zip(libs, sys.argv[2::2]):
    lib.fmi2Instantiate.restype = c_void_p
    lib.fmi2Instantiate.argtypes = [c_char_p, c_int, c_char_p, c_char_p, ctypes.POINTER(Callbacks), c_int, c_int]
    for f in ("fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode",
              "fmi2SetReal", "fmi2GetReal", "fmi2DoStep", "fmi2FreeInstance"):
        getattr(lib, f).argtypes = None
    cb = Callbacks(log, None, None, None, None)
    c = c_void_p(lib.fmi2Instantiate(b"i", 1, guid.encode(), b"", ctypes.byref(cb), 0, 0))
    assert c.value, "fmi2Instantiate failed"
    assert lib.fmi2SetupExperiment(c, 0, c_double(0), c_double(0), 0, c_double(0)) == 0
    assert lib.fmi2EnterInitializationMode(c) == 0 and lib.fmi2ExitInitializationMode(c) == 0
    vr, v = (c_uint * 1)(%(VR_U)d), (c_double * 1)(5.0)
    assert lib.fmi2SetReal(c, vr, c_size_t(1), v) == 0
    assert lib.fmi2DoStep(c, c_double(0), c_double(1e-3), 1) == 0
    y = (c_double * 1)()
    assert lib.fmi2GetReal(c, (c_uint * 1)(%(VR_Y)d), c_size_t(1), y) == 0
    out.append(y[0])
    lib.fmi2FreeInstance(c)
print("RESULT:" + json.dumps(out))
""".replace("%(VR_U)d", str(VR_U)).replace("%(VR_Y)d", str(VR_Y))


@needs_gcc
def test_two_fmus_in_one_process_with_rtld_global_keep_their_own_models(tmp_path):
    """Same sizes, different equations: bound to the other FMU's GR_MODEL, the second would
    silently compute the first one's output."""
    libs = []
    for name, expr in (("times", "p[0] * u[0]"), ("plus", "p[0] + u[0]")):
        fmu = build_fmu(toy_c(expr, name), TOY_META, tmp_path / f"{name}.fmu", model_identifier=name)
        root = unzip(fmu, tmp_path / name)
        guid = ET.parse(root / "modelDescription.xml").getroot().get("guid")
        libs += [str(build_from_sources(root, tmp_path / f"{name}_plain.so")), guid]
    r = subprocess.run([sys.executable, "-c", _TWO_FMUS, *libs], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    y = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith("RESULT:")][-1][7:])
    assert y == [15.0, 8.0]            # k = 3, u = 5: times gives 15, plus gives 8


# ----------------------------------------------------------------------------------------------
# 3. the model alone determines the FMU

def test_the_same_model_from_two_folders_is_the_same_fmu(tmp_path, monkeypatch):
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    fmus = []
    for d in ("first", "second/deeper"):
        folder = tmp_path / d
        folder.mkdir(parents=True)
        model = shutil.copy(MODELS / "single_pair.toml", folder / "single_pair.toml")
        out = tmp_path / f"{d.replace('/', '_')}.fmu"
        r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "export-fmu", str(model), "--out", str(out)],
                           capture_output=True, text=True, timeout=900, cwd=folder)
        assert r.returncode == 0, r.stderr
        fmus.append(out)
    a, b = (p.read_bytes() for p in fmus)
    assert a == b
    with zipfile.ZipFile(fmus[0]) as z:
        md = z.read("modelDescription.xml").decode()
        names = z.namelist()
        stamps = {i.date_time for i in z.infolist()}
    assert str(tmp_path) not in md and "single_pair.toml" not in md
    assert names == sorted(names) and stamps == {(1980, 1, 1, 0, 0, 0)}


def test_exporting_twice_gives_the_same_bytes_and_the_guid_follows_the_content(tmp_path, monkeypatch):
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    a = build_fmu(toy_c("p[0] * u[0]", "t"), TOY_META, tmp_path / "a" / "m.fmu", model_identifier="m")
    b = build_fmu(toy_c("p[0] * u[0]", "t"), TOY_META, tmp_path / "b" / "m.fmu", model_identifier="m",
                  build_dir=tmp_path / "tree")
    c = build_fmu(toy_c("p[0] - u[0]", "t"), TOY_META, tmp_path / "c" / "m.fmu", model_identifier="m")
    assert a.read_bytes() == b.read_bytes()

    def guid(p):
        with zipfile.ZipFile(p) as z:
            return ET.fromstring(z.read("modelDescription.xml")).get("guid")
    assert guid(a) != guid(c)
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    d = build_fmu(toy_c("p[0] * u[0]", "t"), TOY_META, tmp_path / "d" / "m.fmu", model_identifier="m")
    with zipfile.ZipFile(d) as z:
        assert ET.fromstring(z.read("modelDescription.xml")).get("generationDateAndTime") == "2023-11-14T22:13:20Z"
    assert guid(d) == guid(a)
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(ExportError, match="SOURCE_DATE_EPOCH"):
        build_fmu(toy_c("p[0] * u[0]", "t"), TOY_META, tmp_path / "e" / "m.fmu", model_identifier="m")
    assert not (tmp_path / "e").exists()


# ----------------------------------------------------------------------------------------------
# 4. fmi2GetReal: Discard only for a non-finite requested value

_GET_REAL = r"""
import json, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from ctypes import c_double, c_size_t, c_uint
md = read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]), modelIdentifier="toy", instanceName="i")
messages = []
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: messages.append([status, msg.decode()]))
fmu.instantiate(callbacks=cb, loggingOn=True)
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode(); fmu.exitInitializationMode()
fmu.setReal([%(VR_U)d], [-4.0])
def get(vrs):
    v = (c_double * len(vrs))()
    n = len(messages)
    status = fmu.dll.fmi2GetReal(fmu.component, (c_uint * len(vrs))(*vrs), c_size_t(len(vrs)), v)
    return {"status": status, "values": [repr(x) for x in v], "log": messages[n:]}
print("RESULT:" + json.dumps({"finite": get([%(VR_Y)d, %(VR_U)d]), "mixed": get([%(VR_Y)d, %(VR_ROOT)d, %(VR_K)d]),
                              "root": get([%(VR_ROOT)d])}))
""".replace("%(VR_U)d", str(VR_U)).replace("%(VR_Y)d", str(VR_Y)).replace("%(VR_ROOT)d", str(VR_ROOT)) \
   .replace("%(VR_K)d", str(VR_K))


def test_get_real_discards_only_when_a_requested_value_is_non_finite(tmp_path):
    pytest.importorskip("fmpy")
    fmu = build_fmu(toy_c("p[0] * u[0]", "toy"), TOY_META, tmp_path / "toy.fmu", model_identifier="toy")
    r = subprocess.run([sys.executable, "-c", _GET_REAL, str(fmu)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads([ln for ln in r.stdout.splitlines() if ln.startswith("RESULT:")][-1][7:])
    # u = -4: y = k*u = -12 is finite although root = sqrt(u) is not: the call is fmi2OK
    assert res["finite"] == {"status": 0, "values": ["-12.0", "-4.0"], "log": []}
    # asking for root too: fmi2Discard, the finite values still exact, the log names root
    mixed = res["mixed"]
    assert mixed["status"] == 2 and mixed["values"][0] == "-12.0" and mixed["values"][2] == "3.0"
    assert mixed["values"][1] == "nan"
    assert len(mixed["log"]) == 1 and mixed["log"][0][0] == 2
    assert "root is non-finite" in mixed["log"][0][1] and "1 of the 3" in mixed["log"][0][1]
    assert res["root"]["status"] == 2


# ----------------------------------------------------------------------------------------------
# 5. binaries for other platforms (ziglang's clang)

def pe_exports(data: bytes) -> tuple[int, set[str]]:
    """(machine, exported names) of a PE/COFF DLL, read from its export directory."""
    u16 = lambda o: int.from_bytes(data[o:o + 2], "little")
    u32 = lambda o: int.from_bytes(data[o:o + 4], "little")
    pe = u32(0x3C)
    assert data[pe:pe + 4] == b"PE\0\0"
    machine, nsec, opt_size = u16(pe + 4), u16(pe + 6), u16(pe + 20)
    opt = pe + 24
    assert u16(opt) == 0x20B                                   # PE32+
    exp_rva = u32(opt + 112)
    sections = [(u32(s + 12), max(u32(s + 8), u32(s + 16)), u32(s + 20))
                for s in range(opt + opt_size, opt + opt_size + 40 * nsec, 40)]

    def off(rva):
        return next(rva - va + raw for va, size, raw in sections if va <= rva < va + size)
    d = off(exp_rva)
    n_names, names_rva = u32(d + 24), u32(d + 32)
    names = set()
    for i in range(n_names):
        o = off(u32(off(names_rva) + 4 * i))
        names.add(data[o:data.index(b"\0", o)].decode())
    return machine, names


def macho_exports(data: bytes) -> tuple[int, set[str]]:
    """(cputype, exported names) of a 64-bit Mach-O dylib, from its symbol table (external,
    defined, not private-extern)."""
    u32 = lambda o: int.from_bytes(data[o:o + 4], "little")
    assert u32(0) == 0xFEEDFACF
    cputype, ncmds = u32(4), u32(16)
    o, names = 32, set()
    for _ in range(ncmds):
        cmd, size = u32(o), u32(o + 4)
        if cmd == 0x2:                                         # LC_SYMTAB
            symoff, nsyms, stroff = u32(o + 8), u32(o + 12), u32(o + 16)
            for k in range(nsyms):
                e = symoff + 16 * k
                n_type = data[e + 4]
                if n_type & 0x01 and not n_type & 0x10 and n_type & 0x0E == 0x0E:
                    s = stroff + u32(e)
                    names.add(data[s:data.index(b"\0", s)].decode().removeprefix("_"))
        o += size
    return cputype, names


def macho_commands(data: bytes) -> list[int]:
    """The load command types of a 64-bit Mach-O file."""
    u32 = lambda o: int.from_bytes(data[o:o + 4], "little")
    o, cmds = 32, []
    for _ in range(u32(16)):
        cmds.append(u32(o))
        o += u32(o + 4)
    return cmds


def fat_slices(data: bytes) -> dict[int, bytes]:
    """{cputype: slice} of a universal (fat) Mach-O file, read from its big-endian header."""
    u32 = lambda o: int.from_bytes(data[o:o + 4], "big")
    assert u32(0) == 0xCAFEBABE
    out = {}
    for k in range(u32(4)):
        e = 8 + 20 * k
        cpu, offset, size, align = u32(e), u32(e + 8), u32(e + 12), u32(e + 16)
        assert offset % (1 << align) == 0
        out[cpu] = data[offset:offset + size]
    return out


def test_export_fmu_builds_win64_and_darwin64_binaries_that_export_only_fmi2(paper_fmu, tmp_path):
    pytest.importorskip("ziglang")
    out = tmp_path / "all.fmu"
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "export-fmu", str(MODELS / "paper_idle.toml"),
                        "--platforms", "linux64,win64,darwin64", "--out", str(out)],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    with zipfile.ZipFile(out) as z, zipfile.ZipFile(paper_fmu) as z1:
        bins = {n: z.read(n) for n in z.namelist() if n.startswith("binaries/")}
        default_so = z1.read("binaries/linux64/paper_idle.so")
    assert sorted(bins) == ["binaries/darwin64/paper_idle.dylib", "binaries/linux64/paper_idle.so",
                            "binaries/win64/paper_idle.dll"]
    assert bins["binaries/linux64/paper_idle.so"] == default_so     # the host's build, as without --platforms
    machine, win = pe_exports(bins["binaries/win64/paper_idle.dll"])
    assert machine == 0x8664                                        # x86-64
    # darwin64: one universal binary, an x86-64 and an arm64 (Apple silicon) slice
    slices = fat_slices(bins["binaries/darwin64/paper_idle.dylib"])
    assert sorted(slices) == [0x01000007, 0x0100000C]
    macs = []
    for cputype, data in slices.items():
        cpu, mac = macho_exports(data)
        assert cpu == cputype
        if cpu == 0x0100000C:           # macOS on arm64 loads signed code only: zig signs it ad hoc
            assert 0x1D in macho_commands(data)                     # LC_CODE_SIGNATURE
        macs.append(mac - {"_mh_dylib_header", "__dso_handle"})      # the linker's own, in every dylib
    if shutil.which("nm"):
        linux = exported(unzip(paper_fmu, tmp_path / "u") / "binaries" / "linux64" / "paper_idle.so")
    else:
        linux = win
    assert "fmi2DoStep" in win and win == linux and all(m == linux for m in macs), \
        (sorted(win ^ linux), [sorted(m ^ linux) for m in macs])
    again = tmp_path / "again" / "all.fmu"          # reproducible on every platform
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "export-fmu", str(MODELS / "paper_idle.toml"),
                        "--platforms", "darwin64,win64,linux64", "--out", str(again)],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    assert again.read_bytes() == out.read_bytes()


def test_an_unknown_platform_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "gearrattle.cli", "export-fmu", "paper_idle", "--platforms",
                        "linux64,win32", "--out", str(tmp_path / "x.fmu")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "win32" in lines[0] and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []
