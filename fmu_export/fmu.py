"""Export a generated gearrattle model as a standalone FMI 2.0 FMU (Model Exchange + Co-Simulation).

``build_fmu`` takes only the C source of a generated model (one ``const gr_model GR_MODEL``, see
``solver/csrc/gr_model.h``) and the variable metadata, and writes an ``.fmu`` archive::

    modelDescription.xml
    binaries/linux64/<modelIdentifier>.so      built from the <SourceFiles> alone
    sources/                                   everything needed to rebuild the binary
        gr_fmu.c, gr_fmu_model.c (<SourceFiles>; they include the three below, export only fmi2*)
        <modelIdentifier>_model.c, fmi2_wrapper.c, gr_integrators.c
        fmu_layout.h, gr_model.h, gr_integrators.h, fmi2*.h

The FMU needs no Python at run time.  The jobs are in separate modules:

* fmu_export/metadata.py -- the variables (:class:`FmuMetadata`, value references :class:`FmuLayout`,
  units in the FMI spelling, their SI base units from components/units.py);
* fmu_export/build.py -- the sources tree, the model probe, ``fmu_layout.h`` (the one place user
  names become C literals), compiling the binary (solver/build.py's compiler);
* fmu_export/model_description.py -- modelDescription.xml (the one place text becomes XML);
* fmu_export/package.py -- the archive, written to a ``.part`` file and renamed;
* this module -- :func:`build_fmu`: the checks of a request and the order of the steps.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import tempfile
import uuid
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..runs.progress import Progress
from .build import (CS_METHODS, UNITS, build_library, check_sizes, copy_sources, model_source, probe_model,
                    source_files, toolchains, write_layout_header)
from .errors import ExportError, FmuBuildError
from .metadata import FmuLayout, FmuMetadata, InputVar, ModeVar, OutputVar, ParameterVar, StateVar
from .model_description import LOG_CATEGORIES, model_description, xml_text
from .package import build_root, replacing, write_archive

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
    "BUILD_STEPS",
    "xml_text",
    "replacing",
]

WRAPPER_VERSION = "1"
_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
#: longest modelIdentifier: it names files (<id>_model.c, <id>.so) and must stay far below NAME_MAX
MAX_IDENTIFIER = 64
#: progress steps of one build_fmu (sources, probe, binary, archive)
BUILD_STEPS = 4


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
    progress: bool = False,
    platforms: Sequence[str] | None = None,
) -> Path:
    """Compile a generated gr_model into a standalone FMI 2.0 FMU (ME + CS) and return its path.

    Parameters
    ----------
    c_model_source : C source defining ``const gr_model GR_MODEL`` (may ``#include "gr_model.h"``).
    meta : variable metadata in model-array order (:class:`FmuMetadata` or dict, see fmu_export/metadata.py).
    out_path : the ``.fmu`` file to write (parent directories are created).  The archive is
        written to a hidden ``.<name>.<pid>.<random>.part`` file beside it and renamed at the end;
        on any failure the .part file and the parent directories this call created are removed.
    model_identifier : C identifier of at most ``MAX_IDENTIFIER`` (64) characters; names the
        shared library and the model source in sources/.
    description : modelDescription description (default: ``meta.description``).
    default_experiment : (startTime, stopTime, stepSize, tolerance).  The tolerance is also the
        reference tolerance the model's atol are meant for (see fmi2_wrapper.c).
    cs_method : "rodas4" (stiff, default) or "dopri5" -- the integrator used by fmi2DoStep.
    cc, extra_cflags : C compiler command (default: solver/build.py's, ``$CC`` / cc / gcc / clang,
        checked by a test build) and additional flags (used for compiling and linking, e.g. sanitizers).
    build_dir : keep the build tree there; it must be new or an empty directory (never cleared).
        Default: a temporary directory, removed.
    max_steps_per_do_step : integrator step budget of one fmi2DoStep; beyond it the step returns
        fmi2Discard (protects a master from a practically endless step).
    progress : report the steps (sources, probe, binary, archive: :data:`BUILD_STEPS`) on stderr
        (:class:`~gearrattle.runs.progress.Progress`), once the request has passed its checks.
    platforms : FMI platform folders to build binaries for (linux64, win64, darwin64); default the
        host's.  The host's is built by ``cc``, the others by the clang of the ``ziglang`` package.
    """
    meta = meta if isinstance(meta, FmuMetadata) else FmuMetadata.from_dict(meta)
    _check_request(c_model_source, model_identifier, max_steps_per_do_step, cs_method)
    experiment = _experiment(default_experiment)
    out_path = Path(out_path)
    host, tcs = toolchains(platforms, cc)
    root = None if build_dir is None else build_root(build_dir)
    tree = tempfile.TemporaryDirectory(prefix="gr_fmu_") if root is None else contextlib.nullcontext(root)
    with replacing(out_path) as part, tree as tree_root, \
            Progress(BUILD_STEPS, f"export-fmu {out_path.name}", unit="step", enabled=progress) as bar:
        _build(c_model_source, meta, part, Path(tree_root), host, tcs, model_identifier=model_identifier,
               description=meta.description if description is None else description, experiment=experiment,
               cs_method=cs_method, extra_cflags=list(extra_cflags), generation_tool=generation_tool,
               max_steps=max_steps_per_do_step, step=bar.update)
    return out_path


def _check_request(c_model_source, model_identifier, max_steps_per_do_step, cs_method) -> None:
    if not isinstance(c_model_source, str) or "GR_MODEL" not in c_model_source:
        raise ExportError("c_model_source must be C source text defining `const gr_model GR_MODEL`")
    if not isinstance(model_identifier, str) or not _IDENT_RE.match(model_identifier):
        raise ExportError(f"model_identifier {model_identifier!r} must be a C identifier")
    if len(model_identifier) > MAX_IDENTIFIER:
        raise ExportError(f"model_identifier {model_identifier[:20]!r}...: longer than {MAX_IDENTIFIER} characters")
    if not isinstance(max_steps_per_do_step, int) or max_steps_per_do_step < 1:
        raise ExportError("max_steps_per_do_step must be a positive integer")
    if cs_method not in CS_METHODS:
        raise ExportError(f"cs_method must be one of {sorted(CS_METHODS)}, got {cs_method!r}")


def _experiment(default_experiment) -> tuple[float, float, float, float]:
    try:
        t_start, t_stop, step, tol = (float(v) for v in default_experiment)
    except (TypeError, ValueError):
        raise ExportError("default_experiment must be (start, stop, step, tolerance)") from None
    if not all(math.isfinite(v) for v in (t_start, t_stop, step, tol)) or not (
        t_stop > t_start and step > 0 and 0 < tol < 1
    ):
        raise ExportError(f"invalid default_experiment {default_experiment!r}")
    return t_start, t_stop, step, tol


#: how a generated model with a run-time friction group starts its init_modes with GR_MODES_* bits
#: (system/codegen.py INIT_MODES_STATUS_DEF; not imported: it would import sympy); the wrapper then reports them
_INIT_MODES_STATUS = "\nint gr_model_init_modes("


def _build(c_src: str, meta: FmuMetadata, archive: Path, root: Path, host, tcs, *, model_identifier: str,
           description: str, experiment: tuple[float, float, float, float], cs_method: str,
           extra_cflags: list[str], generation_tool: str, max_steps: int, step) -> None:
    tree, obj = root / "fmu", root / "obj"
    src = tree / "sources"
    copy_sources(c_src, model_identifier, src)
    obj.mkdir()
    step()
    info = probe_model(host, extra_cflags, src / model_source(model_identifier), obj)
    lay = check_sizes(info, meta)
    step()
    tol = experiment[3]
    nominals = _nominals(meta, info.get("atol"), tol)
    guid = _guid(model_identifier, info.get("content_hash") or "", c_src, meta, cs_method, experiment, nominals,
                 max_steps, *((src / f).read_bytes() for f in ("fmi2_wrapper.c", "gr_integrators.c", *UNITS)))
    write_layout_header(src / "fmu_layout.h", meta, lay, model_identifier=model_identifier, guid=guid,
                        ng=info["ng"], cs_method=cs_method, tolerance=tol, max_steps=max_steps, nominals=nominals,
                        init_status=_INIT_MODES_STATUS in c_src)
    libs = {}
    for tc in tcs:
        libs[tc.platform] = lib = tree / "binaries" / tc.platform / (model_identifier + tc.suffix)
        lib.parent.mkdir(parents=True)
        build_library(tc, extra_cflags, src, lib)
    step()
    xml = model_description(meta, lay, meta.mode_vars(lay.nm), guid=guid, model_identifier=model_identifier,
                            description=description, experiment=experiment, nominals=nominals, ng=info["ng"],
                            source_files=source_files(model_identifier), generation_tool=generation_tool)
    (tree / "modelDescription.xml").write_bytes(xml)
    write_archive(archive, tree, libs)
    step()


def _nominals(meta: FmuMetadata, atol, tol: float) -> list[float]:
    """Each state's nominal: given, else the model's atol / tolerance, else 1."""
    atol = atol or [None] * len(meta.states)
    out = []
    for s, a in zip(meta.states, atol):
        if s.nominal is not None:
            out.append(s.nominal)
        elif a is not None and a > 0:
            out.append(float(f"{a / tol:.15g}"))
        else:
            out.append(1.0)
    return out


def _guid(model_identifier: str, content_hash: str, c_src: str, meta: FmuMetadata, cs_method: str,
          experiment, nominals: list[float], max_steps: int, *shipped_c: bytes) -> str:
    """The FMU's GUID: a hash of everything the binary and the description are made of (no path)."""
    h = hashlib.sha256()
    for part in (b"gearrattle-fmu", WRAPPER_VERSION.encode(), model_identifier.encode(), content_hash.encode(),
                 c_src.encode(), json.dumps(meta.to_dict(), sort_keys=True).encode(), cs_method.encode(),
                 repr(experiment).encode(), repr(nominals).encode(), str(max_steps).encode(), *shipped_c):
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=4)) + "}"
