"""Compiling an FMU's binary: the sources tree, the model probe (sizes checked against the
metadata), ``fmu_layout.h`` and the shared library ``binaries/<platform>/<modelIdentifier><suffix>``.

The C compiler is the project's one (solver/build.py :func:`~gearrattle.solver.build.check_compiler`:
``cc`` if given, else ``$CC``, else cc / gcc / clang on PATH, verified by a test build), so a missing
or broken compiler gives the same one-line message as for the compiled solver.  Every compiler run is
bounded by solver/build.py's ``COMPILE_TIMEOUT``; the probe by :data:`PROBE_TIMEOUT`.

``sources/`` holds everything needed to rebuild the binary: two translation units
(:func:`source_files`), ``gr_fmu.c`` (includes ``gr_integrators.c`` and ``fmi2_wrapper.c``) and
``gr_fmu_model.c`` (includes ``<id>_model.c``), which hide every symbol but the fmi2 functions
without any compiler flag, plus the headers.  The binary is built from exactly
that file, in ``sources/`` with relative names (no build path reaches it: same model, same bytes).
:class:`Toolchain` says for which platform folder and library suffix a compiler builds.
"""
from __future__ import annotations

import importlib.util
import json
import platform
import shutil
import struct
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..solver.build import COMPILE_TIMEOUT, check_compiler
from .errors import ExportError, FmuBuildError
from .metadata import FmuLayout, FmuMetadata

__all__ = ["Toolchain", "host_toolchain", "copy_sources", "probe_model", "check_sizes", "write_layout_header",
           "build_library", "source_files", "model_source", "toolchains", "cross_toolchain", "universal_macho", "CS_METHODS", "CROSS_TARGETS", "PROBE_TIMEOUT",
           "UNITS"]

#: Co-Simulation integrators of fmi2_wrapper.c
CS_METHODS = {"dopri5": "GR_DOPRI5", "rodas4": "GR_RODAS4"}
#: wall-time bound of the model probe [s]
PROBE_TIMEOUT = 60.0
#: flags of the binary (gr_fmu.c hides every other symbol itself; the flag is a second guard)
BASE_CFLAGS = ("-O2", "-fPIC", "-fvisibility=hidden")
#: the FMU's translation units (fmu_export/csrc): integrators + wrapper, and the model
UNITS = ("gr_fmu.c", "gr_fmu_model.c")
#: FMI 2.0 platform folder -> (targets, library suffix) of the cross-compiler: the clang of the
#: ``ziglang`` package (pip install ziglang), for every platform but the host's.  darwin64 is one
#: universal binary of an x86-64 and an arm64 slice: FMI 2.0 has one folder for 64-bit macOS, and
#: importers on Apple silicon load darwin64 too (FMI 2.0 names no folder for aarch64 Linux)
CROSS_TARGETS = {"linux64": (("x86_64-linux-gnu",), ".so"), "win64": (("x86_64-windows-gnu",), ".dll"),
                 "darwin64": (("x86_64-macos", "aarch64-macos"), ".dylib")}
#: Mach-O: the universal ("fat") header's magic and each slice's alignment (log2; as Apple's lipo)
FAT_MAGIC = 0xCAFEBABE
MACHO_CPU_ARM64 = 0x0100000C
FAT_ALIGN = {MACHO_CPU_ARM64: 14}
FAT_ALIGN_DEFAULT = 12


@dataclass(frozen=True)
class Toolchain:
    """C compiler commands and what they build: the FMI platform folder and the library suffix.
    More than one command: one slice each of a universal binary (darwin64)."""

    cmds: tuple[tuple[str, ...], ...]
    platform: str
    suffix: str

    @property
    def cmd(self) -> tuple[str, ...]:
        return self.cmds[0]


def host_toolchain(cc: str | None = None) -> Toolchain:
    """The checked compiler (solver/build.py) for this machine's FMI platform (linux64, darwin64)."""
    plat, suffix = _host_platform()
    return Toolchain((tuple(check_compiler(cc)),), plat, suffix)


def cross_toolchain(plat: str) -> Toolchain:
    """ziglang's clang for an FMI platform folder of :data:`CROSS_TARGETS` (the package must be installed)."""
    targets, suffix = CROSS_TARGETS[plat]
    return Toolchain(tuple((sys.executable, "-m", "ziglang", "cc", "-target", t) for t in targets), plat, suffix)


