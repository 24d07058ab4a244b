# MO-DT, the Multi-Objective Decision Transformer (Ghanem, Ciblat, Ghogho; paper section 4.1).
# Usage: `sb3-modt train --algo modt --dataset <entry>`
#
# rl-zoo format: `default` plus one entry per dataset name (what `--dataset` and load_dataset take).
# A dataset entry is merged over `default` key by key (a key's value is replaced, never merged), and
# `-params key:value` overrides both. Keys: the algorithm's constructor keywords, plus
#   n_timesteps  gradient updates (write `!!float 1e5`: YAML 1.1 reads 1e5 without a dot as text)
#   policy       the policy alias
#   env          the Gymnasium id of the evaluation env (required in every dataset entry)
# policy_kwargs is a string evaluated as rl-zoo does (`nn` in scope); learning_rate may be `lin_<x>`.
# `default` is the paper's appendix table (the paper's appendix, Table of hyper-parameters): 4 layers, 4 heads, embedding 256,
# context K = 20, dropout 0.1, ReLU, batch 256, LAMB (the policy's default optimizer) with lr 1e-4 and
# weight decay 1e-3, gradient clip 0.25, linear warmup over 1e4 updates, 1e5 updates, no positional
# embedding. Each entry adds its env and the paper's initial return prompt (Hopper 7200, Walker2d
# 10000, HalfCheetah 12000).
default:
  policy: TransformerPolicy
  n_timesteps: !!float 1e5
  learning_rate: !!float 1e-4
  batch_size: 256
  context_len: 20
  warmup_steps: !!float 1e4
  weight_decay: !!float 1e-3
  max_grad_norm: 0.25
  loss_weights: [0.3333333333333333, 0.3333333333333333, 0.3333333333333333]  # lambda0..2 of J_DT, J_1, J_2
  action_head: gaussian
  head: gaussian
  state_from: action  # J_1: s_{t+1} read at the a_t token (the paper's rho); "return" is a deviation
  # Where the paper is silent (README, "Balancing the objectives"): the Gaussian policy squashed by
  # tanh (online-dt's), each NLL averaged over its dimensions, the state and return heads' log sigma
  # bounded below by 0.
  action_likelihood: tanh
  nll_reduction: mean
  aux_log_std_min: 0.0
  # How the auxiliary objectives' gradients meet the action objective's on the shared layers (README,
  # "Keeping the action objective first"). DEVIATION from the paper, measured: the state and return heads
  # learn on detached features, so the shared layers learn from J_DT alone (MODT's default; over mini9 it
  # holds hopper-medium-expert where the paper's sum falls). `-params aux_gradient:linear` is the paper's.
  aux_gradient: detached
  aux_anneal_updates: 0
  return_mode: predicted
  reward_scale: 0.001  # returns are scaled before embedding, as DT does for MuJoCo
  precision: fp32
  policy_kwargs: "dict(embed_dim=256, n_layer=4, n_head=4, dropout=0.1, activation='relu', timestep_embedding=False)"

# The embedded *-mini datasets (Hopper-v5, Walker2d-v5, HalfCheetah-v5; made by `sb3-modt collect`)
# are trained at a CPU-feasible size. DEVIATION from `default` (the paper's values), on purpose:
#   embedding 64, 2 layers, 2 heads, batch 64, 5e3 updates, warmup 500 updates
#   instead of 256/4/4, 256, 1e5 and 1e4
# (minutes on 2 CPU cores; README, Performance). `default` keeps the paper's values;
# `-params` or a copy of an entry restores them.
hopper-medium-mini:
  env: Hopper-v5
  target_return: 7200
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

hopper-medium-replay-mini:
  env: Hopper-v5
  target_return: 7200
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

hopper-medium-expert-mini:
  env: Hopper-v5
  target_return: 7200
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

hopper-expert-mini:
  env: Hopper-v5
  target_return: 7200
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

hopper-random-mini:
  env: Hopper-v5
  target_return: 7200
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

walker2d-medium-mini:
  env: Walker2d-v5
  target_return: 10000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

walker2d-medium-replay-mini:
  env: Walker2d-v5
  target_return: 10000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

walker2d-medium-expert-mini:
  env: Walker2d-v5
  target_return: 10000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

walker2d-expert-mini:
  env: Walker2d-v5
  target_return: 10000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

walker2d-random-mini:
  env: Walker2d-v5
  target_return: 10000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

halfcheetah-medium-mini:
  env: HalfCheetah-v5
  target_return: 12000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

halfcheetah-medium-replay-mini:
  env: HalfCheetah-v5
  target_return: 12000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

halfcheetah-medium-expert-mini:
  env: HalfCheetah-v5
  target_return: 12000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

