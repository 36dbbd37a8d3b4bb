"""Running mean/std: equals numpy over the merged batches, baselines' eps floor and clip."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phes_jax import normalizer

update = jax.jit(normalizer.update)


def _batches(rng, sizes, dim, loc, scale):
    return [rng.normal(loc, scale, size=(n, dim)).astype(np.float32) for n in sizes]


def test_statistics_equal_numpy_over_merged_batches():
    rng = np.random.default_rng(0)
    batches = _batches(rng, [1, 7, 100, 33, 250], 5, loc=[0.0, 3.0, -2.0, 10.0, 0.5], scale=[1.0, 0.1, 2.0, 0.5, 3.0])
    state = normalizer.init(5)
    for b in batches:
        state = update(state, jnp.asarray(b))
    data = np.concatenate(batches).astype(np.float64)
    assert int(state.count) == len(data)
    np.testing.assert_allclose(state.mean, data.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(normalizer.std(state), data.std(0), rtol=1e-4)


def test_merge_order_and_leading_axes_do_not_matter():
    rng = np.random.default_rng(1)
    a, b = _batches(rng, [40, 60], 3, loc=1.0, scale=2.0)
    one = update(update(normalizer.init(3), jnp.asarray(a)), jnp.asarray(b))
    other = update(update(normalizer.init(3), jnp.asarray(b)), jnp.asarray(a))
    together = normalizer.update(normalizer.init(3), jnp.asarray(np.concatenate([a, b]).reshape(10, 10, 3)))
    for s in (other, together):
        np.testing.assert_allclose(s.mean, one.mean, rtol=1e-5)
        np.testing.assert_allclose(s.m2, one.m2, rtol=1e-4)


def test_variance_survives_a_large_mean_in_float32():
    """sumsq / n - mean^2 in float32 cancels to noise here (mean^2 = 1e4, var = 2.5e-3); the merge does not."""
    rng = np.random.default_rng(2)
    batches = _batches(rng, [500] * 20, 2, loc=100.0, scale=0.05)
    state = normalizer.init(2)
    for b in batches:
        state = update(state, jnp.asarray(b))
    data = np.concatenate(batches).astype(np.float64)
    np.testing.assert_allclose(normalizer.std(state), data.std(0), rtol=1e-3)


def test_normalize_clips_and_floors_the_std():
    rng = np.random.default_rng(3)
    data = np.stack([rng.normal(2.0, 0.5, 200), np.full(200, 7.0)], 1).astype(np.float32)
    state = update(normalizer.init(2), jnp.asarray(data))
    x = jnp.array([[2.5, 7.001], [100.0, 6.0], [-100.0, 7.02]])
    out = np.asarray(normalizer.normalize(state, x))
    mean, std = data.astype(np.float64).mean(0), np.maximum(data.astype(np.float64).std(0), 0.01)
    np.testing.assert_allclose(out, np.clip((np.asarray(x) - mean) / std, -5, 5), rtol=1e-4, atol=1e-4)
    assert out[1, 0] == 5.0 and out[2, 0] == -5.0  # clipped
    np.testing.assert_allclose(out[0, 1], 0.1, rtol=1e-2)  # constant column: std floored at eps = 0.01
    np.testing.assert_allclose(normalizer.normalize(state, x, clip=100.0)[1, 1], -100.0, rtol=1e-4)


def test_empty_statistics_normalize_with_mean_zero_std_one():
    x = jnp.array([[0.5, -7.0]])
    np.testing.assert_allclose(normalizer.normalize(normalizer.init(2), x), [[0.5, -5.0]])


def test_bad_shapes_are_errors():
    with pytest.raises(ValueError, match="last dimension 3"):
        normalizer.update(normalizer.init(3), jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match="empty"):
        normalizer.update(normalizer.init(3), jnp.zeros((0, 3)))
