"""Solvers: a registry of methods over one contract (solver.base), the numeric scipy path and the
compiled C integrators (DOPRI5 with events, RODAS4)."""
from . import scipy_methods  # noqa: F401  (registers scipy-*)
from .base import METHODS, Method, RawSolution, SolveError, available_methods, default_method, register, solve
from .solution import Solution

try:  # compiled methods register themselves when their module is present
    from . import compiled_methods  # noqa: F401
except ImportError:
    pass

__all__ = ["METHODS", "Method", "RawSolution", "Solution", "SolveError", "available_methods", "default_method",
           "register", "solve"]
