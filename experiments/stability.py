"""Random-action stability of the Fetch tasks at scale: no blow-ups, nothing through the table.

Plays ``--episodes`` fresh random-action episodes per task (uniform actions in
[-1, 1]^4, 50 steps each) in batches of ``--batch`` envs and reduces every
step on the device: env steps the divergence guard had to reset (the physics
went non-finite or past ``max_qvel``), non-finite observations left after it,
steps in which MJX-Warp dropped contacts, the lowest object height over the
table (its top is at 0.4 m; a block resting there has its centre 0.02-0.025 m
above it) and anywhere, and the fingers' range. Writes ``stability.json``
after every batch, so a time limit keeps what was measured.

    python -m experiments.stability --out experiments/results --episodes 262144 --batch 65536
    python -m experiments.stability --out /tmp --episodes 8 --batch 4 --tasks FetchPush   # CPU check
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import envs

TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")
TABLE_TOP = 0.4
# the object's centre over the table, at rest: a block's half-size (0.025) or the puck's half-height (0.02);
# "through the table" is below the top by more than penetration allows
THROUGH_TABLE = TABLE_TOP + 0.015


def batch_stats(env, batch: int):
    """The jitted ``stats(rng) -> dict`` of one batch of ``batch`` random-action episodes."""
    m = env.fm.mj_model
    fingers = env.fm.finger_qpos_adr
    table = m.geom("table0")
    centre, half = m.body("table0").pos[:2], table.size[:2] - 0.03

    def stats(rng):
        k_reset, k_act = jax.random.split(rng)
        states = jax.vmap(env.reset)(jax.random.split(k_reset, batch))

        def body(s, key):
            a = jax.random.uniform(key, (batch, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            obs, d = s.obs["observation"], s.pipeline_state
            out = {
                "diverged": jnp.sum(s.metrics["diverged"]),
                "overflow": jnp.sum(s.metrics["overflow"]),
                "nonfinite": jnp.sum(~(jnp.isfinite(obs).all(-1) & jnp.isfinite(d.qpos).all(-1))),
                "finger_min": jnp.min(d.qpos[:, fingers]),
                "finger_max": jnp.max(d.qpos[:, fingers]),
            }
            if env.config.has_object:
                z = obs[:, 5]
                over = jnp.all(jnp.abs(obs[:, 3:5] - centre) < half, axis=-1)
                out["object_z_min_over_table"] = jnp.min(jnp.where(over, z, jnp.inf))
                out["object_z_min"] = jnp.min(z)
            return s, out

        _, per_step = jax.lax.scan(body, states, jax.random.split(k_act, env.episode_length))
        reduce = {"finger_max": jnp.max}
        return {k: reduce.get(k, jnp.sum if k in ("diverged", "overflow", "nonfinite") else jnp.min)(v)
                for k, v in per_step.items()}

    return jax.jit(stats)


def check(task: str, episodes: int, batch: int, seed: int, save) -> dict:
    """Plays ``episodes`` random episodes of ``task`` in batches; ``save(entry)`` after every batch."""
    env = envs.make(task).sized_for(batch)
    stats = batch_stats(env, batch)
    entry = {"physics": env.physics, "batch": batch, "episodes": 0, "env_steps": 0}
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.PRNGKey(seed), -(-episodes // batch))
    for key in keys:
        got = jax.device_get(stats(key))
        for k, v in got.items():
            v = float(v)
            if k not in entry:
                entry[k] = v
            elif k in ("diverged", "overflow", "nonfinite"):
                entry[k] += v
            else:
                entry[k] = max(entry[k], v) if k == "finger_max" else min(entry[k], v)
        entry["episodes"] += batch
        entry["env_steps"] += batch * env.episode_length
        entry["seconds"] = time.perf_counter() - t0
        entry["through_table"] = bool(env.config.has_object and entry["object_z_min_over_table"] < THROUGH_TABLE)
        save(entry)
    return entry


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for stability.json")
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--episodes", type=int, default=262_144, help="episodes per task")
    p.add_argument("--batch", type=int, default=65_536, help="envs per batch")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.batch < 1:
        p.error("--episodes and --batch must be positive")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "stability.json"
    result = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "tasks": {}}

    for task in args.tasks:
        def save(entry, task=task):
            result["tasks"][task] = entry
            path.write_text(json.dumps(result, indent=2))

        entry = check(task, args.episodes, args.batch, args.seed, save)
        print(task, json.dumps(entry), flush=True)
    print(f"\nwrote {path}")
    print(f"{'task':<20}{'episodes':>10}{'diverged':>10}{'nonfinite':>10}{'overflow':>10}{'z over table':>14}{'fingers mm':>16}")
    for task, e in result["tasks"].items():
        z = f"{e['object_z_min_over_table']:.4f}" if "object_z_min_over_table" in e else "-"
        print(f"{task:<20}{e['episodes']:>10}{e['diverged']:>10.0f}{e['nonfinite']:>10.0f}{e['overflow']:>10.0f}{z:>14}"
              f"{e['finger_min'] * 1e3:>8.1f}/{e['finger_max'] * 1e3:<7.1f}")


if __name__ == "__main__":
    sys.exit(main())
