"""The fast paths added for speed compute what the plain paths compute (no timings here)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
import torch.nn.functional as F
from conftest import TINY, TINY_KWARGS, make_model
from torch import nn

from sb3_modt import DT, MODT, MOTRDT
from sb3_modt.common.kernels import dropout, dropout_add, keep_mask
from sb3_modt.common.transformer import CausalSelfAttention, CausalTransformer, TransformerConfig


def test_keep_mask_drops_at_the_requested_rate_and_follows_the_seed() -> None:
    like = th.empty(1_000_000)
    th.manual_seed(0)
    first = keep_mask(like, 0.1)
    th.manual_seed(0)
    again = keep_mask(like, 0.1)
    assert first.dtype == like.dtype and first.shape == like.shape
    assert th.equal(first, again)
    assert set(first.unique().tolist()) == {0.0, 1.0}
    assert abs(1.0 - first.mean().item() - 0.1) < 2e-3
    assert not th.equal(first, keep_mask(like, 0.1))  # the generator moved on


@pytest.mark.parametrize("dtype", [th.bfloat16, th.float64])
def test_keep_mask_comes_in_the_inputs_dtype_with_the_same_draws(dtype) -> None:
    th.manual_seed(1)
    reference = keep_mask(th.empty(3, 1000), 0.2)
    th.manual_seed(1)
    mask = keep_mask(th.empty(3, 1000, dtype=dtype).transpose(0, 1), 0.2)  # a non-contiguous input too
    assert mask.dtype == dtype and mask.shape == (1000, 3)
    th.testing.assert_close(mask.contiguous().view(3, 1000).double(), reference.double())


def test_dropout_add_is_the_residual_plus_the_rescaled_kept_entries() -> None:
    residual, x = th.randn(4, 6, 8), th.randn(4, 6, 8)
    th.manual_seed(3)
    drop = nn.Dropout(0.25)
    out = dropout_add(residual, x, drop)
    th.manual_seed(3)
    kept = keep_mask(x, 0.25)
    th.testing.assert_close(out, residual + th.where(kept.bool(), x / 0.75, 0.0))
    th.testing.assert_close(dropout_add(residual, x, drop.eval()), residual + x)
    th.manual_seed(3)
    th.testing.assert_close(dropout(x, drop.train()), th.where(kept.bool(), x / 0.75, 0.0))
    th.testing.assert_close(dropout(x, drop.eval()), x)


def test_attention_with_dropout_matches_the_explicit_formula_and_its_gradient() -> None:
    attention = CausalSelfAttention(TransformerConfig(embed_dim=16, n_head=2, dropout=0.3)).double().train()
    x = th.randn(3, 7, 16, dtype=th.float64, requires_grad=True)
    th.manual_seed(5)
    fast, _ = attention(x)
    (grad_fast,) = th.autograd.grad(fast.square().sum(), x)

    th.manual_seed(5)
    q, k, v = attention.qkv(x).view(3, 7, 3, 2, 8).permute(2, 0, 3, 1, 4).unbind(0)  # (B, nh, T, hs)
    scores = (q @ k.transpose(-2, -1)) / 8**0.5
    scores = scores.masked_fill(~th.ones(7, 7, dtype=th.bool).tril(), float("-inf"))
    weights = scores.softmax(dim=-1)
    kept = keep_mask(weights.reshape(6, 7, 7), 0.3).view_as(weights)
    y = (weights * kept / 0.7) @ v
    plain = attention.proj(y.transpose(1, 2).reshape(3, 7, 16))
    (grad_plain,) = th.autograd.grad(plain.square().sum(), x)
    th.testing.assert_close(fast, plain)
    th.testing.assert_close(grad_fast, grad_plain)


def test_without_dropout_attention_is_pytorchs_causal_sdpa() -> None:
    attention = CausalSelfAttention(TransformerConfig(embed_dim=16, n_head=2, dropout=0.0)).train()
    x = th.randn(2, 5, 16)
    q, k, v = attention.qkv(x).view(2, 5, 3, 2, 8).permute(2, 0, 3, 1, 4).unbind(0)
    expected = F.scaled_dot_product_attention(q, k, v, is_causal=True).transpose(1, 2).reshape(2, 5, 16)
    th.testing.assert_close(attention(x)[0], attention.proj(expected))


def test_query_positions_give_the_full_forwards_hidden_state_and_cache() -> None:
    transformer = CausalTransformer(TransformerConfig(embed_dim=32, n_layer=3, n_head=4)).eval()
    tokens = th.randn(4, 11, 32)
    query = th.tensor([10, 4, 0, 7])
    with th.no_grad():
        full, full_cache = transformer(tokens)
        at_query, cache = transformer(tokens, query=query[:, None])  # one position per row, as act() asks
    assert at_query.shape == (4, 1, 32)
    th.testing.assert_close(at_query[:, 0], full[th.arange(4), query])
    for (k, v), (k_full, v_full) in zip(cache, full_cache):
        th.testing.assert_close(k, k_full)
        th.testing.assert_close(v, v_full)


@pytest.mark.parametrize("training", [True, False], ids=["train", "eval"])
def test_shared_query_positions_give_the_full_forwards_hidden_states_and_gradients(training) -> None:
    """Positions shared by every row (training on the loss's token types): same values, same gradients."""
    transformer = CausalTransformer(TransformerConfig(embed_dim=32, n_layer=2, n_head=4, dropout=0.0))
    transformer.train(training)
    tokens = th.randn(3, 12, 32, requires_grad=True)
    positions = th.tensor([1, 4, 7, 10])  # the s_t tokens of 4 steps of 3 tokens
    full, _ = transformer(tokens)
    at, _ = transformer(tokens, query=positions)
    assert at.shape == (3, 4, 32)
    th.testing.assert_close(at, full[:, positions])
    (expected,) = th.autograd.grad(full[:, positions].square().sum(), tokens)
    (got,) = th.autograd.grad(at.square().sum(), tokens)
    th.testing.assert_close(got, expected)


def test_dt_trains_its_last_block_on_the_state_tokens_alone(toy_dataset) -> None:
    """DT reads only s_t: its loss and gradients equal those of the full forward, at less cost."""
    kwargs = {**TINY_KWARGS, "policy_kwargs": {**TINY, "dropout": 0.0}}
    model = DT("TransformerPolicy", dataset=toy_dataset, **kwargs)
    policy = model.policy
    batch = model._batch_to_tensors(model.sampler.sample(8))
    assert model._read_tokens() == {"action_nll": policy.state_token}
    calls = []
    hook = policy.transformer.blocks[-1].mlp.register_forward_hook(lambda m, i, o: calls.append(o.shape[1]))
    loss, terms = model._loss_terms(batch)
    hook.remove()
    assert list(terms) == ["action_nll"] and calls == [model.context_len]  # K tokens, not 3K
    full = policy.hidden_states(
        policy.normalize_observations(batch["observations"]), batch["returns_to_go"] * model.reward_scale,
        batch["actions"], batch["timesteps"],
    )  # fmt: skip
    expected = policy.action_head.loss(full[:, :, policy.state_token], batch["actions"], batch["mask"])
    th.testing.assert_close(loss, expected)
    grads = th.autograd.grad(loss, list(policy.transformer.parameters()))
    expected_grads = th.autograd.grad(expected, list(policy.transformer.parameters()))
    for got, want in zip(grads, expected_grads, strict=True):
        th.testing.assert_close(got, want)


@pytest.mark.parametrize("cls", [MODT, MOTRDT, DT], ids=lambda c: c.__name__)
def test_bf16_training_with_dropout_and_bf16_predict_work(cls, toy_dataset) -> None:
    model = cls(
        "TransformerPolicy",
        dataset=toy_dataset,
        precision="bf16",
        **{**TINY_KWARGS, "policy_kwargs": {**TINY, "dropout": 0.1}},
    )
    losses = model.train(3)
    assert all(np.isfinite(value) for value in losses.values())
    observations = np.random.default_rng(0).normal(size=(5, 2, 11)).astype(np.float32)
    state, rewards = None, np.zeros(2, dtype=np.float32)
    with th.autocast("cpu", dtype=th.bfloat16):
        for obs in observations:
            actions, state = model.predict(obs, state=state, reward=rewards)
            assert actions.shape == (2, 3) and np.all(np.isfinite(actions))
            assert np.all(actions >= model.action_space.low) and np.all(actions <= model.action_space.high)


def _rollout(model, observations, rewards):
    state, actions = None, []
    for obs in observations:
        action, state = model.predict(obs, state=state, reward=rewards)
        actions.append(action)
    return np.stack(actions), state


@pytest.mark.parametrize("cls", [MODT, MOTRDT, DT], ids=lambda c: c.__name__)
def test_bf16_predict_runs_on_a_bf16_copy_that_follows_the_weights(cls, toy_dataset) -> None:
    model = cls("TransformerPolicy", dataset=toy_dataset, **TINY_KWARGS)
    model.train(20)
    observations = np.random.default_rng(0).normal(size=(7, 3, 11)).astype(np.float32)
    rewards = np.ones(3, dtype=np.float32)
    fp32_actions, fp32_state = _rollout(model, observations, rewards)

    model.precision = "bf16"
    bf16_actions, bf16_state = _rollout(model, observations, rewards)
    policy = model.policy
    copy = policy.inference_net(th.bfloat16)
    assert copy is not policy and not copy.training
    assert copy.optimizer is None and policy.optimizer is not None  # no optimizer state is duplicated
    assert all(p.dtype == th.bfloat16 for p in copy.parameters())
    assert all(p.dtype == th.float32 for p in policy.parameters())  # the trained weights are untouched
    assert not any(key.startswith("_inference") for key in policy.state_dict())
    assert not any(name.startswith("_inference") for name, _ in policy.named_modules())
    # Same decisions up to bf16 rounding (actions live in [-1, 1] scaled to the action bounds).
    np.testing.assert_allclose(bf16_actions, fp32_actions, atol=0.1)
    np.testing.assert_allclose(bf16_state.returns, fp32_state.returns, atol=0.05)

    assert policy.inference_net(th.bfloat16) is copy  # reused while the weights stand still
    model.train(1)
    refreshed = policy.inference_net(th.bfloat16)
    assert refreshed is not copy
    for ours, theirs in zip(refreshed.parameters(), policy.parameters()):
        assert th.equal(ours, theirs.detach().to(th.bfloat16))


def test_bf16_predict_follows_weights_loaded_in_place(toy_dataset, tmp_path) -> None:
    trained = MODT("TransformerPolicy", dataset=toy_dataset, precision="bf16", **TINY_KWARGS)
    fresh = MODT("TransformerPolicy", dataset=toy_dataset, precision="bf16", **{**TINY_KWARGS, "seed": 1})
    trained.train(10)
    observations = np.random.default_rng(1).normal(size=(4, 2, 11)).astype(np.float32)
    _rollout(fresh, observations, None)  # builds fresh's bf16 copy from its own weights
    fresh.set_parameters(trained.get_parameters())
    np.testing.assert_array_equal(_rollout(fresh, observations, None)[0], _rollout(trained, observations, None)[0])


def test_bf16_predict_leaves_the_global_random_stream_alone(toy_dataset) -> None:
    model = MODT("TransformerPolicy", dataset=toy_dataset, precision="bf16", **TINY_KWARGS)
    observations = np.random.default_rng(2).normal(size=(3, 1, 11)).astype(np.float32)
    th.manual_seed(123)
    expected = th.rand(5)
    th.manual_seed(123)
    _rollout(model, observations, None)  # builds the bf16 copy, then acts deterministically
    th.testing.assert_close(th.rand(5), expected)


@pytest.mark.parametrize("shape", [(1, 32), (2, 32), (16, 32), (60, 32), (3, 70, 32)])
def test_inference_linear_matches_a_bf16_linear_at_any_batch(shape) -> None:
    from sb3_modt.common.inference import _InferenceLinear

    source = th.nn.Linear(32, 48)
    layer = _InferenceLinear(source, th.bfloat16)
    assert layer.weight.dtype == th.bfloat16 and layer.weight32.dtype == th.float32
    x = th.randn(*shape).to(th.bfloat16)
    if len(shape) == 3:
        x = x[:, :60]  # a non-contiguous window, as predict() passes the context
    expected = F.linear(x.float(), source.weight, source.bias)
    with th.no_grad():
        out = layer(x)
        part = layer.project(x, 16, 48)
    assert out.dtype == th.bfloat16 and out.shape == (*x.shape[:-1], 48)
    th.testing.assert_close(out.float(), expected, atol=0.05, rtol=0.02)
    th.testing.assert_close(part.float(), expected[..., 16:48], atol=0.05, rtol=0.02)


@pytest.mark.skipif(
    not (th.backends.mkldnn.is_available() and th.ops.mkldnn._is_mkldnn_bf16_supported()),
    reason="no oneDNN bf16 on this CPU",
)
def test_inference_copy_acts_on_weights_packed_once(toy_dataset) -> None:
    import copy
    import pickle

    from sb3_modt.common.inference import _InferenceLinear

    model = MODT("TransformerPolicy", dataset=toy_dataset, precision="bf16", **TINY_KWARGS)
    observations = np.random.default_rng(3).normal(size=(3, 8, 11)).astype(np.float32)
    first = _rollout(model, observations, None)[0]
    net = model.policy.inference_net(th.bfloat16)
    layers = [m for m in net.modules() if isinstance(m, _InferenceLinear)]
    packed = [t for m in layers for t in m._packed.values() if t is not None]
    assert packed and all(t.is_mkldnn for t in packed)  # 8 envs x a few tokens: the packed path ran
    qkv, width = net.transformer.blocks[-1].attn.qkv, net.config.embed_dim
    assert {(width, 3 * width), (0, width)} <= set(qkv._packed)  # the last block's key/value and query slices
    # Packed tensors have no storage: copies and pickles drop them and pack again when they act.
    clone = copy.deepcopy(net)
    assert all(not m._packed for m in clone.modules() if isinstance(m, _InferenceLinear))
    pickle.loads(pickle.dumps(net))
    np.testing.assert_array_equal(_rollout(model, observations, None)[0], first)


def test_objectives_weighted_zero_are_not_computed(toy_dataset) -> None:
    model = MODT("TransformerPolicy", dataset=toy_dataset, loss_weights=(0.5, 0.0, 0.5), **TINY_KWARGS)
    policy = model.policy
    assert model._read_tokens() == {"action_nll": policy.state_token, "return_nll": policy.action_token}
    assert set(model.train(2)) == {"loss", "action_nll", "return_nll", "learning_rate"}
    with pytest.raises(ValueError, match=r"loss_weights: .*not all 0"):
        MOTRDT("TransformerPolicy", dataset=toy_dataset, loss_weights=(0, 0, 0, 0), **TINY_KWARGS)


@pytest.mark.parametrize("native", [True, False])
def test_bf16_on_a_cpu_without_bf16_instructions_warns(toy_dataset, monkeypatch, native: bool) -> None:
    import warnings

    from sb3_modt.common import offline_algorithm as algorithm

    monkeypatch.setattr(algorithm, "native_cpu_bf16", lambda: native)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_model(MODT, toy_dataset, precision="bf16")
        make_model(MODT, toy_dataset)  # fp32 never warns
    emulated = [w for w in caught if "without bf16 instructions" in str(w.message)]
    assert len(emulated) == (0 if native else 1)
