"""Level selection: which checkpoints of a finished training run make the ``medium`` and ``expert`` levels.

Periodic evaluations are short and noisy, so a candidate is confirmed by a longer evaluation (cached
in the run's state) before it is picked. Scores are D4RL-normalized where D4RL has the env family,
else relative to this run's random policy (0) and best checkpoint (100).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_modt.data.collect.behaviour import _TrainingRun
from sb3_modt.data.scores import normalized_score, reference_scores

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")


def _score_fn(env_id: str, random_return: float, best_return: float) -> tuple[Callable[[float], float], str]:
    """Maps a return to a 0-100 level score: D4RL-normalized when D4RL has the env family, else
    relative to this run's random policy (0) and best checkpoint (100)."""
    try:
        reference_scores(env_id)
        return (lambda value: float(normalized_score(env_id, value))), "d4rl"
    except ValueError:
        span = max(best_return - random_return, 1e-8)
        return (lambda value: 100.0 * (value - random_return) / span), "run-relative"


def _confirm(run: _TrainingRun, checkpoint: dict[str, Any], episodes: int) -> dict[str, Any]:
    """A longer evaluation of a checkpoint (cached in the run's state): levels are picked on more than one
    noisy reading."""
    key = str(checkpoint["step"])
    cached = run.state["confirmations"].get(key)
    if cached is None or len(cached["returns"]) < episodes:
        returns = run.evaluate(run.load_model(checkpoint), episodes, seed=run.seed + 2_000_003 + checkpoint["step"])
        cached = {"returns": returns, "mean": float(np.mean(returns)), "std": float(np.std(returns))}
        run.state["confirmations"][key] = cached
        run.save_state()
    return cached


def _random_return(run: _TrainingRun, episodes: int) -> float:
    """Mean return of uniform random actions (cached): the 0 of the run-relative level scale."""
    if "random_return" not in run.state:
        env = gym.make(run.env_id)
        env.action_space.seed(run.seed)
        returns = []
        for episode in range(episodes):
            env.reset(seed=run.seed + 3_000_017 + episode)
            total, done = 0.0, False
            while not done:
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
        env.close()
        run.state["random_return"] = float(np.mean(returns))
        run.save_state()
    return float(run.state["random_return"])


def select_checkpoints(
    run: _TrainingRun,
    medium_threshold: float = 100.0 / 3.0,
    medium_max_threshold: float = 70.0,
    confirm_episodes: int = 30,
    expert_candidates: int = 3,
    max_step: int | None = None,
) -> dict[str, dict[str, Any]]:
    """Pick the medium and expert checkpoints of a finished training run.

    medium: the first checkpoint whose periodic evaluation scores at least ``medium_threshold`` and whose
    longer confirmation evaluation (``confirm_episodes``) lands in ``[medium_threshold, medium_max_threshold]``;
    expert: of the ``expert_candidates`` best periodic evaluations, the best confirmed one. Scores are
    D4RL-normalized where D4RL has the env family, else relative to this run's random and best returns.
    Only checkpoints up to ``max_step`` count (a run trained further serves a shorter budget too).
    Returns ``{"medium": ..., "expert": ...}``, each the checkpoint entry plus ``confirm`` and ``score``.
    """
    checkpoints = [c for c in run.checkpoints if max_step is None or c["step"] <= max_step]
    if not checkpoints:
        raise ValueError(f"{run.dir}: no checkpoints; train the behaviour policy first")
    by_eval = sorted(checkpoints, key=lambda c: (-c["eval_mean"], c["step"]))
    expert_confirmed = [(c, _confirm(run, c, confirm_episodes)) for c in by_eval[:expert_candidates]]
    expert, expert_confirm = max(expert_confirmed, key=lambda pair: (pair[1]["mean"], -pair[0]["step"]))
    score, scale = _score_fn(run.env_id, _random_return(run, confirm_episodes), expert_confirm["mean"])
    medium = None
    for checkpoint in checkpoints:
        if score(checkpoint["eval_mean"]) < medium_threshold:
            continue
        confirm = _confirm(run, checkpoint, confirm_episodes)
        if medium_threshold <= score(confirm["mean"]) <= medium_max_threshold:
            medium = (checkpoint, confirm)
            break
        if score(confirm["mean"]) > medium_max_threshold:
            break
    if medium is None:
        seen = [score(c["eval_mean"]) for c in checkpoints]
        below_random = " (every one below the random policy's 0)" if max(seen) < 0 else ""
        raise ValueError(
            f"{run.dir}: no checkpoint's confirmed evaluation lies in the medium band "
            f"[{medium_threshold:.1f}, {medium_max_threshold:.1f}] ({scale} scores); the {len(seen)} checkpoints' "
            f"periodic evaluations score {min(seen):.1f} to {max(seen):.1f}{below_random}: train longer "
            "(--train-steps), evaluate more often (--eval-freq) or move the band (--medium-threshold, "
            "--medium-max-threshold)"
        )
    chosen = {"medium": medium, "expert": (expert, expert_confirm)}
    return {
        level: {**checkpoint, "confirm": confirm, "score": score(confirm["mean"]), "score_scale": scale}
        for level, (checkpoint, confirm) in chosen.items()
    }
