"""Task-level fidelity: hand-written controllers scored on the MJX Fetch tasks and on the original.

    python -m experiments.scripted_transfer --out experiments/results [--episodes 200] [--tasks ...] \\
        [--impl warp] [--original-python .venv-ref/bin/python]

A learned policy's success on the original (``phes_jax.evaluate``) mixes two
things: how well it learned, and how far the MJX task is from the original.
These controllers isolate the second. Each reads only the observation and
the desired goal (the original's layout, which the MJX envs reproduce) and is
one ``jnp`` function, run jitted on both sides: in MJX over a vmapped batch of
fresh episodes, on gymnasium-robotics 1.4.2's ``Fetch*-v4`` through
``phes_jax.evaluate.play_original`` (``--episodes`` resets with seeds 0, 1,
...). A controller that succeeds as often on both (within the binomial
interval of the difference) says the tasks agree where it goes: free-space
reaching, pushing a block over the table, grasping and carrying it.

* FetchReach: move the grip straight to the goal.
* FetchPush: hover to the point behind the block on the goal's line, descend,
  push along the line.
* FetchPickAndPlace: open and hover over the block, descend, close, then carry
  to the goal once the fingers hold it.

With an object, the object's final |yaw| is recorded on both sides too (how
far pushes and grasps turn the block). Writes
``OUT/scripted_transfer_<impl>_<platform>.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

import envs
from phes_jax import evaluate

GAIN = 10.0  # action per metre of error (an action of 1 moves the mocap 5 cm)
HOVER = 0.05  # metres above the block while lining up
BEHIND = 0.06  # metres behind the block's centre where a push starts
LINED_UP = 0.015  # metres in xy that count as lined up
AT_HEIGHT = 0.01  # metres in z that count as at the block's height
HOLD_WIDTH = 0.055  # finger opening (sum of both, metres) below which the block is held (open: 0.1; on the block: 0.048)


def _move(grip: jax.Array, target: jax.Array) -> jax.Array:
    return jnp.clip((target - grip) * GAIN, -1.0, 1.0)


def reach(obs: jax.Array, goal: jax.Array) -> jax.Array:
    """FetchReach: the grip straight to the goal, fingers as they are."""
    return jnp.concatenate([_move(obs[:3], goal), jnp.zeros(1)])


def push(obs: jax.Array, goal: jax.Array) -> jax.Array:
    """FetchPush: rise, line up behind the block, descend, push it along the line until it reaches the goal."""
    grip, block = obs[:3], obs[3:6]
    line = goal[:2] - block[:2]
    line = line / (jnp.linalg.norm(line) + 1e-6)
    start = block[:2] - BEHIND * line
    lined_up = jnp.linalg.norm(grip[:2] - start) < LINED_UP
    low = grip[2] - block[2] < AT_HEIGHT
    high = grip[2] - block[2] > HOVER - AT_HEIGHT
    pushing = low & (jnp.linalg.norm(grip[:2] - block[:2]) < BEHIND + LINED_UP)
    rise = jnp.concatenate([grip[:2], block[2:3] + HOVER])
    hover = jnp.concatenate([start, block[2:3] + HOVER])
    descend = jnp.concatenate([start, block[2:3]])
    # the grip moves by what the block still has to go, so both slow down together at the goal
    drive = jnp.concatenate([grip[:2] + goal[:2] - block[:2], block[2:3]])
    target = jnp.where(
        pushing, drive, jnp.where(lined_up, descend, jnp.where(high, hover, rise))
    )
    return jnp.concatenate([_move(grip, target), jnp.zeros(1)])


def pick_and_place(obs: jax.Array, goal: jax.Array) -> jax.Array:
    """FetchPickAndPlace: open over the block, descend, close on it, carry it to the goal once held."""
    grip, block, fingers = obs[:3], obs[3:6], obs[9:11]
    above = jnp.linalg.norm(grip[:2] - block[:2]) < LINED_UP
    at_block = jnp.abs(grip[2] - block[2]) < AT_HEIGHT
    held = (fingers.sum() < HOLD_WIDTH) & (jnp.linalg.norm(grip - block) < 0.02)
    hover = block + jnp.array([0.0, 0.0, HOVER])
    target = jnp.where(held, goal, jnp.where(above, block, hover))
    close = above & at_block
    gripper = jnp.where(close | held, -1.0, 1.0)
    return jnp.concatenate([_move(grip, target), gripper[None]])


CONTROLLERS: dict[str, Callable[[jax.Array, jax.Array], jax.Array]] = {
    "FetchReach": reach,
    "FetchPush": push,
    "FetchPickAndPlace": pick_and_place,
}


YAW = 13  # observation index of the object's yaw (euler z of object_rot)


def yaw_stats(final_obs: np.ndarray) -> dict[str, float]:
    """The object's final |yaw| over the episodes (radians): how much the block turned."""
    yaw = np.abs(final_obs[:, YAW])
    return {"mean": float(yaw.mean()), "p90": float(np.percentile(yaw, 90)), "over_0.3": float(np.mean(yaw > 0.3))}


