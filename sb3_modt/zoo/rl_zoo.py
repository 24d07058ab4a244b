"""The algorithms in RL Baselines3 Zoo's own ``train`` and ``enjoy``, by rl-zoo's pattern for external algorithms.

rl-zoo documents adding an algorithm by a wrapper script that puts it into ``rl_zoo3.ALGOS`` (and into
the modules that imported that dict) before calling ``rl_zoo3.train.train()``. This module is that
script::

    python -m sb3_modt.zoo.rl_zoo train --algo motrdt --env Hopper-v5 --dataset hopper-medium-mini \\
        -params target_return:7200 -n 5000
    python -m sb3_modt.zoo.rl_zoo enjoy --algo motrdt --env Hopper-v5 -f logs --exp-id 0

What carries over: rl-zoo's flags, log layout (``logs/<algo>/<env>_<id>/``), callbacks, ``EvalCallback``
and ``enjoy``. ``--dataset`` is this script's one extra flag (or set ``dataset`` in the entry); without
``-conf`` the file is ``zoo_configs/<algo>.yml``; rl-zoo looks its entries up by env id, ours are keyed
by dataset, so this script hands rl-zoo the ``--dataset`` entry merged over ``default`` (``default``
alone for a dataset without an entry). What does not: the env rl-zoo builds only evaluates (nothing is
collected, so ``n_envs`` and ``normalize`` change nothing but the evaluation env), ``-optimize`` has no
search space for these algorithms, and rl-zoo's ``evaluate_policy`` never passes rewards to
``predict``, so DT and ODT-O (which subtract rewards from the return-to-go) cannot act there: they are
refused before training unless ``--eval-freq -1`` turns rl-zoo's evaluation off, and ``enjoy`` refuses
them; MO-DT, MO-TRDT and BC act without rewards. ``sb3-modt train`` has none of these limits.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from sb3_modt.common.offline_algorithm import OfflineAlgorithm
from sb3_modt.data import load_dataset
from sb3_modt.files import atomic_write_text
from sb3_modt.zoo.config import ALGOS, DEFAULT_ENTRY, config_path, entry_name, read_entries

# The dataset rl-zoo's ExperimentManager cannot pass: set by this script's --dataset.
_default_dataset: str | None = None
# Whether rl-zoo will make the model act (EvalCallback while training, enjoy); off for train --eval-freq <= 0.
_rl_zoo_acts = True


class RlZooRefusal(Exception):
    """A model that cannot act through rl-zoo, refused before any training."""


def check_acts_without_rewards(model: Any) -> None:
    """Refuse a model whose ``predict`` needs the rewards, which rl-zoo's ``evaluate_policy`` never passes.

    :raises RlZooRefusal: for ``return_mode='subtract'`` (DT, ODT-O, MO-DT set so)
    """
    if getattr(model, "return_mode", None) != "subtract":
        return
    name = type(model).__name__
    raise RlZooRefusal(
        f"{name} (return_mode='subtract') cannot act through rl-zoo: it computes the next return-to-go as "
        "g - r, so predict() needs each step's reward, and rl-zoo's evaluation (EvalCallback while training, "
        f"enjoy) passes none. Use `sb3-modt train --algo {name.lower()} ...` / `sb3-modt enjoy` (they pass "
        "the rewards), or train here with --eval-freq -1 (no evaluation)"
    )


def _learning_rate(value: Any) -> Any:
    """rl-zoo turns ``learning_rate`` into schedule objects; the algorithms take plain data back."""
    if hasattr(value, "initial_value"):  # rl_zoo3.utils.SimpleLinearSchedule
        return f"lin_{value.initial_value}"
    if hasattr(value, "val"):  # stable_baselines3.common.utils.ConstantSchedule
        return float(value.val)
    return value


def zoo_class(cls: type[OfflineAlgorithm]) -> type[OfflineAlgorithm]:
    """``cls`` as rl-zoo builds and loads it: ``dataset`` may be a name, ``learning_rate`` a schedule object,
    and ``load`` takes rl-zoo's ``custom_objects``. It keeps ``cls``'s name, so its files load with ``cls``."""

    def __init__(self: Any, policy: Any, env: Any = None, dataset: Any = None, **kwargs: Any) -> None:
        dataset = dataset if dataset is not None else _default_dataset
        if isinstance(dataset, (str, Path)):
            dataset = load_dataset(dataset)
        if "learning_rate" in kwargs:
            kwargs["learning_rate"] = _learning_rate(kwargs["learning_rate"])
        cls.__init__(self, policy, env, dataset, **kwargs)
        if _rl_zoo_acts:
            check_acts_without_rewards(self)

    def load(
        klass: Any, path: Any, env: Any = None, device: Any = "auto", custom_objects: Any = None, **kwargs: Any
    ) -> Any:
        for key in ("print_system_info", "force_reset"):
            kwargs.pop(key, None)
        model = cls.load.__func__(klass, path, env=env, device=device, **kwargs)  # type: ignore[attr-defined]
        if _rl_zoo_acts:
            check_acts_without_rewards(model)
        return model

    def learn(
        self: Any, total_timesteps: int, callback: Any = None, log_interval: int | None = 100, **kwargs: Any
    ) -> Any:
        return cls.learn(self, total_timesteps, callback, 0 if log_interval is None else log_interval, **kwargs)

    namespace = {
        "__init__": __init__,
        "load": classmethod(load),
        "learn": learn,
        "__doc__": cls.__doc__,
        "__module__": __name__,
    }
    return type(cls.__name__, (cls,), namespace)


def register() -> dict[str, type]:
    """Put the algorithms into rl-zoo's ``ALGOS`` (and the copies its modules hold); returns what was added.

    :raises ImportError: when rl_zoo3 is not installed (``pip install rl_zoo3``)
    """
    import importlib

    try:
        importlib.import_module("rl_zoo3.utils")
    except ImportError as error:
        raise ImportError(f"rl-zoo is not installed ({error}); pip install rl_zoo3") from error
    added = {name: zoo_class(cls) for name, cls in ALGOS.items()}
    for module_name in ("rl_zoo3", "rl_zoo3.utils", "rl_zoo3.train", "rl_zoo3.exp_manager", "rl_zoo3.enjoy"):
        module = importlib.import_module(module_name)
        if isinstance(getattr(module, "ALGOS", None), dict):
            module.ALGOS.update(added)
    _patch_experiment_manager(importlib.import_module("rl_zoo3.exp_manager").ExperimentManager)
    return added


def _patch_experiment_manager(manager: Any) -> None:
    """Fit rl-zoo's ``ExperimentManager`` to offline algorithms, for them only (other algorithms are untouched).

    rl-zoo divides ``--eval-freq`` and ``--save-freq`` by ``n_envs``, as each env step counts ``n_envs``
    timesteps; here a timestep is one gradient update whatever ``n_envs`` is (it sizes the evaluation env
    only), so the frequencies stay in updates.
    """
    if getattr(manager.create_callbacks, "_sb3_modt", False):
        return
    create_callbacks = manager.create_callbacks

    def offline_create_callbacks(self: Any) -> None:
        if self.algo not in ALGOS:
            return create_callbacks(self)
        n_envs, self.n_envs = self.n_envs, 1
        try:
            return create_callbacks(self)
        finally:
            self.n_envs = n_envs

    offline_create_callbacks._sb3_modt = True  # type: ignore[attr-defined]
    manager.create_callbacks = offline_create_callbacks


def _pop_option(argv: list[str], flag: str) -> str | None:
    if flag in argv:
        index = argv.index(flag)
        if index + 1 >= len(argv):
            raise SystemExit(f"{flag} needs a value")
        value = argv[index + 1]
        del argv[index : index + 2]
        return value
    return None


def main(argv: list[str] | None = None) -> int:
    """``python -m sb3_modt.zoo.rl_zoo train|enjoy ...``: rl-zoo's scripts with the algorithms registered."""
    global _default_dataset, _rl_zoo_acts
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("train", "enjoy"):
        print("usage: python -m sb3_modt.zoo.rl_zoo {train,enjoy} [rl-zoo arguments] [--dataset NAME]", file=sys.stderr)
        return 2
    register()
    script, rest = argv[0], argv[1:]
    _default_dataset = _pop_option(rest, "--dataset")
    algo = _option_value(rest, "--algo")
    eval_freq = _option_value(rest, "--eval-freq")
    _rl_zoo_acts = not (
        script == "train"
        and eval_freq is not None
        and eval_freq.lstrip("-").isdigit()
        and int(eval_freq) <= 0
        and not {"-optimize", "--optimize-hyperparameters"} & set(rest)
    )
    with tempfile.TemporaryDirectory(prefix="sb3-modt-zoo-") as folder:
        if script == "train" and algo in ALGOS:
            conf = _pop_option(rest, "-conf") or _pop_option(rest, "--conf-file") or str(config_path(algo))
            if _default_dataset is not None:
                env_id = _option_value(rest, "--env")
                path, entry_env = _dataset_config(conf, _default_dataset, env_id, Path(folder))
                conf = str(path)
                if env_id is None and entry_env is not None:
                    rest += ["--env", entry_env]  # rl-zoo's default env is CartPole-v1
            rest += ["-conf", conf]
        sys.argv = [f"rl_zoo3 {script}", *rest]
        try:
            if script == "train":
                from rl_zoo3.train import train

                from sb3_modt.common.allocator import keep_freed_memory

                keep_freed_memory()  # an entry point, as sb3-modt train: freed training buffers are kept
                train()
            else:
                from rl_zoo3.enjoy import enjoy

                enjoy()
        except RlZooRefusal as error:
            print(f"error: --algo {algo}: {error}", file=sys.stderr)
            return 2
    return 0


