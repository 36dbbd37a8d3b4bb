"""Task-level fidelity: hand-written controllers scored on the MJX Fetch tasks and on the original.

    python -m experiments.scripted_transfer --out experiments/results [--episodes 400] [--first-seed 1000] \\
        [--tasks ...] [--impl warp] [--original-python .venv-ref/bin/python]

A learned policy's success on the original (``phes_jax.evaluate``) mixes two
things: how well it learned, and how far the MJX task is from the original.
These controllers isolate the second. Each reads only the observation and
the desired goal (the original's layout, which the MJX envs reproduce) and is
one ``jnp`` function, run jitted on both sides: on gymnasium-robotics 1.4.2's
``Fetch*-v4`` through ``phes_jax.evaluate.play_original`` (``--episodes``
resets with seeds ``--first-seed``, ``--first-seed + 1``, ...), in MJX over a
vmapped batch of episodes from the same starts (the original's recorded
resets, ``starts``).

* FetchReach: move the grip straight to the goal.
* FetchPush: hover to the point behind the block on the goal's line, descend,
  push along the line.
* FetchSlide: line a finger corner up behind the puck on the goal's line and
  strike it there, harder the further it has to go.
* FetchPickAndPlace: open and hover over the block, descend, close, then carry
  to the goal once the fingers hold it.

Each side's episodes give a distribution (``summary``): the success rate
(Wilson interval), the spread of the object's heading when it starts to
move (the direction a push or a strike sends it; bootstrap interval) and
the median final distance from the goal (bootstrap interval), so a contact
that a MuJoCo release changes shows beside the success rate (docs/FIDELITY.md,
"The Slide strike"). With an object, the object's final |yaw| is recorded
on both sides too (how far pushes and grasps turn the block). Writes
``OUT/scripted_transfer_<impl>_<platform>.json`` and prints each task's
figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import platform
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

import envs
from envs.base import State, require
from envs.fetch import fidelity
from envs.fetch.env import FetchEnv
from phes_jax import evaluate

GAIN = 10.0  # action per metre of error (an action of 1 moves the mocap 5 cm)
HOVER = 0.05  # metres above the block while lining up
BEHIND = 0.06  # metres behind the block's centre where a push starts
LINED_UP = 0.015  # metres in xy that count as lined up
AT_HEIGHT = 0.01  # metres in z that count as at the block's height
RUNUP = 0.11  # metres the grip runs along the line before it meets the puck
PUCK_RADIUS = 0.025
PUCK_HALF_HEIGHT = 0.02
FINGER_BOTTOM = 0.0185  # metres the closed finger boxes reach below the grip
FINGERS = (0.0135, 0.015)  # half-extents (x, y) of the closed finger pair around the grip
STRIKE_HEIGHT = 0.005  # metres above the puck's centre the grip strikes at
STRIKE_GAIN = 1.5  # strike action per square root of the metres the puck has to go
MOVING = 0.002  # metres per control step (0.05 m/s) of the puck's xy speed that count as moving
HOLD_WIDTH = 0.055  # finger opening (sum of both, metres) below which the block is held (open: 0.1; on the block: 0.048)


def _move(grip: jax.Array, target: jax.Array) -> jax.Array:
    return jnp.clip((target - grip) * GAIN, -1.0, 1.0)


def reach(obs: jax.Array, goal: jax.Array) -> jax.Array:
    """FetchReach: the grip straight to the goal, fingers as they are."""
    return jnp.concatenate([_move(obs[:3], goal), jnp.zeros(1)])


def _line_up(grip: jax.Array, obj: jax.Array, start: jax.Array, height: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(target, lined_up)``: the grip's way to ``start`` (xy) at ``height``, approached from above: rise to
    ``HOVER`` over the object, move over ``start``, descend once within ``LINED_UP`` of it."""
    lined_up = jnp.linalg.norm(grip[:2] - start) < LINED_UP
    high = grip[2] - obj[2] > HOVER - AT_HEIGHT
    rise = jnp.concatenate([grip[:2], obj[2:3] + HOVER])
    hover = jnp.concatenate([start, obj[2:3] + HOVER])
    descend = jnp.concatenate([start, height[None]])
    return jnp.where(lined_up, descend, jnp.where(high, hover, rise)), lined_up


