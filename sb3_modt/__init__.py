"""sb3-modt: Multi-Objective Decision Transformers (MO-DT, MO-TRDT) for Stable-Baselines3.

The algorithms load on first use (PEP 562), so ``import sb3_modt`` does not import PyTorch: a deployment
that only runs an exported policy (:mod:`sb3_modt.deploy`) can import the package without it.
To add an algorithm, add its name and module to ``_ALGORITHMS``.
"""

import importlib
import pathlib
from typing import TYPE_CHECKING, Any

__version__ = (pathlib.Path(__file__).parent / "version.txt").read_text().strip()

# public name -> module that defines it; imported on first attribute access
_ALGORITHMS = {
    "BC": "sb3_modt.bc",
    "CQL": "sb3_modt.baselines",  # IQL and CQL build on torchrl: pip install "sb3-modt[baselines]"
    "DT": "sb3_modt.modt",
    "IQL": "sb3_modt.baselines",
    "MODT": "sb3_modt.modt",
    "MOTRDT": "sb3_modt.motrdt",
    "ODTO": "sb3_modt.modt",
}

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from sb3_modt.baselines import CQL, IQL
    from sb3_modt.bc import BC
    from sb3_modt.modt import DT, MODT, ODTO
    from sb3_modt.motrdt import MOTRDT


def __getattr__(name: str) -> Any:
    module = _ALGORITHMS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_ALGORITHMS))


__all__ = ["BC", "CQL", "DT", "IQL", "MODT", "MOTRDT", "ODTO", "__version__"]
