"""Env-step throughput of the MJX Fetch tasks, physics presets, and the original on the CPU.

One process: for each task and batch size, compile time and env steps/s of
``jax.vmap(env.step)`` scanned over random actions (an env step = one 0.04 s
control step); for FetchPush, the physics presets side by side, each with its
fidelity numbers (``envs.fetch.fidelity``) so a faster preset is only
recommended with the deviations it costs; and the original gymnasium-robotics
env's steps/s on this machine's CPU cores (one core, all cores), run by
``experiments/reference/bench_original.py`` in the side environment.

    python -m experiments.bench_envs --out experiments/results \
        --original-python .venv-ref/bin/python
    python -m experiments.bench_envs --small --out /tmp   # CPU check
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.fetch import fidelity

TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")
# Physics presets: overrides of the original's options, measured side by side on FetchPush.
PRESETS = {
    "default": {},
    "iter4": {"iterations": 4, "ls_iterations": 8},
    "iter10": {"iterations": 10, "ls_iterations": 10},
    "elliptic": {"cone": "elliptic"},
    "sub10_iter10": {"n_substeps": 10, "timestep": 0.004, "iterations": 10, "ls_iterations": 10},
    "sub5_iter5_nofloor": {
        "n_substeps": 5,
        "timestep": 0.008,
        "iterations": 5,
        "ls_iterations": 5,
        "floor_contact": False,
    },
}
BOUNDS = {"grip_max": 5e-3, "finger_max": 2e-3, "object_final": 2e-2}


def device_name() -> str:
    """The accelerator's name as JAX reports it."""
    return jax.devices()[0].device_kind


def time_steps(env, batch: int, n_steps: int, repeats: int) -> dict:
    """Compile time and median env steps/s of ``n_steps`` vmapped steps over ``batch`` envs."""

    @partial(jax.jit, donate_argnums=0)
    def run(state, rng):
        def body(carry, _):
            s, key = carry
            key, sub = jax.random.split(key)
            a = jax.random.uniform(sub, (batch, env.action_size), minval=-1.0, maxval=1.0)
            return (jax.vmap(env.step)(s, a), key), ()

        (state, _), _ = jax.lax.scan(body, (state, rng), None, length=n_steps)
        return state

    reset = jax.jit(jax.vmap(env.reset))
    state = reset(jax.random.split(jax.random.PRNGKey(0), batch))
    t0 = time.perf_counter()
    compiled = run.lower(state, jax.random.PRNGKey(1)).compile()
    compile_s = time.perf_counter() - t0
    state = compiled(state, jax.random.PRNGKey(1))
    jax.block_until_ready(state)
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        state = compiled(state, jax.random.PRNGKey(2 + r))
        jax.block_until_ready(state)
        times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    diverged = float(np.asarray(state.metrics["diverged"]).sum())
    return {
        "batch": batch,
        "compile_s": compile_s,
        "median_s": med,
        "steps_per_s": batch * n_steps / med,
        "diverged_in_last_step": diverged,
    }


def stage_profile(env, batch: int, repeats: int) -> dict:
    """Milliseconds per substep of each stage of ``physics.substep`` over ``batch`` envs.

    Each stage is jitted and vmapped on its own and fed the previous stage's
    output, from states after one random env step (the arm moving, contacts
    present where the task has them). The stages' sum is close to one substep.
    """
    from mujoco import mjx

    from envs.fetch import physics

    m = env.sys
    stages = {
        "position: kinematics, collision, constraint rows": mjx.fwd_position,
        "velocity, weld term, actuation, smooth acceleration": lambda m, d: mjx.fwd_acceleration(
            m, mjx.fwd_actuation(m, physics.correct_reference(m, mjx.fwd_velocity(m, d)))
        ),
        "constraint solver": mjx.solve,
        "integrator (Euler, implicit damping)": mjx.euler,
    }
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    state = jax.jit(jax.vmap(env.reset))(keys)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (batch, env.action_size), minval=-1.0, maxval=1.0)
    data = jax.jit(jax.vmap(env.step))(state, actions).pipeline_state
    out = {"batch": batch, "iterations": env.config.iterations, "ls_iterations": env.config.ls_iterations, "ms": {}}
    for name, fn in stages.items():
        with jax.default_matmul_precision(env.config.matmul_precision):
            run = jax.jit(jax.vmap(partial(fn, m)))
            nxt = jax.block_until_ready(run(data))
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(run(data))
                times.append(time.perf_counter() - t0)
        out["ms"][name] = float(np.median(times) * 1e3)
        data = nxt
    total = sum(out["ms"].values())
    out["share"] = {k: v / total for k, v in out["ms"].items()}
    return out


def preset_fidelity(overrides: dict) -> dict:
    """FetchPush deviations from the original under a physics preset, and whether the bounds hold."""
    env = envs.make("FetchPush", **overrides)
    arrays, meta = fidelity.load_reference()
    t0 = time.perf_counter()
    dev = fidelity.compare(env, arrays, fidelity.run_task(env, arrays, meta, n_random=8))
    worst = {k: max(d.get(k, 0.0) for d in dev.values()) for k in ("grip_max", "finger_max")}
    worst["object_final"] = dev["push"]["object_final"]
    return {
        "deviations": dev,
        "worst": worst,
        "passes": all(worst[k] <= b for k, b in BOUNDS.items()),
        "seconds": time.perf_counter() - t0,
    }


