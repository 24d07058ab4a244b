# Probe behind the README: is the ~21.7 on hopper-medium-expert-mini the action likelihood or the auxiliary objectives?
#   nice -n 10 sb3-modt benchmark probe_medium_expert --threads 1 --out benchmarks/results/probe_medium_expert
name: probe_medium_expert
description: MO-DT on hopper-medium-expert-mini with its action objective alone (censored likelihood, reward subtraction) and with the tanh likelihood; seed 0, 10 episodes. Where does the medium-expert failure come from?
seeds: 1
updates: 1000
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
  MO-DT-action-only: {class: MODT, kwargs: {loss_weights: [1.0, 0.0, 0.0], return_mode: subtract, aux_gradient: linear}}
  MO-DT-tanh-mean: {class: MODT, kwargs: {action_likelihood: tanh, aux_gradient: linear}}
