# All six algorithms of the paper's Table 1 on the embedded Hopper datasets, 5 seeds, with the
# paper's ablations on 2 seeds; sized to run in the background on 2 CPU cores in a few hours
# (resumable: stop it at any time, the same command continues).
#   nice -n 10 sb3-modt benchmark mini --threads 1 --out benchmarks/results/mini
name: mini
description: >
  BC, 10%BC, DT, ODT-O, MO-DT and MO-TRDT on the embedded Hopper datasets (Gymnasium Hopper-v5),
  5 seeds, a small transformer (embedding 64, 2 blocks, 4 heads, K=20, batch 64) trained for
  1000 updates, final policy evaluated over 20 episodes. The loss-balance settings of MO-DT and
  MO-TRDT on all three datasets, 5 seeds. Ablations on hopper-medium-replay-mini
  (the paper ablates on the medium-replay datasets), 2 seeds: Gaussian vs
  deterministic state/return heads (Fig. 4a), 1 vs 4 attention heads (Fig. 4b), predicted next
  return vs reward subtraction, and MO-TRDT's number of bins.
seeds: 5
updates: 1000
eval_episodes: 20
eval_envs: 10
datasets:
  - hopper-medium-mini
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
  BC: {class: BC}
  10%BC: {class: BC, kwargs: {top_fraction: 0.1}}
  DT: {class: DT}
  ODT-O: {class: ODTO}
  MO-DT: {class: MODT, kwargs: {aux_gradient: linear}}  # the paper's linear scalarization (MODT's default is detached)
  MO-TRDT: {class: MOTRDT}
ablations:
  balance:        # the choices the paper leaves open that set how the objectives share the gradient
    algorithms: [MO-DT]
    settings:
      as landed (tanh, sum, floor -5): {action_likelihood: tanh, nll_reduction: sum, aux_log_std_min: -5.0}
      gaussian, mean, floor 0: {action_likelihood: gaussian, nll_reduction: mean, aux_log_std_min: 0.0}
      censored, mean, floor 0: {action_likelihood: censored, nll_reduction: mean, aux_log_std_min: 0.0}
      tanh, mean, floor 0: {action_likelihood: tanh, nll_reduction: mean, aux_log_std_min: 0.0}
  balance_paper:  # the paper read literally where it is silent: plain Gaussian, summed NLLs, floor -5; 3 seeds
    algorithms: [MO-DT]
    settings:
      paper literal (gaussian, sum, floor -5): {action_likelihood: gaussian, nll_reduction: sum, aux_log_std_min: -5.0}
      tanh, mean, floor 0: {action_likelihood: tanh, nll_reduction: mean, aux_log_std_min: 0.0}
    seeds: [0, 1, 2]
  balance_motrdt:
    algorithms: [MO-TRDT]
    settings:
      censored, mean, floor 0: {action_likelihood: censored, nll_reduction: mean, aux_log_std_min: 0.0}
      tanh, mean, floor 0: {action_likelihood: tanh, nll_reduction: mean, aux_log_std_min: 0.0}
  balance_motrdt_landed:  # MO-TRDT's loss as it landed, 3 seeds
    algorithms: [MO-TRDT]
    settings:
      as landed (tanh, sum, floor -5): {action_likelihood: tanh, nll_reduction: sum, aux_log_std_min: -5.0}
      tanh, mean, floor 0: {action_likelihood: tanh, nll_reduction: mean, aux_log_std_min: 0.0}
    seeds: [0, 1, 2]
  balance_motrdt_gaussian:  # the plain Gaussian, 2 seeds
    algorithms: [MO-TRDT]
    settings:
      gaussian, mean, floor 0: {action_likelihood: gaussian, nll_reduction: mean, aux_log_std_min: 0.0}
      tanh, mean, floor 0: {action_likelihood: tanh, nll_reduction: mean, aux_log_std_min: 0.0}
    seeds: [0, 1]
  state_from:     # J_1's reading: s_{t+1} from a_t (the paper's rho) vs s_t from g_t (a deviation)
    algorithms: [MO-DT]
    settings: {a_t -> s_t+1: {state_from: action}, g_t -> s_t: {state_from: return}}
    seeds: 2
    datasets: [hopper-medium-replay-mini]
  action_only:    # DT's objective inside MO-DT's code: J_DT alone, reward subtraction
    algorithms: [MO-DT]
    settings: {MO-DT: {}, J_DT only: {loss_weights: [1.0, 0.0, 0.0], return_mode: subtract}}
    seeds: 2
    datasets: [hopper-medium-replay-mini]
  heads:          # Fig. 4a: Gaussian vs deterministic (MSE) state and return heads
    algorithms: [MO-DT, MO-TRDT]
    settings: {gaussian: {head: gaussian}, deterministic: {head: deterministic}}
    seeds: 2
    datasets: [hopper-medium-replay-mini]
  attention_heads:  # Fig. 4b: 1 vs 4 attention heads
    algorithms: [MO-DT, MO-TRDT]
    settings: {4 heads: {policy_kwargs: {n_head: 4}}, 1 head: {policy_kwargs: {n_head: 1}}}
    seeds: 2
    datasets: [hopper-medium-replay-mini]
  return_mode:    # §4.3: next return from the return head vs DT's g - r
    algorithms: [MO-DT]
    settings: {predicted: {return_mode: predicted}, subtract: {return_mode: subtract}}
    seeds: 2
    datasets: [hopper-medium-replay-mini]
  n_bins:         # MO-TRDT's action-region bins per dimension (paper: 3)
    algorithms: [MO-TRDT]
    settings: {b=2: {n_bins: 2}, b=3: {n_bins: 3}, b=5: {n_bins: 5}}
    seeds: 2
    datasets: [hopper-medium-replay-mini]
attention: {dataset: hopper-medium-mini, algorithms: [DT, MO-DT, MO-TRDT], seed: 0, contexts: 64}
