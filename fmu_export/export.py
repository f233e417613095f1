"""FMU export of any gearrattle driveline or cut subsystem (FMI 2.0, Model Exchange + Co-Simulation).

    from gearrattle.fmu_export.export import export_fmu
    export_fmu("models/paper_idle.toml", "PaperIdle.fmu", preset="full")
    export_fmu("models/paper_idle.toml", "Gearbox.fmu", cut="clutch", side="gearbox")

    gearrattle export-fmu models/paper_idle.toml --out Gearbox.fmu --cut clutch --side gearbox
    fmpy simulate Gearbox.fmu

The FMU is built by :func:`gearrattle.fmu_export.fmu.build_fmu` from the system's generated C
source (the same single definition of the physics as the in-process solvers) and carries:

* every state with its derivative (``der(<state>)``), start values from the system (for a cut
  part: the values that reproduce the monolithic start, see fmu_export/cut.py), nominal values
  ``atol / tolerance`` so that an importer's ``abstol = reltol * nominal`` resolves the backlash;
* every named output of the system under its name: torques, relative displacements and
  accelerations, speeds, absolute angles ``<inertia>.phi`` (free-root *states* are deviations
  from ``w0*t``).  An output that merely repeats a state or input of the same name (the
  relative coordinate of a state-tree edge, a TorqueInput's torque) is called ``<name>_out``;
* the inputs (``<TorqueInput>.tau``, ``<MotionInput>.phi``/``.w``) with their start values;
* every runtime parameter with unit, start value (preset and ``--set`` applied; a balanced mean
  torque exported as its resolved value) and description.  Tunable (may change between
  communication steps / in event mode) unless it defines the kinematics, the geometry of the gap
  or the inertia: ``w0`` (reference frame of the states), ``*.J`` (a jump would not conserve
  momentum), ``*.r_P``/``*.r_S`` (ratios in the relative coordinates), ``*.b`` (a jump of the
  backlash can put the teeth inside each other), ``clutch.phi`` (stage angle), ``*.phase`` and
  ``*.w_c`` (phases of the excitation and of the mesh cycle);
* the stick/slip modes as calculated Integers ``<element>.mode`` (-1/0/+1);
* a default experiment ``(0, experiment.t_end, 1/experiment.sample_rate, 1e-6)``: the
  tolerance is the one the model's suggested atol are meant for (the in-process default rtol).

Co-Simulation integrator (``cs_method``): the same choice as the in-process ``method="auto"``
(solver/base.py ``default_method``): ``rodas4`` when the system contains the smooth clutch law
(``system.info["smooth_friction"]``: during stick phases xi(theta') with sigma = 1e6 acts as a
~1e5 N*m*s damper on a 1e-5 kg*m^2 pinion, which explicit methods can only follow with steps of
~1e-10 s and with friction chatter -- docs/model_notes.md, Numerics), else ``dopri5``: the stiffest remaining
element is the tooth contact, whose impacts must be resolved anyway, and explicit DOPRI5 with
event location is the fastest accurate method there (about 3x faster than RODAS4 on this model).
"""
from __future__ import annotations

import copy
import hashlib
import re
import sys
from pathlib import Path

import numpy as np

from .build import host_toolchain, toolchains
from .errors import ExportError
from .fmu import MAX_IDENTIFIER, build_fmu
from .metadata import FmuMetadata, InputVar, ModeVar, OutputVar, ParameterVar, StateVar, fmi_unit
from .package import check_out_path

__all__ = ["export_fmu", "export_cut_fmus", "system_metadata", "fmi_unit", "fmu_output_name", "choose_cs_method",
           "load_for_export", "ExportError"]

#: parameter-name suffixes exported as fixed (see the module docstring)
FIXED_SUFFIXES = ("J", "r_P", "r_S", "b", "phase", "w_c")
DEFAULT_TOLERANCE = 1e-6
#: as the in-process library (solver/build.py DEFAULT_CFLAGS): no fused multiply-adds
EXTRA_CFLAGS = ("-ffp-contract=off",)
#: suffix of an output whose name is already a state's (see fmu_output_name)
OUTPUT_SUFFIX = "_out"


