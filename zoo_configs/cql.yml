# CQL, Conservative Q-Learning (Kumar, Zhou, Tucker and Levine, 2020), CQL(H) on SAC, on torchrl's CQLLoss.
# Needs the optional extra: pip install "sb3-modt[baselines]"
# Usage: `sb3-modt train --algo cql --dataset <entry>`
#
# rl-zoo format: `default` plus one entry per dataset name (what `--dataset` and load_dataset take).
# A dataset entry is merged over `default` key by key (a key's value is replaced, never merged), and
# `-params key:value` overrides both. Keys: the algorithm's constructor keywords, plus
#   n_timesteps  gradient updates (write `!!float 1e5`: YAML 1.1 reads 1e5 without a dot as text)
#   policy       the policy alias
#   env          the Gymnasium id of the evaluation env (required in every dataset entry)
# policy_kwargs is a string evaluated as rl-zoo does (`nn` in scope); learning_rate may be `lin_<x>`.
# `default` is the CQL paper's Gym-MuJoCo setting, where torchrl's CQLLoss defaults differ (min_q_weight
# 1.0, smooth-L1): the conservative weight alpha (min_q_weight) 5.0 without the Lagrange version, 10 sampled
# actions, temperature 1.0, deterministic backup, squared error, discount 0.99, Adam 3e-4 for the
# Q-functions and 1e-4 for the actor and SAC's entropy temperature (auto-tuned, target -dim(A)), batch 256,
# target Q-functions by Polyak averaging (0.005), MLPs of 3 x 256 ReLU units, a tanh-Gaussian actor, 1e6 updates.
default:
  policy: MlpPolicy
  n_timesteps: !!float 1e6
  min_q_weight: 5.0
  with_lagrange: false
  lagrange_thresh: 10.0
  temperature: 1.0
  num_random: 10
  max_q_backup: false
  deterministic_backup: true
  alpha_init: 1.0
  loss_function: l2
  learning_rate: !!float 3e-4
  actor_learning_rate: !!float 1e-4
  alpha_learning_rate: !!float 1e-4
  gamma: 0.99
  tau: 0.005
  reward_normalization: null
  batch_size: 256
  weight_decay: 0.0
  max_grad_norm: null
  policy_kwargs: "dict(net_arch=[256, 256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"

# The embedded *-mini datasets (Hopper-v5, Walker2d-v5, HalfCheetah-v5; made by `sb3-modt collect`)
# are trained at a CPU-feasible size. DEVIATION from `default` (the paper's values), on purpose: 5e3 updates instead of 1e6 and
#   2 x 256 units instead of 3 x 256
# (minutes on 2 CPU cores; the mini_baselines suite uses the same). `-params` restores the paper's values.
hopper-medium-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
hopper-medium-replay-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
hopper-medium-expert-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
hopper-expert-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
hopper-random-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
walker2d-medium-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
walker2d-medium-replay-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
walker2d-medium-expert-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
walker2d-expert-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
walker2d-random-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
halfcheetah-medium-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
halfcheetah-medium-replay-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
halfcheetah-medium-expert-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
halfcheetah-expert-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
halfcheetah-random-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=True, tanh_squash=True, log_std_bounds=[-20.0, 2.0])"
# D4RL v2 gym locomotion datasets (~/.d4rl/datasets or $D4RL_DATASET_DIR), evaluated on the Gymnasium v5
# envs (same spaces as v2; D4RL's reference scores are an approximation there). Paper values.
d4rl:halfcheetah-medium-v2:
  env: HalfCheetah-v5

d4rl:hopper-medium-v2:
  env: Hopper-v5

d4rl:walker2d-medium-v2:
  env: Walker2d-v5

d4rl:halfcheetah-medium-replay-v2:
  env: HalfCheetah-v5

d4rl:hopper-medium-replay-v2:
  env: Hopper-v5

d4rl:walker2d-medium-replay-v2:
  env: Walker2d-v5

d4rl:halfcheetah-medium-expert-v2:
  env: HalfCheetah-v5

d4rl:hopper-medium-expert-v2:
  env: Hopper-v5

d4rl:walker2d-medium-expert-v2:
  env: Walker2d-v5
