"""Attention maps of a trained decision transformer (the paper's Fig. 1-3) and numbers that test its claim.

:func:`record_attention` feeds windows of dataset trajectories through the model exactly as action
prediction sees them (the tokens up to the last step's ``s_t``, the current action and region not yet
known), records the attention weights of every block, and averages them over heads and contexts.
:func:`plot_attention` draws one panel per block with the tokens labelled by type
(``g`` return, ``s`` state, ``ā`` action region, ``a`` action).

The paper says DT attends almost uniformly, with blocks and heads that look alike, while MO-DT and
MO-TRDT attend more selectively and diversely. Three numbers per block make that checkable; each is
read at the queries that predict actions (the ``s_t`` tokens), averaged over contexts:

- ``entropy``: mean entropy of a head's attention distribution (nats), and ``normalized_entropy``,
  the same divided by ``log(number of visible tokens)`` (1 = uniform, 0 = one token), which stays
  comparable between DT's 3 and MO-TRDT's 4 tokens per step;
- ``head_similarity``: mean cosine similarity between the attention distributions of two heads
  (1 = all heads attend alike; NaN with one head);
- ``block_similarity``: cosine similarity of the block's head-averaged map with the previous block's;
- ``mass_<type>``: the share of attention that goes to each token type.

``sb3-modt attention MODEL --dataset NAME --out DIR`` does it from the command line.
"""

from __future__ import annotations

import contextlib
import json
import zipfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch as th

from sb3_modt.common.kernels import explicit_attention
from sb3_modt.common.transformer import CausalSelfAttention, CausalTransformer
from sb3_modt.files import atomic_write, atomic_write_text

TOKEN_NAMES = {"g": "return", "s": "state", "ā": "region", "a": "action"}


@dataclass
class AttentionMaps:
    """Attention weights of every block, and the per-block numbers.

    :param name: the model's label
    :param token_types: the token types of one step (``["g", "s", "a"]`` or ``["g", "s", "ā", "a"]``)
    :param labels: one label per token of the recorded sequence (``"g1"``, ``"s1"``...)
    :param weights: ``(n_layer, T, T)`` averaged over heads and contexts; row ``i`` is query token ``i``
    :param head_weights: ``(n_layer, n_head, T, T)`` averaged over contexts
    :param metrics: one row per block: ``entropy``, ``normalized_entropy``, ``head_similarity``,
        ``block_similarity``, ``mass_<type>``
    :param n_contexts: number of dataset windows averaged
    """

    name: str
    token_types: list[str]
    labels: list[str]
    weights: np.ndarray
    head_weights: np.ndarray
    metrics: pd.DataFrame
    n_contexts: int

    def summary(self) -> dict[str, float]:
        """The block-averaged numbers."""
        return {column: float(self.metrics[column].mean()) for column in self.metrics.columns}


def sample_contexts(
    dataset: Any, n_contexts: int, steps: int, seed: int = 0, n_bins: int | None = None
) -> dict[str, np.ndarray]:
    """``n_contexts`` windows of ``steps`` consecutive steps, all inside one episode (no padding).

    :return: ``observations (B, K, obs)``, ``returns_to_go (B, K)``, ``actions (B, K, act)`` (scaled to
        ``[-1, 1]``), ``timesteps (B, K)`` and, with ``n_bins``, ``regions (B, K, n_bins * act)``
    """
    lengths = dataset.episode_lengths
    eligible = np.flatnonzero(lengths >= steps)
    if len(eligible) == 0:
        raise ValueError(
            f"dataset {dataset.name!r}: no episode has {steps} steps (longest: {int(lengths.max())}); "
            "pass a smaller steps="
        )
    rng = np.random.default_rng(seed)
    episodes = rng.choice(eligible, size=n_contexts, p=lengths[eligible] / lengths[eligible].sum())
    starts = (rng.random(n_contexts) * (lengths[episodes] - steps + 1)).astype(np.int64)
    rows = dataset.episode_starts[episodes][:, None] + starts[:, None] + np.arange(steps)  # (B, K)
    contexts = {
        "observations": dataset.observations[rows],
        "returns_to_go": dataset.returns_to_go[rows],
        "actions": dataset.scaled_actions[rows],
        "timesteps": dataset.timesteps[rows],
    }
    if n_bins:
        contexts["regions"] = dataset.regions(n_bins)[rows]
    return contexts


