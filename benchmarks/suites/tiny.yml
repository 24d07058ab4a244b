# A smoke test of the harness (seconds): 2 datasets x 2 algorithms x 2 seeds, a few updates, 1 episode.
# The scores mean nothing; tests/test_benchmark_runner.py runs this file on synthetic data through both backends.
name: tiny
description: Smoke test of the harness; the scores mean nothing.
seeds: 2
updates: 5
eval_episodes: 1
eval_envs: 1
datasets:
  - hopper-medium-mini
  - hopper-medium-replay-mini
defaults:
  transformer:
    batch_size: 8
    context_len: 5
    warmup_steps: 1
    policy_kwargs: {embed_dim: 16, n_layer: 2, n_head: 2, dropout: 0.1}
  mlp:
    batch_size: 16
    policy_kwargs: {net_arch: [32]}
algorithms:
  DT: {class: DT}
  MO-TRDT: {class: MOTRDT}
ablations:
  n_bins:
    algorithms: [MO-TRDT]
    settings: {b=3: {n_bins: 3}, b=2: {n_bins: 2}}
    seeds: 1
attention: {dataset: hopper-medium-mini, algorithms: [DT, MO-TRDT], seed: 0, contexts: 4}
