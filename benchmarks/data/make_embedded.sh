#!/usr/bin/env bash
# Rebuild the datasets shipped in sb3_modt/data/embedded/: random, medium, medium-replay, expert and
# medium-expert (= medium + expert, stored once) of Hopper-v5, Walker2d-v5 and HalfCheetah-v5, and the
# discrete-action LunarLander-v3's medium, medium-replay, expert and medium-expert. Run from the repository
# root; each env is one resumable job (a killed run continues from its last checkpoint when the same
# command runs again):
#
#     bash benchmarks/data/make_embedded.sh                   # every env, one after the other
#     bash benchmarks/data/make_embedded.sh Walker2d-v5       # one env
#     bash benchmarks/data/make_embedded.sh LunarLander-v3    # 29 min of training + 52 s (2-core EPYC, shared)
#     bash benchmarks/data/make_embedded.sh MiniGrid-DoorKey-5x5
#
# One training run per env serves every level; it lives in collect_work/ (gitignored).
#
# The behaviour learner is ppo_tanh: PPO whose Gaussian acts through tanh, the squashed-Gaussian family of
# D4RL's SAC policies, so the actions lie inside the bounds (the clipped Gaussian of plain PPO put a third
# of Hopper's actions exactly on +-1). Hopper and Walker2d: 8 envs, n_steps 512, batch 64. HalfCheetah:
# rl-zoo's tuned PPO for it (1 env, observation normalization, 256x256 ReLU networks, log_std_init -2;
# its normalization is inside the policy, so the datasets keep the raw observations). SAC itself, the
# collector's default, reached Hopper-v5 476 and Walker2d-v5 361 after 32,500 updates (140k env steps
# with 4 envs) in the hour the machine that built these sets could give it, while ppo_tanh reaches the
# levels in minutes.
#
# Sizes (three envs under 60 MB): random 20k transitions, Hopper's other levels 100k, Walker2d's and
# HalfCheetah's 65k. Hopper's random and Walker2d's sets were collected at 100k and cut with
# benchmarks/data/shrink_embedded.py: a rollout level's first N transitions are exactly what --steps N
# writes, Walker2d's medium-replay was thinned a second time (see each card's "derived").
set -euo pipefail
cd "$(dirname "$0")/../.."

PYTHON=${PYTHON:-python}
# The collect command runs torch on one thread; nice keeps a shared machine usable.
NICE=(nice -n 10)
NOTE="D4RL trained its behaviour policies with SAC, whose tanh-squashed actions lie inside the bounds; this recipe trains PPO (8 envs) acting through the same tanh (ppo_tanh), because SB3's SAC reaches the levels far too slowly on the 2-core machine that built it."

collect_env() {  # env id, training steps, steps between checkpoints, transitions per level, extra flags...
    local env=$1 train=$2 freq=$3 steps=$4
    shift 4
    for level in ${LEVELS:-random medium medium-replay expert medium-expert}; do
        "${NICE[@]}" "$PYTHON" -m sb3_modt.cli collect --env "$env" --level "$level" \
            --steps "$([ "$level" = random ] && echo 20000 || echo "$steps")" --seed 0 \
            --algo "${ALGO:-ppo_tanh}" --train-steps "$train" --eval-freq "$freq" --eval-episodes 10 \
            --confirm-episodes 30 --out sb3_modt/data/embedded --suffix=-mini --work-dir collect_work --no-progress \
            --note "$NOTE" "$@"
    done
}

NOTE_HALFCHEETAH="D4RL trained its behaviour policies with SAC, whose tanh-squashed actions lie inside the bounds; this recipe trains PPO (1 env, rl-zoo's HalfCheetah hyperparameters, observation normalization inside the policy) acting through the same tanh (ppo_tanh), because SB3's SAC reaches the levels far too slowly on the 2-core machine that built it."
HALFCHEETAH_PPO='{"normalize_observations": true, "batch_size": 64, "n_steps": 512, "gamma": 0.98,
 "learning_rate": 2.0633e-05, "ent_coef": 0.000401762, "clip_range": 0.1, "n_epochs": 20, "gae_lambda": 0.92,
 "max_grad_norm": 0.8, "vf_coef": 0.58096, "policy_kwargs": {"log_std_init": -2, "ortho_init": false,
 "activation_fn": "relu", "net_arch": {"pi": [256, 256], "vf": [256, 256]}}}'

