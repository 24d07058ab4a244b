# Issue 30's diagnostic of MO-DT's falls on hopper-medium-expert-mini: mini9's MO-DT (the paper's linear
# scalarization, Chen et al.'s initialisation) on the two seeds that fall there in mini9 (1 and 4: 76.0 /
# 91.8 / 21.0 and 85.1 / 22.7 / 27.1 after 1,000 / 2,500 / 5,000 updates), evaluated every 250 updates
# from 1,000 to 5,000 (10 episodes each). Each evaluation row also holds the gradient measures
# (grad_norms, grad_groups: per parameter group the cosine of the action and auxiliary gradients and the
# action's share) and the heads' probes (return_error, state_error, action_rtg_sensitivity), on 256
# windows without dropout. `python benchmarks/studies/fall_trace.py` prints them against the score.
#   nice -n 10 sb3-modt benchmark fall30 --threads 1 --workers 1 --out benchmarks/results/fall30
name: fall30
description: >
  MO-DT (mini9's settings) on hopper-medium-expert-mini, seeds 1 and 4, evaluated every 250 updates from
  1,000 to 5,000 with the gradient and head diagnostics at each evaluation.
seeds: [1, 4]
budgets: [1000, 1250, 1500, 1750, 2000, 2250, 2500, 2750, 3000, 3250, 3500, 3750, 4000, 4250, 4500, 4750, 5000]
eval_episodes: 10
eval_envs: 10
datasets:
  - hopper-medium-expert-mini
defaults:
  transformer:
    batch_size: 64
    context_len: 20
    learning_rate: 0.001
    warmup_steps: 200
    policy_kwargs: {embed_dim: 64, n_layer: 2, n_head: 4, dropout: 0.1}
algorithms:
  MO-DT: {class: MODT, kwargs: {aux_gradient: linear}}  # the paper's linear scalarization (MODT's default is detached)
