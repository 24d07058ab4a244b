"""Running a suite: one process (or Ray task) per run, one results row per run, resumable.

- :func:`run_one` trains a run for its budget, evaluates the final policy over many episodes with
  :func:`sb3_modt.evaluation.evaluate` (vectorized envs, batched predict) and returns its row; an
  exception becomes a row with ``status: failed`` and the error, so one bad run never stops the rest.
- the rows go to the results file (:mod:`sb3_modt.benchmark.results`), and a run in progress is saved and
  claimed (:mod:`sb3_modt.benchmark.claims`) so that a stopped suite resumes it and several harnesses
  can share one output folder;
- :func:`run_suite` executes the pending runs with the ``local`` backend (a process pool sized to the
  cores, torch threads per run set accordingly) or the ``ray`` backend (one task per run with the
  suite's CPU/GPU resources).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
import traceback
from collections.abc import Callable, Collection, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from sb3_modt.benchmark.claims import RunCheckpoint, RunClaim, model_path
from sb3_modt.benchmark.online import OFFLINE_PREFIX, finetune_run
from sb3_modt.benchmark.phase import budget_callback
from sb3_modt.benchmark.results import RESULTS_FILE, ResultsFile, machine_info, pending_runs
from sb3_modt.benchmark.suite import ONLINE, Run, Suite, algorithm_classes, default_policy

logger = logging.getLogger(__name__)

BACKENDS = ("local", "ray")
# Updates between two saves of a run in progress: MO-TRDT at mini9's size saves in 114 ms, 0.12% of the
# time of 500 updates (2-core AMD EPYC, shared with two benchmark jobs).
CHECKPOINT_EVERY = 500

# Datasets already loaded in this process, by identity: a worker serves many runs of the same dataset.
_DATASETS: dict[str, Any] = {}


# ---------------------------------------------------------------------------------------------- results file
# ---------------------------------------------------------------------------------------------- one run
def _load_dataset(run: Run) -> Any:
    identity = json.dumps(run.dataset.identity(), sort_keys=True, default=str)
    if identity not in _DATASETS:
        _DATASETS[identity] = run.dataset.load()
    return _DATASETS[identity]


def _evaluation_fields(result: Any) -> dict[str, Any]:
    """The row fields of one evaluation (:class:`sb3_modt.evaluation.EvaluationResult`)."""
    normalized = result.normalized
    return {
        "return_mean": result.mean_return,
        "return_std": result.std_return,
        "normalized_mean": result.mean_normalized,
        "normalized_std": float("nan") if normalized is None else float(normalized.std()),
        "episode_length_mean": float(result.lengths.mean()),
        "eval_time_s": result.wall_time,
        "eval_steps_per_s": result.steps_per_second,
    }


def _training_callback(
    run: Run,
    evaluate_model: Callable[[Any], dict[str, Any]],
    checkpoint: RunCheckpoint | None,
    resumed: dict[str, Any] | None,
    spent: Callable[[], dict[str, Any]],
) -> Any:
    """The offline phase's callback (:func:`~sb3_modt.benchmark.phase.budget_callback`): it evaluates the model
    after each of ``run.budgets`` updates, inside one ``learn``, saves it to ``checkpoint`` every
    :data:`CHECKPOINT_EVERY` updates and at each budget but the last, and counts the training time without
    those pauses.

    Training draws its dropout from the model's own random state and the evaluation envs are seeded,
    so the scores at the last budget are those of a run without the earlier evaluations. ``spent()``
    adds the run's wall and CPU seconds so far to a checkpoint's state; ``resumed`` is such a state.
    """
    resumed = resumed or {}
    return budget_callback(
        run.run_id, "updates", run.updates, run.budgets, evaluate_model, checkpoint, CHECKPOINT_EVERY,
        lambda scores, train_time_s: {"scores": scores, "train_time_s": train_time_s, **spent()}, logger,
        scores=resumed.get("scores", []), train_time_s=resumed.get("train_time_s", 0.0),
        progress_every_s=PROGRESS_EVERY_S,
    )  # fmt: skip


def _learn_offline(
    run: Run,
    model: Any,
    evaluate_model: Callable[[Any], dict[str, Any]],
    checkpoint: RunCheckpoint | None,
    resumed: dict[str, Any] | None,
    spent: Callable[[], dict[str, Any]],
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The offline phase: ``run.updates`` updates (from ``resumed``, a saved state, where there is one), the
    budgets evaluated on the way; returns the row's training fields (``budget_scores``, ``train_time_s``,
    ``updates_per_s``) and the final policy's evaluation."""
    callback = _training_callback(run, evaluate_model, checkpoint, resumed, spent)
    if resumed is None:
        model.learn(run.updates, callback=callback)
    else:
        model.learn(run.updates - model.num_timesteps, callback=callback, reset_num_timesteps=False)
    fields: dict[str, Any] = {}
    if run.budgets:
        fields["budget_scores"] = callback.scores
        final = dict(callback.scores[-1])
        fields["train_time_s"] = final.pop("train_time_s")
        final.pop("updates")
    else:
        fields["train_time_s"] = callback.train_time_s
        final = evaluate_model(model)
    fields["updates_per_s"] = run.updates / max(fields["train_time_s"], 1e-9)
    return fields, final


