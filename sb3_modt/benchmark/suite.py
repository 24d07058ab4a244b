"""Benchmark suites: a YAML file of datasets x algorithms x seeds x settings, expanded into runs.

A suite file (``benchmarks/suites/<name>.yml``) reads like an rl-zoo hyperparameter file whose
entries map straight onto constructor keywords::

    name: quick
    seeds: 1                      # n (seeds 0..n-1) or a list
    updates: 1000                 # gradient updates per run
    budgets: [250, 500, 1000]     # optional: also evaluate at these updates, in the same run (the last = updates)
    eval_episodes: 20             # episodes of the final policy
    eval_envs: 10                 # envs stepped together by one batched predict
    datasets:                     # names for load_dataset, or {name:, source:, <load_dataset options>}
      - hopper-medium-mini
    defaults:                     # keywords shared by a family: "transformer" (DT, ODTO, MODT, MOTRDT), "mlp" (BC),
                                  # "offline_rl" (IQL, CQL: pip install "sb3-modt[baselines]")
      transformer: {batch_size: 64, policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 4}}
    algorithms:                   # column label -> class and its own keywords (merged over the defaults)
      DT: {class: DT}
      MO-DT: {class: MODT}
    ablations:                    # optional: one table and bar plot each
      heads:
        algorithms: [MO-DT]
        settings: {gaussian: {head: gaussian}, deterministic: {head: deterministic}}
        seeds: 3                  # optional, fewer seeds than the main table
    attention: {dataset: hopper-medium-mini, algorithms: [DT, MO-DT], seed: 0}
    resources: {cpus_per_run: 1, gpus_per_run: 0}   # what one Ray task asks for
    reported: paper               # show the paper's Table 1 beside the measured one (d4rl suite)
    online:                       # optional: fine-tune online after the offline phase (part "online")
      algorithms: [ODT-O, MO-DT]  # columns with an online phase (default: every column that can)
      steps: 20000                # env steps of fine-tuning
      budgets: [5000, 20000]      # env steps at which the fine-tuned policy is evaluated (the last = steps)
      n_envs: 1                   # envs the rollouts run in
      settings: {updates_per_rollout: 300}   # OnlineSettings keywords (sb3_modt/common/online.py)

An ``online`` phase adds one run per dataset, online algorithm and seed (setting ``"online"``): it trains
offline exactly as the main run of its column, then fine-tunes with ``learn_online``; its row holds
both scores, and ``online.md`` reports the offline score, the online score and the gain per dataset.

Every run has a ``key``: a hash of what determines its result (dataset, class, resolved keywords,
seed, updates, evaluation episodes). Results are stored by key, so an ablation setting that equals
the main configuration reuses the main run, and changing ``--updates`` never mixes old and new rows.
An online run's key is its offline phase's (the main run's key, its ``offline_key``) plus the online phase.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
import os
import site
import sys
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sb3_modt.algorithms import (
    ALGORITHMS,
    FAMILIES,
    RUNTIME_ARGUMENTS,
    algorithm_class,
    entry_of,
)
from sb3_modt.common.signatures import constructor_defaults as _class_defaults
from sb3_modt.common.signatures import constructor_parameters

DEFAULT_SETTING = "default"
# The main table's name among a suite's parts (`sb3-modt benchmark --only main balance`).
MAIN = "main"
# The online phase's name among a suite's parts (`--only online`), and its runs' setting label.
ONLINE = "online"
# Suite folder of a source checkout; a bare suite name is looked up here and in ./benchmarks/suites.
SUITES_DIR = Path(__file__).resolve().parents[2] / "benchmarks" / "suites"

_TOP_KEYS = {
    "name",
    "description",
    "seeds",
    "updates",
    "budgets",
    "eval_episodes",
    "eval_envs",
    "datasets",
    "defaults",
    "algorithms",
    "ablations",
    "attention",
    "resources",
    "reported",
    "online",
}
_REPORTED_TABLES = ("paper",)


class SuiteError(ValueError):
    """A suite file that cannot be used; the message names the file and the key."""


def algorithm_classes() -> dict[str, type]:
    """The classes a suite may name, by their Python names (IQL/CQL import torchrl when built, not here)."""
    return {name: algorithm_class(name) for name in ALGORITHMS}


def family_of(class_name: str) -> str:
    return entry_of(class_name).family


def default_policy(class_name: str) -> str:
    return entry_of(class_name).policy


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``override``; nested mappings (``policy_kwargs``) are merged, not replaced."""
    merged = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _stable_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def _local_path(source: str) -> Path | None:
    """The file or folder a dataset source names on this machine, or None."""
    if Path(source).exists():
        return Path(source)
    from sb3_modt.data import registry

    prefix, _, rest = source.partition(":")
    found: str | os.PathLike[str] | None
    try:
        if prefix == "d4rl" and rest:
            found = registry.find_d4rl_file(rest)
        elif prefix == "minari" and rest:
            found = registry.find_minari_dataset(rest)
        else:
            found = registry.resolve(source, sources=("embedded", "cache"))
    except (ValueError, OSError):
        return None
    return None if found is None or not Path(found).exists() else Path(found)


