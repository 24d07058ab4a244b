"""D4RL-style dataset collection on any Gymnasium environment with a Box action space, or a Discrete /
MultiDiscrete one (collected with PPO, the one behaviour algorithm here that acts in it; the datasets keep the
env's integer actions and their card its ``action_space``), and flat Box, frame (an image Box: Atari's,
MinAtar's) or Dict observations (a Dict of Box, Discrete, MultiDiscrete and MultiBinary entries, MiniGrid's
without its Text mission: ``sb3_modt.envs``). PPO acts on frames with SB3's ``CnnPolicy`` where NatureCNN fits
them, else its ``MlpPolicy``, and on a Dict with ``MultiInputPolicy``; frames and Dicts are packed into float32
rows while collecting, in the env's own layout (SB3 hands its learner channel-first frames: the recorder
transposes them back), and saved in their shape and dtype (a Dict key by key) with the card's
``observation_space``.

The recipe follows D4RL (Fu et al. 2020, section 5): train one behaviour policy, evaluate it
periodically, keep checkpoints, then roll out fixed policies to make the levels:

``random``
    uniform random actions;
``medium``
    the first checkpoint whose evaluation reaches about a third of the expert level (D4RL-normalized,
    ``medium_threshold``; where D4RL has no scores, as for LunarLander, on the run-relative scale of the
    random return and the expert's, both measured here and written in the card's ``reference_returns``),
    confirmed by a longer evaluation, with actions sampled from its stochastic policy;
``medium-replay``
    every transition the behaviour policy generated during training up to the medium checkpoint
    (D4RL's replay buffer; for PPO the recorded rollouts), thinned evenly in time to ``steps`` when longer;
``expert``
    the best checkpoint (the highest of the top few checkpoints re-evaluated at length);
``medium-expert``
    the medium and expert datasets concatenated: its card names the two parts, which are stored once.

One training run serves every level of an ``(env, algo, seed)``: it lives in
``work_dir/<env>-<algo>-seed<seed>/`` (``state.json``, ``checkpoints/``, ``transitions/``, the latest
replay buffer for off-policy algorithms) and a killed run resumes from its last checkpoint. Datasets
are written atomically by :func:`sb3_modt.data.storage.save_dataset`, so an interrupted collection
never leaves a half-written dataset. The same command and seed reproduce the same dataset on the same
machine when training runs uninterrupted (a resumed run re-seeds at the checkpoint, so its later
checkpoints differ from an uninterrupted run's).

SAC is the default behaviour algorithm, as in D4RL. The embedded datasets use PPO, because SB3's SAC
takes a gradient step per environment step and is far slower on a CPU, while PPO on 8 envs reaches
D4RL's medium band in minutes (the measured rates are in ``benchmarks/data/make_embedded.sh``).

Where each step lives:

- :mod:`~sb3_modt.data.collect.behaviour`: the resumable training run and its record/checkpoint callback;
- :mod:`~sb3_modt.data.collect.levels`: which checkpoints make ``medium`` and ``expert``;
- :mod:`~sb3_modt.data.collect.rollouts`: rollouts of a fixed policy;
- :mod:`~sb3_modt.data.collect.replay`: the recorded transitions as ``medium-replay``, thinned;
- :mod:`~sb3_modt.data.collect.cards`: the card's provenance, statistics and scores;
- :mod:`~sb3_modt.data.collect.collection`: :func:`collect`, one level from run to card;
- :mod:`~sb3_modt.data.collect.minari_export`: a collected dataset written as a Minari dataset.

The ``sb3-modt collect`` command is :mod:`sb3_modt.cli.collect`.
"""

from sb3_modt.data.collect.behaviour import (
    ALGOS,
    DEFAULT_ALGO_KWARGS,
    DEFAULT_N_ENVS,
    TD3_COLLECTION_NOISE,
    _algo_class,
    _TrainingRun,
    run_dir_for,
)
from sb3_modt.data.collect.cards import actions_on_bounds_fraction
from sb3_modt.data.collect.collection import collect, default_prefix, load_arrays_of
from sb3_modt.data.collect.levels import LEVELS, select_checkpoints
from sb3_modt.data.collect.minari_export import export_minari
from sb3_modt.data.collect.replay import episode_ends_of, replay_transitions, thin_episodes
from sb3_modt.data.collect.rollouts import rollout

__all__ = [
    "ALGOS",
    "DEFAULT_ALGO_KWARGS",
    "DEFAULT_N_ENVS",
    "LEVELS",
    "TD3_COLLECTION_NOISE",
    "_TrainingRun",
    "_algo_class",
    "actions_on_bounds_fraction",
    "collect",
    "default_prefix",
    "episode_ends_of",
    "export_minari",
    "load_arrays_of",
    "replay_transitions",
    "rollout",
    "run_dir_for",
    "select_checkpoints",
    "thin_episodes",
]
