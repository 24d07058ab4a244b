# BC, behaviour cloning with an MLP (MSE on tanh outputs).
# Usage: `sb3-modt train --algo bc --dataset <entry>`
#
# rl-zoo format: `default` plus one entry per dataset name (what `--dataset` and load_dataset take).
# A dataset entry is merged over `default` key by key (a key's value is replaced, never merged), and
# `-params key:value` overrides both. Keys: the algorithm's constructor keywords, plus
#   n_timesteps  gradient updates (write `!!float 1e5`: YAML 1.1 reads 1e5 without a dot as text)
#   policy       the policy alias
#   env          the Gymnasium id of the evaluation env (required in every dataset entry)
# policy_kwargs is a string evaluated as rl-zoo does (`nn` in scope); learning_rate may be `lin_<x>`.
# The paper gives no BC hyperparameters (its BC and 10%BC numbers are quoted from Chen et al., 2021);
# `default` is the package's BC (an MLP of 2 x 256 units, Adam with lr 1e-4 and weight decay 1e-4,
# batch 256) with the paper's budget of 1e5 updates. BC acts without a return prompt.
default:
  policy: MlpPolicy
  n_timesteps: !!float 1e5
  learning_rate: !!float 1e-4
  batch_size: 256
  warmup_steps: 0
  weight_decay: !!float 1e-4
  max_grad_norm: 0.25
  precision: fp32
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', dropout=0.1)"

# The embedded *-mini datasets (Hopper-v5, Walker2d-v5, HalfCheetah-v5; made by `sb3-modt collect`)
# are trained at a CPU-feasible size. DEVIATION from `default` (the paper's values), on purpose:
#   batch 64 and 5e3 updates instead of default's 256 and 1e5
# (minutes on 2 CPU cores; README, Performance). `default` keeps the paper's values;
# `-params` or a copy of an entry restores them.
hopper-medium-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  batch_size: 64

hopper-medium-replay-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  batch_size: 64

hopper-medium-expert-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  batch_size: 64

hopper-expert-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  batch_size: 64

hopper-random-mini:
  env: Hopper-v5
  n_timesteps: !!float 5e3
  batch_size: 64

walker2d-medium-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  batch_size: 64

walker2d-medium-replay-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  batch_size: 64

walker2d-medium-expert-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  batch_size: 64

walker2d-expert-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  batch_size: 64

walker2d-random-mini:
  env: Walker2d-v5
  n_timesteps: !!float 5e3
  batch_size: 64

halfcheetah-medium-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  batch_size: 64

halfcheetah-medium-replay-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  batch_size: 64

halfcheetah-medium-expert-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  batch_size: 64

halfcheetah-expert-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  batch_size: 64

halfcheetah-random-mini:
  env: HalfCheetah-v5
  n_timesteps: !!float 5e3
  batch_size: 64

# LunarLander-v3 (Discrete(4) actions; evaluating needs gymnasium[box2d]), made by `sb3-modt collect` with
# PPO (benchmarks/data/make_embedded.sh), at the MuJoCo entries' CPU size.
lunarlander-medium-mini:
  env: LunarLander-v3
  n_timesteps: !!float 5e3
  batch_size: 64

lunarlander-medium-replay-mini:
  env: LunarLander-v3
  n_timesteps: !!float 5e3
  batch_size: 64

lunarlander-expert-mini:
  env: LunarLander-v3
  n_timesteps: !!float 5e3
  batch_size: 64

lunarlander-medium-expert-mini:
  env: LunarLander-v3
  n_timesteps: !!float 5e3
  batch_size: 64

# MiniGrid-DoorKey-5x5 without its mission (Dict observations; Discrete(7) actions; evaluating needs minigrid),
# made by `sb3-modt collect` with PPO (benchmarks/data/make_embedded.sh), at the LunarLander entries' CPU size.
# The view holds object, colour and state indices (0..10), not pixels: normalize_images=False feeds them as
# they are (SB3's 1/255 scaling left BC at a return of 0 after 2,000 updates at lr 1e-4; raw indices: 0.86).
minigrid-doorkey-5x5-medium-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  n_timesteps: !!float 5e3
  batch_size: 64
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', dropout=0.1, normalize_images=False)"

minigrid-doorkey-5x5-medium-replay-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  n_timesteps: !!float 5e3
  batch_size: 64
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', dropout=0.1, normalize_images=False)"

minigrid-doorkey-5x5-expert-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  n_timesteps: !!float 5e3
  batch_size: 64
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', dropout=0.1, normalize_images=False)"

minigrid-doorkey-5x5-medium-expert-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  n_timesteps: !!float 5e3
  batch_size: 64
  policy_kwargs: "dict(net_arch=[256, 256], activation='relu', dropout=0.1, normalize_images=False)"

# D4RL v2 gym locomotion datasets (~/.d4rl/datasets or $D4RL_DATASET_DIR), evaluated on the Gymnasium v5
# envs (same spaces as v2; D4RL's reference scores are an approximation there). Paper values.
d4rl:halfcheetah-medium-v2:
  env: HalfCheetah-v5

d4rl:halfcheetah-medium-replay-v2:
  env: HalfCheetah-v5

d4rl:halfcheetah-medium-expert-v2:
  env: HalfCheetah-v5

d4rl:hopper-medium-v2:
  env: Hopper-v5

d4rl:hopper-medium-replay-v2:
  env: Hopper-v5

d4rl:hopper-medium-expert-v2:
  env: Hopper-v5

d4rl:walker2d-medium-v2:
  env: Walker2d-v5

d4rl:walker2d-medium-replay-v2:
  env: Walker2d-v5

d4rl:walker2d-medium-expert-v2:
  env: Walker2d-v5
