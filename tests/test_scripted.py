"""``experiments.scripted_transfer``: Newcombe's interval matches the published example, the outcome of an episode
is read off its path, the controllers solve the original tasks (gymnasium-robotics 1.4.2, the side environment)
that the MJX envs are compared on, and their episodes on MuJoCo C and MJX-Warp are distributed as on the original
(``experiments/results/scripted_transfer_c_cpu.json``, 400 episodes a task) while MuJoCo 3.17's native convex
contacts fail the Slide check."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from experiments import scripted_transfer as st
from phes_jax import evaluate
from tests.conftest import fetch_env
from tests.test_evaluate import ORIGINAL_PYTHON

COMMITTED = Path(__file__).resolve().parents[1] / "experiments" / "results" / "scripted_transfer_c_cpu.json"
# the first episodes of the committed ones (the same starts), as many as keep each check under a minute
EPISODES = {"c": 64, "warp": 48}


def outcomes(successes: int, n: int) -> np.ndarray:
    return np.r_[np.ones(successes), np.zeros(n - successes)]


def test_newcombe_interval_of_the_published_example():
    # Newcombe (1998), Statistics in Medicine 17, 873-890, table II example (b): 56/70 vs 48/80 -> 0.0524 to 0.3339
    low, high = st.difference_interval(outcomes(56, 70), outcomes(48, 80))
    assert (low, high) == pytest.approx((0.0524, 0.3339), abs=5e-4)
    # at the edge of the range it keeps a width, where the normal interval collapses to a point
    low, high = st.difference_interval(outcomes(200, 200), outcomes(200, 200))
    assert low < -0.01 and high > 0.01


@pytest.mark.parametrize("task", ["FetchPush", "FetchPickAndPlace"])
def test_the_controllers_solve_the_original_tasks(task):
    assert ORIGINAL_PYTHON.is_file(), f"{ORIGINAL_PYTHON} is missing: make reference-venv builds it"
    act = jax.jit(jax.vmap(st.CONTROLLERS[task]))

    def policy(obs, goal):
        return np.asarray(act(jnp.asarray(obs, jnp.float32), jnp.asarray(goal, jnp.float32)))

    played = evaluate.play_original(Path(ORIGINAL_PYTHON), f"{task}-v4", np.arange(30), policy, 2, 50, progress=False)
    assert played.success.mean() >= 0.85, played.success
    still = evaluate.play_original(
        Path(ORIGINAL_PYTHON), f"{task}-v4", np.arange(30), lambda o, g: np.zeros((len(o), 4)), 2, 50, progress=False
    )
    assert still.success.mean() <= 0.2  # the goals are not where the block starts


def path_of(object_xy: np.ndarray, goal: np.ndarray, success: np.ndarray) -> np.ndarray:
    """A ``[T + 1, n, row]`` path in ``play_mjx``'s layout with the object at ``object_xy [T + 1, n, 2]``."""
    steps, n = object_xy.shape[:2]
    rows = np.zeros((steps, n, st.OBJECT_OBS + 2 * st.GOAL + 1))
    rows[:, :, 3:5] = object_xy
    rows[:, :, st.OBJECT_OBS : st.OBJECT_OBS + 2] = object_xy
    rows[:, :, st.OBJECT_OBS + 2] = goal[:, 2]  # the object at the goal's height
    rows[:, :, st.OBJECT_OBS + st.GOAL : st.OBJECT_OBS + 2 * st.GOAL] = goal
    rows[-1, :, -1] = success
    return rows


def test_outcomes_read_the_heading_and_the_distance_off_the_path():
    steps = 12
    t = np.arange(steps)[:, None]
    goal = np.array([[1.0, 0.0, 0.42], [0.0, 1.0, 0.42], [1.0, 1.0, 0.42]])
    # episode 0 rests 3 steps, then moves 2 cm a step at 10 degrees to the goal line (+x), then turns away
    turn = np.radians(np.where(t < 3 + 1 + st.HEADING_STEPS, 10.0, 80.0))
    step = np.where(t >= 3, 0.02, 0.0)
    xy0 = np.cumsum(step * np.concatenate([np.cos(turn), np.sin(turn)], axis=1), axis=0)
    xy0 = np.concatenate([np.zeros((1, 2)), xy0[:-1]])
    xy1 = np.zeros((steps, 2))  # episode 1 never moves
    xy2 = np.linspace([0.0, 0.0], [1.0, 1.0], steps) * np.array([1.0, 0.8])  # straight, at -6.3 degrees to (1, 1)
    out = st.outcomes(path_of(np.stack([xy0, xy1, xy2], 1), goal, np.array([0.0, 0.0, 1.0])))
    assert out["heading"][0] == pytest.approx(10.0, abs=1e-6)
    assert np.isnan(out["heading"][1])
    assert out["heading"][2] == pytest.approx(np.degrees(np.arctan2(0.8, 1.0)) - 45.0, abs=1e-6)
    assert out["final_distance"] == pytest.approx([np.linalg.norm(xy0[-1] - goal[0, :2]), 1.0, 0.2])
    np.testing.assert_array_equal(out["success"], [0.0, 0.0, 1.0])
    s = st.summary(out)
    assert s["heading_spread"]["n"] == 2 and s["heading_spread"]["value"] == pytest.approx(np.std([10.0, -6.34]), abs=0.01)


def test_summary_intervals_cover_what_they_estimate():
    rng = np.random.default_rng(0)
    heading = rng.normal(0.0, 3.0, 400)
    s = st.summary({"success": outcomes(40, 400), "final_distance": rng.exponential(0.1, 400),
                    "heading": heading})  # fmt: skip
    low, high = s["heading_spread"]["95"]
    assert low < 3.0 < high and high - low < 0.6  # the std of 400 normal draws is known to about +-7%
    low, high = s["final_distance"]["95"]
    assert low < 0.1 * np.log(2) < high
    low, high = s["success"]["95"]
    assert low < 0.1 < high and high - low < 0.07


def check(env: envs.base.GoalEnv, task: str) -> tuple[dict, dict]:
    """``(overlaps, summary)``: the first episodes of the committed run on ``env``, against the original's."""
    committed = json.loads(COMMITTED.read_text())
    original = committed["tasks"][task]["original"]
    seeds = committed["first_seed"] + np.arange(EPISODES[env.config.impl])
    ours = st.summary(st.outcomes(st.play_mjx(env, st.CONTROLLERS[task], *st.starts(task, seeds))))
    return st.overlaps(ours, original), ours


@pytest.mark.parametrize("impl", ["c", "warp"])
@pytest.mark.parametrize("task", ["FetchPush", "FetchSlide", "FetchPickAndPlace"])
def test_scripted_episodes_are_distributed_as_on_the_original(task, impl):
    overlaps, ours = check(fetch_env(task, impl), task)
    assert all(overlaps.values()), (overlaps, ours)


def test_the_slide_check_fails_on_mujoco_native_convex_contacts():
    """The same MJCF with MuJoCo 3.17's native convex multicontact (``model.puck_contacts``' multiccd flag cleared):
    a finger corner's strike sends the puck along the finger face's normal, not towards the goal."""
    env = envs.make("FetchSlide", impl="c")
    env.fm.mj_model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    overlaps, ours = check(env, "FetchSlide")
    assert not overlaps["heading_spread"] and ours["heading_spread"]["value"] > 10.0, ours
