"""Replay: HER strategies, PHES sampling distribution, IS weights, ring storage, drift guards, vmap, errors.

Synthetic episodes encode their identity: ``ag[e, t] = (id_e, t)``, original
goals are ``(-1 - id_e, -1 - t)`` (negative, so never an achieved goal) and
``obs[e, t] = (id_e, t, 0, 0)``; a sampled transition then tells which
episode, step and goal it came from.
"""

from __future__ import annotations

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

import envs
from phes_jax import replay
from phes_jax.replay import her, sampler
from phes_jax.types import Episodes

T = 5
OBS, GOAL, ACT = 4, 2, 2
REWARD = envs.make("PointReach").compute_reward


def episodes(ids) -> Episodes:
    ids = jnp.asarray(ids, jnp.float32)
    n = ids.shape[0]
    e = jnp.broadcast_to(ids[:, None], (n, T + 1))
    t = jnp.broadcast_to(jnp.arange(T + 1, dtype=jnp.float32)[None], (n, T + 1))
    ag = jnp.stack([e, t], -1)
    return Episodes(
        obs=jnp.concatenate([ag, jnp.zeros_like(ag)], -1),
        ag=ag,
        goal=-1.0 - ag[:, :T],
        action=ag[:, :T],
    )


@functools.lru_cache(maxsize=None)
def make(kind="phes", strategy="future", k=3, insert_priority="max", branching=4, capacity_episodes=10):
    """A buffer over PointReach-sized transitions; one object per config, so jitted functions are shared."""
    cfg = replay.ReplayConfig(
        kind=kind,
        strategy=strategy,
        k=k,
        capacity=capacity_episodes * T,
        insert_priority=insert_priority,
        tree_branching=branching,
    )
    return replay.make_buffer(
        cfg, obs_size=OBS, goal_size=GOAL, action_size=ACT, episode_length=T, compute_reward=REWARD
    )


K = 3  # hindsight goals per step: PHES keeps K + 1 = 4 transitions per stored step
GOALS = K + 1
CAPACITY = 10  # episodes
FILL = 6  # episodes per add
NUM_BATCHES, BATCH = 1600, 25


def her_buffer():
    return make(kind="her")


def phes_buffer(branching=4):
    return make(kind="phes", branching=branching)


def phes_td_buffer():
    return make(kind="phes", insert_priority="td")


def td_fn(tr):
    """A stand-in critic's |TD|, distinct per (episode, step, goal)."""
    return 10.0 * tr.obs[:, 0] + tr.obs[:, 1] + 0.1 * tr.goal[:, 1]


@functools.lru_cache(maxsize=None)
def jitted(buf):
    """Jitted ``init / add / sample_steps / update_priorities`` of ``buf`` (``add(state, eps, priority_fn, rng)``)."""
    return types.SimpleNamespace(
        init=jax.jit(buf.init),
        add=jax.jit(buf.add, static_argnums=2),
        sample_steps=jax.jit(buf.sample_steps, static_argnums=(2, 3)),
        update=jax.jit(buf.update_priorities),
    )


def filled(buf, ids, hparams=replay.ReplayHParams(), rng=jax.random.key(0)):
    """A buffer state holding ``episodes(ids)`` (``td_fn`` insertion priorities for a "td" buffer)."""
    fns = jitted(buf)
    priority_fn = td_fn if buf.config.insert_priority == "td" else None
    return fns.add(fns.init(hparams), episodes(ids), priority_fn, rng)


def draws(buf, state, rng, progress=0.0):
    """``NUM_BATCHES * BATCH`` draws (``sample_steps``), flattened to numpy."""
    tr, idx = jitted(buf).sample_steps(state, rng, NUM_BATCHES, BATCH, progress)
    return jax.tree.map(lambda x: np.asarray(x.reshape((-1,) + x.shape[2:])), (tr, idx))