# ----------------------------------------------------------------------------------------------
# metadata

def choose_cs_method(system) -> str:
    """The Co-Simulation integrator for a system (module docstring)."""
    return "rodas4" if system.info.get("smooth_friction") else "dopri5"


def _state_doc(name: str) -> str:
    comp, _, q = name.rpartition(".")
    return {
        "dphi": f"angle of body {comp} minus the reference rotation w0*t (absolute angle: output {comp.split('+')[0]}.phi)",
        "dw": f"speed of body {comp} minus the reference speed w0 (absolute speed: output {comp.split('+')[0]}.w)",
        "phi_rel": f"relative angle across {comp}: flange_b.phi - n*flange_a.phi",
        "w_rel": f"relative speed across {comp}: flange_b.w - n*flange_a.w",
    }.get(q, f"state {name}")


_OUTPUT_DOCS = {
    "tau": "transmitted torque (positive when flange_a drives flange_b; for one-flange elements the torque on the body)",
    "phi_rel": "relative angle flange_b.phi - n*flange_a.phi",
    "w_rel": "relative speed flange_b.w - n*flange_a.w",
    "a_rel": "relative acceleration flange_b.a - n*flange_a.a (the gear index numerator for a mesh)",
    "loss_power": "dissipated power",
    "power": "power delivered into the driveline",
    "friction_torque": "stick/slip friction torque",
    "theta": "clutch wind-up angle flange_a.phi - flange_b.phi",
    "stage": "clutch stage (1 or 2)",
    "s": "line-of-action displacement (-b: drive flanks in contact, +b: coast flanks)",
    "s_dot": "line-of-action relative speed",
    "F": "tooth force on the wheel along the line of action",
    "K": "mesh stiffness (Cai, pairs in contact)",
    "penetration": "contact penetration (0 in the gap)",
    "torque": "source torque",
    "phi": "absolute angle",
    "w": "absolute speed",
    "a": "absolute acceleration",
    "kinetic_energy": "kinetic energy of all bodies",
    "potential_energy": "elastic energy stored",
}


def _output_doc(name: str) -> str:
    comp, _, q = name.rpartition(".")
    d = _OUTPUT_DOCS.get(q)
    return f"{comp}: {d}" if d else ""


def _input_doc(name: str) -> str:
    comp, _, q = name.rpartition(".")
    return {"tau": f"torque applied by {comp} to the body it is connected to (cut interface)",
            "phi": f"absolute angle imposed by {comp} on the flange it drives (cut interface)",
            "w": f"absolute speed imposed by {comp} (cut interface; keep consistent with d/dt of {comp}.phi)"
            }.get(q, "input")


def _tunable(name: str) -> bool:
    if name == "w0":
        return False
    comp, _, q = name.rpartition(".")
    if q in FIXED_SUFFIXES:
        return False
    if q == "phi" and comp:            # clutch stage angle
        return False
    return True


def fmu_output_name(system, name: str) -> str:
    """FMU name of a system output: the same, except an output that repeats a state or an input of
    the same name (the relative coordinates of the state tree's edges, a TorqueInput's torque),
    which gets the suffix ``_out`` (FMI variable names are unique)."""
    return f"{name}{OUTPUT_SUFFIX}" if (name in system.state_names or name in system.input_names) else name


def system_metadata(system, p=None, x0=None, u0=None, *, description: str | None = None) -> FmuMetadata:
    """FMU variable metadata of a System (array order), start values from p / x0 / u0."""
    p = system.p0 if p is None else np.asarray(p, dtype=float)
    x0 = system.x0 if x0 is None else np.asarray(x0, dtype=float)
    u0 = system.u0 if u0 is None else np.asarray(u0, dtype=float)
    states = [StateVar(n, fmi_unit(u), float(x) + 0.0, _state_doc(n), f"der({n})")
              for n, u, x in zip(system.state_names, system.state_units, x0)]
    outputs = [OutputVar(fmu_output_name(system, n), fmi_unit(u), _output_doc(n))
               for n, u in zip(system.output_names, system.output_units)]
    inputs = [InputVar(n, fmi_unit(u), float(v) + 0.0, _input_doc(n))
              for n, u, v in zip(system.input_names, system.input_units, u0)]
    params = [ParameterVar(n, fmi_unit(u), float(v) + 0.0, d or "", _tunable(n))
              for n, u, v, d in zip(system.param_names, system.param_units, p, system.param_docs)]
    modes = [ModeVar(f"{n}.mode", f"stick/slip mode of {n}: -1 slipping backwards, 0 stuck, +1 slipping forwards")
             for n in system.mode_names]
    return FmuMetadata(states=states, outputs=outputs, inputs=inputs, parameters=params, modes=modes,
                       model_name=system.name,
                       description=description or f"gearrattle model {system.name}")


