# Issue 30's second screen: does GPT-2's initialisation, which kept MO-DT up on hopper-medium-expert-mini
# (screen30), cost it elsewhere? mini9's settings and budgets, init: gpt2, on the three datasets besides
# hopper-medium-expert where MO-DT and ODT-O differ most in mini9 (5 seeds, 5,000 updates):
# hopper-medium-replay (MO-DT +8.1), halfcheetah-medium-expert (-2.2), walker2d-medium-replay (-2.0).
# mini9 holds the same runs with Chen et al.'s initialisation (same seeds, same settings otherwise).
# Price it first:   python benchmarks/suite_cost.py screen30_init --from benchmarks/results/mini9
#   nice -n 10 sb3-modt benchmark screen30_init --threads 1 --workers 1 --out benchmarks/results/screen30_init
name: screen30_init
description: >
  MO-DT and MO-TRDT with every linear and embedding layer initialised N(0, 0.02) on hopper-medium-replay-mini,
  halfcheetah-medium-expert-mini and walker2d-medium-replay-mini, mini9's settings (embedding 64, 2 blocks,
  4 heads, K=20, batch 64), 2 seeds, each run evaluated over 20 episodes after 1,000, 2,500 and 5,000
  updates of the same training.
seeds: [0, 1]
budgets: [1000, 2500, 5000]
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-replay-mini
  - halfcheetah-medium-expert-mini
  - walker2d-medium-replay-mini
defaults:
  transformer:
    batch_size: 64
    context_len: 20
    learning_rate: 0.001
    warmup_steps: 200
    policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 4, dropout: 0.1, init: gpt2}
algorithms:
  MO-DT: {class: MODT, kwargs: {aux_gradient: linear}}  # the paper's linear scalarization (MODT's default is detached)
  MO-TRDT: {class: MOTRDT}
