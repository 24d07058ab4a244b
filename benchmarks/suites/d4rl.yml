# The paper's Table 1: 9 D4RL v2 datasets x 8 algorithms x 10 seeds at the paper's size and budget
# (4 blocks, 4 heads, embedding 256, K=20, batch 256, LAMB 1e-4, 1e5 updates). About 1.5-3 days per
# run on a CPU: made for a GPU cluster. CQL and IQL (torchrl's losses, pip install "sb3-modt[baselines]")
# run at their papers' settings on the same data, with the suite's 1e5 updates (their papers train 1e6);
# the table shows the numbers the paper quotes for them beside, as "CQL (reported)" and "IQL (reported)".
#   sb3-modt benchmark d4rl --backend ray --ray-address auto
# Needs the D4RL files on every node ($D4RL_DATASET_DIR or ~/.d4rl/datasets); evaluation runs on the
# Gymnasium v5 envs, so the D4RL v2 reference scores are an approximation.
# Result rows come back to the driver; the models kept for the attention maps are written by the
# worker that trained them, so give --out a folder every node shares (or run `sb3-modt attention` there).
name: d4rl
description: >
  The paper's Table 1 (D4RL v2 locomotion, normalized score, 10 seeds) at the paper's size and budget,
  evaluated on Gymnasium v5 envs; the paper's reported numbers are shown beside, labelled (reported).
seeds: 10
updates: 100000
eval_episodes: 100
eval_envs: 20
reported: paper
resources: {cpus_per_run: 2, gpus_per_run: 0.25}   # four small models share one GPU
datasets:
  - {name: halfcheetah-medium, source: "d4rl:halfcheetah-medium-v2"}
  - {name: hopper-medium, source: "d4rl:hopper-medium-v2"}
  - {name: walker2d-medium, source: "d4rl:walker2d-medium-v2"}
  - {name: halfcheetah-medium-replay, source: "d4rl:halfcheetah-medium-replay-v2"}
  - {name: hopper-medium-replay, source: "d4rl:hopper-medium-replay-v2"}
  - {name: walker2d-medium-replay, source: "d4rl:walker2d-medium-replay-v2"}
  - {name: halfcheetah-medium-expert, source: "d4rl:halfcheetah-medium-expert-v2"}
  - {name: hopper-medium-expert, source: "d4rl:hopper-medium-expert-v2"}
  - {name: walker2d-medium-expert, source: "d4rl:walker2d-medium-expert-v2"}
defaults:
  transformer:      # the paper's appendix
    batch_size: 256
    context_len: 20
    learning_rate: 0.0001
    warmup_steps: 10000
    weight_decay: 0.001
    max_grad_norm: 0.25
    policy_kwargs: {embed_dim: 256, n_layer: 4, n_head: 4, dropout: 0.1, activation: relu}
  mlp:
    batch_size: 256
    learning_rate: 0.0001
    policy_kwargs: {net_arch: [256, 256], dropout: 0.1}
  offline_rl: {}    # IQL and CQL at their papers' settings (the classes' defaults; pip install "sb3-modt[baselines]")
algorithms:
  BC: {class: BC}
  10%BC: {class: BC, kwargs: {top_fraction: 0.1}}
  CQL: {class: CQL}
  IQL: {class: IQL}
  DT: {class: DT}
  ODT-O: {class: ODTO}
  MO-DT: {class: MODT, kwargs: {aux_gradient: linear}}  # the paper's linear scalarization (MODT's default is detached)
  MO-TRDT: {class: MOTRDT}
ablations:
  heads:
    algorithms: [MO-DT, MO-TRDT]
    settings: {gaussian: {head: gaussian}, deterministic: {head: deterministic}}
    seeds: 5
  attention_heads:
    algorithms: [MO-DT, MO-TRDT]
    settings: {4 heads: {policy_kwargs: {n_head: 4}}, 1 head: {policy_kwargs: {n_head: 1}}}
    seeds: 5
  return_mode:
    algorithms: [MO-DT]
    settings: {predicted: {return_mode: predicted}, subtract: {return_mode: subtract}}
    seeds: 5
  n_bins:
    algorithms: [MO-TRDT]
    settings: {b=2: {n_bins: 2}, b=3: {n_bins: 3}, b=5: {n_bins: 5}}
    seeds: 5
attention: {dataset: walker2d-medium, algorithms: [DT, MO-DT, MO-TRDT], seed: 0, contexts: 256}
