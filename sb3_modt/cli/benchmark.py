"""``sb3-modt benchmark SUITE``: run a suite (resumable), then render its tables, figures and attention maps.

sb3-modt benchmark quick                                  # benchmarks/suites/quick.yml -> results/quick/
sb3-modt benchmark mini --out benchmarks/results/mini     # resumes the committed study: finished runs are skipped
sb3-modt benchmark d4rl --backend ray --ray-address auto  # one Ray task per run on a cluster
sb3-modt benchmark mini --tables-only --out benchmarks/results/mini   # re-render from results.jsonl

The output folder defaults to ``results/<suite>`` under the working directory, so a fresh checkout trains
the suite; the committed results of the same suite (``benchmarks/results/<suite>/``) are printed after
the new table as the reference.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import signal
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from sb3_modt.benchmark.results import RESULTS_FILE, ResultsFile, machine_info, reuse_rows
from sb3_modt.benchmark.runner import BACKENDS, RayResourceError, plan_local, run_suite
from sb3_modt.benchmark.suite import SUITES_DIR, Suite, SuiteError, known_suites, load_suite

SESSIONS_FILE = "sessions.jsonl"
DEFAULT_OUT = Path("results")
# The results committed with a source checkout, shown as the reference for a new run of the same suite.
COMMITTED_RESULTS = SUITES_DIR.parent / "results"


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "suite", help=f"a suite file, or the name of a shipped one: {', '.join(known_suites()) or '(none found)'}"
    )
    parser.add_argument("--seeds", type=int, default=None, help="use seeds 0..N-1 instead of the suite's")
    parser.add_argument("--updates", type=int, default=None, help="gradient updates per run instead of the suite's")
    parser.add_argument(
        "--eval-episodes", type=int, default=None, help="evaluation episodes per run instead of the suite's"
    )
    parser.add_argument(
        "--datasets", nargs="+", default=None, metavar="NAME", help="run only these datasets of the suite"
    )
    parser.add_argument("--out", default=None, help="output folder (default: results/<suite>)")
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="local process pool or one Ray task per run"
    )
    parser.add_argument(
        "--ray-address", default=None, help="address of a running Ray cluster (default: start a local one)"
    )
    parser.add_argument(
        "--cpus-per-run", type=float, default=None, help="CPUs one Ray task asks for (default: the suite's resources)"
    )
    parser.add_argument(
        "--gpus-per-run", type=float, default=None, help="GPUs one Ray task asks for (default: the suite's resources)"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="parallel runs of the local backend (default: cores / threads)"
    )
    parser.add_argument("--threads", type=int, default=None, help="torch threads per run (default: cores / workers)")
    parser.add_argument("--no-ablations", action="store_true", help="run only the main table's runs")
    parser.add_argument(
        "--only",
        nargs="+",
        default=None,
        metavar="PART",
        help="run only these parts of the suite: main (the main table), ablation names and/or online (its online "
        "phase), e.g. --only balance",
    )
    parser.add_argument(
        "--tables-only", action="store_true", help="run nothing; render the tables from the results file"
    )
    parser.add_argument(
        "--reuse-from",
        nargs="+",
        default=None,
        metavar="RESULTS",
        help="other suites' result folders or files: their finished rows whose run key is pending here are "
        "copied in (labelled reused_from) instead of trained again",
    )
    parser.add_argument("--dry-run", action="store_true", help="list the pending runs and exit")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _suite(args: argparse.Namespace) -> tuple[Suite, list[str] | None]:
    """The suite with the command line's overrides, and the parts ``--only`` selects (None: all)."""
    suite = load_suite(args.suite).with_overrides(args.seeds, args.updates, args.eval_episodes, args.datasets)
    for key in ("cpus_per_run", "gpus_per_run"):
        value = getattr(args, key, None)
        if value is not None:
            if not value >= 0:
                raise SuiteError(f"--{key.replace('_', '-')}: must be >= 0, got {value:g}")
            suite.resources = {**suite.resources, key: float(value)}
    only = getattr(args, "only", None)
    if only is not None:
        if args.no_ablations:
            raise SuiteError("--only and --no-ablations: give one (--only main is --no-ablations)")
        suite.check_parts(only)
    return suite, only


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    # kill (SIGTERM) stops like Ctrl-C: the worker processes are ended with the harness.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        suite, only = _suite(args)
    except SuiteError as error:
        print(f"sb3-modt benchmark: {error}", file=sys.stderr)
        return 2
    out = Path(args.out or DEFAULT_OUT / suite.name)
    ablations = not args.no_ablations
    if args.dry_run:
        return _dry_run(suite, out, ablations, args, only)
    if getattr(args, "reuse_from", None):
        try:
            copied = reuse_rows(suite.runs(ablations, only), ResultsFile(out / RESULTS_FILE), args.reuse_from)
        except FileNotFoundError as error:
            print(f"sb3-modt benchmark: {error}", file=sys.stderr)
            return 2
        print(f"{suite.name}: {copied} row(s) reused from {', '.join(args.reuse_from)}")
    counts: dict[str, int] = {}
    if not args.tables_only:
        started = time.time()
        try:
            counts = run_suite(
                suite,
                out,
                args.backend,
                ablations,
                args.workers,
                args.threads,
                args.ray_address,
                not args.no_progress,
                only,
            )
        except KeyboardInterrupt:
            print("\nInterrupted: finished runs are kept; run the same command again to resume.", file=sys.stderr)
            return 130
        except RayResourceError as error:
            print(f"sb3-modt benchmark: {error}", file=sys.stderr)
            return 2
        finally:
            _log_session(out, suite, args, started, counts)
        print(
            f"{suite.name}: {counts.get('ok', 0)} run(s) finished, {counts.get('failed', 0)} failed, "
            f"{counts.get('skipped', 0)} already done, in {time.time() - started:.0f} s"
        )
    if not (out / RESULTS_FILE).is_file():
        print(f"sb3-modt benchmark: no results yet in {out / RESULTS_FILE}", file=sys.stderr)
        return 1
    if suite.attention is not None:
        attention_report(suite, out)
    from sb3_modt.benchmark.report import render_suite

    written = render_suite(suite, out)
    print(written["report.md"].read_text())
    reference = reference_table(suite, out)
    if reference:
        print(reference)
    print(f"Wrote {', '.join(sorted(written))} to {out}")
    return 1 if counts.get("failed") else 0


