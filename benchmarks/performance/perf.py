"""Training and inference speed of sb3-modt against Hugging Face's ``DecisionTransformerModel``.

At the paper's size (embedding 256, 4 layers, 4 heads, K = 20, batch 256, Hopper dimensions) and in
one process, so that every ratio compares runs that shared the same machine load:

- time per training update of MODT, MOTRDT and DT (``model.train(gradient_steps)`` on a synthetic
  dataset) and of the reference (forward, action MSE, backward, AdamW step on a batch of the same
  shape), with the contenders interleaved repetition by repetition; median, spread (min-max) and the
  ratio ours / reference;
- the fraction of the machine's matmul peak (2048^2 fp32 and bf16 matmuls, timed in the same run) that
  an update reaches, from an analytic FLOP count;
- the sampler's time per batch and its share of an update;
- ``predict()`` for 1 and 16 envs with a full context against the reference's forward on the same
  context;
- environment steps per second of a 16-env vectorized Hopper-v5 evaluation;
- the peak resident memory of a training process (a fresh subprocess per algorithm and precision).

Each figure is given for ``precision="fp32"`` and ``"bf16"``: the reference trains under bf16 autocast
too; in bf16 our ``predict`` runs on the model's bf16 copy of its weights, and the reference's forward
is timed both under autocast and on a bf16 copy of its weights, the faster of the two counting.
Torch runs with ``--threads`` threads (2 by default: the development machine's core count), set
before anything is timed. On a machine shared with other busy processes use ``--threads 1``: with two
threads every parallel region waits until both are scheduled, and timings spread 3x.
Needs the ``bench`` extra (``pip install sb3-modt[bench]``) for the reference.

    python benchmarks/performance/perf.py                       # everything, a few minutes on 2 CPU cores
    python benchmarks/performance/perf.py --quick               # smoke test: MODT only, fewer repetitions
    python benchmarks/performance/perf.py --device cuda         # on a GPU: also the projected time of a 1e5-update run
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th


@dataclass
class Args:
    device: str = "cpu"
    """torch device: cpu or cuda"""
    precisions: str = "fp32,bf16"
    """comma-separated precisions to measure"""
    algorithms: str = "MODT,MOTRDT,DT"
    """comma-separated algorithms to time against the reference"""
    threads: int = 2
    """torch intra-op threads (the development machine has 2 cores)"""
    embed_dim: int = 256
    """transformer width (paper: 256)"""
    n_layer: int = 4
    """blocks (paper: 4)"""
    n_head: int = 4
    """attention heads (paper: 4)"""
    dropout: float = 0.1
    """dropout rate (paper: 0.1), in ours and in the reference"""
    context_len: int = 20
    """K, steps per window (paper: 20)"""
    batch_size: int = 256
    """windows per update (paper: 256)"""
    obs_dim: int = 11
    """observation size (Hopper: 11)"""
    act_dim: int = 3
    """action size (Hopper: 3)"""
    warmup: int = 2
    """untimed updates per contender before timing"""
    repeats: int = 5
    """timed updates per contender, interleaved"""
    gradient_steps: int = 1
    """updates per timed model.train(gradient_steps) call (the time is divided by it)"""
    predict_calls: int = 30
    """timed predict() calls per env count"""
    predict_envs: str = "1,16"
    """comma-separated env counts for predict()"""
    eval_steps: int = 500
    """vectorized steps of the 16-env Hopper-v5 evaluation (0 skips it)"""
    memory: bool = True
    """measure the peak RSS of a training process (one subprocess per algorithm and precision)"""
    reference: bool = True
    """time Hugging Face's DecisionTransformerModel (needs transformers)"""
    keep_freed_memory: bool = True
    """call sb3_modt.common.allocator.keep_freed_memory() first, as learn() does (whole process: the
    reference too); --no-keep-freed-memory times glibc's default allocator"""
    breakdown: bool = True
    """split an update of each contender (CPU only): its matrix products replayed alone vs everything else"""
    projected_updates: int = 100_000
    """updates of a paper-scale run, for the projected wall time"""
    matmul_size: int = 2048
    """side of the square matmul that measures the machine's peak (bf16 is emulated, and slow, on CPUs
    without AVX-512 BF16 or AMX: use a small size for a smoke run there)"""
    quick: bool = False
    """smoke test: MODT only, 1 warm-up, 2 repetitions, 5 predict calls, 200 eval steps, no memory runs"""
    output: str = ""
    """also write the Markdown report to this file"""
    seed: int = 0


