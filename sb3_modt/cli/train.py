"""``sb3-modt train``: rl-zoo's ``train.py`` flags for the offline algorithms (:func:`sb3_modt.zoo.train.train`)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sb3_modt.data.sources import DatasetError
from sb3_modt.zoo.config import ALGOS, ConfigError, parse_override
from sb3_modt.zoo.train import train


class _StoreParams(argparse.Action):
    """rl-zoo's ``StoreDict``: ``-params key:value ...`` into a dict (values read by :func:`parse_override`)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        params = dict(getattr(namespace, self.dest) or {})
        for item in values:
            try:
                key, value = parse_override(item)
            except ConfigError as error:
                parser.error(str(error))
            params[key] = value
        setattr(namespace, self.dest, params)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {value}")
    return value


def _count(unit: str) -> Any:
    """An argparse type for a whole number of ``unit`` >= 0."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number of {unit}, got {text!r}") from None
        if value < 0:
            raise argparse.ArgumentTypeError(f"expected a number of {unit} >= 0, got {value}")
        return value

    return parse


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--algo", required=True, choices=sorted(ALGOS), help="algorithm (bc10 is 10%%BC)")
    parser.add_argument(
        "--dataset", required=True, help="dataset name or path (see `sb3-modt datasets`); also the config entry"
    )
    parser.add_argument(
        "--env",
        default=None,
        metavar="ENV_ID",
        help="Gymnasium id of the evaluation env (rl-zoo's --env), over the config entry's env; same as -params env:ID",
    )
    parser.add_argument(
        "-conf", "--conf-file", default=None, help="YAML hyperparameter file (default: zoo_configs/<algo>.yml)"
    )
    parser.add_argument(
        "-n",
        "--n-timesteps",
        type=_count("updates"),
        default=None,
        help="gradient updates, instead of the config's n_timesteps (0 with -i: only the online phase)",
    )
    online = parser.add_argument_group("online fine-tuning (ODT-O, MO-DT, MO-TRDT; counted in env steps)")
    online.add_argument(
        "--online-steps",
        type=_count("env steps"),
        default=None,
        help="env steps of online fine-tuning after the offline updates, instead of the config's online_timesteps",
    )
    online.add_argument("--online-n-envs", type=_positive_int, default=1, help="envs the rollouts run in")
    online.add_argument(
        "--online-eval-freq", type=int, default=10_000, help="evaluate every n env steps and after the last"
    )
    online.add_argument(
        "--online-save-freq", type=int, default=-1, help="checkpoint (with the buffer) every n env steps"
    )
    online.add_argument(
        "--save-replay-buffer", action="store_true", help="save the trajectory buffer at the end (replay_buffer.pkl)"
    )
    parser.add_argument(
        "--seed", type=int, default=-1, help="random seed (negative: a random one, recorded in args.yml)"
    )
    parser.add_argument(
        "--eval-freq", type=int, default=25_000, help="evaluate every n updates and after the last (negative: never)"
    )
    parser.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation")
    parser.add_argument("--n-eval-envs", type=int, default=1, help="envs the evaluation episodes are spread over")
    parser.add_argument("--save-freq", type=int, default=-1, help="save a checkpoint every n updates (negative: never)")
    parser.add_argument(
        "-params",
        "--hyperparams",
        nargs="+",
        action=_StoreParams,
        default=None,
        metavar="KEY:VALUE",
        help='overwrite hyperparameters, e.g. learning_rate:lin_1e-4 batch_size:64 policy_kwargs:"dict(embed_dim=64)"',
    )
    parser.add_argument("-tb", "--tensorboard-log", default="", help="tensorboard log folder")
    parser.add_argument("-f", "--log-folder", default="logs", help="log folder")
    parser.add_argument("--device", default="auto", help="torch device (cpu, cuda, auto)")
    parser.add_argument("-P", "--progress", action="store_true", help="show a progress bar over updates")
    parser.add_argument("-i", "--trained-agent", default="", help="path to a model .zip to continue training")
    parser.add_argument(
        "--log-interval", type=int, default=-1, help="updates between logger dumps (-1: default, -2: none)"
    )
    parser.add_argument("--num-threads", type=int, default=-1, help="torch threads (-1: torch's default)")
    parser.add_argument("--verbose", type=int, default=1, help="0: quiet, 1: training information")
    parser.add_argument("-uuid", "--uuid", action="store_true", help="add a unique id to the run folder")


def main(args: argparse.Namespace) -> int:
    try:
        train(args)
    except (ConfigError, DatasetError, FileNotFoundError) as error:
        print(f"sb3-modt train: error: {error}", file=sys.stderr)
        return 2
    return 0
