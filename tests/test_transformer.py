"""The transformer's sequence: token order, causality, and what each prediction may see."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from conftest import TINY_KWARGS

from sb3_modt import MODT, MOTRDT
from sb3_modt.attention import recorded_attention
from sb3_modt.data.regions import decode_regions, ordinal_regions, region_bins


def inputs(policy, batch: int = 2, steps: int = 4, seed: int = 0) -> dict:
    generator = th.Generator().manual_seed(seed)
    data = {
        "observations": th.randn(batch, steps, policy.obs_dim, generator=generator),
        "returns": th.randn(batch, steps, generator=generator),
        "actions": th.rand(batch, steps, policy.act_dim, generator=generator) * 2 - 1,
        "timesteps": th.zeros(batch, steps, dtype=th.long),
    }
    if policy.region_dim:
        data["regions"] = th.bernoulli(th.full((batch, steps, policy.region_dim), 0.5), generator=generator)
    return data


def hidden(policy, data: dict) -> th.Tensor:
    policy.set_training_mode(False)
    with th.no_grad():
        return policy.hidden_states(
            data["observations"], data["returns"], data["actions"], data["timesteps"], data.get("regions")
        )


@pytest.fixture(params=[MODT, MOTRDT], ids=["MODT", "MOTRDT"])
def policy(request, toy_dataset):
    return request.param("TransformerPolicy", dataset=toy_dataset, **TINY_KWARGS).policy


def test_tokens_are_interleaved_step_by_step(policy) -> None:
    data = inputs(policy)
    policy.set_training_mode(False)
    with th.no_grad():
        tokens = policy.embed(
            data["observations"], data["returns"], data["actions"], data["timesteps"], data.get("regions")
        )
        n = policy.tokens_per_step
        per_type = [policy.embed_return(data["returns"].unsqueeze(-1)), policy.embed_state(data["observations"])]
        if policy.region_dim:
            per_type.append(policy.embed_region(data["regions"]))
        per_type.append(policy.embed_action(data["actions"]))
        for step in range(data["returns"].shape[1]):
            for kind, embedded in enumerate(per_type):
                th.testing.assert_close(tokens[:, step * n + kind], policy.embed_ln(embedded[:, step]))


def test_changing_a_later_token_never_changes_an_earlier_prediction(policy) -> None:
    data = inputs(policy)
    before = hidden(policy, data).flatten(1, 2)  # (B, K * n, C)
    changed = {k: v.clone() for k, v in data.items()}
    changed["observations"][:, 2] += 5.0  # the s token of step 2
    after = hidden(policy, changed).flatten(1, 2)
    position = 2 * policy.tokens_per_step + policy.state_token
    th.testing.assert_close(after[:, :position], before[:, :position])
    assert not th.allclose(after[:, position:], before[:, position:])


def test_action_is_not_conditioned_on_its_region(toy_dataset) -> None:
    policy = MOTRDT("TransformerPolicy", dataset=toy_dataset, **TINY_KWARGS).policy
    data = inputs(policy)
    changed = {k: v.clone() for k, v in data.items()}
    changed["regions"][:, 2] = 1.0 - changed["regions"][:, 2]
    before, after = hidden(policy, data), hidden(policy, changed)
    th.testing.assert_close(after[:, 2, policy.state_token], before[:, 2, policy.state_token])  # a_2 and ā_2 readout
    assert not th.allclose(after[:, 3, policy.state_token], before[:, 3, policy.state_token])  # later steps see ā_2


def test_no_head_reads_a_token_that_holds_its_own_target(policy) -> None:
    data = inputs(policy)
    before = hidden(policy, data)
    # The return head reads a_t to predict g_{t+1}: it must not see g_{t+1}.
    changed = {k: v.clone() for k, v in data.items()}
    changed["returns"][:, 2] += 3.0
    th.testing.assert_close(hidden(policy, changed)[:, 1, policy.action_token], before[:, 1, policy.action_token])
    # The action head reads s_t: it must not see a_t.
    changed = {k: v.clone() for k, v in data.items()}
    changed["actions"][:, 1] *= -1
    th.testing.assert_close(hidden(policy, changed)[:, 1, policy.state_token], before[:, 1, policy.state_token])


@pytest.mark.parametrize("cls", [MODT, MOTRDT], ids=lambda c: c.__name__)
@pytest.mark.parametrize("state_from", ["action", "return"])
def test_state_head_never_sees_the_state_it_predicts_but_sees_the_step_before(cls, state_from, toy_dataset) -> None:
    model = cls("TransformerPolicy", dataset=toy_dataset, state_from=state_from, **TINY_KWARGS)
    policy = model.policy
    token = model._term_tokens()["state_nll"]
    # "action" (the paper's J_1): s_{t+1} is read at a_t; "return": s_t is read at g_t.
    assert token == (policy.action_token if state_from == "action" else policy.return_token)
    step, target_step = 1, (2 if state_from == "action" else 1)
    data = inputs(policy)
    before = hidden(policy, data)
    changed = {k: v.clone() for k, v in data.items()}
    changed["observations"][:, target_step] += 3.0
    th.testing.assert_close(hidden(policy, changed)[:, step, token], before[:, step, token])
    # It does see the previous state (the paper's rho conditions on s_<=t for s_{t+1}).
    changed = {k: v.clone() for k, v in data.items()}
    changed["observations"][:, target_step - 1] += 3.0
    assert not th.allclose(hidden(policy, changed)[:, step, token], before[:, step, token])


def test_hidden_states_have_no_nan_on_padded_windows(toy_dataset) -> None:
    model = MODT("TransformerPolicy", dataset=toy_dataset, **TINY_KWARGS)
    batch = model._batch_to_tensors(model.sampler.sample(64))
    assert not batch["mask"].all()
    assert all(th.isfinite(hidden).all() for hidden in model._hidden(model.policy.prepare(batch)).values())


def test_region_encoding_of_known_actions_including_the_bounds() -> None:
    actions = np.array([[-1.0, -0.34, 0.0], [0.3333, 0.34, 1.0]])
    assert region_bins(actions, 3).tolist() == [[0, 0, 1], [1, 2, 2]]
    codes = ordinal_regions(actions, 3)
    assert codes[0].tolist() == [1, 0, 0, 1, 0, 0, 1, 1, 0]
    assert codes[1].tolist() == [1, 1, 0, 1, 1, 1, 1, 1, 1]
    np.testing.assert_array_equal(decode_regions(codes, 3), region_bins(actions, 3))


def test_recorded_attention_returns_rows_that_sum_to_one(toy_dataset) -> None:
    policy = MODT("TransformerPolicy", dataset=toy_dataset, **TINY_KWARGS).policy
    with recorded_attention(policy.transformer) as records:
        data = inputs(policy)
        hidden(policy, data)
    hidden(policy, data)  # after the block: nothing more is recorded
    assert [len(record) for record in records] == [1] * policy.config.n_layer
    weights = records[0][0]  # (B, nh, T, T)
    th.testing.assert_close(weights.sum(-1), th.ones(weights.shape[:-1]))
    assert th.all(weights.triu(1) == 0)