def run_one(
    run: Run, out_dir: str | os.PathLike[str] | None = None, threads: int | None = None, device: str = "cpu"
) -> dict[str, Any]:
    """Train ``run`` for its budget, evaluate the final policy, and return its result row (raises only
    when stopped: a KeyboardInterrupt, also one that a library turned into another error on its way out).

    A run with ``budgets`` is also evaluated after each of them, in the same training: the row's
    ``budget_scores`` lists one evaluation per budget, and its top-level scores are the last one's.
    With an ``out_dir`` the run is saved as it trains (:class:`RunCheckpoint`), and a stopped run
    continues from its last save when the suite is run again (exactly: the row is the one an
    uninterrupted run gives, but for its times, which add up the parts, and ``resumed_at``, the
    updates each part started from). It is also claimed first (:class:`RunClaim`): a run that another
    live process holds, or that one finished since this suite was planned, is not trained; its row has
    ``status: skipped`` and the ``holder``, and the harness does not record it.

    :param run: the run
    :param out_dir: the suite's output folder (models of ``save_model`` runs go to ``<out_dir>/runs/``)
    :param threads: torch threads for this run (None leaves torch's setting)
    :param device: torch device of the model
    """
    if out_dir is None:
        return _train_run(run, None, threads, device)
    claim = RunClaim(out_dir, run)
    holder = claim.acquire()
    if holder is None and run.key in ResultsFile(Path(out_dir) / RESULTS_FILE).finished_keys():
        claim.release()
        holder = {"finished": True}
    if holder is not None:
        return {**run.labels(), "status": "skipped", "holder": holder}
    try:
        return _train_run(run, out_dir, threads, device)
    finally:
        claim.release()


