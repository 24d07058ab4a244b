"""The ``sb3-modt`` command line: one sub-command per task, each a module of this package (``sb3_modt.cli.train``,
``...enjoy``, ``...collect``, ``...datasets``, ``...benchmark``, ``...attention``, ``...export``) that parses
its flags and calls the library function doing the work.

Every sub-command module exposes ``configure_parser(parser)`` and ``main(args) -> int``; they are
imported only when their sub-command runs, so ``sb3-modt datasets`` does not pay for Ray or Matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sb3_modt import __version__

# sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("sb3_modt.cli.train", "train an algorithm from an rl-zoo-style config"),
    "enjoy": ("sb3_modt.cli.enjoy", "run a trained model in its environment"),
    "collect": ("sb3_modt.cli.collect", "collect a D4RL-style dataset on a Gymnasium env"),
    "datasets": ("sb3_modt.cli.datasets", "list the datasets available on this machine"),
    "benchmark": ("sb3_modt.cli.benchmark", "run a benchmark suite and render its tables"),
    "attention": ("sb3_modt.cli.attention", "draw the attention maps of a trained model"),
    "export": ("sb3_modt.cli.export", "export a trained model to ONNX, to run without PyTorch"),
}


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Each option's default in its help, where it has one and the help does not already say it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False, argparse.SUPPRESS) or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


# Commands that train, and so set the process-wide allocator policy (sb3_modt.common.allocator).
TRAINING_COMMANDS = ("train", "benchmark")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="sb3-modt",
        description="Multi-Objective Decision Transformers (MO-DT, MO-TRDT) and their baselines for "
        "Stable-Baselines3: offline RL from trajectory datasets.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((arg for arg in argv if not arg.startswith("-")), None)
    for name, (module_name, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.configure_parser(sub_parser)
            sub_parser.set_defaults(_main=module.main)
    args = parser.parse_args(argv)
    if args.command in TRAINING_COMMANDS:
        from sb3_modt.common.allocator import keep_freed_memory

        keep_freed_memory()  # for the whole process: training-sized buffers are reused, not faulted in afresh
    return int(args._main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
