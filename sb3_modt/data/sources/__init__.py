"""Loaders: every offline-RL format users already have, turned into a :class:`TrajectoryDataset`.

``load_dataset(source, **options)`` (:mod:`sb3_modt.data.loading`) accepts

- a D4RL HDF5 file by path (``"hopper_medium-v2.hdf5"``) or by D4RL name (``"d4rl:hopper-medium-v2"``,
  looked up in ``$D4RL_DATASET_DIR`` then ``~/.d4rl/datasets`` under D4RL's own file names);
- a Minari dataset by id (``"minari:mujoco/hopper/medium-v0"``, in ``$MINARI_DATASETS_PATH`` or
  ``~/.minari/datasets``) or by the path of its folder;
- a Hugging Face ``decision_transformer_gym_replay`` parquet file (or a folder of them);
- the package's own ``.npz`` + JSON card format (:mod:`sb3_modt.data.storage`); an ``.npz`` without a
  card beside it is read as flat D4RL-style arrays;
- a name from :func:`sb3_modt.data.registry.list_datasets` (``"hopper-medium-mini"``);
- in memory: a dict of flat arrays, a list of episode dicts, a Stable-Baselines3 ``ReplayBuffer``,
  or a ``TrajectoryDataset``.

Nothing is ever downloaded and no file is ever opened for writing: a missing dataset gives an error
saying where it was looked for and how to fetch it on a machine with internet access. Every error
about a bad file names the file, the key and the problem.

One module per format (which reader takes a source is :mod:`sb3_modt.data.loading`'s choice):

- :mod:`~sb3_modt.data.sources.arrays`: flat arrays, ``.npz`` files and the package's own format;
- :mod:`~sb3_modt.data.sources.d4rl`: D4RL HDF5 files and D4RL names;
- :mod:`~sb3_modt.data.sources.minari_datasets`: Minari datasets;
- :mod:`~sb3_modt.data.sources.parquet`: Hugging Face parquet files;
- :mod:`~sb3_modt.data.sources.buffers`: Stable-Baselines3 replay buffers;
- :mod:`~sb3_modt.data.sources.base`: the error types and what every loader shares.
"""

from sb3_modt.data.sources.arrays import (
    D4RL_MAX_EPISODE_STEPS,
    OPTIONAL_KEYS,
    REQUIRED_KEYS,
    check_allocation,
    check_flat_dtypes,
    check_flat_shapes,
    dataset_from_flat_arrays,
    load_npz,
    load_package,
    time_limit_timeouts,
)
from sb3_modt.data.sources.base import DatasetError, DatasetNotFoundError
from sb3_modt.data.sources.buffers import from_replay_buffer
from sb3_modt.data.sources.d4rl import (
    D4RL_EVAL_ENVS,
    HDF5_SUFFIXES,
    d4rl_dirs,
    d4rl_file_names,
    d4rl_name_from_file,
    find_d4rl_file,
    load_d4rl,
    load_d4rl_hdf5,
)
from sb3_modt.data.sources.minari_datasets import (
    find_minari_dataset,
    load_minari,
    load_minari_folder,
    minari_root,
)
from sb3_modt.data.sources.parquet import load_parquet

FILE_SUFFIXES = (*HDF5_SUFFIXES, ".npz", ".json", ".parquet")  # what a dataset file may be

__all__ = [
    "D4RL_EVAL_ENVS",
    "D4RL_MAX_EPISODE_STEPS",
    "FILE_SUFFIXES",
    "HDF5_SUFFIXES",
    "OPTIONAL_KEYS",
    "REQUIRED_KEYS",
    "DatasetError",
    "DatasetNotFoundError",
    "check_allocation",
    "check_flat_dtypes",
    "check_flat_shapes",
    "d4rl_dirs",
    "d4rl_file_names",
    "d4rl_name_from_file",
    "dataset_from_flat_arrays",
    "find_d4rl_file",
    "find_minari_dataset",
    "from_replay_buffer",
    "load_d4rl",
    "load_d4rl_hdf5",
    "load_minari",
    "load_minari_folder",
    "load_npz",
    "load_package",
    "load_parquet",
    "minari_root",
    "time_limit_timeouts",
]
