"""DDPG update against a hand computation, target handling, exploration, traced hparams, learning."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.point import PointReach
from phes_jax import ddpg
from phes_jax import networks as N
from phes_jax.types import Transition

SIZES = dict(obs_size=4, goal_size=2, action_size=2)
MLP = N.NetworkConfig(hidden=16, layers=2)
ATTENTION = N.NetworkConfig(kind="attention", hidden=32, layers=2, embed_dim=16, heads=2, ff_dim=32)
LR = 1e-3


@functools.lru_cache(maxsize=None)
def _agent(config=MLP):
    nets = N.make_networks(config, **SIZES, obs_tokens=PointReach.obs_tokens)
    return ddpg.make_agent(ddpg.DDPGConfig(), nets, **SIZES)


@functools.lru_cache(maxsize=None)
def _jit(name, config=MLP):
    return jax.jit(getattr(_agent(config), name))


def _init_key(seed):
    """An rbg key for parameter initialisation: it compiles several times faster than threefry on the CPU."""
    return jax.random.key(seed, impl="rbg")


def _batch(seed, n=8, reward=None, weight=None):
    k = jax.random.split(jax.random.key(seed), 5)
    return Transition(
        obs=3.0 + 2.0 * jax.random.normal(k[0], (n, 4)),
        ag=jnp.zeros((n, 2)),
        goal=-1.0 + jax.random.normal(k[1], (n, 2)),
        action=jax.random.uniform(k[2], (n, 2), minval=-1, maxval=1),
        reward=-jnp.ones(n) if reward is None else jnp.asarray(reward, jnp.float32),
        next_obs=3.0 + 2.0 * jax.random.normal(k[3], (n, 4)),
        next_ag=jnp.zeros((n, 2)),
        weight=jax.random.uniform(k[4], (n,), minval=0.0, maxval=2.0) if weight is None else weight,
    )


HP = ddpg.DDPGHParams(gamma=0.5, clip_return=2.0, action_l2=0.7, actor_lr=LR, critic_lr=LR)
REWARDS = [-5.0, 3.0, -1.0, 0.0, -0.5, -1.5, -0.25, -1.9]


def _state(hparams=HP, distinct_target=True):
    """An agent state with fitted normalisers and (optionally) targets that differ from the online nets."""
    agent = _agent()
    state = _jit("init")(_init_key(0), hparams)
    state = agent.update_normalizer(state, _batch(100, n=64))
    if distinct_target:
        other = _jit("init")(_init_key(1), hparams)
        state = state.replace(target=other.online)
    return state


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _mlp(params, x):
    """Baselines MLP forward pass in numpy."""
    layers = params["params"]["mlp"]
    n = len(layers)
    for i in range(n):
        x = x @ layers[f"Dense_{i}"]["kernel"] + layers[f"Dense_{i}"]["bias"]
        x = np.maximum(x, 0.0) if i < n - 1 else x
    return x


def _hand(state, batch, norm_data):
    """The baselines losses in numpy (float64) from the raw batch and the data the normalisers saw."""
    s, b = _np(state), _np(batch)
    gamma, clip_return, l2 = float(s.hparams.gamma), float(s.hparams.clip_return), float(s.hparams.action_l2)
    obs_data, goal_data = (np.clip(np.asarray(x, np.float64), -200, 200) for x in norm_data)

    def norm(x, data):
        return np.clip((np.clip(x, -200, 200) - data.mean(0)) / np.maximum(data.std(0), 0.01), -5, 5)

    o, g, o2 = norm(b.obs, obs_data), norm(b.goal, goal_data), norm(b.next_obs, obs_data)
    pi2 = np.tanh(_mlp(s.target.actor, np.concatenate([o2, g], 1)))
    raw_target = b.reward + gamma * _mlp(s.target.critic, np.concatenate([o2, g, pi2], 1))[:, 0]
    y = np.clip(raw_target, -clip_return, 0.0)
    q = _mlp(s.online.critic, np.concatenate([o, g, b.action], 1))[:, 0]
    pi = np.tanh(_mlp(s.online.actor, np.concatenate([o, g], 1)))
    q_pi = _mlp(s.online.critic, np.concatenate([o, g, pi], 1))[:, 0]
    return dict(
        raw_target=raw_target,
        y=y,
        q=q,
        critic_loss=np.mean(b.weight * (y - q) ** 2),
        actor_loss=-np.mean(q_pi) + l2 * np.mean(pi**2),
        inputs=(o, g, o2),
    )


def _norm_data():
    b = _batch(100, n=64)
    return b.obs, b.goal


def test_update_losses_and_td_equal_the_hand_computation():
    state = _state()
    batch = _batch(7, reward=REWARDS)
    hand = _hand(state, batch, _norm_data())
    # The batch exercises both ends of the clip [-1/(1-gamma), 0] and leaves some targets unclipped.
    assert np.any(hand["raw_target"] > 0) and np.any(hand["raw_target"] < -2.0)
    assert np.any((hand["raw_target"] < 0) & (hand["raw_target"] > -2.0))
    _, metrics, td_abs = _jit("update")(state, batch)
    np.testing.assert_allclose(td_abs, np.abs(hand["y"] - hand["q"]), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(metrics["train/critic_loss"], hand["critic_loss"], rtol=1e-4)
    np.testing.assert_allclose(metrics["train/actor_loss"], hand["actor_loss"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(metrics["train/target_mean"], hand["y"].mean(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(_jit("td_error")(state, batch), np.abs(hand["y"] - hand["q"]), rtol=1e-4, atol=1e-5)


def _grads(state, batch, y):
    """Hand gradients: the critic's for a constant target ``y``, the actor's through the current critic."""
    agent, s = _agent(), _np(state)
    o, g, _ = _hand(state, batch, _norm_data())["inputs"]
    o, g, w = jnp.asarray(o, jnp.float32), jnp.asarray(g, jnp.float32), batch.weight
    l2 = s.hparams.action_l2

    def critic_loss(cp):
        return jnp.mean(w * (y - agent.networks.critic.apply(cp, o, g, batch.action)) ** 2)

    def actor_loss(ap):
        pi = agent.networks.actor.apply(ap, o, g)
        return -jnp.mean(agent.networks.critic.apply(state.online.critic, o, g, pi)) + l2 * jnp.mean(pi**2)

    return jax.grad(critic_loss)(state.online.critic), jax.grad(actor_loss)(state.online.actor)


def _adam_first_step_agrees(delta, grad):
    """Adam's first step is ``-lr * g / (|g| + 1e-8)``: compare signs where ``|g|`` is not tiny."""
    d, gr = np.concatenate([x.ravel() for x in jax.tree.leaves(delta)]), np.concatenate(
        [np.asarray(x).ravel() for x in jax.tree.leaves(grad)]
    )
    big = np.abs(gr) > 1e-5
    assert big.mean() > 0.5
    return np.abs(d[big] + LR * np.sign(gr[big])) < 1e-3 * LR, big


