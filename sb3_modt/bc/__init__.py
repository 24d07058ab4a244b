"""Behaviour cloning baselines (BC, %BC)."""

from sb3_modt.bc.bc import BC, BCPolicy

__all__ = ["BC", "BCPolicy"]
