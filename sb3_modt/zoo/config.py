"""rl-zoo-style hyperparameter files for offline training: finding, reading, merging and checking them.

A file ``zoo_configs/<algo>.yml`` holds a ``default`` entry and one entry per dataset name, as RL
Baselines3 Zoo's ``hyperparams/<algo>.yml`` hold one per env id. Each entry maps onto the algorithm's
constructor keywords, plus three keys the runner reads itself:

- ``n_timesteps``: gradient updates (``!!float 1e5`` style: YAML 1.1 reads ``1e5`` without a dot as text);
- ``policy``: the policy alias (``TransformerPolicy``, ``MlpPolicy`` for BC, IQL and CQL);
- ``env``: the Gymnasium id of the evaluation env; every dataset entry must name one;
- ``online_timesteps`` and ``online_kwargs`` (algorithms with ``learn_online``): env steps of online
  fine-tuning after the offline updates (0, the default: none), and its settings
  (:class:`~sb3_modt.common.online.OnlineSettings`).

``policy_kwargs`` may be a string, evaluated as rl-zoo evaluates it, with ``nn`` (``torch.nn``) in
scope; ``learning_rate: lin_<x>`` decays linearly from ``x`` to 0 (the algorithms take that string).
Unlike rl-zoo, which uses either the dataset's entry or ``default``, a dataset entry is merged over
``default`` key by key, so that it states only what differs (a key's value is replaced, never merged:
an entry's ``policy_kwargs`` replaces the default's whole string).

Every entry of a file is checked when the file is read: an unknown key, a value of the wrong type or a
dataset entry without ``env`` raises :class:`ConfigError`, whose message names the file, the entry
and the key.
"""

from __future__ import annotations

import ast
import difflib
import json
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from torch import nn

from sb3_modt.algorithms import RUNTIME_ARGUMENTS, zoo_algorithms
from sb3_modt.common.offline_algorithm import OfflineAlgorithm
from sb3_modt.common.online import settings_problem
from sb3_modt.common.signatures import constructor_parameters
from sb3_modt.modt.modt import POLICY_SETTINGS

# ``--algo`` name -> algorithm (sb3_modt.algorithms.ALGORITHMS). ``bc10`` is the paper's 10%BC: BC with
# ``top_fraction: 0.1`` in its own file, so that its runs land in ``logs/bc10/`` beside ``logs/bc/``.
ALGOS: dict[str, type[OfflineAlgorithm]] = zoo_algorithms()

CONFIG_DIR_ENV = "SB3_MODT_ZOO_CONFIGS"
DEFAULT_ENTRY = "default"
# Keys the runner reads; everything else in an entry goes to the constructor.
RUNNER_KEYS = ("n_timesteps", "policy", "env", "online_timesteps", "online_kwargs")
# Constructor arguments the runner sets from its flags (or that a file cannot hold).
RUNNER_SET = RUNTIME_ARGUMENTS
# Policy arguments the algorithm passes itself (from its own keywords or from the dataset).
ALGORITHM_SET_POLICY_KWARGS = (
    "observation_space",
    "action_space",
    "lr_schedule",
    "state_mean",
    "state_std",
    *POLICY_SETTINGS,
)
_LIN_SCHEDULE = re.compile(r"^lin_(?P<value>.+)$")
_NUMBER_TEXT = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


class ConfigError(ValueError):
    """A hyperparameter file, entry or key that cannot be used; the message says which and why."""

    def __init__(self, file: str | os.PathLike[str], entry: str | None, key: str | None, problem: str) -> None:
        self.file, self.entry, self.key, self.problem = str(file), entry, key, problem
        where = [str(file)]
        if entry is not None:
            where.append(f"entry {entry!r}")
        if key is not None:
            where.append(f"key {key!r}")
        super().__init__(f"{': '.join(where)}: {problem}")


