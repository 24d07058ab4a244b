"""CQL on torchrl's loss: ``pip install "sb3-modt[baselines]"``."""

from sb3_modt.cql.cql import CQL

__all__ = ["CQL"]