def original_speed(python: str, seconds: float, tasks: list[str]) -> dict:
    """Runs the original's benchmark in the side environment and returns its JSON."""
    script = Path(__file__).parent / "reference" / "bench_original.py"
    out = subprocess.run(
        [python, str(script), "--seconds", str(seconds), "--tasks", *tasks], capture_output=True, text=True
    )
    if out.returncode != 0:
        raise RuntimeError(f"{script.name} exited {out.returncode}; its stderr ends:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--small", action="store_true", help="CPU-sized check: tiny batches, FetchReach/FetchPush")
    p.add_argument("--out", type=Path, required=True, help="folder for bench_envs.json")
    p.add_argument("--original-python", help="python of the side env with gymnasium-robotics 1.4.2")
    p.add_argument("--original-seconds", type=float, default=10.0)
    p.add_argument(
        "--original-tasks", nargs="+", choices=TASKS, help="tasks of the original to time (default: those timed in MJX)"
    )
    p.add_argument("--tasks", nargs="+", choices=TASKS, help="tasks to time (default: all; --small: Reach, Push)")
    p.add_argument("--batches", nargs="+", type=int, help="batch sizes (default 256 1024 4096 16384; --small: 4)")
    p.add_argument("--steps", type=int, default=20, help="env steps per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls (median reported)")
    p.add_argument("--presets", nargs="*", choices=sorted(PRESETS), help="FetchPush presets to time (default: all)")
    p.add_argument(
        "--profile", nargs="*", choices=sorted(PRESETS), default=[],
        help="FetchPush presets whose substep stages are timed apart at the last batch size",
    )
    args = p.parse_args(argv)
    if args.original_python and not Path(args.original_python).exists():
        p.error(f"--original-python {args.original_python} does not exist (make reference-venv builds it)")

    small = args.small
    tasks = args.tasks or (("FetchReach", "FetchPush") if small else TASKS)
    batches = args.batches or ((4,) if small else (256, 1024, 4096, 16384))
    presets = PRESETS if args.presets is None else {k: PRESETS[k] for k in args.presets}
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "_x64" if jax.config.jax_enable_x64 else ""
    path = args.out / f"bench_envs{suffix}.json"
    n_steps, repeats = (2, 2) if small else (args.steps, args.repeats)
    result = {
        "device": device_name(),
        "jax": jax.__version__,
        "host_cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "n_steps_per_call": n_steps,
        "x64": bool(jax.config.jax_enable_x64),
        "tasks": {},
        "presets": {},
    }
    if args.original_python:  # first: a time limit that cuts the MJX timings short still keeps it
        original_tasks = list(args.original_tasks or tasks)
        result["original"] = original_speed(args.original_python, 2.0 if small else args.original_seconds, original_tasks)
        path.write_text(json.dumps(result, indent=2))
    for task in tasks:
        env = envs.make(task)
        result["tasks"][task] = []
        for b in batches:
            result["tasks"][task].append(time_steps(env, b, n_steps, repeats))
            path.write_text(json.dumps(result, indent=2))
        print(task, [f"{r['steps_per_s']:.0f}" for r in result["tasks"][task]], flush=True)
    if presets:
        best_batch = batches[-1]
        for name, overrides in presets.items():
            entry = {"overrides": overrides}
            entry["speed"] = time_steps(envs.make("FetchPush", **overrides), best_batch, n_steps, repeats)
            if not small:
                entry["fidelity"] = preset_fidelity(overrides)
            result["presets"][name] = entry
            path.write_text(json.dumps(result, indent=2))
            print("preset", name, f"{entry['speed']['steps_per_s']:.0f}", entry.get("fidelity", {}).get("worst"), flush=True)
    for name in args.profile:
        result.setdefault("profile", {})[name] = stage_profile(
            envs.make("FetchPush", **PRESETS[name]), batches[-1], repeats
        )
        path.write_text(json.dumps(result, indent=2))
        print("profile", name, {k: f"{v:.2f} ms" for k, v in result["profile"][name]["ms"].items()}, flush=True)
    if args.original_python:
        orig = result["original"]
        for task in [t for t in tasks if t in orig]:
            best = max(r["steps_per_s"] for r in result["tasks"][task])
            o = orig.get(task, {})
            result["tasks"][task + "_ratio"] = {
                "best_mjx_steps_per_s": best,
                "vs_original_single_core": best / o["single_core_sps"] if o.get("single_core_sps") else None,
                "vs_original_all_cores": best / o["vector_sps"] if o.get("vector_sps") else None,
            }

    path.write_text(json.dumps(result, indent=2))
    print(f"\nwrote {path}  ({result['device']}, jax {result['jax']})")
    print(f"{'task':<20}" + "".join(f"{b:>12}" for b in batches) + "   compile_s")
    for task in tasks:
        rows = result["tasks"][task]
        print(f"{task:<20}" + "".join(f"{r['steps_per_s']:>12.0f}" for r in rows) + f"   {rows[0]['compile_s']:.1f}")
    for name, entry in result["presets"].items():
        fid = entry.get("fidelity")
        tag = "" if fid is None else ("  fidelity ok" if fid["passes"] else "  FAILS fidelity") + f" {fid['worst']}"
        print(f"preset {name:<22}{entry['speed']['steps_per_s']:>12.0f}{tag}")
    if "original" in result:
        for name, o in result["original"].items():
            if isinstance(o, dict) and "single_core_sps" in o:
                print(f"{name:<20} original: 1 core {o['single_core_sps']:.0f} sps, all cores {o.get('vector_sps') or float('nan'):.0f} sps")
        for task in [t for t in tasks if t in result["original"]]:
            r = result["tasks"][task + "_ratio"]
            print(f"{task:<20} original 1 core x{r['vs_original_single_core'] or float('nan'):.0f}, all cores x{r['vs_original_all_cores'] or float('nan'):.0f}")


if __name__ == "__main__":
    sys.exit(main())
