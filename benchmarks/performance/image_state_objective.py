"""J_1 on image observations: does the feature target learn the dynamics, and what does it cost per update?

J_1 on frames predicts the next observation's features (the extractor's, with a stop-gradient), read at the
``a_t`` token. On a learnable toy (MinAtar-sized 10 x 10 x 4 binary frames: a ball that bounces, a paddle
the action moves, the ball's last position as its velocity) one MO-DT is trained and, on held-out windows,

- ``J_1`` (the state head's NLL) at the first and the last updates;
- ``pred/copy``: the state head's squared error on the next (normalized) features over that of copying the
  current step's (below 1: it predicts the next frame better than "nothing moves");
- ``feature std``: the raw features' spread over the batch (near 0 would be a collapsed extractor).

Then the milliseconds per update with J_1 (``loss_weights=(1/3, 1/3, 1/3)``) and without (``(1/2, 0, 1/2)``: no
next frames gathered, no extractor pass on them), in interleaved blocks, for the MinAtar-sized model
(MinAtarCNN) and an Atari-sized one (84 x 84 x 4 uint8, NatureCNN).

    python benchmarks/performance/image_state_objective.py              # 400 updates, ~5 min on 2 shared cores
    python benchmarks/performance/image_state_objective.py --updates 100 --rounds 2   # a quick look
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_modt import MODT
from sb3_modt.benchmark.results import machine_info
from sb3_modt.data import TrajectoryDataset

SIDE, STEPS = 10, 30
MODEL = dict(batch_size=32, context_len=8, warmup_steps=20, learning_rate=1e-3, target_return=30.0, seed=0)
TINY = dict(embed_dim=64, n_layer=2, n_head=2, dropout=0.0)


def pong_frames(n_episodes: int, seed: int) -> TrajectoryDataset:
    """Episodes of a one-paddle Pong on 10 x 10 x 4 bool frames (ball, paddle, the ball's last position, empty);
    the behaviour follows the ball 80% of the time; reward 1 when the paddle is under the ball."""
    rng = np.random.default_rng(seed)
    frames, actions, rewards, ends = [], [], [], []
    for _ in range(n_episodes):
        ball, velocity = rng.integers(0, SIDE - 1, 2), rng.choice([-1, 1], 2)
        previous, paddle = ball.copy(), int(rng.integers(SIDE))
        for _ in range(STEPS):
            frame = np.zeros((SIDE, SIDE, 4), dtype=bool)
            frame[ball[0], ball[1], 0] = frame[SIDE - 1, paddle, 1] = frame[previous[0], previous[1], 2] = True
            action = int(np.sign(ball[1] - paddle) + 1) if rng.random() < 0.8 else int(rng.integers(3))
            frames.append(frame)
            actions.append(action)
            rewards.append(float(paddle == ball[1]))
            paddle = int(np.clip(paddle + action - 1, 0, SIDE - 1))
            previous = ball.copy()
            for axis in range(2):
                if not 0 <= ball[axis] + velocity[axis] < SIDE:
                    velocity[axis] *= -1
                ball[axis] += velocity[axis]
        ends.append(len(frames))
    terminals = np.zeros(len(frames), dtype=bool)
    terminals[np.asarray(ends) - 1] = True
    return TrajectoryDataset.from_arrays(
        np.stack(frames), np.asarray(actions), np.asarray(rewards, np.float32), terminals,
        observation_space=spaces.Box(0, 1, (SIDE, SIDE, 4), dtype=bool), action_space=spaces.Discrete(3),
        name="pong-10x10",
    )  # fmt: skip


@th.no_grad()
def held_out(model: MODT, dataset: TrajectoryDataset) -> dict[str, float]:
    """J_1, the state head's error over copying the current features, and the features' spread, on 256 windows."""
    policy = model.policy
    policy.set_training_mode(False)
    batch = model._batch_to_tensors(model._make_sampler(dataset).sample(256))
    prepared = policy.prepare(batch)
    hidden = model._hidden(prepared)["state_nll"]
    target, mask = prepared["next_observations"], prepared["next_mask"]
    current = policy.feature_target(prepared["observations"])  # the current step's, normalized as the target
    error = lambda guess: float(((guess - target) ** 2).mean(-1)[mask].mean())  # noqa: E731
    j1 = float(policy.state_head.loss(hidden, target, mask))
    spread = policy.state_features(prepared["observations"]).float()[prepared["mask"]].std(0).mean()
    policy.set_training_mode(True)
    return {"J_1": j1, "pred/copy": error(policy.state_head.mode(hidden)) / error(current),
            "feature std": float(spread)}  # fmt: skip


def atari_frames(n: int = 240, seed: int = 0) -> TrajectoryDataset:
    rng = np.random.default_rng(seed)
    terminals = np.zeros(n, dtype=bool)
    terminals[STEPS - 1 :: STEPS] = True
    return TrajectoryDataset.from_arrays(
        rng.integers(0, 256, (n, 84, 84, 4), dtype=np.uint8), rng.integers(0, 6, n), np.ones(n, np.float32),
        terminals, observation_space=spaces.Box(0, 255, (84, 84, 4), np.uint8), action_space=spaces.Discrete(6),
    )  # fmt: skip


def cost(dataset: TrajectoryDataset, block: int, rounds: int, **extra: object) -> dict[str, float]:
    """Median milliseconds per update with and without J_1, in interleaved blocks."""
    weights = {"with J_1": (1 / 3, 1 / 3, 1 / 3), "without": (0.5, 0.0, 0.5)}
    models = {name: MODT("TransformerPolicy", dataset=dataset, loss_weights=w, policy_kwargs={**TINY, **extra},
                         **MODEL) for name, w in weights.items()}  # fmt: skip
    times: dict[str, list[float]] = {name: [] for name in models}
    for model in models.values():
        model.train(2)  # warm-up
    for _ in range(rounds):
        for name, model in models.items():
            start = time.perf_counter()
            model.train(block)
            times[name].append((time.perf_counter() - start) / block * 1e3)
    return {name: statistics.median(values) for name, values in times.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--block", type=int, default=10)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    print(machine_info())
    train, test = pong_frames(40, seed=0), pong_frames(10, seed=1)
    model = MODT("TransformerPolicy", dataset=train, policy_kwargs=TINY, **MODEL)
    first = held_out(model, test)
    losses = [model.train(1)["state_nll"] for _ in range(args.updates)]
    last = held_out(model, test)
    print(f"pong-10x10, {args.updates} updates: train J_1 first 10 {np.mean(losses[:10]):.3f}, "
          f"last 10 {np.mean(losses[-10:]):.3f}")  # fmt: skip
    for name in first:
        print(f"  held out {name}: {first[name]:.3f} -> {last[name]:.3f}")
    nature = {"features_extractor_kwargs": {"features_dim": 64}}
    for label, dataset, extra in (
        ("MinAtar-sized 10x10x4, MinAtarCNN", train, {}),
        ("Atari-sized 84x84x4, NatureCNN(features_dim=64)", atari_frames(), nature),
    ):
        times = cost(dataset, args.block, args.rounds, **extra)
        ratio = times["with J_1"] / times["without"]
        print(f"{label}, batch 32 x K 8: {times['with J_1']:.1f} ms/update with J_1, {times['without']:.1f} without "
              f"(x{ratio:.2f})")  # fmt: skip


if __name__ == "__main__":
    main()
