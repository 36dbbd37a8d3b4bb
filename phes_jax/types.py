"""Pytrees that cross stage boundaries (rollout -> replay -> update).

Shapes: ``E`` episodes, ``T`` steps per episode, ``B`` transitions in a batch.
"""

from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Episodes:
    """A batch of complete episodes as the rollout produces them.

    Attributes:
      obs: ``[E, T+1, obs_size]`` observations, the last one after the final action.
      ag: ``[E, T+1, goal_size]`` achieved goals aligned with ``obs``.
      goal: ``[E, T, goal_size]`` desired goal the actions were taken for.
      action: ``[E, T, action_size]`` actions in ``[-1, 1]``.
    """

    obs: jax.Array
    ag: jax.Array
    goal: jax.Array
    action: jax.Array


@struct.dataclass
class Transition:
    """A batch of (possibly relabelled) transitions ready for the update.

    Attributes:
      obs: ``[B, obs_size]`` observation at t.
      ag: ``[B, goal_size]`` achieved goal at t.
      goal: ``[B, goal_size]`` goal the transition is evaluated for (relabelled or original).
      action: ``[B, action_size]``.
      reward: ``[B]`` ``compute_reward(next_ag, goal)``.
      next_obs: ``[B, obs_size]`` observation at t+1.
      next_ag: ``[B, goal_size]`` achieved goal at t+1.
      weight: ``[B]`` importance-sampling weight (ones for uniform sampling).
    """

    obs: jax.Array
    ag: jax.Array
    goal: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    next_ag: jax.Array
    weight: jax.Array
