"""Features extractors for image and Dict observations: SB3's own, and two that fit small frames.

The state token of a decision transformer (and BC's MLP input) is an SB3 ``BaseFeaturesExtractor``'s
features of the observation, chosen as SB3's policies choose it (``policy_kwargs=dict(features_extractor_class=...,
features_extractor_kwargs=...)``); by default:

=================================================  ==========================================================
observation space                                  default extractor
=================================================  ==========================================================
a flat Box ``(n,)``                                none: ``Linear(n, C)`` of the normalized vector (the paper's)
a frame of at least 36 x 36 (Atari's 84 x 84 x 4)  SB3's ``NatureCNN`` (its convolutions need 36 pixels a side)
a smaller frame (MinAtar's 10 x 10 x n)            :class:`MinAtarCNN`
another Box (a 2-D array)                          SB3's ``FlattenExtractor``
a Dict (MiniGrid's image and direction)            :class:`MultiInputExtractor` (SB3's ``CombinedExtractor``)
=================================================  ==========================================================

Extractors are given the channel-first space (SB3's layout after ``VecTransposeImage``): the policy transposes
a channel-last frame before it. A model file names its extractor class (``"NatureCNN"``); one not defined
here or in SB3's ``torch_layers`` is looked up by its ``"module:qualname"`` only when the caller passes it
again (``load(..., custom_objects={"policy_kwargs": ...})``): loading never imports code the file names.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from torch import nn

# NatureCNN's convolutions (8 / 4, 4 / 2, 3 / 1) leave no pixel of a side under 36.
NATURE_CNN_MIN_SIDE = 36


class MinAtarCNN(BaseFeaturesExtractor):
    """The network of MinAtar's baselines: one 3 x 3 convolution of 16 channels (stride 1, no padding), ReLU, then a
    linear layer to ``features_dim`` with ReLU.

    Young and Tian, "MinAtar: An Atari-Inspired Testbed for Thorough and Reproducible Reinforcement Learning
    Experiments", https://arxiv.org/abs/1903.03176 (their DQN's torso, 128 units). Fits any frame of at
    least 3 x 3 (MinAtar's 10 x 10 x n, MiniGrid's 7 x 7 x 3), of any dtype and bounds (MinAtar's frames
    are 0/1: SB3's ``preprocess_obs`` scales only uint8 0..255 frames).

    :param observation_space: a channel-first 3-D Box (``(C, H, W)``)
    :param features_dim: width of the features
    :param channels: output channels of the convolution
    """

    def __init__(self, observation_space: spaces.Box, features_dim: int = 128, channels: int = 16) -> None:
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
            raise ValueError(f"MinAtarCNN: expected a 3-D Box (C, H, W), got {observation_space}")
        super().__init__(observation_space, features_dim)
        n_channels, height, width = observation_space.shape
        if min(height, width) < 3:
            raise ValueError(f"MinAtarCNN: frames of at least 3 x 3 pixels, got {observation_space.shape}")
        self.cnn = nn.Sequential(nn.Conv2d(n_channels, channels, kernel_size=3, stride=1), nn.ReLU(), nn.Flatten())
        self.linear = nn.Sequential(nn.Linear(channels * (height - 2) * (width - 2), features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.cnn(observations))  # type: ignore[no-any-return]


def _frame_extractor(space: spaces.Box, features_dim: int, normalized_image: bool) -> BaseFeaturesExtractor:
    """NatureCNN where the frame allows it, else MinAtarCNN."""
    if min(space.shape[1:]) >= NATURE_CNN_MIN_SIDE:
        return NatureCNN(space, features_dim=features_dim, normalized_image=normalized_image)
    return MinAtarCNN(space, features_dim=features_dim)


class MultiInputExtractor(CombinedExtractor):
    """SB3's ``CombinedExtractor`` (one extractor per key, their features concatenated), with a small frame's
    extractor where ``NatureCNN`` cannot run: an image key under 36 pixels a side (MiniGrid's 7 x 7 x 3) gets
    :class:`MinAtarCNN`. Other keys are flattened (a Discrete entry as SB3's one-hot code), as SB3's.

    :param observation_space: a Dict space (image keys channel-first)
    :param cnn_output_dim: features of each image key
    :param normalized_image: as SB3's: skip the uint8 / bounds checks of an image key
    """

    def __init__(
        self, observation_space: spaces.Dict, cnn_output_dim: int = 256, normalized_image: bool = False
    ) -> None:
        BaseFeaturesExtractor.__init__(self, observation_space, features_dim=1)
        extractors: dict[str, nn.Module] = {}
        total = 0
        for key, subspace in observation_space.spaces.items():
            if is_image_space(subspace, normalized_image=normalized_image):
                extractors[key] = _frame_extractor(subspace, cnn_output_dim, normalized_image)  # type: ignore[arg-type]
                total += cnn_output_dim
            else:
                extractors[key] = nn.Flatten()
                total += get_flattened_obs_dim(subspace)
        self.extractors = nn.ModuleDict(extractors)
        self._features_dim = total


# The extractors a model file may name, by name.
KNOWN_EXTRACTORS: dict[str, type[BaseFeaturesExtractor]] = {
    cls.__name__: cls for cls in (NatureCNN, CombinedExtractor, FlattenExtractor, MinAtarCNN, MultiInputExtractor)
}


def default_extractor(space: spaces.Space) -> type[BaseFeaturesExtractor]:
    """The extractor of the module's table for a (channel-first) image or Dict space."""
    if isinstance(space, spaces.Dict):
        return MultiInputExtractor
    if len(space.shape or ()) == 3 and min(space.shape[1:]) >= NATURE_CNN_MIN_SIDE and is_image_space(space):  # type: ignore[index]
        return NatureCNN
    if len(space.shape or ()) == 3 and min(space.shape[1:]) >= 3:  # type: ignore[index]
        return MinAtarCNN
    return FlattenExtractor


def extractor_class(value: type[BaseFeaturesExtractor] | str) -> type[BaseFeaturesExtractor]:
    """A features extractor class, or the name a model file holds for it (:data:`KNOWN_EXTRACTORS`)."""
    if isinstance(value, type):
        if not issubclass(value, BaseFeaturesExtractor):
            raise ValueError(f"features_extractor_class: {value.__name__} is not an SB3 BaseFeaturesExtractor")
        return value
    if value in KNOWN_EXTRACTORS:
        return KNOWN_EXTRACTORS[value]
    raise ValueError(
        f"features_extractor_class: {value!r} is not one of {sorted(KNOWN_EXTRACTORS)}; a model file names a custom "
        "extractor without importing it: pass the class again with load(path, custom_objects={'policy_kwargs': "
        "{'features_extractor_class': MyExtractor, ...}})"
    )


def extractor_name(value: type[BaseFeaturesExtractor] | str) -> str:
    """How a model file names an extractor class: its name, or ``"module:qualname"`` for a custom one."""
    if isinstance(value, str):
        return value
    if KNOWN_EXTRACTORS.get(value.__name__) is value:
        return value.__name__
    return f"{value.__module__}:{value.__qualname__}"


def channel_first(space: spaces.Space) -> spaces.Space:
    """``space`` as SB3's extractors take it: a channel-last frame (:func:`needs_transpose`) transposed to
    ``(C, H, W)`` as ``VecTransposeImage`` does, in a Dict key by key; other spaces as they are."""
    if isinstance(space, spaces.Dict):
        return spaces.Dict({key: channel_first(value) for key, value in space.spaces.items()})
    if needs_transpose(space):
        assert isinstance(space, spaces.Box)
        low, high = (np.transpose(bound, (2, 0, 1)) for bound in (space.low, space.high))
        return spaces.Box(low=low, high=high, dtype=space.dtype)  # type: ignore[arg-type]
    return space


def needs_transpose(space: spaces.Space) -> bool:
    """Whether ``space`` is a channel-last frame: a 3-D Box whose smallest dimension is not the first (SB3's
    ``is_image_space_channels_first`` heuristic), uint8 or not (MinAtar's 0/1 frames are bool)."""
    return isinstance(space, spaces.Box) and len(space.shape) == 3 and int(np.argmin(space.shape)) != 0


def features_extractor_kwargs_json(kwargs: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with its extractor class named (:func:`extractor_name`), for the model file."""
    if "features_extractor_class" in kwargs and kwargs["features_extractor_class"] is not None:
        kwargs = {**kwargs, "features_extractor_class": extractor_name(kwargs["features_extractor_class"])}
    return kwargs


def extract_features(
    extractor: BaseFeaturesExtractor,
    observation_space: spaces.Space,
    observations: th.Tensor | dict[str, th.Tensor],
    normalize_images: bool,
    dtype: th.dtype,
) -> th.Tensor:
    """The features ``(..., features_dim)`` of observations ``(..., *shape)`` (any leading axes: a batch of windows
    ``(B, K)``), as SB3's ``BaseModel.extract_features`` computes them: ``preprocess_obs`` (uint8 frames / 255,
    Discrete entries one-hot), a channel-last frame transposed (``VecTransposeImage``'s job in SB3), the
    extractor; its input cast to ``dtype``, the weights' (a bf16 inference copy)."""
    from stable_baselines3.common.preprocessing import preprocess_obs

    if isinstance(observation_space, spaces.Dict):
        assert isinstance(observations, dict)
        parts = dict(observation_space.spaces.items())
        arrays = observations
    else:
        assert isinstance(observations, th.Tensor)
        parts, arrays = {"": observation_space}, {"": observations}
    lead: tuple[int, ...] = ()
    inputs: dict[str, th.Tensor] = {}
    for key, space in parts.items():
        shape = tuple(space.shape or ())
        array = arrays[key]
        lead = tuple(array.shape[: array.dim() - len(shape)])
        flat = preprocess_obs(array.reshape(-1, *shape), space, normalize_images)
        assert isinstance(flat, th.Tensor)
        if needs_transpose(space):
            flat = flat.permute(0, 3, 1, 2)
        inputs[key] = flat.to(dtype)
    features = extractor(inputs if isinstance(observation_space, spaces.Dict) else inputs[""])
    return features.reshape(*lead, -1)  # type: ignore[no-any-return]
