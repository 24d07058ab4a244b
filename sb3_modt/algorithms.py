"""The package's algorithms in one table, and the one reading of their constructors.

Everything that lists algorithms reads :data:`ALGORITHMS`: the lazy top-level names of ``sb3_modt``,
the benchmark suites' ``class:`` names and keyword families, and the zoo runner's ``--algo`` names.
Importing this module imports no PyTorch; :meth:`AlgorithmEntry.load` imports the class.

To add an algorithm, add one :class:`AlgorithmEntry`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the class type only: importing this module must not import torch
    from sb3_modt.common.offline_algorithm import OfflineAlgorithm

FAMILIES = ("transformer", "mlp", "offline_rl")
# Constructor arguments that say where and how a model runs, not what it computes: a run's key, a
# zoo config file and a model file's settings leave them out.
RUNTIME_ARGUMENTS = ("policy", "env", "dataset", "device", "tensorboard_log", "verbose", "seed", "_init_setup_model")


@dataclass(frozen=True)
class AlgorithmEntry:
    """One algorithm.

    :param name: its public name (``sb3_modt.MODT``) and a suite's ``class:``
    :param module: the module that defines it
    :param family: which keyword defaults of a suite it takes: ``transformer``, ``mlp`` or ``offline_rl``
    :param zoo_names: its ``--algo`` names in the zoo runner (each has its own ``zoo_configs/<name>.yml``)
    """

    name: str
    module: str
    family: str
    zoo_names: tuple[str, ...]

    @property
    def policy(self) -> str:
        """The policy alias its runs use."""
        return "TransformerPolicy" if self.family == "transformer" else "MlpPolicy"

    def load(self) -> type[OfflineAlgorithm]:
        return getattr(importlib.import_module(self.module), self.name)  # type: ignore[no-any-return]


ALGORITHMS: dict[str, AlgorithmEntry] = {
    entry.name: entry
    for entry in (
        AlgorithmEntry("MODT", "sb3_modt.modt", "transformer", ("modt",)),
        AlgorithmEntry("MOTRDT", "sb3_modt.motrdt", "transformer", ("motrdt",)),
        AlgorithmEntry("DT", "sb3_modt.modt", "transformer", ("dt",)),
        AlgorithmEntry("ODTO", "sb3_modt.modt", "transformer", ("odto",)),
        # bc10 is the paper's 10%BC: BC with top_fraction 0.1 in its own file, logged beside bc.
        AlgorithmEntry("BC", "sb3_modt.bc", "mlp", ("bc", "bc10")),
        # IQL and CQL build on torchrl (pip install "sb3-modt[baselines]"), imported when first built.
        AlgorithmEntry("IQL", "sb3_modt.iql", "offline_rl", ("iql",)),
        AlgorithmEntry("CQL", "sb3_modt.cql", "offline_rl", ("cql",)),
    )
}


def entry_of(name: str) -> AlgorithmEntry:
    """The entry of a public name (``"MODT"``); the error lists the known ones."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise KeyError(f"unknown algorithm {name!r}; known: {sorted(ALGORITHMS)}") from None


def algorithm_class(name: str) -> type[OfflineAlgorithm]:
    """The class of a public name (``"MODT"``), imported on first use."""
    return entry_of(name).load()


def zoo_algorithms() -> dict[str, type[OfflineAlgorithm]]:
    """The zoo runner's ``--algo`` names and their classes."""
    return {zoo: entry.load() for entry in ALGORITHMS.values() for zoo in entry.zoo_names}
