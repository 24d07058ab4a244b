"""The benchmark scripts keep running: miniature runs of perf.py, return_probe.py, kernel_timings.py,
precision_speed.py."""

from __future__ import annotations

import importlib.util
import pathlib
import subprocess
import sys

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "performance" / "perf.py"


@pytest.fixture(scope="module")
def perf():
    spec = importlib.util.spec_from_file_location("perf_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["perf_script"] = module  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("perf_script", None)


def test_miniature_run_reports_every_section(perf, tmp_path) -> None:
    output = tmp_path / "report.md"
    perf.main([
        "--threads", "1", "--embed-dim", "16", "--n-layer", "1", "--n-head", "2", "--context-len", "4",
        "--batch-size", "8", "--warmup", "1", "--repeats", "2", "--predict-calls", "3", "--eval-steps", "5",
        "--no-memory", "--no-reference", "--matmul-size", "128", "--output", str(output),
    ])  # fmt: skip
    report = output.read_text()
    for heading in ("Training update", "Where an update's time goes", "predict()", "Sampler", "Hopper-v5 evaluation"):
        assert heading in report
    for precision in ("fp32", "bf16"):
        for name in ("MODT", "MOTRDT", "DT"):
            assert f"| {precision} | {name} |" in report
    rows = [line for line in report.splitlines() if line.startswith("| fp32 | MODT | 16 |")]
    assert len(rows) == 1  # predict with 16 envs
    assert not list(tmp_path.glob("*.tmp"))


def test_flop_count_grows_with_the_tokens_per_step(perf) -> None:
    args = perf.Args()
    three, four = perf.update_flops(args, 3, 1), perf.update_flops(args, 4, 1)
    assert 1.3 < four / three < 1.4  # 4/3 more tokens, attention quadratic in them
    assert 2.5e11 < three < 3.5e11  # ~301 GFLOP at the paper's size


def test_return_probe_reports_the_fit_and_one_row_per_prompt(capsys) -> None:
    spec = importlib.util.spec_from_file_location("return_probe", SCRIPT.parents[1] / "studies" / "return_probe.py")
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    for algorithm in ("MODT", "MOTRDT"):
        probe.main(["--algorithm", algorithm, "--dataset", "hopper-medium-mini", "--updates", "3", "--prompts",
                    "100,3000", "--episodes", "2"])  # fmt: skip
        out = capsys.readouterr().out
        assert out.startswith(f"{algorithm}, hopper-medium-mini, 3 updates") and "slope of ĝ_{t+1} on g_t" in out
        rows = [line for line in out.splitlines() if line.startswith("| 100 |") or line.startswith("| 3,000 |")]
        scores, aimed = rows[:2], rows[2:]  # a row per prompt in each table: scores, then the aimed return
        assert len(scores) == 2 and all(line.count("|") == 7 for line in scores)
        assert len(aimed) == 2 and all(line.count("|") == 2 + len(probe.TRACE_STEPS) for line in aimed)
        # after 3 updates Hopper falls within a few dozen steps: the trace starts at step 1 and stops for good
        # once every episode has ended
        for line in aimed:
            filled = [bool(c.strip()) for c in line.strip("|").split("|")[1:]]
            assert filled[0] and not filled[-1] and filled == sorted(filled, reverse=True)


def test_kernel_measurements_print_every_section(capsys) -> None:
    spec = importlib.util.spec_from_file_location("kernel_timings", SCRIPT.parent / "kernel_timings.py")
    kernels = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(kernels)
    kernels.main(["--quick"])
    out = capsys.readouterr().out
    for title in ("1. Linear 256 -> 1024", "2. Training attention", "3. Dropout mask"):
        assert title in out
    assert sum(line.startswith("| ") and line[2].isdigit() for line in out.splitlines()) >= 7  # the row counts


@pytest.mark.skipif(importlib.util.find_spec("transformers") is None, reason="needs transformers (the bench extra)")
def test_script_runs_against_the_reference(tmp_path) -> None:
    """As users run it: ``python benchmarks/performance/perf.py`` puts benchmarks/ first on sys.path, so a script
    there named like a module the reference imports (once: kernels.py) breaks it."""
    output = tmp_path / "report.md"
    subprocess.run(
        [sys.executable, str(SCRIPT), "--threads", "1", "--embed-dim", "16", "--n-layer", "1", "--n-head", "2",
         "--context-len", "4", "--batch-size", "8", "--warmup", "1", "--repeats", "2", "--predict-calls", "2",
         "--predict-envs", "1", "--eval-steps", "0", "--no-memory", "--algorithms", "MODT", "--matmul-size", "128",
         "--output", str(output)],
        check=True, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    report = output.read_text()
    for precision in ("fp32", "bf16"):
        reference = next(line for line in report.splitlines() if line.startswith(f"| {precision} | reference |"))
        ours = next(line for line in report.splitlines() if line.startswith(f"| {precision} | MODT | "))
        assert float(ours.split("|")[5]) > 0  # ours / reference, from a timed reference
        assert float(reference.split("|")[3].replace(",", "")) > 0
        split = [line for line in report.splitlines() if line.startswith(f"| {precision} | MODT |") and "->" in line]
        assert len(split) == 1  # the replayed split, with the target budget


def test_flop_count_drops_when_the_loss_reads_fewer_tokens(perf) -> None:
    args = perf.Args()
    full, one = perf.update_flops(args, 3, 3), perf.update_flops(args, 3, 3, read_per_step=1)
    assert perf.update_flops(args, 3, 3, read_per_step=3) == full
    assert 0.85 < one / full < 0.9  # DT: the last of 4 blocks runs its query side on 1 token of 3


def test_precision_speed_times_both_precisions_at_a_suites_settings(capsys) -> None:
    spec = importlib.util.spec_from_file_location("precision_speed", SCRIPT.parent / "precision_speed.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    script.main(["tiny", "--algorithm", "MO-TRDT", "--updates", "2", "--blocks", "1"])
    out = capsys.readouterr().out
    assert out.startswith("hopper-medium-mini/MO-TRDT/default/seed0 at tiny's settings")
    fp32, bf16 = (float(out.split(f"{p} ")[1].split(" ms")[0]) for p in ("fp32", "bf16"))
    assert fp32 > 0 and bf16 > 0
    with pytest.raises(SystemExit, match="no run of 'MO-DT'"):
        script.main(["tiny", "--algorithm", "MO-DT"])