@contextlib.contextmanager
def recorded_attention(transformer: CausalTransformer) -> Iterator[list[list[th.Tensor]]]:
    """Record the attention weights of every block while the ``with`` body runs: one list per block, which
    fills with a (B, nh, T, T_k) tensor per forward pass.

    A forward hook on each attention layer recomputes its weights from the layer's input in plain math
    (:func:`~sb3_modt.common.kernels.explicit_attention`), so the model itself has no recording branch.
    """
    records: list[list[th.Tensor]] = []
    handles = []

    def hook(record: list[th.Tensor]) -> Callable[..., None]:
        def recompute(module: CausalSelfAttention, args: tuple[Any, ...], output: Any) -> None:
            x, (past, attn_mask, query) = args[0], (*args[1:], None, None, None)[:3]
            if query is not None:
                raise ValueError("recorded_attention: records full sequences (no query positions)")
            batch, length, _ = x.shape
            q, k, v = module.qkv(x).view(batch, length, 3, module.n_head, -1).permute(2, 0, 3, 1, 4).unbind(0)
            if past is not None:
                k, v = th.cat([past[0], k], dim=2), th.cat([past[1], v], dim=2)
            _, weights = explicit_attention(q, k, v, attn_mask)
            record.append(weights.detach().float().cpu())

        return recompute

    for module in transformer.modules():  # block by block
        if isinstance(module, CausalSelfAttention):
            records.append([])
            handles.append(module.register_forward_hook(hook(records[-1])))
    try:
        yield records
    finally:
        for handle in handles:
            handle.remove()


def record_attention(
    model: Any,
    dataset: Any = None,
    n_contexts: int = 64,
    steps: int | None = None,
    seed: int = 0,
    name: str | None = None,
    batch_size: int = 64,
) -> AttentionMaps:
    """Record every block's attention during action prediction on dataset contexts.

    :param model: a trained DT, ODTO, MODT or MOTRDT
    :param dataset: the trajectories to take contexts from (default: the model's own dataset)
    :param n_contexts: windows to average over
    :param steps: steps per window (default: the model's context length)
    :param seed: seed of the window choice
    :param name: label of the model (default: its class name)
    :param batch_size: windows per forward pass
    """
    dataset = dataset if dataset is not None else getattr(model, "dataset", None)
    if dataset is None:
        raise ValueError("dataset: the model carries no dataset; pass dataset=")
    policy = model.policy
    steps = steps or policy.context_len
    contexts = sample_contexts(dataset, n_contexts, steps, seed, policy.n_bins)
    per_step = policy.tokens_per_step
    types = ["g", "s", "a"] if per_step == 3 else ["g", "s", "ā", "a"]
    # Action prediction sees everything up to the last s_t: its region and action are not known yet.
    n_seen = (steps - 1) * per_step + policy.state_token + 1
    was_training = policy.training
    policy.set_training_mode(False)
    batches: list[list[th.Tensor]] = [[] for _ in range(policy.config.n_layer)]
    try:
        for begin in range(0, n_contexts, batch_size):
            part = {
                key: th.from_numpy(np.ascontiguousarray(value[begin : begin + batch_size])).to(policy.device)
                for key, value in contexts.items()
            }
            with th.inference_mode(), recorded_attention(policy.transformer) as records:
                tokens = policy.embed(*policy.network_inputs(policy.prepare(part)))  # (B, K * n, C)
                policy.transformer(tokens[:, :n_seen])
            for block, record in enumerate(records):
                batches[block].append(th.cat(record))  # (B, nh, T, T)
    finally:
        policy.set_training_mode(was_training)
    weights = np.stack([th.cat(block).numpy() for block in batches])  # (L, B, nh, T, T)
    labels = [f"{types[i % per_step]}{i // per_step + 1}" for i in range(n_seen)]
    return AttentionMaps(
        name=name or type(model).__name__,
        token_types=types,
        labels=labels,
        weights=weights.mean(axis=(1, 2)),
        head_weights=weights.mean(axis=1),
        metrics=attention_metrics(weights, types, policy.state_token),
        n_contexts=n_contexts,
    )


