"""``experiments.strike_family``: a strike of the family lines up where its aim, offset and height say and strikes
at its speed, the paired statistics read the episodes right, and the family's corner and face strikes play on
MuJoCo C and MJX-Warp as on the original (the first episodes of
``experiments/results/strike_family_original_cpu.json``, 400 a strike), while MuJoCo 3.17's libccd contacts of
the finger boxes with the puck (this project's MuJoCo C before ``envs.fetch.model.puck_contacts``) fail the same
check."""

import math
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.base import ConfigError
from experiments import scripted_transfer as st
from experiments import strike_family as sf
from tests.conftest import fetch_env

RESULTS = Path(__file__).resolve().parents[1] / "experiments" / "results"
STRIKES = ("corner", "face")
EPISODES = 48  # the first of the committed ones (the same starts): a few seconds on MuJoCo C, a minute on MJX-Warp
# Over the first 48 episodes, MuJoCo C with libccd's finger-puck contacts: the corner strike's heading 0.50 degrees
# from the original's (median over episodes), the corner and face strikes' pucks sliding 5.9 and 6.7 mm further;
# native contacts with one point per pair: 0.03 degrees, 1.8 and 0.1 mm.
HEADING_BOUND = 0.2  # degrees
TRAVEL_BOUND = 4.0  # mm


@pytest.mark.parametrize(
    "field, value", [("gain", 0.0), ("aim", 1.5), ("offset", 0.025), ("height", -0.002), ("height", 0.04)]
)
def test_a_strike_that_cannot_meet_the_puck_is_refused_naming_its_field(field, value):
    with pytest.raises(ConfigError, match=field):
        sf.Strike(**{field: value})


@pytest.mark.parametrize("strike", [sf.Strike(), sf.Strike(gain=1.1, aim=0.0, offset=0.004, height=0.015),
                                    sf.Strike(aim=-0.5, offset=-0.004)])  # fmt: skip
def test_a_strike_starts_where_its_aim_offset_and_height_put_the_fingers(strike):
    """At the start of its run-up (the aimed point of the fingers on the travel line ``RUNUP`` behind the puck,
    ``offset`` beside its centre, at ``height``), a strike goes along the goal line at its speed; 5 mm across the
    line it steers back towards it."""
    puck, angle, distance = np.array([1.2, 0.7, 0.42]), math.radians(20.0), 0.4
    line = np.array([math.cos(angle), math.sin(angle)])
    beside = np.array([-line[1], line[0]])  # the far side of the line: +y here
    aimed = np.array([st.FINGERS[0], strike.aim * st.FINGERS[1]])
    meets = puck[:2] + strike.offset * beside - math.sqrt(st.PUCK_RADIUS**2 - strike.offset**2) * line
    grip = np.append(meets - aimed - st.RUNUP * line, puck[2] + strike.height)
    goal = np.append(puck[:2] + distance * line, puck[2])

    def act(grip: np.ndarray) -> np.ndarray:
        obs = np.zeros(st.OBJECT_OBS)
        obs[:3], obs[3:6] = grip, puck
        return np.asarray(st.strike(strike, jnp.asarray(obs, jnp.float32), jnp.asarray(goal, jnp.float32)))

    speed = min(strike.gain * math.sqrt(distance), 1.0)
    np.testing.assert_allclose(act(grip)[:3], [*(speed * line), 0.0], atol=2e-3)
    off = act(grip + np.append(0.005 * beside, 0.0))[:2]
    assert off @ beside == pytest.approx(-st.GAIN * 0.005, abs=2e-3) and off @ line == pytest.approx(speed, abs=2e-3)


def test_the_paired_statistics_read_each_episode_against_the_original():
    start = np.array([[1.0, 0.5], [1.0, 0.6], [1.0, 0.7]])
    original = {"final_xy": start + [[0.3, 0.0], [0.4, 0.0], [0.5, 0.0]], "heading": np.array([1.0, -2.0, np.nan])}
    ours = {"final_xy": start + [[0.31, 0.0], [0.4, 0.003], [0.498, 0.0]], "heading": np.array([1.5, -1.0, 3.0])}
    paired = sf.paired(ours, original, start)
    assert paired["travel_mm"] == pytest.approx(np.median([10.0, 1e3 * (math.hypot(0.4, 0.003) - 0.4), -2.0]))
    assert paired["heading_deg"] == pytest.approx(0.75)  # |0.5| and |1.0|: the third never moved there
    landing = sf.landing(ours, original)
    assert landing["median"] == pytest.approx(3.0) and landing["p90"] == pytest.approx(8.6)


def family_check(env: envs.base.GoalEnv) -> tuple[list[str], dict]:
    """``(failures, comparisons)``: the first ``EPISODES`` of the committed starts of ``STRIKES`` on ``env``
    against the original's; a failure names the strike and the statistic outside its bound."""
    original = sf.load_original(RESULTS)
    seeds = original["first_seed"] + np.arange(EPISODES)
    start_xy = st.starts(sf.TASK, seeds)[0]
    out, failures = {}, []
    for name, (ep, _) in sf.play(env, {n: sf.FAMILY[n] for n in STRIKES}, seeds).items():
        theirs = {k: v[:EPISODES] for k, v in original["strikes"][name]["episodes"].items()}
        r = out[name] = sf.compare(ep, theirs, start_xy)
        failures += [f"{name} success"] * (not st.overlaps(r["mjx"], r["original"])["success"])
        failures += [f"{name} travel"] * (abs(r["paired"]["travel_mm"]) > TRAVEL_BOUND)
    failures += ["corner heading"] * (out["corner"]["paired"]["heading_deg"] > HEADING_BOUND)
    return failures, {name: (r["paired"], r["mjx"]["success"]) for name, r in out.items()}


@pytest.mark.parametrize("impl", ["c", "warp"])
def test_the_strike_family_plays_as_on_the_original(impl):
    failures, result = family_check(fetch_env(sf.TASK, impl))
    assert not failures, (failures, result)


def test_the_strike_family_check_fails_on_libccd_finger_contacts():
    """MuJoCo C with libccd's finger-puck contacts (the puck's contacts before ``model.puck_contacts``: slide.xml's
    ``nativeccd="disable"``, multicontact on, the table pair on the cylinder): a struck puck leaves a few tenths
    of a degree off the original's heading and slides further."""
    env = envs.make(sf.TASK, impl="c")
    m = env.fm.mj_model
    m.opt.disableflags = (m.opt.disableflags | int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)) & ~int(
        mujoco.mjtDisableBit.mjDSBL_MULTICCD
    )
    table = [p for p in range(m.npair) if m.geom(int(m.pair_geom1[p])).name == "object0:base"]
    m.pair_geom1[table] = m.geom("object0").id
    failures, result = family_check(env)
    assert {"corner heading", "corner travel", "face travel"} <= set(failures), (failures, result)