@functools.lru_cache(maxsize=256)
def _fingerprint_of(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha1()
    root = Path(path)
    files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
    for file in files:
        digest.update(str(file.relative_to(root) if root.is_dir() else file.name).encode())
        with open(file, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()[:16]


def data_fingerprint(source: str) -> str | None:
    """A hash of the dataset's local files (a package dataset: its card, which holds the data's statistics and
    the command that made it; any other file or folder: its bytes), or None when none is found."""
    path = _local_path(source)
    if path is None:
        return None
    stat = path.stat()
    return _fingerprint_of(str(path.resolve()), stat.st_size, stat.st_mtime_ns)


@dataclass(frozen=True)
class DatasetSpec:
    """One dataset of a suite.

    :param name: its row label (and what ``load_dataset`` gets when ``source`` is empty)
    :param source: a path or prefixed id for ``load_dataset``; defaults to ``name``
    :param options: keyword options of ``load_dataset`` (``env_id``, ``ref_min_score``...)
    """

    name: str
    source: str | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def load(self) -> Any:
        from sb3_modt.data import load_dataset

        return load_dataset(self.source or self.name, **self.options)

    def identity(self) -> dict[str, Any]:
        """What names this dataset in a run's key: its name, source, options and a fingerprint of its files
        (so a dataset collected again under the same name gives new keys; absent when no local file is found).

        Read from the files once per spec: a loaded suite names each dataset the same way in all its runs,
        and listing a suite's keys does not search the dataset folders once per run."""
        return copy.deepcopy(self._identity)

    @functools.cached_property
    def _identity(self) -> dict[str, Any]:
        identity = {"name": self.name, "source": self.source or self.name, "options": self.options}
        fingerprint = data_fingerprint(self.source or self.name)
        if fingerprint is not None:
            identity["data"] = fingerprint
        return identity


@dataclass(frozen=True)
class OnlineSpec:
    """A suite's online phase: which columns fine-tune after their offline phase, and how.

    :param algorithms: the column labels with an online phase
    :param steps: env steps of fine-tuning (``learn_online``'s ``total_timesteps``)
    :param budgets: env steps at which the fine-tuned policy is evaluated (ascending, the last is ``steps``)
    :param n_envs: envs the rollouts run in
    :param settings: :class:`~sb3_modt.common.online.OnlineSettings` keywords
    """

    algorithms: tuple[str, ...]
    steps: int
    budgets: tuple[int, ...]
    n_envs: int = 1
    settings: dict[str, Any] = field(default_factory=dict)

    def identity(self) -> dict[str, Any]:
        """What names the online phase in a run's key: its steps, budgets, envs and every setting (the given
        ones over :class:`~sb3_modt.common.online.OnlineSettings`' defaults, so a changed default gives new keys)."""
        from sb3_modt.common.online import OnlineSettings

        settings = dataclasses.asdict(OnlineSettings(**self.settings))
        return {"steps": self.steps, "budgets": list(self.budgets), "n_envs": self.n_envs, "settings": settings}


@dataclass(frozen=True)
class Run:
    """One training run and its evaluation: the unit the runner executes and the results file stores.

    :param suite: name of the suite
    :param dataset: the dataset
    :param algorithm: the column label (``"MO-DT"``)
    :param class_name: the algorithm class (``"MODT"``)
    :param kwargs: constructor keywords, defaults and setting already merged in
    :param seed: seed of the model and of the evaluation envs
    :param updates: gradient updates
    :param eval_episodes: evaluation episodes of the final policy
    :param eval_envs: envs evaluated together
    :param setting: ``"default"`` or ``"<ablation>/<setting>"``
    :param save_model: keep the trained model (attention maps need it)
    :param budgets: updates at which the same training is also evaluated (ascending, the last is ``updates``);
        empty: only the final policy
    :param online: the online phase that follows the offline one (setting ``"online"``), or None
    """

    suite: str
    dataset: DatasetSpec
    algorithm: str
    class_name: str
    kwargs: dict[str, Any]
    seed: int
    updates: int
    eval_episodes: int
    eval_envs: int = 10
    setting: str = DEFAULT_SETTING
    save_model: bool = False
    budgets: tuple[int, ...] = ()
    online: OnlineSpec | None = None

    def labels(self) -> dict[str, Any]:
        """The fields that name this run in a result row."""
        return {
            "key": self.key,
            "run_id": self.run_id,
            "suite": self.suite,
            "dataset": self.dataset.name,
            "algorithm": self.algorithm,
            "class": self.class_name,
            "setting": self.setting,
            "seed": self.seed,
            "updates": self.updates,
            "eval_episodes": self.eval_episodes,
            "kwargs": self.kwargs,
            **({"budgets": list(self.budgets)} if self.budgets else {}),
            **({"offline_key": self.offline_key, "online": self.online.identity()} if self.online else {}),
        }

    @functools.cached_property
    def key(self) -> str:
        """Hash of everything that determines the result (not the labels, not ``eval_envs``).

        The keywords are resolved against the class's current defaults: ``n_bins: 3`` and no ``n_bins``
        are the same run, an ablation setting equal to the main configuration shares its row, and a
        release that changes a default gives new keys, so a resumed suite never reuses stale rows.
        Computed once per run object (it reads the dataset's files); :meth:`Suite.runs` makes new ones.
        An online run's key adds its online phase to its :attr:`offline_key`.
        """
        if self.online is None:
            return self.offline_key
        identity = {"offline": self.offline_key, "online": self.online.identity()}
        return hashlib.sha1(_stable_json(identity).encode()).hexdigest()[:16]

    @functools.cached_property
    def offline_key(self) -> str:
        """The key of the offline phase alone: the main run's key, for an online run of its column."""
        identity = {
            "dataset": self.dataset.identity(),
            "class": self.class_name,
            "kwargs": resolved_kwargs(self.class_name, self.kwargs),
            "seed": self.seed,
            "updates": self.updates,
            "eval_episodes": self.eval_episodes,
        }
        if self.budgets:  # absent otherwise: suites without budgets keep their keys
            identity["budgets"] = list(self.budgets)
        return hashlib.sha1(_stable_json(identity).encode()).hexdigest()[:16]

    @property
    def run_id(self) -> str:
        return f"{self.dataset.name}/{self.algorithm}/{self.setting}/seed{self.seed}"


@dataclass(frozen=True)
class Ablation:
    """A group of settings compared in one table: ``settings`` maps a label to keyword overrides."""

    name: str
    algorithms: list[str]
    settings: dict[str, dict[str, Any]]
    seeds: list[int] | None = None
    datasets: list[str] | None = None


@dataclass(frozen=True)
class AttentionSpec:
    """Which trained models the harness draws attention maps for."""

    dataset: str
    algorithms: list[str]
    seed: int = 0
    contexts: int = 64


@dataclass
class Suite:
    """A validated suite; :meth:`runs` expands it.

    :param name: suite name
    :param datasets: the datasets (table rows)
    :param algorithms: label -> ``{"class": name, "kwargs": {...}}`` (table columns), defaults merged
    :param seeds: seeds of the main table
    :param updates: gradient updates per run
    :param budgets: updates at which each run is also evaluated (ascending, ending at ``updates``); empty: none
    :param eval_episodes: evaluation episodes per run
    :param eval_envs: envs per evaluation
    :param ablations: the ablation groups
    :param attention: the attention-map request, if any
    :param resources: ``cpus_per_run`` and ``gpus_per_run`` of a Ray task
    :param reported: ``"paper"`` to print the paper's Table 1 beside the measured table
    :param description: free text
    :param path: the file it came from
    :param online: the online phase after the offline one, if any
    """

    name: str
    datasets: list[DatasetSpec]
    algorithms: dict[str, dict[str, Any]]
    seeds: list[int]
    updates: int
    eval_episodes: int
    eval_envs: int = 10
    ablations: list[Ablation] = field(default_factory=list)
    attention: AttentionSpec | None = None
    resources: dict[str, float] = field(default_factory=lambda: {"cpus_per_run": 1.0, "gpus_per_run": 0.0})
    reported: str | None = None
    description: str = ""
    path: Path | None = None
    budgets: list[int] = field(default_factory=list)
    online: OnlineSpec | None = None

    # ------------------------------------------------------------------ overrides
    def with_overrides(
        self,
        seeds: int | None = None,
        updates: int | None = None,
        eval_episodes: int | None = None,
        datasets: list[str] | None = None,
    ) -> Suite:
        """The suite with the command line's ``--seeds N`` (seeds 0..N-1), ``--updates``, ``--eval-episodes``
        and ``--datasets`` (a subset of its datasets: the same runs, so the same keys)."""
        suite = copy.deepcopy(self)
        if datasets is not None:
            names = [d.name for d in suite.datasets]
            unknown = sorted(set(datasets) - set(names))
            if unknown or not datasets:
                raise SuiteError(f"--datasets: {unknown or datasets} are not datasets of suite {self.name} ({names})")
            suite.datasets = [d for d in suite.datasets if d.name in datasets]
            suite.ablations = [
                Ablation(a.name, a.algorithms, a.settings, a.seeds, [d for d in a.datasets if d in datasets])
                if a.datasets is not None
                else a
                for a in suite.ablations
            ]
            if suite.attention is not None and suite.attention.dataset not in datasets:
                suite.attention = None
        if seeds is not None:
            suite.seeds = list(range(_positive_int("--seeds", seeds)))
            suite.ablations = [
                Ablation(
                    a.name,
                    a.algorithms,
                    a.settings,
                    None if a.seeds is None else [s for s in a.seeds if s < seeds],
                    a.datasets,
                )
                for a in suite.ablations
            ]
        if updates is not None:
            suite.updates = _non_negative_int("--updates", updates)
            if suite.budgets:  # the budgets below the new total, then the total itself
                suite.budgets = [b for b in suite.budgets if b < suite.updates] + [suite.updates]
        if eval_episodes is not None:
            suite.eval_episodes = _positive_int("--eval-episodes", eval_episodes)
        return suite

    # ------------------------------------------------------------------ expansion
    def make_run(
        self,
        dataset: DatasetSpec,
        algorithm: str,
        seed: int,
        setting: str = DEFAULT_SETTING,
        overrides: Mapping[str, Any] | None = None,
    ) -> Run:
        entry = self.algorithms[algorithm]
        kwargs = deep_merge(entry["kwargs"], overrides or {})
        save = self.attention is not None and setting == DEFAULT_SETTING and dataset.name == self.attention.dataset
        save = save and algorithm in self.attention.algorithms and seed == self.attention.seed  # type: ignore[union-attr]
        return Run(
            self.name,
            dataset,
            algorithm,
            entry["class"],
            kwargs,
            seed,
            self.updates,
            self.eval_episodes,
            self.eval_envs,
            setting,
            save,
            tuple(self.budgets),
        )

    def main_runs(self) -> list[Run]:
        """The main table's runs, ordered seed by seed so that a partial result covers every cell."""
        return [
            self.make_run(dataset, algorithm, seed)
            for seed in self.seeds
            for dataset in self.datasets
            for algorithm in self.algorithms
        ]

    def ablation_runs(self, ablation: Ablation) -> list[Run]:
        datasets = [d for d in self.datasets if ablation.datasets is None or d.name in ablation.datasets]
        seeds = self.seeds if ablation.seeds is None else ablation.seeds
        return [
            self.make_run(dataset, algorithm, seed, f"{ablation.name}/{label}", overrides)
            for seed in seeds
            for dataset in datasets
            for algorithm in ablation.algorithms
            for label, overrides in ablation.settings.items()
        ]

    def online_runs(self) -> list[Run]:
        """The online phase's runs, each the main run of its column followed by fine-tuning, seed by seed."""
        if self.online is None:
            return []
        return [
            dataclasses.replace(self.make_run(dataset, algorithm, seed), setting=ONLINE, save_model=False,
                                online=self.online)
            for seed in self.seeds
            for dataset in self.datasets
            for algorithm in self.online.algorithms
        ]  # fmt: skip

    def parts(self) -> list[str]:
        """What :meth:`runs` can select: :data:`MAIN` (the main table), the ablation groups' names and
        :data:`ONLINE` (the online phase) where the suite has one."""
        return [MAIN, *(ablation.name for ablation in self.ablations), *([ONLINE] if self.online else [])]

    def check_parts(self, names: Collection[str]) -> list[str]:
        """``names`` if they are all :meth:`parts` of this suite (and at least one), else a :class:`SuiteError`
        that lists the parts there are."""
        unknown = [name for name in names if name not in self.parts()]
        if unknown or not names:
            raise SuiteError(
                f"--only: {unknown or list(names)} {'are not parts' if unknown else 'selects nothing'} of suite "
                f"{self.name}; its parts are {self.parts()}"
            )
        return list(names)

    def runs(self, ablations: bool = True, only: Collection[str] | None = None) -> list[Run]:
        """Every run of the suite; a run whose key already appeared (same configuration) is listed once.

        :param ablations: also the ablation groups' and the online phase's runs
        :param only: just these parts (:meth:`parts`: ``"main"``, ablation names, ``"online"``), for example
            ``["balance"]`` to add one ablation to a finished main table
        """
        selected = set(self.parts() if only is None else self.check_parts(only))
        expanded = self.main_runs() if MAIN in selected else []
        if ablations:
            # Seed by seed across all ablations, so that a partial result covers every ablation.
            extra = [
                run for ablation in self.ablations if ablation.name in selected for run in self.ablation_runs(ablation)
            ]
            expanded += sorted(extra, key=lambda run: run.seed)
            if ONLINE in selected:
                expanded += self.online_runs()
        unique: dict[str, Run] = {}
        for run in expanded:
            if run.key in unique:
                if run.save_model and not unique[run.key].save_model:
                    unique[run.key] = run
                continue
            unique[run.key] = run
        return list(unique.values())


# ---------------------------------------------------------------------------------------------- loading
def suite_dirs() -> list[Path]:
    """Where a bare suite name is looked up: ``./benchmarks/suites``, the checkout's ``benchmarks/suites``, then
    the copy an installed wheel holds (``<prefix>/share/sb3-modt/suites``, also under the user base)."""
    installed = [Path(base) / "share" / "sb3-modt" / "suites" for base in (sys.prefix, site.getuserbase())]
    return list(dict.fromkeys([Path("benchmarks/suites"), SUITES_DIR, *installed]))


def known_suites() -> list[str]:
    """The suite names :func:`find_suite` finds by name."""
    return sorted({p.stem for folder in suite_dirs() if folder.is_dir() for p in folder.glob("*.yml")})


def find_suite(name_or_path: str | os.PathLike[str]) -> Path:
    """A suite file by path, or by name in :func:`suite_dirs`."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    folders = suite_dirs()
    candidates = [folder / f"{path.name}.yml" for folder in folders]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise SuiteError(
        f"{name_or_path!r}: no such suite file; looked in {[str(c) for c in candidates]}; "
        f"known suites: {known_suites()}"
    )


def load_suite(name_or_path: str | os.PathLike[str]) -> Suite:
    """Read and validate a suite file (by path or name); errors name the file and the key."""
    path = find_suite(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise SuiteError(f"{path}: not valid YAML ({error})") from error
    return parse_suite(data, where=str(path), path=path)


def parse_suite(data: Any, where: str = "suite", path: Path | None = None) -> Suite:
    """Validate a suite given as a mapping (what the YAML file holds)."""
    if not isinstance(data, Mapping):
        raise SuiteError(f"{where}: expected a mapping at the top level, got {type(data).__name__}")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise SuiteError(f"{where}: unknown key(s) {unknown}; known: {sorted(_TOP_KEYS)}")
    for key in ("datasets", "algorithms"):
        if not data.get(key):
            raise SuiteError(f"{where}: '{key}' is missing or empty")
    name = str(data.get("name") or (path.stem if path else "suite"))
    seeds = _seeds(f"{where}: seeds", data.get("seeds", 1))
    budgets = _budgets(f"{where}: budgets", data.get("budgets"))
    updates = _non_negative_int(f"{where}: updates", data.get("updates", budgets[-1] if budgets else 1000))
    if budgets and budgets[-1] != updates:
        raise SuiteError(f"{where}: budgets: the last budget ({budgets[-1]}) must equal updates ({updates})")
    eval_episodes = _positive_int(f"{where}: eval_episodes", data.get("eval_episodes", 10))
    eval_envs = _positive_int(f"{where}: eval_envs", data.get("eval_envs", 10))
    datasets = [
        _dataset(f"{where}: datasets[{i}]", entry)
        for i, entry in enumerate(_list(f"{where}: datasets", data["datasets"]))
    ]
    names = [d.name for d in datasets]
    if len(set(names)) != len(names):
        raise SuiteError(f"{where}: datasets: duplicate names {sorted({n for n in names if names.count(n) > 1})}")

    defaults = data.get("defaults") or {}
    if not isinstance(defaults, Mapping) or set(defaults) - set(FAMILIES):
        raise SuiteError(f"{where}: defaults: expected a mapping with keys among {list(FAMILIES)}, got {defaults!r}")
    algorithms: dict[str, dict[str, Any]] = {}
    algorithm_entries = data["algorithms"]
    if not isinstance(algorithm_entries, Mapping):
        raise SuiteError(
            f"{where}: algorithms: expected a mapping label -> {{class:, kwargs:}}, "
            f"got {type(algorithm_entries).__name__}"
        )
    for label, entry in algorithm_entries.items():
        context = f"{where}: algorithms.{label}"
        entry = {"class": label} if entry is None else entry
        if not isinstance(entry, Mapping) or set(entry) - {"class", "kwargs"}:
            raise SuiteError(f"{context}: expected {{class: <name>, kwargs: {{...}}}}, got {entry!r}")
        class_name = str(entry.get("class", label))
        if class_name not in ALGORITHMS:
            raise SuiteError(f"{context}: unknown class {class_name!r}; known: {sorted(ALGORITHMS)}")
        kwargs = deep_merge(defaults.get(family_of(class_name)) or {}, entry.get("kwargs") or {})
        check_kwargs(context, class_name, kwargs)
        algorithms[str(label)] = {"class": class_name, "kwargs": kwargs}

    ablations = [
        _ablation(f"{where}: ablations.{name_}", str(name_), entry, algorithms, names)
        for name_, entry in (data.get("ablations") or {}).items()
    ]
    attention = _attention(f"{where}: attention", data.get("attention"), algorithms, names)
    resources = {"cpus_per_run": 1.0, "gpus_per_run": 0.0, **(data.get("resources") or {})}
    if set(resources) != {"cpus_per_run", "gpus_per_run"} or any(float(v) < 0 for v in resources.values()):
        raise SuiteError(
            f"{where}: resources: expected cpus_per_run and gpus_per_run (>= 0), got {data.get('resources')!r}"
        )
    reported = data.get("reported")
    if reported is not None and reported not in _REPORTED_TABLES:
        raise SuiteError(f"{where}: reported: {reported!r} is not one of {list(_REPORTED_TABLES)}")
    online = _online(f"{where}: online", data.get("online"), algorithms)
    return Suite(
        name=name,
        datasets=datasets,
        algorithms=algorithms,
        seeds=seeds,
        updates=updates,
        eval_episodes=eval_episodes,
        eval_envs=eval_envs,
        ablations=ablations,
        attention=attention,
        resources={k: float(v) for k, v in resources.items()},
        reported=reported,
        description=str(data.get("description") or ""),
        path=path,
        budgets=budgets,
        online=online,
    )


def constructor_defaults(class_name: str) -> dict[str, Any]:
    """Each keyword's default as the class itself sees it (DT's own ``loss_weights`` over MODT's)."""
    return _class_defaults(algorithm_class(class_name))


# Constructor keywords that do not change what a run computes (policy_kwargs are resolved on their own;
# grad_norm_interval only sets how often a diagnostic is logged).
NOT_RUN_SETTINGS = frozenset({*RUNTIME_ARGUMENTS, "policy_kwargs", "grad_norm_interval"})
# Settings added after suites had committed rows, each with the value that computes what those rows computed:
# a run at that value leaves the setting out of its key, so the committed rows stay reusable (a run at
# another value, or at a new default that differs, gets a new key).
KEY_NEUTRAL_SETTINGS: dict[str, Any] = {
    "init": "chen",
    "aux_gradient": "linear",
    "aux_anneal_updates": 0,
    # the observation encoders of issue 32: a flat Box vector has none, and builds the same modules as before
    "features_extractor_class": None,
    "features_extractor_kwargs": None,
    "normalize_images": True,
}


def _without_neutral(settings: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in settings.items() if k not in KEY_NEUTRAL_SETTINGS or v != KEY_NEUTRAL_SETTINGS[k]}


def resolved_kwargs(class_name: str, kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """Every setting of a run: ``kwargs`` over the class's defaults, ``policy_kwargs`` over the policy's
    (and over the class's own ``default_policy_kwargs``, as DT's), ``target_return`` over the class's
    table of return prompts."""
    cls = algorithm_class(class_name)
    settings: dict[str, Any] = {k: v for k, v in constructor_defaults(class_name).items() if k not in NOT_RUN_SETTINGS}
    settings.update({k: v for k, v in kwargs.items() if k != "policy_kwargs"})
    if settings.get("target_return") is None and hasattr(cls, "default_target_returns"):
        settings["default_target_returns"] = cls.default_target_returns
    policy_kwargs = _class_defaults(cls.policy_aliases[default_policy(class_name)])
    policy_kwargs.update(getattr(cls, "default_policy_kwargs", {}))
    policy_kwargs.update(kwargs.get("policy_kwargs") or {})
    settings["policy_kwargs"] = _without_neutral(policy_kwargs)
    return json.loads(_stable_json(_without_neutral(settings)))  # tuples and lists alike


def check_kwargs(where: str, class_name: str, kwargs: Mapping[str, Any]) -> None:
    """Reject keywords the class (or its policy) does not take, before any run starts."""
    cls = algorithm_class(class_name)
    accepted = set(constructor_parameters(cls)) - {"policy", "env", "dataset", "seed", "_init_setup_model"}
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        raise SuiteError(f"{where}: {class_name} takes no keyword(s) {unknown}; it takes {sorted(accepted)}")
    policy_kwargs = kwargs.get("policy_kwargs") or {}
    if not isinstance(policy_kwargs, Mapping):
        raise SuiteError(f"{where}: policy_kwargs: expected a mapping, got {policy_kwargs!r}")
    policy_class = cls.policy_aliases[default_policy(class_name)]
    policy_accepted = set(constructor_parameters(policy_class)) - {
        "observation_space",
        "action_space",
        "lr_schedule",
    }
    unknown = sorted(set(policy_kwargs) - policy_accepted)
    if unknown:
        raise SuiteError(
            f"{where}: policy_kwargs: {policy_class.__name__} takes no keyword(s) {unknown}; "
            f"it takes {sorted(policy_accepted)}"
        )


# ---------------------------------------------------------------------------------------------- helpers
def _list(where: str, value: Any) -> list[Any]:
    if not isinstance(value, list):
        raise SuiteError(f"{where}: expected a list, got {type(value).__name__}")
    return value


def _integral(where: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
        raise SuiteError(f"{where}: expected an integer, got {value!r}")
    return int(value)


def _positive_int(where: str, value: Any) -> int:
    number = _integral(where, value)
    if number < 1:
        raise SuiteError(f"{where}: must be >= 1, got {number}")
    return number


def _non_negative_int(where: str, value: Any) -> int:
    number = _integral(where, value)
    if number < 0:
        raise SuiteError(f"{where}: must be >= 0, got {number}")
    return number


def _seeds(where: str, value: Any) -> list[int]:
    if isinstance(value, list):
        seeds = [_non_negative_int(where, v) for v in value]
        if not seeds or len(set(seeds)) != len(seeds):
            raise SuiteError(f"{where}: expected distinct seeds, got {value!r}")
        return seeds
    return list(range(_positive_int(where, value)))


def _budgets(where: str, value: Any, counts: str = "update counts") -> list[int]:
    if value is None:
        return []
    budgets = [_positive_int(where, v) for v in _list(where, value)]
    if not budgets or budgets != sorted(set(budgets)):
        raise SuiteError(f"{where}: expected distinct {counts} in ascending order, got {value!r}")
    return budgets


def _dataset(where: str, entry: Any) -> DatasetSpec:
    if isinstance(entry, str):
        return DatasetSpec(entry)
    if not isinstance(entry, Mapping) or "name" not in entry:
        raise SuiteError(
            f"{where}: expected a dataset name or {{name:, source:, <load_dataset options>}}, got {entry!r}"
        )
    options = {k: v for k, v in entry.items() if k not in ("name", "source")}
    return DatasetSpec(str(entry["name"]), None if entry.get("source") is None else str(entry["source"]), options)


def _ablation(where: str, name: str, entry: Any, algorithms: Mapping[str, Any], datasets: list[str]) -> Ablation:
    if name == MAIN:
        raise SuiteError(f"{where}: {MAIN!r} names the main table (`--only {MAIN}`); give the ablation another name")
    if name == ONLINE:
        raise SuiteError(
            f"{where}: {ONLINE!r} names the online phase (`--only {ONLINE}`); give the ablation another name"
        )
    if (
        not isinstance(entry, Mapping)
        or set(entry) - {"algorithms", "settings", "seeds", "datasets"}
        or "settings" not in entry
    ):
        raise SuiteError(
            f"{where}: expected {{algorithms: [...], settings: {{label: {{...}}}}, seeds:, datasets:}}, got {entry!r}"
        )
    chosen = [str(a) for a in _list(f"{where}.algorithms", entry.get("algorithms") or list(algorithms))]
    unknown = sorted(set(chosen) - set(algorithms))
    if unknown:
        raise SuiteError(f"{where}.algorithms: {unknown} are not algorithms of this suite ({list(algorithms)})")
    settings = entry["settings"]
    if not isinstance(settings, Mapping) or len(settings) < 2:
        raise SuiteError(f"{where}.settings: expected at least two labelled settings, got {settings!r}")
    for label, overrides in settings.items():
        if not isinstance(overrides, Mapping):
            raise SuiteError(f"{where}.settings.{label}: expected a mapping of keyword overrides, got {overrides!r}")
        for algorithm in chosen:
            check_kwargs(
                f"{where}.settings.{label}",
                algorithms[algorithm]["class"],
                deep_merge(algorithms[algorithm]["kwargs"], overrides),
            )
    seeds = None if entry.get("seeds") is None else _seeds(f"{where}.seeds", entry["seeds"])
    subset = entry.get("datasets")
    if subset is not None:
        subset = [str(d) for d in _list(f"{where}.datasets", subset)]
        if set(subset) - set(datasets):
            raise SuiteError(f"{where}.datasets: {sorted(set(subset) - set(datasets))} are not datasets of this suite")
    return Ablation(name, chosen, {str(k): dict(v) for k, v in settings.items()}, seeds, subset)


def _attention(where: str, entry: Any, algorithms: Mapping[str, Any], datasets: list[str]) -> AttentionSpec | None:
    if entry is None:
        return None
    if not isinstance(entry, Mapping) or set(entry) - {"dataset", "algorithms", "seed", "contexts"}:
        raise SuiteError(f"{where}: expected {{dataset:, algorithms: [...], seed:, contexts:}}, got {entry!r}")
    dataset = str(entry.get("dataset", datasets[0]))
    if dataset not in datasets:
        raise SuiteError(f"{where}.dataset: {dataset!r} is not a dataset of this suite ({datasets})")
    transformers = [a for a, e in algorithms.items() if family_of(e["class"]) == "transformer"]
    chosen = [str(a) for a in entry.get("algorithms") or transformers]
    bad = sorted(a for a in chosen if a not in transformers)
    if bad:
        raise SuiteError(f"{where}.algorithms: {bad} are not transformer algorithms of this suite")
    return AttentionSpec(
        dataset,
        chosen,
        _non_negative_int(f"{where}.seed", entry.get("seed", 0)),
        _positive_int(f"{where}.contexts", entry.get("contexts", 64)),
    )


def online_problem(class_name: str, kwargs: Mapping[str, Any]) -> str | None:
    """Why a column of ``class_name`` with ``kwargs`` cannot fine-tune online, else None."""
    if not hasattr(algorithm_class(class_name), "learn_online"):
        return f"{class_name} has no online fine-tuning (learn_online: ODTO, MODT, MOTRDT)"
    from sb3_modt.common.online import fine_tuning_problem

    settings = {**constructor_defaults(class_name), **kwargs}
    return fine_tuning_problem(settings["action_head"], settings["aux_gradient"])


_ONLINE_KEYS = ("algorithms", "steps", "budgets", "n_envs", "settings")


def _online(where: str, entry: Any, algorithms: Mapping[str, Any]) -> OnlineSpec | None:
    if entry is None:
        return None
    if not isinstance(entry, Mapping) or set(entry) - set(_ONLINE_KEYS) or "steps" not in entry:
        raise SuiteError(f"{where}: expected {{{', '.join(f'{k}:' for k in _ONLINE_KEYS)}}} with steps, got {entry!r}")
    problems = {label: online_problem(e["class"], e["kwargs"]) for label, e in algorithms.items()}
    if entry.get("algorithms") is None:
        chosen = [label for label, problem in problems.items() if problem is None]
        if not chosen:
            raise SuiteError(f"{where}.algorithms: no column of this suite can fine-tune online ({problems})")
    else:
        chosen = [str(a) for a in _list(f"{where}.algorithms", entry["algorithms"])]
        unknown = sorted(set(chosen) - set(algorithms))
        if unknown or not chosen or len(set(chosen)) != len(chosen):
            raise SuiteError(
                f"{where}.algorithms: expected distinct algorithms of this suite ({list(algorithms)}), got {chosen!r}"
            )
        for label in chosen:
            if problems[label] is not None:
                raise SuiteError(f"{where}.algorithms: {label} cannot fine-tune online: {problems[label]}")
    steps = _positive_int(f"{where}.steps", entry["steps"])
    budgets = _budgets(f"{where}.budgets", entry.get("budgets"), "env step counts") or [steps]
    if budgets[-1] != steps:
        raise SuiteError(f"{where}.budgets: the last budget ({budgets[-1]}) must equal steps ({steps})")
    n_envs = _positive_int(f"{where}.n_envs", entry.get("n_envs", 1))
    settings = entry.get("settings") or {}
    if not isinstance(settings, Mapping):
        raise SuiteError(f"{where}.settings: expected a mapping of OnlineSettings keywords, got {settings!r}")
    from sb3_modt.common.online import settings_problem

    key, problem = settings_problem(settings)
    if problem is not None:
        raise SuiteError(f"{where}.settings{f'.{key}' if key else ''}: {problem}")
    return OnlineSpec(tuple(chosen), steps, tuple(budgets), n_envs, dict(settings))
