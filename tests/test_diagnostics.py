"""The goal diagnostics: a critic or actor that ignores the goal scores 0, attention entropy, the moved fraction."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.fetch.env import OBJECT_TOKENS
from phes_jax import ddpg, diagnostics, networks
from phes_jax.types import Episodes

SIZES = dict(obs_size=25, goal_size=3, action_size=4)


def _agent(kind="mlp"):
    config = networks.NetworkConfig(kind=kind, hidden=32, embed_dim=16, ff_dim=16)
    nets = networks.make_networks(config, obs_tokens=OBJECT_TOKENS, **SIZES)
    agent = ddpg.make_agent(ddpg.DDPGConfig(), nets, **SIZES)
    return nets, agent, agent.init(jax.random.key(0, impl="rbg"), ddpg.DDPGHParams())


def _batch(n=32):
    k1, k2 = jax.random.split(jax.random.key(1))
    return jax.random.normal(k1, (n, 25)), jax.random.normal(k2, (n, 3))


def _blind(params):
    """The MLP's first layer with its goal inputs (rows 25-27) zeroed: a network that ignores the goal."""
    dense = params["params"]["mlp"]["Dense_0"]
    kernel = dense["kernel"].at[25:28].set(0.0)
    return {"params": {**params["params"], "mlp": {**params["params"]["mlp"], "Dense_0": {**dense, "kernel": kernel}}}}


def test_networks_that_ignore_the_goal_score_zero_and_others_do_not():
    nets, agent, state = _agent()
    obs, goal = _batch()
    seen = diagnostics.goal_use(nets, agent, state, obs, goal)
    assert float(seen["diag/q_goal_gap"]) > 1e-4 and float(seen["diag/pi_goal_gap"]) > 1e-4
    blind = state.replace(online=ddpg.Params(_blind(state.online.actor), _blind(state.online.critic)))
    unseen = diagnostics.goal_use(nets, agent, blind, obs, goal)
    assert float(unseen["diag/q_goal_gap"]) == 0.0 and float(unseen["diag/pi_goal_gap"]) == 0.0
    assert float(unseen["diag/q_state_spread"]) > 0.0


@pytest.mark.parametrize(
    "kind, halves",
    [
        ("mlp", ()),
        ("attention", ("actor", "critic")),
        ("attention-critic", ("critic",)),
        ("attention-actor", ("actor",)),
    ],
)
def test_the_attention_entropy_is_reported_for_exactly_the_halves_with_attention(kind, halves):
    """Between 0 and 1, and of that half's own weights (on the test states, the critic's at ``pi(s, g)``)."""
    nets, agent, state = _agent(kind)
    obs, goal = _batch()
    out = diagnostics.goal_use(nets, agent, state, obs, goal)
    assert {k for k in out if "attention" in k} == {f"diag/{name}_attention_entropy" for name in halves}
    obs_n, goal_n = agent.normalize(state, obs, goal)
    action = nets.actor.apply(state.online.actor, obs_n, goal_n)
    inputs = {"actor": (obs_n, goal_n), "critic": (obs_n, goal_n, action)}
    for name in halves:
        weights = networks.attention_weights(getattr(nets, name), getattr(state.online, name), *inputs[name])
        entropy = float(out[f"diag/{name}_attention_entropy"])
        assert 0.0 < entropy <= 1.0 and entropy == pytest.approx(float(diagnostics.attention_entropy(weights)))


def test_attention_entropy_is_one_for_uniform_and_zero_for_one_hot_weights():
    assert float(diagnostics.attention_entropy(jnp.full((5, 4, 3), 1 / 3))) == pytest.approx(1.0)
    assert float(diagnostics.attention_entropy(jax.nn.one_hot(jnp.zeros((5, 4), int), 3))) == pytest.approx(0.0)


def test_goal_moved_counts_episodes_whose_achieved_goal_moved_more_than_a_centimetre():
    ag = np.zeros((4, 6, 3), np.float32)
    ag[0, -1, 0] = 0.02  # moved 2 cm
    ag[1, -1, 1] = 0.005  # 5 mm: not moved
    ag[2, 3, 2] = 0.05  # moved and came back: not moved
    ag[3, -1] = 0.01  # 1.7 cm along the diagonal
    episodes = Episodes(
        obs=jnp.zeros((4, 6, 25)), ag=jnp.asarray(ag), goal=jnp.zeros((4, 5, 3)), action=jnp.zeros((4, 5, 4))
    )
    assert float(diagnostics.goal_moved(episodes)) == pytest.approx(0.5)