def leaves_of(buf, state):
    return np.asarray(state.tree.sums[0]).reshape(-1)[: buf.layout.num_leaves]


def decode(tr):
    """(episode id, t, relabelled?, goal episode id, goal time) of each transition."""
    e, t = tr.obs[:, 0], tr.obs[:, 1]
    relabelled = tr.goal[:, 0] >= 0
    return e.astype(int), t.astype(int), relabelled, tr.goal[:, 0].astype(int), tr.goal[:, 1].astype(int)


def binomial_ok(successes, n, p, sigmas=4.0):
    return abs(successes / n - p) <= sigmas * np.sqrt(p * (1 - p) / n)


def check_transitions(tr):
    """Everything but the goal is the stored step; the reward is recomputed for the goal."""
    e, t, relabelled, ge, gt = decode(tr)
    np.testing.assert_array_equal(tr.next_obs[:, :2], np.stack([e, t + 1], -1))
    np.testing.assert_array_equal(tr.ag, np.stack([e, t], -1))
    np.testing.assert_array_equal(tr.next_ag, np.stack([e, t + 1], -1))
    np.testing.assert_array_equal(tr.action, np.stack([e, t], -1))
    original = ~relabelled
    np.testing.assert_array_equal(tr.goal[original], -1.0 - np.stack([e, t], -1)[original])
    reached = np.all(tr.goal == tr.next_ag, axis=-1)
    np.testing.assert_array_equal(tr.reward, np.where(reached, 0.0, -1.0))
    assert 0 < reached.sum() < len(reached)


def check_tree(layout, tree):
    """Every node is its row's sum and smallest positive leaf; returns the leaves."""
    sums = [np.asarray(s) for s in tree.sums]
    mins = [np.where(sums[0] > 0, sums[0], np.inf)] + [np.asarray(m) for m in tree.mins]
    for level in range(1, len(sums)):
        nodes = layout.nodes[level]
        np.testing.assert_allclose(sums[level].reshape(-1)[:nodes], sums[level - 1].sum(-1), rtol=1e-6)
        assert np.all(sums[level].reshape(-1)[nodes:] == 0)
        np.testing.assert_array_equal(mins[level].reshape(-1)[:nodes], mins[level - 1].min(-1))
    return sums[0].reshape(-1)[: layout.num_leaves]


# ---------------------------------------------------------------- HER strategies


