"""The system object (named states, parameters, outputs, rhs, Jacobian) and its C code generation.

Names are imported lazily: the numeric form (system.numeric) and the cache (system.cache) load
without sympy."""
from ..components.lazy import lazy_getattr

_NAMES = {"System": "gearrattle.system.system", "FrictionElement": "gearrattle.system.system",
          "NumericSystem": "gearrattle.system.numeric"}
__all__ = sorted(_NAMES)

__getattr__ = lazy_getattr(__name__, _NAMES)
