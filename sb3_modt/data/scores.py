"""D4RL normalized scores: ``100 * (return - ref_min) / (ref_max - ref_min)``.

D4RL's reference returns were measured on the v2 MuJoCo environments; applied to Gymnasium v5
returns they are an approximation, labeled as such wherever the package reports them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# D4RL's REF_MIN_SCORE / REF_MAX_SCORE for the gym locomotion tasks (random and expert policy returns).
D4RL_REFERENCE_SCORES: dict[str, tuple[float, float]] = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
}

# Initial return prompts of the paper's appendix (Table 3), by environment family.
PAPER_TARGET_RETURNS: dict[str, float] = {"hopper": 7200.0, "walker2d": 10000.0, "halfcheetah": 12000.0}
# Those of the Decision Transformer (Chen et al., 2021, appendix) and Online DT (Zheng et al., 2022).
DT_TARGET_RETURNS: dict[str, float] = {"hopper": 3600.0, "walker2d": 5000.0, "halfcheetah": 6000.0}


def env_family(env_or_name: Any) -> str | None:
    """``"hopper"`` for ``"Hopper-v5"``, ``"hopper-medium-v2"``, ``"mujoco/hopper/medium-v0"`` and the like."""
    name = env_or_name if isinstance(env_or_name, str) else getattr(getattr(env_or_name, "spec", None), "id", None)
    if name is None:
        return None
    lowered = name.lower().replace("_", "").replace("-", "")
    for family in D4RL_REFERENCE_SCORES:
        if family in lowered:
            return family
    return None


def reference_scores(
    env_or_dataset: Any, ref_min: float | None = None, ref_max: float | None = None
) -> tuple[float, float]:
    """The ``(ref_min, ref_max)`` pair for a dataset, an env, or an env id.

    Priority: the explicit arguments, then the dataset's own reference scores (a
    ``TrajectoryDataset``'s ``ref_min_score``/``ref_max_score``, which a Minari dataset's metadata
    fills, or a ``MinariDataset``'s metadata), then D4RL's table by environment family.
    """
    if (ref_min is None) != (ref_max is None):
        raise ValueError(f"normalized_score: pass both ref_min and ref_max, got ref_min={ref_min}, ref_max={ref_max}")
    if ref_min is not None and ref_max is not None:
        pair = (float(ref_min), float(ref_max))
    else:
        own = (getattr(env_or_dataset, "ref_min_score", None), getattr(env_or_dataset, "ref_max_score", None))
        # A MinariDataset keeps its reference scores in its metadata.
        minari_metadata = getattr(getattr(env_or_dataset, "storage", None), "metadata", None)
        if (own[0] is None or own[1] is None) and isinstance(minari_metadata, dict):
            own = (minari_metadata.get("ref_min_score"), minari_metadata.get("ref_max_score"))
            env_or_dataset = getattr(env_or_dataset, "id", env_or_dataset)  # "mujoco/hopper/medium-v0"
        if own[0] is not None and own[1] is not None:
            pair = (float(own[0]), float(own[1]))
        else:
            key = getattr(env_or_dataset, "env_id", None) or env_or_dataset
            if hasattr(env_or_dataset, "name") and env_family(key) is None:
                key = env_or_dataset.name
            family = env_family(key)
            if family is None:
                raise ValueError(
                    f"normalized_score: no reference scores for {key!r}; known D4RL environments are "
                    f"{sorted(D4RL_REFERENCE_SCORES)}; pass ref_min= and ref_max= for other environments"
                )
            pair = D4RL_REFERENCE_SCORES[family]
    if not pair[1] > pair[0]:
        raise ValueError(f"normalized_score: ref_max ({pair[1]}) must be greater than ref_min ({pair[0]})")
    return pair


def normalized_score(
    env_or_dataset: Any, returns: Any, ref_min: float | None = None, ref_max: float | None = None
) -> np.ndarray | float:
    """D4RL-normalized score(s) of raw episode return(s): 0 is the random policy, 100 the expert."""
    low, high = reference_scores(env_or_dataset, ref_min, ref_max)
    values = 100.0 * (np.asarray(returns, dtype=np.float64) - low) / (high - low)
    return float(values) if values.ndim == 0 else values


def default_target_return(env_or_name: Any, table: dict[str, float] = PAPER_TARGET_RETURNS) -> float | None:
    """The initial return prompt of ``table`` (the MO-DT paper's by default) for the environment, or
    None when it gives none."""
    family = env_family(env_or_name)
    return table.get(family) if family else None