# ---------------------------------------------------------------------------------------------- files
def config_dirs() -> list[Path]:
    """Where ``<algo>.yml`` is looked for: ``$SB3_MODT_ZOO_CONFIGS``, the source tree's ``zoo_configs/``,
    then ``<prefix>/share/sb3-modt/zoo_configs`` (an installed copy)."""
    dirs = [Path(os.environ[CONFIG_DIR_ENV]).expanduser()] if os.environ.get(CONFIG_DIR_ENV) else []
    dirs.append(Path(__file__).resolve().parents[2] / "zoo_configs")
    dirs.append(Path(sys.prefix) / "share" / "sb3-modt" / "zoo_configs")
    return dirs


def config_path(algo: str) -> Path:
    """The shipped hyperparameter file of ``algo``."""
    check_algo(algo)
    for folder in config_dirs():
        if (folder / f"{algo}.yml").is_file():
            return folder / f"{algo}.yml"
    searched = ", ".join(str(folder) for folder in config_dirs())
    raise ConfigError(f"{algo}.yml", None, None, f"no such file (searched {searched}); pass -conf FILE")


def check_algo(algo: str) -> type[OfflineAlgorithm]:
    if algo not in ALGOS:
        raise ConfigError(f"{algo}.yml", None, None, f"unknown algorithm {algo!r}; known: {sorted(ALGOS)}")
    return ALGOS[algo]


