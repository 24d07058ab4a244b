"""``sb3-modt attention``: draw the attention maps of a trained model (the paper's Fig. 1-3)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sb3_modt.attention import _file_label, compare_attention, load_model, render_metrics_markdown


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", help="a model file saved by an sb3-modt transformer (DT, ODTO, MODT, MOTRDT)")
    parser.add_argument(
        "--dataset", required=True, help="dataset to take contexts from (a name for load_dataset or a path)"
    )
    parser.add_argument("--out", default="attention", help="output folder (default: ./attention)")
    parser.add_argument("--contexts", type=int, default=64, help="dataset windows to average over (default 64)")
    parser.add_argument(
        "--steps", type=int, default=None, help="steps per window (default: the model's context length)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the window choice")
    parser.add_argument("--name", default=None, help="label of the model in the figure and table (default: its class)")


def main(args: argparse.Namespace) -> int:
    from sb3_modt.data import DatasetError, load_dataset

    try:
        model = load_model(args.model)
        dataset = load_dataset(args.dataset)
    except (ValueError, DatasetError, FileNotFoundError) as error:
        print(f"sb3-modt attention: {error}", file=sys.stderr)
        return 1
    for what in ("observation", "action"):
        mine, theirs = getattr(model, f"{what}_space").shape, getattr(dataset, f"{what}_space").shape
        if mine != theirs:
            print(
                f"sb3-modt attention: --dataset {args.dataset}: {what} shape {theirs} is not the model's {mine}",
                file=sys.stderr,
            )
            return 1
    label = args.name or type(model).__name__
    table = compare_attention({label: model}, dataset, args.out, args.contexts, args.steps, args.seed)
    print(render_metrics_markdown(table))
    print(f"Wrote {Path(args.out) / f'attention_{_file_label(label)}.png'} and {Path(args.out) / 'attention.md'}")
    return 0
