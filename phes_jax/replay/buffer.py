"""``make_buffer``: uniform HER replay and PHES prioritized replay over relabelled transitions.

Both kinds store whole episodes in an on-device ring (``storage``).

``"her"`` samples episodes and steps uniformly and relabels the goal at
sample time with probability ``1 - 1/(1+k)`` (OpenAI baselines' sampler).

``"phes"`` relabels at insertion: every stored step ``(e, t)`` keeps its
original goal (slot ``j = 0``) and ``k`` hindsight goals drawn with the
strategy (slots ``j = 1..k``), i.e. ``k + 1`` prioritized transitions, leaf
``(e * T + t) * (k + 1) + j`` of a sum tree (``sampler``). Sampling draws leaf
``i`` with ``P(i) = p_i / sum p``, ``p_i = (|delta_i| + eps) ** alpha``, and
returns the importance weight ``w_i = (N P(i)) ** -beta / max_j w_j =
(p_min / p_i) ** beta`` (``p_min``: smallest positive stored priority, the
transition with the largest weight; ``N`` cancels), with
``beta = beta0 + (1 - beta0) * progress``. With ``alpha = 0`` every stored
leaf has priority exactly 1, so sampling is uniform over the same ``k + 1``
transitions per step and all weights are 1.

When priorities are refreshed:

* ``add`` gives the new episodes' leaves their insertion priority (``|TD|``
  of ``priority_fn``, i.e. of the critic at the time of the add, or the
  largest priority seen so far) and overwrites the leaves of the episodes it
  replaces, in the same call;
* ``update_priorities`` writes ``(|TD| + eps) ** alpha`` to the given leaves
  at once; the next ``sample`` draws from the updated tree. Calling
  ``sample`` then ``update_priorities`` once per gradient step is PER
  exactly;
* ``sample_steps`` draws the batches of ``n`` gradient steps in one call from
  the priorities at that moment (for speed: one tree descent instead of ``n``).
  Batch ``j`` is then drawn from priorities that miss the updates of the
  ``j`` steps before it in the same call; feeding the ``[n, B]`` indices and
  TD errors to one ``update_priorities`` afterwards applies every step's
  update, a later step's value winning for a transition drawn twice.

Indices returned by ``sample`` identify leaves until an ``add`` overwrites
their episode, so priorities must be updated before the next ``add``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from phes_jax.replay import her, sampler, storage as storage_lib
from phes_jax.replay.config import ReplayConfig, ReplayConfigError, ReplayHParams
from phes_jax.replay.storage import EpisodeStorage
from phes_jax.types import Episodes, Transition

PriorityFn = Callable[[Transition], jax.Array]


@struct.dataclass
class BufferState:
    """Replay state; one independent copy per seed under ``vmap``.

    Attributes:
      storage: the episode ring.
      hindsight_goal: ``"phes"`` with ``k >= 1``: ``[C, T, k, goal_size]`` stored hindsight goals, else ``None``.
      tree: ``"phes"``: sum tree over the ``C * T * (k + 1)`` transition priorities, else ``None``.
      max_priority: largest priority written so far (``"max"`` insertion), starts at 1.
      hparams: the traced ``ReplayHParams`` as float32 scalars.
    """

    storage: EpisodeStorage
    hindsight_goal: jax.Array | None
    tree: sampler.TreeState | None
    max_priority: jax.Array
    hparams: ReplayHParams


@dataclasses.dataclass(frozen=True)
class Buffer:
    """A replay buffer: static sizes plus pure functions over ``BufferState``.

    Attributes:
      config: the validated ``ReplayConfig``.
      episode_length: ``T``.
      capacity_episodes: episodes held, ``config.capacity // T``.
      layout: ``"phes"``: the sum tree's static layout, else ``None``.
      init: ``init(hparams=ReplayHParams()) -> BufferState``.
      add: ``add(state, episodes, priority_fn=None, rng=None) -> BufferState``.
      sample: ``sample(state, rng, batch_size, progress) -> (Transition [B], indices [B])``.
      sample_steps: ``sample_steps(state, rng, num_steps, batch_size, progress)
        -> (Transition [num_steps, B], indices [num_steps, B])``.
      update_priorities: ``update_priorities(state, indices, td_abs) -> BufferState``.
      relabel: ``relabel(episodes, rng) -> Transition [E * T]``.
      stats: ``stats(state, progress=0.0) -> dict[str, scalar]``.
    """

    config: ReplayConfig
    episode_length: int
    capacity_episodes: int
    layout: sampler.TreeLayout | None
    init: Callable[..., BufferState]
    add: Callable[..., BufferState]
    sample: Callable[..., tuple[Transition, jax.Array]]
    sample_steps: Callable[..., tuple[Transition, jax.Array]]
    update_priorities: Callable[..., BufferState]
    relabel: Callable[..., Transition]
    stats: Callable[..., dict]


def _positive_int(value, name: str) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
        raise ReplayConfigError(f"invalid {name!r}: must be a positive int, got {value!r}")


def _concrete_min(x: jax.Array) -> int | None:
    """``min(x)`` if ``x`` is concrete, ``None`` if it is traced."""
    if isinstance(x, jax.core.Tracer):
        return None
    return int(np.min(np.asarray(x)))


def make_buffer(
    config: ReplayConfig,
    *,
    obs_size: int,
    goal_size: int,
    action_size: int,
    episode_length: int,
    compute_reward: Callable[[jax.Array, jax.Array], jax.Array],
) -> Buffer:
    """Builds the replay buffer described by ``config``.

    Args:
      config: static replay options (validated here).
      obs_size: observation size.
      goal_size: goal size.
      action_size: action size.
      episode_length: ``T``, steps per episode.
      compute_reward: the task's pure, batched ``compute_reward(achieved_goal, goal) -> [B]``.

    Returns:
      A ``Buffer`` of pure, jittable functions (see the module docstring).

    Raises:
      ReplayConfigError: an invalid option, or a capacity below one episode.
    """
    config.validate()
    for value, name in ((obs_size, "obs_size"), (goal_size, "goal_size"), (action_size, "action_size"),
                        (episode_length, "episode_length")):
        _positive_int(value, name)
    horizon = episode_length
    capacity_episodes = config.capacity // horizon
    if capacity_episodes < 1:
        raise ReplayConfigError(
            f"invalid replay option 'capacity': {config.capacity} steps hold no whole episode of "
            f"{horizon} steps; set capacity >= {horizon}"
        )
    capacity_steps = capacity_episodes * horizon
    phes = config.kind == "phes"
    goals_per_step = config.goals_per_step if phes else 1
    layout = sampler.TreeLayout.build(capacity_steps * goals_per_step, config.tree_branching) if phes else None
    relabel_probability = config.relabel_probability

    def priority(hp: ReplayHParams, td_abs: jax.Array) -> jax.Array:
        return jnp.power(jnp.abs(td_abs).astype(jnp.float32) + hp.eps, hp.alpha)

    def init(hparams: ReplayHParams = ReplayHParams()) -> BufferState:
        """An empty buffer.

        Args:
          hparams: traced scalars; validated here when concrete. Under ``vmap``
            they are traced: validate the batched values first
            (``ReplayHParams.validate`` accepts arrays).

        Returns:
          The empty ``BufferState``.
        """
        if hparams.is_concrete():
            hparams.validate()
        hp = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), hparams)
        hindsight = None
        if phes and goals_per_step > 1:
            hindsight = jnp.zeros((capacity_episodes, horizon, goals_per_step - 1, goal_size), jnp.float32)
        return BufferState(
            storage=storage_lib.init(capacity_episodes, horizon, obs_size, goal_size, action_size),
            hindsight_goal=hindsight,
            tree=sampler.init(layout) if phes else None,
            max_priority=jnp.ones((), jnp.float32),
            hparams=hp,
        )

    def check_episodes(episodes: Episodes) -> int:
        n = episodes.obs.shape[0]
        expected = {
            "obs": (n, horizon + 1, obs_size),
            "ag": (n, horizon + 1, goal_size),
            "goal": (n, horizon, goal_size),
            "action": (n, horizon, action_size),
        }
        for name, shape in expected.items():
            got = tuple(getattr(episodes, name).shape)
            if got != shape:
                raise ReplayConfigError(f"Episodes.{name} has shape {got}, the buffer expects {shape}")
        return n

    def add(
        state: BufferState,
        episodes: Episodes,
        priority_fn: PriorityFn | None = None,
        rng: jax.Array | None = None,
    ) -> BufferState:
        """Stores ``E`` episodes, FIFO over episodes.

        Args:
          state: buffer state.
          episodes: ``Episodes`` with leading axis ``E <= capacity_episodes``.
          priority_fn: ``"phes"`` with ``insert_priority="td"`` (required there,
            not called otherwise): maps the ``E * T * (k + 1)`` new relabelled
            transitions (leaf order) to their ``|TD| [E * T * (k + 1)]``.
          rng: ``"phes"`` with a random strategy (``future``, ``episode``,
            ``random``) and ``k >= 1`` (required there, unused otherwise):
            key for drawing the stored hindsight goals.

        Returns:
          The new state.

        Raises:
          ReplayConfigError: wrong episode shapes, more episodes than the
            capacity, or a missing ``priority_fn`` / ``rng`` (at trace time).
        """
        n = check_episodes(episodes)
        if n > capacity_episodes:
            raise ReplayConfigError(
                f"invalid replay option 'capacity': one add of {n} episodes ({n * horizon} steps) exceeds the "
                f"capacity of {capacity_episodes} episodes; set capacity >= {n * horizon}"
            )
        new_storage, slots = storage_lib.write(state.storage, episodes)
        if not phes:
            return state.replace(storage=new_storage)
        hp = state.hparams
        local_e = jnp.broadcast_to(jnp.arange(n)[:, None, None], (n, horizon, goals_per_step))
        local_t = jnp.broadcast_to(jnp.arange(horizon)[None, :, None], (n, horizon, goals_per_step))
        hindsight = state.hindsight_goal
        goals = episodes.goal[:, :, None, :].astype(jnp.float32)
        if goals_per_step > 1:
            if rng is None and config.strategy != "final":
                raise ReplayConfigError(
                    f"add() of a 'phes' buffer with strategy {config.strategy!r} draws hindsight goals: pass rng="
                )
            shape = (n, horizon, goals_per_step - 1)
            drawn = her.hindsight_goals(
                config.strategy,
                rng,
                new_storage.ag,
                jnp.broadcast_to(slots[:, None, None], shape),
                local_t[:, :, 1:],
                new_storage.size,
            )
            hindsight = hindsight.at[slots].set(drawn)
            goals = jnp.concatenate([goals, drawn], axis=2)
        num_new = n * horizon * goals_per_step
        if config.insert_priority == "td":
            if priority_fn is None:
                raise ReplayConfigError(
                    "add() of a 'phes' buffer with insert_priority='td' needs priority_fn (new transitions -> |TD|); "
                    "pass it, or set insert_priority='max'"
                )
            fresh = storage_lib.transitions(
                episodes,
                local_e.reshape(-1),
                local_t.reshape(-1),
                goals.reshape(num_new, goal_size),
                jnp.ones((num_new,), jnp.float32),
                compute_reward,
            )
            td_abs = priority_fn(fresh)
            if tuple(td_abs.shape) != (num_new,):
                raise ReplayConfigError(f"priority_fn must return |TD| of shape ({num_new},), got {td_abs.shape}")
            new_priority = priority(hp, td_abs)
        else:
            new_priority = jnp.full((num_new,), state.max_priority)
        tree = sampler.set_blocks(
            layout, state.tree, slots * (horizon * goals_per_step), new_priority.reshape(n, horizon * goals_per_step)
        )
        return state.replace(
            storage=new_storage,
            hindsight_goal=hindsight,
            tree=tree,
            max_priority=jnp.maximum(state.max_priority, jnp.max(new_priority)),
        )

    def check_batch(state: BufferState, batch_size: int) -> None:
        _positive_int(batch_size, "batch_size")
        per_episode = horizon * goals_per_step
        if batch_size > capacity_episodes * per_episode:
            raise ReplayConfigError(
                f"invalid 'batch_size': {batch_size} exceeds the buffer's capacity of "
                f"{capacity_episodes * per_episode} transitions; lower batch_size or raise capacity"
            )
        stored = _concrete_min(state.storage.size)
        if stored is not None and stored * per_episode < batch_size:
            raise ReplayConfigError(
                f"invalid 'batch_size': {batch_size} exceeds the {stored * per_episode} stored transitions; "
                f"add episodes first"
            )

    def beta(hp: ReplayHParams, progress) -> jax.Array:
        return hp.beta0 + (1.0 - hp.beta0) * jnp.clip(jnp.asarray(progress, jnp.float32), 0.0, 1.0)

    def draw(state: BufferState, rng: jax.Array, shape: tuple[int, ...], progress) -> tuple[Transition, jax.Array]:
        num = math.prod(shape)
        st = state.storage
        if phes:
            leaf, leaf_priority = sampler.sample(layout, state.tree, rng, num)
            step, j = leaf // goals_per_step, leaf % goals_per_step
            e, t = step // horizon, step % horizon
            goal = st.goal[e, t]
            if goals_per_step > 1:
                stored = state.hindsight_goal[e, t, jnp.maximum(j - 1, 0)]
                goal = jnp.where((j == 0)[:, None], goal, stored)
            weight = jnp.power(sampler.min_positive(state.tree) / leaf_priority, beta(state.hparams, progress))
            index = leaf
        else:
            k_step, k_goal = jax.random.split(rng)
            bits = jax.random.bits(k_step, (2, num))
            e = her.uniform_int(bits[0], 0, st.size)
            t = her.uniform_int(bits[1], 0, horizon)
            goal = her.relabel_goals(config.strategy, relabel_probability, k_goal, st.ag, st.goal[e, t], e, t, st.size)
            weight = jnp.ones((num,), jnp.float32)
            index = e * horizon + t
        batch = storage_lib.transitions(st, e, t, goal, weight, compute_reward)
        return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), (batch, index.astype(jnp.int32)))

    def sample(state: BufferState, rng: jax.Array, batch_size: int, progress) -> tuple[Transition, jax.Array]:
        """Draws one batch (with replacement).

        Args:
          state: buffer state holding at least one episode.
          rng: PRNG key.
          batch_size: ``B`` (static), at most the stored transitions (steps for
            ``"her"``, steps times ``k + 1`` for ``"phes"``).
          progress: fraction of training done in ``[0, 1]`` (annealing of beta; clipped).

        Returns:
          ``(Transition [B], indices [B] int32)``; ``Transition.weight`` holds
          the IS weights (ones for ``"her"``), ``indices`` go to
          ``update_priorities``.

        Raises:
          ReplayConfigError: ``batch_size`` not a positive int, above the
            capacity, or above the stored transitions of a concrete state.
        """
        check_batch(state, batch_size)
        return draw(state, rng, (batch_size,), progress)

    def sample_steps(
        state: BufferState, rng: jax.Array, num_steps: int, batch_size: int, progress
    ) -> tuple[Transition, jax.Array]:
        """Draws the batches of ``num_steps`` gradient steps at once from the current priorities.

        Args:
          state: buffer state holding at least one episode.
          rng: PRNG key.
          num_steps: number of batches (static).
          batch_size: ``B`` (static).
          progress: fraction of training done (one beta for all batches).

        Returns:
          ``(Transition [num_steps, B], indices [num_steps, B])``; see the
          module docstring for when priorities are refreshed.
        """
        _positive_int(num_steps, "num_steps")
        check_batch(state, batch_size)
        return draw(state, rng, (num_steps, batch_size), progress)

    def update_priorities(state: BufferState, indices: jax.Array, td_abs: jax.Array) -> BufferState:
        """Sets the priorities of sampled transitions to ``(|TD| + eps) ** alpha`` (identity for ``"her"``).

        Args:
          state: buffer state.
          indices: ``[B]`` from ``sample`` or ``[n, B]`` from ``sample_steps``.
            Within one ``[B]`` batch a duplicated index must carry equal values
            (it does for TD errors: same transition, same critic); across the
            rows of ``[n, B]`` the last row holding an index wins.
          td_abs: ``|TD|``, same shape as ``indices``.

        Returns:
          The new state.
        """
        if not phes:
            return state
        if tuple(indices.shape) != tuple(td_abs.shape):
            raise ReplayConfigError(f"indices {indices.shape} and td_abs {td_abs.shape} must have the same shape")
        index = indices.reshape(-1)
        value = priority(state.hparams, td_abs).reshape(-1)
        if indices.ndim > 1:
            index, value = _last_wins(index, value)
        return state.replace(
            tree=sampler.set_leaves(layout, state.tree, index, value),
            max_priority=jnp.maximum(state.max_priority, jnp.max(value)),
        )

    def relabel(episodes: Episodes, rng: jax.Array) -> Transition:
        """HER-relabels every step of fresh episodes (as baselines feeds its normalizer).

        Args:
          episodes: ``Episodes`` with leading axis ``E``.
          rng: PRNG key.

        Returns:
          ``Transition [E * T]`` in episode-major order, each goal relabelled
          with probability ``1 - 1/(1+k)`` by the strategy (``random`` draws
          from these episodes), weights one.
        """
        n = check_episodes(episodes)
        e = jnp.repeat(jnp.arange(n), horizon)
        t = jnp.tile(jnp.arange(horizon), n)
        goal = her.relabel_goals(
            config.strategy, relabel_probability, rng, episodes.ag, episodes.goal[e, t], e, t, n
        )
        return storage_lib.transitions(episodes, e, t, goal, jnp.ones((n * horizon,), jnp.float32), compute_reward)

    def stats(state: BufferState, progress=0.0) -> dict[str, jax.Array]:
        """Replay metrics (``replay/`` prefix).

        Args:
          state: buffer state.
          progress: fraction of training done (beta for the weight statistics).

        Returns:
          ``replay/size`` (stored steps), ``replay/transitions`` (sampleable
          transitions), ``replay/priority_{mean,min,max}`` over them,
          ``replay/ess`` (effective sample size of the sampling distribution
          as a fraction of the transitions, ``(sum p)^2 / (N sum p^2)``; 1 is
          uniform) and ``replay/is_weight_{min,max,mean}`` (the mean under the
          sampling distribution). ``"her"`` reports priorities and weights of 1.
        """
        size = state.storage.size * horizon
        one = jnp.ones((), jnp.float32)
        if not phes:
            return {
                "replay/size": size,
                "replay/transitions": size,
                "replay/priority_mean": one,
                "replay/priority_min": one,
                "replay/priority_max": one,
                "replay/ess": one,
                "replay/is_weight_min": one,
                "replay/is_weight_max": one,
                "replay/is_weight_mean": one,
            }
        count = size * goals_per_step
        p = sampler.leaves(layout, state.tree)
        written = jnp.arange(layout.num_leaves) < count
        total = sampler.total(state.tree)
        n = jnp.maximum(count, 1).astype(jnp.float32)
        p_min = sampler.min_positive(state.tree)
        p_max = jnp.max(p)
        b = beta(state.hparams, progress)
        weighted = jnp.where(p > 0, jnp.power(p, 1.0 - b), 0.0)
        drawable = total > 0
        safe_total = jnp.where(drawable, total, 1.0)
        return {
            "replay/size": size,
            "replay/transitions": count,
            "replay/priority_mean": total / n,
            "replay/priority_min": jnp.where(count > 0, jnp.min(jnp.where(written, p, jnp.inf)), 0.0),
            "replay/priority_max": p_max,
            "replay/ess": jnp.where(drawable, total**2 / (n * jnp.sum(p * p)), 0.0),
            "replay/is_weight_min": jnp.where(drawable, jnp.power(p_min / p_max, b), 0.0),
            "replay/is_weight_max": jnp.where(drawable, one, 0.0),
            "replay/is_weight_mean": jnp.where(drawable, jnp.power(p_min, b) * jnp.sum(weighted) / safe_total, 0.0),
        }

    return Buffer(
        config=config,
        episode_length=horizon,
        capacity_episodes=capacity_episodes,
        layout=layout,
        init=init,
        add=add,
        sample=sample,
        sample_steps=sample_steps,
        update_priorities=update_priorities,
        relabel=relabel,
        stats=stats,
    )


def _last_wins(index: jax.Array, value: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Gives every copy of a duplicated index the value of its last occurrence.

    Args:
      index: ``[M]`` indices (row-major order of a ``[n, B]`` array).
      value: ``[M]`` values.

    Returns:
      ``(index, value)`` reordered, duplicates carrying equal values.
    """
    order = jnp.argsort(index, stable=True)
    sorted_index, sorted_value = index[order], value[order]
    position = jnp.arange(index.shape[0])
    is_last = jnp.concatenate([sorted_index[1:] != sorted_index[:-1], jnp.ones((1,), bool)])
    run_end = jax.lax.cummin(jnp.where(is_last, position, index.shape[0]), reverse=True)
    return sorted_index, sorted_value[run_end]
