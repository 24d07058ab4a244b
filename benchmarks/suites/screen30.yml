# Issue 30's screening study: can MO-DT's state and return objectives be made to help rather than hurt?
# mini9's settings and budgets on hopper-medium-expert-mini, the dataset where MO-DT and ODT-O differ most
# (mini9, 5 seeds, 5,000 updates: MO-DT 58.1 +- 32.2, ODT-O 107.6 +- 0.8), 3 seeds.
# Main table: the four transformers with GPT-2's initialisation of every layer (init: gpt2); mini9 holds
# the same runs with Chen et al.'s (its keys are those of init: chen). Ablation `remedies`: MO-DT with
# gpt2 and each way of keeping the action objective first (sb3_modt/common/aux_gradients.py). Ablation `init`:
# GPT-2's initialisation against Chen et al.'s over 5 seeds; its `chen` runs are mini9's (same keys), copied in:
#   sb3-modt benchmark screen30 --only init --reuse-from benchmarks/results/mini9 --tables-only
# Price it first:   python benchmarks/suite_cost.py screen30 --from benchmarks/results/mini9
#   nice -n 10 sb3-modt benchmark screen30 --threads 1 --workers 1 --out benchmarks/results/screen30
name: screen30
description: >
  DT, ODT-O, MO-DT and MO-TRDT with every linear and embedding layer initialised N(0, 0.02), and MO-DT's
  remedies for the auxiliary objectives (aux_gradient, aux_anneal_updates, aux_log_std_min) on
  hopper-medium-expert-mini, mini9's settings (embedding 64, 2 blocks, 4 heads, K=20, batch 64), 3 seeds,
  each run evaluated over 20 episodes after 1,000, 2,500 and 5,000 updates of the same training.
seeds: [0, 1, 2]
budgets: [1000, 2500, 5000]
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-expert-mini
defaults:
  transformer:
    batch_size: 64
    context_len: 20
    learning_rate: 0.001
    warmup_steps: 200
    policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 4, dropout: 0.1, init: gpt2}
algorithms:
  DT: {class: DT}
  ODT-O: {class: ODTO}
  MO-DT: {class: MODT, kwargs: {aux_gradient: linear}}  # the paper's linear scalarization (MODT's default is detached)
  MO-TRDT: {class: MOTRDT}
ablations:
  remedies:  # each is an option of MODT; `linear` is the paper's scalarization (the main table's MO-DT).
              # Seeds 0 and 4: with GPT-2's initialisation linear holds on seed 0 (108.9) and falls on
              # seed 4 (33.9), so a remedy is asked both whether it keeps a good run and rescues a fall
    algorithms: [MO-DT]
    seeds: [0, 4]
    settings:
      linear: {}
      no_embeddings: {aux_gradient: no_embeddings}
      project: {aux_gradient: project}
      anneal 2500: {aux_anneal_updates: 2500}
      sigma floor -5: {aux_log_std_min: -5.0}
      upgrad: {aux_gradient: upgrad}
      detached: {aux_gradient: detached}
  weights:  # the paper's lambdas are constants in [0, 1] summing to 1 (1/3 each in its runs); J_DT alone
            # (1, 0, 0; mini9's action_only) holds on every seed here, 1/3 each falls on seeds 1 and 4 with
            # Chen's initialisation (mini9's defaults, kept here): does a smaller auxiliary weight hold?
    algorithms: [MO-DT]
    seeds: [1, 4, 0, 2, 3]
    settings:
      lambda 1/3 each (mini9): {policy_kwargs: {init: chen}}
      lambda 0.8/0.1/0.1: {loss_weights: [0.8, 0.1, 0.1], policy_kwargs: {init: chen}}
      lambda 0.9/0.05/0.05: {loss_weights: [0.9, 0.05, 0.05], policy_kwargs: {init: chen}}
  remedies_chen:  # with GPT-2's initialisation ODT-O itself falls on seed 4 (33.5), so the remedies' seed-4 runs
                  # there do not test the auxiliary objectives; with Chen's (mini9's default) ODT-O and J_DT alone
                  # hold every seed and the paper's linear rule falls on seeds 1 and 4: the remedies there
    algorithms: [MO-DT]
    seeds: [1, 4, 0, 2, 3]
    settings:
      linear (mini9): {policy_kwargs: {init: chen}}
      detached: {aux_gradient: detached, policy_kwargs: {init: chen}}
  init:  # gpt2 is the main table's setting (seeds 0-2 shared with it); chen is mini9's (its rows reused)
    algorithms: [MO-DT, MO-TRDT, ODT-O]
    seeds: [0, 1, 2, 3, 4]
    settings:
      gpt2: {}
      chen: {policy_kwargs: {init: chen}}
