"""The fused trainer: rollouts, replay and DDPG updates of many runs in one jitted program.

Loops, outermost first:

  host   (``phes_jax.run``) for each epoch: ``state, metrics = epoch(state)``; one
         compiled call per epoch with the state donated; logging, checkpoints
         and the progress bar run between calls, never inside.
  runs   ``jax.vmap`` over sweep points x seeds: one ``TrainState`` per run, each
         with its own PRNG key, buffer, networks, optimizers and normalizers.
  epoch  ``lax.scan`` over ``cycles_per_epoch`` cycles, then one batch of
         ``eval_episodes`` deterministic test episodes.
  cycle  reset all ``num_envs`` envs; ``lax.scan`` over the ``T`` rollout steps
         (``agent.act`` with exploration, ``env.step``) -> ``Episodes``;
         ``buffer.add`` (PHES insertion priorities from ``agent.td_error``);
         ``agent.update_normalizer`` on ``buffer.relabel`` of the fresh episodes;
         ``lax.scan`` over ``updates_per_cycle`` gradient steps
         (``buffer.sample`` -> ``agent.update`` -> ``buffer.update_priorities``);
         ``agent.update_target``.

This module is the only one that wires the env, the replay and the agent.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

import envs
from phes_jax import ddpg, networks, replay
from phes_jax.config import Config, HParams
from phes_jax.types import Episodes

# Success is also reported at these looser distances (metres), the tolerances
# the ablation's tasks are judged at besides the standard 0.05 m threshold.
TASK_TOLERANCES: dict[str, tuple[float, ...]] = {
    "FetchPush": (0.07,),
    "FetchPickAndPlace": (0.07,),
    "FetchSlide": (0.20,),
}
NONFINITE = "train/nonfinite_params"
# per-step env metrics logged (as train/<name>, the fraction of training env steps) when the env reports them;
# "diverged": steps whose physics blew up and were reset by the env
STEP_METRICS = ("diverged",)


@struct.dataclass
class TrainState:
    """Everything one run carries from epoch to epoch (a pytree; checkpointed whole).

    Attributes:
      agent: networks, target networks, optimizers, normalizers and DDPG hparams.
      buffer: the replay storage, priorities and replay hparams.
      rng: the run's PRNG key.
      epoch: int32 epochs done.
      env_steps: int32 training env steps done.
      updates: int32 gradient steps done.
    """

    agent: ddpg.AgentState
    buffer: Any
    rng: jax.Array
    epoch: jax.Array
    env_steps: jax.Array
    updates: jax.Array


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The stages of one config and the two pure functions that train with them.

    Attributes:
      config: the validated config.
      env: the task.
      networks: actor and critic modules.
      agent: the DDPG learner.
      buffer: the replay.
      steps_per_epoch: training env steps per epoch of one run.
      init: ``init(rng, hparams: HParams) -> TrainState`` of one run.
      epoch: ``epoch(state) -> (state, metrics)`` of one run; ``metrics`` maps
        ``train/``, ``eval/`` and ``replay/`` names to scalars.
      rollout: ``rollout(agent_state, rng, num, explore, trace=None) -> (episodes, env_metrics, traced)``,
        the episodes that training (``explore=True``) and evaluation (``explore=False``) play:
        ``num`` fresh episodes of ``T`` steps as ``Episodes``, the env's per-step metrics
        averaged over them, and ``trace(env_state)`` of each of the ``T + 1`` batched env
        states (reset, then after each step) with leaves ``[num, T + 1, ...]`` (None without ``trace``).
    """

    config: Config
    env: envs.GoalEnv
    networks: networks.Networks
    agent: ddpg.Agent
    buffer: Any
    steps_per_epoch: int
    init: Callable[[jax.Array, HParams], TrainState]
    epoch: Callable[[TrainState], tuple[TrainState, dict[str, jax.Array]]]
    rollout: Callable[..., tuple[Episodes, dict[str, jax.Array], Any]]