def test_strategies_draw_goals_from_the_right_steps():
    ag = episodes(np.arange(6) * 10).ag
    n = 30_000
    e = jnp.asarray(np.random.default_rng(0).integers(0, 6, n))
    t = jnp.asarray(np.random.default_rng(1).integers(0, T, n))
    original = -1.0 - jnp.stack([e * 10, t], -1).astype(jnp.float32)

    @jax.jit
    def relabel_all(rng):
        return {
            s: her.relabel_goals(s, 0.75, rng, ag, original, e, t, 6)
            for s in ("future", "final", "episode", "random", "none")
        }

    goals = jax.tree.map(np.asarray, relabel_all(jax.random.key(0)))
    e, t = np.asarray(e) * 10, np.asarray(t)
    np.testing.assert_array_equal(goals["none"], np.asarray(original))
    for strategy in ("future", "final", "episode", "random"):
        g = goals[strategy]
        relabelled = g[:, 0] >= 0
        np.testing.assert_array_equal(g[~relabelled], np.asarray(original)[~relabelled])
        assert binomial_ok(relabelled.sum(), n, 0.75), strategy
        ge, gt = g[relabelled, 0].astype(int), g[relabelled, 1].astype(int)
        er, tr = e[relabelled], t[relabelled]
        if strategy == "future":
            assert np.all(ge == er) and np.all(gt >= tr + 1) and np.all(gt <= T)
            for t0 in (0, 3):  # t' uniform over [t+1, T]
                counts = np.bincount(gt[tr == t0], minlength=T + 1)[t0 + 1 :]
                assert len(counts) == T - t0 and sps.chisquare(counts).pvalue > 1e-3
        if strategy == "final":
            assert np.all(ge == er) and np.all(gt == T)
        if strategy == "episode":
            assert np.all(ge == er)
            assert sps.chisquare(np.bincount(gt, minlength=T + 1)).pvalue > 1e-3
        if strategy == "random":
            assert sps.chisquare(np.bincount(ge // 10, minlength=6)).pvalue > 1e-3
            assert sps.chisquare(np.bincount(gt, minlength=T + 1)).pvalue > 1e-3


@pytest.mark.parametrize("kind", ["her", "phes"])
def test_sampled_future_goals_come_from_the_same_episode_and_the_future(kind):
    buf = make(kind=kind)
    state = filled(buf, np.arange(FILL) * 10, replay.ReplayHParams(alpha=0.0))
    tr, idx = draws(buf, state, jax.random.key(1))
    check_transitions(tr)
    e, t, relabelled, ge, gt = decode(tr)
    assert np.all(ge[relabelled] == e[relabelled])
    assert np.all(gt[relabelled] >= t[relabelled] + 1) and np.all(gt[relabelled] <= T)
    assert binomial_ok(relabelled.sum(), len(relabelled), 1 - 1 / (1 + K))
    if kind == "her":  # goals are drawn anew at each sample: t' is uniform over [t+1, T]
        counts = np.bincount(gt[relabelled & (t == 0)], minlength=T + 1)[1:]
        assert sps.chisquare(counts).pvalue > 1e-3
    else:  # leaf (e * T + t) * (K + 1) + j: j = 0 is the original goal, j >= 1 a stored hindsight goal
        j = idx % GOALS
        assert np.all(relabelled == (j != 0))
        hindsight = np.asarray(state.hindsight_goal)
        slot = e // 10
        np.testing.assert_array_equal(tr.goal[j != 0], hindsight[slot, t, j - 1][j != 0])


def test_phes_stores_k_future_goals_per_step():
    buf = phes_buffer()
    state = filled(buf, np.arange(FILL) + 20, rng=jax.random.key(4))
    hindsight = np.asarray(state.hindsight_goal)  # [C, T, K, 2]
    assert hindsight.shape == (CAPACITY, T, K, 2)
    t = np.arange(T)[None, :, None]
    assert np.all(hindsight[:FILL, ..., 0] == (np.arange(FILL) + 20)[:, None, None])
    assert np.all((hindsight[:FILL, ..., 1] > t) & (hindsight[:FILL, ..., 1] <= T))
    np.testing.assert_array_equal(hindsight[FILL:], 0.0)


def test_relabel_fresh_episodes_covers_every_step_in_order():
    buf = her_buffer()
    ids = [3, 7, 9, 11] * 50
    tr = jax.tree.map(np.asarray, jax.jit(buf.relabel)(episodes(ids), jax.random.key(3)))
    e, t, relabelled, ge, gt = decode(tr)
    np.testing.assert_array_equal(e, np.repeat(ids, T))
    np.testing.assert_array_equal(t, np.tile(np.arange(T), len(ids)))
    check_transitions(tr)
    assert np.all(ge[relabelled] == e[relabelled]) and np.all(gt[relabelled] > t[relabelled])
    assert binomial_ok(relabelled.sum(), len(relabelled), 1 - 1 / (1 + K))
    np.testing.assert_array_equal(tr.weight, 1.0)


# ---------------------------------------------------------------- sampling distribution


WRITTEN = FILL * T * GOALS  # leaves of the stored episodes; the other slots stay unwritten


def with_priorities(buf, state, seed=1):
    """Writes random |TD| over a wide range to every written leaf; returns (state, td)."""
    td = np.exp(np.random.default_rng(seed).uniform(-3.0, 2.0, WRITTEN)).astype(np.float32)
    return jitted(buf).update(state, jnp.arange(WRITTEN), jnp.asarray(td)), td.astype(np.float64)


@pytest.mark.parametrize("branching", [pytest.param(2, marks=pytest.mark.slow), 4, 32])
def test_sampling_frequencies_match_p_alpha(branching):
    alpha, eps = 0.7, 1e-3
    buf = phes_buffer(branching)
    state = filled(buf, np.arange(FILL), replay.ReplayHParams(alpha=alpha, eps=eps))
    state, td = with_priorities(buf, state)
    _, idx = draws(buf, state, jax.random.key(2))
    counts = np.bincount(idx, minlength=buf.layout.num_leaves).astype(float)
    assert counts[WRITTEN:].sum() == 0
    p = (td + eps) ** alpha
    assert sps.chisquare(counts[:WRITTEN], p / p.sum() * counts.sum()).pvalue > 1e-3
    # The same counts reject a sampler that ignores alpha or the priorities.
    for wrong in (td + eps, np.ones(WRITTEN)):
        assert sps.chisquare(counts[:WRITTEN], wrong / wrong.sum() * counts.sum()).pvalue < 1e-12


def test_alpha_zero_is_uniform_over_the_same_transitions():
    buf = phes_td_buffer()
    state = filled(buf, np.arange(FILL), replay.ReplayHParams(alpha=0.0))
    state, _ = with_priorities(buf, state)
    np.testing.assert_array_equal(leaves_of(buf, state)[:WRITTEN], 1.0)
    tr, idx = draws(buf, state, jax.random.key(2), progress=0.3)
    counts = np.bincount(idx, minlength=WRITTEN)
    assert len(counts) == WRITTEN and sps.chisquare(counts).pvalue > 1e-3
    np.testing.assert_array_equal(tr.weight, 1.0)


def test_is_weights_and_beta_schedule_match_numpy():
    alpha, beta0, eps = 0.6, 0.4, 1e-2
    buf = phes_buffer()
    state = filled(buf, np.arange(FILL), replay.ReplayHParams(alpha=alpha, beta0=beta0, eps=eps))
    state, td = with_priorities(buf, state)
    p = (td + eps) ** alpha
    prob = p / p.sum()
    for progress, beta in ((0.0, 0.4), (0.25, 0.55), (1.0, 1.0), (1.7, 1.0), (-0.3, 0.4)):
        tr, idx = draws(buf, state, jax.random.key(2), progress)
        w = (WRITTEN * prob) ** -beta
        np.testing.assert_allclose(tr.weight, w[idx] / w.max(), rtol=2e-5)
    st = jax.jit(buf.stats)(state, 0.25)
    w = (WRITTEN * prob) ** -0.55
    np.testing.assert_allclose(float(st["replay/is_weight_min"]), w.min() / w.max(), rtol=2e-5)
    np.testing.assert_allclose(float(st["replay/is_weight_mean"]), np.sum(prob * w / w.max()), rtol=2e-5)
    np.testing.assert_allclose(float(st["replay/ess"]), 1.0 / (WRITTEN * np.sum(prob**2)), rtol=2e-5)
    np.testing.assert_allclose(float(st["replay/priority_mean"]), p.mean(), rtol=2e-5)
    np.testing.assert_allclose(float(st["replay/priority_max"]), p.max(), rtol=2e-5)
    assert int(st["replay/size"]) == FILL * T and int(st["replay/transitions"]) == WRITTEN


def test_sample_steps_rows_and_the_last_update_wins():
    buf = phes_buffer()
    fns = jitted(buf)
    state = filled(buf, np.arange(FILL), replay.ReplayHParams(alpha=1.0, eps=0.0))
    tr, idx = fns.sample_steps(state, jax.random.key(1), NUM_BATCHES, BATCH, 0.0)
    assert idx.shape == (NUM_BATCHES, BATCH) and tr.obs.shape == (NUM_BATCHES, BATCH, OBS)
    assert len({tuple(row) for row in np.asarray(idx[:50])}) == 50
    index = jnp.array([[0, 1, 2], [2, 3, 0], [4, 2, 5]])
    td = jnp.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]])
    leaves = leaves_of(buf, fns.update(state, index, td))
    np.testing.assert_array_equal(leaves[:6], [6.0, 2.0, 8.0, 5.0, 7.0, 9.0])
    np.testing.assert_array_equal(leaves[6:WRITTEN], 1.0)


