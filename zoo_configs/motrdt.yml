# MO-TRDT, the Multi-Objective Trust Region Decision Transformer (paper section 4.2).
# Usage: `sb3-modt train --algo motrdt --dataset <entry>`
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
  n_bins: 3  # b, uniform bins per action dimension
  loss_weights: [0.25, 0.25, 0.25, 0.25]  # lambda0..3 of J_DT, J_1, J_2, J_3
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
  # "Keeping the action objective first"): the paper's linear scalarization, never annealed (MOTRDT's default:
  # `-params aux_gradient:detached` holds hopper-medium-expert but is 1.7 IQM points below ODT-O over mini9;
  # `aux_gradient:detached_state_return`, J_3 kept on the shared layers, fell on a hopper-medium-expert seed in
  # mini9's screen).
  aux_gradient: linear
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
