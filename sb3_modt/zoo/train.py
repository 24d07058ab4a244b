"""``sb3-modt train``: rl-zoo's ``train.py`` for offline training, from ``zoo_configs/<algo>.yml``.

The flags keep RL Baselines3 Zoo's names and meanings, with one change of unit: a "timestep" is one
gradient update (``-n``, ``--eval-freq``, ``--save-freq`` count updates). A run writes rl-zoo's layout::

    logs/<algo>/<dataset>_<run id>/
        <dataset>.zip              final model (with its optimizer state, so that -i continues exactly)
        best_model.zip             best evaluation so far (OfflineEvalCallback)
        rl_model_<N>_steps.zip     checkpoints every --save-freq updates (CheckpointCallback)
        evaluations.npz            timesteps, results, ep_lengths and normalized_scores
        <dataset>/config.yml       the merged hyperparameters, as written (rl-zoo's config.yml)
        <dataset>/args.yml         the command-line arguments (rl-zoo's args.yml)
        <dataset>/command.txt      the command line

With online fine-tuning (``--online-steps`` or the entry's ``online_timesteps``; ODT-O, MO-DT, MO-TRDT),
the offline model is kept as ``<dataset>_offline.zip``, ``<dataset>.zip`` is the fine-tuned one, and the
online phase, whose unit is the env step as in rl-zoo, writes its own folder::

        online/evaluations.npz     every --online-eval-freq env steps and after the last
        online/best_model.zip
        online/rl_model_<N>_steps.zip, online/rl_model_replay_buffer_<N>_steps.pkl   (--online-save-freq)
        replay_buffer.pkl          the trajectory buffer at the end (--save-replay-buffer); ``-i`` reads
                                   the one beside the model it continues, as rl-zoo does

``<dataset>`` is the dataset name with ``:`` and ``/`` replaced by ``-`` (``d4rl-hopper-medium-v2``).
Besides every ``--eval-freq`` updates, the model is also evaluated after its last update, so that
``evaluations.npz`` always ends with the final model's score (the paper reports final scores).
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import os
import re
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from sb3_modt.common.offline_algorithm import OfflineAlgorithm
from sb3_modt.common.online import fine_tuning_problem
from sb3_modt.common.signatures import constructor_parameters
from sb3_modt.data import load_dataset
from sb3_modt.data.dataset import TrajectoryDataset
from sb3_modt.envs import is_registered
from sb3_modt.evaluation import OfflineEvalCallback, make_vec_env
from sb3_modt.files import atomic_write_text
from sb3_modt.zoo.config import ConfigError, Hyperparams, load_hyperparams


# ---------------------------------------------------------------------------------------------- run folders
def run_name(dataset: str) -> str:
    """The dataset's name in run folders: a file's stem, else the name with ``:`` and ``/`` made ``-``."""
    if os.path.sep in dataset and Path(dataset).exists():
        return Path(dataset).stem
    return re.sub(r"[:/\\]", "-", dataset)


def latest_run_id(log_path: str | os.PathLike[str], name: str) -> int:
    """The highest ``<run id>`` of ``<log_path>/<name>_<run id>`` folders, 0 when there is none (rl-zoo's rule)."""
    pattern = re.compile(rf"^{re.escape(name)}_(\d+)$")
    folder = Path(log_path)
    ids = (
        [int(match.group(1)) for child in folder.iterdir() if (match := pattern.match(child.name))]
        if folder.is_dir()
        else []
    )
    return max(ids, default=0)


class FinalEvalCallback(OfflineEvalCallback):
    """:class:`~sb3_modt.evaluation.OfflineEvalCallback` that also evaluates after the last update.

    Offline runs have no training env, so SB3's "training and eval env are not of the same type"
    warning is meaningless here and silenced.
    """

    def _init_callback(self) -> None:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
            super()._init_callback()

    def _on_step(self) -> bool:
        last_update = self.num_timesteps >= getattr(self.model, "_total_timesteps", np.inf)
        if last_update and self.eval_freq > 0 and self.n_calls % self.eval_freq != 0:
            eval_freq, self.eval_freq = self.eval_freq, self.n_calls
            try:
                return super()._on_step()
            finally:
                self.eval_freq = eval_freq
        return super()._on_step()


# ---------------------------------------------------------------------------------------------- the run
def train(args: argparse.Namespace) -> Path:
    """Run one experiment as ``sb3-modt train`` does; returns the run folder."""
    if args.seed < 0:
        args.seed = int(np.random.default_rng().integers(2**31 - 1))
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)
    hyperparams = load_hyperparams(args.algo, args.dataset, args.conf_file, args.hyperparams)
    if getattr(args, "env", None):
        hyperparams = dataclasses.replace(hyperparams, env=args.env)
    if hyperparams.env is not None:
        _check_env_id(hyperparams, hyperparams.env)
    continue_training = bool(args.trained_agent)
    if continue_training and not (args.trained_agent.endswith(".zip") and os.path.isfile(args.trained_agent)):
        raise FileNotFoundError(f"-i {args.trained_agent}: the model to continue from must be an existing .zip file")

    dataset = load_dataset(args.dataset, **({"env": hyperparams.env} if hyperparams.env else {}))
    env_id = hyperparams.env or dataset.env_id
    if env_id is None:
        problem = f"dataset {args.dataset!r} has no entry and names no env: add an entry or pass -params env:<id>"
        raise ConfigError(hyperparams.file, hyperparams.entry, "env", problem)
    _check_env_id(hyperparams, env_id)
    hyperparams = dataclasses.replace(
        hyperparams, env=env_id, raw=dict(sorted({**hyperparams.raw, "env": env_id}.items()))
    )

    online_steps = _online_steps(args, hyperparams)
    name = run_name(args.dataset)
    log_path = Path(args.log_folder) / args.algo
    run_id = f"{latest_run_id(log_path, name) + 1}{f'_{os.urandom(4).hex()}' if args.uuid else ''}"
    save_path = log_path / f"{name}_{run_id}"
    params_path = save_path / name
    params_path.mkdir(parents=True, exist_ok=False)
    tensorboard_log = os.path.join(args.tensorboard_log, name) if args.tensorboard_log else None

    try:
        model = (_load_to_continue if continue_training else _new_model)(hyperparams, dataset, args, tensorboard_log)
    except BaseException:
        # No model, no run: a folder left here would be taken by `enjoy` (and rl-zoo) as the latest run.
        shutil.rmtree(save_path, ignore_errors=True)
        raise
    _save_config(params_path, hyperparams, args)
    if args.verbose:
        print(f"Log path: {save_path}")

    n_timesteps = args.n_timesteps if args.n_timesteps is not None else hyperparams.n_timesteps
    if n_timesteps > 0:
        _learn_offline(model, args, env_id, save_path, n_timesteps, continue_training)
    if online_steps > 0:
        model.save(save_path / f"{name}_offline.zip", include_optimizer=True)
        _finetune(model, hyperparams, args, env_id, save_path, online_steps)
    if args.verbose:
        print(f"Saving to {save_path}")
    model.save(save_path / f"{name}.zip", include_optimizer=True)
    if getattr(args, "save_replay_buffer", False) and getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(save_path / "replay_buffer.pkl")  # type: ignore[attr-defined]
    return save_path


