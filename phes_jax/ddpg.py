"""DDPG with the losses, targets and exploration of OpenAI baselines HER.

Per update, on a batch of (possibly relabelled) transitions, with inputs clipped
to ``[-clip_obs, clip_obs]`` and normalised by the running statistics:

* target ``y = clip(r + gamma * Q'(s', pi'(s', g), g), -clip_return, 0)`` from the
  target networks, treated as a constant (no gradient reaches any network
  through it);
* critic loss ``mean(w * (y - Q(s, a, g))^2)``, ``w`` the importance weights of
  the sampler (ones for uniform replay);
* actor loss ``-mean(Q(s, pi(s, g), g)) + action_l2 * mean(pi(s, g)^2)``
  (baselines divides ``pi`` by ``max_u``; actions here are in ``[-1, 1]``);
* both gradients are taken at the current parameters (baselines computes
  both in one TensorFlow step) and applied with Adam;
* ``update_target``: polyak averaging ``target <- polyak * target + (1 - polyak) * online``,
  once per cycle.

Exploration (``act(..., explore=True)``): ``pi + noise_eps * N(0, 1)``, clipped
to ``[-1, 1]``, then with probability ``random_eps`` the whole action is replaced
by one drawn uniformly in ``[-1, 1]``.

Adam is ``optax.adam`` (bias-corrected, eps 1e-8 added to the corrected
second-moment root); baselines' ``MpiAdam`` adds eps before the correction, a
difference of order 1e-8 in the step.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from envs.base import require
from phes_jax import normalizer
from phes_jax.networks import Networks, init_params
from phes_jax.types import Transition


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """Static DDPG options (baselines' constants).

    Attributes:
      clip_obs: observations and goals are clipped to ``[-clip_obs, clip_obs]`` before normalising.
      norm_clip: normalised inputs are clipped to ``[-norm_clip, norm_clip]``.
      norm_eps: floor of the normaliser's standard deviation.
      clip_positive_returns: clip the target at 0 from above (rewards are ``<= 0``).
    """

    clip_obs: float = 200.0
    norm_clip: float = 5.0
    norm_eps: float = 0.01
    clip_positive_returns: bool = True

    def validate(self) -> None:
        """Raises ``envs.base.ConfigError`` (a ``ValueError``) naming the bad field."""
        for name in ("clip_obs", "norm_clip", "norm_eps"):
            value = getattr(self, name)
            require(isinstance(value, (int, float)) and value > 0, name, f"must be a number > 0, got {value!r}")
        require(
            isinstance(self.clip_positive_returns, bool),
            "clip_positive_returns",
            f"must be True or False, got {self.clip_positive_returns!r}",
        )


@struct.dataclass
class DDPGHParams:
    """Traced DDPG scalars (float32 leaves; batch them to sweep under ``vmap``).

    Attributes:
      gamma: discount.
      polyak: target averaging coefficient (weight of the old target).
      actor_lr: Adam learning rate of the actor.
      critic_lr: Adam learning rate of the critic.
      action_l2: weight of ``mean(pi^2)`` in the actor loss.
      noise_eps: std of the Gaussian exploration noise (actions in ``[-1, 1]``).
      random_eps: probability of a uniformly random exploration action.
      clip_return: the target is clipped below at ``-clip_return``; baselines uses
        ``1 / (1 - gamma)`` (50 for the default gamma): set it with gamma when sweeping
        gamma, ``inf`` disables the clip.
    """

    gamma: Any = 0.98
    polyak: Any = 0.95
    actor_lr: Any = 1e-3
    critic_lr: Any = 1e-3
    action_l2: Any = 1.0
    noise_eps: Any = 0.2
    random_eps: Any = 0.3
    clip_return: Any = 50.0


@struct.dataclass
class Params:
    """Parameters of the actor and the critic (online or target)."""

    actor: Any
    critic: Any


@struct.dataclass
class AgentState:
    """Everything the learner owns; a pytree, so it scans, vmaps over seeds and checkpoints.

    Attributes:
      online: current ``Params``.
      target: polyak-averaged ``Params``.
      actor_opt: Adam state of the actor (``optax.inject_hyperparams``; its
        learning rate is set from ``hparams.actor_lr`` at every update).
      critic_opt: Adam state of the critic (likewise ``hparams.critic_lr``).
      obs_norm: running statistics of observations.
      goal_norm: running statistics of goals.
      hparams: the traced scalars.
    """

    online: Params
    target: Params
    actor_opt: Any
    critic_opt: Any
    obs_norm: normalizer.NormState
    goal_norm: normalizer.NormState
    hparams: DDPGHParams


@dataclasses.dataclass(frozen=True)
class Agent:
    """Pure functions over ``AgentState``; see ``make_agent``."""

    init: Callable[[jax.Array, DDPGHParams], AgentState]
    act: Callable[..., jax.Array]
    update: Callable[[AgentState, Transition], tuple[AgentState, dict, jax.Array]]
    update_target: Callable[[AgentState], AgentState]
    td_error: Callable[[AgentState, Transition], jax.Array]
    update_normalizer: Callable[[AgentState, Transition], AgentState]
    normalize: Callable[[AgentState, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]
    networks: Networks
    config: DDPGConfig


# One Adam for both networks; the learning rate placed in its state comes from the hparams.
_adam = optax.inject_hyperparams(optax.adam)(learning_rate=0.0)


def _with_lr(opt_state: Any, lr: jax.Array) -> Any:
    """``opt_state`` with its injected learning rate replaced by ``lr``."""
    return opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})


def make_agent(config: DDPGConfig, networks: Networks, *, obs_size: int, goal_size: int, action_size: int) -> Agent:
    """Builds the DDPG learner for ``networks``.

    Args:
      config: static options.
      networks: from ``networks.make_networks`` with the same sizes.
      obs_size, goal_size, action_size: sizes of the data the agent is fed.

    Returns:
      An ``Agent`` whose functions are pure and jittable:

      * ``init(rng, hparams) -> AgentState``: fresh parameters (target = online),
        Adam states, empty normalisers, ``hparams`` as float32.
      * ``act(state, obs, goal, rng, explore: bool) -> action [B, A]``: raw
        (unnormalised) ``obs [B, obs_size]``, ``goal [B, goal_size]``;
        ``explore`` is a Python bool (False: the deterministic policy, ``rng`` unused).
      * ``update(state, batch) -> (state, metrics, td_abs [B])``: one critic and
        one actor Adam step; ``td_abs = |y - Q(s, a)|`` before the step.
      * ``update_target(state) -> state``: polyak averaging of both networks.
      * ``td_error(state, batch) -> |y - Q(s, a)| [B]``: no parameter changes.
      * ``update_normalizer(state, batch) -> state``: merges ``batch.obs`` and
        ``batch.goal`` into the running statistics.
      * ``normalize(state, obs, goal) -> (obs_n, goal_n)``: raw inputs clipped and
        normalised as the networks receive them.

    Raises:
      ValueError: invalid ``config`` or sizes that differ from the networks'.
    """
    config.validate()
    given = (obs_size, goal_size, action_size)
    built = (networks.obs_size, networks.goal_size, networks.action_size)
    if given != built:
        raise ValueError(
            f"make_agent: sizes (obs, goal, action) = {given} but the networks were built for {built}; "
            "build both from the same env"
        )
    actor, critic = networks.actor, networks.critic
    upper = 0.0 if config.clip_positive_returns else jnp.inf

    def clip_input(x: jax.Array) -> jax.Array:
        return jnp.clip(x, -config.clip_obs, config.clip_obs)

    def prep(stats: normalizer.NormState, x: jax.Array) -> jax.Array:
        return normalizer.normalize(stats, clip_input(x), clip=config.norm_clip, eps=config.norm_eps)

    def init(rng: jax.Array, hparams: DDPGHParams) -> AgentState:
        hparams = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), hparams)
        actor_params, critic_params = init_params(networks, rng)
        online = Params(actor_params, critic_params)
        # No two leaves of the state may share a buffer (callers donate the state to jitted
        # steps), hence the copies of the online parameters and of the learning rates.
        return AgentState(
            online=online,
            target=jax.tree.map(jnp.copy, online),
            actor_opt=_with_lr(_adam.init(actor_params), jnp.copy(hparams.actor_lr)),
            critic_opt=_with_lr(_adam.init(critic_params), jnp.copy(hparams.critic_lr)),
            obs_norm=normalizer.init(obs_size),
            goal_norm=normalizer.init(goal_size),
            hparams=hparams,
        )

    def normalize(state: AgentState, obs: jax.Array, goal: jax.Array) -> tuple[jax.Array, jax.Array]:
        return prep(state.obs_norm, obs), prep(state.goal_norm, goal)

    def act(state: AgentState, obs: jax.Array, goal: jax.Array, rng: jax.Array, explore: bool) -> jax.Array:
        pi = actor.apply(state.online.actor, *normalize(state, obs, goal))
        if not explore:
            return pi
        hp = state.hparams
        k_noise, k_random, k_coin = jax.random.split(rng, 3)
        noisy = jnp.clip(pi + hp.noise_eps * jax.random.normal(k_noise, pi.shape), -1.0, 1.0)
        random_action = jax.random.uniform(k_random, pi.shape, minval=-1.0, maxval=1.0)
        coin = jax.random.bernoulli(k_coin, hp.random_eps, pi.shape[:-1])[..., None]
        return jnp.where(coin, random_action, noisy)

    def inputs(state: AgentState, batch: Transition) -> tuple[jax.Array, jax.Array, jax.Array]:
        return *normalize(state, batch.obs, batch.goal), prep(state.obs_norm, batch.next_obs)

    def td_target(state: AgentState, batch: Transition, goal: jax.Array, next_obs: jax.Array) -> jax.Array:
        hp = state.hparams
        next_action = actor.apply(state.target.actor, next_obs, goal)
        next_q = critic.apply(state.target.critic, next_obs, goal, next_action)
        y = jnp.clip(batch.reward + hp.gamma * next_q, -hp.clip_return, upper)
        return jax.lax.stop_gradient(y)

    def td_error(state: AgentState, batch: Transition) -> jax.Array:
        obs, goal, next_obs = inputs(state, batch)
        y = td_target(state, batch, goal, next_obs)
        return jnp.abs(y - critic.apply(state.online.critic, obs, goal, batch.action))

    def update(state: AgentState, batch: Transition) -> tuple[AgentState, dict, jax.Array]:
        hp = state.hparams
        obs, goal, next_obs = inputs(state, batch)
        y = td_target(state, batch, goal, next_obs)

        def critic_loss(critic_params):
            features = critic.apply(critic_params, obs, goal, method="features")
            q = critic.apply(critic_params, features, batch.action, method="value")
            return jnp.mean(batch.weight * jnp.square(y - q)), (q, features)

        # The critic's action-independent features are shared by Q(s, a) and Q(s, pi(s)).
        (c_loss, (q, features)), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(state.online.critic)

        def actor_loss(actor_params):
            pi = actor.apply(actor_params, obs, goal)
            q_pi = critic.apply(state.online.critic, features, pi, method="value")
            return -jnp.mean(q_pi) + hp.action_l2 * jnp.mean(jnp.square(pi)), q_pi

        (a_loss, q_pi), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(state.online.actor)
        c_updates, critic_opt = _adam.update(
            c_grads, _with_lr(state.critic_opt, hp.critic_lr), state.online.critic
        )
        a_updates, actor_opt = _adam.update(
            a_grads, _with_lr(state.actor_opt, hp.actor_lr), state.online.actor
        )
        online = Params(
            optax.apply_updates(state.online.actor, a_updates), optax.apply_updates(state.online.critic, c_updates)
        )
        td_abs = jnp.abs(y - q)
        metrics = {
            "train/critic_loss": c_loss,
            "train/actor_loss": a_loss,
            "train/q_mean": jnp.mean(q),
            "train/q_pi_mean": jnp.mean(q_pi),
            "train/target_mean": jnp.mean(y),
            "train/td_abs_mean": jnp.mean(td_abs),
        }
        return state.replace(online=online, actor_opt=actor_opt, critic_opt=critic_opt), metrics, td_abs

    def update_target(state: AgentState) -> AgentState:
        polyak = state.hparams.polyak
        target = jax.tree.map(lambda t, o: polyak * t + (1.0 - polyak) * o, state.target, state.online)
        return state.replace(target=target)

    def update_normalizer(state: AgentState, batch: Transition) -> AgentState:
        return state.replace(
            obs_norm=normalizer.update(state.obs_norm, clip_input(batch.obs)),
            goal_norm=normalizer.update(state.goal_norm, clip_input(batch.goal)),
        )

    return Agent(
        init=init,
        act=act,
        update=update,
        update_target=update_target,
        td_error=td_error,
        update_normalizer=update_normalizer,
        normalize=normalize,
        networks=networks,
        config=config,
    )
