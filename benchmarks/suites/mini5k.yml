# The mini suite's question at 5x its update budget: do DT and MO-DT change places with more training?
# (benchmarks/studies/return_probe.py: at 1,000 updates MO-DT's return head follows its input only halfway,
# slope 0.52; at 5,000 it does, slope 1.03.) 2 datasets x 2 algorithms x 3 seeds, ~5.5 min per run.
#   nice -n 10 sb3-modt benchmark mini5k --threads 1 --out benchmarks/results/mini5k
name: mini5k
description: >
  DT and MO-DT on hopper-medium-replay-mini and hopper-medium-expert-mini with the mini suite's small
  transformer (embedding 64, 2 blocks, 4 heads, K=20, batch 64) trained for 5,000 updates instead of
  1,000, final policy evaluated over 20 episodes, 3 seeds.
seeds: 3
updates: 5000
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-replay-mini
  - hopper-medium-expert-mini
defaults:
  transformer:
    batch_size: 64
    context_len: 20
    learning_rate: 0.001
    warmup_steps: 200
    policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 4, dropout: 0.1}
  mlp:
    batch_size: 256
    learning_rate: 0.001
    policy_kwargs: {net_arch: [256, 256], dropout: 0.1}
algorithms:
  DT: {class: DT}
  MO-DT: {class: MODT, kwargs: {aux_gradient: linear}}  # the paper's linear scalarization (MODT's default is detached)
