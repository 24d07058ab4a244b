"""The auxiliary objectives' way into the shared layers (issue 30's remedies) and the diagnostics that see it."""

from __future__ import annotations

import csv

import pytest
import torch as th
from conftest import TINY, TINY_KWARGS
from stable_baselines3.common.logger import configure
from test_reliability import assert_same_parameters, fresh_dataset, make

from sb3_modt import DT, MODT, MOTRDT
from sb3_modt.benchmark.suite import resolved_kwargs
from sb3_modt.common.aux_gradients import AUX_GRADIENTS, SEPARATING, anneal_weight, combine, parameter_group
from sb3_modt.common.objectives import action_and_aux

by_name = dict(ids=lambda c: c.__name__)


def _split_gradients(model, seed: int = 0):
    """One batch's action and auxiliary gradients on the shared layers, apart, without dropout."""
    model.policy.set_training_mode(False)
    batch = model._measured_batch(16, seed)
    names, shared = zip(*model.policy.named_shared_parameters(), strict=True)
    _, terms = model._loss_terms(batch)
    main, aux = action_and_aux(model._weights(), terms)
    g_a = th.autograd.grad(main, shared, retain_graph=True, allow_unused=True)
    g_x = th.autograd.grad(aux, shared, retain_graph=True, allow_unused=True)
    return batch, names, shared, g_a, g_x


def _used_gradients(model, batch):
    """The shared layers' gradients that ``_backward`` leaves for the optimizer on ``batch``."""
    model.policy.zero_grad(set_to_none=True)
    loss, terms = model._loss_terms(batch)
    model._backward(loss, terms)
    return [p.grad for _, p in model.policy.named_shared_parameters()]


def _dot(a, b) -> float:
    return float((a * b).sum())


# ---------------------------------------------------------------------------------------------- the rules
def test_each_rule_keeps_the_action_objectives_descent_where_the_linear_sum_loses_it() -> None:
    """A shared tensor where the auxiliary gradient points against the action's and outweighs it: the
    paper's sum moves against the action objective; every remedy moves along it (or not against it)."""
    g_a, g_x = th.tensor([1.0, 0.0]), th.tensor([-2.0, 1.0])
    assert _dot(g_a + g_x, g_a) < 0  # the linear scalarization's step raises J_DT to first order
    for rule in SEPARATING:
        (combined,) = combine(rule, ["embed_return.weight"], [g_a], [g_x])
        assert _dot(combined, g_a) > 0, rule
    (projected,) = combine("project", ["blocks"], [g_a], [g_x])
    th.testing.assert_close(projected, th.tensor([1.0, 1.0]))  # g_x less its component along g_a
    (gated,) = combine("gate", ["blocks"], [g_a], [g_x])
    th.testing.assert_close(gated, g_a)
    (kept,) = combine("no_embeddings", ["transformer.blocks.0.attn.qkv.weight"], [g_a], [g_x])
    th.testing.assert_close(kept, g_a + g_x)  # only the return and action embeddings are kept for J_DT
    for rule in ("project", "gate", "upgrad"):  # agreeing gradients are summed as the paper does
        (agreeing,) = combine(rule, ["blocks"], [g_a], [th.tensor([0.5, 3.0])])
        th.testing.assert_close(agreeing, g_a + th.tensor([0.5, 3.0]))


def test_a_tensor_that_only_one_objective_reaches_keeps_that_gradient() -> None:
    g = th.tensor([1.0, 2.0])
    for rule in SEPARATING:
        assert combine(rule, ["transformer.ln_f.weight"], [None], [None]) == [None]
        th.testing.assert_close(combine(rule, ["transformer.ln_f.weight"], [g], [None])[0], g)
    assert combine("no_embeddings", ["embed_return.bias"], [None], [g]) == [None]
    th.testing.assert_close(combine("project", ["embed_return.bias"], [None], [g])[0], g)


