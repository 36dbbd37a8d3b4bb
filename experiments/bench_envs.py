"""Env-step throughput of the Fetch tasks on each physics, physics presets, and the original on the CPU.

For each task and batch size: compile time, env steps/s of ``jax.vmap(env.step)``
scanned over random actions (an env step = one 0.04 s control step) and device
memory; for FetchPush, the physics presets side by side, each with its
fidelity numbers (``envs.fetch.fidelity``) so a faster preset is only
recommended with the deviations it costs; and the original gymnasium-robotics
env's steps/s on this machine's CPU cores (one core, all cores), run by
``experiments/reference/bench_original.py`` in the side environment.

``--impls c warp jax`` times each physics implementation in a process of its own
(one after the other, on the same device) and writes them side by side in
``bench_envs.json`` under ``"impls"``, with each one's best steps/s over the
others'; ``--impl`` times one in this process.
A task may carry env overrides: ``FetchSlide+puck=prism``.

    python -m experiments.bench_envs --out experiments/results --impls warp jax \
        --original-python .venv-ref/bin/python
    python -m experiments.bench_envs --small --out /tmp   # CPU check
    python -m experiments.bench_envs --out /tmp/cpu --impls c warp jax --batches 1 16 64 256 \
        --jax-batches 1 16 --presets --original-python .venv-ref/bin/python   # a CPU machine
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import jax
import numpy as np

import envs
from envs.fetch import fidelity
from experiments.fidelity import parse_overrides
from phes_jax import report

TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")
IMPLS = ("c", "warp", "jax")
# Physics presets: overrides of the original's options, measured side by side on FetchPush.
PRESETS = {
    "default": {},
    "iter4": {"iterations": 4, "ls_iterations": 8},
    "iter10": {"iterations": 10, "ls_iterations": 10},
    "elliptic": {"cone": "elliptic"},
    "fixed_base": {"base": "fixed"},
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


def parse_task(spec: str) -> tuple[str, dict]:
    """``"FetchSlide+puck=prism"`` -> ``("FetchSlide", {"puck": "prism"})``."""
    task, *items = spec.split("+")
    if task not in TASKS:
        raise SystemExit(f"unknown task {task!r} in {spec!r}; tasks: {TASKS}")
    return task, parse_overrides(items)


def memory() -> dict:
    """Device memory in use and at its peak (bytes; XLA's allocator, plus Warp's own pool on a CUDA GPU)."""
    stats = jax.devices()[0].memory_stats() or {}
    out = {k: int(stats[k]) for k in ("bytes_in_use", "peak_bytes_in_use") if k in stats}
    if jax.devices()[0].platform == "gpu":
        try:
            import warp

            out["warp_pool_peak_bytes"] = int(warp.get_mempool_used_mem_high("cuda:0"))
        except (ImportError, RuntimeError):
            pass
    return out


def time_steps(env, batch: int, n_steps: int, repeats: int) -> dict:
    """Compile time, median env steps/s and device memory of ``n_steps`` vmapped steps over ``batch`` envs."""
    env = env.sized_for(batch)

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
    overflow = float(np.asarray(state.metrics["overflow"]).sum())
    return {
        "batch": batch,
        "compile_s": compile_s,
        "median_s": med,
        "steps_per_s": batch * n_steps / med,
        "diverged_in_last_step": diverged,
        "overflow_in_last_step": overflow,
        "memory": memory(),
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
    p.add_argument("--tasks", nargs="+", help="tasks to time, TASK or TASK+key=value (default: all; --small: Reach, Push)")
    p.add_argument("--batches", nargs="+", type=int, help="batch sizes (default 256 1024 4096 16384; --small: 4)")
    p.add_argument("--jax-batches", nargs="+", type=int, help="with --impls: MJX-JAX's batch sizes (default --batches)")
    p.add_argument("--steps", type=int, default=20, help="env steps per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls (median reported)")
    p.add_argument("--presets", nargs="*", choices=sorted(PRESETS), help="FetchPush presets to time (default: all)")
    p.add_argument(
        "--profile", nargs="*", choices=sorted(PRESETS), default=[],
        help="FetchPush presets whose substep stages are timed apart at the last batch size (MJX-JAX)",
    )
    p.add_argument("--impl", choices=("auto", *IMPLS), default="auto", help="physics implementation timed here")
    p.add_argument("--impls", nargs="+", choices=IMPLS, help="time each in a process of its own, side by side")
    args = p.parse_args(argv)
    if args.original_python and not Path(args.original_python).exists():
        p.error(f"--original-python {args.original_python} does not exist (make reference-venv builds it)")
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "_x64" if jax.config.jax_enable_x64 else ""
    path = args.out / f"bench_envs{suffix}.json"
    tasks = args.tasks or (("FetchReach", "FetchPush") if args.small else TASKS)
    for spec in tasks:
        parse_task(spec)
    result = {
        "device": device_name(),
        "jax": jax.__version__,
        "host_cpu": report.host()["cpu"],
        "cpu_count": os.cpu_count(),
        "x64": bool(jax.config.jax_enable_x64),
    }
    if args.original_python:  # first: a time limit that cuts the MJX timings short still keeps it
        original_tasks = list(args.original_tasks or [parse_task(t)[0] for t in tasks])
        result["original"] = original_speed(args.original_python, 2.0 if args.small else args.original_seconds, original_tasks)
        path.write_text(json.dumps(result, indent=2))
    if args.impls:
        result["impls"] = {}
        for impl in args.impls:
            result["impls"][impl] = run_child(argv or sys.argv[1:], impl, args)
            path.write_text(json.dumps(result, indent=2))
    else:
        result["impls"] = {args.impl: measure(args, tasks, args.batches, path, result)}
    add_ratios(result)
    path.write_text(json.dumps(result, indent=2))
    print_table(result, path)


def run_child(argv: list[str], impl: str, args: argparse.Namespace) -> dict:
    """Runs this benchmark for ``impl`` in a new process; returns what it measured (also if it failed part way)."""
    drop = {"--impls", "--original-python", "--original-seconds", "--original-tasks", "--out", "--jax-batches"}
    keep, skipping = [], False
    for a in argv:
        if a.startswith("--"):
            skipping = a in drop
        if not skipping:
            keep.append(a)
    out = args.out / f"impl-{impl}"
    cmd = [sys.executable, "-m", "experiments.bench_envs", *keep, "--impl", impl, "--out", str(out)]
    if impl == "jax" and args.jax_batches:
        cmd += ["--batches", *map(str, args.jax_batches)]
    print("$", " ".join(cmd), flush=True)
    code = subprocess.run(cmd).returncode
    child = out / "bench_envs.json"
    data = json.loads(child.read_text())["impls"][impl] if child.is_file() else {}
    if code:
        data["exit_code"] = code
    return data


def measure(args: argparse.Namespace, tasks: list[str], batches: list[int] | None, path: Path, result: dict) -> dict:
    """Times ``tasks`` (and presets, profiles) on this process's implementation; rewrites ``path`` as it goes."""
    small = args.small
    batches = batches or ((4,) if small else (256, 1024, 4096, 16384))
    presets = PRESETS if args.presets is None else {k: PRESETS[k] for k in args.presets}
    n_steps, repeats = (2, 2) if small else (args.steps, args.repeats)
    impl = envs.make("FetchReach", impl=args.impl).config.impl
    if args.profile and impl != "jax":
        raise SystemExit("--profile times MJX-JAX's substep stages; run it with --impl jax")
    mine = {"physics": envs.make("FetchReach", impl=impl).physics, "n_steps_per_call": n_steps, "tasks": {}, "presets": {}}
    result.setdefault("impls", {})[args.impl] = mine

    def save():
        path.write_text(json.dumps(result, indent=2))

    for spec in tasks:
        task, overrides = parse_task(spec)
        env = envs.make(task, impl=impl, **overrides)
        mine["tasks"][spec] = []
        for b in batches:
            mine["tasks"][spec].append(time_steps(env, b, n_steps, repeats))
            save()
        print(impl, spec, [f"{r['steps_per_s']:.0f}" for r in mine["tasks"][spec]], flush=True)
    for name, overrides in presets.items():
        entry = {"overrides": overrides}
        entry["speed"] = time_steps(envs.make("FetchPush", impl=impl, **overrides), batches[-1], n_steps, repeats)
        if not small:
            entry["fidelity"] = preset_fidelity({"impl": impl, **overrides})
        mine["presets"][name] = entry
        save()
        print("preset", name, f"{entry['speed']['steps_per_s']:.0f}", entry.get("fidelity", {}).get("worst"), flush=True)
    for name in args.profile:
        mine.setdefault("profile", {})[name] = stage_profile(
            envs.make("FetchPush", impl=impl, **PRESETS[name]), batches[-1], repeats
        )
        save()
        print("profile", name, {k: f"{v:.2f} ms" for k, v in mine["profile"][name]["ms"].items()}, flush=True)
    return mine


