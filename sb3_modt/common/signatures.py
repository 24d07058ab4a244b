"""What a class's constructor accepts, read from its signatures (ground floor: imports nothing of the package)."""

from __future__ import annotations

import inspect
from typing import Any


def constructor_parameters(cls: type) -> dict[str, inspect.Parameter]:
    """Every keyword ``cls(...)`` accepts: its ``__init__``'s, then its parents' as long as ``**kwargs``
    passes them on (the first declaration of a name wins, so a subclass's default shadows its parent's)."""
    parameters: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass) or klass is object:
            continue
        signature = inspect.signature(vars(klass)["__init__"])
        for name, parameter in signature.parameters.items():
            if name != "self" and parameter.kind not in (parameter.VAR_KEYWORD, parameter.VAR_POSITIONAL):
                parameters.setdefault(name, parameter)
        if not any(p.kind == p.VAR_KEYWORD for p in signature.parameters.values()):
            break
    return parameters


def constructor_defaults(cls: type) -> dict[str, Any]:
    """Each keyword's default as ``cls`` sees it (DT's own ``loss_weights`` over MODT's)."""
    return {
        name: parameter.default
        for name, parameter in constructor_parameters(cls).items()
        if parameter.default is not inspect.Parameter.empty
    }