def _online_steps(args: argparse.Namespace, hyperparams: Hyperparams) -> int:
    """The online phase's env steps (the flag over the entry), checked against the algorithm and ``-n``."""
    flag = getattr(args, "online_steps", None)
    steps = flag if flag is not None else hyperparams.online_timesteps
    cls = hyperparams.algorithm_class
    params = constructor_parameters(cls)

    def setting(name: str) -> Any:
        return hyperparams.kwargs.get(name, getattr(params.get(name), "default", None))

    head = setting("action_head")
    if steps > 0:
        reason = (
            fine_tuning_problem(head, setting("aux_gradient"))
            if hasattr(cls, "learn_online")
            else "ODT's procedure needs a transformer with a Gaussian action head"
        )
        if reason is not None:
            problem = f"{cls.__name__}{f' (action_head {head!r})' if head else ''} cannot fine-tune online: {reason}"
            if flag is not None:
                raise ConfigError("--online-steps", None, None, problem)
            raise ConfigError(hyperparams.file, hyperparams.entry, "online_timesteps", problem)
    n_timesteps = args.n_timesteps if args.n_timesteps is not None else hyperparams.n_timesteps
    if n_timesteps == 0 and steps == 0:
        raise ConfigError("-n", None, "n_timesteps", "0 gradient updates and no online steps: nothing to train")
    return int(steps)


