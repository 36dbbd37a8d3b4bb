"""DDPG update cost of the concat MLP and the cross-attention variants, side by side.

One process, FetchPush sizes and token layout (from the env). For every network
variant and batch size it times, inside one jitted ``lax.scan`` over distinct
batches (as in training), with compilation excluded and reported separately:

* ``update``: ``agent.update`` (input clipping/normalisation, target actor and
  critic forward, critic and actor gradients, both Adam steps);
* ``full``: ``update`` + ``update_target`` (polyak) + ``update_normalizer`` every
  step (training does the last two once per cycle of 40 updates, so this is
  an upper bound).

Per-update time is the median over repeats of (scan time / steps), the variants
of a batch size and measure timed in turn, one scan each per round; beside it,
the FLOPs of one update by XLA's cost analysis and the time per FLOP against
the MLP's at the same batch and measure (``per_flop_ratio_to_mlp``). The file
records the host and the load average before and after. Variants:

* ``mlp``: baselines 3 x 256 concat MLPs;
* ``attn``: cross-attention, default widths (embed 64, 4 heads, ff 128, head 3 x 256);
* ``attn_matched``: same attention, head width chosen to match the MLPs' parameter count;
* ``attn_matched_fold``: as ``attn_matched`` with the goal keys/values computed
  directly from the goal coordinates (``fold_goal_projection``);
* ``attn_matched_affine``: as ``attn_matched`` with the attention's per-sample products
  as 2-D matmuls with parameter-only matrices (``attention_impl="affine"``);
* ``attn_matched_affine_flatten`` / ``attn_matched_affine_query``: as ``attn_matched_affine`` with the
  state tokens concatenated (``pooling="flatten"``) or pooled by a learned query (``"query"``), each with
  its own size-matched head (the attention-design screen's ``flatten`` and ``query-pool``);
* ``attn_matched_goaltok``: as ``attn_matched`` plus a whole-goal token (4 goal tokens);
* ``attn_matched_bcast``: as ``attn_matched`` with the attention contractions as
  fused elementwise products and sums instead of batched matmuls (``attention_impl``);
* ``attn_e32_matched``: embed 32, ff 64, size-matched head.

Order: ``full`` and ``update`` at batch 4096 for every variant, then ``full``
at 256, 1024 and 8192; the JSON is rewritten after every run, so a run cut
short keeps what it measured. ``--variants`` / ``--batches`` select a subset.
``--small`` (a CPU check of the script) times ``full`` only, at batch 64, for
one variant per code path (``SMALL_VARIANTS``).

    python -m experiments.bench_agent --out experiments/results   # GPU
    python -m experiments.bench_agent --small --out /tmp          # CPU check
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from functools import partial
from pathlib import Path
from typing import Any, Callable

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax

import envs
from phes_jax import ddpg, networks, report
from phes_jax.types import Transition

ATTENTION = networks.NetworkConfig(kind="attention")


def _matched(**changes):
    return lambda sizes: networks.size_matched(dataclasses.replace(ATTENTION, **changes), **sizes)


# name -> (env sizes and obs_tokens -> NetworkConfig)
VARIANTS = {
    "mlp": lambda sizes: networks.NetworkConfig(),
    "attn_matched": _matched(),
    "attn": lambda sizes: ATTENTION,
    "attn_matched_fold": _matched(fold_goal_projection=True),
    "attn_matched_bcast": _matched(attention_impl="broadcast"),
    "attn_matched_affine": _matched(attention_impl="affine"),
    "attn_matched_affine_flatten": _matched(attention_impl="affine", pooling="flatten"),
    "attn_matched_affine_query": _matched(attention_impl="affine", pooling="query"),
    "attn_e32_matched": _matched(embed_dim=32, ff_dim=64),
    "attn_matched_goaltok": _matched(goal_tokens="coordinates+goal"),
}
# --small keeps one variant per code path (the others compile the same code at other sizes).
SMALL_VARIANTS = (
    "mlp", "attn_matched", "attn_matched_fold", "attn_matched_bcast", "attn_matched_affine", "attn_matched_affine_query"
)


def variants(sizes: dict, names: tuple[str, ...]) -> dict[str, networks.NetworkConfig]:
    """The network configs named ``names`` (keys of ``VARIANTS``)."""
    return {name: VARIANTS[name](sizes) for name in names}


def random_batches(seed: int, steps: int, batch: int, sizes: dict) -> Transition:
    """``steps`` distinct batches ``[steps, batch, ...]`` with Fetch-like scales (numpy: no compiles)."""
    rng = np.random.default_rng(seed)
    o, g, a = sizes["obs_size"], sizes["goal_size"], sizes["action_size"]
    shape = (steps, batch)

    def normal(*dims):
        return jnp.asarray(rng.normal(size=shape + dims), jnp.float32)

    return Transition(
        obs=normal(o),
        ag=normal(g),
        goal=normal(g),
        action=jnp.asarray(rng.uniform(-1.0, 1.0, size=shape + (a,)), jnp.float32),
        reward=-jnp.asarray(rng.random(shape) < 0.8, jnp.float32),
        next_obs=normal(o),
        next_ag=normal(g),
        weight=jnp.ones(shape),
    )


@dataclasses.dataclass
class Timed:
    """One variant's compiled scan of updates at one batch size, and what it measured so far."""

    compiled: Callable
    state: Any
    batches: Transition
    compile_s: float
    flops: float
    times: list[float] = dataclasses.field(default_factory=list)

    def once(self, steps: int) -> None:
        """Runs the scan once (its state is donated and carried on) and records ms per update."""
        t0 = time.perf_counter()
        self.state, out = self.compiled(self.state, self.batches)
        jax.block_until_ready((self.state, out))
        self.times.append((time.perf_counter() - t0) / steps * 1e3)
        if not np.isfinite(np.asarray(out)).all():
            raise FloatingPointError(f"non-finite loss in the benchmark at batch {self.batches.obs.shape[1]}")

    def result(self) -> dict:
        return {
            "compile_s": self.compile_s,
            "ms_per_update": float(np.median(self.times)),
            "ms_repeats": self.times,
            "mflop_per_update": self.flops / 1e6,
        }


