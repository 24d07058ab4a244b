"""``sb3-modt enjoy``: rl-zoo's ``enjoy.py`` for the models ``sb3-modt train`` wrote.

Loads ``logs/<algo>/<dataset>_<run id>/<dataset>.zip`` (the latest run, or ``--exp-id``; or
``best_model.zip`` / a checkpoint), runs it for ``-n`` env steps in the env its config names, and
prints each episode's return and D4RL-normalized score. ``--render`` opens MuJoCo's window;
``--video out.mp4`` (or ``.gif``) records offscreen frames instead, where the env can render them
(MuJoCo needs an OpenGL backend: without a display, ``MUJOCO_GL=egl`` is used unless set).
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

from sb3_modt.common.offline_algorithm import OfflineAlgorithm
from sb3_modt.data.scores import normalized_score
from sb3_modt.envs import is_registered
from sb3_modt.zoo.config import ALGOS
from sb3_modt.zoo.train import latest_run_id, run_name


def find_model(
    folder: str | os.PathLike[str],
    algo: str,
    dataset: str,
    exp_id: int = 0,
    load_best: bool = False,
    load_checkpoint: int | None = None,
    load_last_checkpoint: bool = False,
) -> tuple[Path, Path]:
    """``(model file, run folder)`` as rl-zoo's ``get_model_path`` finds them."""
    name = run_name(dataset)
    log_path = Path(folder) / algo
    if exp_id == 0:
        exp_id = latest_run_id(log_path, name)
        if exp_id == 0:
            raise FileNotFoundError(
                f"no run of {algo} on {dataset!r} in {log_path} (expected {log_path}/{name}_<run id>/)"
            )
    run_path = log_path / f"{name}_{exp_id}"
    if not run_path.is_dir():
        raise FileNotFoundError(f"{run_path}: no such run folder")
    if load_best:
        model_path = run_path / "best_model.zip"
    elif load_checkpoint is not None:
        model_path = run_path / f"rl_model_{load_checkpoint}_steps.zip"
    elif load_last_checkpoint:
        checkpoints = sorted(run_path.glob("rl_model_*_steps.zip"), key=lambda path: int(path.stem.split("_")[-2]))
        if not checkpoints:
            raise FileNotFoundError(f"{run_path}: no checkpoint (rl_model_<N>_steps.zip)")
        model_path = checkpoints[-1]
    else:
        model_path = run_path / f"{name}.zip"
    if not model_path.is_file():
        raise FileNotFoundError(f"{model_path}: no such model file")
    return model_path, run_path


def _env_of_run(run_path: Path, dataset: str, model: OfflineAlgorithm) -> str:
    config = run_path / run_name(dataset) / "config.yml"
    if config.is_file():
        env_id = (yaml.safe_load(config.read_text()) or {}).get("env")
        if env_id:
            return str(env_id)
    if model.env_id is None:
        raise ValueError(f"{run_path}: neither config.yml nor the model names an env; pass --env")
    return model.env_id


def _check_env(env_id: str, model: OfflineAlgorithm, model_path: Path, where: str) -> None:
    """A registered Gymnasium id, or an error naming it (and the closest registered ids)."""
    if is_registered(env_id):  # a "module:Env-vN" id too (the shipped MiniGrid data's)
        return
    close = difflib.get_close_matches(env_id, list(gym.envs.registry), n=3)
    hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
    trained = f" (the model was trained for {model.env_id})" if model.env_id else ""
    raise ValueError(f"{where}: {env_id!r} is not a registered Gymnasium env{hint}{trained}")


def _check_spaces(env: gym.Env, env_id: str, model: OfflineAlgorithm, model_path: Path) -> None:
    """The model acts in ``env`` only when their observation and action shapes agree: say which differ."""
    problems = [
        f"{what} shape {tuple(theirs.shape or ())} vs the model's {tuple(mine.shape or ())}"
        for what, mine, theirs in (
            ("observation", model.observation_space, env.observation_space),
            ("action", model.action_space, env.action_space),
        )
        if tuple(mine.shape or ()) != tuple(theirs.shape or ())
    ]
    if problems:
        trained = f", trained for {model.env_id}" if model.env_id else ""
        dataset = (model.dataset_info or {}).get("name")
        on = f" on {dataset!r}" if dataset else ""
        raise ValueError(
            f"--env {env_id}: the model {model_path}{on}{trained} does not fit this env ({'; '.join(problems)})"
        )


