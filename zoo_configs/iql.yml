# IQL, Implicit Q-Learning (Kostrikov, Nair and Levine, 2022), on torchrl's IQLLoss.
# Needs the optional extra: pip install "sb3-modt[baselines]"
# Usage: `sb3-modt train --algo iql --dataset <entry>`
#
# rl-zoo format: `default` plus one entry per dataset name (what `--dataset` and load_dataset take).
# A dataset entry is merged over `default` key by key (a key's value is replaced, never merged), and
# `-params key:value` overrides both. Keys: the algorithm's constructor keywords, plus
#   n_timesteps  gradient updates (write `!!float 1e5`: YAML 1.1 reads 1e5 without a dot as text)
#   policy       the policy alias
#   env          the Gymnasium id of the evaluation env (required in every dataset entry)
# policy_kwargs is a string evaluated as rl-zoo does (`nn` in scope); learning_rate may be `lin_<x>`.
# `default` is the IQL paper's MuJoCo locomotion setting, where torchrl's IQLLoss defaults differ
# (expectile 0.5, temperature 1.0, smooth-L1): expectile 0.7, temperature (beta) 3.0, squared error, discount
# 0.99, Adam 3e-4 for every network with the actor's rate on a cosine decay, batch 256, target Q-functions
# by Polyak averaging (0.005), MLPs of 2 x 256 ReLU units, a Gaussian actor with a tanh mean and a
# state-independent std, rewards scaled by 1000 / (max - min episode return), 1e6 updates.
default:
  policy: MlpPolicy
  n_timesteps: !!float 1e6
  expectile: 0.7
  temperature: 3.0
  loss_function: l2
  learning_rate: !!float 3e-4
  actor_learning_rate: !!float 3e-4
  actor_lr_schedule: cosine
  gamma: 0.99
  tau: 0.005
  reward_normalization: iql
  batch_size: 256
  weight_decay: 0.0
  max_grad_norm: null
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', state_dependent_std=False, tanh_squash=False, log_std_bounds=[-10.0, 2.0])"

# The embedded *-mini datasets (Hopper-v5, Walker2d-v5, HalfCheetah-v5; made by `sb3-modt collect`)
# are trained at a CPU-feasible size. DEVIATION from `default` (the paper's values), on purpose: 5e3 updates instead of 1e6
# (minutes on 2 CPU cores; the mini_baselines suite uses the same). `-params` restores the paper's values.
hopper-medium-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3

hopper-medium-replay-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3

hopper-medium-expert-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3

hopper-expert-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3

hopper-random-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3

walker2d-medium-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3

walker2d-medium-replay-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3

walker2d-medium-expert-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3

walker2d-expert-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3

walker2d-random-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3

halfcheetah-medium-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3

halfcheetah-medium-replay-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3

halfcheetah-medium-expert-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3

halfcheetah-expert-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3

halfcheetah-random-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3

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
