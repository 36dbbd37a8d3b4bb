"""Env steps per second of the original gymnasium-robotics Fetch environments.

Runs in the side venv (mujoco 3.11.0, gymnasium-robotics 1.4.2) and is called
as a subprocess by ``experiments/bench_envs.py``; prints one JSON object to
stdout (warnings go to stderr):

    {"FetchPush": {"single_core_sps": ..., "vector_sps": ..., "num_envs": ...},
     ..., "cpu": {...}, "mujoco": "3.11.0", ...}

Per task it measures, after a warm-up that is excluded from the timing:
- ``single_core_sps``: one env in a plain Python loop with uniform random
  actions, reset every 50 steps (the TimeLimit truncation), for ``--seconds``;
- ``vector_sps``: ``gymnasium.vector.AsyncVectorEnv`` with ``--num-envs``
  worker processes (default: ``os.cpu_count()``), same-step autoreset, so
  every call steps all envs; env steps/s = num_envs * calls / seconds.
``--num-envs 0`` measures the single-core figure only.

Usage:
    python experiments/reference/bench_original.py --seconds 10 --tasks FetchPush FetchReach
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np

ENV_IDS = {
    "FetchReach": "FetchReach-v4",
    "FetchPush": "FetchPush-v4",
    "FetchSlide": "FetchSlide-v4",
    "FetchPickAndPlace": "FetchPickAndPlace-v4",
}
WARMUP_STEPS = 100


def single_core_sps(env_id: str, seconds: float, seed: int) -> dict:
    """Steps/s of one env in a plain loop with random actions and resets."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)

    def run(n_max, t_max):
        steps, start = 0, time.perf_counter()
        while steps < n_max and time.perf_counter() - start < t_max:
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, 4).astype(np.float32))
            steps += 1
            if terminated or truncated:
                env.reset()
        return steps, time.perf_counter() - start

    run(WARMUP_STEPS, float("inf"))
    steps, elapsed = run(float("inf"), seconds)
    env.close()
    return {"single_core_sps": steps / elapsed, "single_core_steps": steps, "single_core_seconds": elapsed}


def vector_sps(env_id: str, seconds: float, num_envs: int, seed: int) -> dict:
    """Steps/s of AsyncVectorEnv with num_envs worker processes."""
    envs = gym.vector.AsyncVectorEnv(
        [lambda: gym.make(env_id) for _ in range(num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)

    def run(n_max, t_max):
        calls, start = 0, time.perf_counter()
        while calls < n_max and time.perf_counter() - start < t_max:
            envs.step(rng.uniform(-1.0, 1.0, (num_envs, 4)).astype(np.float32))
            calls += 1
        return calls, time.perf_counter() - start

    run(WARMUP_STEPS // 10, float("inf"))
    calls, elapsed = run(float("inf"), seconds)
    envs.close()
    return {
        "vector_sps": num_envs * calls / elapsed,
        "num_envs": num_envs,
        "vector_calls": calls,
        "vector_seconds": elapsed,
    }


def cpu_info() -> dict:
    """Platform facts that the speeds depend on."""
    model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), model)
    except OSError:
        pass
    return {
        "model": model,
        "machine": platform.machine(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }


def parse_tasks(values: list[str]) -> list[str]:
    """Task names from space- and/or comma-separated arguments, validated."""
    tasks = [t for v in values for t in v.split(",") if t]
    unknown = [t for t in tasks if t not in ENV_IDS]
    if unknown:
        raise SystemExit(f"--tasks: unknown {unknown}; choose from {sorted(ENV_IDS)}")
    return tasks


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="timed seconds per measurement")
    parser.add_argument("--tasks", nargs="+", default=list(ENV_IDS), help="task names, e.g. FetchPush FetchReach")
    parser.add_argument("--num-envs", type=int, default=os.cpu_count(), help="AsyncVectorEnv size; 0 skips it")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.seconds <= 0:
        raise SystemExit("--seconds must be > 0")
    if args.num_envs < 0:
        raise SystemExit("--num-envs must be >= 0 (0 skips the vector measurement)")
    gym.register_envs(gymnasium_robotics)
    result = {}
    for task in parse_tasks(args.tasks):
        env_id = ENV_IDS[task]
        entry = {"env_id": env_id, **single_core_sps(env_id, args.seconds, args.seed)}
        if args.num_envs:
            entry.update(vector_sps(env_id, args.seconds, args.num_envs, args.seed))
        result[task] = entry
    result.update(
        cpu=cpu_info(),
        mujoco=mujoco.__version__,
        gymnasium=gym.__version__,
        gymnasium_robotics=gymnasium_robotics.__version__,
        seconds=args.seconds,
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
