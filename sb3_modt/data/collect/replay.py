"""Replay extraction and thinning: the ``medium-replay`` level from the transitions a training run recorded."""

from __future__ import annotations

import numpy as np

from sb3_modt.data.collect.behaviour import _TrainingRun
from sb3_modt.data.storage import episode_ends


def replay_transitions(run: _TrainingRun, up_to_step: int) -> dict[str, np.ndarray]:
    """Every transition recorded during training up to a checkpoint, as episodes ordered by their end.

    Episodes still running at a resume point or at ``up_to_step`` were cut off there: they end with
    ``timeouts`` (the flag of every non-terminal episode end), so no transition is left out.
    """
    chunks = [c for c in run.checkpoints if c["step"] <= up_to_step]
    if not chunks or chunks[-1]["step"] != up_to_step:
        raise ValueError(f"{run.dir}: no checkpoint at step {up_to_step}")
    segments: list[tuple[int, int, dict[str, np.ndarray]]] = []  # (end time, env, episode arrays)
    open_episodes: dict[int, dict[str, list[np.ndarray]]] = {}
    clock = 0
    for entry in chunks:
        with np.load(run.dir / entry["transitions"]) as archive:
            chunk = {key: archive[key] for key in archive.files}
        if entry.get("resumed_before"):
            segments += _close_cut_episodes(open_episodes, clock)
            open_episodes = {}
        length, n_envs = chunk["rewards"].shape
        done = chunk["terminated"] | chunk["truncated"]
        terminal_rows = iter(chunk["terminal_observations"])
        terminal_of = {}
        for t, env_index in zip(*np.nonzero(done)):
            terminal_of[(int(t), int(env_index))] = next(terminal_rows)
        for env_index in range(n_envs):
            obs = chunk["observations"][:, env_index]
            following = np.concatenate([obs[1:], chunk["next_observations_last"][env_index][None]])
            for (t, e), terminal_obs in terminal_of.items():
                if e == env_index:
                    following[t] = terminal_obs
            ends = np.flatnonzero(done[:, env_index]) + 1
            start = 0
            for end in [int(e) for e in ends] + ([length] if not len(ends) or ends[-1] != length else []):
                piece = {
                    "observations": [obs[start:end]],
                    "actions": [chunk["actions"][start:end, env_index]],
                    "rewards": [chunk["rewards"][start:end, env_index]],
                    "terminals": [chunk["terminated"][start:end, env_index].copy()],
                    "timeouts": [chunk["truncated"][start:end, env_index].copy()],
                    "next_observations": [following[start:end]],
                }
                episode = open_episodes.setdefault(env_index, {key: [] for key in piece})
                for key, value in piece.items():
                    episode[key].extend(value)
                if done[end - 1, env_index]:
                    segments.append((clock + end, env_index, {k: np.concatenate(v) for k, v in episode.items()}))
                    del open_episodes[env_index]
                start = end
        clock += length
    segments += _close_cut_episodes(open_episodes, clock)
    segments.sort(key=lambda item: (item[0], item[1]))
    return {key: np.concatenate([episode[key] for _, _, episode in segments]) for key in segments[0][2]}


def _close_cut_episodes(
    open_episodes: dict[int, dict[str, list[np.ndarray]]], clock: int
) -> list[tuple[int, int, dict[str, np.ndarray]]]:
    closed = []
    for env_index, episode in open_episodes.items():
        arrays = {key: np.concatenate(value) for key, value in episode.items()}
        arrays["timeouts"][-1] = True  # cut off by an interruption or by the checkpoint
        closed.append((clock, env_index, arrays))
    return closed


def thin_episodes(arrays: dict[str, np.ndarray], max_steps: int) -> tuple[dict[str, np.ndarray], int]:
    """Keep whole episodes evenly spread in time so that about ``max_steps`` transitions remain."""
    total = len(arrays["rewards"])
    if total <= max_steps:
        return arrays, len(episode_ends_of(arrays))
    ends = episode_ends_of(arrays)
    starts = np.concatenate([[0], ends[:-1]])
    ratio, target, kept, rows = max_steps / total, 0.0, 0, []
    for start, end in zip(starts, ends):
        target += (end - start) * ratio
        if kept + (end - start) / 2 <= target:
            rows.append(np.arange(start, end))
            kept += end - start
    index = np.concatenate(rows)
    return {key: value[index] for key, value in arrays.items()}, len(rows)


def episode_ends_of(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """Exclusive end index of each episode of flat arrays (:func:`sb3_modt.data.storage.episode_ends`)."""
    return episode_ends(arrays["terminals"], arrays["timeouts"])