# ---------------------------------------------------------------- storage and drift


def test_wraparound_replaces_the_oldest_episodes_and_their_priorities_only():
    buf = phes_td_buffer()
    fns = jitted(buf)
    state = filled(buf, np.arange(FILL) + 1, replay.ReplayHParams(alpha=1.0, eps=0.0))
    before = jax.tree.map(np.asarray, state)
    state = fns.add(state, episodes(np.arange(FILL) + 11), td_fn, jax.random.key(1))
    after = jax.tree.map(np.asarray, state)
    # Slots 6..9 were free, then 0 and 1 (the oldest) are overwritten.
    assert int(after.storage.ptr) == 2 and int(after.storage.size) == CAPACITY
    np.testing.assert_array_equal(after.storage.obs[:, 0, 0], [15, 16, 3, 4, 5, 6, 11, 12, 13, 14])
    leaves_before = leaves_of(buf, before).reshape(CAPACITY, T, GOALS)
    leaves_after = leaves_of(buf, after).reshape(CAPACITY, T, GOALS)
    for slot in range(2, FILL):
        for name in ("obs", "ag", "goal", "action"):
            np.testing.assert_array_equal(getattr(after.storage, name)[slot], getattr(before.storage, name)[slot])
        np.testing.assert_array_equal(after.hindsight_goal[slot], before.hindsight_goal[slot])
        np.testing.assert_array_equal(leaves_after[slot], leaves_before[slot])
    for slot in (0, 1, 6, 7, 8, 9):
        ident = after.storage.obs[slot, 0, 0]
        assert np.all(after.hindsight_goal[slot][..., 0] == ident)
        goal_time = np.concatenate([-1.0 - np.arange(T)[:, None], after.hindsight_goal[slot][..., 1]], axis=1)
        np.testing.assert_allclose(leaves_after[slot], 10.0 * ident + np.arange(T)[:, None] + 0.1 * goal_time, rtol=1e-6)
    np.testing.assert_allclose(float(sampler.total(state.tree)), leaves_after.sum(), rtol=1e-6)
    check_tree(buf.layout, state.tree)