def _goal_line(obj: jax.Array, goal: jax.Array) -> jax.Array:
    line = goal[:2] - obj[:2]
    return line / (jnp.linalg.norm(line) + 1e-6)


def push(obs: jax.Array, goal: jax.Array) -> jax.Array:
    """FetchPush: rise, line up behind the block, descend, push it along the line until it reaches the goal."""
    grip, block = obs[:3], obs[3:6]
    line = _goal_line(block, goal)
    approach, _ = _line_up(grip, block, block[:2] - BEHIND * line, block[2])
    low = grip[2] - block[2] < AT_HEIGHT
    pushing = low & (jnp.linalg.norm(grip[:2] - block[:2]) < BEHIND + LINED_UP)
    # the grip moves by what the block still has to go, so both slow down together at the goal
    drive = jnp.concatenate([grip[:2] + goal[:2] - block[:2], block[2:3]])
    return jnp.concatenate([_move(grip, jnp.where(pushing, drive, approach)), jnp.zeros(1)])


@dataclasses.dataclass(frozen=True)
class Strike:
    """How a FetchSlide strike meets the puck (``strike``).

    Attributes:
      gain: strike action per square root of the metres the puck has to go (the approach speed; an action of
        1 moves the mocap 5 cm a control step).
      aim: the point of the closed fingers' front face that is aimed at the puck, from -1 (the front corner on
        the near side of the goal line) through 0 (the face's centre) to 1 (the corner on the far side).
      offset: metres the aimed point's line of travel passes beside the puck's centre, towards the far side of
        the goal line (0: it meets the puck's rear point on the goal line).
      height: metres above the puck's centre the grip strikes at (the finger boxes reach 18.5 mm below the
        grip, the table is 20 mm below the puck's centre).
    """

    gain: float = STRIKE_GAIN
    aim: float = 1.0
    offset: float = 0.0
    height: float = STRIKE_HEIGHT

    def __post_init__(self):
        require(self.gain > 0, "gain", f"must be > 0 (the strike's speed per square root of a metre), got {self.gain}")
        require(-1.0 <= self.aim <= 1.0, "aim", f"must lie in [-1, 1] (corner to corner of the face), got {self.aim}")
        require(abs(self.offset) < PUCK_RADIUS, "offset",
                f"must be smaller than the puck's radius {PUCK_RADIUS} m in size, or the strike misses; "
                f"got {self.offset}")
        low, high = FINGER_BOTTOM - PUCK_HALF_HEIGHT, FINGER_BOTTOM + PUCK_HALF_HEIGHT
        require(low < self.height < high, "height",
                f"must lie in ({low:.4f}, {high:.4f}) m, where the fingers reach the puck's side above the table; "
                f"got {self.height}")  # fmt: skip