halfcheetah-expert-mini:
  env: HalfCheetah-v5
  target_return: 12000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

halfcheetah-random-mini:
  env: HalfCheetah-v5
  target_return: 12000
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

# LunarLander-v3 (Discrete(4) actions; evaluating needs gymnasium[box2d]), made by `sb3-modt collect` with
# PPO (benchmarks/data/make_embedded.sh), at the MuJoCo entries' CPU size. D4RL has no scores for it: its
# returns lie in about [-250, 300], so they are scaled by 0.01 (not MuJoCo's 0.001) before embedding, and the
# prompt 300 lies above the expert set's mean return, as the MuJoCo prompts lie above theirs.
lunarlander-medium-mini:
  env: LunarLander-v3
  target_return: 300
  reward_scale: 0.01
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

lunarlander-medium-replay-mini:
  env: LunarLander-v3
  target_return: 300
  reward_scale: 0.01
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

lunarlander-expert-mini:
  env: LunarLander-v3
  target_return: 300
  reward_scale: 0.01
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

lunarlander-medium-expert-mini:
  env: LunarLander-v3
  target_return: 300
  reward_scale: 0.01
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False)"

# MiniGrid-DoorKey-5x5 without its mission (Dict observations: the 7x7x3 view and the direction; Discrete(7)
# actions; evaluating needs minigrid), made by `sb3-modt collect` with PPO (benchmarks/data/make_embedded.sh),
# at the LunarLander entries' CPU size. The env id names the module that registers the env without the mission.
# D4RL has no scores for MiniGrid: its raw returns lie in [0, 1) (1 - 0.9 * steps / max_steps at the goal),
# so they are embedded unscaled, and the prompt 1 lies above the expert set's mean return. The view holds
# object, colour and state indices (0..10), not pixels: normalize_images=False feeds them as they are, where
# SB3's 1/255 scaling left BC at an action NLL of 0.60 and a return of 0 after 2,000 updates at lr 1e-4 (raw
# indices: 0.03 and 0.86; README, "Dict observations: MiniGrid-DoorKey-5x5").
# On the medium and medium-replay sets MO-DT takes DT's timestep embedding and AdamW (weight decay 1e-4): with
# the paper's settings (no positional input, LAMB) every spaces32_minigrid run ended each episode at the step
# limit with return 0, repeating an action that changes nothing; with these, 0.269 / 0.190 (medium, seeds 0-1)
# and 0.281 / 0.124 (medium-replay), DT 0.499 / 0.750 and 0.271 / 0.632 (README, "The study of the new
# spaces"; the suite's dt_settings screen, 2,000 updates).
minigrid-doorkey-5x5-medium-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  target_return: 1.0
  reward_scale: 1.0
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  optimizer: adamw
  weight_decay: !!float 1e-4
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=True, normalize_images=False)"

minigrid-doorkey-5x5-medium-replay-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  target_return: 1.0
  reward_scale: 1.0
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  optimizer: adamw
  weight_decay: !!float 1e-4
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=True, normalize_images=False)"

minigrid-doorkey-5x5-expert-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  target_return: 1.0
  reward_scale: 1.0
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False, normalize_images=False)"

minigrid-doorkey-5x5-medium-expert-mini:
  env: sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0
  policy: MultiInputPolicy
  target_return: 1.0
  reward_scale: 1.0
  n_timesteps: !!float 5e3
  batch_size: 64
  warmup_steps: 500
  policy_kwargs: "dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.1, activation='relu', timestep_embedding=False, normalize_images=False)"

# D4RL v2 gym locomotion datasets (~/.d4rl/datasets or $D4RL_DATASET_DIR), evaluated on the Gymnasium v5
# envs (same spaces as v2; D4RL's reference scores are an approximation there). Paper values.
d4rl:halfcheetah-medium-v2:
  env: HalfCheetah-v5
  target_return: 12000

d4rl:halfcheetah-medium-replay-v2:
  env: HalfCheetah-v5
  target_return: 12000

d4rl:halfcheetah-medium-expert-v2:
  env: HalfCheetah-v5
  target_return: 12000

d4rl:hopper-medium-v2:
  env: Hopper-v5
  target_return: 7200

d4rl:hopper-medium-replay-v2:
  env: Hopper-v5
  target_return: 7200

d4rl:hopper-medium-expert-v2:
  env: Hopper-v5
  target_return: 7200

d4rl:walker2d-medium-v2:
  env: Walker2d-v5
  target_return: 10000

d4rl:walker2d-medium-replay-v2:
  env: Walker2d-v5
  target_return: 10000

d4rl:walker2d-medium-expert-v2:
  env: Walker2d-v5
  target_return: 10000