def play_mjx(task: str, controller: Callable, episodes: int, impl: str, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``([episodes] successes, [episodes, obs] final observations)`` of ``controller`` on fresh MJX episodes of
    ``task``, one jitted rollout."""
    env = envs.make(task, impl=impl, worlds=episodes)
    act = jax.vmap(controller)

    def rollout(rng: jax.Array) -> tuple[jax.Array, jax.Array]:
        first = jax.vmap(env.reset)(jax.random.split(rng, episodes))

        def step(state, _):
            state = jax.vmap(env.step)(state, act(state.obs["observation"], state.obs["desired_goal"]))
            return state, state.metrics.get("overflow", jnp.zeros(episodes))

        last, overflow = jax.lax.scan(step, first, None, length=env.episode_length)
        success = env.is_success(last.obs["achieved_goal"], last.obs["desired_goal"])
        return success, last.obs["observation"], jnp.max(overflow)

    success, final, overflow = jax.device_get(jax.jit(rollout)(jax.random.PRNGKey(seed)))
    if overflow > 0:
        raise RuntimeError(f"{task}: the physics dropped contacts")
    return np.asarray(success, np.float64), np.asarray(final, np.float64)


def difference_interval(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Newcombe's 95% interval (hybrid Wilson score) of ``mean(a) - mean(b)`` for two independent 0/1 samples;
    unlike the normal interval it keeps its width when a proportion is 0 or 1."""
    pa, pb = a.mean(), b.mean()
    (la, ua), (lb, ub) = (stats.binomtest(int(x.sum()), len(x)).proportion_ci(0.95, method="wilson") for x in (a, b))
    d = pa - pb
    return float(d - np.hypot(pa - la, ub - pb)), float(d + np.hypot(ua - pa, pb - lb))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for the JSON")
    p.add_argument("--tasks", nargs="+", choices=list(CONTROLLERS), default=list(CONTROLLERS))
    p.add_argument("--episodes", type=int, default=200, help="episodes per task on each side (default 200)")
    p.add_argument("--impl", default="warp", choices=("c", "jax", "warp"), help="physics (default warp)")
    p.add_argument("--original-python", default=evaluate.DEFAULT_ORIGINAL_PYTHON)
    p.add_argument("--workers", type=int, default=2, help="processes stepping the original (default 2)")
    args = p.parse_args()
    if not Path(args.original_python).is_file():
        p.error(f"--original-python {args.original_python} does not exist (make reference-venv builds it)")
    result = {"device": jax.devices()[0].device_kind, "platform": jax.devices()[0].platform, "jax": jax.__version__,
              "python": platform.python_version(), "impl": args.impl, "episodes": args.episodes, "tasks": {}}
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"scripted_transfer_{args.impl}_{jax.devices()[0].platform}.json"
    for task in args.tasks:
        controller = CONTROLLERS[task]
        t = time.perf_counter()
        mjx, mjx_final = play_mjx(task, controller, args.episodes, args.impl)
        mjx_s = time.perf_counter() - t
        act = jax.jit(jax.vmap(controller))
        env = envs.make(task, impl=args.impl)
        original = evaluate.play_original(
            Path(args.original_python), f"{task}-{evaluate.ORIGINAL_VERSION}", np.arange(args.episodes),
            lambda o, g: np.asarray(act(jnp.asarray(o, jnp.float32), jnp.asarray(g, jnp.float32))),
            args.workers, env.episode_length, progress=False,
        )  # fmt: skip
        low, high = difference_interval(original.success, mjx)
        result["tasks"][task] = {
            "mjx_success": float(mjx.mean()), "original_success": float(original.success.mean()),
            "original_minus_mjx_95": [low, high], "agree": bool(low <= 0.0 <= high),
            "mjx_seconds": round(mjx_s, 1), "original_seconds": round(original.seconds, 1),
            "original_versions": original.header["versions"],
        }  # fmt: skip
        if env.config.has_object:
            result["tasks"][task]["final_abs_yaw"] = {"mjx": yaw_stats(mjx_final), "original": yaw_stats(original.final)}
        path.write_text(json.dumps(result, indent=2) + "\n")
        r = result["tasks"][task]
        print(f"{task:<18} MJX {r['mjx_success']:.3f}  original {r['original_success']:.3f}  "
              f"original - MJX 95% [{low:+.3f}, {high:+.3f}]  {'agree' if r['agree'] else 'DIFFER'}", flush=True)
    print(f"written {path}")


if __name__ == "__main__":
    main()