def strike(s: Strike, obs: jax.Array, goal: jax.Array) -> jax.Array:
    """FetchSlide: strike the puck towards the goal with the point of the closed fingers that ``s`` aims, then
    rise and wait.

    A finger face sends the puck along its normal whatever the strike's direction; a corner sends it along
    the line from the corner to the puck's centre. So the grip lines up ``RUNUP`` behind the point where the
    aimed point meets the puck (on the goal line, or ``s.offset`` beside it), at ``s.height`` above the puck's
    centre, strikes along the line at a speed that grows with the square root of the distance to go (a puck
    with Coulomb friction slides ``v^2 / 2 mu g``), and once the puck moves, rises and waits for it to stop."""
    grip, puck = obs[:3], obs[3:6]
    moving = jnp.linalg.norm(obs[14:16] + obs[20:22]) > MOVING  # the puck's xy velocity times dt
    line = _goal_line(puck, goal)
    side = jnp.sign(line[1])  # the far side of the line, in the grip's y
    aimed = jnp.array([FINGERS[0], s.aim * FINGERS[1]]) * jnp.array([1.0, side])
    beside = side * jnp.array([-line[1], line[0]])  # across the line, towards the far side
    impact = puck[:2] - math.sqrt(PUCK_RADIUS**2 - s.offset**2) * line + s.offset * beside - aimed
    height = puck[2] + s.height
    approach, _ = _line_up(grip, puck, impact - RUNUP * line, height)
    rel = grip[:2] - impact
    along = rel @ line
    across = rel - along * line
    on_line = (jnp.linalg.norm(across) < LINED_UP) & (along > -RUNUP - LINED_UP) & (along < LINED_UP)
    striking = on_line & (jnp.abs(grip[2] - height) < AT_HEIGHT) & ~moving
    speed = jnp.clip(s.gain * jnp.sqrt(jnp.linalg.norm(goal[:2] - puck[:2])), 0.0, 1.0)
    hit = jnp.concatenate([speed * line - GAIN * across, GAIN * (height - grip[2:3])])
    wait = jnp.concatenate([grip[:2], puck[2:3] + HOVER])
    act = jnp.where(striking, jnp.clip(hit, -1.0, 1.0), _move(grip, jnp.where(moving, wait, approach)))
    return jnp.concatenate([act, jnp.zeros(1)])


slide = functools.partial(strike, Strike())
slide.__doc__ = "FetchSlide: ``strike`` with the far corner, on the goal line, 5 mm above the puck's centre."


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
    "FetchSlide": slide,
    "FetchPickAndPlace": pick_and_place,
}


YAW = 13  # observation index of the object's yaw (euler z of object_rot)
OBJECT_OBS = 25  # observation size of the object tasks


def yaw_stats(final_obs: np.ndarray) -> dict[str, float]:
    """The object's final |yaw| over the episodes (radians): how much the block turned."""
    yaw = np.abs(final_obs[:, YAW])
    return {"mean": float(yaw.mean()), "p90": float(np.percentile(yaw, 90)), "over_0.3": float(np.mean(yaw > 0.3))}


