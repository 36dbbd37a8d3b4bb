"""Scaling over devices: whole-loop training SPS of one fixed run on 1, 2, 4, 8 devices.

One process sees every device; each measurement builds the run's mesh on the
first ``d`` of them (``train.make_mesh``) and drives the trainer exactly as
``phes_jax.run`` does (``train.batched``: one jitted, vmapped epoch per host
call with the state donated), with the compile done ahead of time and
reported apart. The run stays the same at every device count, so the
figures compare the same work:

* ``runs``: ``--seeds`` vmapped seeds (default: the largest device count),
  split over the devices (mesh ``runs=d, envs=1``);
* ``envs``: one seed, its ``num_envs`` training envs and ``eval_episodes``
  test episodes split over the devices (mesh ``runs=1, envs=d``); the
  gradient updates of the seed run on every device alike.

For each device count: env steps per second of all runs over the median of
``--repeats`` epochs after a warm-up epoch, and the scaling efficiency
``sps(d) / (d * sps(1))`` (1.0: linear speed-up).

The JSON (``OUT/bench_scaling_<device kind>_x<devices>[<tag>].json``) is
rewritten after every measurement, so a run cut short keeps what it measured.

    python -m experiments.bench_scaling --out experiments/results               # every GPU of the host
    XLA_FLAGS=--xla_force_host_platform_device_count=8 \\
        python -m experiments.bench_scaling --small --out /tmp                  # CPU check, 8 host devices

(``--small``: PointReach with tiny networks and cheap XLA:CPU code
generation; forced host devices share the CPU cores, so its figures check
that the script runs and say nothing about speed.)
"""

from __future__ import annotations

import argparse
import platform
import re
from pathlib import Path
from typing import Any

import jax

from experiments.bench_train import SMALL, SMALL_COMPILE, Measured, Results, make_config
from phes_jax import config as cfg

PARTS = ("runs", "envs")
DEVICES = (1, 2, 4, 8)


def measure(args, results: Results, part: str, config: cfg.Config, compiler_options: dict) -> None:
    """Times ``config`` on each of ``args.devices`` device counts (the first is 1)."""
    devices = jax.devices()
    for count in args.devices:
        m = Measured(config, compiler_options, devices[:count])
        median, times = m.median_epoch(args.repeats)
        sps = config.num_runs * m.trainer.steps_per_epoch / median
        if count == 1:
            base_sps = sps
        results.add(
            part,
            {
                "exp": args.exp,
                "env": config.env,
                "devices": count,
                "mesh": dict(m.trainer.mesh.shape),
                "seeds": config.seeds,
                "num_envs": config.num_envs,
                "eval_episodes": config.eval_episodes,
                "updates_per_cycle": config.updates_per_cycle,
                "batch_size": config.batch_size,
                "steps_per_epoch_all_runs": config.num_runs * m.trainer.steps_per_epoch,
                "compile_s": m.compile_s,
                "epoch_s_median": median,
                "epoch_s": times,
                "sps": sps,
                "speedup": sps / base_sps,
                "efficiency": sps / (count * base_sps),
            },
        )


def summary_table(data: dict[str, Any]) -> str:
    lines = [f"devices: {data['num_devices']} x {data['device_kind']}  jax {data['jax_version']}"]
    lines.append(f"{'part':<5} {'devices':>7} {'mesh':>14} {'compile s':>10} {'epoch s':>9} {'SPS':>10} {'eff.':>6}")
    for part in PARTS:
        for r in data[part]:
            mesh = f"{r['mesh']['runs']}x{r['mesh']['envs']}"
            lines.append(
                f"{part:<5} {r['devices']:>7} {mesh:>14} {r['compile_s']:>10.1f} {r['epoch_s_median']:>9.3f} "
                f"{r['sps']:>10.0f} {r['efficiency']:>6.2f}"
            )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    p.add_argument("--small", action="store_true", help="CPU-sized check (PointReach, tiny networks)")
    p.add_argument("--out", default="experiments/results", help="folder for the JSON")
    p.add_argument("--tag", default="", help="suffix of the JSON file name")
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated subset of {','.join(PARTS)}")
    p.add_argument("--devices", default=None, help="device counts (default: those of 1,2,4,8 available)")
    p.add_argument("--exp", default="E0", help="experiment preset (default E0)")
    p.add_argument("--env", default=None, help="task (default FetchPush; --small: PointReach)")
    p.add_argument("--seeds", type=int, default=None, help="seeds of the runs part (default: the most devices)")
    p.add_argument("--num-envs", type=int, default=None, help="envs of each run (default: the preset's; --small: 8)")
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help="test episodes per epoch (default: the preset's, rounded up to a multiple of the most devices)",
    )
    p.add_argument("--repeats", type=int, default=None, help="timed epochs per device count (default 3; --small: 2)")
    args = p.parse_args()
    available = jax.device_count()
    try:
        counts = [int(x) for x in args.devices.split(",")] if args.devices else [n for n in DEVICES if n <= available]
    except ValueError:
        p.error(f"--devices {args.devices!r}: expected comma-separated integers")
    if 1 not in counts or any(n < 1 or n > available for n in counts):
        p.error(f"--devices {counts}: each count must be between 1 and the {available} available, and 1 among them")
    args.devices = sorted(set(counts))
    args.repeats = args.repeats or (2 if args.small else 3)
    parts = args.parts.split(",")
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        p.error(f"--parts: unknown {unknown}; choose from {','.join(PARTS)}")
    base = {**SMALL, "num_envs": 8} if args.small else {}
    base["env"] = args.env or ("PointReach" if args.small else "FetchPush")
    if args.num_envs:
        base["num_envs"] = args.num_envs
    most = max(args.devices)
    base["eval_episodes"] = args.eval_episodes or -(-make_config(args.exp, base).eval_episodes // most) * most
    configs = {
        "runs": make_config(args.exp, {**base, "seeds": args.seeds or most}),
        "envs": make_config(args.exp, {**base, "seeds": 1}),
    }
    for part in parts:
        for count in args.devices:
            try:
                configs[part].validate_devices(count)
            except cfg.ConfigError as e:
                p.error(f"{part} on {count} devices: {e}")
    compiler_options = SMALL_COMPILE if args.small else {}
    device = jax.devices()[0]
    name = re.sub(r"[^\w]+", "_", device.device_kind).strip("_")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    header = {
        "benchmark": "bench_scaling",
        "device_kind": device.device_kind,
        "platform": device.platform,
        "num_devices": available,
        "jax_version": jax.__version__,
        "python": platform.python_version(),
        "small": args.small,
        "compiler_options": compiler_options,
        "args": {k: v for k, v in vars(args).items()},
    }
    results = Results(out / f"bench_scaling_{name}_x{available}{args.tag}.json", header, PARTS)
    for part in parts:
        measure(args, results, part, configs[part], compiler_options)
    print(summary_table(results.data))
    print(f"written {results.path}")


if __name__ == "__main__":
    main()
