"""The Fetch tasks against the original gymnasium-robotics 1.4.2 envs (recorded reference).

The recorded runs are replayed on MuJoCo C (``impl="c"``) and on MJX-JAX
(``impl="jax"``; MJX-Warp's replays are in ``tests/test_warp.py``). Bounds
for MJX-JAX: initial grip within 1 mm, free-space grip
paths within 5 mm over 50 steps, a scripted push within 2 cm, a scripted
grasp that lifts in both; MuJoCo C is held to bounds at least as tight as
MJX-Warp's. Every Fetch function is compiled once per task and physics in a
test run (``conftest.fetch_run``).
"""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

import envs
from envs.base import ConfigError
from envs.fetch import fidelity
from tests.conftest import FETCH_TASKS, fetch_env, fetch_run, finger_edge_in_puck, reference

# the physics the recorded runs are replayed on here
REPLAYED = ("c", "jax")
DESIGN_GRIP = {
    "FetchReach": [1.3418, 0.7491, 0.5347],
    "FetchPickAndPlace": [1.3418, 0.7491, 0.5347],
    "FetchPush": [1.3631, 0.7491, 0.4160],
    "FetchSlide": [1.0133, 0.7492, 0.4155],
}


def _ref(task, key):
    arrays, _ = reference()
    return arrays[f"{fidelity.PREFIX[task]}/{key}"]


# -- registry and config --------------------------------------------------------------------------
def test_unknown_env_and_options_are_clear_errors():
    with pytest.raises(ConfigError, match="unknown environment 'FetchPushh'"):
        envs.make("FetchPushh")
    with pytest.raises(ConfigError, match="obj_rnage"):
        envs.make("FetchPush", obj_rnage=0.1)
    with pytest.raises(ConfigError, match="'obj_range'"):
        envs.make("FetchPush", obj_range=-0.1)
    with pytest.raises(ConfigError, match="timestep=0.004"):
        envs.make("FetchPush", n_substeps=10)
    with pytest.raises(ConfigError, match="'cone'"):
        envs.make("FetchPush", cone="round")
    with pytest.raises(ConfigError, match="'min_object_gripper_distance'"):
        envs.make("FetchSlide", min_object_gripper_distance=0.2)


def test_default_configs_hold_the_original_constants():
    _, meta = reference()
    for task in FETCH_TASKS:
        cfg = fetch_env(task).config
        orig = meta["tasks"][fidelity.PREFIX[task]]
        for key in ("block_gripper", "has_object", "obj_range", "target_range", "target_in_the_air",
                    "distance_threshold", "gripper_extra_height", "n_substeps", "timestep"):
            assert np.allclose(getattr(cfg, key), orig[key]), (task, key)
        assert np.allclose(cfg.target_offset, orig["target_offset"]), task
        assert cfg.episode_length == 50


# -- setup and resets -----------------------------------------------------------------------------
def test_initial_grip_and_height_match_the_original(task):
    fm = fetch_env(task).fm
    assert np.abs(fm.initial_grip - _ref(task, "initial_grip")).max() < 1e-3
    assert np.abs(fm.initial_grip - DESIGN_GRIP[task]).max() < 1e-3
    if fetch_env(task).config.has_object:
        assert abs(fm.height_offset - _ref(task, "height_offset")) < 1e-4


