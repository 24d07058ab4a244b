"""``sb3-modt enjoy``: rl-zoo's ``enjoy.py`` flags for the models ``sb3-modt train`` wrote
(:func:`sb3_modt.zoo.enjoy.enjoy`)."""

from __future__ import annotations

import argparse
import sys

from sb3_modt.zoo.config import ALGOS, ConfigError
from sb3_modt.zoo.enjoy import enjoy


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--algo", required=True, choices=sorted(ALGOS), help="algorithm")
    parser.add_argument("--dataset", required=True, help="dataset the model was trained on (its run folder name)")
    parser.add_argument("-f", "--folder", default="logs", help="log folder")
    parser.add_argument("--exp-id", type=int, default=0, help="run id (0: the latest run)")
    parser.add_argument("-n", "--n-timesteps", type=int, default=1000, help="env steps to run")
    parser.add_argument(
        "--env", default=None, help="env id (default: the run's config.yml, else the model's dataset env)"
    )
    parser.add_argument("--render", action="store_true", help="show the env (render_mode='human')")
    parser.add_argument(
        "--no-render", dest="render", action="store_false", help="do not show the env (rl-zoo's flag; the default here)"
    )
    parser.add_argument("--video", default=None, metavar="FILE", help="record offscreen frames to FILE (.mp4 or .gif)")
    parser.add_argument("--load-best", action="store_true", help="load best_model.zip")
    parser.add_argument("--load-checkpoint", type=int, default=None, metavar="N", help="load rl_model_<N>_steps.zip")
    parser.add_argument("--load-last-checkpoint", action="store_true", help="load the last checkpoint")
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the mode")
    parser.add_argument("--seed", type=int, default=0, help="seed of the env")
    parser.add_argument("--device", default="auto", help="torch device")


def main(args: argparse.Namespace) -> int:
    try:
        return enjoy(args)
    except (ConfigError, FileNotFoundError, ValueError) as error:
        print(f"sb3-modt enjoy: error: {error}", file=sys.stderr)
        return 2