def add_ratios(result: dict) -> None:
    """Each task's best env steps/s against the original's (one core, all cores) and between the implementations."""
    orig = result.get("original", {})
    best = {
        impl: {spec: max(r["steps_per_s"] for r in rows) for spec, rows in m.get("tasks", {}).items() if rows}
        for impl, m in result["impls"].items()
    }
    ratios = {}
    for impl, tasks in best.items():
        for spec, sps in tasks.items():
            o = orig.get(parse_task(spec)[0], {})
            ratios.setdefault(spec, {})[impl] = {
                "best_steps_per_s": sps,
                "vs_original_single_core": sps / o["single_core_sps"] if o.get("single_core_sps") else None,
                "vs_original_all_cores": sps / o["vector_sps"] if o.get("vector_sps") else None,
            }
    for spec, by_impl in ratios.items():
        for i, a in enumerate(IMPLS):
            for b in IMPLS[i + 1 :]:
                if {a, b} <= set(by_impl):
                    by_impl[f"{a}_over_{b}_best"] = by_impl[a]["best_steps_per_s"] / by_impl[b]["best_steps_per_s"]
    result["ratios"] = ratios


def print_table(result: dict, path: Path) -> None:
    print(f"\nwrote {path}  ({result['device']}, jax {result['jax']})")
    for impl, m in result["impls"].items():
        for spec, rows in m.get("tasks", {}).items():
            cells = "".join(f"{r['batch']:>8}:{r['steps_per_s']:>9.0f}" for r in rows)
            mem = max((r["memory"].get("peak_bytes_in_use", 0) for r in rows), default=0) / 2**30
            compile_s = max((r["compile_s"] for r in rows), default=float("nan"))
            print(f"{impl:<5} {spec:<24}{cells}   compile <= {compile_s:.1f} s, peak {mem:.2f} GiB")
        for name, entry in m.get("presets", {}).items():
            fid = entry.get("fidelity")
            tag = "" if fid is None else ("  fidelity ok" if fid["passes"] else "  FAILS fidelity") + f" {fid['worst']}"
            print(f"{impl:<5} preset {name:<22}{entry['speed']['steps_per_s']:>12.0f}{tag}")
    for name, o in result.get("original", {}).items():
        if isinstance(o, dict) and "single_core_sps" in o:
            print(f"{name:<20} original: 1 core {o['single_core_sps']:.0f} sps, all cores {o.get('vector_sps') or float('nan'):.0f} sps")
    for spec, by_impl in result.get("ratios", {}).items():
        for key, ratio in by_impl.items():
            if key.endswith("_best"):
                a, _, b = key[: -len("_best")].partition("_over_")
                print(f"{spec:<24} {a} / {b} best: x{ratio:.1f}")


if __name__ == "__main__":
    sys.exit(main())
