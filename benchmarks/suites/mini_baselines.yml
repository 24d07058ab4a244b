# IQL and CQL (torchrl's losses) on the embedded Hopper datasets, 3 seeds, beside the mini suite's
# columns: the same data, harness and evaluation. Needs the optional extra:
#   pip install "sb3-modt[baselines]"
#   nice -n 10 sb3-modt benchmark mini_baselines --threads 1 --out benchmarks/results/mini_baselines
# Sized for 2 CPU cores: at 2 x 256 units and batch 256 an IQL update takes about 13 ms and a CQL update
# about 110 ms on one core here, so 5000 updates are ~1 min per IQL run and ~9 min per CQL run
# (18 runs: about 1.5 hours on one core, plus the evaluations). The papers train 1e6 updates; this
# budget is a CPU-feasible DEVIATION, as are CQL's 2 x 256 units (its paper's 3 x 256 are the class default).
name: mini_baselines
description: >
  IQL and CQL on the embedded Hopper datasets (Gymnasium Hopper-v5), 3 seeds, MLPs of 2 x 256 units,
  batch 256, 5000 updates, the papers' other hyperparameters (IQL: expectile 0.7, temperature 3.0;
  CQL: min_q_weight 5.0, no Lagrange), final policy evaluated over 20 episodes.
seeds: 3
updates: 5000
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-mini
  - hopper-medium-replay-mini
  - hopper-medium-expert-mini
defaults:
  offline_rl:
    batch_size: 256
    policy_kwargs: {net_arch: [256, 256]}
algorithms:
  CQL: {class: CQL}
  IQL: {class: IQL}
