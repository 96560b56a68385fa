"""PEP 562 lazy attributes: a package names what it exports, the defining module loads on use."""

import importlib


def exports(package: str, names: dict, namespace: dict):
    """``(__getattr__, __dir__)`` for ``package`` whose public ``names`` map to submodules.

    ``namespace`` is the package's ``globals()``: a loaded name is cached there.
    """
    def __getattr__(name):
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted([*namespace, *names])

    return __getattr__, __dir__