hopper() { collect_env Hopper-v5 1000000 25000 100000 --medium-threshold 33.3333 --medium-max-threshold 70; }
walker2d() { collect_env Walker2d-v5 2000000 50000 65000 --medium-threshold 33.3333 --medium-max-threshold 70; }
halfcheetah() {
    collect_env HalfCheetah-v5 1000000 25000 65000 --n-envs 1 --algo-kwargs "$HALFCHEETAH_PPO" \
        --medium-threshold 20 --medium-max-threshold 70 --note "$NOTE_HALFCHEETAH"
}

# LunarLander-v3 (Discrete(4) actions, needs gymnasium[box2d]): plain PPO (discrete actions need no tanh) with
# rl-zoo's tuned hyperparameters for LunarLander (16 envs, n_steps 1024, batch 64, 4 epochs, gamma 0.999,
# gae_lambda 0.98, ent_coef 0.01; 1M steps). Three levels (no random set): D4RL has no scores for it, so the
# medium band is on the run-relative scale (0 = uniform random actions, 100 = the expert checkpoint, both
# measured by the collector and written in each card's reference_returns).
NOTE_LUNARLANDER="Discrete actions: the behaviour learner is SB3's PPO with rl-zoo's LunarLander hyperparameters (16 envs, 1M steps). D4RL has no reference scores for LunarLander: level_score and reference_returns use the random and expert returns this collector measured."
LUNARLANDER_PPO='{"n_steps": 1024, "batch_size": 64, "gae_lambda": 0.98, "gamma": 0.999, "n_epochs": 4, "ent_coef": 0.01}'
lunarlander() {
    LEVELS="medium medium-replay expert medium-expert" ALGO=ppo NOTE="$NOTE_LUNARLANDER" \
        collect_env LunarLander-v3 1000000 20000 30000 --n-envs 16 --algo-kwargs "$LUNARLANDER_PPO" \
        --medium-threshold 33.3333 --medium-max-threshold 70
}

# MiniGrid-DoorKey-5x5 (Dict observations: a 7x7x3 uint8 view and a Discrete(4) direction; Discrete(7) actions;
# needs minigrid): its mission string is the same sentence in every episode and is dropped by the wrapper the
# id names (sb3_modt.envs.DropMission), at collection and at evaluation alike. Plain PPO with MultiInputPolicy
# (MiniGrid's 7x7 view through the small MinAtarCNN of sb3_modt's MultiInputExtractor, 64 features) and rl-zoo's
# MiniGrid hyperparameters (8 envs, n_steps 128, batch 64, 10 epochs, gamma 0.99, gae_lambda 0.95, lr 2.5e-4,
# no entropy bonus); 163,840 steps. Levels on the run-relative scale, as for LunarLander.
NOTE_MINIGRID="Dict observations without MiniGrid's mission (a Text entry, the same sentence in every episode of the env), dropped by sb3_modt.envs.DropMission. The behaviour learner is SB3's PPO (MultiInputPolicy, rl-zoo's MiniGrid hyperparameters). D4RL has no reference scores for MiniGrid: level_score and reference_returns use the random and expert returns this collector measured; returns are MiniGrid's raw ones (1 - 0.9 * steps / max_steps on reaching the goal, else 0)."
MINIGRID_PPO='{"n_steps": 128, "batch_size": 64, "gae_lambda": 0.95, "gamma": 0.99, "n_epochs": 10, "ent_coef": 0.0,
 "learning_rate": 0.00025, "clip_range": 0.2, "policy_kwargs": {"features_extractor_kwargs": {"cnn_output_dim": 64}}}'
minigrid() {
    LEVELS="medium medium-replay expert medium-expert" ALGO=ppo NOTE="$NOTE_MINIGRID" \
        collect_env sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0 163840 4096 30000 --n-envs 8 \
        --algo-kwargs "$MINIGRID_PPO" --prefix minigrid-doorkey-5x5 --medium-threshold 33.3333 --medium-max-threshold 70
}

case "${1:-all}" in
    Hopper-v5) hopper ;;
    Walker2d-v5) walker2d ;;
    HalfCheetah-v5) halfcheetah ;;
    LunarLander-v3) lunarlander ;;
    MiniGrid-DoorKey-5x5) minigrid ;;
    all) hopper && walker2d && halfcheetah && lunarlander && minigrid ;;
    *) echo "usage: $0 [Hopper-v5|Walker2d-v5|HalfCheetah-v5|LunarLander-v3|MiniGrid-DoorKey-5x5]" >&2; exit 2 ;;
esac
du -ch sb3_modt/data/embedded/*.npz sb3_modt/data/embedded/*.json | tail -1
