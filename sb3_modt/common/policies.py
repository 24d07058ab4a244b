"""``TransformerPolicy``: token embeddings, the causal transformer and the prediction heads.

One policy serves DT, ODT-O, MO-DT and MO-TRDT. Per time step it embeds the tokens

- ``(g_t, s_t, a_t)`` (DT, MO-DT), or
- ``(g_t, s_t, ā_t, a_t)`` when ``n_bins`` is set (MO-TRDT, with the ordinal action region ``ā_t``),

interleaves them into one sequence, and reads each prediction from the hidden state of the last token
its target may depend on (paper §4, causal order inside a step):

=========================  ==========================  ======================================
prediction                 read from token             sees
=========================  ==========================  ======================================
action ``a_t``             ``s_t``                     ``g_<=t, s_<=t, (ā_<t), a_<t``
region ``ā_t``             ``s_t``                     same as the action: ``a_t`` never sees ``ā_t``
next return ``g_{t+1}``    ``a_t``                     everything up to ``a_t`` (§4.3)
next state ``s_{t+1}``     ``a_t`` (paper's ρ, J_1)    everything up to ``a_t``
or state ``s_t``           ``g_t`` (``state_from="return"``, a deviation: ``g_t`` carries ``r_{t-1}``)
=========================  ==========================  ======================================
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_modt.common.actions import ActionCoding
from sb3_modt.common.context import DecisionContext
from sb3_modt.common.extractors import (
    NATURE_CNN_MIN_SIDE,
    MultiInputExtractor,
    NatureCNN,
    channel_first,
    default_extractor,
    extract_features,
    extractor_class,
)
from sb3_modt.common.heads import BernoulliHead, CategoricalHead, DeterministicHead, GaussianHead, make_head
from sb3_modt.common.inference import inference_copy, numpy_stats
from sb3_modt.common.observations import ObservationCoding, Observations
from sb3_modt.common.transformer import CausalTransformer, KVCache, TransformerConfig, gpt2_init

# How the policy's weights start (the paper is silent). The transformer is GPT-2's either way.
# "chen": the embeddings and heads keep PyTorch's defaults (Chen et al.'s code: nn.Embedding N(0, 1),
# nn.Linear uniform); "gpt2": they too are N(0, 0.02) with zero biases (GPT-2, nanoGPT, CORL's DT).
INITS = ("chen", "gpt2")
# Bound on normalized observations and scaled returns fed to the network at inference.
INPUT_LIMIT = 1e4


def _default_optimizer() -> type[th.optim.Optimizer]:
    from pytorch_optimizer import Lamb

    return Lamb


class TransformerPolicy(BasePolicy):
    """Decision-transformer policy with action, state, return and (optionally) region heads.

    :param observation_space: observation space
    :param action_space: the action space: Box actions are modelled scaled to ``[-1, 1]``, Discrete and
        MultiDiscrete ones as one-hot codes (:mod:`sb3_modt.common.actions`)
    :param lr_schedule: learning-rate schedule (used for the optimizer's initial rate)
    :param context_len: ``K``, the number of time steps in a context
    :param embed_dim: width of the transformer
    :param n_layer: number of blocks
    :param n_head: attention heads per block
    :param dropout: dropout rate
    :param activation: MLP nonlinearity (``"relu"`` in the paper)
    :param n_bins: action-region bins per dimension; enables MO-TRDT's region tokens and head
    :param action_head: ``"gaussian"`` (MO-DT / ODT-O) or ``"deterministic"`` (DT), for Box actions; a discrete
        action's head is categorical (cross-entropy, as Chen et al.'s DT on Atari) whichever is set
    :param head: kind of the state and return heads, ``"gaussian"`` or ``"deterministic"`` (Fig. 4a)
    :param action_likelihood: how a Gaussian action head scores the dataset's actions: ``"gaussian"``
        (the paper's ``N(mu, Sigma)``, clipped when acting), ``"tanh"`` (online-dt's tanh-squashed
        Gaussian) or ``"censored"`` (``N(mu, Sigma)`` with the mass beyond a bound on actions at +-1)
    :param nll_reduction: ``"sum"`` or ``"mean"`` of each NLL (Gaussian, and the region code's BCE) over
        its dimensions
    :param aux_log_std_min: lower bound of the state and return heads' ``log sigma``
    :param state_from: ``"action"`` (predict ``s_{t+1}`` from the ``a_t`` token: the paper's J_1,
        whose ρ conditions on ``a_<=t``) or ``"return"`` (predict ``s_t`` from the ``g_t`` token, a
        deviation: that token also sees ``g_{t-1} - g_t = r_{t-1}``)
    :param timestep_embedding: add a learned embedding of the episode step to every token (off in the paper)
    :param max_timestep: largest episode step the timestep embedding distinguishes
    :param init: ``"chen"`` (embeddings and heads at PyTorch's defaults, as Chen et al.'s code) or
        ``"gpt2"`` (every linear and embedding layer N(0, 0.02), biases 0, as GPT-2 and CORL's DT);
        the transformer's blocks are GPT-2's in both
    :param state_mean: dataset mean of the observations, for normalization (flat Box vectors only)
    :param state_std: dataset standard deviation of the observations
    :param reward_scale: factor applied to returns before embedding them
    :param features_extractor_class: SB3 features extractor of image and Dict observations (its features are
        the state token's input, ``J_1``'s target); by default NatureCNN, MinAtarCNN or MultiInputExtractor as
        :mod:`sb3_modt.common.extractors` says; for a flat Box, None keeps the paper's linear embedding
    :param features_extractor_kwargs: its keyword arguments
    :param normalize_images: SB3's: scale uint8 frames by 1/255 before the extractor
    :param optimizer_class: optimizer (LAMB from ``pytorch_optimizer`` by default, as in the paper)
    :param optimizer_kwargs: its keyword arguments
    """

    # buffers (register_buffer)
    state_mean: th.Tensor
    state_std: th.Tensor
    features_extractor: BaseFeaturesExtractor | None  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box | spaces.Discrete | spaces.MultiDiscrete,
        lr_schedule: Schedule,
        context_len: int = 20,
        embed_dim: int = 256,
        n_layer: int = 4,
        n_head: int = 4,
        dropout: float = 0.1,
        activation: str = "relu",
        n_bins: int | None = None,
        action_head: str = "gaussian",
        head: str = "gaussian",
        action_likelihood: str = "gaussian",
        nll_reduction: str = "mean",
        aux_log_std_min: float = 0.0,
        state_from: str = "action",
        timestep_embedding: bool = False,
        max_timestep: int = 1000,
        init: str = "chen",
        state_mean: np.ndarray | list[float] | None = None,
        state_std: np.ndarray | list[float] | None = None,
        reward_scale: float = 1e-3,
        features_extractor_class: type[BaseFeaturesExtractor] | str | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] | None = None,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class or _default_optimizer(),
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        if init not in INITS:
            raise ValueError(f"init: {init!r} is not one of {INITS}")
        if state_from not in ("return", "action"):
            raise ValueError(f"state_from: {state_from!r} is not 'return' or 'action'")
        self.observation_coding = ObservationCoding.from_space(observation_space)
        obs_dim = self.observation_coding.obs_dim
        self.action_coding = ActionCoding.from_space(action_space)
        act_dim = self.action_coding.width  # a discrete action is its one-hot code (sb3_modt.common.actions)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.context_len = context_len
        self.n_bins = n_bins
        self.region_dim = None if n_bins is None else n_bins * act_dim
        self.tokens_per_step = 3 if n_bins is None else 4
        self.action_head_kind, self.head_kind, self.state_from = action_head, head, state_from
        self.max_timestep = max_timestep
        self.reward_scale = reward_scale
        self.config = TransformerConfig(embed_dim, n_layer, n_head, dropout, activation)
        self._kwargs = dict(
            context_len=context_len, embed_dim=embed_dim, n_layer=n_layer, n_head=n_head, dropout=dropout,
            activation=activation, n_bins=n_bins, action_head=action_head, head=head,
            action_likelihood=action_likelihood, nll_reduction=nll_reduction, aux_log_std_min=aux_log_std_min,
            state_from=state_from,
            timestep_embedding=timestep_embedding, max_timestep=max_timestep, init=init, reward_scale=reward_scale,
        )  # fmt: skip

        mean = np.zeros(obs_dim) if state_mean is None else np.asarray(state_mean, dtype=np.float32)
        std = np.ones(obs_dim) if state_std is None else np.asarray(state_std, dtype=np.float32)
        self.register_buffer("state_mean", th.as_tensor(mean, dtype=th.float32))
        self.register_buffer("state_std", th.as_tensor(std, dtype=th.float32))
        # The state token's input: the normalized vector, or an extractor's features (frames, Dict entries).
        self.features_extractor, state_dim = make_features_extractor(
            observation_space, self.observation_coding, features_extractor_class, self.features_extractor_kwargs,
            self.default_features_extractor,
        )  # fmt: skip
        self.state_dim = state_dim
        if self.features_extractor is not None and state_from == "return":
            raise ValueError(
                "state_from: 'return' predicts s_t itself; with a features extractor (image and Dict observations) "
                "J_1's target is the next observation's features, read at the a_t token: use state_from='action'"
            )

        # One linear embedding per token type, no positional embedding (paper appendix).
        self.embed_return = nn.Linear(1, embed_dim)
        self.embed_state = nn.Linear(state_dim, embed_dim)
        self.embed_action = nn.Linear(act_dim, embed_dim)
        self.embed_region = nn.Linear(self.region_dim, embed_dim) if self.region_dim else None
        self.embed_timestep = nn.Embedding(max_timestep + 1, embed_dim) if timestep_embedding else None
        self.embed_ln = nn.LayerNorm(embed_dim)
        self.transformer = CausalTransformer(self.config)

        self.action_head: GaussianHead | DeterministicHead | CategoricalHead = (
            CategoricalHead(embed_dim, self.action_coding.nvec, nll_reduction)
            if self.action_coding.discrete
            else make_head(
                action_head, embed_dim, act_dim, squash=True, likelihood=action_likelihood, reduction=nll_reduction
            )
        )
        aux: dict[str, Any] = dict(reduction=nll_reduction, log_std_min=aux_log_std_min)
        self.state_head = make_head(head, embed_dim, state_dim, **aux)  # J_1: s_{t+1}, or its features
        self.return_head = make_head(head, embed_dim, 1, **aux)
        self.region_head = BernoulliHead(embed_dim, self.region_dim, nll_reduction) if self.region_dim else None
        if init == "gpt2":
            for child in self.children():
                if child is not self.transformer:  # already GPT-2's, with its scaled residual projections
                    child.apply(gpt2_init)

        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    # Token positions inside one step.
    @property
    def return_token(self) -> int:
        return 0

    @property
    def state_token(self) -> int:
        return 1

    @property
    def action_token(self) -> int:
        return self.tokens_per_step - 1

    def token_offset(self, token: str) -> int:
        """Position inside a step of the ``"return"``, ``"state"``, ``"region"`` or ``"action"`` token."""
        offsets = {"return": self.return_token, "state": self.state_token, "action": self.action_token}
        if self.n_bins is not None:
            offsets["region"] = self.state_token + 1
        return offsets[token]

    def shared_parameters(self) -> list[nn.Parameter]:
        """Every parameter but the prediction heads': the layers all objectives train together."""
        return [p for _, p in self.named_shared_parameters()]

    def named_shared_parameters(self) -> list[tuple[str, nn.Parameter]]:
        """:meth:`shared_parameters` with their names (``embed_return.weight``, ``transformer.blocks.0...``)."""
        heads = ("action_head.", "state_head.", "return_head.", "region_head.")
        return [(name, p) for name, p in self.named_parameters() if not name.startswith(heads)]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(self._kwargs)
        return data

    # The extractor of image and Dict observations when policy_kwargs name none (the aliases' SB3 defaults).
    default_features_extractor: type[BaseFeaturesExtractor] | None = None

    # ------------------------------------------------------------------ sequence building
    def normalize_observations(self, observations: Any) -> Any:
        """Flat vectors normalized by the dataset's statistics; frames and Dict entries as they are (raw)."""
        if not self.observation_coding.flat:
            return observations
        return (observations - self.state_mean) / self.state_std

    def state_features(self, observations: Any) -> th.Tensor:
        """The state token's input (B, K, state_dim): the (normalized) vector itself, or the features extractor's
        features of the observations (:func:`~sb3_modt.common.extractors.extract_features`)."""
        if self.features_extractor is None:
            return observations  # type: ignore[no-any-return]
        dtype = self.embed_ln.weight.dtype
        extractor, space = self.features_extractor, self.observation_space
        return extract_features(extractor, space, observations, self.normalize_images, dtype)

    def prepare(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """A window batch as the network and the loss read it, made once: the observations (and next
        observations) normalized by the dataset's statistics, the returns-to-go (and next returns) scaled
        by ``reward_scale``; the other entries as they are. With a features extractor, J_1's target is
        :meth:`feature_target` of the next observations."""
        prepared = dict(batch)
        for key in ("observations", "next_observations"):
            if key in batch:
                prepared[key] = self.normalize_observations(batch[key])
        if self.features_extractor is not None and "next_observations" in batch:
            prepared["next_observations"] = self.feature_target(prepared["next_observations"])
        for key in ("returns_to_go", "next_returns"):
            if key in batch:
                prepared[key] = batch[key] * self.reward_scale
        return prepared

    @th.no_grad()
    def feature_target(self, observations: Any) -> th.Tensor:
        """J_1's target for image and Dict observations (B, K, state_dim): the extractor's features with a
        stop-gradient (self-predictive RL's target, SPR's and BYOL's: no gradient reaches the extractor through
        its own target), layer-normalized (each vector to mean 0, variance 1; those methods L2-normalize theirs)
        so that neither the features' scale nor a shrinking extractor makes J_1 small (README, Image and dict
        observations)."""
        features = self.state_features(observations).float()
        return F.layer_norm(features, features.shape[-1:])

    def network_inputs(self, prepared: Mapping[str, th.Tensor]) -> tuple[th.Tensor, ...]:
        """A :meth:`prepare`-d batch's ``(observations, returns, actions, timesteps, regions)`` as :meth:`embed`
        takes them (regions None for DT, MO-DT)."""
        return (
            prepared["observations"],
            prepared["returns_to_go"],
            prepared["actions"],
            prepared["timesteps"],
            prepared.get("regions"),
        )  # type: ignore[return-value]

    def embed(
        self,
        observations: th.Tensor | dict[str, th.Tensor],
        returns: th.Tensor,
        actions: th.Tensor,
        timesteps: th.Tensor,
        regions: th.Tensor | None = None,
    ) -> th.Tensor:
        """Interleave the tokens of ``K`` steps: (B, K, ...) inputs -> (B, K * tokens_per_step, C).

        ``stack(dim=2)`` then ``reshape`` orders them ``g_1 s_1 (ā_1) a_1 g_2 ...``; a plain ``cat`` along
        the sequence axis would give ``g_1 g_2 ... s_1 s_2 ...`` and silently break causality.
        """
        per_type = [self.embed_return(returns.unsqueeze(-1)), self.embed_state(self.state_features(observations))]
        if self.embed_region is not None:
            assert regions is not None, "MO-TRDT needs region codes"
            per_type.append(self.embed_region(regions))
        per_type.append(self.embed_action(actions))
        tokens = th.stack(per_type, dim=2)  # (B, K, n, C)
        if self.embed_timestep is not None:
            tokens = tokens + self.embed_timestep(timesteps).unsqueeze(2)
        batch, steps = returns.shape
        return self.embed_ln(tokens.reshape(batch, steps * self.tokens_per_step, -1))  # (B, K * n, C)

    def hidden_states(self, *inputs: th.Tensor | None) -> th.Tensor:
        """Transformer output regrouped per step: (B, K, tokens_per_step, C)."""
        tokens = self.embed(*inputs)  # type: ignore[arg-type]
        hidden, _ = self.transformer(tokens)
        batch, length, channels = hidden.shape
        return hidden.view(batch, length // self.tokens_per_step, self.tokens_per_step, channels)

    def hidden_by_type(self, *inputs: th.Tensor | None, token_types: Sequence[int]) -> dict[int, th.Tensor]:
        """The hidden states (B, K, C) of each token type in ``token_types`` (offsets inside a step).

        The same values as :meth:`hidden_states`; when a loss reads only some token types (DT's action
        head reads the ``s_t`` tokens alone), the last block computes only those.
        """
        wanted = sorted(set(token_types))
        if len(wanted) == self.tokens_per_step:
            hidden = self.hidden_states(*inputs)
            return {kind: hidden[:, :, kind] for kind in wanted}
        tokens = self.embed(*inputs)  # type: ignore[arg-type]
        batch, length, channels = tokens.shape
        steps = length // self.tokens_per_step
        offsets = th.as_tensor(wanted, device=tokens.device)
        positions = (th.arange(steps, device=tokens.device)[:, None] * self.tokens_per_step + offsets).flatten()
        hidden, _ = self.transformer(tokens, query=positions)  # (B, K * len(wanted), C)
        hidden = hidden.view(batch, steps, len(wanted), channels)
        return {kind: hidden[:, :, index] for index, kind in enumerate(wanted)}

    # ------------------------------------------------------------------ inference
    def new_context(self, n_envs: int, target_return: float, context_len: int | None = None) -> DecisionContext:
        """An empty context of ``context_len`` steps (default: the training ``K``) for ``n_envs`` envs."""
        return DecisionContext.empty(
            n_envs,
            context_len or self.context_len,
            self.obs_dim,
            self.act_dim,
            self.region_dim,
            target_return * self.reward_scale,
            self.observation_coding,
        )

    def inference_net(self, dtype: th.dtype = th.float32) -> TransformerPolicy:
        """This policy, or for ``dtype=torch.bfloat16`` a bf16 copy of it for acting (no optimizer, eval mode).

        The copy is rebuilt when any weight has changed since it was made, so it never acts on stale
        weights; acting on bf16 weights skips autocast's per-call casts of every weight matrix.
        """
        return self if dtype == th.float32 else inference_copy(self, dtype)

    def normalize_for_context(self, observations: Observations) -> Observations:
        """Observations (n, obs_dim) as the context holds them: normalized by the dataset's statistics and
        bounded. Far outside the data (thousands of standard deviations) the network's answer means nothing,
        but float32 LayerNorm would overflow to NaN: the bound keeps actions defined. Frames and Dict
        entries are held raw, in their dtype (the network scales them)."""
        if not self.observation_coding.flat:
            return observations
        assert isinstance(observations, np.ndarray)
        mean, std = numpy_stats(self)
        normalized = (observations - mean) / std
        np.clip(normalized, -INPUT_LIMIT, INPUT_LIMIT, out=normalized)
        return normalized

    @th.inference_mode()
    def act(
        self,
        context: DecisionContext,
        slot: np.ndarray,
        deterministic: bool,
        predict_return: bool,
        dtype: th.dtype = th.float32,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The step each row began at ``slot`` (:meth:`DecisionContext.begin`): reads the context, never writes it.

        :return: the actions as the network codes them (n, act_dim): in ``[-1, 1]``, or one-hot (discrete);
            their ordinal region codes (MO-TRDT, else None);
            with ``predict_return``, the return head's ``g_{t+1}`` after the chosen action (MO-DT's inference,
            paper §4.3), else None. With ``dtype=torch.bfloat16`` the network runs on a bf16 copy of the
            weights, outside autocast.
        """
        if dtype == th.float32:
            return self._act(context, slot, deterministic, predict_return)
        net = self.inference_net(dtype)
        with th.autocast(self.device.type, enabled=False):
            return net._act(context, slot, deterministic, predict_return)

    def _act(
        self, context: DecisionContext, slot: np.ndarray, deterministic: bool, predict_return: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        steps = int(context.length.max())
        device = self.device
        dtype = self.embed_ln.weight.dtype
        to_tensor = lambda array: th.from_numpy(np.ascontiguousarray(array[:, :steps])).to(device, dtype)  # noqa: E731
        raw = lambda array: th.from_numpy(np.ascontiguousarray(array[:, :steps])).to(device)  # noqa: E731
        observations = context.observations
        tokens = self.embed(
            to_tensor(observations)
            if self.observation_coding.flat
            else {key: raw(array) for key, array in observations.items()}
            if isinstance(observations, dict)
            else raw(observations),
            to_tensor(context.returns),
            to_tensor(context.actions),
            th.from_numpy(np.ascontiguousarray(context.timesteps[:, :steps])).to(device),
            None if context.regions is None else to_tensor(context.regions),
        )
        # Cut after the longest row's s_t token: the current step's region and action are not known yet.
        n_seen = (steps - 1) * self.tokens_per_step + self.state_token + 1
        state_pos = th.from_numpy(slot).to(device) * self.tokens_per_step + self.state_token
        at_state, cache = self.read_states(tokens[:, :n_seen], state_pos)
        head = self.action_head
        # (n, act_dim); the clamp leaves a categorical head's one-hot codes as they are
        actions = (head.mode(at_state) if deterministic else head.sample(at_state)).clamp(-1.0, 1.0)
        actions_np = actions.cpu().numpy()
        codes = None
        if self.region_dim is not None:
            from sb3_modt.data.regions import ordinal_regions

            codes = ordinal_regions(actions_np, self.n_bins)  # type: ignore[arg-type]
        next_return = None
        if predict_return:
            step = th.from_numpy(context.timesteps[np.arange(context.n_envs), slot]).to(device)
            region_codes = None if codes is None else th.from_numpy(codes).to(device, dtype)
            next_return = self.next_return(actions, region_codes, cache, state_pos, step).cpu().numpy()
        return actions_np, codes, next_return

    def read_states(self, tokens: th.Tensor, state_pos: th.Tensor) -> tuple[th.Tensor, KVCache]:
        """The hidden state (n, C) at each row's ``s_t`` token (``state_pos``, (n,)) of ``tokens`` (n, T, C),
        and the key/value cache of every token. Only the ``s_t`` tokens are read, so the last block runs
        on them alone; later tokens of a row (padding, or a step not taken yet) are not seen."""
        hidden, cache = self.transformer(tokens, query=state_pos[:, None])
        return hidden[:, 0], cache

    def next_return(
        self,
        actions: th.Tensor,
        codes: th.Tensor | None,
        cache: KVCache,
        state_pos: th.Tensor,
        step: th.Tensor,
    ) -> th.Tensor:
        """The return head's ``g_{t+1}`` (n,) after the executed ``actions`` (n, act_dim), coded (MO-DT, §4.3).

        Feeds the action's token(s) (MO-TRDT's region ``codes`` first) at episode step ``step`` (n,)
        through the ``cache`` of :meth:`read_states`: each row sees its cached tokens up to its own
        ``s_t`` and the new tokens causally among themselves.
        """
        dtype = self.embed_ln.weight.dtype
        new_tokens = [self.embed_action(actions.to(dtype))]
        if codes is not None:
            assert self.embed_region is not None
            new_tokens.insert(0, self.embed_region(codes.to(dtype)))
        extra = th.stack(new_tokens, dim=1)  # (n, m, C): [ā_t,] a_t
        if self.embed_timestep is not None:
            extra = extra + self.embed_timestep(step).unsqueeze(1)
        extra = self.embed_ln(extra)
        n_cached, n_new = cache[0][0].shape[2], extra.shape[1]
        seen = th.arange(n_cached, device=state_pos.device) <= state_pos[:, None]  # (n, n_cached)
        causal = th.ones(n_new, n_new, dtype=th.bool, device=state_pos.device).tril()
        mask = th.cat([seen[:, None, :].expand(-1, n_new, -1), causal.expand(seen.shape[0], -1, -1)], dim=2)
        hidden, _ = self.transformer(extra, past=cache, attn_mask=mask[:, None])
        return self.return_head.mode(hidden[:, -1]).squeeze(-1).float()

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:  # type: ignore[override]
        raise NotImplementedError("TransformerPolicy acts through its algorithm's predict(), which carries the context")


def make_features_extractor(
    observation_space: spaces.Space,
    coding: ObservationCoding,
    features_extractor_class: type[BaseFeaturesExtractor] | str | None,
    features_extractor_kwargs: dict[str, Any],
    default: type[BaseFeaturesExtractor] | None,
) -> tuple[BaseFeaturesExtractor | None, int]:
    """A policy's features extractor and the width of what it gives the network: none for a flat Box unless one
    is named (the paper's linear embedding of the vector), else the class named (or ``default``, or the table's
    of :mod:`sb3_modt.common.extractors`) built on the channel-first space, as SB3's policies build theirs."""
    if coding.flat and features_extractor_class is None:
        return None, coding.obs_dim
    space = channel_first(observation_space)
    if features_extractor_class is not None:
        cls = extractor_class(features_extractor_class)
    else:
        cls = default or default_extractor(space)
    shape = getattr(space, "shape", None) or ()
    if issubclass(cls, NatureCNN) and len(shape) == 3 and min(shape[1:]) < NATURE_CNN_MIN_SIDE:
        raise ValueError(
            f"NatureCNN (the 'CnnPolicy' extractor) needs frames of at least {NATURE_CNN_MIN_SIDE} x "
            f"{NATURE_CNN_MIN_SIDE} pixels, the observations are {observation_space}; use 'TransformerPolicy' (its "
            "default for smaller frames is MinAtarCNN) or policy_kwargs=dict(features_extractor_class=MinAtarCNN)"
        )
    extractor = cls(space, **features_extractor_kwargs)
    return extractor, int(extractor.features_dim)


class TransformerCnnPolicy(TransformerPolicy):
    """:class:`TransformerPolicy` whose default extractor is SB3's ``NatureCNN`` (the ``"CnnPolicy"`` alias)."""

    default_features_extractor = NatureCNN


class TransformerMultiInputPolicy(TransformerPolicy):
    """:class:`TransformerPolicy` whose default extractor is :class:`~sb3_modt.common.extractors.MultiInputExtractor`,
    SB3's ``CombinedExtractor`` (the ``"MultiInputPolicy"`` alias, for Dict observations)."""

    default_features_extractor = MultiInputExtractor