def test_max_insertion_gives_new_transitions_the_largest_priority_seen():
    buf = phes_buffer()
    fns = jitted(buf)
    state = filled(buf, np.arange(FILL), replay.ReplayHParams(alpha=1.0, eps=0.0))
    np.testing.assert_array_equal(leaves_of(buf, state)[:WRITTEN], 1.0)
    state = fns.update(state, jnp.arange(WRITTEN), jnp.full(WRITTEN, 0.5).at[7].set(7.0))
    state = fns.add(state, episodes(np.arange(FILL)), None, jax.random.key(3))
    leaves = leaves_of(buf, state).reshape(CAPACITY, T * GOALS)
    np.testing.assert_array_equal(leaves[[0, 1, 6, 7, 8, 9]], 7.0)
    np.testing.assert_array_equal(leaves[2:FILL], 0.5)


@pytest.mark.slow
def test_random_priority_updates_never_draw_unwritten_or_zero_slots():
    buf = phes_buffer()
    state = filled(buf, np.arange(FILL), replay.ReplayHParams(alpha=1.0, eps=0.0))

    def step(carry, rng):
        state, bad = carry
        k_idx, k_td, k_zero, k_scale, k_sample = jax.random.split(rng, 5)
        index = jax.random.randint(k_idx, (8,), 1, WRITTEN)
        scale = jnp.power(10.0, jax.random.uniform(k_scale, (8,), minval=-38.0, maxval=6.0))
        td = jnp.where(jax.random.uniform(k_zero, (8,)) < 0.4, 0.0, scale * jax.random.uniform(k_td, (8,)))
        state = buf.update_priorities(state, index, td)
        leaves = state.tree.sums[0].reshape(-1)
        drawn, idx = buf.sample(state, k_sample, 16, 0.5)
        bad = bad + jnp.sum((idx >= WRITTEN) | (leaves[idx] <= 0)) + jnp.sum(~jnp.isfinite(drawn.weight))
        return (state, bad), None

    keys = jax.random.split(jax.random.key(1), 100_000)
    (state, bad), _ = jax.jit(lambda s, ks: jax.lax.scan(step, (s, jnp.zeros((), jnp.int32)), ks))(state, keys)
    assert int(bad) == 0
    leaves = check_tree(buf.layout, state.tree)
    assert np.any(leaves[:WRITTEN] == 0) and np.all(leaves[WRITTEN:] == 0)
    np.testing.assert_allclose(float(sampler.total(state.tree)), leaves.astype(np.float64).sum(), rtol=1e-5)
    _, idx = draws(buf, state, jax.random.key(2))
    assert np.all(idx < WRITTEN) and np.all(leaves[idx] > 0)


