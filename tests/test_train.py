"""The fused trainer on PointReach: HER learns, no relabelling does not; E1-E3 run; seeds are independent."""

import jax
import numpy as np
import pytest

from phes_jax import config as cfg
from phes_jax import report, train

# Test-sized E0 on PointReach, with steps of 0.2 (the arena's diagonal in 15
# steps of the 30). The baselines action penalty (ddpg.action_l2 = 1, tuned for
# Fetch, where goals are a few steps away) keeps the point too slow to reach far
# goals in time (eval success plateaus near 0.3 at steps of 0.1, 0.7 at 0.2), so
# it is off here.
POINT = {
    "env": "PointReach",
    "env.max_step": 0.2,
    "num_envs": 16,
    "cycles_per_epoch": 5,
    "updates_per_cycle": 40,
    "batch_size": 256,
    "eval_episodes": 100,
    "network.hidden": 64,
    "network.layers": 2,
    "network.embed_dim": 16,
    "network.heads": 2,
    "network.ff_dim": 32,
    "ddpg.action_l2": 0.0,
}
LEARN_EPOCHS = 15  # E0 reached a seed-mean of 0.9 at epoch 8 when this was written
# Cheaper XLA:CPU code generation: compiling dominates these tests, running them does not.
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def make_config(exp="E0", seeds=1, epochs=LEARN_EPOCHS, sweep=(), **overrides):
    data = cfg.merge(cfg.load_preset(exp), cfg.load_preset(cfg.CPU_PRESET))
    for key, value in {**POINT, "seeds": seeds, "epochs": epochs, **overrides}.items():
        data = cfg.set_key(data, key, value)
    for key, values in sweep:
        data = cfg.set_sweep(data, key, values)
    return cfg.from_dict(data)


class Run:
    """A trainer with its compiled epoch; ``train(epochs)`` starts from a fresh init each time."""

    def __init__(self, config):
        self.config = config
        self.trainer = train.make_train(config)
        init, epoch = train.batched(self.trainer)
        self.keys, self.hparams = train.run_keys(config), cfg.batched_hparams(config)
        self.init = init.lower(self.keys, self.hparams).compile(compiler_options=FAST_COMPILE)
        self.epoch = epoch.lower(self.init(self.keys, self.hparams)).compile(compiler_options=FAST_COMPILE)

    def train(self, epochs):
        state = self.init(self.keys, self.hparams)
        history = []
        for _ in range(epochs):
            state, metrics = self.epoch(state)
            history.append(jax.device_get(metrics))
        return state, history


def rows(history, seeds):
    return [
        {"epoch": e + 1, "seed": s, **{k: float(v[s]) for k, v in m.items()}}
        for e, m in enumerate(history)
        for s in range(seeds)
    ]


@pytest.fixture(scope="module")
def e0():
    run = Run(make_config(seeds=3))
    state, history = run.train(LEARN_EPOCHS)
    return run, state, history


@pytest.mark.slow
def test_e0_reaches_90_percent_on_point_reach(e0):
    run, _, history = e0
    epoch, steps = report.first_reaching(rows(history, 3))
    assert epoch is not None and epoch <= LEARN_EPOCHS, [m["eval/success"] for m in history]
    assert np.mean(history[-1]["eval/success"]) >= 0.9
    assert steps == epoch * run.trainer.steps_per_epoch


@pytest.mark.slow
def test_without_relabelling_stays_far_below():
    _, history = Run(make_config(seeds=3, **{"replay.strategy": "none"})).train(LEARN_EPOCHS)
    best = max(float(np.mean(m["eval/success"])) for m in history)
    assert best < 0.3, best


@pytest.mark.slow
def test_three_seeds_give_three_different_curves(e0):
    _, _, history = e0
    curves = np.array([[m["eval/success"] for m in history], [m["train/critic_loss"] for m in history]])
    for a in range(3):
        for b in range(a + 1, 3):
            assert not np.array_equal(curves[:, :, a], curves[:, :, b])
    # the counters advance identically
    for m in history:
        assert len(set(m["train/env_steps"].tolist())) == 1


@pytest.mark.slow
def test_same_seed_same_metrics(e0):
    run, _, history = e0
    _, again = run.train(2)
    for first, second in zip(history[:2], again):
        assert first.keys() == second.keys()
        for key in first:
            np.testing.assert_array_equal(first[key], second[key], err_msg=key)