def make_train(config: Config) -> Trainer:
    """Builds the env, networks, agent and buffer of ``config`` and the pure ``init`` / ``epoch``.

    Nothing is compiled here. ``jax.vmap`` both functions to train several runs
    at once (``batched``).

    Args:
      config: a validated config.

    Raises:
      ValueError: an unknown env or env override, or a config the stages reject.
    """
    config.validate()
    env = envs.make(config.env, **config.env_kwargs)
    horizon = env.episode_length
    config.validate_for_env(horizon)
    sizes = dict(obs_size=env.observation_size, goal_size=env.goal_size, action_size=env.action_size)
    nets = networks.make_networks(config.network, obs_tokens=env.obs_tokens, **sizes)
    agent = ddpg.make_agent(config.ddpg, nets, **sizes)
    buffer = replay.make_buffer(config.replay, episode_length=horizon, compute_reward=env.compute_reward, **sizes)
    tolerances = TASK_TOLERANCES.get(config.env, ())
    total_updates = config.epochs * config.cycles_per_epoch * config.updates_per_cycle
    steps_per_cycle = config.num_envs * horizon

    def progress(updates: jax.Array) -> jax.Array:
        """Fraction of training done (drives the annealing of the IS exponent beta)."""
        return jnp.minimum(updates.astype(jnp.float32) / total_updates, 1.0)

    def init(rng: jax.Array, hparams: HParams) -> TrainState:
        k_agent, k_run = jax.random.split(rng)
        zero = jnp.zeros((), jnp.int32)
        return TrainState(
            agent=agent.init(k_agent, hparams.ddpg),
            buffer=buffer.init(hparams.replay),
            rng=k_run,
            epoch=zero,
            env_steps=zero,
            updates=zero,
        )

    def rollout(
        agent_state: ddpg.AgentState,
        rng: jax.Array,
        num: int,
        explore: bool,
        trace: Callable[[envs.State], Any] | None = None,
    ) -> tuple[Episodes, dict[str, jax.Array], Any]:
        """``num`` fresh episodes of ``T`` steps, the env's per-step metrics averaged over them, and
        ``trace`` of every env state (``Trainer.rollout``)."""
        k_reset, k_steps = jax.random.split(rng)
        first = jax.vmap(env.reset)(jax.random.split(k_reset, num))
        record = trace or (lambda _: None)

        def step(env_state, key):
            obs = env_state.obs
            action = agent.act(agent_state, obs["observation"], obs["desired_goal"], key, explore)
            next_state = jax.vmap(env.step)(env_state, action)
            metrics = {k: next_state.metrics[k] for k in STEP_METRICS if k in next_state.metrics}
            return next_state, (obs, action, metrics, record(env_state))

        last, (obs, action, step_metrics, traced) = jax.lax.scan(step, first, jax.random.split(k_steps, horizon))

        def with_last(x, x_last):
            return jnp.swapaxes(jnp.concatenate([x, x_last[None]], axis=0), 0, 1)

        episodes = Episodes(
            obs=with_last(obs["observation"], last.obs["observation"]),
            ag=with_last(obs["achieved_goal"], last.obs["achieved_goal"]),
            goal=jnp.swapaxes(obs["desired_goal"], 0, 1),
            action=jnp.swapaxes(action, 0, 1),
        )
        traced = jax.tree.map(with_last, traced, record(last))
        return episodes, {k: jnp.mean(v) for k, v in step_metrics.items()}, traced

    def final_success(episodes: Episodes, threshold: float | None = None) -> jax.Array:
        return jnp.mean(env.is_success(episodes.ag[:, -1], episodes.goal[:, -1], threshold))

    def cycle(state: TrainState, _) -> tuple[TrainState, dict[str, jax.Array]]:
        rng, k_rollout, k_add, k_relabel, k_updates = jax.random.split(state.rng, 5)
        episodes, env_metrics, _ = rollout(state.agent, k_rollout, config.num_envs, explore=True)
        buffer_state = buffer.add(
            state.buffer, episodes, priority_fn=functools.partial(agent.td_error, state.agent), rng=k_add
        )
        agent_state = agent.update_normalizer(state.agent, buffer.relabel(episodes, k_relabel))

        def update(carry, key):
            agent_state, buffer_state, updates = carry
            batch, indices = buffer.sample(buffer_state, key, config.batch_size, progress(updates))
            agent_state, metrics, td_abs = agent.update(agent_state, batch)
            buffer_state = buffer.update_priorities(buffer_state, indices, td_abs)
            return (agent_state, buffer_state, updates + 1), metrics

        (agent_state, buffer_state, updates), metrics = jax.lax.scan(
            update,
            (agent_state, buffer_state, state.updates),
            jax.random.split(k_updates, config.updates_per_cycle),
        )
        agent_state = agent.update_target(agent_state)
        metrics = {k: jnp.mean(v) for k, v in metrics.items()}
        metrics["train/success"] = final_success(episodes)
        metrics.update({f"train/{k}": v for k, v in env_metrics.items()})
        new = state.replace(
            agent=agent_state,
            buffer=buffer_state,
            rng=rng,
            env_steps=state.env_steps + steps_per_cycle,
            updates=updates,
        )
        return new, metrics

    def epoch(state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        state, per_cycle = jax.lax.scan(cycle, state, None, length=config.cycles_per_epoch)
        rng, k_eval = jax.random.split(state.rng)
        test, _, _ = rollout(state.agent, k_eval, config.eval_episodes, explore=False)
        metrics = {k: jnp.mean(v) for k, v in per_cycle.items()}
        metrics["eval/success"] = final_success(test)
        for tol in tolerances:
            metrics[f"eval/success@{tol:g}"] = final_success(test, tol)
        metrics["eval/final_distance"] = jnp.mean(envs.base.goal_distance(test.ag[:, -1], test.goal[:, -1]))
        metrics.update(buffer.stats(state.buffer, progress(state.updates)))
        metrics["train/env_steps"] = state.env_steps
        metrics["train/updates"] = state.updates
        learned = state.agent.replace(hparams=None)  # parameters, optimizer moments, normalizers
        metrics[NONFINITE] = sum(
            jnp.sum(~jnp.isfinite(x)) for x in jax.tree.leaves(learned) if jnp.issubdtype(x.dtype, jnp.floating)
        )
        return state.replace(rng=rng, epoch=state.epoch + 1), metrics

    return Trainer(
        config=config,
        env=env,
        networks=nets,
        agent=agent,
        buffer=buffer,
        steps_per_epoch=config.cycles_per_epoch * steps_per_cycle,
        init=init,
        epoch=epoch,
        rollout=rollout,
    )


def run_keys(config: Config) -> jax.Array:
    """One PRNG key per run, ``[num_points * seeds, 2]``.

    Seed index ``i`` gets ``fold_in(PRNGKey(config.seed), i)`` at every sweep point,
    so the points of a sweep differ only in their hyperparameters.
    """
    base = jax.random.PRNGKey(config.seed)
    seeds = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(config.seeds))
    return jnp.tile(seeds, (config.num_points, 1))