def compile_update(agent: ddpg.Agent, init: Callable, batch: int, steps: int, full: bool, sizes: dict) -> Timed:
    """``steps`` scanned updates at ``batch`` compiled and run once (the warm-up), with XLA's FLOPs of one update.

    ``init`` is the jitted ``agent.init``; the state it makes is donated from call to call.
    """

    def step(state, b):
        state, metrics, td_abs = agent.update(state, b)
        if full:
            state = agent.update_normalizer(agent.update_target(state), b)
        return state, td_abs.mean() + metrics["train/critic_loss"]

    @partial(jax.jit, donate_argnums=0)
    def run(state, batches):
        state, out = jax.lax.scan(step, state, batches)
        return state, out

    state = init(jax.random.key(0, impl="rbg"), ddpg.DDPGHParams())
    batches = random_batches(1, steps, batch, sizes)
    t0 = time.perf_counter()
    compiled = run.lower(state, batches).compile()
    compile_s = time.perf_counter() - t0
    # XLA's cost analysis counts a loop's body once: the FLOPs of one update come from one step, compiled alone.
    one = jax.jit(step).lower(state, jax.tree.map(lambda x: x[0], batches)).compile().cost_analysis()
    flops = float((one[0] if isinstance(one, list) else one)["flops"])
    timed = Timed(compiled, state, batches, compile_s, flops)
    timed.once(steps)
    timed.times.clear()
    return timed


def time_side_by_side(timed: dict[str, Timed], steps: int, repeats: int) -> dict[str, dict]:
    """Times the variants in turn, one scan each per round, ``repeats`` rounds: a change of the machine's load
    during the measurement then falls on every variant alike."""
    for _ in range(repeats):
        for t in timed.values():
            t.once(steps)
    return {name: t.result() for name, t in timed.items()}


def plan(small: bool, batches: tuple[int, ...] | None) -> list[tuple[int, str]]:
    """``(batch, measure)`` runs in order: the target batch 4096 first (``full``, then ``update``),
    then ``full`` at the other batches, so a run cut short keeps the headline numbers."""
    if small:
        return [(b, "full") for b in batches or (64,)]
    batches = batches or (4096, 256, 1024, 8192)
    return [(batches[0], "full"), (batches[0], "update")] + [(b, "full") for b in batches[1:]]


def table(result: dict) -> str:
    """The printed summary: ms per update and the ratio to the MLP at the same batch and measure."""
    rows = {(r["variant"], r["batch"], r["measure"]): r for r in result["results"]}
    lines = [
        f"{result['device_kind']} ({result['platform']}), jax {result['jax']}, {result['env']}, ms per update; "
        "time per FLOP (XLA's cost analysis) against the MLP's",
        f"{'variant':28s} {'params':>8s} {'batch':>6s} {'measure':>7s} {'ms':>8s} {'/mlp':>6s} {'MFLOP':>8s} "
        f"{'ms/FLOP /mlp':>12s}",
    ]
    for (name, batch, measure), r in sorted(rows.items(), key=lambda kv: (kv[0][2], kv[0][1])):
        mlp = rows.get(("mlp", batch, measure))
        ratio = f"{r['ms_per_update'] / mlp['ms_per_update']:6.2f}" if mlp else f"{'-':>6s}"
        per_flop = f"{per_flop_ratio(r, mlp):12.2f}" if mlp else f"{'-':>12s}"
        params = result["variants"][name]["params"]["total"]
        lines.append(
            f"{name:28s} {params:8d} {batch:6d} {measure:>7s} {r['ms_per_update']:8.3f} {ratio} "
            f"{r['mflop_per_update']:8.1f} {per_flop}"
        )
    return "\n".join(lines)


