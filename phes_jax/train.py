"""The fused trainer: rollouts, replay and DDPG updates of many runs in one jitted program.

Loops, outermost first:

  host   (``phes_jax.run``) for each epoch: ``state, metrics = epoch(state)``; one
         compiled call per epoch with the state donated; logging, checkpoints
         and the progress bar run between calls, never inside.
  runs   ``jax.vmap`` over sweep points x seeds: one ``TrainState`` per run, each
         with its own PRNG key, buffer, networks, optimizers and normalizers.
         The runs are split over the ``runs`` axis of the device mesh; each
         run's rollouts split their env batch over its ``envs`` axis (devices
         left over when the runs are fewer than the devices; ``make_mesh``).
  epoch  ``lax.scan`` over ``cycles_per_epoch`` cycles, then one batch of
         ``eval_episodes`` deterministic test episodes (``evaluate``; twice as
         many, half with held-out goals, when the env has a ``goal_box``) and
         the ``diagnostics`` of the networks on their first states.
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
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

import envs
from phes_jax import ddpg, diagnostics, networks, replay
from phes_jax.config import Config, ConfigError, HParams, batched_hparams
from phes_jax.types import Episodes

# Success is also reported at these looser distances (metres), the tolerances
# the ablation's tasks are judged at besides the standard 0.05 m threshold.
TASK_TOLERANCES: dict[str, tuple[float, ...]] = {
    "FetchPush": (0.07,),
    "FetchPickAndPlace": (0.07,),
    "FetchSlide": (0.20,),
}
NONFINITE = "train/nonfinite_params"
# prefix of the eval metrics on held-out goals (envs with a goal_box): eval/heldout_success, ...
HELDOUT = "eval/heldout_"
# per-step env metrics logged (as train/<name>, the fraction of training env steps) when the env reports them;
# "diverged": steps whose physics blew up and were reset by the env; "overflow": steps in which the
# physics dropped contacts or constraint rows (MJX-Warp's fixed buffers; sized so that it cannot)
STEP_METRICS = ("diverged", "overflow")
OVERFLOW = "train/overflow"
# device mesh axes: the vmapped runs, and the env batch of each run's rollouts
RUNS, ENVS = "runs", "envs"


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
      mesh: the devices, with axes ``RUNS`` and ``ENVS`` (``make_mesh``).
      env: the task.
      networks: actor and critic modules.
      agent: the DDPG learner.
      buffer: the replay.
      steps_per_epoch: training env steps per epoch of one run.
      init: ``init(rng, hparams: HParams) -> TrainState`` of one run.
      epoch: ``epoch(state) -> (state, metrics)`` of one run; ``metrics`` maps
        ``train/``, ``eval/`` and ``replay/`` names to scalars.
      evaluate: ``evaluate(agent_state, rng) -> (metrics, episodes)``: the epoch's
        deterministic test episodes and their ``eval/`` metrics. With a ``goal_box``
        the first ``eval_episodes`` have training-region goals, the next
        ``eval_episodes`` held-out goals, measured as ``eval/heldout_*``.
      rollout: ``rollout(agent_state, rng, num, explore, heldout=None, trace=None) -> (episodes, env_metrics, traced)``,
        the episodes that training (``explore=True``) and evaluation (``explore=False``) play:
        ``num`` fresh episodes of ``T`` steps as ``Episodes``, the env's per-step metrics
        averaged over them, and ``trace(env_state)`` of each of the ``T + 1`` batched env
        states (reset, then after each step) with leaves ``[num, T + 1, ...]`` (None without ``trace``).
    """

    config: Config
    mesh: Mesh
    env: envs.GoalEnv
    networks: networks.Networks
    agent: ddpg.Agent
    buffer: Any
    steps_per_epoch: int
    init: Callable[[jax.Array, HParams], TrainState]
    epoch: Callable[[TrainState], tuple[TrainState, dict[str, jax.Array]]]
    evaluate: Callable[[ddpg.AgentState, jax.Array], tuple[dict[str, jax.Array], Episodes]]
    rollout: Callable[..., tuple[Episodes, dict[str, jax.Array], Any]]


def make_mesh(config: Config, devices: Sequence[jax.Device] | None = None) -> Mesh:
    """The device mesh of ``config``: axis ``RUNS`` splits the runs, axis ``ENVS`` each run's env batches.

    The runs take as many devices as divide them (all of them when the runs
    are at least as many); the devices left over split the env batch of each
    run's rollouts (``Config.validate_devices``). A run's devices are
    neighbours in ``devices``.

    Args:
      config: a validated config.
      devices: the devices to use, of every process (default: ``jax.devices()``).

    Raises:
      ConfigError: the runs or the env batches do not divide over the devices.
    """
    devices = jax.devices() if devices is None else list(devices)
    shape = config.validate_devices(len(devices))
    return Mesh(np.asarray(devices).reshape(shape), (RUNS, ENVS), axis_types=(AxisType.Auto, AxisType.Auto))


