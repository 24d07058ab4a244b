"""Gymnasium envs registered by this package: MiniGrid without its ``mission`` string.

A MiniGrid observation is a ``Dict`` of ``image`` (7 x 7 x 3 uint8: object, colour and state indices of the
agent's view), ``direction`` (``Discrete(4)``) and ``mission`` (a ``Text`` sentence). Within one env family the
mission is the same sentence in every episode (``"use the key to open the door and then get to the goal"`` for
DoorKey, ``"get to the green goal square"`` for Empty), so it carries no information a policy could use, and a
``Text`` space has no array layout: this package drops it. :class:`DropMission` is the wrapper; importing this
module registers, for each MiniGrid id of :data:`MINIGRID_IDS`, the same env with the wrapper applied, under
``<id without -vN>-NoMission-vN``. Any ``gymnasium.make`` can build them by naming this module first::

    gym.make("sb3_modt.envs:MiniGrid-DoorKey-5x5-NoMission-v0")

which is the ``env_id`` the shipped MiniGrid datasets carry, so evaluation, ``sb3-modt collect`` and the zoo find
the env with no import of their own. Making one needs ``minigrid`` (``pip install "sb3-modt[minigrid]"``);
importing this module does not.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym
from gymnasium import spaces

# The MiniGrid envs registered without their mission (their own ids).
MINIGRID_IDS = ("MiniGrid-DoorKey-5x5-v0", "MiniGrid-Empty-Random-6x6-v0", "MiniGrid-Empty-5x5-v0")
MODULE = __name__


class DropMission(gym.ObservationWrapper):  # type: ignore[type-arg]
    """Removes the ``mission`` key from a Dict observation (MiniGrid's ``Text`` mission); other keys are untouched.

    :param env: an env whose observation space is a ``Dict`` with a ``mission`` key
    """

    def __init__(self, env: gym.Env) -> None:  # type: ignore[type-arg]
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or "mission" not in space.spaces:
            raise ValueError(f"DropMission: expected a Dict observation space with a 'mission' key, got {space}")
        self.observation_space = spaces.Dict({key: sub for key, sub in space.spaces.items() if key != "mission"})

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return {key: value for key, value in observation.items() if key != "mission"}


def no_mission_id(env_id: str) -> str:
    """``"MiniGrid-DoorKey-5x5-NoMission-v0"`` for ``"MiniGrid-DoorKey-5x5-v0"``."""
    name, version = env_id.rsplit("-v", 1)
    return f"{name}-NoMission-v{version}"


def make_without_mission(base_id: str, **kwargs: Any) -> gym.Env:  # type: ignore[type-arg]
    """``gym.make(base_id, **kwargs)`` wrapped in :class:`DropMission` (the entry point of the registered ids)."""
    try:
        import minigrid  # noqa: F401  (registers the MiniGrid envs)
    except ImportError as error:
        raise ImportError(
            f"{no_mission_id(base_id)} needs MiniGrid: pip install 'sb3-modt[minigrid]' (or pip install minigrid)"
        ) from error
    return DropMission(gym.make(base_id, **kwargs))


def _register() -> None:
    for base_id in MINIGRID_IDS:
        env_id = no_mission_id(base_id)
        if env_id not in gym.registry:
            # MiniGrid's own max_steps truncates its episodes; no TimeLimit is added.
            gym.register(env_id, entry_point=f"{MODULE}:make_without_mission", kwargs={"base_id": base_id})


def env_spec(env_id: str) -> Any:
    """``gymnasium.spec`` of an id, a ``"module:Env-vN"`` one included (``gymnasium.make``'s form, which imports
    the module that registers the env; ``gymnasium.spec`` itself does not read it)."""
    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        importlib.import_module(module)
    return gym.spec(env_id)


def is_registered(env_id: str) -> bool:
    """Whether ``gymnasium.make(env_id)`` finds the id, a ``"module:Env-vN"`` one included (the module imported)."""
    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        try:
            importlib.import_module(module)
        except ImportError:
            return False
    return env_id in gym.registry


_register()
