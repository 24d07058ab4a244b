"""BC on the shipped MiniGrid expert set with and without SB3's 1/255 image scaling (the zoo entries' choice).

    python benchmarks/data/minigrid_scaling.py

MiniGrid's 7x7x3 view is a Box(0, 255) of uint8, so SB3's ``preprocess_obs`` divides it by 255, as it would a
frame of pixels; but it holds object, colour and state indices (0..10), which then reach the network as values
under 0.04. For each scaling (``normalize_images``) and learning rate, BC (the package's default MLP over
``MultiInputExtractor``'s features, batch 64, seed 0) trains 2,000 updates on ``minigrid-doorkey-5x5-expert-mini``;
the script prints its action NLL on a training batch and its mean return over 10 evaluation episodes (greedy
actions, seed 0) in the dataset's env. Needs ``minigrid``; one PyTorch thread, about two CPU-minutes.
"""

from __future__ import annotations

import torch as th

from sb3_modt import BC
from sb3_modt.data import load_dataset
from sb3_modt.evaluation import evaluate

UPDATES = 2_000
EPISODES = 10


def main() -> None:
    th.set_num_threads(1)
    dataset = load_dataset("minigrid-doorkey-5x5-expert-mini")
    print(f"| normalize_images | learning rate | action NLL after {UPDATES:,} updates | return ({EPISODES} episodes) |")
    print("|---|---:|---:|---:|")
    for scaled in (True, False):
        for learning_rate in (1e-4, 1e-3):
            model = BC(
                "MultiInputPolicy",
                dataset=dataset,
                batch_size=64,
                seed=0,
                learning_rate=learning_rate,
                policy_kwargs={"normalize_images": scaled},
            )
            model.learn(UPDATES)
            result = evaluate(model, n_episodes=EPISODES, seed=0)
            nll = float(model.train(1)["action_nll"])  # the next batch's loss, before its update
            print(f"| {scaled} | {learning_rate:g} | {nll:.3f} | {result.mean_return:.3f} |", flush=True)


if __name__ == "__main__":
    main()
