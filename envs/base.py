"""Goal-env contract shared by every task in ``envs``.

Every environment here follows the Brax ``Env`` contract (pure ``reset`` and
``step`` over a ``brax.envs.base.State``) and adds what goal-conditioned RL
needs:

* ``State.obs`` is the gymnasium-robotics goal dict
  ``{"observation", "achieved_goal", "desired_goal"}``;
* ``compute_reward(achieved_goal, desired_goal)`` and ``is_success(...)`` are
  pure and batched over any leading axes, so hindsight relabelling can
  recompute rewards on the device;
* ``obs_tokens`` names the semantic slices of the observation (used by the
  cross-attention networks to build one token per slice).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

import jax.numpy as jnp
from brax.envs.base import Env, State

OBS_KEYS = ("observation", "achieved_goal", "desired_goal")


class ConfigError(ValueError):
    """An environment override names an unknown key or an invalid value."""


@dataclasses.dataclass(frozen=True)
class Token:
    """A named, contiguous slice ``[start, stop)`` of the observation vector."""

    name: str
    start: int
    stop: int


def check_tokens(tokens: tuple[Token, ...], obs_size: int) -> None:
    """Raises ``ValueError`` unless ``tokens`` tile ``[0, obs_size)`` exactly, in order."""
    pos = 0
    for tok in tokens:
        if tok.start != pos or tok.stop <= tok.start:
            raise ValueError(
                f"token layout does not tile the observation: token {tok.name!r} "
                f"spans [{tok.start}, {tok.stop}) but the previous token ended at {pos}"
            )
        pos = tok.stop
    if pos != obs_size:
        raise ValueError(f"token layout covers [0, {pos}) but the observation has {obs_size} entries")


def replace_config(config: Any, overrides: Mapping[str, Any]) -> Any:
    """Returns ``config`` with ``overrides`` applied, validated.

    Args:
      config: a frozen dataclass with a ``validate()`` method raising ``ConfigError``.
      overrides: field name -> new value.

    Raises:
      ConfigError: an override names no field of ``config``, or ``validate`` fails.
    """
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(
            f"unknown option(s) {unknown} for {type(config).__name__}; valid options: {sorted(names)}"
        )
    new = dataclasses.replace(config, **dict(overrides))
    new.validate()
    return new


def require(cond: bool, key: str, message: str) -> None:
    """Raises ``ConfigError`` naming ``key`` when ``cond`` is false."""
    if not cond:
        raise ConfigError(f"invalid value for {key!r}: {message}")


def goal_distance(achieved_goal: jnp.ndarray, desired_goal: jnp.ndarray) -> jnp.ndarray:
    """Euclidean distance over the last axis."""
    return jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)


class GoalEnv(Env):
    """A Brax ``Env`` whose observation is a goal dict, with a sparse reward.

    Subclasses set ``config`` (with ``distance_threshold`` and
    ``episode_length``), ``obs_tokens`` and implement ``reset``/``step``.
    """

    config: Any
    obs_tokens: tuple[Token, ...]
    goal_size: int

    def compute_reward(self, achieved_goal: jnp.ndarray, desired_goal: jnp.ndarray) -> jnp.ndarray:
        """Sparse reward ``-(d > threshold)`` as float32, batched over leading axes."""
        d = goal_distance(achieved_goal, desired_goal)
        return -(d > self.config.distance_threshold).astype(jnp.float32)

    def is_success(
        self, achieved_goal: jnp.ndarray, desired_goal: jnp.ndarray, threshold: float | None = None
    ) -> jnp.ndarray:
        """``d < threshold`` as float32 (default: the task's ``distance_threshold``)."""
        thr = self.config.distance_threshold if threshold is None else threshold
        return (goal_distance(achieved_goal, desired_goal) < thr).astype(jnp.float32)

    @property
    def episode_length(self) -> int:
        return self.config.episode_length

    @property
    def observation_size(self) -> int:  # Brax reads this as the flat obs size.
        return self.obs_tokens[-1].stop

    @property
    def action_size(self) -> int:
        return 4

    @property
    def backend(self) -> str:
        return "mjx"


REGISTRY: dict[str, Callable[..., GoalEnv]] = {}


def register(name: str, factory: Callable[..., GoalEnv]) -> None:
    """Adds ``factory(**overrides) -> GoalEnv`` to the registry under ``name``."""
    REGISTRY[name] = factory


def make(name: str, **overrides: Any) -> GoalEnv:
    """Builds a registered environment with config ``overrides``.

    Raises:
      ConfigError: unknown name, unknown override key or invalid value.
    """
    if name not in REGISTRY:
        raise ConfigError(f"unknown environment {name!r}; available: {sorted(REGISTRY)}")
    return REGISTRY[name](**overrides)


__all__ = [
    "OBS_KEYS",
    "ConfigError",
    "GoalEnv",
    "State",
    "Token",
    "check_tokens",
    "goal_distance",
    "make",
    "register",
    "replace_config",
    "require",
]
