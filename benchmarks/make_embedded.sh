#!/usr/bin/env bash
# Rebuild the datasets shipped in sb3_modt/data/embedded/ (and, on request, the same recipe for
# HalfCheetah-v5 and Walker2d-v5). Run from the repository root:
#
#     bash benchmarks/make_embedded.sh            # the embedded Hopper-v5 set (~12 min on 2 cores)
#     bash benchmarks/make_embedded.sh all        # also HalfCheetah-v5 and Walker2d-v5, into datasets/
#
# One PPO training run per env and seed serves every level; it lives in collect_work/ (gitignored),
# and a killed run resumes from its last checkpoint when the same command is run again.
#
# Why PPO: D4RL trained its behaviour policies with SAC, which stays the library's default
# (--algo sac), but Stable-Baselines3's SAC runs at ~66 env steps/s on the 2-core development
# machine (100k steps ~ 25 min), while PPO with 8 envs runs at ~1,500-2,500 steps/s and reaches
# D4RL's medium band in minutes. The cards record the algorithm and its settings.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python}
COLLECT=("$PYTHON" -m sb3_modt.cli collect)
# The collector sets torch.set_num_threads(1); nice keeps a shared machine usable.
NICE=(nice -n 10)

# --- embedded Hopper-v5 set: random, medium, medium-replay, expert and medium-expert (= medium + expert, stored once)
"${NICE[@]}" "${COLLECT[@]}" --env Hopper-v5 --level all --steps 100000 --seed 0 \
    --algo ppo --train-steps 1000000 --eval-freq 25000 --eval-episodes 10 --confirm-episodes 30 \
    --medium-threshold 33.3333 --medium-max-threshold 70 \
    --out sb3_modt/data/embedded --suffix=-mini --work-dir collect_work \
    --note "D4RL trained its behaviour policies with SAC (the library default); this recipe uses PPO (8 envs) because SB3's SAC runs at ~66 env steps/s on the 2-core machine that built it, PPO at ~2,000."
du -ch sb3_modt/data/embedded/*.npz sb3_modt/data/embedded/*.json | tail -1

if [[ "${1:-}" == "all" ]]; then
    # --- the same recipe for the other two D4RL locomotion envs (documented, not run for the embedded set).
    # Walker2d-v5: not run here; 2M PPO steps (~20-40 min on 2 cores) to leave room for the expert level.
    "${NICE[@]}" "${COLLECT[@]}" --env Walker2d-v5 --level all --steps 100000 --seed 0 \
        --algo ppo --train-steps 2000000 --eval-freq 50000 --eval-episodes 10 --confirm-episodes 30 \
        --out datasets --suffix=-mini --work-dir collect_work
    # HalfCheetah-v5: not run here; untuned PPO without observation normalization may stay below D4RL's
    # medium band (normalized 33, return ~3,900), so this uses SAC as D4RL did: ~4 hours at ~66 steps/s.
    # Both were smoke-tested on a tiny budget (--train-steps 4096 --steps 1000).
    "${NICE[@]}" "${COLLECT[@]}" --env HalfCheetah-v5 --level all --steps 100000 --seed 0 \
        --algo sac --train-steps 1000000 --eval-freq 25000 --eval-episodes 10 --confirm-episodes 30 \
        --out datasets --suffix=-mini --work-dir collect_work
fi