def _option_value(argv: list[str], flag: str) -> str | None:
    return argv[argv.index(flag) + 1] if flag in argv and argv.index(flag) + 1 < len(argv) else None


def _dataset_config(conf: str, dataset: str, env_id: str | None, folder: Path) -> tuple[Path, str | None]:
    """The hyperparameter file rl-zoo should read for ``dataset``: ``conf`` itself when it has no entry for it,
    else a file whose ``default`` is ``conf``'s ``default`` merged with the dataset's entry.

    rl-zoo looks an entry up by env id (then ``default``), but these files key their entries by dataset, so
    rl-zoo alone would train ``default`` (the paper's size) on every dataset. Also returns the entry's env.
    """
    entries = read_entries(conf)
    name = entry_name(entries, dataset)
    if name is None:
        return Path(conf), None
    values = {**entries.get(DEFAULT_ENTRY, {}), **entries[name]}
    entry_env = values.pop("env", None)  # the runner's key; rl-zoo takes the env from --env
    if entry_env is not None and env_id is not None and entry_env != env_id:
        raise SystemExit(
            f"--env {env_id}: the entry {name!r} of {conf} evaluates on {entry_env}; pass --env {entry_env}"
        )
    path = folder / f"{Path(conf).stem}.yml"
    atomic_write_text(
        path, f"# {conf}: {DEFAULT_ENTRY!r} merged with the entry {name!r}\n" + yaml.safe_dump({DEFAULT_ENTRY: values})
    )
    return path, entry_env


if __name__ == "__main__":
    sys.exit(main())