def attention_metrics(weights: np.ndarray, token_types: list[str], query_type_index: int = 1) -> pd.DataFrame:
    """Per-block numbers from raw weights ``(L, B, nh, T, T)``, read at the queries of one token type.

    :param weights: attention weights of every block, context and head
    :param token_types: types of one step's tokens, in order
    :param query_type_index: position in the step of the queries to read (the ``s_t`` token predicts actions)
    """
    per_step = len(token_types)
    n_tokens = weights.shape[-1]
    queries = np.arange(query_type_index, n_tokens, per_step)
    visible = queries + 1  # causal: query i sees tokens 0..i
    key_types = np.array([token_types[i % per_step] for i in range(n_tokens)])
    rows = []
    previous = None
    for block in weights:  # (B, nh, T, T)
        p = block[:, :, queries, :].astype(np.float64)  # (B, nh, Q, T)
        logs = np.log(np.where(p > 0, p, 1.0))
        entropy = -(p * logs).sum(axis=-1)  # (B, nh, Q)
        normalized = entropy / np.log(np.maximum(visible, 2))
        n_head = p.shape[1]
        if n_head > 1:
            unit = p / np.linalg.norm(p, axis=-1, keepdims=True).clip(min=1e-12)
            gram = np.einsum("bhqt,bgqt->bqhg", unit, unit)  # (B, Q, nh, nh)
            off_diagonal = (gram.sum(axis=(-1, -2)) - np.trace(gram, axis1=-2, axis2=-1)) / (n_head * (n_head - 1))
            head_similarity = float(off_diagonal.mean())
        else:
            head_similarity = float("nan")
        mean_map = p.mean(axis=1)  # (B, Q, T)
        flat = mean_map.reshape(len(mean_map), -1)
        block_similarity = float("nan")
        if previous is not None:
            block_similarity = float(
                (
                    (flat * previous).sum(axis=1)
                    / (np.linalg.norm(flat, axis=1) * np.linalg.norm(previous, axis=1)).clip(min=1e-12)
                ).mean()
            )
        previous = flat
        row = {
            "entropy": float(entropy.mean()),
            "normalized_entropy": float(normalized.mean()),
            "head_similarity": head_similarity,
            "block_similarity": block_similarity,
        }
        for kind in dict.fromkeys(token_types):
            row[f"mass_{kind}"] = float(mean_map[..., key_types == kind].sum(axis=-1).mean())
        rows.append(row)
    frame = pd.DataFrame(rows)
    frame.index = pd.Index([f"block {i + 1}" for i in range(len(rows))], name="block")
    return frame


