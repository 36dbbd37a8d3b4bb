"""Replay costs: add, sample and priority update of uniform HER and PHES, every sampler side by side.

One process, FetchPush sizes (obs 25, goal 3, action 4, T = 50), PHES with
``future`` k = 4 (5 prioritized transitions per stored step). For every
capacity (stored steps) and batch size it times, inside one jitted
``lax.scan`` per measurement (as in training; compilation excluded and
reported separately), the median over repeats of (scan time / steps):

Full buffer (``phes_jax.replay``; ``phes/b`` is PHES with sum-tree fan-out b):

* ``her/sample``: uniform HER sample (goals relabelled at sample time);
* ``phes/b/sample``: prioritized sample with IS weights;
* ``phes/b/update``: priority update of B random leaves;
* ``phes/b/sample+update``: sample, then update the drawn leaves with a |TD|
  computed from the batch: exact PER, priorities refreshed every step;
* ``phes/b/cycle``: ``sample_steps`` of a cycle's n = 40 batches (8 with
  ``--small``) at once plus one ``update_priorities`` of the ``[n, B]``
  indices, per gradient step;
* ``ddpg/update``: one ``phes_jax.ddpg`` update of the 3 x 256 MLP actor and
  critic (both Adam steps) at the same batch;
* ``train/her``, ``train/phes``, ``train/phes/cycle``: one whole gradient
  step (sample + DDPG update + priority update with the update's |TD|; PHES
  with the default fan-out);
* ``add/her``, ``add/phes/max``, ``add/phes/td``: one add of E episodes
  (``td``: insertion priorities from the critic's ``td_error`` on the
  E x T x 5 new transitions);
* ``loop``: an empty scan step (the per-step floor of the measurement).

Priority samplers alone, on the same leaves (draw B indices with IS weights;
write B priorities):

* ``sampler/flat``: cumsum + searchsorted over the flat float32 array (O(N) per
  draw; one float32 uniform cannot address more than 2^23 leaves, so at these
  sizes its distribution is coarser than PER's);
* ``sampler/tree/b``: the b-ary sum tree of ``phes_jax.replay.sampler``
  (b = 2 is the binary sum tree).

flashbax is not a candidate: it is not a dependency, and its prioritised
buffer holds raw transitions, not the k + 1 relabelled transitions per step.

The JSON is rewritten after every capacity and batch, so a run cut short keeps
what it measured; ``--capacities / --batches / --branchings / --tag`` split a
run over several calls.

    python -m experiments.bench_replay --out experiments/results   # GPU
    python -m experiments.bench_replay --small --out /tmp          # CPU check (< 1 min)
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.base import Token
from phes_jax import ddpg, networks, replay
from phes_jax.replay import sampler
from phes_jax.types import Episodes, Transition

K = 4
TARGET_DDPG_FRACTION = 0.10  # PHES sample + update <= 10% of one DDPG step
TARGET_UNIFORM_RATIO = 2.0  # ... and <= 2x the uniform sampler
PROGRESS = 0.5


class Bench:
    """Times jitted scans and records one row per measurement."""

    def __init__(self, repeats: int):
        self.repeats, self.rows = repeats, []

    def run(self, name: str, body, const, carry, keys, *, capacity: int, batch: int, per: int) -> None:
        """Times ``lax.scan`` of ``carry = body(const, carry, key)`` over ``keys``.

        The scan runs on a copy of ``carry`` (donated from call to call, as the
        training state is). Records the median call time divided by ``per``
        (gradient steps, or adds, per call).
        """

        @partial(jax.jit, donate_argnums=1)
        def scan(const, carry, keys):
            return jax.lax.scan(lambda c, k: (body(const, c, k), None), carry, keys)[0]

        carry = jax.tree.map(jnp.copy, carry)
        t0 = time.perf_counter()
        compiled = scan.lower(const, carry, keys).compile()
        compile_s = time.perf_counter() - t0
        carry = jax.block_until_ready(compiled(const, carry, keys))
        times = []
        for _ in range(self.repeats):
            t0 = time.perf_counter()
            carry = jax.block_until_ready(compiled(const, carry, keys))
            times.append(time.perf_counter() - t0)
        us = float(np.median(times)) / per * 1e6
        self.rows.append({"capacity": capacity, "batch": batch, "name": name, "us": us, "per_call": per,
                          "compile_s": compile_s, "call_s": times})
        unit = "step" if batch else "add"
        print(f"cap {capacity:>9,d} batch {batch:5d} {name:26s} {us:10.1f} us/{unit} (compile {compile_s:.1f} s)",
              flush=True)


def checksum(tree) -> jax.Array:
    """Reads every element of a pytree (keeps XLA from dropping any gathered field)."""
    return sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(tree))


def synthetic_episodes(seed: jax.Array, n: int, sizes: dict, horizon: int) -> Episodes:
    """``n`` varied episodes from a cheap hash of the indices (no PRNG: compiles fast on CPU)."""

    def field(shape, offset):
        x = jnp.arange(np.prod(shape), dtype=jnp.float32).reshape(shape)
        return jnp.sin(0.7548 * x + 12.9898 * (seed + offset))

    o, g, a = sizes["obs_size"], sizes["goal_size"], sizes["action_size"]
    return Episodes(
        obs=field((n, horizon + 1, o), 0.0),
        ag=0.1 * field((n, horizon + 1, g), 1.0),
        goal=0.1 * field((n, horizon, g), 2.0),
        action=field((n, horizon, a), 3.0),
    )


@partial(jax.jit, static_argnums=1)
def first_transitions(st, batch: int) -> Transition:
    """The first ``batch`` stored steps as a batch (their goals as stored; a fixed DDPG input)."""
    e, t = jnp.divmod(jnp.arange(batch), st.goal.shape[1])
    return Transition(
        obs=st.obs[e, t], ag=st.ag[e, t], goal=st.goal[e, t], action=st.action[e, t],
        reward=-jnp.ones(batch), next_obs=st.obs[e, t + 1], next_ag=st.ag[e, t + 1], weight=jnp.ones(batch),
    )


def pseudo_td(tr) -> jax.Array:
    """A cheap |TD| stand-in that depends on the batch (keeps the sample -> update dependency)."""
    return jnp.abs(tr.obs[..., 0] + tr.reward) + 0.01


def fill(buf: replay.Buffer, sizes: dict, chunk: int) -> replay.BufferState:
    """A full buffer of random episodes (PHES: leaves with varied priorities)."""

    @jax.jit
    def run(state, keys):
        def add(s, k):
            seed = jax.random.uniform(k)
            return buf.add(s, synthetic_episodes(seed, chunk, sizes, buf.episode_length), pseudo_td, k), None

        return jax.lax.scan(add, state, keys)[0]

    keys = jax.random.split(jax.random.key(0), buf.capacity_episodes // chunk)
    return jax.block_until_ready(run(jax.jit(buf.init)(replay.ReplayHParams()), keys))


def build_tree(layout: sampler.TreeLayout, leaves: jax.Array) -> sampler.TreeState:
    """A sum tree of ``layout`` holding ``leaves``."""
    return jax.jit(lambda lv: sampler.set_blocks(layout, sampler.init(layout), jnp.zeros(1, jnp.int32), lv[None]))(leaves)


def flat_sample(leaves: jax.Array, rng: jax.Array, num: int, beta: float):
    """cumsum + searchsorted draw of ``num`` leaves, with the tree's guards and IS weights."""
    prefix = jnp.cumsum(leaves)
    idx = jnp.searchsorted(prefix, jax.random.uniform(rng, (num,)) * prefix[-1], side="right")
    idx = jnp.minimum(idx, leaves.shape[0] - 1 - jnp.argmax(leaves[::-1] > 0))
    p_min = jnp.min(jnp.where(leaves > 0, leaves, jnp.inf))
    return idx, jnp.power(p_min / leaves[idx], beta)


