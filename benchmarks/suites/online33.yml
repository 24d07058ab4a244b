# Issue 33's study: ODT-O, MO-DT and MO-TRDT at mini9's settings (its defaults, budgets, eval_episodes and
# eval_envs, so each online run's offline phase is the mini9 main run of its cell: same key, its `offline_key`),
# offline 5,000 updates, then 10,000 env steps of online fine-tuning in 1 env (ODT's procedure, 100 updates
# after each one-episode round), evaluated after 2,500, 5,000 and 10,000 env steps; 3 datasets x 3 seeds.
# Priced for a 2-core CPU machine at 8.4 core-hours (4.2 h wall on 2 workers) for the 27 online runs, offline
# phases included (4.3 core-h of it online; the rounds are estimated with each dataset's mean episode length,
# so policies that survive longer cost less):
#   python benchmarks/suite_cost.py online33 --only online --from benchmarks/results/mini9
# Run the online part alone: the main part's runs are mini9's, measured in benchmarks/results/mini9 (without
# --only they are trained again, about 4 core-hours more). Resumable: stop it at any time, the same command
# continues.
#   nice -n 10 sb3-modt benchmark online33 --only online --threads 1 --out benchmarks/results/online33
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
  steps: 10000
  budgets: [2500, 5000, 10000]
  n_envs: 1
  settings: {updates_per_rollout: 100}
