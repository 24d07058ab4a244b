"""sb3-modt: Multi-Objective Decision Transformers (MO-DT, MO-TRDT) for Stable-Baselines3.

The algorithms load on first use (PEP 562), so ``import sb3_modt`` does not import PyTorch: a deployment
that only runs an exported policy (:mod:`sb3_modt.deploy`) can import the package without it.
To add an algorithm, add its entry to :data:`sb3_modt.algorithms.ALGORITHMS`.
"""

import pathlib
from typing import TYPE_CHECKING, Any

__version__ = (pathlib.Path(__file__).parent / "version.txt").read_text().strip()

from sb3_modt.algorithms import ALGORITHMS as _ALGORITHMS  # public name -> entry, imported on first access

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from sb3_modt.bc import BC
    from sb3_modt.cql import CQL
    from sb3_modt.iql import IQL
    from sb3_modt.modt import DT, MODT, ODTO
    from sb3_modt.motrdt import MOTRDT


def __getattr__(name: str) -> Any:
    entry = _ALGORITHMS.get(name)
    if entry is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = entry.load()
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_ALGORITHMS))


__all__ = ["BC", "CQL", "DT", "IQL", "MODT", "MOTRDT", "ODTO", "__version__"]
