"""Hindsight goal strategies, jitted and vectorised over any index shape.

``T`` is the episode length; achieved goals ``ag`` have ``T + 1`` entries per
episode (``ag[:, t+1]`` is reached by the action at ``t``).

* ``future``: ``ag[e, t']`` with ``t'`` uniform in ``[t+1, T]`` (as OpenAI baselines);
* ``final``: ``ag[e, T]``;
* ``episode``: ``ag[e, t']`` with ``t'`` uniform in ``[0, T]``;
* ``random``: ``ag[e', t']`` with ``e'`` uniform over the source's episodes and ``t'`` uniform in ``[0, T]``;
* ``none``: the original goal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def hindsight_goals(
    strategy: str, rng: jax.Array | None, ag: jax.Array, e: jax.Array, t: jax.Array, num_episodes: jax.Array | int
) -> jax.Array:
    """Draws one hindsight goal per ``(e, t)``.

    Args:
      strategy: ``"future"``, ``"final"``, ``"episode"`` or ``"random"``.
      rng: PRNG key (unused by ``"final"``, which may pass ``None``).
      ag: ``[C, T+1, goal_size]`` achieved goals of the source episodes.
      e: episode indices, any shape ``S``.
      t: step indices in ``[0, T)``, shape ``S``.
      num_episodes: ``"random"`` draws episodes in ``[0, num_episodes)`` (the filled part of the source).

    Returns:
      ``S + [goal_size]`` goals.
    """
    horizon = ag.shape[1] - 1
    if strategy == "future":
        return ag[e, jax.random.randint(rng, e.shape, t + 1, horizon + 1)]
    if strategy == "final":
        return ag[e, jnp.full(e.shape, horizon)]
    if strategy == "episode":
        return ag[e, jax.random.randint(rng, e.shape, 0, horizon + 1)]
    if strategy == "random":
        k_episode, k_time = jax.random.split(rng)
        other = jax.random.randint(k_episode, e.shape, 0, num_episodes)
        return ag[other, jax.random.randint(k_time, e.shape, 0, horizon + 1)]
    raise ValueError(f"strategy {strategy!r} draws no hindsight goal")


def relabel_goals(
    strategy: str,
    probability: float,
    rng: jax.Array,
    ag: jax.Array,
    goal: jax.Array,
    e: jax.Array,
    t: jax.Array,
    num_episodes: jax.Array | int,
) -> jax.Array:
    """Replaces each original goal by a hindsight goal with probability ``probability``.

    Args:
      strategy: one of ``future / final / episode / random / none``.
      probability: relabel probability (``1 - 1/(1+k)`` for HER).
      rng: PRNG key.
      ag: ``[C, T+1, goal_size]`` achieved goals of the source episodes.
      goal: ``S + [goal_size]`` original goals of the transitions ``(e, t)``.
      e: episode indices, shape ``S``.
      t: step indices, shape ``S``.
      num_episodes: filled episodes of the source (``"random"``).

    Returns:
      ``S + [goal_size]`` goals, relabelled where a Bernoulli(``probability``) draw says so.
    """
    if strategy == "none" or probability == 0.0:
        return goal
    k_mask, k_goal = jax.random.split(rng)
    relabel = jax.random.uniform(k_mask, e.shape) < probability
    new = hindsight_goals(strategy, k_goal, ag, e, t, num_episodes)
    return jnp.where(relabel[..., None], new, goal)
