"""How well MO-DT's (or MO-TRDT's) return head tracks the return it is conditioned on, and what that does at
inference.

MO-DT replaces the return prompt by its own prediction after the first step (paper §4.3). This probe
trains one MODT or MOTRDT (the ``mini`` suite's settings by default), then reports

- on training windows: the error of the predicted next return ``ĝ_{t+1}`` against the data's
  ``g_{t+1} = g_t - r_t``, and the slope of ``ĝ_{t+1}`` on ``g_t`` (1 means the head follows its input);
- for each return prompt: the head's ``ĝ_2`` after the first step, and the episode's normalized score
  and length with the predicted returns (the paper's inference) and with reward subtraction (DT's);
- for each prompt, the return the policy aims for along its episodes with predicted returns: ``ĝ_t`` plus
  the rewards collected before ``t`` (with reward subtraction this is the prompt at every step; a fall
  shows the predicted returns drifting away from the prompt), averaged over the episodes still running.

    python benchmarks/studies/return_probe.py --dataset hopper-medium-expert-mini
    python benchmarks/studies/return_probe.py --algorithm MOTRDT --dataset halfcheetah-medium-expert-mini --updates 5000
"""

from __future__ import annotations

import argparse

import numpy as np
import torch as th

from sb3_modt import MODT, MOTRDT
from sb3_modt.data import load_dataset
from sb3_modt.evaluation import evaluate, make_vec_env


def training_fit(model: MODT, batches: int = 8) -> tuple[float, float, float]:
    """(mean |ĝ_{t+1} - g_{t+1}|, the same for a constant predictor, slope of ĝ_{t+1} on g_t), return units."""
    policy, scale = model.policy, model.reward_scale
    predicted, target, conditioned = [], [], []
    policy.set_training_mode(False)
    with th.no_grad():
        for _ in range(batches):
            batch = model._batch_to_tensors(model.sampler.sample(256))
            hidden = model._hidden(policy.prepare(batch))
            mask = batch["mask"]
            guess = policy.return_head.mode(hidden["return_nll"]).squeeze(-1) / scale
            predicted.append(guess[mask])
            target.append(batch["next_returns"][mask])
            conditioned.append(batch["returns_to_go"][mask])
    pred, true, given = (th.cat(values).double().numpy() for values in (predicted, target, conditioned))
    slope = np.polyfit(given, pred, 1)[0]
    return float(np.abs(pred - true).mean()), float(np.abs(true - true.mean()).mean()), float(slope)


def first_prediction(model: MODT, env_id: str, prompt: float, seed: int) -> float:
    """ĝ_2 after the first action of an episode started with the prompt."""
    env = make_vec_env(env_id, 1, seed=seed)
    model.target_return, model.return_mode = prompt, "predicted"
    _, state = model.predict(env.reset(), state=None, episode_start=np.ones(1, dtype=bool))
    env.close()
    return float(state.next_return[0] / model.reward_scale)


TRACE_STEPS = (1, 10, 100, 300, 600, 999)


def aimed_returns(model: MODT, env_id: str, prompt: float, seed: int, n_envs: int) -> dict[int, float]:
    """Step -> mean over the episodes still running of ``ĝ_t + sum of the rewards before t`` (return units),
    with predicted returns, at the steps of :data:`TRACE_STEPS` the episodes reach."""
    env = make_vec_env(env_id, n_envs, seed=seed)
    model.target_return, model.return_mode = prompt, "predicted"
    obs, state = env.reset(), None
    start, running, collected = np.ones(n_envs, dtype=bool), np.ones(n_envs, dtype=bool), np.zeros(n_envs)
    aimed: dict[int, float] = {}
    for step in range(1, max(TRACE_STEPS) + 1):
        action, state = model.predict(obs, state=state, episode_start=start)
        obs, rewards, dones, _ = env.step(action)
        collected += rewards * running
        # after step t's action: ĝ_{t+1} conditions step t+1, and the rewards of steps 1..t are in
        if step in TRACE_STEPS and running.any():
            aimed[step] = float((state.next_return[running] / model.reward_scale + collected[running]).mean())
        running &= ~dones
        start = np.zeros(n_envs, dtype=bool)
        if not running.any():
            break
    env.close()
    return aimed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", choices=("MODT", "MOTRDT"), default="MODT")
    parser.add_argument("--dataset", default="hopper-medium-expert-mini")
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--prompts", default="", help="comma-separated return prompts (default: 1x and 2x the "
                        "dataset's best episode return, and the paper's prompt)")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--loss-weights", default="", help="comma-separated lambdas (default: the class's)")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)

    dataset = load_dataset(args.dataset)
    model = {"MODT": MODT, "MOTRDT": MOTRDT}[args.algorithm](
        "TransformerPolicy", dataset=dataset, batch_size=64, context_len=20, learning_rate=1e-3, warmup_steps=200,
        seed=args.seed, policy_kwargs={"embed_dim": 64, "n_layer": 2, "n_head": 4, "dropout": 0.1},
        **({"loss_weights": [float(w) for w in args.loss_weights.split(",")]} if args.loss_weights else {}),
    )  # fmt: skip
    paper_prompt = float(model.target_return)
    best = float(max(episode.rewards.sum() for episode in dataset.episodes))
    model.train(args.updates)
    prompts = [float(p) for p in args.prompts.split(",")] if args.prompts else [best, 2 * best, paper_prompt]

    error, baseline, slope = training_fit(model)
    print(f"{args.algorithm}, {args.dataset}, {args.updates} updates (mini settings), seed {args.seed}, "
          f"loss weights {model.loss_weights}")  # fmt: skip
    print(f"best episode return in the data: {best:,.0f}; paper's prompt: {paper_prompt:,.0f}\n")
    print("On training windows (2,048 windows): mean |ĝ_{t+1} - g_{t+1}| = "
          f"{error:,.1f} (a constant guess: {baseline:,.1f}); slope of ĝ_{{t+1}} on g_t = {slope:.2f}\n")  # fmt: skip
    print("| prompt g_1 | ĝ_2 after step 1 | score, predicted returns | length | score, g - r | length |")
    print("|---|---|---|---|---|---|")
    env_id = dataset.env_id
    for prompt in prompts:
        guess = first_prediction(model, env_id, prompt, args.seed)
        cells = []
        for mode in ("predicted", "subtract"):
            model.target_return, model.return_mode = prompt, mode
            result = evaluate(model, env_id, n_episodes=args.episodes, n_envs=args.episodes, seed=args.seed)
            cells += [f"{result.normalized.mean():.1f} ± {result.normalized.std():.1f}", f"{result.lengths.mean():.0f}"]
        print(f"| {prompt:,.0f} | {guess:,.0f} | " + " | ".join(cells) + " |", flush=True)
    print("\nThe return aimed for with predicted returns (ĝ_t + the rewards before t; mean over running episodes):\n")
    print("| prompt | " + " | ".join(f"step {t}" for t in TRACE_STEPS) + " |")
    print("|---|" + "---:|" * len(TRACE_STEPS))
    for prompt in prompts:
        aimed = aimed_returns(model, env_id, prompt, args.seed, args.episodes)
        print(f"| {prompt:,.0f} | " + " | ".join(f"{aimed[t]:,.0f}" if t in aimed else "" for t in TRACE_STEPS) + " |")


if __name__ == "__main__":
    main()