def _normalized(model: OfflineAlgorithm, env_id: str, returns: list[float]) -> np.ndarray | None:
    info = model.dataset_info or {}
    try:
        if info.get("ref_min_score") is not None and info.get("ref_max_score") is not None:
            return np.asarray(normalized_score(env_id, returns, info["ref_min_score"], info["ref_max_score"]))
        return np.asarray(normalized_score(env_id, returns))
    except ValueError:
        return None


def enjoy(args: argparse.Namespace) -> int:
    """Run a trained model as ``sb3-modt enjoy`` does; returns the exit status."""
    model_path, run_path = find_model(
        args.folder,
        args.algo,
        args.dataset,
        args.exp_id,
        args.load_best,
        args.load_checkpoint,
        args.load_last_checkpoint,
    )
    print(f"Loading {model_path}")
    model = ALGOS[args.algo].load(model_path, device=args.device)
    env_id = args.env or _env_of_run(run_path, args.dataset, model)
    if args.video and "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"  # headless offscreen rendering; read when MuJoCo is first imported
    render_mode = "rgb_array" if args.video else ("human" if args.render else None)
    _check_env(env_id, model, model_path, "--env" if args.env else f"{run_path}'s config")
    env = gym.make(env_id, render_mode=render_mode)
    try:
        _check_spaces(env, env_id, model, model_path)
    except ValueError:
        env.close()
        raise
    frames: list[Any] = []
    try:
        observation, _ = env.reset(seed=args.seed)
        if args.video:
            try:
                frames.append(env.render())
            except Exception as error:  # each GL backend fails in its own way
                print(
                    f"sb3-modt enjoy: error: {env_id} cannot render offscreen here ({type(error).__name__}: {error}); "
                    "set MUJOCO_GL=egl or MUJOCO_GL=osmesa",
                    file=sys.stderr,
                )
                return 1
        returns, lengths = _run(model, env, env_id, observation, args, frames)
    finally:
        env.close()
    _report(model, env_id, returns, lengths)
    if args.video:
        _write_video(args.video, frames, env.metadata.get("render_fps", 30))
    return 0


def _run(
    model: OfflineAlgorithm, env: gym.Env, env_id: str, observation: Any, args: argparse.Namespace, frames: list[Any]
) -> tuple[list[float], list[int]]:
    state, episode_start, reward = None, True, 0.0
    returns: list[float] = []
    lengths: list[int] = []
    episode_return, episode_length = 0.0, 0
    for _ in range(args.n_timesteps):
        action, state = model.predict(  # type: ignore[call-arg]  # the transformers' predict takes the reward
            observation,
            state=state,
            episode_start=np.array([episode_start]),
            deterministic=not args.stochastic,
            reward=np.array([reward]),
        )
        observation, step_reward, terminated, truncated, _ = env.step(action)
        reward = float(step_reward)
        if args.video:
            frames.append(env.render())
        episode_return += float(reward)
        episode_length += 1
        episode_start = False
        if terminated or truncated:
            returns.append(episode_return)
            lengths.append(episode_length)
            score = _normalized(model, env_id, [episode_return])
            print(
                f"Episode {len(returns)}: return {episode_return:.2f}, length {episode_length}"
                + (f", normalized score {float(score[0]):.2f}" if score is not None else "")
            )
            observation, _ = env.reset()
            episode_start, reward = True, 0.0
            episode_return, episode_length = 0.0, 0
    if episode_length:
        print(f"(the last episode was cut off after {episode_length} steps, return {episode_return:.2f}; not counted)")
    return returns, lengths


def _report(model: OfflineAlgorithm, env_id: str, returns: list[float], lengths: list[int]) -> None:
    if not returns:
        print("No episode finished; run more steps with -n.")
        return
    scores = _normalized(model, env_id, returns)
    line = (
        f"{len(returns)} episode(s) on {env_id}: return {np.mean(returns):.2f} +/- {np.std(returns):.2f}, "
        f"length {np.mean(lengths):.0f}"
    )
    if scores is not None:
        line += (
            f", normalized score {np.mean(scores):.2f} +/- {np.std(scores):.2f} "
            "(D4RL references; approximate on Gymnasium v5 envs)"
        )
    print(line)


def _write_video(path: str, frames: list[Any], fps: int) -> None:
    import imageio.v2 as imageio

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        if target.suffix == ".gif":
            imageio.mimsave(target, frames, duration=1000 / fps)
        else:
            imageio.mimsave(target, frames, fps=fps)
    except (ImportError, ValueError, RuntimeError) as error:
        raise ValueError(
            f"--video {path}: cannot write the video ({error}); for .mp4 install imageio-ffmpeg, or write a .gif"
        ) from error
    print(f"Video of {len(frames)} frames written to {target}")