def batched(trainer: Trainer) -> tuple[Callable, Callable]:
    """Jitted, vmapped ``init(keys, hparams)`` and ``epoch(state)`` over all runs.

    ``epoch`` donates its state argument: pass each returned state back in once.
    """
    return jax.jit(jax.vmap(trainer.init)), jax.jit(jax.vmap(trainer.epoch), donate_argnums=0)


def abstract_state(trainer: Trainer) -> TrainState:
    """Shapes and dtypes of the vmapped train state of every run (nothing is allocated)."""
    runs = trainer.config.num_runs
    keys = jax.ShapeDtypeStruct((runs, 2), jnp.uint32)
    hparams = jax.tree.map(lambda _: jax.ShapeDtypeStruct((runs,), jnp.float32), trainer.config.hparams)
    return jax.eval_shape(jax.vmap(trainer.init), keys, hparams)


def state_bytes(trainer: Trainer) -> dict[str, int]:
    """Device bytes of the vmapped train state: ``{"total": ..., "buffer": ...}`` over all runs."""
    state = abstract_state(trainer)

    def size(tree):
        return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))

    return {"total": size(state), "buffer": size(state.buffer)}


def param_counts(trainer: Trainer) -> dict[str, int]:
    """Parameter counts of one run's actor and critic (and their sum)."""
    actor, critic = jax.eval_shape(lambda: networks.init_params(trainer.networks, jax.random.PRNGKey(0)))
    counts = {"actor": networks.param_count(actor), "critic": networks.param_count(critic)}
    return {**counts, "total": counts["actor"] + counts["critic"]}


__all__ = [
    "NONFINITE",
    "TASK_TOLERANCES",
    "TrainState",
    "Trainer",
    "abstract_state",
    "batched",
    "make_train",
    "param_counts",
    "run_keys",
    "state_bytes",
]
