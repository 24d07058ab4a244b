"""The ``sb3-modt collect`` command."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from sb3_modt.data.collect.behaviour import ALGOS, check_algo_fits, observation_packer
from sb3_modt.data.collect.collection import collect, default_prefix
from sb3_modt.data.collect.levels import LEVELS
from sb3_modt.data.collect.minari_export import export_minari


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--env",
        default="Hopper-v5",
        help="Gymnasium env id with a Box action space, or a Discrete / MultiDiscrete one with --algo ppo",
    )
    parser.add_argument("--level", default="medium", choices=(*LEVELS, "all"), help="D4RL level, or all of them")
    parser.add_argument("--steps", type=int, default=100_000, help="transitions per level")
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the behaviour-policy training, its evaluations and the collected episodes; one training "
        "run (<work dir>/<env>-<algo>-seed<seed>) serves every level of a seed",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="folder of the datasets (default: $SB3_MODT_DATA or ~/.cache/sb3-modt/datasets, where `sb3-modt "
        "datasets` and load_dataset(name) find them)",
    )
    parser.add_argument(
        "--algo", default="sac", choices=ALGOS, help="behaviour algorithm (D4RL used SAC; discrete actions: ppo)"
    )
    parser.add_argument("--train-steps", type=int, default=1_000_000, help="behaviour-policy training steps")
    parser.add_argument(
        "--medium-threshold", type=float, default=100.0 / 3.0, help="lowest D4RL-normalized eval of medium"
    )
    parser.add_argument(
        "--medium-max-threshold", type=float, default=70.0, help="highest D4RL-normalized eval of medium"
    )
    parser.add_argument(
        "--eval-freq", type=int, default=None, help="steps between checkpoints (default train-steps/40)"
    )
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per periodic evaluation")
    parser.add_argument("--confirm-episodes", type=int, default=30, help="episodes of the confirming evaluation")
    parser.add_argument("--n-envs", type=int, default=None, help="training envs (PPO 8, SAC/TD3 1)")
    parser.add_argument(
        "--algo-kwargs", type=json.loads, default=None, help="JSON constructor arguments, e.g. '{\"n_steps\": 512}'"
    )
    parser.add_argument("--prefix", default=None, help="file-name prefix (default from the env id)")
    parser.add_argument("--suffix", default="", help="file-name suffix, e.g. -mini")
    parser.add_argument("--work-dir", default="collect_work", help="resumable training runs live here")
    parser.add_argument("--overwrite", action="store_true", help="remake datasets that already exist")
    parser.add_argument("--note", default=None, help="free-text note written in each dataset card")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument(
        "--minari", action="store_true", help="also write each level as a Minari dataset (sb3-modt/<prefix>/<level>-v0)"
    )


def _check_env(env_id: str, algo: str) -> None:
    """Refuse, before anything is trained, an env id Gymnasium does not know or an action space the behaviour
    algorithm cannot act in (discrete actions: PPO only)."""
    import gymnasium as gym

    try:
        env = gym.make(env_id)
    except gym.error.Error as error:
        raise ValueError(f"--env: {error}") from None
    try:
        check_algo_fits(algo, env_id, env.action_space)
        observation_packer(env_id, env.observation_space)  # a Text entry (MiniGrid's mission) is refused here
    except ValueError as error:
        raise ValueError(f"--env: {error}") from None
    finally:
        env.close()


def main(args: argparse.Namespace) -> int:
    """Collect the chosen levels. The command runs PyTorch on one thread: the behaviour policies are small
    MLPs that gain nothing from more, collections share a machine side by side, and the thread count is part
    of what makes a run reproducible (it changes the order of floating-point sums). An expected error (a
    bad env id, a level band no checkpoint reaches) ends it with one ``sb3-modt collect: error:`` line."""
    try:
        return _collect(args)
    except (ValueError, OSError) as error:
        print(f"sb3-modt collect: error: {error}", file=sys.stderr)
        return 2


def _collect(args: argparse.Namespace) -> int:
    import torch

    from sb3_modt.data.registry import cache_dir

    _check_env(args.env, args.algo)
    torch.set_num_threads(1)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    levels = LEVELS if args.level == "all" else (args.level,)
    out = args.out if args.out is not None else cache_dir()
    for level in levels:
        path = collect(
            args.env,
            level,
            steps=args.steps,
            seed=args.seed,
            out=out,
            algo=args.algo,
            train_steps=args.train_steps,
            medium_threshold=args.medium_threshold,
            medium_max_threshold=args.medium_max_threshold,
            work_dir=args.work_dir,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
            confirm_episodes=args.confirm_episodes,
            n_envs=args.n_envs,
            algo_kwargs=args.algo_kwargs,
            prefix=args.prefix,
            suffix=args.suffix,
            progress=not args.no_progress,
            overwrite=args.overwrite,
            note=args.note,
        )
        card = json.loads(path.read_text())
        normalized = card.get("d4rl_normalized_return_mean")
        print(
            f"{card['name']}: {card['n_transitions']} transitions, {card['n_episodes']} episodes, "
            f"return {card['return_mean']:.1f} ± {card['return_std']:.1f}"
            + (f", D4RL-normalized {normalized:.1f}" if normalized is not None else "")
            + f" -> {path}"
        )
        if args.minari:
            prefix = args.prefix or default_prefix(args.env)
            minari_id = f"sb3-modt/{prefix}/{level}{args.suffix}-v0"
            print(f"minari: {export_minari(path, minari_id, overwrite=args.overwrite)}")
    return 0
