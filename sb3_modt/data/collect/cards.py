"""The fields of a collected dataset's card: provenance, the command, data statistics and scores."""

from __future__ import annotations

import platform
import shlex
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_modt.data.collect.behaviour import _TrainingRun
from sb3_modt.data.scores import env_family, normalized_score, reference_scores
from sb3_modt.data.storage import dataset_stats
from sb3_modt.envs import env_spec


def actions_on_bounds_fraction(actions: np.ndarray, low: Sequence[float], high: Sequence[float]) -> float:
    """Fraction of the action entries that lie exactly on a bound of the action space (clipped actions).

    D4RL's tanh-squashed SAC data sits inside the bounds; a clipped Gaussian policy (PPO) puts a third of
    its Hopper actions on them, which a likelihood over the open interval cannot fit.
    """
    actions = np.asarray(actions)
    on_bounds = (actions <= np.asarray(low, dtype=actions.dtype)) | (actions >= np.asarray(high, dtype=actions.dtype))
    return float(on_bounds.mean()) if actions.size else 0.0


def _versions(env_id: str | None = None) -> dict[str, str]:
    """The library versions that made a dataset (Box2D's too for a Box2D env such as LunarLander)."""
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    versions = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "platform": platform.platform(),
    }
    entry_point = str(env_spec(env_id).entry_point) if env_id is not None else ""
    if "box2d" in entry_point:
        import Box2D

        versions["box2d"] = Box2D.__version__
    if env_id is not None and "MiniGrid" in env_id:
        import minigrid

        versions["minigrid"] = minigrid.__version__
    return versions


def _score_fields(env_id: str, mean_return: float) -> dict[str, Any]:
    """D4RL-normalized fields of a card, when D4RL has reference scores for the env family."""
    try:
        low, high = reference_scores(env_id)
    except ValueError:
        return {}
    return {
        "d4rl_normalized_return_mean": float(normalized_score(env_id, mean_return)),
        "ref_min_score": low,
        "ref_max_score": high,
        "ref_scores_note": (
            f"D4RL reference returns of the {env_family(env_id)} family ({low}, {high}) were measured on the older "
            "v2 MuJoCo environments; normalized scores on Gymnasium v5 are an approximation"
        ),
    }


def _data_fields(env_id: str, arrays: Mapping[str, np.ndarray], card: Mapping[str, Any]) -> dict[str, Any]:
    """Episode and return statistics, the share of actions on the bounds, and the D4RL scores of the data."""
    stats = dataset_stats(arrays["rewards"], arrays["terminals"], arrays["timeouts"])
    if "action_low" not in card:  # discrete actions have no bounds to sit on
        return {**stats, **_score_fields(env_id, stats["return_mean"])}
    return {
        **stats,
        "actions_on_bounds_fraction": actions_on_bounds_fraction(
            arrays["actions"], card["action_low"], card["action_high"]
        ),
        **_score_fields(env_id, stats["return_mean"]),
    }


def _command(options: dict[str, Any]) -> str:
    flags = []
    for key, value in options.items():
        if value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        text = str(value)
        # argparse reads "--suffix -mini" as two options: a value starting with "-" is attached with "="
        flags.append(
            flag
            if value is True
            else f"{flag}={shlex.quote(text)}"
            if text.startswith("-")
            else f"{flag} {shlex.quote(text)}"
        )
    return "sb3-modt collect " + " ".join(flags)


def _comparable(options: dict[str, Any]) -> dict[str, Any]:
    """The options that define a dataset's content (not where the work dir lives)."""
    return {k: v for k, v in options.items() if k not in ("work_dir", "out")}


def _checkpoint_summary(run: _TrainingRun, chosen: dict[str, Any]) -> dict[str, Any]:
    return {
        "checkpoint_step": chosen["step"],
        "periodic_eval_return_mean": chosen["eval_mean"],
        "periodic_eval_episodes": len(chosen["eval_returns"]),
        "eval_return_mean": chosen["confirm"]["mean"],
        "eval_return_std": chosen["confirm"]["std"],
        "eval_episodes": len(chosen["confirm"]["returns"]),
        "eval_actions": "sampled from the stochastic policy"
        if run.algo != "td3"
        else "deterministic plus N(0, 0.1) noise",
        "level_score": chosen["score"],
        "level_score_scale": chosen["score_scale"],
        **{
            f"eval_{k}": v
            for k, v in _score_fields(run.env_id, chosen["confirm"]["mean"]).items()
            if k.startswith("d4rl")
        },
    }


def _behaviour_fields(run: _TrainingRun, train_steps: int) -> dict[str, Any]:
    """The behaviour algorithm, its settings and its checkpoints' evaluations up to ``train_steps``."""
    return {
        "behaviour_algo": run.algo,
        "behaviour_algo_kwargs": run.algo_kwargs,
        "behaviour_n_envs": run.n_envs,
        "behaviour_train_steps": train_steps,
        "behaviour_checkpoints": [
            {"step": c["step"], "eval_return_mean": round(c["eval_mean"], 2), "eval_episodes": len(c["eval_returns"])}
            for c in run.checkpoints
            if c["step"] <= train_steps
        ],
    }


def _reference_fields(run: _TrainingRun, expert: dict[str, Any]) -> dict[str, Any]:
    """For an env D4RL has no scores for: the random and expert returns the collector measured, the 0 and
    100 of the run-relative level scores (the card's ``ref_min_score``/``ref_max_score`` stay unset, so no
    normalized score is ever reported for its data)."""
    if expert["score_scale"] != "run-relative":
        return {}
    return {
        "reference_returns": {
            "random": float(run.state["random_return"]),
            "expert": float(expert["confirm"]["mean"]),
            "how": (
                f"measured by the collector, not D4RL scores (D4RL has none for {run.env_id}): random is the mean "
                "return of uniform random actions over --confirm-episodes episodes, expert the confirming "
                f"evaluation of the expert checkpoint (step {expert['step']}, "
                f"{len(expert['confirm']['returns'])} episodes); they are the 0 and 100 of level_score"
            ),
        }
    }