# ---------------------------------------------------------------------- helpers
def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} / {five:.2f} / {fifteen:.2f}"


def peak_rss_mib() -> float:
    """This process's peak resident memory (``VmHWM``; ``ru_maxrss`` would carry the parent's over fork + exec)."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def synchronize(device: str) -> None:
    if device.startswith("cuda"):
        th.cuda.synchronize()


def autocast(device: str, precision: str) -> th.autocast:
    return th.autocast(device_type=th.device(device).type, dtype=th.bfloat16, enabled=precision == "bf16")


def synthetic_dataset(args: Args, n_episodes: int = 100, length: int = 1000) -> Any:
    """Hopper-shaped random episodes (the update time does not depend on the values)."""
    from sb3_modt.data import TrajectoryDataset

    rng = np.random.default_rng(args.seed)
    n = n_episodes * length
    terminals = np.zeros(n, dtype=bool)
    terminals[length - 1 :: length] = True
    return TrajectoryDataset.from_arrays(
        rng.normal(size=(n, args.obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, size=(n, args.act_dim)).astype(np.float32),
        rng.normal(1.0, 0.5, size=n).astype(np.float32),
        terminals,
        env_id="Hopper-v5",
        name="synthetic-hopper",
    )


def make_model(name: str, args: Args, precision: str, dataset: Any) -> Any:
    import sb3_modt

    return getattr(sb3_modt, name)(
        "TransformerPolicy",
        dataset=dataset,
        batch_size=args.batch_size,
        context_len=args.context_len,
        precision=precision,
        warmup_steps=1000,
        policy_kwargs={
            "embed_dim": args.embed_dim,
            "n_layer": args.n_layer,
            "n_head": args.n_head,
            "dropout": args.dropout,
        },
        seed=args.seed,
        device=args.device,
    )


class Reference:
    """Hugging Face's ``DecisionTransformerModel`` at the same size, trained as its docs do: action MSE, AdamW."""

    def __init__(self, args: Args, precision: str) -> None:
        from transformers import DecisionTransformerConfig, DecisionTransformerModel
        from transformers.utils import logging as hf_logging

        hf_logging.set_verbosity_error()
        config = DecisionTransformerConfig(
            state_dim=args.obs_dim, act_dim=args.act_dim, hidden_size=args.embed_dim, n_layer=args.n_layer,
            n_head=args.n_head, n_inner=4 * args.embed_dim, activation_function="relu", max_ep_len=1000,
            resid_pdrop=args.dropout, embd_pdrop=args.dropout, attn_pdrop=args.dropout,
        )  # fmt: skip
        self.device, self.precision = args.device, precision
        self.model = DecisionTransformerModel(config).to(args.device)
        self.optimizer = th.optim.AdamW(self.model.parameters(), lr=1e-4, weight_decay=1e-4)
        generator = th.Generator().manual_seed(args.seed)
        batch, steps = args.batch_size, args.context_len
        self.batch = self.inputs(batch, steps, args, generator)

    @staticmethod
    def inputs(batch: int, steps: int, args: Args, generator: th.Generator) -> dict[str, th.Tensor]:
        data = {
            "states": th.randn(batch, steps, args.obs_dim, generator=generator),
            "actions": th.rand(batch, steps, args.act_dim, generator=generator) * 2 - 1,
            "rewards": th.randn(batch, steps, 1, generator=generator),
            "returns_to_go": th.randn(batch, steps, 1, generator=generator),
            "timesteps": th.randint(0, 1000, (batch, steps), generator=generator),
            "attention_mask": th.ones(batch, steps, dtype=th.long),
        }
        return {key: value.to(args.device) for key, value in data.items()}

    def update(self) -> None:
        self.model.train()
        with autocast(self.device, self.precision):
            output = self.model(**self.batch)
            mask = self.batch["attention_mask"].bool()
            loss = (output.action_preds.float() - self.batch["actions"]).pow(2)[mask].mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        synchronize(self.device)

    @th.inference_mode()
    def act(self, inputs: dict[str, th.Tensor], bf16_weights: bool = False) -> th.Tensor:
        """One forward over the context, action read at the last state token (HF's ``get_action``).

        In bf16, under autocast (fp32 weights) or, with ``bf16_weights``, on a bf16 copy of the model.
        """
        self.model.eval()
        if bf16_weights:
            if getattr(self, "_bf16_model", None) is None:
                import copy

                self._bf16_model = copy.deepcopy(self.model).to(th.bfloat16).eval()
            output = self._bf16_model(
                **{k: v.to(th.bfloat16) if v.is_floating_point() else v for k, v in inputs.items()}
            )
        else:
            with autocast(self.device, self.precision):
                output = self.model(**inputs)
        action = output.action_preds[:, -1].float().cpu()
        synchronize(self.device)
        return action