# ---------------------------------------------------------------------------------------------- figures and tables
def plot_attention(maps: AttentionMaps, path: str | Path, title: str | None = None) -> Path:
    """One panel per block (the paper's Fig. 1-3): query tokens as rows, key tokens as columns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import PowerNorm

    n_layer, n_tokens = maps.weights.shape[0], maps.weights.shape[-1]
    side = max(3.2, 0.075 * n_tokens)  # inches per panel: about 5 points per token label
    figure, axes = plt.subplots(1, n_layer, figsize=(side * n_layer + 0.8, side + 0.6), dpi=100, squeeze=False)
    font = max(3.5, min(7.0, 240.0 / n_tokens))
    vmax = float(np.quantile(maps.weights[maps.weights > 0], 0.99)) if (maps.weights > 0).any() else 1.0
    # A square-root colour scale: the first rows (few visible tokens) would otherwise wash out the rest.
    norm = PowerNorm(gamma=0.5, vmin=0.0, vmax=vmax)
    # Tokens by type; the step number only on each step's return token (g1 s ā a g2 ...).
    short = [label if label.startswith("g") else label.rstrip("0123456789") for label in maps.labels]
    image = None
    for block, axis in enumerate(axes[0]):
        image = axis.imshow(maps.weights[block], cmap="viridis", norm=norm, interpolation="nearest")
        row = maps.metrics.iloc[block]
        axis.set_title(f"block {block + 1}  H/Hmax={row['normalized_entropy']:.2f}", fontsize=9)
        axis.set_xlabel("key token", fontsize=7)
        ticks = np.arange(n_tokens)
        axis.set_xticks(ticks, short, rotation=90, fontsize=font)
        axis.set_yticks(ticks, short if block == 0 else [""] * n_tokens, fontsize=font)
        axis.tick_params(length=1.5, pad=1)
    figure.suptitle(
        title or f"{maps.name}: attention during action prediction ({maps.n_contexts} contexts, mean over heads)",
        fontsize=10,
        y=1.0,
    )
    if image is not None:
        figure.colorbar(image, ax=axes[0].tolist(), fraction=0.02, pad=0.01, label="attention weight (sqrt scale)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(
        path, lambda handle: figure.savefig(handle, format=path.suffix.lstrip(".") or "png", bbox_inches="tight")
    )
    plt.close(figure)
    return path


def metrics_table(maps: Mapping[str, AttentionMaps]) -> pd.DataFrame:
    """One row per (model, block) plus a ``mean`` block per model: the numbers side by side."""
    frames = []
    for label, item in maps.items():
        frame = item.metrics.copy()
        frame.loc["mean"] = frame.mean(axis=0)
        frame = frame.reset_index()
        frame.insert(0, "model", label)
        frames.append(frame)
    table = pd.concat(frames, ignore_index=True)
    masses = [f"mass_{kind}" for kind in TOKEN_NAMES if f"mass_{kind}" in table]
    return table[[c for c in table.columns if not c.startswith("mass_")] + masses]


def render_metrics_markdown(table: pd.DataFrame) -> str:
    """The metrics table as Markdown (3 decimals, NaN as -)."""
    columns = list(table.columns)
    lines = [
        "| " + " | ".join(columns) + " |",
        "|" + "|".join("---" if c in ("model", "block") else "---:" for c in columns) + "|",
    ]
    for _, row in table.iterrows():
        cells = [str(v) if c in ("model", "block") else ("-" if pd.isna(v) else f"{v:.3f}") for c, v in row.items()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def compare_attention(
    models: Mapping[str, Any],
    dataset: Any,
    out_dir: str | Path,
    n_contexts: int = 64,
    steps: int | None = None,
    seed: int = 0,
) -> pd.DataFrame:
    """Record, draw (``attention_<label>.png``) and tabulate (``attention.{md,csv}``) models on the same contexts."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    maps = {
        label: record_attention(model, dataset, n_contexts, steps, seed, name=label) for label, model in models.items()
    }
    for label, item in maps.items():
        plot_attention(item, out / f"attention_{_file_label(label)}.png")
    table = metrics_table(maps)
    atomic_write_text(out / "attention.md", render_metrics_markdown(table))
    table.to_csv(out / "attention.csv", index=False, float_format="%.4f")
    return table


def _file_label(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def load_model(path: str | Path, device: str = "cpu") -> Any:
    """Load any sb3-modt transformer model file, whichever class saved it."""
    from sb3_modt import DT, MODT, MOTRDT, ODTO

    classes = {cls.__name__: cls for cls in (DT, ODTO, MODT, MOTRDT)}
    path = Path(path)
    if not path.exists() and Path(f"{path}.zip").exists():
        path = Path(f"{path}.zip")
    try:
        with zipfile.ZipFile(path) as archive:
            algorithm = json.loads(archive.read("data")).get("algorithm")
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: not an sb3-modt model file ({error})") from error
    if algorithm not in classes:
        raise ValueError(f"{path}: holds a {algorithm} model; attention maps need one of {sorted(classes)}")
    return classes[algorithm].load(path, device=device)