def make_train(
    config: Config, mesh: Mesh | None = None, on_cycle: Callable[[jax.Array], None] | None = None
) -> Trainer:
    """Builds the env, networks, agent and buffer of ``config`` and the pure ``init`` / ``epoch``.

    Nothing is compiled here. ``batched`` vmaps both functions over the runs
    and places them on ``mesh``; ``epoch`` constrains its rollouts' env batch
    to the mesh's ``ENVS`` axis.

    Args:
      config: a validated config.
      mesh: from ``make_mesh``; default: the first device alone.
      on_cycle: called from inside the compiled epoch after every cycle with the
        run's gradient steps so far (``jax.debug.callback``; under the runs' vmap,
        once per run), for a progress display; None: no callback (a program with
        host callbacks is not kept in the persistent compilation cache).

    Raises:
      ValueError: an unknown env or env override, or a config the stages reject.
    """
    config.validate()
    mesh = make_mesh(config, jax.devices()[:1]) if mesh is None else mesh
    env_split = NamedSharding(mesh, PartitionSpec(ENVS))
    env = envs.make(config.env, **config.env_kwargs)
    if mesh.size > 1 and not env.shards_over_devices:
        raise ConfigError(
            f"{config.env} on {env.physics} steps all its envs on one device, so a run cannot use {mesh.size} "
            "devices; use --devices 1 (or env.impl=jax, which shards)"
        )
    eval_count = config.eval_episodes * (2 if env.has_heldout_goals else 1)
    env = env.sized_for(config.num_runs // mesh.shape[RUNS] * max(config.num_envs, eval_count) // mesh.shape[ENVS])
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

    def split_envs(batch: Any) -> Any:
        """Splits a batch of envs (every leaf's leading axis) over the mesh's ``ENVS`` axis."""
        return jax.lax.with_sharding_constraint(batch, env_split)

    def rollout(
        agent_state: ddpg.AgentState,
        rng: jax.Array,
        num: int,
        explore: bool,
        heldout: jax.Array | None = None,
        trace: Callable[[envs.State], Any] | None = None,
    ) -> tuple[Episodes, dict[str, jax.Array], Any]:
        """``num`` fresh episodes of ``T`` steps, the env's per-step metrics averaged over them, and
        ``trace`` of every env state (``Trainer.rollout``).

        ``heldout`` (``[num]`` bool) draws the goals of the marked episodes from the held-out region.
        """
        k_reset, k_steps = jax.random.split(rng)
        keys = split_envs(jax.random.split(k_reset, num))
        first = split_envs(jax.vmap(env.reset)(keys) if heldout is None else jax.vmap(env.reset)(keys, heldout))
        record = trace or (lambda _: None)

        def step(env_state, key):
            obs = env_state.obs
            action = agent.act(agent_state, obs["observation"], obs["desired_goal"], key, explore)
            next_state = split_envs(jax.vmap(env.step)(env_state, action))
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
            if config.target_every:
                due = (updates + 1) % config.target_every == 0
                agent_state = jax.lax.cond(due, agent.update_target, lambda s: s, agent_state)
            return (agent_state, buffer_state, updates + 1), metrics

        (agent_state, buffer_state, updates), metrics = jax.lax.scan(
            update,
            (agent_state, buffer_state, state.updates),
            jax.random.split(k_updates, config.updates_per_cycle),
        )
        if not config.target_every:
            agent_state = agent.update_target(agent_state)
        metrics = {k: jnp.mean(v) for k, v in metrics.items()}
        metrics["train/success"] = final_success(episodes)
        metrics["train/goal_moved"] = diagnostics.goal_moved(episodes)
        metrics.update({f"train/{k}": v for k, v in env_metrics.items()})
        new = state.replace(
            agent=agent_state,
            buffer=buffer_state,
            rng=rng,
            env_steps=state.env_steps + steps_per_cycle,
            updates=updates,
        )
        if on_cycle is not None:
            jax.debug.callback(on_cycle, new.updates)
        return new, metrics

    def evaluate(agent_state: ddpg.AgentState, rng: jax.Array) -> tuple[dict[str, jax.Array], Episodes]:
        n = config.eval_episodes
        if env.has_heldout_goals:
            test, _, _ = rollout(agent_state, rng, 2 * n, explore=False, heldout=jnp.arange(2 * n) >= n)
            parts = {"eval/": slice(0, n), HELDOUT: slice(n, 2 * n)}
        else:
            test, _, _ = rollout(agent_state, rng, n, explore=False)
            parts = {"eval/": slice(0, n)}
        metrics = {}
        for prefix, part in parts.items():
            episodes = jax.tree.map(lambda x: x[part], test)
            metrics[f"{prefix}success"] = final_success(episodes)
            for tol in tolerances:
                metrics[f"{prefix}success@{tol:g}"] = final_success(episodes, tol)
            distance = envs.base.goal_distance(episodes.ag[:, -1], episodes.goal[:, -1])
            metrics[f"{prefix}final_distance"] = jnp.mean(distance)
        return metrics, test

    def epoch(state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        state, per_cycle = jax.lax.scan(cycle, state, None, length=config.cycles_per_epoch)
        rng, k_eval = jax.random.split(state.rng)
        metrics = {k: jnp.mean(v) for k, v in per_cycle.items()}
        eval_metrics, test = evaluate(state.agent, k_eval)
        metrics.update(eval_metrics)
        # what the networks make of the goal, on the test episodes' first states
        metrics.update(diagnostics.goal_use(nets, agent, state.agent, test.obs[:, 0], test.goal[:, 0]))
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
        mesh=mesh,
        env=env,
        networks=nets,
        agent=agent,
        buffer=buffer,
        steps_per_epoch=config.cycles_per_epoch * steps_per_cycle,
        init=init,
        epoch=epoch,
        evaluate=evaluate,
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
    """Jitted, vmapped ``init(keys, hparams)`` and ``epoch(state)`` over all runs, on the trainer's mesh.

    Inputs and train states are split over the mesh's ``RUNS`` axis (their
    leading axis); the metrics come back whole on every device, so that every
    process can read them. ``epoch`` donates its state argument: pass each
    returned state back in once.
    """
    runs, whole = run_sharding(trainer), NamedSharding(trainer.mesh, PartitionSpec())
    init = jax.jit(jax.vmap(trainer.init, spmd_axis_name=RUNS), in_shardings=runs, out_shardings=runs)
    epoch = jax.jit(
        jax.vmap(trainer.epoch, spmd_axis_name=RUNS),
        in_shardings=runs,
        out_shardings=(runs, whole),
        donate_argnums=0,
    )
    return init, epoch


def run_sharding(trainer: Trainer) -> NamedSharding:
    """The sharding of every per-run array (leading axis: the runs): split over ``RUNS``."""
    return NamedSharding(trainer.mesh, PartitionSpec(RUNS))


def run_inputs(trainer: Trainer) -> tuple[jax.Array, HParams]:
    """``run_keys`` and ``batched_hparams`` of the trainer's config, placed on its mesh for ``batched``'s init.

    Every process computes the same values and places the parts its devices hold.
    """
    sharding = run_sharding(trainer)
    host = jax.device_get((run_keys(trainer.config), batched_hparams(trainer.config)))
    return jax.tree.map(lambda x: jax.make_array_from_callback(x.shape, sharding, lambda index: x[index]), host)


def abstract_state(trainer: Trainer) -> TrainState:
    """Shapes, dtypes and shardings of the vmapped train state of every run (nothing is allocated)."""
    runs = trainer.config.num_runs
    keys = jax.ShapeDtypeStruct((runs, 2), jnp.uint32)
    hparams = jax.tree.map(lambda _: jax.ShapeDtypeStruct((runs,), jnp.float32), trainer.config.hparams)
    shapes = jax.eval_shape(jax.vmap(trainer.init), keys, hparams)
    sharding = run_sharding(trainer)
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), shapes)