def tree_sample(layout: sampler.TreeLayout, tree: sampler.TreeState, rng: jax.Array, num: int, beta: float):
    """Sum-tree draw of ``num`` leaves with IS weights."""
    idx, p = sampler.sample(layout, tree, rng, num)
    return idx, jnp.power(sampler.min_positive(tree) / p, beta)


def bench_samplers(bench: Bench, leaves: jax.Array, branchings, keys, capacity: int, batch: int) -> None:
    """Priority samplers alone on the same leaves: draw B indices with weights; write B priorities."""
    n = leaves.shape[0]
    at = dict(capacity=capacity, batch=batch, per=len(keys))

    def draw(fn):
        def body(data, acc, k):
            idx, w = fn(data, k)
            return acc + jnp.sum(w) + jnp.sum(idx)

        return body

    def write(fn):
        def body(_, data, k):
            k_i, k_p = jax.random.split(k)
            return fn(data, jax.random.randint(k_i, (batch,), 0, n), jax.random.uniform(k_p, (batch,)) + 0.01)

        return body

    zero = jnp.zeros((), jnp.float32)
    bench.run("sampler/flat/sample", draw(lambda lv, k: flat_sample(lv, k, batch, 0.7)), leaves, zero, keys, **at)
    bench.run("sampler/flat/update", write(lambda lv, i, v: lv.at[i].set(v)), (), leaves, keys, **at)
    for b in branchings:
        layout = sampler.TreeLayout.build(n, b)
        tree = build_tree(layout, leaves)
        sample = draw(lambda t, k, layout=layout: tree_sample(layout, t, k, batch, 0.7))
        bench.run(f"sampler/tree/{b}/sample", sample, tree, zero, keys, **at)
        bench.run(f"sampler/tree/{b}/update", write(partial(sampler.set_leaves, layout)), (), tree, keys, **at)


