"""Shrink embedded datasets to fewer transitions, as the collector would have made them.

Three environments at 100k transitions per level are 94 MB; the package ships under 60 MB. The rollout
levels (random, medium, expert) are episodes of one seeded policy back to back, so their first ``N``
transitions are exactly what ``sb3-modt collect --steps N`` writes; medium-replay is thinned again with
the collector's ``thin_episodes`` (whole episodes, evenly spread in time), from the shipped thinning
rather than the full replay (the training run's files are not kept). Each card records what was done
under ``derived`` and gets its statistics recomputed; medium-expert's card is remade from its parts.

    python benchmarks/data/shrink_embedded.py walker2d --steps 65000 --random-steps 20000
    python benchmarks/data/shrink_embedded.py hopper --random-steps 20000   # random only
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from sb3_modt.data.collect.cards import _data_fields
from sb3_modt.data.collect.collection import load_arrays_of
from sb3_modt.data.collect.replay import thin_episodes
from sb3_modt.data.storage import load_arrays, save_concatenation_card, save_dataset

EMBEDDED = Path(__file__).resolve().parents[2] / "sb3_modt" / "data" / "embedded"
FORMAT_FIELDS = ("format", "format_version", "data_file", "n_transitions", "n_episodes", "observation_dim")
FORMAT_FIELDS += ("action_dim", "data_sha256")


def _shrunk(arrays: dict[str, np.ndarray], level: str, steps: int) -> tuple[dict[str, np.ndarray], str]:
    if level == "medium-replay":
        thinned, _ = thin_episodes(arrays, steps)
        return thinned, f"thin_episodes to about {steps} transitions, from the shipped thinning"
    return {key: value[:steps] for key, value in arrays.items()}, (
        f"the first {steps} transitions, identical to a collection with --steps {steps}"
    )


def _with_steps(command: str, steps: int) -> str:
    """The collect command with another ``--steps``; the rest (its ``--out``, ``--work-dir``) as it was."""
    new, count = re.subn(r"--steps \d+", f"--steps {steps}", command)
    if count != 1:
        raise ValueError(f"expected one --steps in the card's command, got {count}: {command}")
    return new


def shrink(stem: Path, steps: int, command: str) -> None:
    arrays, card = load_arrays(stem.with_suffix(".json"))
    if len(arrays["rewards"]) <= steps:
        print(f"{stem.name}: {len(arrays['rewards'])} transitions, kept")
        return
    small, how = _shrunk(arrays, card["level"], steps)
    new_card: dict[str, Any] = {key: value for key, value in card.items() if key not in FORMAT_FIELDS}
    options = {**card["collection_options"], "steps": steps}
    new_card.update(
        collection_steps=steps,
        collection_options=options,
        command=_with_steps(card["command"], steps),
        derived={
            "from_data_sha256": card["data_sha256"],
            "from_transitions": len(arrays["rewards"]),
            "how": how,
            "by": command,
        },
    )
    new_card.update(_data_fields(card["env_id"], small, new_card))
    save_dataset(stem, small, new_card)
    print(f"{stem.name}: {len(arrays['rewards'])} -> {len(small['rewards'])} transitions ({how})")


def remake_medium_expert(folder: Path, prefix: str, suffix: str) -> None:
    stem = folder / f"{prefix}-medium-expert{suffix}"
    card = json.loads(stem.with_suffix(".json").read_text())
    parts = [folder / f"{prefix}-{level}{suffix}.json" for level in ("medium", "expert")]
    arrays, part_cards = load_arrays_of(parts)
    card.pop("concatenation_of")
    card["collection_options"] = {**card["collection_options"], "steps": part_cards[0]["collection_steps"]}
    card["collection_steps"] = part_cards[0]["collection_steps"]
    card["command"] = _with_steps(card["command"], card["collection_steps"])
    card.update(_data_fields(card["env_id"], arrays, card))
    save_concatenation_card(stem, parts, card)
    print(f"{stem.name}: {len(arrays['rewards'])} transitions (medium + expert)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("prefix", help="file-name prefix of the env's datasets, e.g. walker2d")
    parser.add_argument("--steps", type=int, default=None, help="transitions of medium, medium-replay, expert")
    parser.add_argument("--random-steps", type=int, default=None, help="transitions of random")
    parser.add_argument("--suffix", default="-mini")
    parser.add_argument("--folder", type=Path, default=EMBEDDED, help="the datasets' folder (default: the embedded)")
    args = parser.parse_args()
    command = "python benchmarks/data/shrink_embedded.py " + args.prefix
    command += f" --steps {args.steps}" if args.steps else ""
    command += f" --random-steps {args.random_steps}" if args.random_steps else ""
    if args.random_steps:
        shrink(args.folder / f"{args.prefix}-random{args.suffix}", args.random_steps, command)
    if args.steps:
        for level in ("medium", "medium-replay", "expert"):
            shrink(args.folder / f"{args.prefix}-{level}{args.suffix}", args.steps, command)
        remake_medium_expert(args.folder, args.prefix, args.suffix)


if __name__ == "__main__":
    main()
