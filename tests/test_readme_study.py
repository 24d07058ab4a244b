"""The README's study block is what the committed results give (benchmarks/readme_study.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "readme_study.py"


def _script():
    spec = importlib.util.spec_from_file_location("readme_study", SCRIPT)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


@pytest.mark.parametrize("suite", ["mini9", "mini_baselines"])
def test_the_readme_block_matches_the_committed_results(suite: str) -> None:
    assert _script().main([suite, "--check"]) == 0, f"run `python benchmarks/readme_study.py {suite}`"


def test_the_block_goes_between_the_markers_and_nowhere_else() -> None:
    script = _script()
    readme = "intro\n<!-- study:s -->\nold\n<!-- /study:s -->\nafter\n"
    assert script.replace_block(readme, "s", "<!-- study:s -->\nnew\n<!-- /study:s -->") == (
        "intro\n<!-- study:s -->\nnew\n<!-- /study:s -->\nafter\n"
    )
    with pytest.raises(SystemExit, match=r"no <!-- study:other --> \.\.\. <!-- /study:other --> markers"):
        script.replace_block(readme, "other", "x")
