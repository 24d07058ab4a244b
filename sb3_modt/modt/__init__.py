"""MO-DT and its baselines DT and ODT-O."""

from sb3_modt.modt.modt import DT, MODT, ODTO

__all__ = ["DT", "MODT", "ODTO"]