def test_reset_distributions_match_the_original(task):
    env = fetch_env(task)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 2000))
    goals = np.asarray(states.obs["desired_goal"])
    ref_goals = _ref(task, "resets/goals").astype(np.float32)  # the env's precision, so ties match
    for i in range(3):
        if np.ptp(ref_goals[:, i]) > 0:
            assert stats.ks_2samp(goals[:, i], ref_goals[:, i]).pvalue > 1e-3, ("goal", i)
        else:
            assert np.allclose(goals[:, i], ref_goals[0, i], atol=1e-4)
    c, grip = env.config, env.fm.initial_grip
    lo = grip + np.asarray(c.target_offset) - c.target_range
    hi = grip + np.asarray(c.target_offset) + c.target_range
    assert np.all(goals[:, :2] >= lo[:2] - 1e-6) and np.all(goals[:, :2] <= hi[:2] + 1e-6)
    if c.has_object:
        obj = np.asarray(states.obs["observation"][:, 3:5])
        ref_obj = _ref(task, "resets/objects").astype(np.float32)
        for i in range(2):
            assert stats.ks_2samp(obj[:, i], ref_obj[:, i]).pvalue > 1e-3, ("object", i)
        d = np.linalg.norm(obj - grip[:2], axis=1)
        assert d.min() >= 0.1 - 1e-6
        assert np.abs(obj - grip[:2]).max() <= c.obj_range + 1e-6
        # objects rest on the table at the setup height
        assert np.allclose(states.obs["observation"][:, 5], env.fm.height_offset, atol=1e-6)
    if c.target_in_the_air and c.has_object:
        in_air = goals[:, 2] > env.fm.height_offset + 1e-6
        # half the goals in the air: binomial(2000, 0.5) has sd 22, so 4.5 sd is +-100
        assert abs(in_air.sum() - 1000) < 100
        assert goals[:, 2].max() <= env.fm.height_offset + 0.45 + 1e-6
        ref_air = ref_goals[:, 2] > ref_goals[:, 2].min() + 1e-6
        assert stats.ks_2samp(goals[in_air, 2], ref_goals[ref_air, 2]).pvalue > 1e-3
    # every reset draws a fresh object and goal
    assert len(np.unique(goals[:, :2], axis=0)) == 2000


def test_reset_observation_equals_a_forward_pass(task):
    """reset_to builds its observation analytically; a full MuJoCo forward pass must agree."""
    env = fetch_env(task)
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    d = mujoco.MjData(env.fm.mj_model)
    d.qpos[:] = np.asarray(state.pipeline_state.qpos)
    d.qvel[:] = np.asarray(state.pipeline_state.qvel)
    mujoco.mj_forward(env.fm.mj_model, d)
    obs = np.asarray(state.obs["observation"])
    assert np.allclose(obs[0:3], d.site_xpos[env.fm.grip_site], atol=1e-5)
    if env.config.has_object:
        assert np.allclose(obs[3:6], d.site_xpos[env.fm.object_site], atol=1e-5)
        assert np.allclose(obs[6:9], d.site_xpos[env.fm.object_site] - d.site_xpos[env.fm.grip_site], atol=1e-5)


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
# -- observation layout ---------------------------------------------------------------------------
def test_observation_slices_mean_what_the_original_means(task, impl):
    """Replays the original's obs-layout run (object tossed and tumbling) and checks every slice."""
    env = fetch_env(task, impl)
    ours = fetch_run(task, impl)["sequences"]["obs_layout"]["obs"][:6]
    ref = lambda k: _ref(task, f"obs_layout/{k}")
    # positions and velocities over the run's first 5 steps: within the free-space bound
    tol = 5e-3
    assert np.abs(ours[:, 0:3] - ref("grip_xpos")).max() < tol
    assert np.abs(ours[:, 0:3] - ref("obs")[:, 0:3]).max() < tol
    if env.config.has_object:
        fingers, fvel, gvel = slice(9, 11), slice(23, 25), slice(20, 23)
        assert np.abs(ours[:, 3:6] - ref("object_xpos")).max() < tol
        assert np.allclose(ours[:, 6:9], ours[:, 3:6] - ours[:, 0:3], atol=1e-6)
        assert np.abs(ours[:, 11:14] - ref("object_euler")).max() < 0.05
        assert np.abs(ours[:, 14:17] - (ref("object_velp") - ref("grip_velp"))).max() < tol
        assert np.abs(ours[:, 17:20] - ref("object_velr")).max() < 0.02
        # the tossed object really moves, so the velocity checks above are not on zeros
        assert np.abs(ref("object_velr")).max() > 0.05 and np.abs(ref("object_velp")).max() > 0.01
    else:
        fingers, fvel, gvel = slice(3, 5), slice(8, 10), slice(5, 8)
    assert np.abs(ours[:, fingers] - ref("finger_qpos")).max() < 1e-3
    assert np.abs(ours[:, gvel] - ref("grip_velp")).max() < tol
    assert np.abs(ours[:, fvel] - ref("finger_qvel")).max() < 1e-3


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
@pytest.mark.parametrize("task", ["FetchReach", "FetchPush"])
def test_velocities_are_site_velocities_times_dt(task, impl):
    """On our own states, velocity slices equal MuJoCo's site velocities (mj_objectVelocity) x 0.04."""
    env = fetch_env(task, impl)
    run = fetch_run(task, impl)["random"]
    m, d = env.fm.mj_model, mujoco.MjData(env.fm.mj_model)
    for t in (5, 30, 50):
        d.qpos[:], d.qvel[:] = run["qpos"][0, t], run["qvel"][0, t]
        mujoco.mj_forward(m, d)
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, env.fm.grip_site, vel, 0)
        obs = run["obs"][0, t]
        gvel = slice(20, 23) if env.config.has_object else slice(5, 8)
        assert np.allclose(obs[gvel], vel[3:] * 0.04, atol=1e-5)
        assert np.allclose(obs[0:3], d.site_xpos[env.fm.grip_site], atol=1e-5)
        if env.config.has_object:
            ovel = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, env.fm.object_site, ovel, 0)
            assert np.allclose(obs[14:17], (ovel[3:] - vel[3:]) * 0.04, atol=1e-5)
            assert np.allclose(obs[17:20], ovel[:3] * 0.04, atol=1e-5)


