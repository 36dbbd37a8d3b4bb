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
  cross-attention networks to build one token per slice);
* ``reset(rng, heldout=False)``: with a ``goal_box`` in the task's config, the
  goals' xy is drawn uniformly from that box (the training region) and, with
  ``heldout=True`` (a bool or a traced bool array under ``vmap``), uniformly
  from the rest of the task's goal range (the held-out region), so that
  generalization to unseen goals is measured without another env.

A ``goal_box`` is ``(x_min, x_max, y_min, y_max)`` in metres from the centre of
the task's square goal range (half-width ``half_range``: Fetch's ``target_range``
around the initial gripper xy plus ``target_offset``, PointReach's ``arena``
around the origin).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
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
      overrides: field name -> new value; lists (as JSON and the command line give
        them) become tuples, so the config stays immutable.

    Raises:
      ConfigError: an override names no field of ``config``, or ``validate`` fails.
    """
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(
            f"unknown option(s) {unknown} for {type(config).__name__}; valid options: {sorted(names)}"
        )
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    new = dataclasses.replace(config, **values)
    new.validate()
    return new


def require(cond: bool, key: str, message: str) -> None:
    """Raises ``ConfigError`` naming ``key`` when ``cond`` is false."""
    if not cond:
        raise ConfigError(f"invalid value for {key!r}: {message}")


def check_goal_box(box: Any, half_range: float) -> None:
    """Checks a ``goal_box`` (``None``: no region, the whole goal range for training).

    Args:
      box: ``(x_min, x_max, y_min, y_max)`` in metres from the centre of the goal range.
      half_range: half-width of the task's square goal range.

    Raises:
      ConfigError: not four finite numbers, an empty box, a box reaching outside
        ``[-half_range, half_range]^2``, or one covering the whole range (no held-out part).
    """
    if box is None:
        return
    shape = "must be (x_min, x_max, y_min, y_max), four numbers in metres from the centre of the goal range"
    require(
        isinstance(box, Sequence) and len(box) == 4 and all(isinstance(v, (int, float)) for v in box),
        "goal_box",
        f"{shape}, got {box!r}",
    )
    x0, x1, y0, y1 = (float(v) for v in box)
    require(all(math.isfinite(v) for v in (x0, x1, y0, y1)), "goal_box", f"{shape}, got {box!r}")
    require(x0 < x1 and y0 < y1, "goal_box", f"needs x_min < x_max and y_min < y_max, got {box!r}")
    require(
        -half_range <= x0 and x1 <= half_range and -half_range <= y0 and y1 <= half_range,
        "goal_box",
        f"{box!r} reaches outside the goal range [-{half_range:g}, {half_range:g}]^2 (metres from its centre)",
    )
    require(
        (x1 - x0) * (y1 - y0) < (2 * half_range) ** 2,
        "goal_box",
        f"{box!r} covers the whole goal range, leaving no held-out goals; shrink it or set it to null",
    )


def check_heldout(box: Any, heldout: Any) -> None:
    """Raises ``ValueError`` if held-out goals are asked of a task without a ``goal_box``."""
    if box is None and heldout is not False:
        raise ValueError("held-out goals need a goal_box (the training region); set env.goal_box")


def region_xy(rng: jax.Array, box: Sequence[float], half_range: float, heldout: Any) -> jax.Array:
    """A goal xy offset: uniform in ``box``, or (``heldout``) uniform in the goal range outside it.

    The held-out region, the square ``[-half_range, half_range]^2`` minus the box, is
    cut into four disjoint rectangles (left and right of the box, below and above
    it); one is picked with probability proportional to its area, then a point
    uniformly in it, so the draw is exactly uniform over the region.

    Args:
      rng: key.
      box: a checked ``goal_box``.
      half_range: half-width of the goal range.
      heldout: bool or bool array (traced under ``vmap``).

    Returns:
      ``[2]`` offset from the centre of the goal range.
    """
    x0, x1, y0, y1 = (float(v) for v in box)
    r = float(half_range)
    lo = np.array([[-r, -r], [x1, -r], [x0, -r], [x0, y1]], np.float32)
    hi = np.array([[x0, r], [r, r], [x1, y0], [x1, r]], np.float32)
    area = np.prod(hi - lo, axis=1)
    k_in, k_part, k_out = jax.random.split(rng, 3)
    inside = jax.random.uniform(k_in, (2,), minval=jnp.array([x0, y0]), maxval=jnp.array([x1, y1]))
    part = jax.random.choice(k_part, 4, p=jnp.asarray(area / area.sum()))
    outside = jnp.asarray(lo)[part] + jax.random.uniform(k_out, (2,)) * jnp.asarray(hi - lo)[part]
    return jnp.where(heldout, outside, inside)


def goal_distance(achieved_goal: jnp.ndarray, desired_goal: jnp.ndarray) -> jnp.ndarray:
    """Euclidean distance over the last axis."""
    return jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)


class GoalEnv(Env):
    """A Brax ``Env`` whose observation is a goal dict, with a sparse reward.

    Subclasses set ``config`` (with ``distance_threshold``, ``episode_length``
    and ``goal_box``), ``obs_tokens`` and implement ``reset(rng, heldout=False)``
    and ``step``.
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
    def has_heldout_goals(self) -> bool:
        """Whether training goals come from a ``goal_box``, leaving held-out goals to evaluate on."""
        return self.config.goal_box is not None

    @property
    def observation_size(self) -> int:  # Brax reads this as the flat obs size.
        return self.obs_tokens[-1].stop

    @property
    def action_size(self) -> int:
        return 4

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def physics(self) -> str:
        """The physics that steps this env, for logs and results (e.g. ``"mjx-warp"``)."""
        return "jax"

    @property
    def shards_over_devices(self) -> bool:
        """Whether one batch of these envs can be split over several devices."""
        return True

    def sized_for(self, worlds: int) -> "GoalEnv":
        """This env, able to step ``worlds`` envs in one call (every vmapped axis multiplied).

        Envs whose physics keeps buffers shared by the worlds of a call (MJX-Warp's
        contact pool) return a copy sized for ``worlds``; the others return themselves.
        """
        return self


REGISTRY: dict[str, Callable[..., GoalEnv]] = {}
RESOLVERS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {}


def register(
    name: str,
    factory: Callable[..., GoalEnv],
    resolve: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
) -> None:
    """Adds ``factory(**overrides) -> GoalEnv`` to the registry under ``name``.

    ``resolve(overrides) -> overrides`` fills in the choices the env would make
    for itself on this machine (see :func:`resolve`).
    """
    REGISTRY[name] = factory
    if resolve is not None:
        RESOLVERS[name] = resolve


def resolve(name: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` with the machine-dependent choices of env ``name`` made explicit.

    For the Fetch tasks that is the physics implementation (``impl``: ``"auto"``
    becomes ``"jax"`` or ``"warp"``), so that a run's saved config says which ran.

    Raises:
      ConfigError: unknown name, or an invalid choice.
    """
    if name not in REGISTRY:
        raise ConfigError(f"unknown environment {name!r}; available: {sorted(REGISTRY)}")
    return RESOLVERS[name](dict(overrides)) if name in RESOLVERS else dict(overrides)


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
    "check_goal_box",
    "check_heldout",
    "check_tokens",
    "goal_distance",
    "make",
    "region_xy",
    "register",
    "replace_config",
    "resolve",
    "require",
]