def default_experiment(system) -> tuple[float, float, float, float]:
    exp = system.info.get("experiment", {})
    t_end = float(exp.get("t_end", 1.0))
    fs = float(exp.get("sample_rate", 1e4))
    return (0.0, t_end, 1.0 / fs, DEFAULT_TOLERANCE)


def _identifier(name: str) -> str:
    """The modelIdentifier of a name: identifier-safe and at most MAX_IDENTIFIER characters (it
    names files and goes into C); a shortened one ends in a hash of the whole name."""
    ident = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not ident or not (ident[0].isalpha() or ident[0] == "_"):
        ident = "m_" + ident
    if len(ident) > MAX_IDENTIFIER:
        digest = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
        ident = f"{ident[:MAX_IDENTIFIER - 9]}_{digest}"
    return ident


# ----------------------------------------------------------------------------------------------
# loading

def load_for_export(source, *, preset=None, parameters=None, formulation=None):
    """The AssembledModel (model, symbolic system, p, presets) of a model file/name or a Model (not
    modified)."""
    from ..assembly import Model
    from ..runs.assembled import AssembledModel
    if isinstance(source, Model):
        source = copy.deepcopy(source)        # formulation=... changes the model it is given
    return AssembledModel(source, preset=preset, parameters=parameters, formulation=formulation, numeric=False)


def _precheck(source, cut, keep, side=None) -> None:
    """Cheap checks of a cut request before anything is assembled (one-line errors)."""
    from ..assembly import Model
    from ..assembly.model_file import load_model
    from ..runs.assembled import find_model_file
    from .cut import resolve_cut
    if side is not None and side not in ("engine", "gearbox"):
        raise ExportError(f"side {side!r}: must be engine or gearbox")
    if cut is None:
        return
    model = source if isinstance(source, Model) else load_model(find_model_file(source))[0]
    resolve_cut(model, cut, keep)


def _describe(system, cut=None, side=None) -> str:
    """The FMU's description: from the model alone (never its path, which would make the same
    model exported from another folder a different FMU)."""
    if cut is None:
        return f"gearrattle model {system.name}"
    return (f"gearrattle model {cut.model.name}, part {side!r} of the cut at {cut.element}; pairing: "
            + "; ".join(str(c) for c in cut.pairing))