# -- control fidelity -----------------------------------------------------------------------------
def test_free_space_model_follows_the_original(task):
    """The reimplemented MJCF, stepped by MuJoCo's C engine, follows the original's grip path to 0.1 mm.

    The original MJCF itself, stepped by this MuJoCo (3.17; the recording is 3.11's), ends 0.047-0.062 mm
    from its recorded paths; the same MJCF without the base's floor support, or with the base welded to
    the world (``base="fixed"``), 0.25-1.2 mm.
    """
    env = fetch_env(task)
    arrays, meta = reference()
    free = [n for n in fidelity.sequences(arrays, task) if n.startswith("free_")]
    assert len(free) >= 2
    for name in free:
        path = fidelity.replay_mujoco(env, arrays, meta, name)
        dev = np.linalg.norm(path - _ref(task, f"{name}/grip"), axis=1)
        assert dev.max() <= 1e-4, (name, dev.max())


def test_a_fixed_base_drops_the_slides_and_the_floor_support():
    floor, fixed = fetch_env("FetchPush"), envs.make("FetchPush", impl="c", base="fixed")
    mf, mx = floor.fm.mj_model, fixed.fm.mj_model
    assert (mx.nq, mx.nv, mx.npair) == (mf.nq - 3, mf.nv - 3, mf.npair - 1)
    # the same place: the grip after the setup agrees to the setup's sensitivity, not to the 0.405 m slide
    assert np.abs(fixed.fm.initial_grip - floor.fm.initial_grip).max() < 1e-3
    arrays, meta = reference()
    dev = np.linalg.norm(fidelity.replay_mujoco(fixed, arrays, meta, "free_sine") - _ref("FetchPush", "free_sine/grip"), axis=1)
    assert 3e-4 < dev.max() < 3e-3  # the trade the option documents


