"""The exceptions of FMU export and co-simulation, in a module that imports nothing: the CLI's
exit-code table names them without loading the exporter (a usage error answers at once).
User errors derive from components.errors.UserError (imports nothing either)."""
from __future__ import annotations

from ..components.errors import UserError

__all__ = ["FmuBuildError", "ExportError", "CosimError", "CosimUserError"]


class FmuBuildError(RuntimeError):
    """Compiling or checking the FMU failed (the message carries the compiler output)."""


class ExportError(UserError):
    """A user error in an export request (one line, names the file/component/parameter)."""


class CosimError(RuntimeError):
    """A co-simulation failed (an FMU step failed, the master was given inconsistent data)."""


class CosimUserError(UserError):
    """A user mistake in a co-simulation request (bad pairing, unknown variable, bad step)."""
