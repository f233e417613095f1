"""modelDescription.xml of a gearrattle FMU (FMI 2.0, Model Exchange + Co-Simulation), and the XML
text rules shared with the SSP writer (fmu_export/ssp.py): every attribute passes :func:`xml_text`
and ElementTree's escaping in :func:`xml_document`, so no user text (names, descriptions, paths)
reaches the XML unescaped."""
from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from datetime import datetime, timezone

from .errors import ExportError
from .metadata import FmuLayout, FmuMetadata, ModeVar, base_unit

__all__ = ["LOG_CATEGORIES", "model_description", "xml_text", "xml_document", "base_unit_attrs", "unit_names"]

#: Log categories the wrapper knows (fmi2SetDebugLogging); order as in fmi2_wrapper.c.
LOG_CATEGORIES = (
    ("logEvents", "Events and mode switches (debug)"),
    ("logStatusWarning", "Calls that returned fmi2Warning"),
    ("logStatusDiscard", "Calls that returned fmi2Discard"),
    ("logStatusError", "Calls that returned fmi2Error"),
    ("logStatusFatal", "Calls that returned fmi2Fatal"),
    ("logAll", "All messages, including per-step statistics"),
)

#: characters XML 1.0 cannot carry (even as character references)
_XML_ILLEGAL = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def xml_text(s: str) -> str:
    """s without the characters XML 1.0 cannot carry (free text: descriptions, the model name)."""
    return _XML_ILLEGAL.sub("", s)


def xml_document(root: ET.Element) -> str:
    """The XML text of ``root``: every attribute made XML-safe, indented, with the declaration."""
    for el in root.iter():            # user text (model name, descriptions, paths) XML can carry
        for k, v in el.attrib.items():
            el.set(k, xml_text(v))
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _fmt(v: float) -> str:
    return repr(float(v))


def base_unit_attrs(unit: str) -> dict[str, str] | None:
    """The attributes of a unit's BaseUnit element (powers, factor if not 1), None if unknown."""
    parsed = base_unit(unit)
    if parsed is None:
        return None
    factor, powers = parsed
    attrs = {b: str(e) for b, e in powers.items()}
    if factor != 1.0:
        attrs["factor"] = _fmt(factor)
    return attrs


def unit_names(meta: FmuMetadata) -> list[str]:
    """Every unit the variables use, once, in value-reference order."""
    units: list[str] = []
    for u in ([s.unit for s in meta.states] + [s.derivative_unit_name for s in meta.states]
              + [o.unit for o in meta.outputs] + [i.unit for i in meta.inputs] + [p.unit for p in meta.parameters]):
        if u and u not in units:
            units.append(u)
    return units


def model_description(meta: FmuMetadata, lay: FmuLayout, modes: list[ModeVar], *, guid: str,
                      model_identifier: str, description: str, experiment, nominals: list[float],
                      ng: int, source_files: list[str], generation_tool: str) -> bytes:
    """The modelDescription.xml bytes (UTF-8); ``experiment`` is (start, stop, step, tolerance)."""
    root = _root(meta, guid=guid, model_identifier=model_identifier, description=description, ng=ng,
                 generation_tool=generation_tool)
    _interfaces(root, model_identifier, source_files)
    _unit_definitions(root, unit_names(meta))
    lc = ET.SubElement(root, "LogCategories")
    for name, desc in LOG_CATEGORIES:
        ET.SubElement(lc, "Category", {"name": name, "description": desc})
    t_start, t_stop, step, tol = experiment
    ET.SubElement(root, "DefaultExperiment", {
        "startTime": _fmt(t_start), "stopTime": _fmt(t_stop), "tolerance": _fmt(tol), "stepSize": _fmt(step),
    })
    out_idx, der_idx = _model_variables(ET.SubElement(root, "ModelVariables"), meta, lay, modes, nominals)
    _model_structure(ET.SubElement(root, "ModelStructure"), out_idx, der_idx)
    return xml_document(root).encode("utf-8")


def _generation_time() -> dict[str, str]:
    """generationDateAndTime from $SOURCE_DATE_EPOCH; none without it (optional in FMI 2.0): the
    same model exports to the same bytes."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if not epoch:
        return {}
    if not epoch.isdigit() or len(epoch) > 11:
        raise ExportError(f"SOURCE_DATE_EPOCH={epoch[:20]!r}: must be whole seconds since 1970")
    when = datetime.fromtimestamp(int(epoch), timezone.utc)
    return {"generationDateAndTime": when.strftime("%Y-%m-%dT%H:%M:%SZ")}


def _root(meta: FmuMetadata, *, guid, model_identifier, description, ng, generation_tool) -> ET.Element:
    return ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": meta.model_name or model_identifier,
        "guid": guid,
        **({"description": description} if description else {}),
        "generationTool": generation_tool,
        **_generation_time(),
        "variableNamingConvention": "flat",
        "numberOfEventIndicators": str(ng),
    })


def _interfaces(root: ET.Element, model_identifier: str, source_files: list[str]) -> None:
    """The ModelExchange and CoSimulation elements (capabilities of fmi2_wrapper.c, source files)."""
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


def _unit_definitions(root: ET.Element, units: list[str]) -> None:
    """UnitDefinitions: each unit with its SI base units (a unit the table does not know has none)."""
    if not units:
        return
    ud = ET.SubElement(root, "UnitDefinitions")
    for u in units:
        ue = ET.SubElement(ud, "Unit", {"name": u})
        attrs = base_unit_attrs(u)
        if attrs is not None:
            ET.SubElement(ue, "BaseUnit", attrs)


def _model_variables(mv: ET.Element, meta: FmuMetadata, lay: FmuLayout, modes: list[ModeVar],
                     nominals: list[float]) -> tuple[list[int], list[int]]:
    """The ScalarVariables in value-reference order; returns the 1-based indices of the outputs
    and of the derivatives (for ModelStructure)."""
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
    return out_idx, der_idx


def _model_structure(ms: ET.Element, out_idx: list[int], der_idx: list[int]) -> None:
    for tag, indices in (("Outputs", out_idx), ("Derivatives", der_idx), ("InitialUnknowns", sorted(der_idx + out_idx))):
        if indices:
            el = ET.SubElement(ms, tag)
            for k in indices:
                ET.SubElement(el, "Unknown", {"index": str(k)})
