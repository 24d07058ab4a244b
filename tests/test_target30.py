"""benchmarks/studies/target30.py: issue 30's hopper-medium-expert gate per configuration."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "studies" / "target30.py"


def _script():
    spec = importlib.util.spec_from_file_location("target30", SCRIPT)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules["target30"] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_the_verdicts_follow_the_gate() -> None:
    script = _script()
    make = script.Configuration
    assert make("MODT", scores={0: 108.0, 4: 33.9}).verdict() == "out: seed 4 33.9"  # one seed decides
    assert make("MODT", scores={0: 95.6}).verdict() == "open"
    assert make("MODT", scores=dict.fromkeys(range(5), 90.0)).verdict() == "out: mean 90.0"
    assert make("MODT", scores={0: 81.0, 1: 110.0, 2: 110.0, 3: 110.0, 4: 110.0}).verdict() == "meets"
    assert make("MODT").verdict() == "no runs"


def test_a_reused_row_is_one_configuration_with_its_source() -> None:
    """screen30's init/chen runs are mini9's rows copied by key: one configuration, each seed once."""
    script = _script()
    configurations = script.gather(["mini9", "screen30"])
    modt = [c for c in configurations if "mini9: MO-DT" in c.labels]
    assert len(modt) == 1 and "screen30: init/chen" in modt[0].labels
    assert sorted(modt[0].scores) == [0, 1, 2, 3, 4]
    odto = next(c for c in configurations if "mini9: ODT-O" in c.labels)
    assert odto.verdict() == "meets"  # mini9's ODT-O: 106.6 to 108.6 on its five seeds