def test_tree_levels_are_exact_after_block_and_leaf_writes():
    layout = sampler.TreeLayout.build(47, 3)
    assert layout.rows == (16, 6, 2, 1)
    set_blocks = jax.jit(functools.partial(sampler.set_blocks, layout))
    set_leaves = jax.jit(functools.partial(sampler.set_leaves, layout))
    tree = sampler.init(layout)
    rng = np.random.default_rng(0)
    reference = np.zeros(47, np.float32)
    for _ in range(20):
        start = rng.choice(4, size=2, replace=False) * 10
        value = rng.exponential(size=(2, 7)).astype(np.float32) * (rng.random((2, 7)) < 0.7)
        tree = set_blocks(tree, jnp.asarray(start), jnp.asarray(value))
        for s, v in zip(start, value):
            reference[s : s + 7] = v
        index = rng.choice(47, size=5, replace=False)
        value = rng.exponential(size=5).astype(np.float32)
        tree = set_leaves(tree, jnp.asarray(index), jnp.asarray(value))
        reference[index] = value
        np.testing.assert_array_equal(check_tree(layout, tree), reference)
        assert float(sampler.total(tree)) == pytest.approx(reference.sum(), rel=1e-6)
    assert float(sampler.min_positive(tree)) == reference[reference > 0].min()


# ---------------------------------------------------------------- vmap, jit, donation