def read_entries(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """The raw entries of a YAML file: a mapping of entry names to mappings."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise ConfigError(path, None, None, f"cannot read the file ({error.strerror or error})") from error
    except yaml.YAMLError as error:
        raise ConfigError(path, None, None, f"not valid YAML ({error})") from error
    if not isinstance(data, dict) or not data:
        raise ConfigError(path, None, None, "expected a mapping of entries (`default:` and one per dataset)")
    for entry, values in data.items():
        if not isinstance(entry, str):
            raise ConfigError(path, str(entry), None, "entry names must be strings (dataset names)")
        if not isinstance(values, dict):
            raise ConfigError(path, entry, None, f"expected a mapping of keys to values, got {type(values).__name__}")
        for key in values:
            if not isinstance(key, str):
                raise ConfigError(path, entry, str(key), "keys must be strings")
    return data


# ---------------------------------------------------------------------------------------------- schema
@dataclass(frozen=True)
class _Param:
    name: str
    annotation: str  # as written in the signature (the package's modules use postponed annotations)


def constructor_params(cls: type) -> dict[str, _Param]:
    """The keyword arguments of ``cls`` (through ``**kwargs`` to its parents), with their annotations."""
    return {
        name: _Param(name, parameter.annotation if isinstance(parameter.annotation, str) else "")
        for name, parameter in constructor_parameters(cls).items()
    }


def configurable_keys(cls: type) -> dict[str, _Param]:
    """What a file entry may set for ``cls``: its constructor keywords, less the runner's, plus the runner keys."""
    keys = {name: param for name, param in constructor_params(cls).items() if name not in RUNNER_SET}
    keys["n_timesteps"] = _Param("n_timesteps", "int")
    keys["policy"] = _Param("policy", "str")
    keys["env"] = _Param("env", "str")
    if hasattr(cls, "learn_online"):
        keys["online_timesteps"] = _Param("online_timesteps", "int")
        keys["online_kwargs"] = _Param("online_kwargs", "dict")
    return keys


def _split_union(annotation: str) -> list[str]:
    parts, depth, current = [], 0, ""
    for char in annotation:
        depth += char == "["
        depth -= char == "]"
        if char == "|" and depth == 0:
            parts.append(current.strip())
            current = ""
        else:
            current += char
    parts.append(current.strip())
    return [part for part in parts if part]


def _coerce(annotation: str, value: Any) -> tuple[bool, Any]:
    """``(True, value)`` when ``value`` fits the annotation (integral floats become ints), else ``(False, None)``."""
    for arm in _split_union(annotation) or ["Any"]:
        base, _, inner = arm.partition("[")
        inner = inner[:-1] if inner.endswith("]") else inner
        if base == "None" and value is None:
            return True, None
        if base == "bool" and isinstance(value, bool):
            return True, value
        if base == "int" and isinstance(value, int) and not isinstance(value, bool):
            return True, value
        if base == "int" and isinstance(value, float) and value.is_integer():
            return True, int(value)
        if base == "float" and isinstance(value, (int, float)) and not isinstance(value, bool):
            return True, float(value)
        if base == "str" and isinstance(value, str):
            return True, value
        if base in ("Sequence", "list", "tuple") and isinstance(value, (list, tuple)):
            items = [_coerce(inner or "Any", item) for item in value]
            if all(ok for ok, _ in items):
                return True, [item for _, item in items]
        if base in ("dict", "Mapping") and isinstance(value, dict):
            return True, value
        if base in ("Any", ""):
            return True, value
    return False, None


def _describe(annotation: str) -> str:
    names = {"Sequence": "a list", "list": "a list", "tuple": "a list", "dict": "a mapping", "None": "null"}
    arms = []
    for arm in _split_union(annotation):
        base, _, inner = arm.partition("[")
        arms.append(
            f"{names[base]} of {inner[:-1]}"
            if base in ("Sequence", "list", "tuple") and inner
            else names.get(base, base)
        )
    return " or ".join(arms)


def _type_problem(annotation: str, value: Any) -> str:
    problem = f"expected {_describe(annotation)}, got {type(value).__name__} {value!r}"
    if isinstance(value, str) and _NUMBER_TEXT.match(value):
        problem += f" (YAML reads {value} as text: write !!float {value}, or add a dot, e.g. 1.0e-4)"
    return problem


# ---------------------------------------------------------------------------------------------- values
def eval_kwargs_string(text: str) -> Any:
    """Evaluate a ``policy_kwargs`` string as rl-zoo does, with ``nn`` (``torch.nn``) in scope.

    Like rl-zoo this runs the file's text as Python: hyperparameter files are code, trust them as such.
    """
    return eval(
        text,
        {
            "nn": nn,
            "__builtins__": {"dict": dict, "list": list, "tuple": tuple, "True": True, "False": False, "None": None},
        },
    )


def parse_override(text: str) -> tuple[str, Any]:
    """One ``-params key:value`` item, rl-zoo style: the value is read as a Python literal or a
    ``dict(...)`` expression (``nn`` in scope); anything else is kept as text (``lin_1e-4``, ``gaussian``)."""
    key, sep, raw = text.partition(":")
    if not sep or not key:
        raise ConfigError("-params", None, text, "expected key:value")
    try:
        return key, ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        pass
    try:
        return key, eval_kwargs_string(raw)
    except Exception:  # not an expression: a plain word such as lin_1e-4
        return key, raw


def _check_lin_schedule(value: str) -> str | None:
    match = _LIN_SCHEDULE.match(value)
    if match is None:
        return f"expected a number or 'lin_<initial value>', got {value!r}" + (
            f" (YAML reads {value} as text: write !!float {value})" if _NUMBER_TEXT.match(value) else ""
        )
    try:
        float(match.group("value"))
    except ValueError:
        return f"'lin_<initial value>' needs a number after 'lin_', got {value!r}"
    return None


def _check_policy_kwargs(
    cls: type[OfflineAlgorithm], policy: Any, value: Any
) -> tuple[dict[str, Any] | None, str | None, str | None]:
    """The evaluated policy kwargs, or ``(None, sub_key, problem)``."""
    if isinstance(value, str):
        try:
            value = eval_kwargs_string(value)
        except Exception as error:
            return None, None, f"cannot evaluate {value!r} ({type(error).__name__}: {error})"
    if value is None:
        return {}, None, None
    if not isinstance(value, dict):
        return None, None, f"expected a mapping or a 'dict(...)' string, got {type(value).__name__} {value!r}"
    policy_class = cls.policy_aliases.get(policy) if isinstance(policy, str) else None
    accepted = constructor_params(policy_class) if policy_class is not None else {}
    for key, item in value.items():
        if key in ALGORITHM_SET_POLICY_KWARGS:
            return (
                None,
                key,
                f"is set by the algorithm{' (a top-level key)' if key in constructor_params(cls) else ''}, "
                "not in policy_kwargs",
            )
        if accepted and key not in accepted:
            close = difflib.get_close_matches(key, accepted, n=1)
            known = sorted(k for k in accepted if k not in ALGORITHM_SET_POLICY_KWARGS and k != "self")
            return (
                None,
                key,
                f"unknown policy keyword{f' (did you mean {close[0]!r}?)' if close else ''}; {policy} takes {known}",
            )
        if accepted and accepted[key].annotation:
            ok, _ = _coerce(accepted[key].annotation, item)
            if not ok:
                return None, key, _type_problem(accepted[key].annotation, item)
        try:
            json.dumps(item)
        except TypeError:
            return None, key, f"{item!r} cannot be written to an sb3-modt model file (JSON only); use a plain value"
    return value, None, None


@dataclass(frozen=True)
class Hyperparams:
    """The merged, checked hyperparameters of one run.

    :param algo: the ``--algo`` name
    :param dataset: the dataset name the entry was looked up for
    :param file: the YAML file
    :param entry: the entry used (the dataset's, or ``default``)
    :param raw: the merged entry as written (strings unevaluated): what ``config.yml`` stores
    :param n_timesteps: gradient updates
    :param policy: the policy alias
    :param env: the evaluation env id (None only when the dataset has no entry and ``default`` names none)
    :param kwargs: the constructor keywords, ``policy_kwargs`` evaluated
    :param online_timesteps: env steps of online fine-tuning after the offline phase (0: none)
    :param online_kwargs: the online phase's settings (``learn_online``'s keywords)
    """

    algo: str
    dataset: str
    file: Path
    entry: str
    raw: dict[str, Any]
    n_timesteps: int
    policy: str
    env: str | None
    kwargs: dict[str, Any] = field(default_factory=dict)
    online_timesteps: int = 0
    online_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def algorithm_class(self) -> type[OfflineAlgorithm]:
        return ALGOS[self.algo]


def _check_value(file: str | os.PathLike[str], entry: str, key: str, annotation: str, value: Any) -> Any:
    """``value`` as the constructor or the runner takes it, or a ConfigError naming the key."""
    if key == "online_kwargs" and isinstance(value, str):  # a "dict(...)" string, as policy_kwargs may be
        try:
            value = eval_kwargs_string(value)
        except Exception as error:
            raise ConfigError(file, entry, key, f"cannot evaluate {value!r}: {error}") from error
    ok, coerced = _coerce(annotation, value)
    if not ok:
        raise ConfigError(file, entry, key, _type_problem(annotation, value))
    if key == "online_kwargs":
        sub_key, problem = settings_problem(coerced)
        if problem is not None:
            raise ConfigError(file, entry, f"online_kwargs.{sub_key}" if sub_key else key, problem)
    if key == "learning_rate" and isinstance(coerced, str):
        problem = _check_lin_schedule(coerced)
        if problem is not None:
            raise ConfigError(file, entry, key, problem)
    return coerced


def check_entry(algo: str, file: str | os.PathLike[str], entry: str, values: Mapping[str, Any]) -> Hyperparams:
    """Check one merged entry and split it into runner keys and constructor keywords."""
    cls = check_algo(algo)
    keys = configurable_keys(cls)
    checked: dict[str, Any] = {}
    for key, value in values.items():
        if key not in keys:
            close = difflib.get_close_matches(key, keys, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            set_by_runner = f"; {key} is set by the runner's flags" if key in RUNNER_SET else ""
            raise ConfigError(
                file, entry, key, f"unknown key for {cls.__name__}{hint}{set_by_runner}; known: {sorted(keys)}"
            )
        if key == "policy_kwargs":
            kwargs, sub_key, problem = _check_policy_kwargs(cls, values.get("policy"), value)
            if problem is not None:
                raise ConfigError(file, entry, f"policy_kwargs.{sub_key}" if sub_key else key, problem)
            checked[key] = kwargs
            continue
        checked[key] = _check_value(file, entry, key, keys[key].annotation, value)
    for key in ("n_timesteps", "policy"):
        if key not in checked:
            raise ConfigError(file, entry, key, f"missing (set it in {DEFAULT_ENTRY!r} or in the entry)")
    if checked["n_timesteps"] < 1:
        raise ConfigError(file, entry, "n_timesteps", f"must be >= 1 gradient update, got {checked['n_timesteps']}")
    if checked.get("online_timesteps", 0) < 0:
        raise ConfigError(file, entry, "online_timesteps", f"must be >= 0 env steps, got {checked['online_timesteps']}")
    if checked["policy"] not in cls.policy_aliases:
        raise ConfigError(
            file,
            entry,
            "policy",
            f"{cls.__name__} has no policy {checked['policy']!r}; known: {sorted(cls.policy_aliases)}",
        )
    if entry != DEFAULT_ENTRY and not checked.get("env"):
        raise ConfigError(
            file, entry, "env", "a dataset entry must name its evaluation env (a Gymnasium id, e.g. Hopper-v5)"
        )
    kwargs = {key: value for key, value in checked.items() if key not in RUNNER_KEYS}
    return Hyperparams(
        algo=algo,
        dataset=entry,
        file=Path(file),
        entry=entry,
        raw=dict(values),
        n_timesteps=int(checked["n_timesteps"]),
        policy=checked["policy"],
        env=checked.get("env"),
        kwargs=kwargs,
        online_timesteps=int(checked.get("online_timesteps", 0)),
        online_kwargs=dict(checked.get("online_kwargs") or {}),
    )


def load_file(algo: str, path: str | os.PathLike[str] | None = None) -> dict[str, Hyperparams]:
    """Read and check every entry of a hyperparameter file (``default`` merged under each dataset entry)."""
    path = Path(path) if path is not None else config_path(algo)
    entries = read_entries(path)
    default = entries.get(DEFAULT_ENTRY, {})
    return {
        name: check_entry(algo, path, name, values if name == DEFAULT_ENTRY else {**default, **values})
        for name, values in entries.items()
    }


def entry_name(entries: Mapping[str, Any], dataset: str) -> str | None:
    """The entry of ``dataset``: its exact name, or ``d4rl:<name>`` for a bare D4RL name (the registry's rule)."""
    for candidate in (dataset, f"d4rl:{dataset}", dataset.removeprefix("embedded:").removeprefix("cache:")):
        if candidate in entries and candidate != DEFAULT_ENTRY:
            return candidate
    return None


def load_hyperparams(
    algo: str,
    dataset: str,
    conf_file: str | os.PathLike[str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Hyperparams:
    """The checked hyperparameters of ``algo`` on ``dataset``: ``default``, the dataset's entry, then ``-params``.

    :param algo: ``modt``, ``motrdt``, ``dt``, ``odto``, ``bc`` or ``bc10``
    :param dataset: the dataset name (its entry; ``default`` alone when it has none)
    :param conf_file: another YAML file instead of the shipped ``zoo_configs/<algo>.yml``
    :param overrides: ``-params`` values, applied last
    """
    path = Path(conf_file) if conf_file is not None else config_path(algo)
    load_file(algo, path)  # every entry is checked, not only the one used
    entries = read_entries(path)
    name = entry_name(entries, dataset)
    merged = {**entries.get(DEFAULT_ENTRY, {}), **(entries[name] if name else {})}
    if overrides:
        for key, value in overrides.items():
            try:
                check_entry(algo, "-params", DEFAULT_ENTRY, {**merged, key: value})
            except ConfigError as error:
                if error.key is not None and error.key.split(".")[0] == key:
                    raise ConfigError("-params", None, error.key, error.problem) from error
                raise
        merged.update(overrides)
    checked = check_entry(algo, path, name or DEFAULT_ENTRY, merged)
    return Hyperparams(**{**vars(checked), "dataset": dataset, "raw": {key: merged[key] for key in sorted(merged)}})
