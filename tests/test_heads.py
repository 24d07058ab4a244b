"""The heads' likelihoods and the objectives' balance: what each choice the paper leaves open does."""

from __future__ import annotations

import csv
import math

import pytest
import torch as th
from conftest import TINY_KWARGS
from stable_baselines3.common.logger import configure

from sb3_modt import MODT, MOTRDT
from sb3_modt.common.heads import GaussianHead


def head_with(mean: float, log_std: float, dim: int = 1, **kwargs) -> GaussianHead:
    """A head whose output is (mean, log_std) for every input (zero weights, set biases)."""
    head = GaussianHead(4, dim, **kwargs)
    with th.no_grad():
        head.linear.weight.zero_()
        head.linear.bias.copy_(th.tensor([mean] * dim + [log_std] * dim))
    return head


def test_censored_likelihood_on_a_bound_is_the_gaussian_mass_beyond_it() -> None:
    head = head_with(0.3, math.log(0.5), likelihood="censored")
    hidden = th.zeros(1, 3, 4)
    target = th.tensor([[[1.0], [-1.0], [0.2]]])
    log_prob = head.log_prob(hidden, target)[0, :, 0]
    normal = th.distributions.Normal(0.3, 0.5)
    th.testing.assert_close(log_prob[0], th.log(1 - normal.cdf(th.tensor(1.0))))
    th.testing.assert_close(log_prob[1], th.log(normal.cdf(th.tensor(-1.0))))
    th.testing.assert_close(log_prob[2], normal.log_prob(th.tensor(0.2)))


@pytest.mark.parametrize("mean", [-3.0, 0.0, 0.99, 1.0, 4.0])
def test_censored_likelihood_at_the_bounds_is_finite_and_smooth(mean: float) -> None:
    hidden = th.zeros(1, 2, 4)
    target = th.tensor([[[1.0], [-0.999]]])  # one target on the bound, one just inside it

    def nll_and_grad(m: float) -> tuple[float, th.Tensor]:
        head = head_with(m, -1.0, likelihood="censored")
        nll = head.nll(hidden, target).sum()
        nll.backward()
        return float(nll.detach()), head.linear.bias.grad.clone()

    value, grad = nll_and_grad(mean)
    assert math.isfinite(value) and th.isfinite(grad).all()
    # The gradient is the loss's slope: no jump, no kink (central difference).
    step = 1e-2
    slope = (nll_and_grad(mean + step)[0] - nll_and_grad(mean - step)[0]) / (2 * step)
    assert slope == pytest.approx(float(grad[0]), rel=1e-2, abs=1e-2)


def test_tanh_likelihood_turns_a_bound_into_a_far_target_the_plain_gaussian_does_not() -> None:
    """Why clipped data hurts online-dt's tanh policy: +-1 is scored as a pre-tanh target of +-7.25."""
    hidden, target = th.zeros(1, 1, 4), th.ones(1, 1, 1)
    best = {}
    for likelihood in ("tanh", "gaussian"):
        means = th.linspace(-2.0, 10.0, 1201)
        with th.no_grad():
            nll = [float(head_with(float(m), 0.0, likelihood=likelihood).nll(hidden, target)) for m in means]
        best[likelihood] = float(means[int(th.tensor(nll).argmin())])
    assert best["tanh"] == pytest.approx(math.atanh(1 - 1e-6), abs=0.02)
    assert best["gaussian"] == pytest.approx(1.0, abs=0.02)


def test_mean_reduction_divides_the_summed_nll_by_the_dimensions() -> None:
    hidden, target = th.randn(2, 3, 4), th.randn(2, 3, 5)
    summed = head_with(0.1, -0.5, dim=5).nll(hidden, target)
    averaged = head_with(0.1, -0.5, dim=5, reduction="mean").nll(hidden, target)
    th.testing.assert_close(averaged, summed / 5)


def test_log_std_floor_bounds_sigma_and_so_the_gradient() -> None:
    hidden, target = th.zeros(1, 1, 4), th.full((1, 1, 1), 0.01)
    grads = {}
    for floor in (-5.0, -1.0):
        head = head_with(0.0, -10.0, log_std_min=floor)
        assert float(head(hidden)[1].detach()) == floor
        head.nll(hidden, target).sum().backward()
        grads[floor] = abs(float(head.linear.bias.grad[0]))  # d NLL / d mean = (mean - x) / sigma^2
    assert grads[-5.0] == pytest.approx(0.01 / math.exp(-10.0), rel=1e-4)
    assert grads[-1.0] == pytest.approx(0.01 / math.exp(-2.0), rel=1e-4)


def test_bad_head_settings_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="likelihood"):
        GaussianHead(4, 1, likelihood="beta")
    with pytest.raises(ValueError, match="reduction"):
        GaussianHead(4, 1, reduction="max")
    with pytest.raises(ValueError, match="log_std_min"):
        GaussianHead(4, 1, log_std_min=3.0)