def median_spread(times: list[float]) -> tuple[float, float, float]:
    return statistics.median(times), min(times), max(times)


def fmt_ms(seconds: float) -> str:
    return f"{seconds * 1e3:,.1f}" if seconds < 10 else f"{seconds * 1e3:,.0f}"


# ---------------------------------------------------------------------- measurements
def matmul_peak(device: str, dtype: th.dtype, size: int = 2048, repeats: int = 10) -> float:
    """GFLOP/s of a square matmul: the machine's practical peak for this dtype."""
    a = th.randn(size, size, device=device, dtype=dtype)
    b = th.randn(size, size, device=device, dtype=dtype)
    for _ in range(3):
        a @ b
    synchronize(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        synchronize(device)
        times.append(time.perf_counter() - start)
    return 2 * size**3 / statistics.median(times) / 1e9


def update_flops(args: Args, tokens_per_step: int, head_outputs: int, read_per_step: int | None = None) -> float:
    """FLOPs of one update: forward matmuls x 3 (forward, input and weight gradients).

    ``read_per_step``: the tokens per step whose hidden states the loss reads (all by default); the last
    block computes keys and values for every token, and queries, attention output and MLP for those.
    """
    read = tokens_per_step if read_per_step is None else read_per_step
    tokens = args.batch_size * args.context_len * tokens_per_step
    width, length = args.embed_dim, args.context_len * tokens_per_step
    key_value = 2 * 2 * width * width  # per token
    rest = 2 * (width * width + width * width + 8 * width * width)  # query, proj, 2 MLP layers
    attention = 2 * 2 * args.batch_size * length * length * width  # QK^T and AV, all heads
    embeddings = 2 * args.batch_size * args.context_len * width * (1 + args.obs_dim + args.act_dim)
    heads = 2 * args.batch_size * args.context_len * width * head_outputs
    blocks = (args.n_layer - 1) * (tokens * (key_value + rest) + attention)
    last = tokens * key_value + tokens * read // tokens_per_step * rest + attention * read // tokens_per_step
    return 3.0 * (blocks + last + embeddings + heads)


def head_outputs(name: str, args: Args) -> int:
    if name == "DT":
        return args.act_dim
    outputs = 2 * args.act_dim + 2 * args.obs_dim + 2  # Gaussian action, state and return heads
    return outputs + (3 * args.act_dim if name == "MOTRDT" else 0)  # region bits, 3 bins


def time_updates(args: Args, precision: str, dataset: Any) -> dict[str, Any]:
    """Interleaved update timings of every contender, and the sampler's share."""
    contenders: dict[str, Callable[[], None]] = {}
    models = {}
    for name in args.algorithms.split(","):
        model = make_model(name, args, precision, dataset)
        models[name] = model
        contenders[name] = (lambda m: lambda: (m.train(args.gradient_steps), synchronize(args.device)))(model)
    if args.reference:
        reference = Reference(args, precision)
        contenders["reference"] = reference.update
    for _ in range(args.warmup):
        for update in contenders.values():
            update()
    times: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(args.repeats):
        for name, update in contenders.items():
            start = time.perf_counter()
            update()
            elapsed = time.perf_counter() - start
            times[name].append(elapsed / (args.gradient_steps if name != "reference" else 1))
    sampler = next(iter(models.values())).sampler
    sample_times = []
    for _ in range(50):
        start = time.perf_counter()
        sampler.sample(args.batch_size)
        sample_times.append(time.perf_counter() - start)
    # On CUDA the products overlap the launches of everything else: the split is for CPUs.
    split = args.breakdown and th.device(args.device).type == "cpu"
    breakdown = {name: matmul_replay(update, args.device) for name, update in contenders.items()} if split else {}
    return {"times": times, "sampler": statistics.median(sample_times), "models": models, "breakdown": breakdown}


def time_predict(args: Args, precision: str, model: Any, n_envs: int) -> dict[str, float]:
    """predict() with a full context (K steps held) vs the reference's forward on that context.

    In bf16 ours acts as ``precision="bf16"`` models do (on a bf16 copy of the weights), and the
    reference is timed both under autocast and on a bf16 copy of its weights: the faster counts.
    """
    rng = np.random.default_rng(args.seed)
    observations = [rng.normal(size=(n_envs, args.obs_dim)).astype(np.float32) for _ in range(args.context_len + 1)]
    results: dict[str, list[float]] = {"ours": [], "reference": [], "reference_bf16_weights": []}
    rewards = np.zeros(n_envs, dtype=np.float32)
    state = None
    for obs in observations:  # fill the context (the model's precision decides how predict computes)
        _, state = model.predict(obs, state=state, deterministic=True, reward=rewards)
    reference = Reference(args, precision) if args.reference else None
    variants = [False] if precision != "bf16" else [False, True]
    if reference is not None:  # the same K steps, as the network sees them
        inputs = {
            "states": th.from_numpy(state.observations),
            "actions": th.from_numpy(state.actions),
            "rewards": th.zeros(n_envs, args.context_len, 1),
            "returns_to_go": th.from_numpy(state.returns)[..., None],
            "timesteps": th.from_numpy(state.timesteps),
            "attention_mask": th.ones(n_envs, args.context_len, dtype=th.long),
        }
        inputs = {key: value.to(args.device) for key, value in inputs.items()}
        for bf16_weights in variants:
            reference.act(inputs, bf16_weights)
    for call in range(args.predict_calls):
        start = time.perf_counter()
        model.predict(observations[call % len(observations)], state=state, deterministic=True, reward=rewards)
        synchronize(args.device)
        results["ours"].append(time.perf_counter() - start)
        if reference is not None:
            for bf16_weights in variants:
                start = time.perf_counter()
                reference.act(inputs, bf16_weights)
                results["reference_bf16_weights" if bf16_weights else "reference"].append(time.perf_counter() - start)
    medians = {name: statistics.median(values) for name, values in results.items() if values}
    forms = [medians[name] for name in ("reference", "reference_bf16_weights") if name in medians]
    if forms:
        medians["reference_best"] = min(forms)
    return medians


def evaluation_speed(args: Args, precision: str, model: Any) -> float:
    """Environment steps per second of ``evaluate`` with 16 Hopper-v5 envs (episodes cut at eval_steps)."""
    from sb3_modt.evaluation import make_vec_env

    env = make_vec_env("Hopper-v5", 16, seed=args.seed)
    observations, state = env.reset(), None
    episode_start = np.ones(16, dtype=bool)
    rewards = np.zeros(16, dtype=np.float32)
    start = time.perf_counter()  # the model's precision decides how predict computes
    for _ in range(args.eval_steps):
        actions, state = model.predict(observations, state=state, episode_start=episode_start, reward=rewards)
        observations, rewards, episode_start, _ = env.step(actions)
    elapsed = time.perf_counter() - start
    env.close()
    return 16 * args.eval_steps / elapsed


def peak_memory(args: Args, name: str, precision: str) -> tuple[float, float]:
    """Peak RSS and peak CUDA memory (MiB) of a fresh process that builds the data and the model and trains."""
    settings = {**dataclasses.asdict(args), "algorithms": name}
    code = (
        "import json, sys, torch\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "import perf\n"
        "args = perf.Args(**json.loads(sys.argv[2]))\n"
        "torch.set_num_threads(args.threads)\n"
        "if args.keep_freed_memory:\n"
        "    from sb3_modt.common.allocator import keep_freed_memory; keep_freed_memory()\n"
        "model = perf.make_model(args.algorithms, args, sys.argv[3], perf.synthetic_dataset(args))\n"
        "model.train(3)\n"
        "gpu = torch.cuda.max_memory_allocated() / 2**20 if torch.cuda.is_available() else 0.0\n"
        "print(perf.peak_rss_mib(), gpu)\n"
    )
    here = os.path.dirname(os.path.abspath(__file__))
    done = subprocess.run(
        [sys.executable, "-c", code, here, json.dumps(settings), precision], capture_output=True, text=True, timeout=600
    )
    if done.returncode != 0:
        raise RuntimeError(f"memory run of {name} {precision} failed:\n{done.stderr[-2000:]}")
    rss, gpu = done.stdout.strip().splitlines()[-1].split()
    return float(rss), float(gpu)


MATMUL_OPS = ("mm", "addmm", "bmm", "baddbmm", "_addmm_activation")
# Issue 7's update targets, ours / reference: where "everything else" must fit at that ratio.
TARGETS = {("MODT", "fp32"): 0.8, ("MODT", "bf16"): 0.4, ("MOTRDT", "fp32"): 1.0, ("MOTRDT", "bf16"): 0.55}


def matmul_replay(update: Callable[[], None], device: str, repeats: int = 3) -> float:
    """Seconds that the matrix products of one ``update`` take alone (median of ``repeats`` replays).

    Every mm / addmm / bmm / baddbmm the update dispatches (forward and backward) is recorded with its
    shapes, strides and dtypes, then replayed back to back on fresh random tensors of that layout. The
    profiler's self times would also split an update, but on the development CPU they inflate the
    short element-wise passes several-fold (a ReLU backward timed alone vs profiled), so the split
    there put too little in the products.
    """
    from torch.utils._python_dispatch import TorchDispatchMode

    calls: list[tuple[Any, list[Any], dict[str, Any]]] = []

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
            kwargs = kwargs or {}
            if func.overloadpacket.__name__ in MATMUL_OPS:
                layout = [(a.shape, a.stride(), a.dtype) if isinstance(a, th.Tensor) else a for a in args]
                calls.append((func, layout, kwargs))
            return func(*args, **kwargs)

    with Record():
        update()

    def fresh(spec: Any) -> Any:
        if not isinstance(spec, tuple) or len(spec) != 3 or not isinstance(spec[2], th.dtype):
            return spec
        shape, stride, dtype = spec
        return th.empty_strided(shape, stride, dtype=dtype, device=device).normal_()

    replay = [(func, [fresh(spec) for spec in layout], kwargs) for func, layout, kwargs in calls]
    times = []
    for _ in range(repeats + 1):  # the first replay warms up
        synchronize(device)
        start = time.perf_counter()
        for func, operands, kwargs in replay:
            func(*operands, **kwargs)
        synchronize(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times[1:])


# ---------------------------------------------------------------------- report
def run(args: Args) -> str:
    th.set_num_threads(args.threads)
    th.manual_seed(args.seed)
    kept = False
    if args.keep_freed_memory:
        from sb3_modt.common.allocator import keep_freed_memory

        kept = keep_freed_memory()
    lines = [
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {th.__version__}, "
        f"{th.get_num_threads()} threads, device {args.device}"
        + (f" ({th.cuda.get_device_name()})" if args.device.startswith("cuda") else ""),
        f"Size: embed {args.embed_dim}, {args.n_layer} layers, {args.n_head} heads, K={args.context_len}, "
        f"batch {args.batch_size}, obs {args.obs_dim}, act {args.act_dim}, dropout {args.dropout}",
        f"Load average (1/5/15 min) at start: {load()}",
        "Freed memory kept in the process (keep_freed_memory, ours and the reference alike): "
        + ("yes" if kept else "no"),
        "",
    ]
    peaks = {
        "fp32": matmul_peak(args.device, th.float32, args.matmul_size),
        "bf16": matmul_peak(args.device, th.bfloat16, args.matmul_size),
    }
    lines += [
        f"Matmul peak ({args.matmul_size}^2): fp32 {peaks['fp32']:,.0f} GFLOP/s, bf16 {peaks['bf16']:,.0f} GFLOP/s",
        "",
        "### Training update (ms; median, min-max over interleaved repetitions)",
        "",
        "| precision | model | ms / update | min-max | ours / reference | updates/s | % of matmul peak | "
        f"projected {args.projected_updates:.0e} updates |",
        "|---|---|---|---|---|---|---|---|",
    ]
    dataset = synthetic_dataset(args)
    predict_rows, sampler_rows, eval_rows, memory_rows, breakdown_rows = [], [], [], [], []
    for precision in args.precisions.split(","):
        timing = time_updates(args, precision, dataset)
        times = timing["times"]
        reference = statistics.median(times["reference"]) if "reference" in times else None
        for name, values in times.items():
            median, low, high = median_spread(values)
            ratio = f"{median / reference:.2f}" if reference and name != "reference" else ""
            if name == "reference":
                flops = update_flops(args, 3, args.act_dim + args.obs_dim + 1)
            else:
                model = timing["models"][name]
                reads = getattr(model, "_read_tokens", None)  # absent from library versions before it
                read = len(set(reads().values())) if reads else None
                flops = update_flops(args, model.policy.tokens_per_step, head_outputs(name, args), read)
            share = flops / median / 1e9 / peaks[precision]
            hours = args.projected_updates * median / 3600
            lines.append(
                f"| {precision} | {name} | {fmt_ms(median)} | {fmt_ms(low)}-{fmt_ms(high)} | {ratio} | "
                f"{1 / median:.2f} | {100 * share:.0f}% ({flops / 1e9:.1f} GFLOP) | {hours:.1f} h |"
            )
        for name, matmul in timing["breakdown"].items():
            total = statistics.median(times[name])
            target = TARGETS.get((name, precision))
            budget = f"{target} -> {fmt_ms(target * reference - matmul)}" if target and reference else ""
            breakdown_rows.append(
                f"| {precision} | {name} | {fmt_ms(total)} | {fmt_ms(matmul)} ({100 * matmul / total:.0f}%) | "
                f"{fmt_ms(total - matmul)} | {budget} |"
            )
        first = next(iter(timing["models"]))
        sample, update = timing["sampler"], statistics.median(times[first])
        sampler_rows.append(f"| {precision} | {fmt_ms(sample)} | {100 * sample / update:.2f}% of a {first} update |")
        model = timing["models"][first]
        # MO-DT reads its next return from the return head (a second, cached pass per call); DT subtracts
        # the reward, as the reference's get_action does.
        for name in [n for n in ("MODT", "DT") if n in timing["models"]] or [first]:
            for n_envs in (int(n) for n in args.predict_envs.split(",")):
                result = time_predict(args, precision, timing["models"][name], n_envs)
                ours, ref = result["ours"], result.get("reference_best")
                forms = " / ".join(fmt_ms(result[k]) for k in ("reference", "reference_bf16_weights") if k in result)
                versus = ("", "") if ref is None else (forms, f"{ours / ref:.2f}")
                predict_rows.append(f"| {precision} | {name} | {n_envs} | {fmt_ms(ours)} | {versus[0]} | {versus[1]} |")
        if args.eval_steps > 0:
            eval_rows.append(f"| {precision} | {evaluation_speed(args, precision, model):,.0f} |")
        if args.memory:
            for name in args.algorithms.split(","):
                rss, gpu = peak_memory(args, name, precision)
                memory_rows.append(f"| {precision} | {name} | {rss:,.0f} | {gpu:,.0f} |")
        del timing
    if breakdown_rows:
        lines += ["", "### Where an update's time goes (ms; matrix products replayed alone, the rest by difference)",
                  "", "Last column: the target ratio ours / reference, and what everything else may then take.", "",
                  "| precision | model | ms / update | matrix products | everything else | target -> budget |",
                  "|---|---|---|---|---|---|", *breakdown_rows]  # fmt: skip
    lines += [
        "",
        "### predict() with a full context (ms per call, median)",
        "",
        "Reference forward: fp32; in bf16, under autocast / on bf16 weights. The ratio is against the faster.",
        "",
        "| precision | model | envs | ours | reference forward | ours / reference |",
        "|---|---|---|---|---|---|",
        *predict_rows,
        "",
        "### Sampler (ms per batch, median of 50)",
        "",
        "| precision | ms / batch | share |",
        "|---|---|---|",
        *sampler_rows,
    ]
    if eval_rows:
        lines += ["", f"### 16-env Hopper-v5 evaluation ({args.eval_steps} vectorized steps)", "",
                  "| precision | env steps/s |", "|---|---|", *eval_rows]  # fmt: skip
    if memory_rows:
        lines += ["", "### Peak memory of a training process (MiB)", "", "| precision | model | RSS | CUDA |",
                  "|---|---|---|---|", *memory_rows]  # fmt: skip
    lines += [
        "",
        f"Load average at end: {load()}; "
        f"this process (all models and the reference) peak RSS {peak_rss_mib():,.0f} MiB",
    ]
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for field in dataclasses.fields(Args):
        name = f"--{field.name.replace('_', '-')}"
        if field.type in ("bool", bool):
            parser.add_argument(name, action=argparse.BooleanOptionalAction, default=field.default)
        else:
            kind = {"int": int, "float": float, "str": str}[str(field.type)]
            parser.add_argument(name, type=kind, default=field.default)
    args = Args(**{key.replace("-", "_"): value for key, value in vars(parser.parse_args(argv)).items()})
    if args.quick:
        args = dataclasses.replace(
            args, algorithms="MODT", warmup=1, repeats=2, predict_calls=5, eval_steps=200, memory=False
        )
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    report = run(args)
    print(report)
    if args.output:  # atomically: a crash leaves no half-written report
        temporary = f"{args.output}.tmp"
        with open(temporary, "w") as stream:
            stream.write(report + "\n")
        os.replace(temporary, args.output)


if __name__ == "__main__":
    main()
