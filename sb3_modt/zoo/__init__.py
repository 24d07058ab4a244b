"""rl-zoo-style experiments for offline training: hyperparameter files, ``sb3-modt train`` and ``sb3-modt enjoy``.

- :mod:`sb3_modt.zoo.config`: ``zoo_configs/<algo>.yml`` (``default`` plus one entry per dataset), checked;
- :mod:`sb3_modt.zoo.train`: the runner, writing rl-zoo's ``logs/<algo>/<dataset>_<run id>/`` layout;
- :mod:`sb3_modt.zoo.enjoy`: runs a trained model in its env, prints returns and normalized scores;
- :mod:`sb3_modt.zoo.rl_zoo`: registers the algorithms in RL Baselines3 Zoo's ``ALGOS`` for its own entry points.
"""

from sb3_modt.zoo.config import ALGOS, ConfigError, Hyperparams, load_file, load_hyperparams

__all__ = ["ALGOS", "ConfigError", "Hyperparams", "load_file", "load_hyperparams"]