# MJX-JAX: its bound. MJX without the C engine's weld reference term (envs.fetch.physics)
# drifted 7-12 mm here; with it the MJX env's free-space paths stay within 1.5 mm. MuJoCo C: the bound of
# the same MJCF stepped in float64 (test_free_space_model_follows_the_original; MJX-Warp's is 0.25 mm).
FREE_SPACE_BOUND = {"jax": 5e-3, "c": 1e-4}
# MuJoCo C with the state rounded to float32 between control steps, against it in float64: 0.17-0.40 um here
FLOAT32_STATE_BOUND = 2e-6


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
def test_free_space_env_follows_the_original(task, impl):
    env = fetch_env(task, impl)
    arrays, meta = reference()
    run = fetch_run(task, impl)
    dev = fidelity.compare(env, arrays, run)
    free = [n for n in dev if n.startswith("free_")]
    assert len(free) >= 2
    for name in free:
        assert dev[name]["grip_max"] <= FREE_SPACE_BOUND[impl], (name, dev[name])
        assert dev[name]["finger_max"] <= 2e-3, (name, dev[name])
        if impl == "c":
            c_path = fidelity.replay_mujoco(env, arrays, meta, name)
            vs_float64 = np.linalg.norm(run["sequences"][name]["obs"][:, 0:3] - c_path, axis=1).max()
            assert vs_float64 <= FLOAT32_STATE_BOUND, (name, vs_float64)


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
def test_gripper_opens_and_closes_like_the_original(impl):
    env = fetch_env("FetchPickAndPlace", impl)
    ours = fetch_run("FetchPickAndPlace", impl)["sequences"]["free_gripper"]["obs"][:, 9:11]
    ref = _ref("FetchPickAndPlace", "free_gripper/obs")[:, 9:11]
    assert ours[15].min() > 0.045 and ref[15].min() > 0.045  # open after 15 steps of +1
    assert ours[30].max() < 0.005 and ref[30].max() < 0.005  # closed after 15 steps of -1
    assert np.abs(ours - ref).max() < 2e-3
    assert env.fm.finger_act.size == 2


# Where the pushed and the grasped object land, off the original's: MJX-JAX 1.2 and 0.7 mm, MuJoCo C 0.4 and
# 0.7 mm (MJX-Warp: 1.3 and 0.7 mm, bounded at 20 mm in tests/test_warp.py)
CONTACT_BOUND = {"jax": 0.02, "c": 2e-3}


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
def test_scripted_push_moves_the_object_where_the_original_does(impl):
    arrays, _ = reference()
    dev = fidelity.compare(fetch_env("FetchPush", impl), arrays, fetch_run("FetchPush", impl))["push"]
    assert dev["object_moved_ref"] > 0.05 and dev["object_moved"] > 0.05
    assert dev["object_final"] <= CONTACT_BOUND[impl], dev


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
def test_scripted_grasp_lifts_the_object_in_both(impl):
    arrays, _ = reference()
    dev = fidelity.compare(fetch_env("FetchPickAndPlace", impl), arrays, fetch_run("FetchPickAndPlace", impl))["grasp"]
    assert dev["lift_ref"] > 0.05 and dev["lift"] > 0.05, dev
    assert dev["object_final"] <= CONTACT_BOUND[impl], dev


SLIDE_BOUND = {"jax": 0.1, "c": 0.02}


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
def test_slide_strike_sends_the_puck_sliding_as_in_the_original(impl):
    arrays, _ = reference()
    dev = fidelity.compare(fetch_env("FetchSlide", impl), arrays, fetch_run("FetchSlide", impl))["strike"]
    assert dev["object_moved_ref"] > 0.2 and dev["object_moved"] > 0.2
    # MJX-JAX's puck is a 16-gon prism, which MuJoCo C (float64) lands 34 mm from the original after 516 mm: a
    # sliding puck amplifies any difference. MuJoCo C's is the original's cylinder with model.puck_contacts:
    # 17.9 mm off (libccd's contacts: 19.5 mm; MuJoCo 3.17's native multicontact, with the earlier pairs' margin
    # 0: 72 mm)
    assert dev["object_final"] <= SLIDE_BOUND[impl], dev