@pytest.mark.parametrize("likelihood", ["gaussian", "censored", "tanh"])
def test_every_action_likelihood_trains_and_acts_inside_the_bounds(likelihood, toy_dataset) -> None:
    model = MODT("TransformerPolicy", dataset=toy_dataset, action_likelihood=likelihood, **TINY_KWARGS)
    model.learn(20)
    observations = toy_dataset.observations[:4] * 100
    actions, _ = model.predict(observations, deterministic=False)
    assert (abs(actions) <= 1.0).all()


# ---------------------------------------------------------------------------------------------- balance
@pytest.mark.parametrize("cls", [MODT, MOTRDT], ids=lambda c: c.__name__)
def test_objective_grad_norms_equal_each_weighted_term_backpropagated_alone(cls, toy_dataset) -> None:
    model = cls("TransformerPolicy", dataset=toy_dataset, aux_gradient="linear", **TINY_KWARGS)  # the paper's sum
    model.learn(10)
    norms = model.measure_grad_norms(batch_size=16)
    assert set(norms) == set(model._weights())
    model.policy.set_training_mode(False)
    batch = model._batch_to_tensors(
        type(model.sampler)(toy_dataset, context_len=model.context_len, n_bins=model.n_bins, seed=0).sample(16)
    )
    shared = model.policy.shared_parameters()
    heads = [p for p in model.policy.parameters() if all(p is not q for q in shared)]
    assert heads and len(shared) + len(heads) == len(list(model.policy.parameters()))
    for name, weight in model._weights().items():
        model.policy.zero_grad()
        _, terms = model._loss_terms(batch)
        (weight * terms[name]).backward()
        expected = th.sqrt(sum(p.grad.pow(2).sum() for p in shared if p.grad is not None))
        assert norms[name] == pytest.approx(float(expected), rel=1e-4)


def test_grad_norms_are_logged_per_objective_and_never_change_training(toy_dataset, tmp_path) -> None:
    logged = MODT("TransformerPolicy", dataset=toy_dataset, grad_norm_interval=5, aux_gradient="linear", **TINY_KWARGS)
    logged.set_logger(configure(str(tmp_path), ["csv"]))
    logged.learn(20, log_interval=10)
    plain = MODT("TransformerPolicy", dataset=toy_dataset, grad_norm_interval=0, aux_gradient="linear", **TINY_KWARGS)
    plain.learn(20)
    for a, b in zip(logged.policy.parameters(), plain.policy.parameters()):
        assert th.equal(a, b)
    with open(tmp_path / "progress.csv") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 2
    for name in ("action_nll", "state_nll", "return_nll"):
        assert all(float(row[f"train/grad_norm/{name}"]) > 0 for row in rows)
    shares = [
        sum(float(row[f"train/grad_share/{n}"]) for n in ("action_nll", "state_nll", "return_nll")) for row in rows
    ]
    assert shares == pytest.approx([1.0, 1.0])


def test_a_near_deterministic_target_takes_the_shared_gradient_unless_sigma_is_floored(toy_dataset) -> None:
    """The imbalance the package measured on Hopper, on a toy problem: the next state of the toy data
    is pure noise but its return is near-deterministic, so the return head's sigma shrinks and its
    share of the shared gradient grows as 1/sigma; a floor on log sigma bounds it."""
    shares = {}
    for floor in (-5.0, 0.0):
        model = MODT(
            "TransformerPolicy",
            dataset=toy_dataset,
            aux_log_std_min=floor,
            aux_gradient="linear",  # the paper's sum: the return head's gradient reaches the shared layers
            **{**TINY_KWARGS, "learning_rate": 3e-3, "warmup_steps": 1},
        )
        model.learn(150)
        norms = model.measure_grad_norms(batch_size=64)
        shares[floor] = norms["return_nll"] / sum(norms.values())
    assert shares[-5.0] > 2 * shares[0.0]


def test_a_model_file_from_before_the_balance_settings_loads_with_the_loss_it_was_trained_with(
    toy_dataset, tmp_path
) -> None:
    import json
    import zipfile

    path = tmp_path / "old.zip"
    MODT("TransformerPolicy", dataset=toy_dataset, action_likelihood="tanh", **TINY_KWARGS).save(path)
    with zipfile.ZipFile(path) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    for key in (
        "action_likelihood",
        "nll_reduction",
        "aux_log_std_min",
        "optimizer",
        "aux_gradient",
        "aux_anneal_updates",
    ):
        del data["settings"][key]
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    loaded = MODT.load(path)
    assert (loaded.action_likelihood, loaded.nll_reduction, loaded.aux_log_std_min) == ("tanh", "sum", -5.0)
    assert loaded.policy.action_head.likelihood == "tanh" and loaded.policy.state_head.log_std_min == -5.0
    assert loaded.aux_gradient == "linear"  # the paper's sum, before MODT's default became "detached"
