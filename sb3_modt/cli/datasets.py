"""``sb3-modt datasets``: list the datasets this machine has, or summarize one."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sb3_modt.data.registry import SOURCES, DatasetInfo, list_datasets, searched_folders


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", help="load this dataset and print its summary instead of the list")
    parser.add_argument("--source", choices=SOURCES, action="append", help="list only this source (repeatable)")


def format_table(datasets: Sequence[DatasetInfo]) -> str:
    """A plain-text table of name, source, size, transitions and path."""
    rows = [("NAME", "SOURCE", "SIZE", "TRANSITIONS", "PATH")]
    rows += [
        (info.name, info.source, info.size, "" if info.transitions is None else str(info.transitions), str(info.path))
        for info in datasets
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(row, widths)) + "  " + row[-1] for row in rows)


def main(args: argparse.Namespace) -> int:
    if args.name:
        import pandas as pd

        from sb3_modt.data import DatasetError, load_dataset

        try:
            summary = load_dataset(args.name).describe()
        except (DatasetError, ImportError) as error:
            print(f"sb3-modt datasets: {error}", file=sys.stderr)
            return 1
        with pd.option_context("display.max_columns", None, "display.width", 200):
            print(summary.T.to_string())
        return 0
    sources = tuple(args.source or SOURCES)
    datasets = list_datasets(sources)
    print(format_table(datasets) if datasets else "No datasets found.")
    print(f"\nSearched {searched_folders(sources)}")
    return 0
