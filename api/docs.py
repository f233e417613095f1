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
    """Every registered component: its law, ports, parameters (unit, default, range, meaning), the
    outputs it contributes and what the assembler treats specially, all from its declarations."""
    from .components import COMPONENT_TYPES
    from .components.base import CAPABILITIES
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
            lines += _spec_table("parameter", cls.PARAMS, ranges=True)
            lines.append("")
        outputs = cls.output_units()
        if outputs:
            lines.append("Outputs (`<name>.<output>`, those its law gives): "
                         + ", ".join(f"`{k}` [{u}]" for k, u in outputs.items()))
            lines.append("")
        for cap in sorted(cls.CAPABILITIES):
            lines.append(f"Capability `{cap}`: {CAPABILITIES[cap][0]}.")
            lines.append("")
        if cls.constructors():
            lines.append("Model-file constructors: " + ", ".join(f'`from = "{c}"`' for c in cls.constructors())
                         + " (below).")
            lines.append("")
    return "\n".join(lines)


def _spec_table(what: str, specs: dict, *, ranges: bool, required=None) -> list[str]:
    """A markdown table of parameter specs: unit, default, (allowed range), meaning."""
    head = f"| {what} | unit | default |" + (" allowed |" if ranges else "") + " meaning |"
    lines = [head, "|---|---|---|" + ("---|" if ranges else "") + "---|"]
    for pname, spec in specs.items():
        if spec.default is None:
            default = "required" if required is None or pname in required else "-"
        else:
            default = repr(spec.default)
        kind = " (structural)" if spec.structural else ""
        allowed = f" {spec.range_text()} |" if ranges else ""
        lines.append(f"| `{pname}` | {spec.unit or '-'} | {default} |{allowed} {spec.doc}{kind} |")
    return lines


def _summary(func) -> str:
    """The first paragraph of a docstring, on one line."""
    return (inspect.getdoc(func) or "").split("\n\n")[0].replace("\n", " ")


def constructors() -> str:
    """The model-file constructors (``from = "<name>"``) every component class declares, with
    their keys (unit, default, meaning) from the declarations."""
    from .components import COMPONENT_TYPES
    lines = ["## Model-file constructors", "",
             "A component table with `from = \"<name>\"` is built by that constructor of its type from the "
             "keys below (the component's own parameters are computed from them)."]
    for name, cls in COMPONENT_TYPES.items():
        for cname, ctor in cls.constructors().items():
            lines += ["", f"### {name}, `from = \"{cname}\"`", "", _summary(getattr(cls, ctor.method)), ""]
            if ctor.component_params:
                lines += [f"Besides these keys, the {name} parameters {', '.join(ctor.component_params)} (above) "
                          f"may be given.", ""]
            lines += _spec_table("key", ctor.params, ranges=False, required=ctor.required)
    return "\n".join(lines) + "\n"


def components_document() -> str:
    """docs/components.md, and what ``gearrattle components`` prints."""
    return HEADER + component_reference(markdown=True).rstrip() + "\n\n" + constructors()