def state_bytes(trainer: Trainer) -> dict[str, int]:
    """Bytes of the vmapped train state: ``{"total": ..., "buffer": ..., "per_device": ...}``.

    ``total`` and ``buffer`` count all runs; ``per_device`` is what each device
    holds (its share of the runs; a run split over the ``ENVS`` axis keeps
    its whole state on each of its devices).
    """
    state = abstract_state(trainer)

    def size(tree):
        return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))

    total = size(state)
    return {"total": total, "buffer": size(state.buffer), "per_device": total // trainer.mesh.shape[RUNS]}


def param_counts(trainer: Trainer) -> dict[str, int]:
    """Parameter counts of one run's actor and critic (and their sum)."""
    actor, critic = jax.eval_shape(lambda: networks.init_params(trainer.networks, jax.random.PRNGKey(0)))
    counts = {"actor": networks.param_count(actor), "critic": networks.param_count(critic)}
    return {**counts, "total": counts["actor"] + counts["critic"]}


__all__ = [
    "ENVS",
    "HELDOUT",
    "NONFINITE",
    "OVERFLOW",
    "RUNS",
    "TASK_TOLERANCES",
    "TrainState",
    "Trainer",
    "abstract_state",
    "batched",
    "make_mesh",
    "make_train",
    "param_counts",
    "run_inputs",
    "run_keys",
    "run_sharding",
    "state_bytes",
]
