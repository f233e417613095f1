"""Export a generated gearrattle model as a standalone FMI 2.0 FMU (Model Exchange + Co-Simulation).

``build_fmu`` takes only the C source of a generated model (one ``const gr_model GR_MODEL``, see
``solver/csrc/gr_model.h``) and the variable metadata, and writes an ``.fmu`` archive::

    modelDescription.xml
    binaries/linux64/<modelIdentifier>.so      model + fmi2_wrapper.c + gr_integrators.c
    sources/                                   everything needed to rebuild the binary
        <modelIdentifier>_model.c, fmi2_wrapper.c, gr_integrators.c   (listed in <SourceFiles>)
        fmu_layout.h, gr_model.h, gr_integrators.h, fmi2*.h

The FMU needs no Python at run time.

Value references (all ``Real`` except the modes), one block after the other in the order of the
model arrays::

    0          .. nx-1        states x            causality=local     variability=continuous initial=exact
    nx         .. 2nx-1       derivatives dx/dt   causality=local     variability=continuous initial=calculated
    2nx        .. +ny         outputs y           causality=output    variability=continuous initial=calculated
    2nx+ny     .. +nu         inputs u            causality=input     variability=continuous
    2nx+ny+nu  .. +np         parameters p        causality=parameter variability=fixed|tunable initial=exact
    then       .. +nm         modes (Integer)     causality=local     variability=discrete   initial=calculated

``FmuLayout`` computes them; the same numbers are compiled into the binary via ``fmu_layout.h``.

Metadata: :class:`FmuMetadata` or a dict ``{"states": [...], "outputs": [...], "inputs": [...],
"parameters": [...], "modes": [...], "model_name": ..., "description": ...}`` whose entries are
dicts with the field names of :class:`StateVar` / :class:`OutputVar` / :class:`InputVar` /
:class:`ParameterVar` / :class:`ModeVar`, or tuples in field order, e.g.
``("d", "rad", 0.0, "relative angle", "der(d)")`` for a state,
``("T_c", "N.m")`` for an output, ``("T_drive", "N.m", 0.0)`` for an input and
``("k", "N.m/rad", 2e4, "stiffness")`` for a parameter.  Lists must be in the order of the model
arrays x / y / u / p / mode and have the model's sizes (checked against the compiled model).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import asdict, dataclass, field, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

__all__ = [
    "StateVar",
    "OutputVar",
    "InputVar",
    "ParameterVar",
    "ModeVar",
    "FmuMetadata",
    "FmuLayout",
    "FmuBuildError",
    "build_fmu",
    "LOG_CATEGORIES",
]

WRAPPER_VERSION = "1"

#: Log categories the wrapper knows (fmi2SetDebugLogging); order as in fmi2_wrapper.c.
LOG_CATEGORIES = (
    ("logEvents", "Events and mode switches (debug)"),
    ("logStatusWarning", "Calls that returned fmi2Warning"),
    ("logStatusDiscard", "Calls that returned fmi2Discard"),
    ("logStatusError", "Calls that returned fmi2Error"),
    ("logStatusFatal", "Calls that returned fmi2Fatal"),
    ("logAll", "All messages, including per-step statistics"),
)

_CS_METHODS = {"dopri5": "GR_DOPRI5", "rodas4": "GR_RODAS4"}
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
#: longest modelIdentifier: it names files (<id>_model.c, <id>.so) and must stay far below NAME_MAX
MAX_IDENTIFIER = 64
#: characters XML 1.0 cannot carry (even as character references)
_XML_ILLEGAL = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
#: wall-time bound of one compiler or probe run [s] (a hung compiler must not hang the export)
COMPILE_TIMEOUT = 600.0


class FmuBuildError(RuntimeError):
    """Compiling or checking the FMU failed (the message carries the compiler output)."""


# ----------------------------------------------------------------------------------------------
# metadata


def _check_name(name: Any, what: str) -> str:
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what}: name must be a non-empty string, got {name!r}")
    if not name.isprintable():        # names must be exact in XML and C: refuse, never strip
        raise ValueError(f"{what}: name {name[:60]!r} contains a control or unprintable character")
    return name


def xml_text(s: str) -> str:
    """s without the characters XML 1.0 cannot carry (free text: descriptions, the model name)."""
    return _XML_ILLEGAL.sub("", s)


def _check_float(v: Any, what: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: {v!r} is not a number") from None
    if not math.isfinite(f):
        raise ValueError(f"{what}: {v!r} is not finite")
    return f


@dataclass(frozen=True)
class StateVar:
    """A continuous state x[i]."""

    name: str
    unit: str = ""
    start: float = 0.0
    description: str = ""
    derivative: str | None = None       #: name of the derivative variable, default "der(<name>)"
    derivative_unit: str | None = None  #: default: unit + "/s"
    nominal: float | None = None        #: default: model atol[i] / default tolerance

    @property
    def derivative_name(self) -> str:
        return self.derivative or f"der({self.name})"

    @property
    def derivative_unit_name(self) -> str:
        if self.derivative_unit is not None:
            return self.derivative_unit
        return _time_derivative_unit(self.unit)


@dataclass(frozen=True)
class OutputVar:
    """A model output y[i] (gr_model.outputs)."""

    name: str
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class InputVar:
    """An input u[i]."""

    name: str
    unit: str = ""
    start: float = 0.0
    description: str = ""


@dataclass(frozen=True)
class ParameterVar:
    """A parameter p[i]; ``tunable`` ones may change during the simulation (event mode / between steps)."""

    name: str
    unit: str = ""
    start: float = 0.0
    description: str = ""
    tunable: bool = False


@dataclass(frozen=True)
class ModeVar:
    """A discrete mode mode[i] (exposed as a calculated Integer)."""

    name: str
    description: str = ""


def _coerce(cls, entry: Any, what: str):
    if isinstance(entry, cls):
        return entry
    names = [f.name for f in fields(cls)]
    if isinstance(entry, str):
        kw = {"name": entry}
    elif isinstance(entry, Mapping):
        kw = dict(entry)
        if "derivative_name" in kw and cls is StateVar:   # accepted alias
            kw["derivative"] = kw.pop("derivative_name")
        unknown = set(kw) - set(names)
        if unknown:
            raise ValueError(f"{what}: unknown field(s) {sorted(unknown)}; allowed: {names}")
    elif isinstance(entry, Sequence):
        if len(entry) > len(names):
            raise ValueError(f"{what}: too many fields in {entry!r} (fields: {names})")
        kw = dict(zip(names, entry))
    else:
        raise ValueError(f"{what}: cannot interpret {entry!r}")
    if "name" not in kw:
        raise ValueError(f"{what}: missing name")
    obj = cls(**kw)
    _check_name(obj.name, what)
    for f in ("unit", "description"):
        if hasattr(obj, f) and not isinstance(getattr(obj, f), str):
            raise ValueError(f"{what} {obj.name!r}: {f} must be a string")
    if getattr(obj, "unit", ""):
        _check_name(obj.unit, f"{what} {obj.name!r} unit")
    if hasattr(obj, "start"):
        object.__setattr__(obj, "start", _check_float(obj.start, f"{what} {obj.name!r} start"))
    if cls is StateVar:
        if obj.derivative is not None:
            _check_name(obj.derivative, f"{what} {obj.name!r} derivative")
        if obj.nominal is not None:
            nom = _check_float(obj.nominal, f"{what} {obj.name!r} nominal")
            if nom <= 0:
                raise ValueError(f"{what} {obj.name!r}: nominal must be > 0")
            object.__setattr__(obj, "nominal", nom)
    if cls is ParameterVar:
        object.__setattr__(obj, "tunable", bool(obj.tunable))
    return obj


@dataclass
class FmuMetadata:
    """Names, units, start values and descriptions of the model arrays, in array order."""

    states: list[StateVar] = field(default_factory=list)
    outputs: list[OutputVar] = field(default_factory=list)
    inputs: list[InputVar] = field(default_factory=list)
    parameters: list[ParameterVar] = field(default_factory=list)
    modes: list[ModeVar] = field(default_factory=list)  #: optional; default names "mode[i]"
    model_name: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        self.states = [_coerce(StateVar, e, f"state {i}") for i, e in enumerate(self.states)]
        self.outputs = [_coerce(OutputVar, e, f"output {i}") for i, e in enumerate(self.outputs)]
        self.inputs = [_coerce(InputVar, e, f"input {i}") for i, e in enumerate(self.inputs)]
        self.parameters = [_coerce(ParameterVar, e, f"parameter {i}") for i, e in enumerate(self.parameters)]
        self.modes = [_coerce(ModeVar, e, f"mode {i}") for i, e in enumerate(self.modes)]
        names = self.variable_names(len(self.modes))
        seen: set[str] = set()
        for n in names:
            if n in seen:
                raise ValueError(f"variable name {n!r} is used twice")
            seen.add(n)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FmuMetadata":
        allowed = {f.name for f in fields(cls)}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"metadata: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**{k: (list(v) if k in ("states", "outputs", "inputs", "parameters", "modes") else v)
                      for k, v in d.items()})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def mode_vars(self, nm: int) -> list[ModeVar]:
        if self.modes and len(self.modes) != nm:
            raise ValueError(f"metadata has {len(self.modes)} modes, the model has {nm}")
        return self.modes or [ModeVar(f"mode[{i}]") for i in range(nm)]

    def variable_names(self, nm: int | None = None) -> list[str]:
        """All FMU variable names in value-reference order."""
        nm = len(self.modes) if nm is None else nm
        return ([s.name for s in self.states] + [s.derivative_name for s in self.states]
                + [o.name for o in self.outputs] + [i.name for i in self.inputs]
                + [p.name for p in self.parameters] + [m.name for m in self.mode_vars(nm)])


@dataclass(frozen=True)
class FmuLayout:
    """Value-reference blocks of an FMU with the given sizes (see the module docstring)."""

    nx: int
    ny: int
    nu: int
    np: int
    nm: int

    @property
    def vr_x(self) -> int: return 0
    @property
    def vr_dx(self) -> int: return self.nx
    @property
    def vr_y(self) -> int: return 2 * self.nx
    @property
    def vr_u(self) -> int: return 2 * self.nx + self.ny
    @property
    def vr_p(self) -> int: return 2 * self.nx + self.ny + self.nu
    @property
    def vr_mode(self) -> int: return 2 * self.nx + self.ny + self.nu + self.np
    @property
    def vr_end(self) -> int: return self.vr_mode + self.nm


# ----------------------------------------------------------------------------------------------
# units

# symbol -> (exponents over kg, m, s, A, K, mol, cd, rad; factor)
_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _e(**kw: int) -> tuple[int, ...]:
    return tuple(kw.get(b, 0) for b in _BASE)


_UNIT_SYMBOLS: dict[str, tuple[tuple[int, ...], float]] = {
    "kg": (_e(kg=1), 1.0), "g": (_e(kg=1), 1e-3), "m": (_e(m=1), 1.0), "mm": (_e(m=1), 1e-3),
    "s": (_e(s=1), 1.0), "ms": (_e(s=1), 1e-3), "min": (_e(s=1), 60.0), "h": (_e(s=1), 3600.0),
    "A": (_e(A=1), 1.0), "K": (_e(K=1), 1.0), "mol": (_e(mol=1), 1.0), "cd": (_e(cd=1), 1.0),
    "rad": (_e(rad=1), 1.0), "deg": (_e(rad=1), math.pi / 180.0), "rev": (_e(rad=1), 2 * math.pi),
    "rpm": (_e(rad=1, s=-1), 2 * math.pi / 60.0), "Hz": (_e(s=-1), 1.0),
    "N": (_e(kg=1, m=1, s=-2), 1.0), "J": (_e(kg=1, m=2, s=-2), 1.0), "W": (_e(kg=1, m=2, s=-3), 1.0),
    "kW": (_e(kg=1, m=2, s=-3), 1e3), "Pa": (_e(kg=1, m=-1, s=-2), 1.0), "bar": (_e(kg=1, m=-1, s=-2), 1e5),
    "V": (_e(kg=1, m=2, s=-3, A=-1), 1.0), "1": (_e(), 1.0),
}
_FACTOR_RE = re.compile(r"^([A-Za-z]+|1)(-?\d+)?$")


def _parse_unit(unit: str) -> tuple[tuple[int, ...], float] | None:
    """Exponents of the SI base units and the factor, or None if the unit is not understood."""
    parts = unit.split("/")
    if len(parts) > 2 or not unit:
        return None
    exps = [0] * len(_BASE)
    factor = 1.0
    for sign, part in zip((1, -1), parts):
        for tok in part.split("."):
            m = _FACTOR_RE.match(tok.strip())
            if not m or m.group(1) not in _UNIT_SYMBOLS:
                return None
            e, f = _UNIT_SYMBOLS[m.group(1)]
            p = int(m.group(2) or 1) * sign
            exps = [a + b * p for a, b in zip(exps, e)]
            factor *= f ** p
    return tuple(exps), factor


def _time_derivative_unit(unit: str) -> str:
    if not unit or unit == "1":
        return "1/s"
    m = re.match(r"^(.*)/s(\d*)$", unit)
    if m:
        n = int(m.group(2) or 1) + 1
        return f"{m.group(1)}/s{n}"
    return unit + "/s"


# ----------------------------------------------------------------------------------------------
# C helpers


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


def _csrc_dirs() -> tuple[Path, Path]:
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


def _platform() -> tuple[str, str]:
    sysname = platform.system()
    bits64 = sys.maxsize > 2**32
    if sysname == "Linux":
        return ("linux64" if bits64 else "linux32"), ".so"
    if sysname == "Darwin":
        return "darwin64", ".dylib"
    raise FmuBuildError(f"building the FMU binary on {sysname} is not supported (use the sources/ "
                        "folder of an FMU built on Linux, e.g. with `fmpy compile`)")


def _find_cc(cc: str | None) -> str:
    cands = [cc] if cc else [os.environ.get("CC"), "cc", "gcc", "clang"]
    for c in cands:
        if c and shutil.which(c):
            return c
    raise FmuBuildError("no C compiler found (set CC or pass cc=...)")


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    try:
        r = subprocess.run(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           timeout=COMPILE_TIMEOUT)
    except subprocess.TimeoutExpired:
        raise FmuBuildError(f"{what} did not finish within {COMPILE_TIMEOUT:g} s ({' '.join(cmd)})") from None
    if r.returncode != 0:
        raise FmuBuildError(f"{what} failed ({' '.join(cmd)}):\n{r.stdout}")


def _build_root(build_dir: str | os.PathLike) -> Path:
    """build_dir made ready for a build tree: created, or existing and empty (never cleared)."""
    root = Path(build_dir).absolute()
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise ValueError(f"build_dir {str(root)!r}: exists and is not an empty directory "
                         "(the build tree is kept there: give a new or empty directory)")
    root.mkdir(parents=True, exist_ok=True)
    return root


def _missing_parents(path: Path) -> list[Path]:
    """The ancestors of path that do not exist yet, deepest first (removed again on failure)."""
    return [d for d in path.absolute().parents if not d.exists()]


def _reserve_output(out_path: Path) -> Path:
    """Check the output path and create the (unique) .part file the archive is written to."""
    if out_path.is_dir():
        raise ValueError(f"{str(out_path)!r} is a directory, not a file name")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    part = out_path.with_name(f".{out_path.name[:100]}.{os.getpid()}.{uuid.uuid4().hex[:8]}.part")
    os.close(os.open(part, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))     # the umask applies, as for open()
    return part


@contextlib.contextmanager
def replacing(out_path: str | os.PathLike):
    """Yield a unique hidden .part path beside out_path, renamed to out_path at the end; on any
    failure the .part file and the parent folders created for it are removed."""
    out_path = Path(out_path)
    new_dirs = _missing_parents(out_path)
    part = None
    try:
        part = _reserve_output(out_path)
        yield part
        os.replace(part, out_path)
    except BaseException:
        if part is not None:
            part.unlink(missing_ok=True)
        for d in new_dirs:            # deepest first; only the ones created here
            try:
                d.rmdir()
            except OSError:
                break
        raise


# ----------------------------------------------------------------------------------------------
# build


def build_fmu(
    c_model_source: str,
    meta: FmuMetadata | Mapping[str, Any],
    out_path: str | os.PathLike,
    *,
    model_identifier: str,
    description: str | None = None,
    default_experiment: tuple[float, float, float, float] = (0.0, 1.0, 1e-3, 1e-6),
    cs_method: str = "rodas4",
    cc: str | None = None,
    extra_cflags: Sequence[str] = (),
    build_dir: str | os.PathLike | None = None,
    generation_tool: str = "gearrattle",
    max_steps_per_do_step: int = 10_000_000,
) -> Path:
    """Compile a generated gr_model into a standalone FMI 2.0 FMU (ME + CS) and return its path.

    Parameters
    ----------
    c_model_source : C source defining ``const gr_model GR_MODEL`` (may ``#include "gr_model.h"``).
    meta : variable metadata in model-array order (:class:`FmuMetadata` or dict, see module doc).
    out_path : the ``.fmu`` file to write (parent directories are created).  The archive is
        written to a hidden ``.<name>.<pid>.<random>.part`` file beside it and renamed at the end;
        on any failure the .part file and the parent directories this call created are removed.
    model_identifier : C identifier of at most ``MAX_IDENTIFIER`` (64) characters; names the
        shared library and the model source in sources/.
    description : modelDescription description (default: ``meta.description``).
    default_experiment : (startTime, stopTime, stepSize, tolerance).  The tolerance is also the
        reference tolerance the model's atol are meant for (see fmi2_wrapper.c).
    cs_method : "rodas4" (stiff, default) or "dopri5" -- the integrator used by fmi2DoStep.
    cc, extra_cflags : C compiler (default $CC / cc / gcc) and additional flags (used for compiling
        and linking, e.g. sanitizers).
    build_dir : keep the build tree there; it must be new or an empty directory (never cleared).
        Default: a temporary directory, removed.
    max_steps_per_do_step : integrator step budget of one fmi2DoStep; beyond it the step returns
        fmi2Discard (protects a master from a practically endless step).
    """
    meta = meta if isinstance(meta, FmuMetadata) else FmuMetadata.from_dict(meta)
    if not isinstance(c_model_source, str) or "GR_MODEL" not in c_model_source:
        raise ValueError("c_model_source must be C source text defining `const gr_model GR_MODEL`")
    if not isinstance(model_identifier, str) or not _IDENT_RE.match(model_identifier):
        raise ValueError(f"model_identifier {model_identifier!r} must be a C identifier")
    if len(model_identifier) > MAX_IDENTIFIER:
        raise ValueError(f"model_identifier {model_identifier[:20]!r}...: longer than {MAX_IDENTIFIER} characters")
    if not isinstance(max_steps_per_do_step, int) or max_steps_per_do_step < 1:
        raise ValueError("max_steps_per_do_step must be a positive integer")
    if cs_method not in _CS_METHODS:
        raise ValueError(f"cs_method must be one of {sorted(_CS_METHODS)}, got {cs_method!r}")
    try:
        t_start, t_stop, step, tol = (float(v) for v in default_experiment)
    except (TypeError, ValueError):
        raise ValueError("default_experiment must be (start, stop, step, tolerance)") from None
    if not all(math.isfinite(v) for v in (t_start, t_stop, step, tol)) or not (
        t_stop > t_start and step > 0 and 0 < tol < 1
    ):
        raise ValueError(f"invalid default_experiment {default_experiment!r}")

    out_path = Path(out_path)
    plat, ext = _platform()
    compiler = _find_cc(cc)
    fmu_csrc, solver_csrc = _csrc_dirs()
    integrators_c = solver_csrc / "gr_integrators.c"
    for f in (fmu_csrc / "fmi2_wrapper.c", solver_csrc / "gr_model.h", solver_csrc / "gr_integrators.h",
              integrators_c):
        if not f.is_file():
            raise FmuBuildError(f"missing C source {f}")

    root = None if build_dir is None else _build_root(build_dir)
    tree = tempfile.TemporaryDirectory(prefix="gr_fmu_") if root is None else contextlib.nullcontext(root)
    with replacing(out_path) as part, tree as tree_root:
        _build(c_model_source, meta, part, Path(tree_root), model_identifier=model_identifier,
               description=description, experiment=(t_start, t_stop, step, tol),
               cs_method=cs_method, compiler=compiler, extra_cflags=list(extra_cflags),
               plat=plat, ext=ext, fmu_csrc=fmu_csrc, solver_csrc=solver_csrc,
               generation_tool=generation_tool, max_steps=max_steps_per_do_step)
    return out_path


def _build(c_src: str, meta: FmuMetadata, archive: Path, root: Path, *, model_identifier: str,
           description: str | None, experiment: tuple[float, float, float, float], cs_method: str,
           compiler: str, extra_cflags: list[str], plat: str, ext: str, fmu_csrc: Path,
           solver_csrc: Path, generation_tool: str, max_steps: int) -> None:
    tree = root / "fmu"
    src = tree / "sources"
    obj = root / "obj"
    src.mkdir(parents=True)
    obj.mkdir()
    model_c = f"{model_identifier}_model.c"
    (src / model_c).write_text(c_src)
    for f in ("gr_model.h", "gr_integrators.h", "gr_integrators.c"):
        shutil.copy2(solver_csrc / f, src / f)
    shutil.copy2(fmu_csrc / "fmi2_wrapper.c", src / "fmi2_wrapper.c")
    for f in sorted(fmu_csrc.glob("fmi2*.h")):
        shutil.copy2(f, src / f.name)

    cflags = ["-O2", "-fPIC", "-fvisibility=hidden", "-I", str(src)] + extra_cflags

    # Compile the model and the integrators (in parallel), then probe the model's sizes.
    jobs = {
        "model": [compiler, *cflags, "-c", str(src / model_c), "-o", str(obj / "model.o")],
        "integrators": [compiler, *cflags, "-c", str(src / "gr_integrators.c"), "-o", str(obj / "gr_integrators.o")],
    }
    procs = {k: subprocess.Popen(v, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for k, v in jobs.items()}
    try:
        for k, p in procs.items():
            try:
                outp, _ = p.communicate(timeout=COMPILE_TIMEOUT)
            except subprocess.TimeoutExpired:
                raise FmuBuildError(f"compiling the {k} did not finish within {COMPILE_TIMEOUT:g} s") from None
            if p.returncode != 0:
                raise FmuBuildError(f"compiling the {k} failed ({' '.join(jobs[k])}):\n{outp}")
    finally:
        for p in procs.values():      # none outlives a failed build
            if p.poll() is None:
                p.kill()
                p.wait()
    (obj / "probe.c").write_text(_PROBE_C)
    _run([compiler, *cflags, str(obj / "probe.c"), str(obj / "model.o"), "-o", str(obj / "probe"), "-lm"],
         root, "linking the model probe")
    try:
        r = subprocess.run([str(obj / "probe")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           timeout=60)
    except subprocess.TimeoutExpired:
        raise FmuBuildError("the model probe did not finish within 60 s") from None
    if r.returncode != 0:
        raise FmuBuildError(f"the model probe failed:\n{r.stdout}{r.stderr}")
    info = json.loads(r.stdout)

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
        raise ValueError("metadata does not match the compiled model: " + "; ".join(problems))

    lay = FmuLayout(nx=nx, ny=ny, nu=nu, np=np_, nm=nm)
    modes = meta.mode_vars(nm)
    t_start, t_stop, step, tol = experiment
    atol = info.get("atol") or [None] * nx
    nominals = []
    for s, a in zip(meta.states, atol):
        if s.nominal is not None:
            nominals.append(s.nominal)
        elif a is not None and a > 0:
            nominals.append(float(f"{a / tol:.15g}"))
        else:
            nominals.append(1.0)

    content_hash = info.get("content_hash") or ""
    integrators_src = (src / "gr_integrators.c").read_bytes()
    wrapper_src = (src / "fmi2_wrapper.c").read_bytes()
    h = hashlib.sha256()
    for part in (b"gearrattle-fmu", WRAPPER_VERSION.encode(), model_identifier.encode(), content_hash.encode(),
                 c_src.encode(), json.dumps(meta.to_dict(), sort_keys=True).encode(), cs_method.encode(),
                 repr(experiment).encode(), repr(nominals).encode(), str(max_steps).encode(), wrapper_src,
                 integrators_src):
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    guid = "{" + str(uuid.UUID(bytes=h.digest()[:16], version=4)) + "}"

    # fmu_layout.h
    names = meta.variable_names(nm)
    layout_h = [
        "/* fmu_layout.h -- generated by gearrattle.fmu_export.fmu.build_fmu; do not edit. */",
        "#ifndef FMU_LAYOUT_H", "#define FMU_LAYOUT_H",
        f"#define FMU_MODEL_IDENTIFIER {_c_string(model_identifier)}",
        f"#define FMU_GUID {_c_string(guid)}",
        f"#define FMU_NX {nx}", f"#define FMU_NY {ny}", f"#define FMU_NU {nu}",
        f"#define FMU_NP {np_}", f"#define FMU_NG {ng}", f"#define FMU_NM {nm}",
        f"#define FMU_VR_X {lay.vr_x}", f"#define FMU_VR_DX {lay.vr_dx}", f"#define FMU_VR_Y {lay.vr_y}",
        f"#define FMU_VR_U {lay.vr_u}", f"#define FMU_VR_P {lay.vr_p}", f"#define FMU_VR_MODE {lay.vr_mode}",
        f"#define FMU_VR_END {lay.vr_end}",
        f"#define FMU_CS_METHOD {_CS_METHODS[cs_method]}",
        f"#define FMU_DEFAULT_TOL {_c_double(tol)}",
        f"#define FMU_MAX_STEPS {max_steps}L",
        "",
    ]
    body = "\n".join(layout_h)
    body += _c_array("double", "FMU_X_START", [_c_double(s.start) for s in meta.states], "FMU_NX")
    body += _c_array("double", "FMU_X_NOMINAL", [_c_double(v) for v in nominals], "FMU_NX")
    body += _c_array("double", "FMU_U_START", [_c_double(i.start) for i in meta.inputs], "FMU_NU")
    body += _c_array("double", "FMU_P_START", [_c_double(p.start) for p in meta.parameters], "FMU_NP")
    body += _c_array("unsigned char", "FMU_P_TUNABLE", ["1" if p.tunable else "0" for p in meta.parameters],
                     "FMU_NP")
    body += _c_array("char *const", "FMU_NAMES", [_c_string(n) for n in names], "FMU_VR_END")
    body += "#endif\n"
    (src / "fmu_layout.h").write_text(body)

    _run([compiler, *cflags, "-c", str(src / "fmi2_wrapper.c"), "-o", str(obj / "fmi2_wrapper.o")], root,
         "compiling fmi2_wrapper.c")
    bindir = tree / "binaries" / plat
    bindir.mkdir(parents=True)
    lib = bindir / (model_identifier + ext)
    _run([compiler, "-shared", *extra_cflags, "-o", str(lib), str(obj / "model.o"), str(obj / "fmi2_wrapper.o"),
          str(obj / "gr_integrators.o"), "-lm"], root, "linking the FMU binary")

    source_files = [model_c, "fmi2_wrapper.c", "gr_integrators.c"]
    xml = _model_description(meta, lay, modes, guid=guid, model_identifier=model_identifier,
                             description=meta.description if description is None else description,
                             experiment=experiment, nominals=nominals, ng=ng, source_files=source_files,
                             generation_tool=generation_tool)
    (tree / "modelDescription.xml").write_bytes(xml)

    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.write(tree / "modelDescription.xml", "modelDescription.xml")
        zf.write(lib, f"binaries/{plat}/{lib.name}")
        for f in sorted(src.iterdir()):
            zf.write(f, f"sources/{f.name}")


def _fmt(v: float) -> str:
    return repr(float(v))


def _model_description(meta: FmuMetadata, lay: FmuLayout, modes: list[ModeVar], *, guid: str,
                       model_identifier: str, description: str, experiment, nominals: list[float],
                       ng: int, source_files: list[str], generation_tool: str) -> bytes:
    t_start, t_stop, step, tol = experiment
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    when = datetime.fromtimestamp(int(epoch), timezone.utc) if epoch else datetime.now(timezone.utc)
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": meta.model_name or model_identifier,
        "guid": guid,
        **({"description": description} if description else {}),
        "generationTool": generation_tool,
        "generationDateAndTime": when.strftime("%Y-%m-%dT%H:%M:%SZ"),
        "variableNamingConvention": "flat",
        "numberOfEventIndicators": str(ng),
    })
    common = {
        "modelIdentifier": model_identifier,
        "needsExecutionTool": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "true",
        "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "false",
    }
    me = ET.SubElement(root, "ModelExchange", {**common, "completedIntegratorStepNotNeeded": "true"})
    cs = ET.SubElement(root, "CoSimulation", {
        **common,
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "true",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
    })
    for el in (me, cs):
        sf = ET.SubElement(el, "SourceFiles")
        for f in source_files:
            ET.SubElement(sf, "File", {"name": f})

    units = []
    for u in ([s.unit for s in meta.states] + [s.derivative_unit_name for s in meta.states]
              + [o.unit for o in meta.outputs] + [i.unit for i in meta.inputs] + [p.unit for p in meta.parameters]):
        if u and u not in units:
            units.append(u)
    if units:
        ud = ET.SubElement(root, "UnitDefinitions")
        for u in units:
            ue = ET.SubElement(ud, "Unit", {"name": u})
            parsed = _parse_unit(u)
            if parsed is not None:
                exps, factor = parsed
                attrs = {b: str(e) for b, e in zip(_BASE, exps) if e}
                if factor != 1.0:
                    attrs["factor"] = _fmt(factor)
                ET.SubElement(ue, "BaseUnit", attrs)

    lc = ET.SubElement(root, "LogCategories")
    for name, desc in LOG_CATEGORIES:
        ET.SubElement(lc, "Category", {"name": name, "description": desc})

    ET.SubElement(root, "DefaultExperiment", {
        "startTime": _fmt(t_start), "stopTime": _fmt(t_stop), "tolerance": _fmt(tol), "stepSize": _fmt(step),
    })

    mv = ET.SubElement(root, "ModelVariables")
    index = 0

    def var(name: str, vr: int, desc: str, causality: str, variability: str, initial: str | None,
            typ: str, typ_attrs: dict[str, str]) -> int:
        nonlocal index
        attrs = {"name": name, "valueReference": str(vr)}
        if desc:
            attrs["description"] = desc
        attrs["causality"] = causality
        attrs["variability"] = variability
        if initial:
            attrs["initial"] = initial
        sv = ET.SubElement(mv, "ScalarVariable", attrs)
        ET.SubElement(sv, typ, typ_attrs)
        index += 1
        return index

    def unit_attr(u: str) -> dict[str, str]:
        return {"unit": u} if u else {}

    state_idx = []
    for i, s in enumerate(meta.states):
        state_idx.append(var(s.name, lay.vr_x + i, s.description, "local", "continuous", "exact", "Real",
                             {"start": _fmt(s.start), **unit_attr(s.unit), "nominal": _fmt(nominals[i]),
                              "reinit": "true"}))
    der_idx = []
    for i, s in enumerate(meta.states):
        der_idx.append(var(s.derivative_name, lay.vr_dx + i, f"time derivative of {s.name}", "local",
                           "continuous", "calculated", "Real",
                           {**unit_attr(s.derivative_unit_name), "derivative": str(state_idx[i])}))
    out_idx = []
    for i, o in enumerate(meta.outputs):
        out_idx.append(var(o.name, lay.vr_y + i, o.description, "output", "continuous", "calculated", "Real",
                           unit_attr(o.unit)))
    for i, u in enumerate(meta.inputs):
        var(u.name, lay.vr_u + i, u.description, "input", "continuous", None, "Real",
            {"start": _fmt(u.start), **unit_attr(u.unit)})
    for i, p in enumerate(meta.parameters):
        var(p.name, lay.vr_p + i, p.description, "parameter", "tunable" if p.tunable else "fixed", "exact",
            "Real", {"start": _fmt(p.start), **unit_attr(p.unit)})
    for i, m in enumerate(modes):
        var(m.name, lay.vr_mode + i, m.description or "discrete mode of the model", "local", "discrete",
            "calculated", "Integer", {})

    ms = ET.SubElement(root, "ModelStructure")
    if out_idx:
        el = ET.SubElement(ms, "Outputs")
        for k in out_idx:
            ET.SubElement(el, "Unknown", {"index": str(k)})
    if der_idx:
        el = ET.SubElement(ms, "Derivatives")
        for k in der_idx:
            ET.SubElement(el, "Unknown", {"index": str(k)})
    init = sorted(der_idx + out_idx)
    if init:
        el = ET.SubElement(ms, "InitialUnknowns")
        for k in init:
            ET.SubElement(el, "Unknown", {"index": str(k)})

    for el in root.iter():            # user text (model name, descriptions, paths) XML can carry
        for k, v in el.attrib.items():
            el.set(k, xml_text(v))
    ET.indent(root, space="  ")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n").encode("utf-8")