@pytest.mark.slow
def test_counters_and_memory_estimate(e0):
    run, state, history = e0
    c = run.config
    steps = run.trainer.steps_per_epoch
    assert steps == c.num_envs * run.trainer.env.episode_length * c.cycles_per_epoch
    np.testing.assert_array_equal(history[-1]["train/env_steps"], LEARN_EPOCHS * steps)
    np.testing.assert_array_equal(history[-1]["train/updates"], LEARN_EPOCHS * c.cycles_per_epoch * c.updates_per_cycle)
    np.testing.assert_array_equal(state.epoch, LEARN_EPOCHS)
    assert train.state_bytes(run.trainer)["total"] == sum(x.nbytes for x in jax.tree.leaves(state))
    assert train.state_bytes(run.trainer)["buffer"] == sum(x.nbytes for x in jax.tree.leaves(state.buffer))


def _all_finite(history):
    for m in history:
        for key, value in m.items():
            assert np.all(np.isfinite(value)), key
        assert np.all(m[train.NONFINITE] == 0)


@pytest.mark.slow
def test_e1_sweep_alpha_keeps_points_apart_and_prioritizes():
    config = make_config("E1", epochs=2, sweep=[("replay.alpha", ["0", "0.6"])])
    _, history = Run(config).train(2)
    _all_finite(history)
    m = history[-1]
    # point 0, alpha = 0: every priority is exactly 1, sampling is uniform
    assert m["replay/priority_min"][0] == m["replay/priority_max"][0] == 1.0
    assert m["replay/ess"][0] == pytest.approx(1.0)
    # point 1, alpha = 0.6: TD errors spread the priorities
    assert m["replay/priority_max"][1] > 1.5 * m["replay/priority_min"][1]
    assert m["replay/ess"][1] < 0.99
    assert m["replay/is_weight_min"][1] < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("exp", ["E2", "E3"])
def test_attention_experiments_run_with_finite_metrics(exp):
    _, history = Run(make_config(exp, epochs=2)).train(2)
    _all_finite(history)
    m = history[-1]
    if exp == "E3":
        assert m["replay/priority_max"][0] > 1.5 * m["replay/priority_min"][0]
        assert m["replay/ess"][0] < 0.99
    else:
        assert m["replay/ess"][0] == 1.0


def test_run_keys_differ_by_seed_and_repeat_over_points():
    config = make_config(seeds=3, sweep=[("replay.alpha", ["0.2", "0.4"])])
    keys = np.asarray(train.run_keys(config))
    assert keys.shape == (6, 2)
    assert len({tuple(k) for k in keys[:3]}) == 3
    np.testing.assert_array_equal(keys[:3], keys[3:])
    other = np.asarray(train.run_keys(make_config(seeds=3, seed=1)))
    assert not np.array_equal(keys[:3], other)


def test_param_counts_match_the_networks():
    counts = train.param_counts(train.make_train(make_config()))
    # 2 hidden layers of 64 on [obs 4, goal 2] (+ action 2 for the critic)
    assert counts["actor"] == (6 * 64 + 64) + (64 * 64 + 64) + (64 * 2 + 2)
    assert counts["critic"] == (8 * 64 + 64) + (64 * 64 + 64) + (64 + 1)
    assert counts["total"] == counts["actor"] + counts["critic"]


def test_target_every_counts_gradient_steps():
    """target_every = updates_per_cycle is the once-per-cycle update; every step is not."""
    small = dict(seeds=1, epochs=1, cycles_per_epoch=1, updates_per_cycle=4, num_envs=4, eval_episodes=4)
    targets = {}
    for every in (0, 4, 1):
        run = Run(make_config(target_every=every, **small))
        state, _ = run.train(1)
        targets[every] = jax.tree.leaves(jax.device_get(state.agent.target))
    for a, b in zip(targets[0], targets[4]):
        np.testing.assert_array_equal(a, b)
    assert max(float(np.abs(a - b).max()) for a, b in zip(targets[0], targets[1])) > 1e-6
    with pytest.raises(cfg.ConfigError, match="target_every"):
        make_config(target_every=-1)
