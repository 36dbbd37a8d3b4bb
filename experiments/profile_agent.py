"""Where a DDPG update's time goes on this machine: XLA's per-operation trace of ``bench_agent``'s scanned
update (the ``full`` measure: actor and critic updates, target update, normaliser update), grouped by the
part of the networks each compiled operation comes from.

    python -m experiments.profile_agent --variants mlp attn_matched_affine --batch 256 --out experiments/results

For every variant (``bench_agent.VARIANTS``): the update is compiled and warmed up as ``bench_agent`` does,
then ``--updates`` updates run under ``jax.profiler.trace`` with XLA's per-operation trace events on
(``--xla_cpu_enable_xprof_traceme``, which this module sets before it imports jax when run as a script). Each event of the trace is a
compiled operation (a fusion, a dot, a copy); its time is summed over the updates and the CPU's worker
threads and divided by the updates. The operation's ``op_name`` (from the compiled HLO's metadata) names
the network and module it comes from, and whether it is the forward pass of a gradient (``jvp(...)``),
the backward pass (``transpose(jvp(...))``) or a forward pass without one (the target networks, the
actor's action for the critic's target). ``OUT/profile_agent_<tag>.json`` holds, per variant, the wall
time per update, the operation time per update (all threads), XLA's FLOPs of one update, and the
operation time per group (``--depth`` path components of the module path kept, the pass in front).
Trace events add a little time to each operation, so the wall time here is not ``bench_agent``'s.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # before jax is imported; an import (a test) leaves the flags alone
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_xprof_traceme=true").strip()

import argparse  # noqa: E402
import collections  # noqa: E402
import dataclasses  # noqa: E402
import glob  # noqa: E402
import gzip  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from experiments import bench_agent  # noqa: E402
from phes_jax import ddpg, networks, report  # noqa: E402

SCAN_PREFIX = "jit(run)/while/body/closed_call/"
# the passes an operation is attributed to, as group names start
STAGES = ("forward (no grad)", "forward (grad)", "backward", "outside the networks")
PASSES = (("transpose(jvp(", STAGES[2]), ("jvp(", STAGES[1]))


def op_names(hlo_text: str) -> dict[str, str]:
    """Compiled operation name -> its ``op_name`` metadata, for every instruction of an HLO module's text."""
    names = {}
    for m in re.finditer(r"\n\s+(?:ROOT )?%(\S+) = [^\n]*?op_name=\"([^\"]+)\"", hlo_text):
        names[m.group(1)] = m.group(2)
    return names


def group(op_name: str, depth: int) -> str:
    """``"pass: module/path"``: the pass an operation belongs to and the first ``depth`` parts of its module path.

    Example: ``jit(run)/while/body/closed_call/transpose(jvp(AttentionActor))/fusion/block_0/ff_in/dot_general``
    with depth 3 is ``"backward: AttentionActor/fusion/block_0"``; operations outside the networks (losses,
    optimiser, target update) are ``"outside the networks: ..."``.
    """
    m = re.fullmatch(r"(transpose\(jvp\(|jvp\()?([^/]*?)\)*((?:/.*)?)", op_name.removeprefix(SCAN_PREFIX))
    parts = (m.group(2) + m.group(3)).split("/")
    # Flax modules are named by their classes (capitalised); other scopes are the losses, optimiser and targets.
    stage = dict(PASSES).get(m.group(1), STAGES[0] if parts[0][:1].isupper() else STAGES[3])
    kept = parts[:-1][:depth] or parts
    return f"{stage}: {'/'.join(kept)}"


def trace_op_times(trace_dir: str) -> dict[str, float]:
    """Compiled operation name -> total microseconds in the perfetto trace that ``jax.profiler.trace`` wrote."""
    path = glob.glob(os.path.join(trace_dir, "**", "*perfetto_trace.json.gz"), recursive=True)
    if not path:
        raise FileNotFoundError(f"no perfetto trace under {trace_dir}")
    events = json.load(gzip.open(path[0]))
    events = events["traceEvents"] if isinstance(events, dict) else events
    total = collections.defaultdict(float)
    for e in events:
        if e.get("ph") == "X":
            total[e["name"]] += e["dur"]
    return total


def profile(name: str, batch: int, updates: int, depth: int, env) -> dict:
    """One variant's update profiled: see the module docstring."""
    sizes = dict(obs_size=env.observation_size, goal_size=env.goal_size, action_size=env.action_size)
    config = bench_agent.variants({**sizes, "obs_tokens": env.obs_tokens}, (name,))[name]
    nets = networks.make_networks(config, obs_tokens=env.obs_tokens, **sizes)
    agent = ddpg.make_agent(ddpg.DDPGConfig(), nets, **sizes)
    timed = bench_agent.compile_update(agent, jax.jit(agent.init), batch, updates, True, sizes)
    for _ in range(3):
        timed.once(updates)
    names = op_names(timed.compiled.as_text())
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            timed.once(updates)
        traced_ms = timed.times.pop()
        times = trace_op_times(trace_dir)
    groups = collections.defaultdict(float)
    for op, us in times.items():
        if op in names:
            groups[group(names[op], depth)] += us / updates / 1e3
    op_ms = sum(groups.values())
    return {
        "network": dataclasses.asdict(config),
        "ms_per_update_untraced": float(np.median(timed.times)),
        "ms_per_update_traced": traced_ms,
        "op_ms_per_update": op_ms,
        "mflop_per_update": timed.flops / 1e6,
        "ms_per_update_by_group": dict(sorted(groups.items(), key=lambda kv: -kv[1])),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for profile_agent_<tag>.json")
    p.add_argument("--variants", nargs="+", choices=list(bench_agent.VARIANTS), default=["mlp", "attn_matched_affine"])
    p.add_argument("--batch", type=int, default=256, help="batch size (default 256)")
    p.add_argument("--updates", type=int, default=50, help="updates per traced scan (default 50)")
    p.add_argument("--depth", type=int, default=4, help="module path parts kept in a group (default 4)")
    p.add_argument("--env", default="FetchPush", help="env whose sizes and obs_tokens are used")
    p.add_argument("--tag", default="cpu", help="suffix of the file name (the machine)")
    args = p.parse_args(argv)
    if args.batch < 1 or args.updates < 1 or args.depth < 1:
        p.error("--batch, --updates and --depth must be positive")
    env = envs.make(args.env)
    result = {
        "benchmark": "profile_agent",
        "device_kind": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        "host": report.host(),
        "load_before": os.getloadavg(),
        "env": args.env,
        "batch": args.batch,
        "updates": args.updates,
        "variants": {},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"profile_agent_{args.tag}.json"
    for name in args.variants:
        r = profile(name, args.batch, args.updates, args.depth, env)
        result["variants"][name] = r
        print(
            f"{name}: {r['ms_per_update_untraced']:.2f} ms per update ({r['ms_per_update_traced']:.2f} traced), "
            f"operations {r['op_ms_per_update']:.2f} ms on all threads, {r['mflop_per_update']:.0f} MFLOP"
        )
        for g, ms in list(r["ms_per_update_by_group"].items())[:12]:
            print(f"  {ms:7.3f} ms  {g}")
        result["load_after"] = os.getloadavg()
        path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
