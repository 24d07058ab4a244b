# The paper's grid on this package's own data: 3 envs (Gymnasium Hopper-v5, Walker2d-v5, HalfCheetah-v5)
# x 3 levels, all six algorithms of Table 1, 5 seeds, each run evaluated after 1k, 2.5k and 5k updates
# (one training, three scores). Sized for about ten hours of a 2-core CPU machine
# (`python benchmarks/suite_cost.py mini9` prints the estimate, 18.5 core-hours); measured on a 2-core AMD
# EPYC: 29.3 CPU-hours for the 270 main runs and the prompt and action_only ablations (README). Resumable:
# stop it at any time, the same command continues.
#   nice -n 10 sb3-modt benchmark mini9 --threads 1 --out benchmarks/results/mini9
name: mini9
description: >
  BC, 10%BC, DT, ODT-O, MO-DT and MO-TRDT on the nine embedded medium, medium-replay and medium-expert
  datasets of Hopper-v5, Walker2d-v5 and HalfCheetah-v5 (collected by ppo_tanh, PPO acting through tanh),
  5 seeds, a small transformer (embedding 64, 2 blocks, 4 heads, K=20, batch 64), each run evaluated over
  20 episodes after 1,000, 2,500 and 5,000 updates of the same training.
seeds: 5
budgets: [1000, 2500, 5000]
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-mini
  - hopper-medium-replay-mini
  - hopper-medium-expert-mini
  - walker2d-medium-mini
  - walker2d-medium-replay-mini
  - walker2d-medium-expert-mini
  - halfcheetah-medium-mini
  - halfcheetah-medium-replay-mini
  - halfcheetah-medium-expert-mini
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
  BC: {class: BC}
  10%BC: {class: BC, kwargs: {top_fraction: 0.1}}
  DT: {class: DT}
  ODT-O: {class: ODTO}
  MO-DT: {class: MODT}
  MO-TRDT: {class: MOTRDT}
