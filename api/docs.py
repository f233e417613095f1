"""Reference documentation generated from the component classes (never written twice).

:func:`components_document` is the one text of both ``gearrattle components`` and
docs/components.md (``python docs/build_docs.py`` writes it; a test checks they are equal)."""
from __future__ import annotations

import inspect

HEADER = """# Component reference

Generated from the component classes by `python docs/build_docs.py` (the same text as
`gearrattle components`); do not edit by hand. Units are SI (angles in rad); model files may give
any convertible unit, e.g. `"61 N*m/deg"`, `"0.08 mm"`, `"750 rev/min"`. *Structural* parameters
are fixed when the model is assembled (changing them re-assembles and recompiles); the others are
runtime parameters that presets, `Simulation(parameters=...)`, `--set` and sweeps change without
rebuilding.

"""


def component_reference(markdown: bool = True) -> str:
    """Every registered component: its law, ports and parameters (unit, default, range, meaning)."""
    from .components import COMPONENT_TYPES
    lines = []
    for name, cls in COMPONENT_TYPES.items():
        lines.append(f"### {name}" if markdown else name)
        lines.append("")
        lines.append(cls.DOC or (inspect.getdoc(cls) or "").splitlines()[0])
        lines.append("")
        lines.append(f"Ports: {', '.join(f'`{p}`' for p in cls.PORTS)}"
                     + (f" (optional: {', '.join(cls.OPTIONAL_PORTS)})" if cls.OPTIONAL_PORTS else ""))
        lines.append("")
        if cls.PARAMS:
            lines.append("| parameter | unit | default | allowed | meaning |")
            lines.append("|---|---|---|---|---|")
            for pname, spec in cls.PARAMS.items():
                default = "required" if spec.default is None else repr(spec.default)
                kind = " (structural)" if spec.structural else ""
                lines.append(f"| `{pname}` | {spec.unit or '-'} | {default} | {spec.range_text()} | {spec.doc}{kind} |")
            lines.append("")
    return "\n".join(lines)


def _field_docs(cls) -> dict[str, str]:
    """Attribute docstrings (a string right after a field) of a dataclass, read from its source."""
    import ast
    import textwrap
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body
    out = {}
    for a, b in zip(body, body[1:]):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            out[a.target.id] = " ".join(b.value.value.split())
    return out


def _summary(func) -> str:
    """The first paragraph of a docstring, on one line."""
    return (inspect.getdoc(func) or "").split("\n\n")[0].replace("\n", " ")


def constructors() -> str:
    """The model-file constructors (from = "gear_data" / "engine_cycle"), from their signatures."""
    import dataclasses

    from .assembly.model_file import GEAR_DATA_UNITS
    from .components import GearMesh, HarmonicTorque
    from .components.source_engine_cycle import CrankGeometry, DieselCycle

    lines = ["## Model-file constructors", "",
             "### GearMesh, `from = \"gear_data\"`", "", _summary(GearMesh.from_gear_data), "",
             "Besides these keys, any GearMesh parameter above (mu, a, h_min, d_contact, phase) may be given.", "",
             "| key | unit | default |", "|---|---|---|"]
    for name, par in inspect.signature(GearMesh.from_gear_data).parameters.items():
        if par.kind is not inspect.Parameter.KEYWORD_ONLY:
            continue
        default = "required" if par.default is inspect.Parameter.empty else (
            "from module" if par.default is None and name.startswith("pitch_radius") else
            "-" if par.default is None else repr(par.default))
        unit = GEAR_DATA_UNITS.get(name)
        unit = "(Python only, not a model-file key)" if unit is None else unit
        lines.append(f"| `{name}` | {unit} | {default} |")
    lines += ["", "### HarmonicTorque, `from = \"engine_cycle\"`", "", _summary(HarmonicTorque.from_engine_cycle), "",
              "Keys: `speed_rpm` (rev/min), `n_orders`, `mean` (N*m or \"balance\"), `pressure_csv` (a measured "
              "cycle, path relative to the model file), `pressure_unit`, `firing_tdc_deg`, and the fields below "
              "(a `_m`, `_kg`, `_Pa`, `_deg` suffix gives the SI unit).", "",
              "| field | default | meaning |", "|---|---|---|"]
    for cls in (CrankGeometry, DieselCycle):
        docs = _field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.default is dataclasses.MISSING:
                continue
            lines.append(f"| `{f.name}` ({cls.__name__}) | {f.default!r} | {docs.get(f.name, '')} |")
    return "\n".join(lines) + "\n"


def components_document() -> str:
    """docs/components.md, and what ``gearrattle components`` prints."""
    return HEADER + component_reference(markdown=True).rstrip() + "\n\n" + constructors()
