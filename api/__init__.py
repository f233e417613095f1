"""gearrattle: automotive driveline torsional dynamics and gear rattle.

Layers (lowest first; imports only go down, docs/architecture.md): components, system, assembly,
solver, results, analysis, runs, study and fmu_export, api.  The common case in one object: :class:`Simulation`.

Names are imported lazily, so ``import gearrattle`` (and every sweep worker) stays cheap until
sympy or scipy is actually needed.
"""
from gearrattle.components.lazy import lazy_getattr

__version__ = "0.1.0"

_NAMES = {
    "Model": "gearrattle.assembly", "ModelError": "gearrattle.assembly", "assemble": "gearrattle.assembly",
    "ModelFileError": "gearrattle.assembly.model_file", "load_model": "gearrattle.assembly.model_file",
    "ParameterError": "gearrattle.components.base", "Simulation": "gearrattle.simulation",
    "Result": "gearrattle.simulation", "SolveError": "gearrattle.solver", "solve": "gearrattle.solver",
}
__all__ = sorted(_NAMES)

__getattr__ = lazy_getattr(__name__, _NAMES)