def toolchains(platforms: Sequence[str] | None, cc: str | None = None) -> tuple[Toolchain, list[Toolchain]]:
    """(the host's compiler, the compilers for ``platforms``): FMI folder names, default the host's;
    the host's own compiler builds the host platform, ziglang's clang the others (ExportError if
    it is not installed).  The host's also builds the model probe, which runs here."""
    host = host_toolchain(cc)
    wanted = list(dict.fromkeys(platforms or [host.platform]))
    unknown = [p for p in wanted if p != host.platform and p not in CROSS_TARGETS]
    if unknown:
        raise ExportError(f"platform {unknown[0]!r}: must be one of {', '.join(sorted({host.platform, *CROSS_TARGETS}))}")
    cross = [p for p in wanted if p != host.platform]
    if cross and importlib.util.find_spec("ziglang") is None:
        raise ExportError(f"platform {cross[0]}: needs the cross-compiler of the ziglang package (pip install ziglang)")
    return host, [host if p == host.platform else cross_toolchain(p) for p in wanted]


def _host_platform() -> tuple[str, str]:
    sysname = platform.system()
    bits64 = sys.maxsize > 2**32
    if sysname == "Linux":
        return ("linux64" if bits64 else "linux32"), ".so"
    if sysname == "Darwin":
        return "darwin64", ".dylib"
    raise FmuBuildError(f"building the FMU binary on {sysname} is not supported (use the sources/ "
                        "folder of an FMU built on Linux, e.g. with `fmpy compile`)")


def csrc_dirs() -> tuple[Path, Path]:
    """(fmu_export/csrc, solver/csrc) -- in the repository and in an installed package alike."""
    here = Path(__file__).absolute().parent
    fmu_csrc = here / "csrc"
    solver_csrc = here.parent / "solver" / "csrc"
    if not (solver_csrc / "gr_model.h").is_file():
        try:
            import importlib.util

            spec = importlib.util.find_spec("gearrattle.solver")
            if spec and spec.submodule_search_locations:
                cand = Path(list(spec.submodule_search_locations)[0]) / "csrc"
                if (cand / "gr_model.h").is_file():
                    solver_csrc = cand
        except Exception:
            pass
    return fmu_csrc, solver_csrc


def model_source(model_identifier: str) -> str:
    return f"{model_identifier}_model.c"


def source_files(model_identifier: str) -> list[str]:
    """The translation units of the FMU (listed in the model description's SourceFiles)."""
    return list(UNITS)


def copy_sources(c_src: str, model_identifier: str, src: Path) -> None:
    """Fill ``src`` (the FMU's sources/ folder) with the model C and the shipped C files."""
    fmu_csrc, solver_csrc = csrc_dirs()
    for f in (fmu_csrc / "fmi2_wrapper.c", *(fmu_csrc / u for u in UNITS), solver_csrc / "gr_model.h",
              solver_csrc / "gr_integrators.h", solver_csrc / "gr_integrators.c"):
        if not f.is_file():
            raise FmuBuildError(f"missing C source {f}")
    src.mkdir(parents=True)
    (src / model_source(model_identifier)).write_text(c_src)
    for f in ("gr_model.h", "gr_integrators.h", "gr_integrators.c"):
        shutil.copyfile(solver_csrc / f, src / f)
    for f in ("fmi2_wrapper.c", *UNITS, *sorted(g.name for g in fmu_csrc.glob("fmi2*.h"))):
        shutil.copyfile(fmu_csrc / f, src / f)