def bench_buffers(
    bench, agent, her_buf, phes_bufs, her_state, phes_state, trees, keys, cycle_steps, train_branching, capacity, batch
):
    """Uniform HER, PHES per fan-out, the DDPG step, and whole gradient steps (PHES with ``train_branching``)."""
    at = dict(capacity=capacity, batch=batch, per=len(keys))
    cycle_keys = keys[: len(keys) // cycle_steps]
    zero = jnp.zeros((), jnp.float32)
    bench.run("loop", lambda _, acc, k: acc + jax.random.uniform(k), (), zero, keys, **at)

    def sample_body(buf):
        def body(state, acc, k):
            return acc + checksum(buf.sample(state, k, batch, PROGRESS))

        return body

    bench.run("her/sample", sample_body(her_buf), her_state, zero, keys, **at)
    agent_state = jax.jit(agent.init)(jax.random.key(2), ddpg.DDPGHParams())
    fixed = first_transitions(her_state.storage, batch)
    bench.run("ddpg/update", lambda b, a, k: agent.update(a, b)[0], fixed, agent_state, keys, **at)

    def train_her(state, a, k):
        return agent.update(a, her_buf.sample(state, k, batch, PROGRESS)[0])[0]

    bench.run("train/her", train_her, her_state, agent_state, keys, **at)

    # PHES bodies carry (tree, max_priority); the stored data is a constant shared by every fan-out.
    base = phes_state.replace(tree=None)
    for b, buf in phes_bufs.items():

        def state_of(base, carry):
            return base.replace(tree=carry[0], max_priority=carry[1])

        def carry_of(state):
            return state.tree, state.max_priority

        def update(base, carry, k, buf=buf):
            k_i, k_p = jax.random.split(k)
            idx = jax.random.randint(k_i, (batch,), 0, buf.layout.num_leaves)
            return carry_of(buf.update_priorities(state_of(base, carry), idx, jax.random.uniform(k_p, (batch,))))

        def sample_update(base, carry, k, buf=buf):
            s = state_of(base, carry)
            tr, idx = buf.sample(s, k, batch, PROGRESS)
            return carry_of(buf.update_priorities(s, idx, pseudo_td(tr)))

        def cycle(base, carry, k, buf=buf):
            s = state_of(base, carry)
            tr, idx = buf.sample_steps(s, k, cycle_steps, batch, PROGRESS)
            return carry_of(buf.update_priorities(s, idx, pseudo_td(tr)))

        def train(base, carry, k, buf=buf):
            a, tree_carry = carry
            s = state_of(base, tree_carry)
            tr, idx = buf.sample(s, k, batch, PROGRESS)
            a, _, td_abs = agent.update(a, tr)
            return a, carry_of(buf.update_priorities(s, idx, td_abs))

        def train_cycle(base, carry, k, buf=buf):
            a, tree_carry = carry
            s = state_of(base, tree_carry)
            trs, idx = buf.sample_steps(s, k, cycle_steps, batch, PROGRESS)

            def step(a, tr):
                a, _, td_abs = agent.update(a, tr)
                return a, td_abs

            a, td_abs = jax.lax.scan(step, a, trs)
            return a, carry_of(buf.update_priorities(s, idx, td_abs))

        tree_carry = (trees[b], phes_state.max_priority)
        bench.run(f"phes/{b}/sample", sample_body(buf), phes_state.replace(tree=trees[b]), zero, keys, **at)
        bench.run(f"phes/{b}/update", update, base, tree_carry, keys, **at)
        bench.run(f"phes/{b}/sample+update", sample_update, base, tree_carry, keys, **at)
        bench.run(f"phes/{b}/cycle", cycle, base, tree_carry, cycle_keys, **at)
        if b == train_branching:
            bench.run("train/phes", train, base, (agent_state, tree_carry), keys, **at)
            bench.run("train/phes/cycle", train_cycle, base, (agent_state, tree_carry), cycle_keys, **at)


def ints(text: str) -> tuple[int, ...]:
    return tuple(int(float(x)) for x in text.split(","))


def summarize(rows: list[dict], capacities, batches, branchings) -> list[dict]:
    """PHES costs against the targets, for every measured capacity, batch and fan-out."""
    us = {(r["capacity"], r["batch"], r["name"]): r["us"] for r in rows}
    targets = []
    for capacity in capacities:
        for batch in batches:
            if (capacity, batch, "ddpg/update") not in us:
                continue
            for b in branchings:
                for variant, train in (("sample+update", "train/phes"), ("cycle", "train/phes/cycle")):
                    phes = us[(capacity, batch, f"phes/{b}/{variant}")]
                    train_phes = us.get((capacity, batch, train)) if b == branchings[0] else None
                    targets.append({
                        "capacity": capacity, "batch": batch, "branching": b, "variant": variant, "us": phes,
                        "fraction_of_ddpg": phes / us[(capacity, batch, "ddpg/update")],
                        "ratio_to_uniform": phes / us[(capacity, batch, "her/sample")],
                        "train_step_overhead": None if train_phes is None
                        else train_phes / us[(capacity, batch, "train/her")] - 1.0,
                    })
    return targets


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="CPU-sized check: one small capacity and batch, few steps")
    p.add_argument("--out", type=Path, required=True, help="folder for bench_replay[_TAG].json (_small with --small)")
    p.add_argument("--env", help="env whose sizes and compute_reward are used (FetchPush; --small: PointReach)")
    p.add_argument("--capacities", type=ints, help="stored steps, comma-separated (default 1e5,1e6,5e6)")
    p.add_argument("--batches", type=ints, help="batch sizes, comma-separated (default 256,4096)")
    p.add_argument("--branchings", type=ints, help="sum-tree fan-outs, comma-separated (default 2,32,128,256,512)")
    p.add_argument("--tag", help="suffix of the output file name (for runs split over several calls)")
    args = p.parse_args(argv)
    start = time.perf_counter()

    small = args.small
    default_b = replay.ReplayConfig().tree_branching
    capacities = args.capacities or ((20_000,) if small else (100_000, 1_000_000, 5_000_000))
    batches = args.batches or ((256,) if small else (256, 4096))
    # The default fan-out first: its fill provides the leaves of every tree, and it runs the whole gradient steps.
    branchings = tuple(dict.fromkeys((default_b,) + (args.branchings or (() if small else (2, 32, 128, 256, 512)))))
    cycle_steps = 8 if small else 40  # gradient steps per cycle (baselines: 40)
    steps, repeats = (cycle_steps, 2) if small else (4 * cycle_steps, 7)
    add_episodes, adds_per_call = (8, 4) if small else (64, 10)
    env_name = args.env or ("PointReach" if small else "FetchPush")
    env = envs.make(env_name)
    horizon = env.episode_length
    sizes = dict(obs_size=env.observation_size, goal_size=env.goal_size, action_size=env.action_size)
    nets = networks.make_networks(networks.NetworkConfig(), obs_tokens=(Token("obs", 0, sizes["obs_size"]),), **sizes)
    agent = ddpg.make_agent(ddpg.DDPGConfig(), nets, **sizes)

    def make(kind: str, capacity: int, branching: int = default_b, insert: str = "td") -> replay.Buffer:
        cfg = replay.ReplayConfig(kind=kind, k=K, capacity=capacity, insert_priority=insert, tree_branching=branching)
        return replay.make_buffer(cfg, episode_length=horizon, compute_reward=env.compute_reward, **sizes)

    name = "bench_replay" + ("_small" if small else "") + (f"_{args.tag}" if args.tag else "")
    path = args.out / f"{name}.json"
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "bench_replay",
        "device_kind": jax.devices()[0].device_kind,
        "platform": jax.devices()[0].platform,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "small": small,
        "env": env_name,
        "sizes": {**sizes, "episode_length": horizon, "k": K},
        "capacities": capacities,
        "batches": batches,
        "branchings": branchings,
        "default_branching": default_b,
        "steps_per_call": steps,
        "repeats": repeats,
        "updates_per_cycle": cycle_steps,
        "add_episodes": add_episodes,
        "targets_definition": {
            "fraction_of_ddpg": f"PHES us / ddpg/update us, target <= {TARGET_DDPG_FRACTION}",
            "ratio_to_uniform": f"PHES us / her/sample us, target <= {TARGET_UNIFORM_RATIO}",
            "train_step_overhead": "train/phes(/cycle) / train/her - 1: a whole gradient step, default fan-out",
        },
    }
    bench = Bench(repeats)

    def write() -> None:
        result.update(wall_s=time.perf_counter() - start, results=bench.rows,
                      targets=summarize(bench.rows, capacities, batches, branchings))
        path.write_text(json.dumps(result, indent=2))

    for capacity in capacities:
        her_buf = make("her", capacity)
        phes_bufs = {b: make("phes", capacity, b) for b in branchings}
        chunk = min(1000, her_buf.capacity_episodes)
        her_state = fill(her_buf, sizes, chunk)
        phes_state = fill(phes_bufs[default_b], sizes, chunk)
        leaves = sampler.leaves(phes_bufs[default_b].layout, phes_state.tree)
        trees = {b: build_tree(buf.layout, leaves) for b, buf in phes_bufs.items()}
        for batch in batches:
            keys = jax.random.split(jax.random.key(1), steps)
            bench_buffers(
                bench, agent, her_buf, phes_bufs, her_state, phes_state, trees, keys, cycle_steps, default_b,
                capacity, batch,
            )
            bench_samplers(bench, leaves, branchings, keys, capacity, batch)
            write()

        agent_state = jax.jit(agent.init)(jax.random.key(2), ddpg.DDPGHParams())
        add_keys = jax.random.split(jax.random.key(4), adds_per_call)
        episodes = synthetic_episodes(0.5, add_episodes, sizes, horizon)
        phes_filled = phes_state.replace(tree=trees[default_b])
        for add_name, buf, priority_fn, state in (
            ("add/her", her_buf, None, her_state),
            ("add/phes/max", make("phes", capacity, insert="max"), None, phes_filled),
            ("add/phes/td", phes_bufs[default_b], lambda tr: agent.td_error(agent_state, tr), phes_filled),
        ):
            body = lambda ep, s, k, buf=buf, fn=priority_fn: buf.add(s, ep, fn, k)
            bench.run(add_name, body, episodes, state, add_keys, capacity=capacity, batch=0, per=adds_per_call)
        del her_state, phes_state, phes_filled, trees, leaves
        write()

    us = {(r["capacity"], r["batch"], r["name"]): r["us"] for r in bench.rows}
    print(f"\n{result['device_kind']} ({result['platform']}), jax {result['jax']}, {env_name} sizes, "
          f"us per gradient step (adds: us per add of {add_episodes} episodes)")
    names = list(dict.fromkeys(r["name"] for r in bench.rows))
    for capacity in capacities:
        cols = list(batches) + [0]
        print(f"\ncapacity {capacity:,d}  " + "".join(f"{'B=' + str(b) if b else 'add':>10s}" for b in cols))
        for row_name in names:
            cells = [us.get((capacity, b, row_name)) for b in cols]
            print(f"  {row_name:26s}" + "".join(f"{c:10.1f}" if c is not None else f"{'':10s}" for c in cells))
    print(f"\ntargets: PHES <= {TARGET_DDPG_FRACTION:.0%} of a DDPG step and <= {TARGET_UNIFORM_RATIO:.0f}x uniform")
    print(f"{'capacity':>10s} {'batch':>6s} {'b':>4s} {'variant':>14s} {'us':>9s} {'/ddpg':>7s} {'/uniform':>9s} "
          f"{'step overhead':>14s}")
    for t in result["targets"]:
        overhead = "" if t["train_step_overhead"] is None else f"{t['train_step_overhead']:.1%}"
        print(f"{t['capacity']:>10,d} {t['batch']:6d} {t['branching']:4d} {t['variant']:>14s} {t['us']:9.1f} "
              f"{t['fraction_of_ddpg']:7.2f} {t['ratio_to_uniform']:9.2f} {overhead:>14s}")
    print(f"wrote {path} ({result['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
