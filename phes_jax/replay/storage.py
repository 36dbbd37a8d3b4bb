"""Episode ring storage on the device and transition assembly.

Episodes are laid out ``[capacity_episodes, T(+1), ...]`` so that hindsight
relabelling can index within an episode. Adds write whole episodes at the
write pointer, FIFO over episodes once the ring is full.
"""

from __future__ import annotations

from typing import Callable, Protocol

import jax
import jax.numpy as jnp
from flax import struct

from phes_jax.types import Episodes, Transition


class EpisodeArrays(Protocol):
    """Anything with episode-major ``obs``, ``ag`` (``T+1`` steps), ``goal`` and ``action`` (``T`` steps)."""

    obs: jax.Array
    ag: jax.Array
    goal: jax.Array
    action: jax.Array


@struct.dataclass
class EpisodeStorage:
    """The ring of stored episodes.

    Attributes:
      obs: ``[C, T+1, obs_size]``.
      ag: ``[C, T+1, goal_size]``.
      goal: ``[C, T, goal_size]`` original desired goals.
      action: ``[C, T, action_size]``.
      ptr: int32 slot the next episode is written to.
      size: int32 number of stored episodes (``<= C``).
    """

    obs: jax.Array
    ag: jax.Array
    goal: jax.Array
    action: jax.Array
    ptr: jax.Array
    size: jax.Array


def init(capacity_episodes: int, episode_length: int, obs_size: int, goal_size: int, action_size: int) -> EpisodeStorage:
    """An empty ring of ``capacity_episodes`` episodes of ``episode_length`` steps."""
    c, t = capacity_episodes, episode_length
    return EpisodeStorage(
        obs=jnp.zeros((c, t + 1, obs_size), jnp.float32),
        ag=jnp.zeros((c, t + 1, goal_size), jnp.float32),
        goal=jnp.zeros((c, t, goal_size), jnp.float32),
        action=jnp.zeros((c, t, action_size), jnp.float32),
        ptr=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def write(storage: EpisodeStorage, episodes: Episodes) -> tuple[EpisodeStorage, jax.Array]:
    """Writes ``E`` episodes at the write pointer (wrapping), overwriting the oldest when full.

    Args:
      storage: the ring; ``E`` must not exceed its capacity (checked by the caller).
      episodes: ``Episodes`` with leading axis ``E``.

    Returns:
      ``(storage, slots [E] int32)``: the new ring and the slots written.
    """
    capacity = storage.obs.shape[0]
    n = episodes.obs.shape[0]
    slots = ((storage.ptr + jnp.arange(n, dtype=jnp.int32)) % capacity).astype(jnp.int32)
    new = storage.replace(
        obs=storage.obs.at[slots].set(episodes.obs.astype(jnp.float32)),
        ag=storage.ag.at[slots].set(episodes.ag.astype(jnp.float32)),
        goal=storage.goal.at[slots].set(episodes.goal.astype(jnp.float32)),
        action=storage.action.at[slots].set(episodes.action.astype(jnp.float32)),
        ptr=((storage.ptr + n) % capacity).astype(jnp.int32),
        size=jnp.minimum(storage.size + n, capacity).astype(jnp.int32),
    )
    return new, slots


def _pair(x: jax.Array, e: jax.Array, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(x[e, t], x[e, t+1])`` with one gather of ``[2, ...]`` slices."""
    size = (1, 2, x.shape[2])
    both = jax.vmap(lambda ei, ti: jax.lax.dynamic_slice(x, (ei, ti, 0), size)[0])(e, t)
    return both[:, 0], both[:, 1]


def transitions(
    src: EpisodeArrays,
    e: jax.Array,
    t: jax.Array,
    goal: jax.Array,
    weight: jax.Array,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
) -> Transition:
    """Transitions ``(e, t)`` of ``src`` evaluated for ``goal``, reward recomputed.

    Args:
      src: episode arrays (``EpisodeStorage`` or fresh ``Episodes``).
      e: ``[B]`` episode indices.
      t: ``[B]`` step indices in ``[0, T)``.
      goal: ``[B, goal_size]`` goal each transition is evaluated for.
      weight: ``[B]`` importance weights.
      compute_reward: the task's ``compute_reward(achieved_goal, goal)``.

    Returns:
      The ``[B]`` batch, ``reward = compute_reward(next_ag, goal)``.
    """
    obs, next_obs = _pair(src.obs, e, t)
    ag, next_ag = _pair(src.ag, e, t)
    return Transition(
        obs=obs,
        ag=ag,
        goal=goal,
        action=src.action[e, t],
        reward=compute_reward(next_ag, goal).astype(jnp.float32),
        next_obs=next_obs,
        next_ag=next_ag,
        weight=weight,
    )