def export_fmu(source, out, *, preset: str | None = None, parameters: dict | None = None, cut=None,
               side: str = "gearbox", keep: str = "auto", stick: str = "smooth", model_identifier: str | None = None,
               cs_method: str | None = None, formulation: str | None = None, build_dir=None,
               return_cut: bool = False, progress: bool = False, platforms=None):
    """Write an FMI 2.0 FMU (ME + CS) of a model, or of one part of a cut model; return its path.

    source : a model file path or shipped model name, a :class:`~gearrattle.assembly.Model`
        (not modified), or an assembled :class:`~gearrattle.system.System` (then ``parameters``
        override its p0; ``preset``/``cut``/``formulation`` need a model).
    cut : a component ("clutch") or connection to cut at (fmu_export/cut.py); ``side`` selects
        the part ("engine" or "gearbox"), ``keep`` which side keeps the cut element ("auto": the
        side on which a stick/slip element keeps exact stick phases, fmu_export/cut.py choose_keep).
    cs_method : Co-Simulation integrator, default :func:`choose_cs_method`.
    return_cut : also return the :class:`~gearrattle.fmu_export.cut.Cut` (path, cut).
    progress : report the build's steps (compiling, probing, linking, packing) on stderr
        (:class:`~gearrattle.runs.progress.Progress`; the assembly says itself that it runs).
    platforms : FMI platforms of the binaries (linux64, win64, darwin64; default the host's; the
        others need the ``ziglang`` package, see fmu_export/build.py).
    """
    out = Path(out)
    check_out_path(out)               # a wrong output path and a missing compiler are said before the assembly
    toolchains(platforms)
    system, p, x0, u0, desc, cut_obj = _export_target(source, preset, parameters, cut, side, keep, formulation, stick)
    meta = system_metadata(system, p, x0, u0, description=desc)
    method = cs_method or choose_cs_method(system)
    if method not in ("dopri5", "rodas4"):
        raise ExportError(f"cs_method {method!r}: must be dopri5 or rodas4")
    if method == "dopri5" and system.info.get("smooth_friction"):
        print(f"warning: {system.name} has the smooth clutch law; dopri5 will be very slow in stick phases",
              file=sys.stderr)
    ident = model_identifier or _identifier(system.name)
    path = build_fmu(system.c_source, meta, out, model_identifier=ident, description=desc,
                     default_experiment=default_experiment(system), cs_method=method,
                     extra_cflags=EXTRA_CFLAGS, build_dir=build_dir, progress=progress, platforms=platforms)
    return (path, cut_obj) if return_cut else path


def _export_target(source, preset, parameters, cut, side, keep, formulation, stick="smooth"):
    """(system, p, x0, u0, description, cut or None) of what export_fmu writes."""
    from ..system.system import System
    from .cut import cut_model
    if isinstance(source, System):
        if preset is not None or cut is not None or formulation is not None:
            raise ExportError("preset, cut and formulation need a model (file or Model), not an assembled System")
        return source, source.parameter_vector(parameters or {}), source.x0, source.u0, _describe(source), None
    _precheck(source, cut, keep, side if cut is not None else None)
    sim = load_for_export(source, preset=preset, parameters=parameters, formulation=formulation)
    if cut is None:
        return sim.system, sim.p, sim.system.x0, sim.system.u0, _describe(sim.system), None
    cut_obj = cut_model(sim.model, cut, keep=keep, system=sim.system, p=sim.p, stick=stick)
    if side not in cut_obj.parts:
        raise ExportError(f"--side {side!r}: the cut at {cut_obj.element} has parts {', '.join(cut_obj.parts)}")
    system = cut_obj.system(side)
    return system, system.p0, system.x0, system.u0, _describe(system, cut_obj, side), cut_obj


def export_cut_fmus(source, out_dir, *, cut="clutch", preset=None, parameters=None, keep="auto", stick="smooth",
                    formulation=None,
                    prefix=None, build_dir=None, progress: bool = False):
    """Export both parts of a cut model into ``out_dir``: returns ({part: path}, cut, simulation).

    The FMUs are ``<prefix>_<part>.fmu`` (prefix default: the model name); ``cut.pairing`` says
    which output feeds which input, ``cut.start_values(x0)`` maps a monolithic start to the parts,
    ``simulation`` is the monolithic :class:`~gearrattle.runs.assembled.AssembledModel` (its
    perturbed starts, for comparisons).  ``progress``: report the steps on stderr.
    """
    from .cut import cut_model
    _precheck(source, cut, keep)
    host_toolchain()
    out_dir = Path(out_dir)
    paths = {}
    sim = load_for_export(source, preset=preset, parameters=parameters, formulation=formulation)
    cut_obj = cut_model(sim.model, cut, keep=keep, system=sim.system, p=sim.p, stick=stick)
    for part in cut_obj.parts:
        system = cut_obj.system(part)
        meta = system_metadata(system, description=_describe(system, cut_obj, part))
        ident = _identifier(f"{prefix or sim.system.name}_{part}")
        paths[part] = build_fmu(system.c_source, meta, out_dir / f"{ident}.fmu", model_identifier=ident,
                                description=meta.description, default_experiment=default_experiment(system),
                                cs_method=choose_cs_method(system), extra_cflags=EXTRA_CFLAGS,
                                build_dir=None if build_dir is None else Path(build_dir) / part, progress=progress)
    return paths, cut_obj, sim
