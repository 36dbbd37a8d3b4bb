"""What a run's networks make of the goal: per-epoch diagnostics beside the learning curves.

Pure functions of the agent state and a batch of states, logged by the trainer as ``diag/`` metrics:

* ``diag/q_goal_gap``: the mean ``|Q(s, g, a) - Q(s, g', a)|`` with ``a = pi(s, g)`` and ``g'`` the
  batch's goals shifted by one (another episode's goal): how much the critic's value depends on the
  goal. A critic that ignores the goal scores 0; next to it ``diag/q_state_spread``, the standard
  deviation of ``Q(s, g, a)`` over the batch, gives the scale.
* ``diag/pi_goal_gap``: the mean ``|pi(s, g) - pi(s, g')|`` over action dimensions: the same for the actor.
* ``diag/actor_attention_entropy``, ``diag/critic_attention_entropy`` (of each half with attention,
  ``networks.has_attention``: both for ``network.kind="attention"``, one for a split kind): the
  entropy of each state token's attention over the goal tokens, over ``log(goal tokens)``: 1 is
  uniform attention, 0 attention on one goal token.
* ``train/goal_moved`` (per training cycle): the fraction of episodes whose achieved goal ended more
  than ``MOVED`` metres from where it started (on the object tasks: the object was moved at all).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from phes_jax import ddpg, networks
from phes_jax.types import Episodes

MOVED = 0.01  # metres


def goal_use(
    nets: networks.Networks, agent: ddpg.Agent, state: ddpg.AgentState, obs: jax.Array, goal: jax.Array
) -> dict[str, jax.Array]:
    """The ``diag/`` metrics of the online actor and critic on raw ``obs [B, obs_size]`` and ``goal [B, goal_size]``."""
    obs_n, goal_n = agent.normalize(state, obs, goal)
    other = jnp.roll(goal_n, 1, axis=0)
    actor, critic = state.online.actor, state.online.critic
    action = nets.actor.apply(actor, obs_n, goal_n)
    q = nets.critic.apply(critic, obs_n, goal_n, action)
    q_other = nets.critic.apply(critic, obs_n, other, action)
    out = {
        "diag/q_goal_gap": jnp.mean(jnp.abs(q - q_other)),
        "diag/q_state_spread": jnp.std(q),
        "diag/pi_goal_gap": jnp.mean(jnp.abs(action - nets.actor.apply(actor, obs_n, other))),
    }
    for name, module, params, inputs in (
        ("actor", nets.actor, actor, (obs_n, goal_n)),
        ("critic", nets.critic, critic, (obs_n, goal_n, action)),
    ):
        if networks.has_attention(module):
            weights = networks.attention_weights(module, params, *inputs)
            out[f"diag/{name}_attention_entropy"] = attention_entropy(weights)
    return out


def attention_entropy(weights: jax.Array) -> jax.Array:
    """Mean entropy of attention ``weights [..., G]`` (distributions over the last axis), over ``log(G)``."""
    g = weights.shape[-1]
    entropy = -jnp.sum(weights * jnp.log(jnp.clip(weights, 1e-12, 1.0)), axis=-1)
    return jnp.mean(entropy) / jnp.log(g)


def goal_moved(episodes: Episodes) -> jax.Array:
    """The fraction of ``episodes`` whose achieved goal ended more than ``MOVED`` from its start."""
    shift = jnp.linalg.norm(episodes.ag[:, -1] - episodes.ag[:, 0], axis=-1)
    return jnp.mean(shift > MOVED)
