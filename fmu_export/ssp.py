"""SSP 1.0 packages (System Structure and Parameterization) of co-simulated gearrattle FMUs.

    from gearrattle.fmu_export.ssp import write_ssp
    write_ssp("Driveline.ssp", {"engine": "Engine.fmu", "gearbox": "Gearbox.fmu"}, cut.pairing,
              stop_time=3.0, step_size=1e-4,
              record={"gearbox": ["mesh1.a_rel", "mesh2.a_rel"], "engine": ["flywheel.a"]})

    from fmpy.ssp.simulation import simulate_ssp
    res = simulate_ssp("Driveline.ssp", stop_time=3.0, step_size=1e-4)   # res["gearbox.mesh1.a_rel"]

The package holds ``SystemStructure.ssd`` (one system with one FMU component per part, one
Connector per interface variable -- typed Real with its unit -- and one Connection per row of
the pairing; a LinearTransformation for a row with factor != 1; the units with their SI base
units; the default experiment; optional inline start values as ParameterBindings) and the FMUs
under ``resources/``.  The SSD validates against the SSP 1.0 schema that fmpy ships.

What fmpy's SSP support (fmpy 0.3.x, ``fmpy/ssp/simulation.py`` and ``ssd.py``) ignores:

* the SSD's DefaultExperiment: ``simulate_ssp`` uses its own ``stop_time`` (default 1 s) and
  ``step_size`` (default stop_time/100) -- always pass both;
* ParameterBindings in the SSD (inline ParameterValues and .ssv files are parsed, never applied):
  only a ParameterSet passed as ``simulate_ssp(parameter_set=...)`` is applied, with names
  ``<component>.<variable>``.  The FMUs' own start values apply (for gearrattle cut parts they
  reproduce the monolithic start);
* LinearTransformations on connections (parsed, not applied: the value is copied as is), units
  and unit conversion, signal dictionaries, the connectors' types;
* input derivatives and interpolation: inputs are held constant over a step (a staircase; the
  FMUs' canInterpolateInputs is not used), the master is Jacobi with the outputs read right after
  each doStep (no re-evaluation of feedthrough outputs at the communication point);
* consistent initial values: every connector starts at 0.0, so the first step runs with all
  inputs at zero instead of the FMUs' start values or outputs;
* the tolerance (setupExperiment is called without one: the FMUs' default experiment
  tolerance applies), the component ``implementation`` attribute (only Co-Simulation FMUs run);
* recording: only connector values are recorded, and each row is stamped with the start time of
  the step although it holds the values at its end (shifted by one step).

For the paper's driveline the missing input derivatives matter: with a staircase, the explicit
coupling of the clutch's second-stage stiffness is unstable at a 1e-4 s step (see the benchmark
table in benchmarks/bench_fmu.py), and the linearized clutch interface (which needs the engine's
torque rate as an input derivative) cannot be used, so the package connects only the plain
torque/motion interface; use :func:`gearrattle.fmu_export.cosim.cosim` (ramps and the
linearized interface) or a step of 2e-5 s or less with fmpy's SSP runner.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

from .errors import ExportError

__all__ = ["write_ssp", "SSD_NS", "SSC_NS"]

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
GR_NS = "http://gearrattle.org/ssp/master"
#: an SSP component name (it is also the file name resources/<name>.fmu in the archive)
_COMPONENT_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def _variables(path):
    from fmpy import read_model_description
    md = read_model_description(str(path), validate=False)
    return {v.name: v for v in md.modelVariables}, md


def write_ssp(path, fmus: dict, connections, *, name: str = "driveline", stop_time: float | None = None,
              step_size: float | None = None, record: dict | None = None, start_values: dict | None = None,
              allow_transformations: bool = False) -> Path:
    """Write an SSP 1.0 archive of FMUs ``{component name: fmu path}`` and connections.

    connections : the pairing (list of :class:`~gearrattle.fmu_export.cut.Interface`, dicts or
        (source, output, target, input) tuples).  A row with factor != 1 becomes a
        LinearTransformation, which fmpy ignores: refused unless ``allow_transformations``.
        The rows of the linearized interface are left out (:func:`~gearrattle.fmu_export.cut.
        plain_pairing`): SSP has no input derivatives, and the linearization needs the torque's
        rate as one.
    record : extra output connectors per component (fmpy records connector values only).
    start_values : {component: {variable: value}} written as inline ParameterBindings (ignored by
        fmpy; other SSP tools apply them).
    stop_time, step_size : DefaultExperiment (stop) and an annotation of the intended step
        (ignored by fmpy: pass them to simulate_ssp).
    """
    from .metadata import check_name, fmi_unit
    from .model_description import base_unit_attrs, xml_document
    from .package import replacing
    from .pairing import load_pairing, plain_pairing
    conns = plain_pairing(load_pairing(connections))
    path = Path(path)
    if not fmus:
        raise ExportError("write_ssp: no FMUs given")
    info = {}
    for comp, f in fmus.items():
        if not _COMPONENT_RE.match(check_name(comp, "write_ssp: component")):   # it names a file in the archive
            raise ExportError(f"write_ssp: component name {comp!r}: use letters, digits, '_', '-' and '.'")
        if not Path(f).is_file():
            raise ExportError(f"write_ssp: {f}: no such FMU (component {comp!r})")
        info[comp] = _variables(f)
    # connectors per component: (name, kind, unit)
    connectors = {c: {} for c in fmus}

    def add(comp, var, kind):
        if comp not in fmus:
            raise ExportError(f"write_ssp: connection refers to unknown component {comp!r} (components: {', '.join(fmus)})")
        v = info[comp][0].get(var)
        if v is None:
            raise ExportError(f"write_ssp: FMU {fmus[comp]} (component {comp!r}) has no variable {var!r}")
        if v.causality != kind:
            raise ExportError(f"write_ssp: {comp}.{var} is {v.causality}, not an {kind}")
        connectors[comp][var] = (kind, fmi_unit(v.unit or "") if v.unit else "")

    for c in conns:
        if c.factor != 1.0 and not allow_transformations:
            raise ExportError(f"write_ssp: {c}: factor {c.factor:g} would be a LinearTransformation, which fmpy's SSP "
                             f"runner ignores (pass allow_transformations=True to write it anyway)")
        add(c.source, c.output, "output")
        add(c.target, c.input, "input")
    for comp, names in (record or {}).items():
        for n in names:
            if n not in connectors.get(comp, {}):
                add(comp, n, "output")

    ET.register_namespace("ssd", SSD_NS)
    ET.register_namespace("ssc", SSC_NS)
    ET.register_namespace("ssv", SSV_NS)
    ET.register_namespace("gr", GR_NS)
    q = lambda ns, tag: f"{{{ns}}}{tag}"      # noqa: E731
    root = ET.Element(q(SSD_NS, "SystemStructureDescription"), {"version": "1.0", "name": name,
                                                                   "generationTool": "gearrattle"})
    system = ET.SubElement(root, q(SSD_NS, "System"), {"name": name})
    elements = ET.SubElement(system, q(SSD_NS, "Elements"))
    units = []
    for comp, f in fmus.items():
        el = ET.SubElement(elements, q(SSD_NS, "Component"), {
            "name": comp, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{comp}.fmu"})
        cs = ET.SubElement(el, q(SSD_NS, "Connectors"))
        for var, (kind, unit) in connectors[comp].items():
            ce = ET.SubElement(cs, q(SSD_NS, "Connector"), {"name": var, "kind": kind})
            ET.SubElement(ce, q(SSC_NS, "Real"), {"unit": unit} if unit else {})
            if unit and unit not in units:
                units.append(unit)
        sv = (start_values or {}).get(comp)
        if sv:
            pb = ET.SubElement(el, q(SSD_NS, "ParameterBindings"))
            b = ET.SubElement(pb, q(SSD_NS, "ParameterBinding"))
            pv = ET.SubElement(b, q(SSD_NS, "ParameterValues"))
            ps = ET.SubElement(pv, q(SSV_NS, "ParameterSet"), {"version": "1.0", "name": f"{comp}_start"})
            pars = ET.SubElement(ps, q(SSV_NS, "Parameters"))
            for var, val in sv.items():
                if var not in info[comp][0]:
                    raise ExportError(f"write_ssp: start value for unknown variable {comp}.{var}")
                p = ET.SubElement(pars, q(SSV_NS, "Parameter"), {"name": var})
                ET.SubElement(p, q(SSV_NS, "Real"), {"value": repr(float(val))})
    ce = ET.SubElement(system, q(SSD_NS, "Connections"))
    for c in conns:
        e = ET.SubElement(ce, q(SSD_NS, "Connection"), {"startElement": c.source, "startConnector": c.output,
                                                         "endElement": c.target, "endConnector": c.input})
        if c.factor != 1.0:
            ET.SubElement(e, q(SSC_NS, "LinearTransformation"), {"factor": repr(float(c.factor)), "offset": "0.0"})
    if units:
        ue = ET.SubElement(root, q(SSD_NS, "Units"))
        for u in units:
            un = ET.SubElement(ue, q(SSC_NS, "Unit"), {"name": u})
            # SSC requires a BaseUnit: one the unit table does not know is written empty
            ET.SubElement(un, q(SSC_NS, "BaseUnit"), base_unit_attrs(u) or {})
    if stop_time is not None or step_size is not None:
        de = ET.SubElement(root, q(SSD_NS, "DefaultExperiment"), {"startTime": "0.0",
                                                                 **({"stopTime": repr(float(stop_time))} if stop_time else {})})
        if step_size is not None:
            an = ET.SubElement(de, q(SSD_NS, "Annotations"))
            a = ET.SubElement(an, q(SSC_NS, "Annotation"), {"type": "org.gearrattle.master"})
            ET.SubElement(a, q(GR_NS, "FixedStepMaster"), {"communicationStepSize": repr(float(step_size))})
    xml = xml_document(root)
    with replacing(path) as part, zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", xml)
        for comp, f in fmus.items():
            zf.write(f, f"resources/{comp}.fmu")
    return path
