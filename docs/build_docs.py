"""Regenerate the generated parts of the documentation from the code.

    python docs/build_docs.py           # rewrite docs/components.md
    python docs/build_docs.py --check   # exit 1 if docs/components.md is out of date

docs/components.md is the component reference (ports, parameters with units, defaults, allowed
ranges, the law each component implements, and the model-file constructors) as
:func:`gearrattle.docs.components_document` makes it from the component classes, the same text
that `gearrattle components` prints; it is never edited by hand.
"""
from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
TARGET = HERE / "components.md"


def render() -> str:
    from gearrattle.docs import components_document
    return components_document()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    text = render()
    if "--check" in argv:
        current = TARGET.read_text() if TARGET.exists() else ""
        if current != text:
            print(f"{TARGET} is out of date: run python docs/build_docs.py", file=sys.stderr)
            return 1
        print(f"{TARGET} is up to date")
        return 0
    TARGET.write_text(text)
    print(f"wrote {TARGET}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