def c_contacts(m: mujoco.MjModel, qpos: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """MuJoCo C's contacts at ``qpos`` of the Slide model ``m``: ``{(geom, geom): [n, 3] normals}``, names sorted."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    out = {}
    for geoms, frame in zip(d.contact.geom, d.contact.frame):
        key = tuple(sorted(m.geom(int(g)).name for g in geoms))
        out[key] = np.concatenate([out.get(key, np.zeros((0, 3))), frame[None, :3]])
    return out


def test_a_finger_edge_pushes_the_puck_towards_its_axis_on_mujoco_c():
    """``model.puck_contacts`` on MuJoCo C: a finger's front-outer edge pressed into the puck's side, the puck's
    centre 30 degrees off the front face's normal, makes one contact whose normal runs from the edge to the puck's
    axis (as the original's MuJoCo 3.11 has it), where MuJoCo 3.17's multicontact gives two with a face's normal;
    the resting puck stands on four table contacts."""
    env = fetch_env("FetchSlide", "c")
    qpos, towards = finger_edge_in_puck(env)
    pair = ("object0", "robot0:r_gripper_finger_link")
    ours = c_contacts(env.fm.mj_model, qpos)
    assert len(ours[pair]) == 1
    assert np.degrees(np.arccos(abs(ours[pair][0, :2] @ towards))) < 6.0, ours[pair]
    assert len(ours[("object0:base", "table0")]) == 4
    multi = copy.deepcopy(env.fm.mj_model)
    multi.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    native = c_contacts(multi, qpos)[pair]
    assert len(native) == 2 and np.degrees(np.arccos(abs(native[0, :2] @ towards))) > 25.0, native


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
# -- stability ------------------------------------------------------------------------------------
def test_random_actions_stay_physical(task, impl):
    env = fetch_env(task, impl)
    run = fetch_run(task, impl)["random"]
    obs, qpos = run["obs"], run["qpos"]
    assert np.isfinite(obs).all() and np.isfinite(qpos).all()
    assert run["diverged"].sum() == 0
    fingers = qpos[..., env.fm.finger_qpos_adr]
    # the finger limits [0, 50 mm] are soft: under random actions the original's own fingers
    # pass them by ~2 mm (PickAndPlace: -2.1 to 56.5 mm over 256 episodes; blocked grippers stay at their reset value,
    # up to 1.6 mm)
    low, high = _ref(task, "random/finger_range")
    assert low - 1e-3 < fingers.min() and fingers.max() < high + 1e-3, (fingers.min(), fingers.max(), low, high)
    if env.config.has_object:
        obj = obs[..., 3:6]
        table = env.fm.mj_model.geom("table0")
        centre = env.fm.mj_model.body("table0").pos
        over = np.all(np.abs(obj[..., :2] - centre[:2]) < table.size[:2] - 0.03, axis=-1)
        # over the table the object rests on its top, where the gripper can press it in: the original's own
        # objects dip into the table under random actions (FetchSlide's puck 40 mm in one of 256 episodes, 5 mm
        # in one of 20), so each episode's lowest point is held to the original's per-episode lows
        lows = np.where(over, obj[..., 2], np.inf).min(axis=1)
        ref_lows = _ref(task, "random/object_z_low_over_table")
        assert np.isfinite(lows).all()
        assert lows.min() > ref_lows.min() - 0.005, (lows.min(), ref_lows.min())
        # typically at rest on the top: a sunken resting object fails here
        assert np.median(lows) > np.percentile(ref_lows, 10), (np.median(lows), np.percentile(ref_lows, 10))
        assert obj[..., 2].min() > 0.0


@pytest.mark.mjx_replay
@pytest.mark.parametrize("impl", REPLAYED)
def test_divergence_is_detected_and_reset(impl):
    for task in ("FetchPush", "FetchReach"):
        env = fetch_env(task, impl)
        kick = fetch_run(task, impl)["sequences"]["kick"]
        assert kick["diverged"][0] == 1.0
        assert np.isfinite(kick["obs"]).all()
        arm = slice(0, env.fm.finger_qpos_adr[0])
        assert np.allclose(kick["qpos"][1][arm], env.fm.qpos0[arm], atol=1e-6)
        assert kick["diverged"][1:].sum() == 0


def test_vmap_any_batch_and_point_env():
    env = envs.make("PointReach")
    for n in (1, 7):
        s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))
        s = jax.vmap(env.step)(s, jnp.ones((n, 2)))
        assert s.obs["observation"].shape == (n, 4) and s.reward.shape == (n,)
    r = env.compute_reward(jnp.zeros((3, 5, 2)), jnp.full((3, 5, 2), 0.05))
    assert r.shape == (3, 5) and np.all(r == 0)
    assert np.all(env.compute_reward(jnp.zeros(2), jnp.ones(2)) == -1)
