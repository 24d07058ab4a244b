"""sb3-modt: Multi-Objective Decision Transformers (MO-DT, MO-TRDT) for Stable-Baselines3."""

import pathlib

from sb3_modt.bc import BC
from sb3_modt.modt import DT, MODT, ODTO
from sb3_modt.motrdt import MOTRDT

__version__ = (pathlib.Path(__file__).parent / "version.txt").read_text().strip()

__all__ = ["BC", "DT", "MODT", "MOTRDT", "ODTO", "__version__"]