def starts(task: str, seeds: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """``(object xy [n, 2] or None for Reach, goal [n, 3])`` of the original's resets with ``seeds`` (the recorded
    ``resets/*`` of the reference data, seeds 0 to 1999)."""
    arrays, _ = fidelity.load_reference()
    prefix = fidelity.PREFIX[task]
    objects = arrays.get(f"{prefix}/resets/objects")
    return (None if objects is None else objects[seeds]), arrays[f"{prefix}/resets/goals"][seeds]


def play_mjx(env: FetchEnv, controller: Callable, objects: np.ndarray | None, goals: np.ndarray) -> np.ndarray:
    """``controller``'s episodes on ``env`` from the given starts (``starts``), one jitted, vmapped rollout.

    Returns:
      ``[T + 1, n, obs + goal + goal + 1]`` rows after the reset and after every step, in
      ``phes_jax.gym_worker``'s layout (observation | achieved goal | desired goal | is_success), as
      ``evaluate.play_original``'s ``path``.

    Raises:
      RuntimeError: the physics dropped contacts (MJX-Warp).
    """
    n = len(goals)
    env = env.sized_for(n)
    act = jax.vmap(controller)

    def row(state: State) -> jax.Array:
        o = state.obs
        return jnp.concatenate([o["observation"], o["achieved_goal"], o["desired_goal"], state.metrics["is_success"][:, None]], 1)

    def rollout(objects: jax.Array | None, goals: jax.Array) -> tuple[jax.Array, jax.Array]:
        first = jax.vmap(env.reset_to)(objects, goals)

        def step(state, _):
            state = jax.vmap(env.step)(state, act(state.obs["observation"], state.obs["desired_goal"]))
            return state, (row(state), state.metrics["overflow"])

        _, (rows, overflow) = jax.lax.scan(step, first, None, length=env.episode_length)
        return jnp.concatenate([row(first)[None], rows]), jnp.max(overflow)

    objects = None if objects is None else jnp.asarray(objects, jnp.float32)
    path, overflow = jax.device_get(jax.jit(rollout)(objects, jnp.asarray(goals, jnp.float32)))
    if overflow > 0:
        raise RuntimeError(f"{env.name}: the physics dropped contacts")
    return np.asarray(path, np.float64)


MOVED = 0.005  # metres the object travels before its heading is measured
HEADING_STEPS = 5  # control steps after that over which the heading is measured
GOAL = 3  # size of the achieved and desired goals


def outcomes(path: np.ndarray) -> dict[str, np.ndarray]:
    """Per episode of a ``[T + 1, n, row]`` path (``play_mjx`` / ``evaluate.play_original``'s layout).

    Returns:
      ``success`` (the last step's ``is_success``), ``final_distance`` (metres from the goal at the end)
      and, with an object, ``heading`` (degrees): the angle from the object's line to the goal at the
      start to its travel ``HEADING_STEPS`` steps after it first moved ``MOVED`` (NaN where it never
      moved), the direction a strike or a push sends it.
    """
    last = path[-1]
    achieved, desired = last[:, -1 - 2 * GOAL : -1 - GOAL], last[:, -1 - GOAL : -1]
    out = {"success": last[:, -1], "final_distance": np.linalg.norm(achieved - desired, axis=1)}
    if path.shape[-1] - 1 - 2 * GOAL == OBJECT_OBS:
        xy = path[:, :, 3:5]
        travel = xy - xy[0]
        moved = np.linalg.norm(travel, axis=2) > MOVED
        at = np.minimum(np.argmax(moved, axis=0) + HEADING_STEPS, len(path) - 1)
        d = travel[at, np.arange(path.shape[1])]
        line = path[0, :, -1 - GOAL : -1 - GOAL + 2] - xy[0]
        angle = np.degrees(np.arctan2(line[:, 0] * d[:, 1] - line[:, 1] * d[:, 0], np.sum(line * d, axis=1)))
        out["heading"] = np.where(moved.any(axis=0), angle, np.nan)
    return out


def wilson(x: np.ndarray) -> list[float]:
    """Wilson's 95% score interval of the mean of a 0/1 sample."""
    ci = stats.binomtest(int(x.sum()), len(x)).proportion_ci(0.95, method="wilson")
    return [float(ci.low), float(ci.high)]


def bootstrap(x: np.ndarray, statistic: Callable[[np.ndarray], float], seed: int = 0) -> list[float]:
    """The percentile bootstrap's 95% interval of ``statistic`` over the sample ``x`` (2,000 resamples)."""
    ci = stats.bootstrap((x,), statistic, n_resamples=2000, method="percentile", rng=seed).confidence_interval
    return [float(ci.low), float(ci.high)]


def summary(out: dict[str, np.ndarray]) -> dict[str, dict[str, float | list[float]]]:
    """The distribution of ``outcomes``: success rate (Wilson interval), median final distance (metres) and,
    with an object, the spread (standard deviation, degrees) of the heading over the episodes where the
    object moved (both with bootstrap intervals), each with its sample size ``n``."""
    result = {
        "success": {"value": float(out["success"].mean()), "95": wilson(out["success"]), "n": len(out["success"])},
        "final_distance": {"value": float(np.median(out["final_distance"])),
                           "95": bootstrap(out["final_distance"], np.median), "n": len(out["final_distance"])},
    }  # fmt: skip
    if "heading" in out:
        heading = out["heading"][np.isfinite(out["heading"])]
        result["heading_spread"] = {"value": float(np.std(heading)), "95": bootstrap(heading, np.std), "n": len(heading)}
    return result


def difference_interval(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Newcombe's 95% interval (hybrid Wilson score) of ``mean(a) - mean(b)`` for two independent 0/1 samples;
    unlike the normal interval it keeps its width when a proportion is 0 or 1."""
    pa, pb = a.mean(), b.mean()
    (la, ua), (lb, ub) = (stats.binomtest(int(x.sum()), len(x)).proportion_ci(0.95, method="wilson") for x in (a, b))
    d = pa - pb
    return float(d - np.hypot(pa - la, ub - pb)), float(d + np.hypot(ua - pa, pb - lb))


STATISTICS = ("success", "heading_spread", "final_distance")


def within(mjx: dict, original: dict) -> dict[str, bool]:
    """For each statistic of two ``summary``s: whether MJX's value lies in the original's 95% interval."""
    return {k: bool(original[k]["95"][0] <= mjx[k]["value"] <= original[k]["95"][1]) for k in STATISTICS if k in mjx}


def overlaps(mjx: dict, original: dict) -> dict[str, bool]:
    """For each statistic of two ``summary``s: whether their 95% intervals overlap (a smaller MJX batch against
    the original's distribution)."""
    return {k: bool(mjx[k]["95"][0] <= original[k]["95"][1] and original[k]["95"][0] <= mjx[k]["95"][1])
            for k in STATISTICS if k in mjx}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for the JSON")
    p.add_argument("--tasks", nargs="+", choices=list(CONTROLLERS), default=list(CONTROLLERS))
    p.add_argument("--episodes", type=int, default=400, help="episodes per task on each side (default 400)")
    p.add_argument("--first-seed", type=int, default=1000, help="reset seed of the first episode (default 1000)")
    p.add_argument("--impl", default="warp", choices=("c", "jax", "warp"), help="physics (default warp)")
    p.add_argument("--original-python", default=evaluate.DEFAULT_ORIGINAL_PYTHON)
    p.add_argument("--workers", type=int, default=2, help="processes stepping the original (default 2)")
    args = p.parse_args()
    if not Path(args.original_python).is_file():
        p.error(f"--original-python {args.original_python} does not exist (make reference-venv builds it)")
    seeds = np.arange(args.first_seed, args.first_seed + args.episodes)
    result = {"device": jax.devices()[0].device_kind, "platform": jax.devices()[0].platform, "jax": jax.__version__,
              "python": platform.python_version(), "impl": args.impl, "episodes": args.episodes,
              "first_seed": args.first_seed, "tasks": {}}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"scripted_transfer_{args.impl}_{jax.devices()[0].platform}.json"
    for task in args.tasks:
        controller = CONTROLLERS[task]
        env = envs.make(task, impl=args.impl)
        t = time.perf_counter()
        mjx = play_mjx(env, controller, *starts(task, seeds))
        mjx_s = time.perf_counter() - t
        act = jax.jit(jax.vmap(controller))
        original = evaluate.play_original(
            Path(args.original_python), f"{task}-{evaluate.ORIGINAL_VERSION}", seeds,
            lambda o, g: np.asarray(act(jnp.asarray(o, jnp.float32), jnp.asarray(g, jnp.float32))),
            args.workers, env.episode_length, progress=False,
        )  # fmt: skip
        ours, theirs = outcomes(mjx), outcomes(original.path)
        low, high = difference_interval(theirs["success"], ours["success"])
        r = result["tasks"][task] = {
            "physics": env.physics, "mjx": summary(ours), "original": summary(theirs),
            "original_minus_mjx_95": [low, high], "agree": bool(low <= 0.0 <= high),
            "mjx_seconds": round(mjx_s, 1), "original_seconds": round(original.seconds, 1),
            "original_versions": original.header["versions"],
        }  # fmt: skip
        r["within_original_95"] = within(r["mjx"], r["original"])
        if env.config.has_object:
            r["final_abs_yaw"] = {"mjx": yaw_stats(mjx[-1]), "original": yaw_stats(original.final)}
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(task, json.dumps({k: r[k] for k in ("mjx", "original", "within_original_95")}), flush=True)
    print(f"written {path}")


if __name__ == "__main__":
    main()
