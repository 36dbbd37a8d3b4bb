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


def uniform_int(bits: jax.Array, low: jax.Array | int, high: jax.Array | int) -> jax.Array:
    """Integers in ``[low, high)`` from uint32 random ``bits`` (elementwise, any shape).

    ``bits % (high - low)``: one threefry word per draw (``jax.random.randint``
    spends two); the modulo bias is below ``(high - low) / 2**32``.
    """
    span = (jnp.asarray(high) - jnp.asarray(low)).astype(jnp.uint32)
    return jnp.asarray(low, jnp.int32) + (bits % span).astype(jnp.int32)


def uniform_float(bits: jax.Array) -> jax.Array:
    """Floats in ``[0, 1)`` (24-bit grid) from uint32 random ``bits``."""
    return (bits >> 8).astype(jnp.float32) * jnp.float32(2.0**-24)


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
    bits = None if strategy == "final" else jax.random.bits(rng, (2,) + e.shape)
    return _hindsight_goals(strategy, bits, ag, e, t, num_episodes)


def _hindsight_goals(strategy, bits, ag, e, t, num_episodes):
    """``hindsight_goals`` from random words ``bits [2, *S]``."""
    horizon = ag.shape[1] - 1
    if strategy == "future":
        return ag[e, uniform_int(bits[0], t + 1, horizon + 1)]
    if strategy == "final":
        return ag[e, jnp.full(e.shape, horizon)]
    if strategy == "episode":
        return ag[e, uniform_int(bits[0], 0, horizon + 1)]
    if strategy == "random":
        return ag[uniform_int(bits[0], 0, num_episodes), uniform_int(bits[1], 0, horizon + 1)]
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
    bits = jax.random.bits(rng, (3,) + e.shape)
    relabel = uniform_float(bits[0]) < probability
    new = _hindsight_goals(strategy, bits[1:], ag, e, t, num_episodes)
    return jnp.where(relabel[..., None], new, goal)