def reference_table(suite: Suite, out: Path, committed: Path | None = None) -> str | None:
    """The committed table of the same suite with where it was measured, when ``out`` is another folder."""
    reference = (committed or COMMITTED_RESULTS) / suite.name
    if not (reference / "table.md").is_file() or reference.resolve() == out.resolve():
        return None
    from sb3_modt.benchmark.tables import load_results, successful

    rows = successful(load_results(reference / RESULTS_FILE)) if (reference / RESULTS_FILE).is_file() else None
    where = ""
    if rows is not None and not rows.empty and "machine.cpu" in rows:
        machine = rows.iloc[-1]
        cores = machine.get("machine.cores")
        where = f", measured on {machine['machine.cpu']}" + (f" ({int(cores)} cores)" if cores == cores else "")
    return (
        f"## Reference: the committed results ({os.path.relpath(reference)}{where})\n\n"
        "The same suite, seeds and settings; a different machine or library version can differ within the seeds' "
        "spread.\n\n" + (reference / "table.md").read_text()
    )


def _dry_run(suite: Suite, out: Path, ablations: bool, args: argparse.Namespace, only: list[str] | None = None) -> int:
    from sb3_modt.benchmark.claims import RunClaim
    from sb3_modt.benchmark.results import ResultsFile, pending_runs

    runs = suite.runs(ablations, only)
    todo = pending_runs(runs, ResultsFile(out / RESULTS_FILE))
    for run in todo:
        holder = RunClaim(out, run).live_holder()
        held = f"  (in progress: {holder.get('host')} pid {holder.get('pid')})" if holder else ""
        online = f" online_steps={run.online.steps}" if run.online is not None else ""
        print(f"{run.key}  {run.run_id}  updates={run.updates} episodes={run.eval_episodes}{online}{held}")
    if args.backend == "ray":
        cpus, gpus = suite.resources["cpus_per_run"], suite.resources["gpus_per_run"]
        threads = args.threads or max(1, int(cpus))
        print(
            f"{len(todo)} of {len(runs)} run(s) pending; ray backend: one task per run, {cpus:g} CPU(s) and "
            f"{gpus:g} GPU(s) each, {threads} torch thread(s)"
        )
        return 0
    workers, threads = plan_local(len(todo), args.workers, args.threads)
    print(f"{len(todo)} of {len(runs)} run(s) pending; local backend: {workers} worker(s) x {threads} thread(s)")
    return 0


def _log_session(out: Path, suite: Suite, args: argparse.Namespace, started: float, counts: dict[str, int]) -> None:
    """One line per invocation in ``sessions.jsonl``: the command, the machine and the wall time."""
    out.mkdir(parents=True, exist_ok=True)
    entry = {
        "suite": suite.name,
        "command": "sb3-modt benchmark " + " ".join(shlex.quote(a) for a in sys.argv[2:])
        if len(sys.argv) > 2
        else str(vars(args)),
        "started_at": datetime.fromtimestamp(started, timezone.utc).isoformat(timespec="seconds"),
        "wall_time_s": round(time.time() - started, 1),
        "backend": args.backend,
        "niceness": os.nice(0),
        # Other jobs on the machine stretch the wall time: the load at the end says how busy it was.
        "load_average_1_5_15min": [round(load, 2) for load in os.getloadavg()],
        "counts": counts,
        # The torch threads of each run (this harness process's own count says nothing about them).
        "machine": machine_info(threads=_threads_per_run(suite, args, counts)),
    }
    with open(out / SESSIONS_FILE, "a") as handle:
        handle.write(json.dumps(entry) + "\n")


def _threads_per_run(suite: Suite, args: argparse.Namespace, counts: dict[str, int]) -> int:
    """What each run of this invocation was given: the local plan for its pending runs, or the Ray request."""
    if args.backend == "ray":
        return args.threads or max(1, int(suite.resources.get("cpus_per_run", 1.0)))
    pending = counts.get("total", 0) - counts.get("skipped", 0)
    return plan_local(max(pending, 1), args.workers, args.threads)[1]


def attention_report(suite: Suite, out: Path) -> Any:
    """Attention maps and per-block numbers of the suite's ``attention`` models, on the same contexts."""
    from sb3_modt.attention import compare_attention, load_model
    from sb3_modt.benchmark.tables import load_results, successful

    spec = suite.attention
    assert spec is not None
    rows = successful(load_results(out / RESULTS_FILE))
    if rows.empty or "model_path" not in rows:
        return None
    wanted = {run.key: run for run in suite.main_runs() if run.save_model}
    models = {}
    for algorithm in spec.algorithms:
        for key, run in wanted.items():
            match = rows[(rows["key"] == key) & rows["model_path"].notna()]
            if run.algorithm == algorithm and len(match) and Path(match.iloc[-1]["model_path"]).is_file():
                models[algorithm] = load_model(match.iloc[-1]["model_path"])
    if not models:
        return None
    dataset = next(d for d in suite.datasets if d.name == spec.dataset).load()
    return compare_attention(models, dataset, out, n_contexts=spec.contexts, seed=spec.seed)
