#!/usr/bin/env bash
# Rebuild the datasets shipped in sb3_modt/data/embedded/: random, medium, medium-replay, expert and
# medium-expert (= medium + expert, stored once) of Hopper-v5 and Walker2d-v5. Run from the repository
# root; each env is one resumable job (a killed run continues from its last checkpoint when the same
# command runs again):
#
#     bash benchmarks/make_embedded.sh                # both envs, one after the other
#     bash benchmarks/make_embedded.sh Walker2d-v5    # one env
#
# One training run per env serves every level; it lives in collect_work/ (gitignored).
#
# The behaviour learner is ppo_tanh: PPO (8 envs, n_steps 512, batch 64) whose Gaussian acts through
# tanh, the squashed-Gaussian family of D4RL's SAC policies, so the actions lie inside the bounds (the
# clipped Gaussian of plain PPO put a third of Hopper's actions exactly on +-1). SAC itself, the
# collector's default, reached Hopper-v5 476 and Walker2d-v5 361 after 32,500 updates (140k env steps
# with 4 envs) in the hour the machine that built these sets could give it, while ppo_tanh reaches the
# levels in minutes. HalfCheetah-v5 is not built yet: PPO without observation normalization stayed far
# below D4RL's medium band (667, normalized 7.6, after 350k steps).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python}
# The collect command runs torch on one thread; nice keeps a shared machine usable.
NICE=(nice -n 10)
NOTE="D4RL trained its behaviour policies with SAC, whose tanh-squashed actions lie inside the bounds; this recipe trains PPO (8 envs) acting through the same tanh (ppo_tanh), because SB3's SAC reaches the levels far too slowly on the 2-core machine that built it."

collect_env() {  # env id, training steps, steps between checkpoints
    "${NICE[@]}" "$PYTHON" -m sb3_modt.cli collect --env "$1" --level all --steps 100000 --seed 0 \
        --algo ppo_tanh --train-steps "$2" --eval-freq "$3" --eval-episodes 10 --confirm-episodes 30 \
        --medium-threshold 33.3333 --medium-max-threshold 70 \
        --out sb3_modt/data/embedded --suffix=-mini --work-dir collect_work --no-progress --note "$NOTE"
}

case "${1:-all}" in
    Hopper-v5) collect_env Hopper-v5 1000000 25000 ;;
    Walker2d-v5) collect_env Walker2d-v5 2000000 50000 ;;
    all)
        collect_env Hopper-v5 1000000 25000
        collect_env Walker2d-v5 2000000 50000
        ;;
    *) echo "usage: $0 [Hopper-v5|Walker2d-v5]" >&2; exit 2 ;;
esac
du -ch sb3_modt/data/embedded/*.npz sb3_modt/data/embedded/*.json | tail -1
