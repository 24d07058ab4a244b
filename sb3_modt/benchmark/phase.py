"""One phase of a benchmark run inside SB3's ``learn``: evaluations at budgets, saves, and its training time.

The offline phase counts gradient updates (``learn``), the online phase env steps (``learn_online``); both
are one SB3 callback made by :func:`budget_callback`, which evaluates the model when the count reaches each
budget, saves the run every ``every`` counts and at each budget but the last, and adds up the training
time without those pauses. A resumed phase starts from the scores and time of its save: a budget scored
before the save is not scored again.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

from sb3_modt.benchmark.claims import RunCheckpoint


def budget_callback(
    run_id: str,
    unit: str,
    total: int,
    budgets: Sequence[int],
    evaluate_model: Callable[[Any], dict[str, Any]],
    checkpoint: RunCheckpoint | None,
    every: int,
    save_state: Callable[[list[dict[str, Any]], float], dict[str, Any]],
    log: logging.Logger,
    scores: Sequence[dict[str, Any]] = (),
    train_time_s: float = 0.0,
    progress_every_s: float | None = None,
) -> Any:
    """The callback of one phase of ``run_id``.

    :param unit: what ``model.num_timesteps`` counts in this phase (``"updates"`` or ``"steps"``): the key of
        each score's count and the word of the log lines
    :param total: the phase's count at its end (no save is made there: the row is written instead)
    :param budgets: the counts at which ``evaluate_model(model)`` scores the policy
    :param every: counts between two periodic saves
    :param save_state: what a save stores, given the scores and the training time so far
    :param scores: the scores of the save a resumed phase starts from
    :param train_time_s: that save's training time
    :param progress_every_s: seconds between two progress lines (count, rate, time left); None: no lines
    """
    from stable_baselines3.common.callbacks import BaseCallback

    class BudgetCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.scores: list[dict[str, Any]] = list(scores)
            self.train_time_s = float(train_time_s)
            self._since = time.perf_counter()
            self._last = 0  # the count at the previous step (at the start: the count resumed from)
            # (when, at which count) of the last progress line
            self._reported: tuple[float, int | None] = (time.perf_counter(), None)

        def _on_training_start(self) -> None:
            self._last = self.model.num_timesteps
            self._since = time.perf_counter()

        def _report(self, count: int) -> None:
            now = time.perf_counter()
            when, at = self._reported
            if progress_every_s is None or now - when < progress_every_s:
                return
            if at is not None and count > at:
                rate = (count - at) / (now - when)
                left = (total - count) / rate
                log.info(
                    "%s: %d/%d %s, %.1f %s/s, about %d:%02d left (evaluations not counted)",
                    run_id, count, total, unit, rate, unit, left // 60, left % 60,
                )  # fmt: skip
            self._reported = (now, count)

        def _on_step(self) -> bool:
            count, last = self.model.num_timesteps, self._last
            self._last = count
            self._report(count)
            done = {int(entry[unit]) for entry in self.scores}
            reached = [b for b in budgets if b <= count and b not in done]
            periodic = count // every > last // every
            save = checkpoint is not None and count < total and (bool(reached) or periodic)
            if reached or save:
                self.train_time_s += time.perf_counter() - self._since
                for budget in reached:
                    result = evaluate_model(self.model)
                    self.scores.append({unit: budget, "train_time_s": self.train_time_s, **result})
                    log.info("%s: %s %d of %d, normalized score %.1f", run_id, unit, count, total,
                             result["normalized_mean"])  # fmt: skip
                if checkpoint is not None and save:
                    checkpoint.save(self.model, save_state(self.scores, self.train_time_s))
                self._since = time.perf_counter()
            return True

        def _on_training_end(self) -> None:
            self.train_time_s += time.perf_counter() - self._since

    return BudgetCallback()