def per_flop_ratio(row: dict, mlp: dict) -> float:
    """A result row's time per FLOP over the MLP row's (same batch and measure)."""
    return (row["ms_per_update"] / row["mflop_per_update"]) / (mlp["ms_per_update"] / mlp["mflop_per_update"])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--small",
        action="store_true",
        help=f"CPU-sized check: batch 64, few steps, 'full' only, variants {', '.join(SMALL_VARIANTS)}",
    )
    p.add_argument("--out", type=Path, required=True, help="folder for bench_agent.json (bench_agent_small.json)")
    p.add_argument("--env", default="FetchPush", help="env whose sizes and obs_tokens are used")
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), help="subset of the variants (default: all)")
    p.add_argument("--batches", nargs="+", type=int, help="batch sizes, the first one also timed as 'update'")
    args = p.parse_args(argv)

    small = args.small
    steps, repeats = (3, 3) if small else (50, 10)
    runs = plan(small, tuple(args.batches) if args.batches else None)
    names = tuple(args.variants) if args.variants else (SMALL_VARIANTS if small else tuple(VARIANTS))
    env = envs.make(args.env)
    sizes = dict(obs_size=env.observation_size, goal_size=env.goal_size, action_size=env.action_size)
    configs = variants({**sizes, "obs_tokens": env.obs_tokens}, names)

    result = {
        "benchmark": "bench_agent",
        "device_kind": jax.devices()[0].device_kind,
        "platform": jax.devices()[0].platform,
        "jax": jax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "python": platform.python_version(),
        "host": report.host(),
        "load_before": os.getloadavg(),
        "small": small,
        "env": args.env,
        "sizes": sizes,
        "steps_per_call": steps,
        "repeats": repeats,
        "plan": runs,
        "variants": {},
        "results": [],
    }
    agents = {}
    for name, config in configs.items():
        nets = networks.make_networks(config, obs_tokens=env.obs_tokens, **sizes)
        agent = ddpg.make_agent(ddpg.DDPGConfig(), nets, **sizes)
        # Initialised with rbg keys: their initialisers compile much faster than threefry's on the CPU.
        agents[name] = (agent, jax.jit(agent.init))
        actor, critic = jax.eval_shape(lambda: networks.init_params(nets, jax.random.key(0)))
        counts = {"actor": networks.param_count(actor), "critic": networks.param_count(critic)}
        counts["total"] = counts["actor"] + counts["critic"]
        result["variants"][name] = {"network": dataclasses.asdict(config), "params": counts}

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / ("bench_agent_small.json" if small else "bench_agent.json")
    for batch, measure in runs:
        timed = {
            name: compile_update(agent, init, batch, steps, measure == "full", sizes)
            for name, (agent, init) in agents.items()
        }
        for name, r in time_side_by_side(timed, steps, repeats).items():
            result["results"].append({"variant": name, "batch": batch, "measure": measure, **r})
            print(
                f"{name:28s} batch {batch:5d} {measure:6s} {r['ms_per_update']:8.3f} ms "
                f"(compile {r['compile_s']:.1f} s)",
                flush=True,
            )
        del timed
        path.write_text(json.dumps(result, indent=2))  # after every batch: a cut-short run keeps its numbers

    ms = {(r["variant"], r["batch"], r["measure"]): r["ms_per_update"] for r in result["results"]}
    result["ratio_to_mlp"] = {
        f"{v}/{b}/{m}": ms[(v, b, m)] / ms[("mlp", b, m)] for (v, b, m) in ms if v != "mlp" and ("mlp", b, m) in ms
    }
    rows = {(r["variant"], r["batch"], r["measure"]): r for r in result["results"]}
    result["per_flop_ratio_to_mlp"] = {
        f"{v}/{b}/{m}": per_flop_ratio(r, rows[("mlp", b, m)])
        for (v, b, m), r in rows.items()
        if v != "mlp" and ("mlp", b, m) in rows
    }
    result["load_after"] = os.getloadavg()
    path.write_text(json.dumps(result, indent=2))
    print("\n" + table(result))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
