# Issue 33's study: ODT-O, MO-DT and MO-TRDT at mini9's settings, offline 5,000 updates (each run evaluated
# after 1k, 2.5k and 5k updates, as mini9's: the offline phase's keys are mini9's main runs'), then fine-tuned
# online (PRICE_PLACEHOLDER).
name: online33
description: >
  ODT-O, MO-DT and MO-TRDT on hopper-medium-mini, hopper-medium-replay-mini and walker2d-medium-replay-mini
  (mini9's settings: a small transformer, embedding 64, 2 blocks, 4 heads, K=20, batch 64, 5,000 updates,
  20 evaluation episodes), 3 seeds, then fine-tuned online by the Online Decision Transformer's procedure.
seeds: [0, 1, 2]
budgets: [1000, 2500, 5000]
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-mini
  - hopper-medium-replay-mini
  - walker2d-medium-replay-mini
defaults:
  transformer:
    batch_size: 64
    context_len: 20
    learning_rate: 0.001
    warmup_steps: 200
    policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 4, dropout: 0.1}
algorithms:
  ODT-O: {class: ODTO}
  MO-DT: {class: MODT}
  MO-TRDT: {class: MOTRDT}
online:
  algorithms: [ODT-O, MO-DT, MO-TRDT]
  steps: 20000
  budgets: [5000, 10000, 20000]
  n_envs: 1
  settings: {updates_per_rollout: 300}
