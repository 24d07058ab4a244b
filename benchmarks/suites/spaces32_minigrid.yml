# Issue 32's study on the shipped Dict-observation MiniGrid-DoorKey-5x5 (no mission) data:
# BC, 10%BC, DT, ODT-O and MO-DT (MO-TRDT refuses discrete actions: its regions would be the actions
# themselves) at the zoo entries' CPU size (embedding 64, 2 blocks, 2 heads, K=20, batch 64), 5 seeds,
# each run evaluated over 20 episodes after 1,000 and 2,000 updates of one training. Scores are on the
# datasets' own level scale (0: the collector's random policy, 100: its expert: the cards' reference_returns,
# copied below as each dataset's ref_min_score and ref_max_score), not D4RL's, which has no such envs; the raw
# returns are in results.csv.
# Price it first:   python benchmarks/suite_cost.py spaces32_minigrid --from benchmarks/results/mini9
#   nice -n 10 sb3-modt benchmark spaces32_minigrid --threads 1 --workers 1 --out benchmarks/results/spaces32_minigrid
name: spaces32_minigrid
description: >
  BC, 10%BC, DT, ODT-O and MO-DT on the shipped minigrid-doorkey-5x5 medium, medium-replay and medium-expert data, a small
  transformer (embedding 64, 2 blocks, 2 heads, K=20, batch 64), 5 seeds, 20 evaluation episodes after
  1,000 and 2,000 updates.
seeds: [0, 1, 2, 3, 4]
budgets: [1000, 2000]
eval_episodes: 20
eval_envs: 10
datasets:
  - {name: minigrid-doorkey-5x5-medium-mini, ref_min_score: 0.0234, ref_max_score: 0.9593}
  - {name: minigrid-doorkey-5x5-medium-replay-mini, ref_min_score: 0.0234, ref_max_score: 0.9593}
  - {name: minigrid-doorkey-5x5-medium-expert-mini, ref_min_score: 0.0234, ref_max_score: 0.9593}
defaults:
  transformer:
    batch_size: 64
    context_len: 20
    learning_rate: 0.001
    warmup_steps: 200
    target_return: 1.0
    reward_scale: 1.0
    policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 2, dropout: 0.1, normalize_images: false}
  mlp:
    batch_size: 256
    learning_rate: 0.001
    policy_kwargs: {net_arch: [256, 256], dropout: 0.1, normalize_images: false}
algorithms:
  BC: {class: BC}
  10%BC: {class: BC, kwargs: {top_fraction: 0.1}}
  DT: {class: DT}
  ODT-O: {class: ODTO}
  MO-DT: {class: MODT}
ablations:
  timestep:  # ODT-O's and MO-DT's transformers have no positional input (the paper's and ODT's choice). In a
             # MiniGrid state that the chosen action does not change (forward into a wall, toggle with nothing
             # to toggle) the context fills with identical tokens, and a deterministic policy repeats that action
             # to the step limit: their main runs on medium and medium-replay end every episode at 250 steps with
             # return 0. DT's timestep embedding is an input that still changes there. This gives them DT's;
             # screened on 2 seeds (it did not help: every run still ends at the step limit).
             #   python benchmarks/suite_cost.py spaces32_minigrid --only timestep --from benchmarks/results/spaces32_minigrid
             #   nice -n 10 sb3-modt benchmark spaces32_minigrid --only timestep --threads 1 --workers 1 --out benchmarks/results/spaces32_minigrid
    algorithms: [ODT-O, MO-DT]
    settings:
      no positional input (default): {}
      timestep embedding: {policy_kwargs: {timestep_embedding: true}}
    seeds: [0, 1]
    datasets: [minigrid-doorkey-5x5-medium-mini, minigrid-doorkey-5x5-medium-replay-mini]
  optimizer:  # The other settings in which ODT-O differs from DT here: LAMB with weight decay 5e-4 (ODT's; MO-DT's
              # is the paper's LAMB with 1e-3) against DT's AdamW with 1e-4. This gives ODT-O and MO-DT DT's
              # optimizer; 2 seeds, as the timestep screen.
              #   nice -n 10 sb3-modt benchmark spaces32_minigrid --only optimizer --threads 1 --workers 1 --out benchmarks/results/spaces32_minigrid
    algorithms: [ODT-O, MO-DT]
    settings:
      LAMB (default): {}
      DT's AdamW, weight decay 1e-4: {optimizer: adamw, weight_decay: 0.0001}
    seeds: [0, 1]
    datasets: [minigrid-doorkey-5x5-medium-mini, minigrid-doorkey-5x5-medium-replay-mini]
  dt_settings:  # Neither DT's timestep embedding nor its optimizer alone gets ODT-O or MO-DT off the step limit;
                # ODT-O with both is DT, bit for bit (the same parameters after 20 updates: the same code, the
                # categorical head of every discrete action). This gives MO-DT both; 2 seeds, as the screens above.
                #   nice -n 10 sb3-modt benchmark spaces32_minigrid --only dt_settings --threads 1 --workers 1 --out benchmarks/results/spaces32_minigrid
    algorithms: [MO-DT]
    settings:
      MO-DT (default): {}
      DT's timestep embedding, AdamW and weight decay 1e-4: {optimizer: adamw, weight_decay: 0.0001, policy_kwargs: {timestep_embedding: true}}
    seeds: [0, 1]
    datasets: [minigrid-doorkey-5x5-medium-mini, minigrid-doorkey-5x5-medium-replay-mini]