@pytest.mark.parametrize("rule", SEPARATING)
def test_the_trainer_applies_the_rule_to_each_shared_tensor_of_a_real_model(rule) -> None:
    """Auxiliary objectives weighted to dominate, on the toy data: under the linear sum some shared tensor's
    gradient points against the action objective's; under the rule none does (UPGrad: not over all of them)."""
    model = make(MODT, fresh_dataset(), loss_weights=(0.02, 0.49, 0.49), aux_gradient=rule)
    model.learn(20)
    batch, names, _, g_a, g_x = _split_gradients(model)
    both = [(n, a, x) for n, a, x in zip(names, g_a, g_x, strict=True) if a is not None and x is not None]
    assert min(_dot(a + x, a) for _, a, x in both) < 0  # the linear sum works against J_DT somewhere
    used = dict(zip(names, _used_gradients(model, batch), strict=True))
    if rule == "upgrad":  # over all shared layers at once: along both objectives
        assert sum(_dot(used[n], a) for n, a, _ in both) > 0
        assert sum(_dot(used[n], x) for n, _, x in both) > -1e-6
    elif rule == "no_embeddings":
        for name, a, x in both:
            protected = name.startswith(("embed_return.", "embed_action."))
            th.testing.assert_close(used[name], a if protected else a + x)
    else:  # project, gate: on every tensor at least the action objective's own descent
        for name, a, _ in both:
            rounding = 1e-4 * float(a.norm() * used[name].norm())
            assert _dot(used[name], a) >= _dot(a, a) - rounding, name


