# The README's main job: DT, MO-DT and MO-TRDT on the embedded Hopper datasets, one seed,
# sized to finish in under 15 minutes on 2 CPU cores (README, Performance: a DT of this size
# costs ~50-140 ms per update on this machine, depending on the algorithm).
#   sb3-modt benchmark quick   -> results/quick/ (the committed run: benchmarks/results/quick/, printed as reference)
name: quick
description: >
  DT, MO-DT and MO-TRDT on the embedded Hopper datasets, 1 seed, a small transformer
  (embedding 64, 2 blocks, 4 heads, K=20) trained for a short budget. A smoke-sized comparison,
  not the paper's numbers: one seed cannot separate the algorithms.
seeds: 1
updates: 1000
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-mini
  - hopper-medium-replay-mini
  - hopper-medium-expert-mini
defaults:
  transformer:
    batch_size: 64
    context_len: 20
    learning_rate: 0.001
    warmup_steps: 100
    policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 4, dropout: 0.1}
algorithms:
  DT: {class: DT}
  MO-DT: {class: MODT}
  MO-TRDT: {class: MOTRDT}
attention: {dataset: hopper-medium-mini, algorithms: [DT, MO-DT, MO-TRDT], seed: 0, contexts: 64}
