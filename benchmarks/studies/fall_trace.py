"""Trace a run's score against its gradient and head diagnostics, budget by budget (issue 30's falls).

Reads a suite's results file (default: ``benchmarks/results/fall30``) and prints, for each run, one line
per evaluated budget: the normalized score, the action objective's share of the shared-layer gradient,
per chosen parameter group the cosine of the action and auxiliary gradients and the action's share of
them, the return head's error (reward units), the state head's error and the action's sensitivity to a
10% higher return-to-go. Writes the same as ``trace.md`` beside the results (atomically).

    python benchmarks/studies/fall_trace.py
    python benchmarks/studies/fall_trace.py --out benchmarks/results/screen30 --groups embed_return block1.mlp
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_modt.benchmark import ResultsFile
from sb3_modt.benchmark.results import RESULTS_FILE
from sb3_modt.files import atomic_write_text


def _fmt(value: float | None, pattern: str = "{:.2f}") -> str:
    return "" if value is None else pattern.format(value)


def trace(rows: list[dict], groups: list[str]) -> str:
    header = ["updates", "score", "action share"]
    for group in groups:
        header += [f"cos {group}", f"action share {group}"]
    header += ["return error", "state error", "rtg sensitivity"]
    lines = []
    for row in sorted(rows, key=lambda r: r["run_id"]):
        lines += [f"### {row['run_id']}", "", "| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
        for entry in row.get("budget_scores", []):
            norms = entry.get("grad_norms") or {}
            total = sum(norms.values()) or None
            cells = [str(entry["updates"]), _fmt(entry["normalized_mean"], "{:.1f}")]
            cells.append(_fmt(norms.get("action_nll", 0.0) / total if total else None))
            for group in groups:
                measured = (entry.get("grad_groups") or {}).get(group, {})
                cells += [_fmt(measured.get("cos")), _fmt(measured.get("action_share"))]
            heads = entry.get("heads") or {}
            cells += [
                _fmt(heads.get("return_error"), "{:.1f}"),
                _fmt(heads.get("state_error"), "{:.3f}"),
                _fmt(heads.get("action_rtg_sensitivity"), "{:.4f}"),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/results/fall30", help="the suite's results folder")
    parser.add_argument("--groups", nargs="+", default=["embed_return", "embed_action", "block0.attn", "block1.mlp"])
    args = parser.parse_args(argv)
    folder = Path(args.out)
    rows = [row for row in ResultsFile(folder / RESULTS_FILE).rows() if row.get("status") == "ok"]
    if not rows:
        raise SystemExit(f"fall_trace.py: no finished runs in {folder / RESULTS_FILE}")
    text = trace(rows, args.groups)
    print(text)
    atomic_write_text(folder / "trace.md", text + "\n")


if __name__ == "__main__":
    main()
