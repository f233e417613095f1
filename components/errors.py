"""The one base class of user errors.

A :class:`UserError` is a mistake in what the user gave (a model file, a parameter value, an option,
the content of a named file): its message is one line naming the file, component and parameter, and
the command line shows it and exits 2.  Any other exception escaping a command is a bug: exit 1, the
traceback behind ``--debug``.  This module imports nothing, so an error path stays fast."""


class UserError(ValueError):
    """A mistake in the user's input; ``str()`` is one line (a ValueError for Python callers)."""


class ParameterError(UserError):
    """An unphysical or malformed component parameter (the message names component and parameter)."""


class UnknownNameError(UserError, KeyError):
    """A signal, state or parameter name that does not exist (a KeyError for Python callers)."""

    def __str__(self) -> str:          # KeyError would quote the message
        return str(self.args[0]) if self.args else ""