def _delta(new, old):
    return jax.tree.map(lambda a, b: np.asarray(a, np.float64) - np.asarray(b, np.float64), new, old)


def test_update_takes_an_adam_step_on_the_hand_losses():
    state = _state()
    batch = _batch(7, reward=REWARDS)
    y = jnp.asarray(_hand(state, batch, _norm_data())["y"], jnp.float32)
    c_grad, a_grad = _grads(state, batch, y)
    new, _, _ = _jit("update")(state, batch)
    ok, _ = _adam_first_step_agrees(_delta(new.online.critic, state.online.critic), c_grad)
    assert ok.all()
    ok, _ = _adam_first_step_agrees(_delta(new.online.actor, state.online.actor), a_grad)
    assert ok.all()
    # Targets are untouched by the update; they move only in update_target.
    for a, b in zip(jax.tree.leaves(new.target), jax.tree.leaves(state.target)):
        np.testing.assert_array_equal(a, b)


def test_no_gradient_flows_through_the_target():
    """With target == online (as at init), a target left differentiable would change the critic step."""
    agent = _agent()
    state = _state(distinct_target=False)
    batch = _batch(8)  # rewards -1: targets in (-2, 0), unclipped, so the leak would be visible
    hand = _hand(state, batch, _norm_data())
    assert np.all((hand["raw_target"] > -2.0) & (hand["raw_target"] < 0.0))
    o, g, o2 = (jnp.asarray(x, jnp.float32) for x in hand["inputs"])
    gamma = state.hparams.gamma

    def leaky_critic_loss(cp):
        next_q = agent.networks.critic.apply(cp, o2, g, agent.networks.actor.apply(state.online.actor, o2, g))
        y = jnp.clip(batch.reward + gamma * next_q, -2.0, 0.0)
        return jnp.mean(batch.weight * (y - agent.networks.critic.apply(cp, o, g, batch.action)) ** 2)

    semi, _ = _grads(state, batch, jnp.asarray(hand["y"], jnp.float32))
    leaky = jax.grad(leaky_critic_loss)(state.online.critic)
    new, _, _ = _jit("update")(state, batch)
    delta = _delta(new.online.critic, state.online.critic)
    ok_semi, _ = _adam_first_step_agrees(delta, semi)
    ok_leaky, _ = _adam_first_step_agrees(delta, leaky)
    assert ok_semi.all()
    assert not ok_leaky.all()  # the check has the power to see a leak


