"""IQL on torchrl's loss: ``pip install "sb3-modt[baselines]"``."""

from sb3_modt.iql.iql import IQL

__all__ = ["IQL"]
