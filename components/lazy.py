"""Module attributes imported on first use, so that importing a package stays cheap (no sympy or
scipy until a name that needs them is used)."""
from importlib import import_module


def lazy_getattr(package: str, where: dict[str, str]):
    """A module ``__getattr__`` for ``package`` that imports ``name`` from module ``where[name]``
    on first access and keeps it in the package's namespace."""
    namespace = import_module(package).__dict__

    def __getattr__(name):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(import_module(where[name]), name)
        namespace[name] = value
        return value

    return __getattr__