@pytest.mark.slow
def test_vmap_over_three_seeds_gives_independent_buffers():
    buf = phes_td_buffer()
    rngs = jax.random.split(jax.random.key(0), 4)
    data = [episodes(np.arange(FILL) + 100 * s) for s in range(4)]
    alpha, beta0 = [0.0, 0.5, 1.0, 0.8], [0.4, 0.5, 0.6, 0.9]

    def run(hp, ep, rng):
        k_add, k_sample, k_next = jax.random.split(rng, 3)
        state = buf.add(buf.init(hp), ep, td_fn, k_add)
        tr, idx = buf.sample(state, k_sample, 32, 0.5)
        state = buf.update_priorities(state, idx, jnp.abs(tr.obs[:, 1] - 2.0))
        return state, buf.sample(state, k_next, 32, 0.5)

    vrun = jax.jit(jax.vmap(run))

    def seeds(order):
        hp = replay.ReplayHParams(
            alpha=jnp.array([alpha[s] for s in order]), beta0=jnp.array([beta0[s] for s in order]), eps=jnp.full(3, 1e-3)
        )
        hp.validate()
        batch = jax.tree.map(lambda *x: jnp.stack(x), *[data[s] for s in order])
        state, (tr, idx) = vrun(hp, batch, rngs[np.array(order)])
        return {s: (np.asarray(state.tree.sums[0][i]), np.asarray(tr.obs[i]), np.asarray(tr.weight[i]), np.asarray(idx[i]))
                for i, s in enumerate(order)}

    first, second = seeds([0, 1, 2]), seeds([2, 3, 0])
    # A seed's buffer, batch and weights do not depend on its position or on the other seeds.
    for s in (0, 2):
        for a, b in zip(first[s], second[s]):
            np.testing.assert_allclose(a, b, rtol=1e-6)
    for s in range(3):
        assert np.all(first[s][1][:, 0] // 100 == s)
    assert len({tuple(first[s][3]) for s in range(3)}) == 3
    assert np.all(first[0][2] == 1.0) and np.any(first[2][2] < 1.0)


def test_jit_with_donated_state():
    buf = phes_buffer()

    @functools.partial(jax.jit, donate_argnums=0)
    def cycle(state, ep, rng):
        k_add, k_sample = jax.random.split(rng)
        state = buf.add(state, ep, rng=k_add)
        tr, idx = buf.sample(state, k_sample, 16, 0.5)
        return buf.update_priorities(state, idx, jnp.abs(tr.obs[:, 1]))

    state = jitted(buf).init(replay.ReplayHParams(alpha=1.0))
    for i in range(3):
        state = cycle(state, episodes(np.arange(FILL) + 10 * i), jax.random.key(i))
    assert int(state.storage.size) == CAPACITY and int(state.storage.ptr) == 3 * FILL % CAPACITY
    np.testing.assert_array_equal(np.asarray(state.storage.obs[:, 0, 0]), [14, 15, 20, 21, 22, 23, 24, 25, 12, 13])
    check_tree(buf.layout, state.tree)


# ---------------------------------------------------------------- errors before compilation


def test_impossible_configurations_raise_before_compiling():
    with pytest.raises(replay.ReplayConfigError, match="'k'"):
        make(k=-1)
    with pytest.raises(replay.ReplayConfigError, match="'kind'"):
        make(kind="per")
    with pytest.raises(replay.ReplayConfigError, match="'capacity'"):
        make(capacity_episodes=0)
    buf = phes_buffer()
    state = jitted(buf).init(replay.ReplayHParams())
    with pytest.raises(replay.ReplayConfigError, match="'capacity'"):
        jax.jit(lambda s: buf.add(s, episodes(np.arange(CAPACITY + 1)), rng=jax.random.key(0))).lower(state)
    with pytest.raises(replay.ReplayConfigError, match="rng"):
        jax.jit(lambda s: buf.add(s, episodes([0]))).lower(state)
    tbuf = phes_td_buffer()
    with pytest.raises(replay.ReplayConfigError, match="priority_fn"):
        jax.jit(lambda s: tbuf.add(s, episodes([0]), rng=jax.random.key(0))).lower(jitted(tbuf).init(replay.ReplayHParams()))
    with pytest.raises(replay.ReplayConfigError, match="batch_size"):
        jax.jit(lambda s: buf.sample(s, jax.random.key(0), CAPACITY * T * GOALS + 1, 0.0)).lower(state)
    with pytest.raises(replay.ReplayConfigError, match="stored"):
        buf.sample(filled(buf, np.arange(FILL)), jax.random.key(0), WRITTEN + 1, 0.0)
    for bad in (dict(alpha=1.5), dict(alpha=-0.1), dict(beta0=1.2), dict(eps=-1.0), dict(alpha=np.array([0.5, 2.0]))):
        with pytest.raises(replay.ReplayConfigError, match=next(iter(bad))):
            buf.init(replay.ReplayHParams(**bad))