def cflags(extra_cflags: Sequence[str]) -> list[str]:
    """Flags of a compile run in sources/ (headers found there: no build path in the command)."""
    return [*BASE_CFLAGS, "-I.", *extra_cflags]


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    try:
        r = subprocess.run(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           timeout=COMPILE_TIMEOUT, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise FmuBuildError(f"{what} did not finish within {COMPILE_TIMEOUT:g} s ({' '.join(cmd)})") from None
    if r.returncode != 0:
        raise FmuBuildError(f"{what} failed ({' '.join(cmd)}):\n{r.stdout}")


_PROBE_C = r"""
#include <math.h>
#include <stdio.h>
#include "gr_model.h"
extern const gr_model GR_MODEL;
static void jstr(const char *s) {
    putchar('"');
    if (s) for (; *s; s++) {
        unsigned char c = (unsigned char)*s;
        if (c == '"' || c == '\\') printf("\\%c", c);
        else if (c < 32) printf("\\u%04x", c);
        else putchar(c);
    }
    putchar('"');
}
int main(void) {
    const gr_model *m = &GR_MODEL;
    int i;
    printf("{\"nx\": %d, \"np\": %d, \"nu\": %d, \"ny\": %d, \"ng\": %d, \"nm\": %d, ",
           m->nx, m->np, m->nu, m->ny, m->ng, m->nm);
    printf("\"rhs\": %d, \"jac\": %d, \"outputs\": %d, \"events\": %d, \"update_modes\": %d, \"init_modes\": %d, ",
           m->rhs != 0, m->jac != 0, m->outputs != 0, m->events != 0, m->update_modes != 0, m->init_modes != 0);
    printf("\"content_hash\": ");
    if (m->content_hash) jstr(m->content_hash); else printf("null");
    printf(", \"atol\": ");
    if (!m->atol || m->nx < 0) printf("null");
    else {
        putchar('[');
        for (i = 0; i < m->nx; i++) {
            if (i) printf(", ");
            if (isfinite(m->atol[i])) printf("%.17g", m->atol[i]); else printf("null");
        }
        putchar(']');
    }
    printf("}\n");
    return 0;
}
"""



def probe_model(tc: Toolchain, extra_cflags: Sequence[str], model_c: Path, obj: Path) -> dict:
    """Sizes, callbacks, content hash and atol of the compiled GR_MODEL, read by running a probe
    built with it (unoptimized: it only reads constants; a host program: ``tc`` builds for this
    machine)."""
    (obj / "probe.c").write_text(_PROBE_C)
    _run([*tc.cmd, *cflags(extra_cflags), "-O0", "-I", str(model_c.parent), str(obj / "probe.c"), str(model_c),
          "-o", str(obj / "probe"), "-lm"], obj, "building the model probe")
    try:
        r = subprocess.run([str(obj / "probe")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           timeout=PROBE_TIMEOUT, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise FmuBuildError(f"the model probe did not finish within {PROBE_TIMEOUT:g} s") from None
    if r.returncode != 0:
        raise FmuBuildError(f"the model probe failed:\n{r.stdout}{r.stderr}")
    return json.loads(r.stdout)


def check_sizes(info: dict, meta: FmuMetadata) -> FmuLayout:
    """The value-reference layout of the probed model; ValueError if the metadata does not match it."""
    nx, ny, nu, np_, ng, nm = (info[k] for k in ("nx", "ny", "nu", "np", "ng", "nm"))
    problems = []
    for what, n_meta, n_model in (("states", len(meta.states), nx), ("outputs", len(meta.outputs), ny),
                                  ("inputs", len(meta.inputs), nu), ("parameters", len(meta.parameters), np_)):
        if n_meta != n_model:
            problems.append(f"{what}: metadata has {n_meta}, the model has {n_model}")
    if meta.modes and len(meta.modes) != nm:
        problems.append(f"modes: metadata has {len(meta.modes)}, the model has {nm}")
    if min(nx, ny, nu, np_, ng, nm) < 0:
        problems.append("negative sizes in GR_MODEL")
    if not info["rhs"]:
        problems.append("GR_MODEL.rhs is NULL")
    if ng > 0 and not info["events"]:
        problems.append("GR_MODEL.events is NULL but ng > 0")
    if ny > 0 and not info["outputs"]:
        problems.append("GR_MODEL.outputs is NULL but ny > 0")
    if problems:
        raise ExportError("metadata does not match the compiled model: " + "; ".join(problems))
    return FmuLayout(nx=nx, ny=ny, nu=nu, np=np_, nm=nm)


# ----------------------------------------------------------------------------------------------
# fmu_layout.h: user names become C string literals here and nowhere else

def _c_string(s: str) -> str:
    out = []
    for b in s.encode("utf-8"):
        ch = chr(b)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= b < 127 and ch != "?":   # '?' avoided because of trigraphs
            out.append(ch)
        else:
            out.append("\\%03o" % b)
    return '"' + "".join(out) + '"'


def _c_double(v: float) -> str:
    r = repr(float(v))
    return r if any(c in r for c in ".eE") else r + ".0"


def _c_array(ctype: str, name: str, values: Sequence[str], n_macro: str) -> str:
    body = ", ".join(values) if values else "0"
    return f"static const {ctype} {name}[{n_macro} > 0 ? {n_macro} : 1] = {{{body}}};\n"



def write_layout_header(path: Path, meta: FmuMetadata, lay: FmuLayout, *, model_identifier: str, guid: str,
                        ng: int, cs_method: str, tolerance: float, max_steps: int, nominals: list[float],
                        init_status: bool = False) -> None:
    """fmu_layout.h: identifier, GUID, sizes, value references, start values and names for fmi2_wrapper.c
    (``init_status``: the model defines gr_model_init_modes, init_modes with its GR_MODES_* bits)."""
    names = meta.variable_names(lay.nm)
    lines = [
        "/* fmu_layout.h -- generated by gearrattle.fmu_export.fmu.build_fmu; do not edit. */",
        "#ifndef FMU_LAYOUT_H", "#define FMU_LAYOUT_H",
        f"#define FMU_MODEL_IDENTIFIER {_c_string(model_identifier)}",
        f"#define FMU_MODEL_SOURCE {_c_string(model_source(model_identifier))}",
        "#ifndef FMU_LAYOUT_NAMES_ONLY",
        f"#define FMU_GUID {_c_string(guid)}",
        f"#define FMU_NX {lay.nx}", f"#define FMU_NY {lay.ny}", f"#define FMU_NU {lay.nu}",
        f"#define FMU_NP {lay.np}", f"#define FMU_NG {ng}", f"#define FMU_NM {lay.nm}",
        f"#define FMU_VR_X {lay.vr_x}", f"#define FMU_VR_DX {lay.vr_dx}", f"#define FMU_VR_Y {lay.vr_y}",
        f"#define FMU_VR_U {lay.vr_u}", f"#define FMU_VR_P {lay.vr_p}", f"#define FMU_VR_MODE {lay.vr_mode}",
        f"#define FMU_VR_END {lay.vr_end}",
        f"#define FMU_CS_METHOD {CS_METHODS[cs_method]}",
        f"#define FMU_DEFAULT_TOL {_c_double(tolerance)}",
        f"#define FMU_MAX_STEPS {max_steps}L",
        f"#define FMU_INIT_STATUS {1 if init_status else 0}",
        "",
    ]
    body = "\n".join(lines)
    body += _c_array("double", "FMU_X_START", [_c_double(s.start) for s in meta.states], "FMU_NX")
    body += _c_array("double", "FMU_X_NOMINAL", [_c_double(v) for v in nominals], "FMU_NX")
    body += _c_array("double", "FMU_U_START", [_c_double(i.start) for i in meta.inputs], "FMU_NU")
    body += _c_array("double", "FMU_P_START", [_c_double(p.start) for p in meta.parameters], "FMU_NP")
    body += _c_array("unsigned char", "FMU_P_TUNABLE", ["1" if p.tunable else "0" for p in meta.parameters],
                     "FMU_NP")
    body += _c_array("char *const", "FMU_NAMES", [_c_string(n) for n in names], "FMU_VR_END")
    body += "#endif\n#endif\n"
    path.write_text(body)


def build_library(tc: Toolchain, extra_cflags: Sequence[str], src: Path, lib: Path) -> None:
    """The FMU's shared library from its translation units, compiled in ``src`` (sources/); with
    several commands (darwin64) a universal binary of their slices."""
    flags = [f for f in cflags(extra_cflags) if not (tc.suffix == ".dll" and f == "-fPIC")]   # PE has no PIC flag
    libm = ["-s"] if tc.suffix == ".dll" else ["-lm"]     # -s: no PDB reference (a build path, a random id)
    if tc.suffix == ".dylib":       # no build path in the binary: a fixed install name, no debug map
        libm += [f"-Wl,-install_name,@rpath/{lib.name}", "-Wl,-S"]
    if len(tc.cmds) == 1:
        _run([*tc.cmd, *flags, "-shared", *UNITS, "-o", str(lib), *libm], src, f"building the {tc.platform} binary")
        return
    with tempfile.TemporaryDirectory(prefix="gr_slices_") as tmp:
        slices = []
        for k, cmd in enumerate(tc.cmds):
            part = Path(tmp) / str(k) / lib.name          # same name: the same install name in each slice
            part.parent.mkdir()
            _run([*cmd, *flags, "-shared", *UNITS, "-o", str(part), *libm], src,
                 f"building the {tc.platform} binary ({cmd[-1]})")
            slices.append(part.read_bytes())
    lib.write_bytes(universal_macho(slices))


def universal_macho(slices: Sequence[bytes]) -> bytes:
    """A universal (fat) Mach-O file of 64-bit Mach-O slices, ordered by CPU type, each aligned as
    Apple's lipo aligns it (what macOS's loader reads: the slice of its own CPU)."""
    heads = []
    for data in slices:
        if int.from_bytes(data[:4], "little") != 0xFEEDFACF:
            raise FmuBuildError("universal_macho: a slice is not a 64-bit Mach-O file")
        heads.append((int.from_bytes(data[4:8], "little"), int.from_bytes(data[8:12], "little") & 0x00FFFFFF, data))
    heads.sort(key=lambda h: h[0])
    table, body = [], b""
    offset = 8 + 20 * len(heads)
    for cpu, sub, data in heads:
        align = FAT_ALIGN.get(cpu, FAT_ALIGN_DEFAULT)
        start = -(-offset // (1 << align)) * (1 << align)
        body += b"\0" * (start - offset) + data
        table.append(struct.pack(">iiIII", cpu, sub, start, len(data), align))
        offset = start + len(data)
    return struct.pack(">II", FAT_MAGIC, len(heads)) + b"".join(table) + body