def test_linear_is_the_papers_one_backward_sum() -> None:
    model = make(MODT, fresh_dataset())
    model.learn(5)
    batch, _, _, g_a, g_x = _split_gradients(model)
    for u, a, x in zip(_used_gradients(model, batch), g_a, g_x, strict=True):
        expected = a if x is None else x if a is None else a + x
        th.testing.assert_close(u, expected, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("cls", [MODT, MOTRDT], **by_name)
def test_detached_auxiliary_heads_learn_without_reaching_the_shared_layers(cls) -> None:
    model = make(cls, fresh_dataset(), aux_gradient="detached")
    before = model.policy.return_head.linear.weight.detach().clone()
    model.learn(5)
    assert not th.equal(before, model.policy.return_head.linear.weight)  # the head still learns
    batch, _, _, g_a, g_x = _split_gradients(model)
    assert all(x is None for x in g_x)
    for u, a in zip(_used_gradients(model, batch), g_a, strict=True):
        th.testing.assert_close(u, a)


def test_detached_state_return_keeps_the_region_objective_alone_beside_the_actions_on_the_shared_layers() -> None:
    model = make(MOTRDT, fresh_dataset(), aux_gradient="detached_state_return")
    heads = [model.policy.state_head.linear.weight, model.policy.return_head.linear.weight]
    before = [w.detach().clone() for w in heads]
    model.learn(5)
    assert not any(th.equal(b, w) for b, w in zip(before, heads, strict=True))  # the detached heads still learn
    norms = model.measure_grad_norms(batch_size=16)
    assert norms["state_nll"] == norms["return_nll"] == 0.0
    assert norms["region_bce"] > 0 and norms["action_nll"] > 0
    batch, _, _, g_a, g_x = _split_gradients(model)  # g_x is λ3's region gradient alone here
    assert any(x is not None and float(x.abs().max()) > 0 for x in g_x)
    for u, a, x in zip(_used_gradients(model, batch), g_a, g_x, strict=True):
        expected = a if x is None else x if a is None else a + x
        th.testing.assert_close(u, expected, rtol=1e-5, atol=1e-7)


def test_annealing_takes_the_auxiliary_gradient_off_the_shared_layers_in_a_straight_line() -> None:
    assert [anneal_weight(n, 4) for n in (0, 1, 2, 4, 9)] == [1.0, 0.75, 0.5, 0.0, 0.0]
    assert anneal_weight(10**6, 0) == 1.0
    model = make(MODT, fresh_dataset(), aux_gradient="linear", aux_anneal_updates=4)
    norms = []
    for _ in range(6):
        norms.append(model.measure_grad_norms(batch_size=16)["return_nll"])
        model.learn(1, reset_num_timesteps=False)
    assert norms[0] > norms[1] > norms[2] > norms[3] > 0 and norms[4] == norms[5] == 0.0
    head = model.policy.return_head.linear.weight.detach().clone()
    model.learn(2, reset_num_timesteps=False)
    assert not th.equal(head, model.policy.return_head.linear.weight)  # §4.3's return head keeps learning


OPTIONS = [{"aux_gradient": rule} for rule in AUX_GRADIENTS if rule != "linear"] + [{"aux_anneal_updates": 6}]


@pytest.mark.parametrize("option", OPTIONS, ids=lambda o: "-".join(f"{k}={v}" for k, v in o.items()))
def test_each_option_resumes_bit_exactly_and_is_kept_in_the_model_file(option, tmp_path) -> None:
    whole = make(MOTRDT, fresh_dataset(), learning_rate=1e-3, **option)
    whole.learn(10)
    first = make(MOTRDT, fresh_dataset(), learning_rate=1e-3, **option)
    first.learn(4)
    first.save(tmp_path / "a", include_optimizer=True)
    second = MOTRDT.load(tmp_path / "a.zip", dataset=fresh_dataset())
    assert {name: getattr(second, name) for name in option} == option
    second.learn(6, reset_num_timesteps=False)
    assert_same_parameters(whole, second)


def test_bad_rule_settings_are_refused_by_name() -> None:
    dataset = fresh_dataset()
    with pytest.raises(ValueError, match="aux_gradient: 'pcgrad' is not one of"):
        MODT("TransformerPolicy", dataset=dataset, aux_gradient="pcgrad", **TINY_KWARGS)
    with pytest.raises(ValueError, match=r"aux_gradient: 'project' puts the action objective first.*loss_weights\[0\]"):
        MODT("TransformerPolicy", dataset=dataset, aux_gradient="project", loss_weights=(0, 0.5, 0.5), **TINY_KWARGS)
    with pytest.raises(ValueError, match="aux_anneal_updates: expected a number of updates >= 0, got -1"):
        MODT("TransformerPolicy", dataset=dataset, aux_anneal_updates=-1, **TINY_KWARGS)
    with pytest.raises(ValueError, match=r"aux_anneal_updates: 100 anneals .* but aux_gradient 'detached' sends none"):
        MODT("TransformerPolicy", dataset=dataset, aux_anneal_updates=100, **TINY_KWARGS)  # MODT's default rule
    with pytest.raises(
        ValueError, match=r"'detached_state_return' keeps the objective\(s\) \['region_bce'\] .* MODT has"
    ):
        MODT("TransformerPolicy", dataset=dataset, aux_gradient="detached_state_return", **TINY_KWARGS)
    with pytest.raises(ValueError, match=r"aux_anneal_updates: 9 anneals .* 'detached_state_return' sends none"):
        MOTRDT(
            "TransformerPolicy",
            dataset=dataset,
            aux_gradient="detached_state_return",
            aux_anneal_updates=9,
            **TINY_KWARGS,
        )
    with pytest.raises(ValueError, match="init: 'xavier' is not one of"):
        MODT("TransformerPolicy", dataset=dataset, **{**TINY_KWARGS, "policy_kwargs": {**TINY, "init": "xavier"}})


def test_the_defaults_follow_the_measured_rule_and_a_file_keeps_its_own(tmp_path) -> None:
    """MODT trains its auxiliary heads on detached features by default; DT (no auxiliary objective) and
    MO-TRDT (its detached rule below ODT-O over mini9) keep the paper's sum; a file trained with the paper's sum loads
    with it (files from before ``aux_gradient`` existed: tests/test_heads.py's older-file test)."""
    dataset = fresh_dataset()
    assert MODT("TransformerPolicy", dataset=dataset, **TINY_KWARGS).aux_gradient == "detached"
    assert MOTRDT("TransformerPolicy", dataset=dataset, **TINY_KWARGS).aux_gradient == "linear"
    assert DT("TransformerPolicy", dataset=dataset, **TINY_KWARGS).aux_gradient == "linear"
    make(MODT, dataset, aux_gradient="linear").save(tmp_path / "model")
    assert MODT.load(tmp_path / "model.zip", dataset=dataset).aux_gradient == "linear"


# ---------------------------------------------------------------------------------------------- diagnostics
@pytest.mark.parametrize("cls", [MODT, MOTRDT], **by_name)
def test_per_group_cosines_and_shares_equal_a_direct_autograd_computation(cls) -> None:
    model = make(cls, fresh_dataset())
    model.learn(10)
    groups = model.measure_grad_groups(batch_size=16)
    _, names, _, g_a, g_x = _split_gradients(model)
    assert set(groups) == {parameter_group(n) for n in names} >= {"embed_return", "block0.attn", "block0.mlp", "ln_f"}
    for group, measured in groups.items():
        pairs = [(a, x) for n, a, x in zip(names, g_a, g_x, strict=True) if parameter_group(n) == group]
        flat_a = th.cat([(a if a is not None else th.zeros_like(x)).flatten() for a, x in pairs])
        flat_x = th.cat([(x if x is not None else th.zeros_like(a)).flatten() for a, x in pairs])
        norm_a, norm_x = float(flat_a.norm()), float(flat_x.norm())
        assert measured["action_share"] == pytest.approx(norm_a / (norm_a + norm_x), rel=1e-4)
        if norm_a > 0 and norm_x > 0:
            assert measured["cos"] == pytest.approx(
                float(th.nn.functional.cosine_similarity(flat_a, flat_x, dim=0)), abs=1e-4
            )


def test_per_group_measures_are_logged_at_the_interval(tmp_path) -> None:
    model = make(MODT, fresh_dataset(), grad_norm_interval=5)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(10, log_interval=10)
    with open(tmp_path / "progress.csv") as stream:
        (row,) = list(csv.DictReader(stream))
    for group in ("embed_return", "embed_action", "block0.attn", "block1.mlp", "ln_f"):
        assert -1.0 <= float(row[f"train/grad_cos/{group}"]) <= 1.0
        assert 0.0 < float(row[f"train/grad_action_share/{group}"]) <= 1.0


def test_the_action_sensitivity_to_the_return_prompt_is_zero_when_the_return_is_not_an_input() -> None:
    model = make(MODT, fresh_dataset())
    model.learn(10)
    measured = model.measure_heads(batch_size=16)
    assert set(measured) == {"return_error", "state_error", "action_rtg_sensitivity"}
    assert measured["return_error"] > 0 and measured["action_rtg_sensitivity"] > 0
    with th.no_grad():
        model.policy.embed_return.weight.zero_()
    assert model.measure_heads(batch_size=16)["action_rtg_sensitivity"] == 0.0


def test_return_error_is_in_reward_units() -> None:
    model = make(MODT, fresh_dataset())
    model.learn(3)
    small = model.measure_heads(batch_size=16)["return_error"]
    with th.no_grad():  # a return head 1.0 off at the 1e-3 scale is 1,000 reward units off
        model.policy.return_head.linear.bias[0] += 1.0
    assert model.measure_heads(batch_size=16)["return_error"] == pytest.approx(1000.0, abs=small + 1.0)


# ---------------------------------------------------------------------------------------------- initialisation
def test_gpt2_init_starts_every_linear_and_embedding_layer_at_n_0_002_and_chen_keeps_pytorchs() -> None:
    dataset = fresh_dataset()
    wide = {"embed_dim": 64, "n_layer": 1, "n_head": 1}
    gpt2 = DT("TransformerPolicy", dataset=dataset, policy_kwargs={**wide, "init": "gpt2"}).policy
    chen = DT("TransformerPolicy", dataset=dataset, policy_kwargs=wide).policy
    for module in (gpt2.embed_timestep, gpt2.embed_state, gpt2.action_head.linear, gpt2.return_head.linear):
        assert float(module.weight.detach().std()) == pytest.approx(0.02, rel=0.15)
    for module in (gpt2.embed_state, gpt2.embed_return, gpt2.action_head.linear):
        assert float(module.bias.detach().abs().max()) == 0
    assert float(chen.embed_timestep.weight.detach().std()) == pytest.approx(1.0, rel=0.1)  # nn.Embedding's N(0, 1)
    assert float(chen.embed_state.bias.detach().abs().max()) > 0
    for a, b in zip(gpt2.transformer.parameters(), chen.transformer.parameters(), strict=True):
        assert a.shape == b.shape  # the blocks are GPT-2's in both


def test_new_settings_at_their_neutral_value_keep_the_committed_run_keys() -> None:
    plain = resolved_kwargs("MOTRDT", {"policy_kwargs": {"embed_dim": 64}})
    neutral_settings = {"aux_gradient": "linear", "aux_anneal_updates": 0}
    neutral = resolved_kwargs("MOTRDT", {**neutral_settings, "policy_kwargs": {"embed_dim": 64, "init": "chen"}})
    assert neutral == plain and "aux_gradient" not in plain and "init" not in plain["policy_kwargs"]
    # MODT's default moved to "detached": its default runs get new keys, its runs of the paper's sum keep theirs
    linear = resolved_kwargs("MODT", {"aux_gradient": "linear"})
    assert "aux_gradient" not in linear and resolved_kwargs("MODT", {})["aux_gradient"] == "detached"
    assert resolved_kwargs("MODT", {"aux_gradient": "project"})["aux_gradient"] == "project"
    assert resolved_kwargs("MODT", {"policy_kwargs": {"init": "gpt2"}})["policy_kwargs"]["init"] == "gpt2"
