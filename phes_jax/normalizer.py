"""Running mean / standard deviation of observations and goals, as in baselines HER.

Baselines keeps ``sum``, ``sumsq`` and ``count`` and normalises with
``std = sqrt(max(eps^2, sumsq / count - mean^2))``, clipping the result to
``[-clip, clip]`` (eps 0.01, clip 5). This module computes the same statistics
(mean and population variance of every row seen so far) but stores
``(count, mean, m2)`` and merges batches with Chan et al.'s parallel update,
which is exact in arithmetic and, unlike ``sumsq / count - mean^2`` in float32,
does not lose the variance to cancellation once millions of rows with a large
mean have been summed. Two deliberate differences from baselines, both visible
only before the statistics have seen much data: the count starts at 0 (baselines
starts it at 1, a phantom all-zero row), and before any update ``normalize``
uses mean 0 and std 1 (as baselines does until its first recompute).

The state is a pytree, so it lives in the train state, is vmapped over seeds
and is checkpointed with it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class NormState:
    """Running statistics of a stream of ``size``-dim rows.

    Attributes:
      count: ``[]`` int32, rows seen.
      mean: ``[size]`` float32 mean of the rows seen.
      m2: ``[size]`` float32 sum of squared deviations from ``mean``.
    """

    count: jax.Array
    mean: jax.Array
    m2: jax.Array


def init(size: int) -> NormState:
    """Empty statistics for ``size``-dim rows."""
    return NormState(
        count=jnp.zeros((), jnp.int32),
        mean=jnp.zeros((size,), jnp.float32),
        m2=jnp.zeros((size,), jnp.float32),
    )


def update(state: NormState, x: jax.Array) -> NormState:
    """Merges the rows of ``x`` into the statistics.

    Args:
      state: current statistics.
      x: ``[..., size]`` rows; every leading axis is a batch axis (e.g. ``[envs, T, size]``).

    Returns:
      Statistics of the old rows and the new ones together, exactly as if they
      had been computed over the concatenation.

    Raises:
      ValueError: ``x`` has no rows or the wrong last dimension.
    """
    size = state.mean.shape[-1]
    if x.ndim == 0 or x.shape[-1] != size:
        raise ValueError(f"normalizer.update: rows must have last dimension {size}, got shape {x.shape}")
    x = x.reshape(-1, size).astype(jnp.float32)
    n_b = x.shape[0]
    if n_b == 0:
        raise ValueError("normalizer.update: got an empty batch; pass at least one row")
    mean_b = jnp.mean(x, axis=0)
    m2_b = jnp.sum(jnp.square(x - mean_b), axis=0)
    count = state.count + n_b
    frac_b = n_b / count.astype(jnp.float32)
    delta = mean_b - state.mean
    return NormState(
        count=count,
        mean=state.mean + delta * frac_b,
        m2=state.m2 + m2_b + jnp.square(delta) * state.count.astype(jnp.float32) * frac_b,
    )


def std(state: NormState, eps: float = 0.01) -> jax.Array:
    """``sqrt(max(eps^2, variance))``, or ones before any row was seen."""
    var = state.m2 / jnp.maximum(state.count, 1).astype(jnp.float32)
    return jnp.where(state.count > 0, jnp.sqrt(jnp.maximum(eps**2, var)), 1.0)


def normalize(state: NormState, x: jax.Array, clip: float = 5.0, eps: float = 0.01) -> jax.Array:
    """``clip((x - mean) / std, -clip, clip)`` over the last axis of ``x``.

    Args:
      state: running statistics.
      x: ``[..., size]``.
      clip: clip range of the normalised value (baselines: 5).
      eps: floor of the standard deviation (baselines: 0.01).
    """
    return jnp.clip((x - state.mean) / std(state, eps), -clip, clip)
