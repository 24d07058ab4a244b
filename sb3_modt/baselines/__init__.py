"""The value-based offline RL baselines (IQL, CQL) on torchrl's losses: ``pip install "sb3-modt[baselines]"``."""

from sb3_modt.baselines.offline_rl import CQL, IQL, OfflineRLPolicy

__all__ = ["CQL", "IQL", "OfflineRLPolicy"]