def test_polyak_update_matches_the_formula():
    agent = _agent()
    state = _state(dataclasses.replace(HP, polyak=0.9))
    new = jax.jit(agent.update_target)(state)
    for t_new, t_old, online in zip(*(jax.tree.leaves(x) for x in (new.target, state.target, state.online))):
        np.testing.assert_allclose(t_new, 0.9 * np.asarray(t_old) + 0.1 * np.asarray(online), rtol=1e-6, atol=1e-7)
    for a, b in zip(jax.tree.leaves(new.online), jax.tree.leaves(state.online)):
        np.testing.assert_array_equal(a, b)


def test_update_normalizer_uses_obs_and_goal_clipped():
    agent = _agent()
    state = _jit("init")(_init_key(0), HP)
    batch = _batch(3, n=32)
    batch = batch.replace(obs=batch.obs.at[0, 1].set(1e4))
    new = agent.update_normalizer(state, batch)
    obs = np.clip(np.asarray(batch.obs, np.float64), -200, 200)
    np.testing.assert_allclose(new.obs_norm.mean, obs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(new.goal_norm.mean, np.asarray(batch.goal).mean(0), rtol=1e-5)
    assert int(new.obs_norm.count) == 32 and int(new.goal_norm.count) == 32


def test_act_deterministic_and_exploration_noise():
    agent = _agent()
    state = _state()
    act = jax.jit(agent.act, static_argnums=4)
    b = _batch(5, n=4000)
    o, g, _ = (jnp.asarray(x, jnp.float32) for x in _hand(state, _batch(5, n=4000), _norm_data())["inputs"])
    pi = agent.networks.actor.apply(state.online.actor, o, g)
    np.testing.assert_allclose(act(state, b.obs, b.goal, jax.random.key(0), False), pi, atol=1e-5)

    # Gaussian noise only: deviations have std noise_eps where the clip is inactive.
    gauss = state.replace(hparams=state.hparams.replace(noise_eps=jnp.float32(0.2), random_eps=jnp.float32(0.0)))
    u = np.asarray(act(gauss, b.obs, b.goal, jax.random.key(1), True))
    inside = np.abs(u) < 1.0
    assert np.abs(u).max() <= 1.0 and inside.mean() > 0.9
    assert abs(np.std((u - pi)[inside]) - 0.2) < 0.01

    # Random actions only: a random_eps fraction of rows replaced by uniform [-1, 1] actions.
    rand = state.replace(hparams=state.hparams.replace(noise_eps=jnp.float32(0.0), random_eps=jnp.float32(0.3)))
    u = np.asarray(act(rand, b.obs, b.goal, jax.random.key(2), True))
    replaced = np.any(np.abs(u - pi) > 1e-6, axis=-1)
    assert abs(replaced.mean() - 0.3) < 0.03
    assert abs(u[replaced].mean()) < 0.05 and abs(u[replaced].var() - 1 / 3) < 0.03
    assert np.abs(u).max() <= 1.0


def test_hparams_are_traced_and_vmapped_per_seed():
    agent = _agent()
    hp = jax.tree.map(lambda x: jnp.full((2,), x, jnp.float32), HP)
    hp = hp.replace(critic_lr=jnp.array([0.0, LR]), actor_lr=jnp.array([LR, 0.0]))
    states = jax.jit(jax.vmap(agent.init))(jax.random.split(_init_key(0), 2), hp)
    kernel = states.online.actor["params"]["mlp"]["Dense_0"]["kernel"]
    assert not np.allclose(kernel[0], kernel[1])  # independent initialisations
    new, metrics, td = jax.jit(jax.vmap(agent.update, in_axes=(0, None)))(states, _batch(9))
    assert td.shape == (2, 8) and metrics["train/critic_loss"].shape == (2,)

    def moved(net, seed):
        pairs = zip(jax.tree.leaves(getattr(new.online, net)), jax.tree.leaves(getattr(states.online, net)))
        return max(float(np.abs(a[seed] - b[seed]).max()) for a, b in pairs)

    # Seed 0 has critic_lr 0, seed 1 actor_lr 0: each reads its own learning rates from its state.
    assert moved("critic", 0) == 0.0 and moved("actor", 0) > 0
    assert moved("critic", 1) > 0 and moved("actor", 1) == 0.0


def test_config_and_size_errors():
    with pytest.raises(ValueError, match="clip_obs"):
        ddpg.make_agent(ddpg.DDPGConfig(clip_obs=-1.0), _agent().networks, **SIZES)
    with pytest.raises(ValueError, match="sizes"):
        ddpg.make_agent(ddpg.DDPGConfig(), _agent().networks, obs_size=5, goal_size=2, action_size=2)


def _one_step_problem(rng, n):
    """A contextual bandit: from ``pos`` the action moves the point by ``0.5 * a``; reward ``-min(dist, 1)``."""
    k = jax.random.split(rng, 4)
    pos = jax.random.uniform(k[0], (n, 2), minval=-0.5, maxval=0.5)
    goal = jax.random.uniform(k[1], (n, 2), minval=-0.5, maxval=0.5)
    action = jax.random.uniform(k[2], (n, 2), minval=-1.0, maxval=1.0)
    vel = 0.1 * jax.random.normal(k[3], (n, 2))
    moved = pos + 0.5 * action
    return Transition(
        obs=jnp.concatenate([pos, vel], -1),
        ag=pos,
        goal=goal,
        action=action,
        reward=_one_step_reward(pos, goal, action),
        next_obs=jnp.concatenate([moved, 0.5 * action], -1),
        next_ag=moved,
        weight=jnp.ones(n),
    )


def _one_step_reward(pos, goal, action):
    return -jnp.minimum(jnp.linalg.norm(pos + 0.5 * action - goal, axis=-1), 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("config", [MLP, ATTENTION], ids=["mlp", "attention"])
def test_learns_a_one_step_goal_reaching_problem(config):
    """With gamma = 0 the true Q is the reward: the critic must fit it, the actor must close most of
    the gap between its initial return and that of the optimal action ``clip(2 (goal - pos), -1, 1)``."""
    agent = _agent(config)
    hp = ddpg.DDPGHParams(gamma=0.0, clip_return=1.0, action_l2=0.05, actor_lr=3e-3, critic_lr=3e-3)
    state = _jit("init", config)(_init_key(0), hp)
    state = agent.update_normalizer(state, _one_step_problem(jax.random.key(1), 4096))
    test = _one_step_problem(jax.random.key(2), 2048)

    @jax.jit
    def policy_return(state):
        return jnp.mean(_one_step_reward(test.ag, test.goal, agent.act(state, test.obs, test.goal, None, False)))

    @jax.jit
    def train(state):
        def step(state, rng):
            state, _, _ = agent.update(state, _one_step_problem(rng, 128))
            return state, None

        return jax.lax.scan(step, state, jax.random.split(jax.random.key(3), 600))[0]

    optimal = float(jnp.mean(_one_step_reward(test.ag, test.goal, jnp.clip(2 * (test.goal - test.ag), -1, 1))))
    before = float(policy_return(state))
    state = train(state)
    after = float(policy_return(state))
    # With gamma = 0 the TD error is exactly the critic's error against the true Q.
    mse = float(jnp.mean(_jit("td_error", config)(state, test) ** 2))
    assert mse < 0.1 * float(jnp.var(test.reward)), (mse, float(jnp.var(test.reward)))
    assert optimal - after < 0.2 * (optimal - before), (before, after, optimal)