def _learn_offline(
    model: OfflineAlgorithm,
    args: argparse.Namespace,
    env_id: str,
    save_path: Path,
    n_timesteps: int,
    continue_training: bool,
) -> None:
    callbacks, eval_env = _callbacks(args, env_id, save_path)
    learn_kwargs: dict[str, Any] = {}
    if args.log_interval > -1:
        learn_kwargs["log_interval"] = args.log_interval
    elif args.log_interval < -1:
        learn_kwargs["log_interval"] = 0
    try:
        model.learn(
            n_timesteps,
            callback=callbacks,
            tb_log_name=type(model).__name__,
            reset_num_timesteps=not continue_training,
            progress_bar=args.progress,
            **learn_kwargs,
        )
    except KeyboardInterrupt:
        pass  # as in rl-zoo: an interrupted run still saves its model
    finally:
        if eval_env is not None:
            eval_env.close()


def _finetune(
    model: Any, hyperparams: Hyperparams, args: argparse.Namespace, env_id: str, save_path: Path, steps: int
) -> None:
    """The online phase: ``learn_online`` over ``--online-n-envs`` envs, its evaluations and checkpoints
    (counted in env steps, as rl-zoo counts them) in ``<run>/online/``. A model that was fine-tuning
    (``-i``) goes on where it was saved, with the buffer beside it when there is one."""
    folder, n_envs = save_path / "online", max(getattr(args, "online_n_envs", 1), 1)
    callbacks: list[BaseCallback] = []
    if getattr(args, "online_save_freq", -1) > 0:
        every = max(args.online_save_freq // n_envs, 1)
        callbacks.append(
            CheckpointCallback(every, str(folder), "rl_model", save_replay_buffer=True, verbose=args.verbose)
        )
    eval_env = None
    if getattr(args, "online_eval_freq", -1) > 0:
        eval_env = make_vec_env(env_id, args.n_eval_envs, seed=args.seed)
        every = max(args.online_eval_freq // n_envs, 1)
        callbacks.append(
            FinalEvalCallback(
                eval_env,
                n_eval_episodes=args.eval_episodes,
                eval_freq=every,
                log_path=str(folder),
                best_model_save_path=str(folder),
                deterministic=True,
                verbose=args.verbose,
            )
        )
    resuming = model._online is not None
    if resuming and args.trained_agent and (Path(args.trained_agent).parent / "replay_buffer.pkl").is_file():
        model.load_replay_buffer(Path(args.trained_agent).parent / "replay_buffer.pkl")
    try:
        model.learn_online(
            steps,
            env=make_vec_env(env_id, n_envs, seed=args.seed),
            callback=callbacks,
            tb_log_name=f"{type(model).__name__}_online",
            reset_num_timesteps=not resuming,
            progress_bar=args.progress,
            **({} if resuming else hyperparams.online_kwargs),
        )
    except KeyboardInterrupt:
        pass
    finally:
        if eval_env is not None:
            eval_env.close()


def _callbacks(args: argparse.Namespace, env_id: str, save_path: Path) -> tuple[list[BaseCallback], Any]:
    """rl-zoo's checkpoints (``--save-freq``) and evaluations (``--eval-freq``), and the evaluation env."""
    callbacks: list[BaseCallback] = []
    if args.save_freq > 0:
        callbacks.append(
            CheckpointCallback(
                save_freq=args.save_freq, save_path=str(save_path), name_prefix="rl_model", verbose=args.verbose
            )
        )
    eval_env = None
    if args.eval_freq > 0:
        eval_env = make_vec_env(env_id, args.n_eval_envs, seed=args.seed)
        callbacks.append(
            FinalEvalCallback(
                eval_env,
                n_eval_episodes=args.eval_episodes,
                eval_freq=args.eval_freq,
                log_path=str(save_path),
                best_model_save_path=str(save_path),
                deterministic=True,
                verbose=args.verbose,
            )
        )
    return callbacks, eval_env


def _check_env_id(hyperparams: Hyperparams, env_id: str) -> None:
    if not is_registered(env_id):  # a "module:Env-vN" id too (the shipped MiniGrid data's)
        close = difflib.get_close_matches(env_id, list(gym.envs.registry), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(
            hyperparams.file, hyperparams.entry, "env", f"{env_id!r} is not a registered Gymnasium env{hint}"
        )


def _constructor_error(
    hyperparams: Hyperparams, error: Exception, overrides: dict[str, Any] | None = None
) -> ConfigError:
    """A constructor's ``"key: problem"`` message as a ConfigError naming where the value came from: ``-params``
    when the key (or a ``policy_kwargs`` entry the message names) was given there, else the file and the entry."""
    overrides = overrides or {}
    message = str(error)
    key, sep, problem = message.partition(": ")
    if sep and (key in hyperparams.kwargs or key in ("policy", "policy_kwargs")):
        if key in overrides:
            return ConfigError("-params", None, key, problem)
        return ConfigError(hyperparams.file, hyperparams.entry, key, problem)
    policy_kwargs = overrides.get("policy_kwargs")
    named = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", message))
    if isinstance(policy_kwargs, str):
        given = set(re.findall(r"([A-Za-z_][A-Za-z0-9_]*)\s*=", policy_kwargs))
    else:
        given = set(policy_kwargs or {})
    if given & named:
        return ConfigError("-params", None, "policy_kwargs", message)
    if set(overrides) & named:
        return ConfigError("-params", None, sorted(set(overrides) & named)[0], message)
    return ConfigError(hyperparams.file, hyperparams.entry, None, message)


def _new_model(
    hyperparams: Hyperparams, dataset: TrajectoryDataset, args: argparse.Namespace, tensorboard_log: str | None
) -> OfflineAlgorithm:
    try:
        return hyperparams.algorithm_class(
            hyperparams.policy,
            dataset=dataset,
            tensorboard_log=tensorboard_log,
            verbose=args.verbose,
            seed=args.seed,
            device=args.device,
            **hyperparams.kwargs,
        )
    except (ValueError, TypeError) as error:
        raise _constructor_error(hyperparams, error, args.hyperparams) from error


def _load_to_continue(
    hyperparams: Hyperparams, dataset: TrajectoryDataset, args: argparse.Namespace, tensorboard_log: str | None
) -> OfflineAlgorithm:
    """rl-zoo's ``_load_pretrained_agent``: the saved model with the config's settings (not its architecture:
    ``policy_kwargs`` come from the file), continuing the saved step count."""
    settings = {key: value for key, value in hyperparams.kwargs.items() if key != "policy_kwargs"}
    try:
        model = hyperparams.algorithm_class.load(
            args.trained_agent, device=args.device, dataset=dataset, seed=args.seed, **settings
        )
    except (ValueError, TypeError) as error:
        raise _constructor_error(hyperparams, error, args.hyperparams) from error
    model.tensorboard_log = tensorboard_log
    model.verbose = args.verbose
    if args.verbose:
        print(f"Continuing {args.trained_agent} from update {model.num_timesteps}")
    return model


def _plain(value: Any) -> Any:
    """What ``yaml.safe_dump`` writes: tuples as lists, other objects as their text."""
    if isinstance(value, dict):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def _save_config(params_path: Path, hyperparams: Hyperparams, args: argparse.Namespace) -> None:
    """rl-zoo's ``config.yml`` (the merged hyperparameters, as written), ``args.yml`` and ``command.txt``."""
    atomic_write_text(params_path / "config.yml", yaml.safe_dump(_plain(hyperparams.raw), sort_keys=True))
    arguments = {key: value for key, value in sorted(vars(args).items()) if not key.startswith("_")}
    atomic_write_text(params_path / "args.yml", yaml.safe_dump(_plain(arguments), sort_keys=True))
    atomic_write_text(params_path / "command.txt", " ".join(getattr(sys, "orig_argv", sys.argv)) + "\n")
