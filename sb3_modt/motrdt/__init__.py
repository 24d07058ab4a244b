"""MO-TRDT."""

from sb3_modt.motrdt.motrdt import MOTRDT

__all__ = ["MOTRDT"]
