"""The benchmark harness: suites (YAML), a resumable runner (local processes or Ray), tables and figures.

    from sb3_modt.benchmark import load_suite, run_suite, render_suite

    suite = load_suite("quick")
    run_suite(suite, "benchmarks/results/quick")
    render_suite(suite, "benchmarks/results/quick")

Ray, Matplotlib and rliable are imported only when used.
"""

from sb3_modt.benchmark.report import render_suite
from sb3_modt.benchmark.results import ResultsFile
from sb3_modt.benchmark.runner import run_one, run_suite
from sb3_modt.benchmark.statistics import aggregate_scores
from sb3_modt.benchmark.suite import Run, Suite, SuiteError, load_suite, parse_suite
from sb3_modt.benchmark.tables import load_results, score_table

__all__ = [
    "ResultsFile",
    "Run",
    "Suite",
    "SuiteError",
    "aggregate_scores",
    "load_results",
    "load_suite",
    "parse_suite",
    "render_suite",
    "run_one",
    "run_suite",
    "score_table",
]