ablations:
  prompt:  # the paper's HalfCheetah prompt is its D4RL expert's return (12000); its rule (2x the expert's
           # return, 1x on HalfCheetah) gives 1x this data's expert, 5,948 (halfcheetah-expert-mini's best)
    algorithms: [MO-DT, MO-TRDT]
    settings:
      paper's D4RL prompt 12000: {aux_gradient: linear}
      the paper's rule on this data 6000: {target_return: 6000, aux_gradient: linear}
    datasets: [halfcheetah-medium-expert-mini]
  action_only:  # MO-DT's runs on hopper-medium-expert fall at some budgets where ODT-O's hold; with J_DT alone
                # (the state and return objectives weighted 0; reward subtraction, as the untrained return
                # head cannot give the next return) the code is MO-DT's and the objective ODT-O's
    algorithms: [MO-DT]
    settings:
      MO-DT: {aux_gradient: linear}
      J_DT only: {loss_weights: [1.0, 0.0, 0.0], return_mode: subtract, aux_gradient: linear}
    datasets: [hopper-medium-expert-mini]
  return_mode:  # §4.3, on the dataset where the MO models gain most over DT: the next return from the return
                # head (the paper's inference) vs DT's g - r; 3 seeds
    algorithms: [MO-DT, MO-TRDT]
    settings:
      predicted: {aux_gradient: linear}
      subtract: {return_mode: subtract, aux_gradient: linear}
    seeds: [0, 1, 2]
    datasets: [walker2d-medium-replay-mini]
  heads:  # Fig. 4a on the same dataset: Gaussian vs deterministic (MSE) state and return heads. At the default
          # floor (aux_log_std_min 0.0) the "Gaussian" heads sit at sigma = 1 on nearly every step from a few
          # hundred updates on (benchmarks/studies/sigma_floor.py), so this compares MSE with floored-sigma heads, not
          # the paper's Gaussian ones; the label says so. `gaussian, floor -5` lowers the floor to
          # log sigma = -5 (sigma 0.0067), where the heads are Gaussian as the paper says
    algorithms: [MO-DT, MO-TRDT]
    settings:
      gaussian at the sigma floor: {aux_gradient: linear}
      deterministic: {head: deterministic, aux_gradient: linear}
      gaussian, floor -5: {aux_log_std_min: -5.0, aux_gradient: linear}
    seeds: [0, 1, 2]
    datasets: [walker2d-medium-replay-mini]
  aux_gradient:  # issue 30's remedy that meets its hopper-medium-expert gate (screen30's remedies_chen: MO-DT
                 # 107.7, worst seed 107.2): the state and return heads learn on detached features, so the
                 # shared layers and the input embeddings learn from J_DT alone and §4.3's predicted returns
                 # stay available. It meets the whole target for MO-DT and is MODT's default since 2026-12-22,
                 # so MO-DT's `detached` runs are the main table's (same keys) and `linear (paper)` its runs
                 # before (MO-TRDT's `linear (paper)` stays its main column: its `detached` is below ODT-O over
                 # mini9, IQM -1.7); hopper-medium-expert's MO-DT detached runs are screen30's (same keys):
                 #   sb3-modt benchmark mini9 --only aux_gradient --reuse-from benchmarks/results/screen30 --dry-run
    algorithms: [MO-DT, MO-TRDT]
    settings:
      linear (paper): {aux_gradient: linear}
      detached: {aux_gradient: detached}
  detached_state_return:  # MO-TRDT's `detached` holds hopper-medium-expert but is 1.7 below ODT-O over mini9; with it
                          # MO-TRDT's shared layers learn what ODT-O's do, plus the region tokens. Here the region
                          # objective J_3 (a coarsening of the action, §4.2) keeps its gradient on the shared
                          # layers, the state and return heads learn on detached features: the test of MO-TRDT's
                          # own objective once the ones that model the env are kept off. Screened first on the four
                          # datasets where `detached` and ODT-O differ most; the other two columns are the
                          # aux_gradient ablation's rows (same keys):
                          #   python benchmarks/suite_cost.py mini9 --only detached_state_return --from benchmarks/results/mini9
                          # Stopped at 15 of 20 runs (2026-12-22): hopper-medium-expert seed 3 fell to 59.8, out of the gate.
    algorithms: [MO-TRDT]
    settings:
      linear (paper): {aux_gradient: linear}
      detached: {aux_gradient: detached}
      detached_state_return: {aux_gradient: detached_state_return}
    datasets: [hopper-medium-expert-mini, halfcheetah-medium-replay-mini, halfcheetah-medium-expert-mini,
               walker2d-medium-replay-mini]
  aux_anneal:  # the auxiliary gradient into the shared layers from full weight to 0 over 2,500 updates, detached
               # after (Chen's initialisation), on the two datasets where the linear rule helps and hurts most,
               # seed 1 (a falling one): halfcheetah-medium-replay learns faster with it (2,500 updates: MO-DT
               # 20.2, ODT-O 7.2), hopper-medium-expert falls after 2,500 (mini9 seed 1: 91.8, 21.0). The
               # runs were the aux_gradient ablation's `anneal 2500` column (same keys)
    algorithms: [MO-DT]
    settings:
      linear (paper): {aux_gradient: linear}
      anneal 2500: {aux_anneal_updates: 2500, aux_gradient: linear}
    seeds: [1]
    datasets: [hopper-medium-expert-mini, halfcheetah-medium-replay-mini]
  dt_init:  # issue 30's Deliver 0, the strongest DT: GPT-2's N(0, 0.02) initialisation of every layer (the
            # timestep embedding included) against Chen et al.'s (nn.Embedding's N(0, 1); the main table's). On
            # hopper-medium-expert-mini, seeds 0-2 (screen30): 85.0 +- 29.8 against 54.3. The GPT-2 runs there
            # are screen30's (same keys):
            #   sb3-modt benchmark mini9 --only dt_init --reuse-from benchmarks/results/screen30 --dry-run
    algorithms: [DT]
    settings:
      Chen's (main table): {}
      GPT-2's: {policy_kwargs: {init: gpt2}}
  prompt_detached:  # MO-TRDT's `detached` is 1.7 below ODT-O over mini9, and it loses most on HalfCheetah, where
                    # the MO models are prompted at the paper's D4RL number, 12000 (twice this data's expert),
                    # while DT and ODT-O get 6000. The paper's rule (the expert's return on HalfCheetah) gives
                    # 6000 on this data; with the linear rule it lifted MO-TRDT there (the `prompt` ablation:
                    # 42.3 +- 1.7 against 37.6 +- 8.1). The 12000 column is the aux_gradient ablation's rows
                    # (same keys). Screened first on halfcheetah-medium-expert and -medium-replay, seeds 0-2:
                    #   sb3-modt benchmark mini9 --only prompt_detached --seeds 3 --datasets halfcheetah-medium-expert-mini halfcheetah-medium-replay-mini
                    # Screened 2026-12-22 and not extended: the six runs sum 168.2 at 6000, 170.2 at 12000.
    algorithms: [MO-TRDT]
    settings:
      detached, paper's D4RL prompt 12000: {aux_gradient: detached}
      detached, the paper's rule on this data 6000: {aux_gradient: detached, target_return: 6000}
    datasets: [halfcheetah-medium-mini, halfcheetah-medium-replay-mini, halfcheetah-medium-expert-mini]
