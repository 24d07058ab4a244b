"""When the auxiliary heads' sigma floor binds: MO-DT at mini9's settings, the share of steps at the floor.

Trains MO-DT (mini9's settings: 64/2/4, K=20, batch 64, lr 1e-3, warmup 200) on a dataset and every
``--every`` updates prints, on 256 windows without dropout, the share of real steps whose state head and
return head have ``log sigma`` at ``aux_log_std_min`` (clamped: no gradient reaches sigma there). With the floor
binding on every step, a Gaussian head's NLL is ``0.5 (x - μ)² / sigma_min² + const``: an MSE head.

    python benchmarks/studies/sigma_floor.py --updates 1000 --every 100
    python benchmarks/studies/sigma_floor.py --floor -5.0
"""

from __future__ import annotations

import argparse

import torch as th

from sb3_modt import MODT
from sb3_modt.benchmark.results import machine_info
from sb3_modt.data import load_dataset


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="hopper-medium-expert-mini")
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--every", type=int, default=100)
    parser.add_argument("--floor", type=float, default=0.0, help="aux_log_std_min")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = MODT(
        "TransformerPolicy",
        dataset=load_dataset(args.dataset),
        batch_size=64,
        learning_rate=1e-3,
        warmup_steps=200,
        aux_log_std_min=args.floor,
        grad_norm_interval=0,
        policy_kwargs=dict(embed_dim=64, n_layer=2, n_head=4, dropout=0.1),
        seed=args.seed,
    )
    print(f"MO-DT, {args.dataset}, seed {args.seed}, aux_log_std_min {args.floor}; {machine_info()['cpu']}")
    print("updates  state head at floor  return head at floor  return error (reward units)")
    for done in range(args.every, args.updates + 1, args.every):
        model.learn(args.every, reset_num_timesteps=done == args.every, log_interval=None)
        policy = model.policy
        batch = policy.prepare(model._measured_batch(256, 0))
        policy.set_training_mode(False)
        with th.no_grad():
            hidden = model._hidden(batch)
            shares = []
            for name, head in (("state_nll", policy.state_head), ("return_nll", policy.return_head)):
                _, log_std = head(hidden[name])  # clamped to [floor, max]
                at_floor = (log_std <= args.floor + 1e-6).float().mean(dim=-1)  # (B, K), over dimensions
                shares.append(float(at_floor[batch["mask"]].mean()))
        error = model.measure_heads(batch_size=256)["return_error"]
        print(f"{done:7d}  {shares[0]:19.0%}  {shares[1]:20.0%}  {error:10.1f}")


if __name__ == "__main__":
    main()
