"""The system object (named states, parameters, outputs, rhs, Jacobian) and its C code generation.

Names are imported lazily: the numeric form (system.numeric) and the cache (system.cache) load
without sympy."""
from importlib import import_module

_NAMES = {"System": "gearrattle.system.system", "FrictionElement": "gearrattle.system.system",
          "NumericSystem": "gearrattle.system.numeric"}
__all__ = sorted(_NAMES)


def __getattr__(name):
    if name in _NAMES:
        value = getattr(import_module(_NAMES[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'gearrattle.system' has no attribute {name!r}")