def _train_run(run: Run, out_dir: str | os.PathLike[str] | None, threads: int | None, device: str) -> dict[str, Any]:
    """:func:`run_one` once the run is this process's."""
    import torch as th

    if threads is not None:
        th.set_num_threads(threads)
    started, cpu_started = time.time(), time.process_time()
    row: dict[str, Any] = {
        **run.labels(),
        "started_at": datetime.fromtimestamp(started, timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(device, threads),
    }
    checkpoint: RunCheckpoint | None = None
    before = {"wall_time_s": 0.0, "cpu_time_s": 0.0}  # spent by the earlier parts of a resumed run

    def spent() -> dict[str, Any]:
        return {
            "started_at": row["started_at"],
            "resumed_at": row.get("resumed_at", []),
            **({"online_resumed_at": row["online_resumed_at"]} if "online_resumed_at" in row else {}),
            "wall_time_s": before["wall_time_s"] + time.time() - started,
            "cpu_time_s": before["cpu_time_s"] + time.process_time() - cpu_started,
        }

    try:
        from sb3_modt import __version__
        from sb3_modt.evaluation import evaluate

        def evaluate_model(model: Any) -> dict[str, Any]:
            fields: dict[str, Any] = {}
            if hasattr(model, "measure_gradients"):  # the balance of the objectives at this point
                fields["grad_norms"], fields["grad_groups"] = model.measure_gradients()
                fields["heads"] = model.measure_heads()
            result = evaluate(model, n_episodes=run.eval_episodes, n_envs=run.eval_envs, seed=10_000 + run.seed)
            return {**fields, **_evaluation_fields(result)}

        row["sb3_modt_version"] = __version__
        dataset = _load_dataset(run)
        cls = algorithm_classes()[run.class_name]
        checkpoint = RunCheckpoint(out_dir, run) if out_dir is not None else None
        saved = checkpoint.load(cls, dataset, device) if checkpoint is not None else None
        resumed: dict[str, Any] | None = None
        if saved is not None:
            model, resumed = saved
            row["started_at"] = resumed.get("started_at", row["started_at"])
            before.update({name: float(resumed.get(name, 0.0)) for name in before})
        else:
            model = cls(default_policy(run.class_name), dataset=dataset, seed=run.seed, device=device, **run.kwargs)
        online_resumed = resumed if resumed is not None and resumed.get("phase") == ONLINE else None
        if online_resumed is not None:  # saved in the online phase: the offline phase's record was saved with it
            logger.info("%s: resuming at env step %d online", run.run_id, model.num_timesteps)
            if online_resumed.get("resumed_at"):
                row["resumed_at"] = online_resumed["resumed_at"]
            row["online_resumed_at"] = [*online_resumed.get("online_resumed_at", []), model.num_timesteps]
            offline: dict[str, Any] = dict(online_resumed["offline"])
            final: dict[str, Any] = {}
        else:
            if resumed is not None:
                logger.info("%s: resuming at update %d of %d", run.run_id, model.num_timesteps, run.updates)
                row["resumed_at"] = [*resumed.get("resumed_at", []), model.num_timesteps]
            offline, final = _learn_offline(run, model, evaluate_model, checkpoint, resumed, spent)
        if run.online is not None:  # the offline phase's final scores are kept as offline_<field>
            offline.update({f"{OFFLINE_PREFIX}{name}": value for name, value in final.items()})
            fields, final = finetune_run(
                run, model, evaluate_model, checkpoint, online_resumed,
                lambda: {"phase": ONLINE, "offline": offline, **spent()},
            )  # fmt: skip
            offline.update(fields)
        row.update(offline)
        if run.save_model and out_dir is not None:
            path = model_path(out_dir, run)
            model.save(path)
            row["model_path"] = str(path)
        row.update(status="ok", **final)
    except Exception as error:  # a failed run is a result too: record it and let the others go on
        interrupt = _interrupt_behind(error)
        if interrupt is not None:  # a library's cleanup raised while a stop was under way: a stop, not a result
            raise interrupt from error
        row.update(status="failed", error=f"{type(error).__name__}: {error}", traceback=traceback.format_exc(limit=8))
    if checkpoint is not None:
        checkpoint.remove()  # finished or failed: the next attempt starts over
    # CPU seconds of this process (all its threads), and of the earlier parts of a resumed run: what the run
    # costs on a machine shared with other jobs.
    totals = spent()
    row["wall_time_s"], row["cpu_time_s"] = totals["wall_time_s"], totals["cpu_time_s"]
    row["finished_at"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return row


def _interrupt_behind(error: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (Ctrl-C, or the harness's SIGTERM) that ``error`` was raised while handling, if any.

    Code that catches an interrupt and raises something else on the way out (tensordict's module hooks
    do) must not turn a stopped run into a failed row of the results file.
    """
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        if isinstance(current, KeyboardInterrupt):
            return current
        seen.add(id(current))
        current = current.__context__ or current.__cause__
    return None


# Seconds between two progress lines of a run in flight (updates done, rate, time left).
PROGRESS_EVERY_S = 30.0
# How often a worker process checks that the harness that started it is still there.
PARENT_CHECK_S = 1.0
# How long an interrupted harness waits for its terminated workers before killing them.
TERMINATE_WAIT_S = 5.0


def _exit_with_parent(parent: int, every: float = PARENT_CHECK_S) -> None:
    """End this worker process when its parent is gone (killed with SIGKILL, out of memory, a scheduler's
    hard stop): its runs' rows can no longer be written, and an orphan would train on for hours. A daemon
    thread polls the parent's id; the run resumes from its last checkpoint when the harness is rerun."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every)
        os._exit(1)

    threading.Thread(target=watch, name="sb3-modt-parent-watch", daemon=True).start()


def _init_worker(threads: int, parent: int | None = None) -> None:
    if parent is not None:
        _exit_with_parent(parent)
        logging.basicConfig(level=logging.INFO, format="%(message)s")  # its runs' progress lines
    os.environ["OMP_NUM_THREADS"] = str(threads)
    os.environ["MKL_NUM_THREADS"] = str(threads)
    import torch as th

    from sb3_modt.common.allocator import keep_freed_memory

    keep_freed_memory()

    th.set_num_threads(threads)
    with contextlib.suppress(RuntimeError):
        th.set_num_interop_threads(1)


def _failed_row(run: Run, error: BaseException) -> dict[str, Any]:
    return {
        **run.labels(),
        "status": "failed",
        "error": f"{type(error).__name__}: {error}",
        "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


# ---------------------------------------------------------------------------------------------- backends
def plan_local(n_runs: int, workers: int | None = None, threads: int | None = None) -> tuple[int, int]:
    """``(workers, torch threads per run)`` for the local backend: the cores split between parallel runs
    (``threads`` defaults to ``$OMP_NUM_THREADS`` where it is set)."""
    cores = os.cpu_count() or 1
    if threads is None and os.environ.get("OMP_NUM_THREADS", "").isdigit() and int(os.environ["OMP_NUM_THREADS"]) > 0:
        threads = int(os.environ["OMP_NUM_THREADS"])  # the caller's thread budget, as torch itself reads it
    if workers is None:
        workers = max(1, cores // threads) if threads else max(1, min(n_runs, cores))
    workers = max(1, min(workers, max(n_runs, 1)))
    if threads is None:
        threads = max(1, cores // workers)
    return workers, threads


def _run_local(
    runs: Sequence[Run],
    out_dir: Path,
    on_row: Callable[[dict[str, Any]], None],
    workers: int | None,
    threads: int | None,
) -> None:
    workers, threads = plan_local(len(runs), workers, threads)
    logger.info("local backend: %d worker process(es), %d torch thread(s) each", workers, threads)
    if workers == 1:
        _init_worker(threads)
        for run in runs:
            on_row(run_one(run, out_dir, threads))
        return
    # spawn: a forked child would inherit the parent's OpenMP thread pool, which can deadlock.
    pool = ProcessPoolExecutor(
        workers, mp_context=get_context("spawn"), initializer=_init_worker, initargs=(threads, os.getpid())
    )
    pending: dict[Future, Run] = {}
    try:
        pending.update({pool.submit(run_one, run, out_dir, threads): run for run in runs})
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                run = pending.pop(future)
                try:
                    on_row(future.result())
                except Exception as error:  # the worker process died (killed, out of memory)
                    on_row(_failed_row(run, error))
    except BaseException:
        # Interrupted: stop the runs in flight too (their rows are not written, so resume redoes them).
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's worker processes, then kill those still alive after ``TERMINATE_WAIT_S``.

    The processes are taken before ``shutdown()``, which forgets them."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(OSError, ValueError):
            process.terminate()
    deadline = time.monotonic() + TERMINATE_WAIT_S
    for process in processes:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join(1.0)


class RayResourceError(RuntimeError):
    """The Ray cluster cannot give one run what it asks for: its tasks would wait forever."""


def check_ray_resources(
    nodes: Sequence[Mapping[str, float]], cpus: float, gpus: float, address: str | None = None
) -> None:
    """Refuse a per-run request that no node of the cluster can meet, before anything is submitted.

    :param nodes: each live node's resources (``ray.nodes()[i]["Resources"]``); a task runs on one node
    :param cpus: CPUs one run asks for
    :param gpus: GPUs one run asks for
    :raises RayResourceError: naming what is missing and the flag that changes the request
    """
    where = f"the Ray cluster at {address}" if address else "the local Ray instance"
    if any(float(n.get("CPU", 0.0)) >= cpus and float(n.get("GPU", 0.0)) >= gpus for n in nodes):
        return
    for name, asked, flag in (("CPU", cpus, "--cpus-per-run"), ("GPU", gpus, "--gpus-per-run")):
        most = max((float(n.get(name, 0.0)) for n in nodes), default=0.0)
        if most < asked:
            fit = f"{flag} 0 (CPUs only)" if name == "GPU" else f"{flag} {most:g}"
            raise RayResourceError(
                f"{where} has no node with {asked:g} {name}(s) (at most {most:g} on its {len(nodes)} node(s)), and "
                f"each run asks for {asked:g} (the suite's resources.{name.lower()}s_per_run, or {flag}): no run "
                f"could ever start; pass {fit}"
            )
    raise RayResourceError(
        f"{where} has no node with both {cpus:g} CPU(s) and {gpus:g} GPU(s), what each run asks for "
        "(--cpus-per-run, --gpus-per-run): no run could ever start"
    )


def _run_ray_task(run: Run, out_dir: str, threads: int, device: str) -> dict[str, Any]:
    _init_worker(threads)
    return run_one(run, out_dir, threads, device)


def _run_ray(
    runs: Sequence[Run],
    out_dir: Path,
    on_row: Callable[[dict[str, Any]], None],
    resources: dict[str, float],
    address: str | None,
    threads: int | None = None,
) -> None:
    try:
        import ray
    except ImportError as error:
        raise ImportError("the ray backend needs Ray: pip install 'sb3-modt[ray]'") from error
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    cpus, gpus = resources.get("cpus_per_run", 1.0), resources.get("gpus_per_run", 0.0)
    try:
        check_ray_resources([n["Resources"] for n in ray.nodes() if n.get("Alive")], cpus, gpus, address)
    except RayResourceError:
        if started:
            ray.shutdown()
        raise
    device = "cuda" if gpus > 0 else "cpu"
    remote = ray.remote(_run_ray_task).options(num_cpus=cpus, num_gpus=gpus)
    threads = threads or max(1, int(cpus))
    pending = {remote.remote(run, str(out_dir), threads, device): run for run in runs}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                run = pending.pop(ref)
                try:
                    on_row(ray.get(ref))
                except Exception as error:  # the task's worker died, or the node was lost
                    on_row(_failed_row(run, error))
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


def run_suite(
    suite: Suite,
    out_dir: str | os.PathLike[str],
    backend: str = "local",
    ablations: bool = True,
    workers: int | None = None,
    threads: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    only: Collection[str] | None = None,
) -> dict[str, int]:
    """Run every pending run of ``suite`` and append its row to ``<out_dir>/results.jsonl``.

    :param suite: the suite (with any command-line overrides applied)
    :param out_dir: output folder
    :param backend: ``"local"`` (process pool) or ``"ray"``
    :param ablations: also run the ablation settings
    :param workers: parallel runs of the local backend (default: cores / threads)
    :param threads: torch threads per run (local default: cores / workers; Ray default: its CPUs per run)
    :param ray_address: address of a running Ray cluster (default: start a local one)
    :param progress: show a progress bar over runs
    :param only: run just these parts of the suite (``"main"`` and/or ablation names; :meth:`Suite.parts`)
    :return: counts of ``total``, ``skipped`` (finished already, or held by another harness on
        ``out_dir``), ``ok`` and ``failed`` runs
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r} is not one of {BACKENDS}")
    out = Path(out_dir)
    results = ResultsFile(out / RESULTS_FILE)
    runs = suite.runs(ablations=ablations, only=only)
    todo = pending_runs(runs, results)
    counts = {"total": len(runs), "skipped": len(runs) - len(todo), "ok": 0, "failed": 0}
    if not todo:
        return counts
    from tqdm.auto import tqdm

    bar = tqdm(total=len(todo), desc=f"{suite.name} ({backend})", unit="run", disable=not progress)

    def on_row(row: dict[str, Any]) -> None:
        if row["status"] == "skipped":  # another harness holds it or finished it: its row is that one's to write
            logger.info("run %s skipped: held by %s", row["run_id"], row["holder"])
            counts["skipped"] += 1
            bar.update(1)
            return
        results.append(row)
        counts[row["status"]] += 1
        if row["status"] == "ok":
            bar.set_postfix_str(f"{row['run_id']}: {row['normalized_mean']:.1f}", refresh=False)
        else:
            logger.warning("run %s failed: %s", row["run_id"], row.get("error"))
        bar.update(1)

    try:
        if backend == "local":
            _run_local(todo, out, on_row, workers, threads)
        else:
            _run_ray(todo, out, on_row, suite.resources, ray_address, threads)
    finally:
        bar.close()
    return counts
