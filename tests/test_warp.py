"""The Fetch tasks on MJX-Warp (``impl="warp"``), on the CPU: the engine, resets and merges, fidelity, buffer sizes.

MJX-Warp runs here through warp-lang's CPU kernels (the ``warp`` extra); its
kernels compile once per machine (``~/.cache/warp``) and each call costs about
the same for 1 or 64 worlds, so the replays run every episode of a task in
one vmapped rollout (``fidelity.run_task``).
"""

import copy
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import FETCH_TASKS, control_start, finger_edge_in_puck, reference

import envs
from envs.base import ConfigError
from envs.fetch import fidelity, model, physics

pytestmark = pytest.mark.warp
WORLDS = 64


@functools.lru_cache(maxsize=None)
def warp_env(task: str, **overrides):
    return envs.make(task, impl="warp", worlds=WORLDS, **overrides)


@functools.lru_cache(maxsize=None)
def warp_run(task: str):
    arrays, meta = reference()
    return fidelity.run_task(warp_env(task), arrays, meta, n_random=16)


# -- choosing the implementation -------------------------------------------------------------------
def test_the_choice_is_recorded_and_sets_the_puck():
    assert envs.resolve("FetchPush", {"impl": "warp", "obj_range": 0.1}) == {"impl": "warp", "obj_range": 0.1}
    assert envs.resolve("PointReach", {"arena": 1.0}) == {"arena": 1.0}
    env = warp_env("FetchSlide")
    assert (env.config.impl, env.config.puck, env.physics) == ("warp", "cylinder", "mjx-warp")
    assert env.fm.mj_model.geom("object0").type == mujoco.mjtGeom.mjGEOM_CYLINDER
    jax_env = envs.make("FetchSlide", impl="jax")
    assert (jax_env.config.puck, jax_env.physics) == ("prism", "mjx-jax")
    assert jax_env.fm.mj_model.geom("object0").type == mujoco.mjtGeom.mjGEOM_MESH
    assert not env.shards_over_devices and jax_env.shards_over_devices


def test_bad_choices_are_clear_errors(monkeypatch):
    with pytest.raises(ConfigError, match="'impl'.*one of"):
        envs.make("FetchPush", impl="cuda")
    with pytest.raises(ConfigError, match="'puck'.*needs impl='c' or 'warp'"):
        envs.make("FetchSlide", impl="jax", puck="cylinder")
    with pytest.raises(ConfigError, match="'worlds'"):
        envs.make("FetchPush", worlds=0)
    monkeypatch.setattr(physics, "warp_available", lambda: False)
    with pytest.raises(ConfigError, match=r"warp-lang.*pip install -e '\.\[warp\]'"):
        envs.make("FetchPush", impl="warp")
    assert envs.make("FetchPush", impl="auto").config.impl == "c"  # on the CPU


# -- the engine -----------------------------------------------------------------------------------
@pytest.mark.parametrize("task", FETCH_TASKS)
def test_one_control_step_is_mj_step(task):
    """20 substeps of MJX-Warp in float32 against MuJoCo C from the same state and controls."""
    env = warp_env(task)
    m, d = control_start(env)
    mx, dx = physics.place(m, d, "warp", worlds=1)
    n = env.config.n_substeps
    ours = jax.jit(lambda x: jax.lax.fori_loop(0, n, lambda _, y: physics.substep(mx, y), x))(dx)
    mujoco.mj_step(m, d, nstep=n)
    assert np.abs(np.asarray(d.qvel)).max() > 0.05  # the arm moves
    # float32 against float64 after 20 substeps of 10 solver iterations: up to ~1e-3 rad/s and 3e-5 rad;
    # MJX-JAX without the C engine's weld term was ~2e-2 rad/s off here (tests/test_physics.py)
    assert np.abs(np.asarray(ours.qvel) - d.qvel).max() < 2e-3
    assert np.abs(np.asarray(ours.qpos) - d.qpos).max() < 1e-4


def test_check_model_refuses_collisions_it_cannot_bound():
    env = warp_env("FetchReach")
    physics.check_model(env.fm.mj_model, "warp")
    spec = mujoco.MjSpec.from_string(
        "<mujoco><worldbody><geom type='plane' size='1 1 1'/><body><freejoint/><geom size='.1'/></body>"
        "</worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="explicit <pair>"):
        physics.check_model(spec.compile(), "warp")
    with pytest.raises(ValueError, match="one of"):
        physics.check_model(env.fm.mj_model, "cpp")


# -- resets, merges and the divergence guard on shared-pool Data ------------------------------------
def _kicked_batch(env, kick: np.ndarray, steps: int):
    """``len(kick)`` envs from one reset key each; those with ``kick`` start at a velocity no simulation survives."""
    n = len(kick)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(7), n))
    qvel = states.pipeline_state.qvel.at[:, env.fm.object_qvel_adr].set(jnp.where(jnp.asarray(kick), 1e5, 0.0))
    states = states.replace(pipeline_state=states.pipeline_state.replace(qvel=qvel))
    actions = jax.random.uniform(jax.random.PRNGKey(8), (steps, n, env.action_size), minval=-1, maxval=1)

    def body(s, a):
        s = jax.vmap(env.step)(s, a)
        return s, (s.obs["observation"], s.pipeline_state.qpos, s.metrics["diverged"], s.metrics["overflow"])

    return jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])(states, actions)


def test_guard_resets_only_the_diverged_worlds():
    """``Data.where`` merges per-world fields and keeps the shared contact pool: the other worlds run on unchanged."""
    env = warp_env("FetchPush")
    kick = np.array([False, True, False, False])
    obs, qpos, diverged, overflow = map(np.asarray, _kicked_batch(env, kick, steps=4))
    calm_obs, calm_qpos, calm_div, _ = map(np.asarray, _kicked_batch(env, np.zeros(4, bool), steps=4))
    assert diverged[0].tolist() == [0, 1, 0, 0] and diverged[1:].sum() == 0 and calm_div.sum() == 0
    assert overflow.sum() == 0
    assert np.isfinite(obs).all() and np.isfinite(qpos).all()
    keep = ~kick
    # contacts (the block on the table) are in play for every world, and the kicked one changes none of theirs
    np.testing.assert_allclose(obs[:, keep], calm_obs[:, keep], atol=1e-6)
    arm = slice(0, env.fm.object_qpos_adr)
    assert np.allclose(qpos[0, 1, arm], env.fm.qpos0[arm], atol=1e-6)  # reset to the setup arm


def test_reset_is_the_setup_state_and_a_forward_pass():
    env = warp_env("FetchPickAndPlace")
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    d = mujoco.MjData(env.fm.mj_model)
    d.qpos[:] = np.asarray(state.pipeline_state.qpos)
    mujoco.mj_forward(env.fm.mj_model, d)
    obs = np.asarray(state.obs["observation"])
    assert np.allclose(obs[0:3], d.site_xpos[env.fm.grip_site], atol=1e-5)
    assert np.allclose(obs[3:6], d.site_xpos[env.fm.object_site], atol=1e-5)
    assert state.pipeline_state._impl.contact__dist.shape == (model.bounds(env.fm.mj_model).contacts * WORLDS,)


# -- buffer sizes -----------------------------------------------------------------------------------
def test_contact_and_row_bounds_hold_in_contact_heavy_episodes():
    """The recorded push and grasp, fingers pressed into the table, and random episodes never exceed the bounds."""
    env = warp_env("FetchPickAndPlace")
    b = model.bounds(env.fm.mj_model)
    arrays, meta = reference()
    p = fidelity.PREFIX[env.name]
    names = ["grasp", "free_gripper"]
    n_random = 14
    rng = np.random.default_rng(0)
    actions = np.stack([arrays[f"{p}/{n}/actions"] for n in names] + [rng.uniform(-1, 1, (50, 4)) for _ in range(n_random)])
    actions[-4:, :, 2] = -1.0  # drive the last four grippers down into the table
    starts = [fidelity.map_state(env, meta, arrays[f"{p}/{n}/start_qpos"], arrays[f"{p}/{n}/start_qvel"]) for n in names]
    starts += [(env.fm.qpos0, env.fm.qvel0)] * n_random
    goal = np.zeros((len(starts), 3), np.float32)
    qpos, qvel = (np.stack([s[i] for s in starts]) for i in (0, 1))
    states = jax.jit(jax.vmap(fidelity.state_at, in_axes=(None, 0, 0, 0)), static_argnums=0)(env, qpos, qvel, goal)

    def body(s, a):
        s = jax.vmap(env.step)(s, a)
        d = s.pipeline_state._impl
        live = jnp.arange(d.contact__worldid.shape[0]) < d.nacon[0]
        per_world = jnp.zeros(len(starts), jnp.int32).at[d.contact__worldid].add(live.astype(jnp.int32))
        return s, (per_world, d.nefc, s.metrics["overflow"])

    per_world, nefc, overflow = map(
        np.asarray, jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])(states, jnp.swapaxes(jnp.asarray(actions), 0, 1))
    )
    assert overflow.sum() == 0
    assert per_world.max() >= 12, per_world.max()  # the grasp and the pressed fingers make many contacts
    assert per_world.max() <= b.contacts and nefc.max() <= b.rows, (per_world.max(), b.contacts, nefc.max(), b.rows)


def test_an_undersized_contact_pool_is_counted_not_silent():
    env = envs.make("FetchPush", impl="warp", worlds=1)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 8))
    out = jax.jit(jax.vmap(env.step))(states, jnp.zeros((8, 4)))
    assert np.asarray(out.metrics["overflow"]).min() == 1.0  # every world of the call is flagged
    sized = env.sized_for(8)
    assert sized.config.worlds == 8 and env.config.worlds == 1
    out = jax.jit(jax.vmap(sized.step))(jax.vmap(sized.reset)(jax.random.split(jax.random.PRNGKey(0), 8)), jnp.zeros((8, 4)))
    assert np.asarray(out.metrics["overflow"]).max() == 0.0


# -- fidelity against the original (recorded runs) -----------------------------------------------------
# MuJoCo C on this MJCF is 0.047-0.062 mm off the original's free-space paths (MuJoCo 3.17 against the
# recording's 3.11), MJX-Warp 0.003-0.10 mm off MuJoCo C; the base welded to the world (base="fixed")
# would put the paths 1.1 mm off.
FREE_SPACE_VS_ORIGINAL = 2.5e-4
FREE_SPACE_VS_C = 2.5e-4


@pytest.mark.parametrize("task", ["FetchPush", "FetchPickAndPlace"])
def test_free_space_paths_follow_the_original_and_mujoco_c(task):
    env = warp_env(task)
    arrays, meta = reference()
    run = warp_run(task)
    dev = fidelity.compare(env, arrays, run)
    free = [n for n in dev if n.startswith("free_")]
    assert len(free) >= 2
    for name in free:
        assert dev[name]["grip_max"] <= FREE_SPACE_VS_ORIGINAL, (name, dev[name])
        assert dev[name]["finger_max"] <= 2e-3, (name, dev[name])
        c_path = fidelity.replay_mujoco(env, arrays, meta, name)
        vs_c = np.linalg.norm(run["sequences"][name]["obs"][:, 0:3] - c_path, axis=1).max()
        assert vs_c <= FREE_SPACE_VS_C, (name, vs_c)


def test_scripted_push_and_grasp_land_where_the_original_does():
    arrays, _ = reference()
    push = fidelity.compare(warp_env("FetchPush"), arrays, warp_run("FetchPush"))["push"]
    assert push["object_moved_ref"] > 0.05 and push["object_moved"] > 0.05
    assert push["object_final"] <= 0.02, push
    grasp = fidelity.compare(warp_env("FetchPickAndPlace"), arrays, warp_run("FetchPickAndPlace"))["grasp"]
    assert grasp["lift_ref"] > 0.05 and grasp["lift"] > 0.05 and grasp["object_final"] <= 0.02, grasp


def test_scripted_slide_strike_lands_where_the_original_does():
    """The recorded strike ends within 20 mm of the original's after a slide of half a metre, and the resting
    puck stays put in the free-space runs (on one table contact it crept 7.5 mm there)."""
    arrays, _ = reference()
    dev = fidelity.compare(warp_env("FetchSlide"), arrays, warp_run("FetchSlide"))
    assert dev["strike"]["object_moved_ref"] > 0.2 and dev["strike"]["object_moved"] > 0.2
    assert dev["strike"]["object_final"] <= 0.02, dev["strike"]
    for name in ("free_random", "free_sine"):
        assert dev[name]["object_moved"] < 1e-5 and dev[name]["grip_max"] <= FREE_SPACE_VS_ORIGINAL, dev[name]


def puck_contacts(m: mujoco.MjModel, qpos: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """MJX-Warp's contacts at ``qpos`` of the Slide model ``m``: ``{(geom, geom): [n, 3] normals}``, names sorted."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mx, dx = physics.place(m, d, "warp", worlds=1)
    c = jax.jit(lambda x: physics.forward(mx, x))(dx)._impl
    n = int(np.asarray(c.nacon)[0])
    out = {}
    for geoms, frame in zip(np.asarray(c.contact__geom)[:n], np.asarray(c.contact__frame)[:n]):
        key = tuple(sorted(m.geom(int(g)).name for g in geoms))
        out[key] = np.concatenate([out.get(key, np.zeros((0, 3))), frame[:1]])
    return out


def test_a_finger_edge_pushes_the_puck_towards_its_axis():
    """A finger's front-outer edge pressed into the puck's side, the puck's centre 30 degrees off the front face's
    normal: one contact whose normal points along the line from the edge to the puck's axis (as the original's
    MuJoCo 3.11 has it), where MJX-Warp's multicontact gives two with a face's normal; the resting puck stands on
    four table contacts."""
    env = warp_env("FetchSlide")
    m = env.fm.mj_model
    qpos, towards = finger_edge_in_puck(env)

    pair = ("object0", "robot0:r_gripper_finger_link")
    ours = puck_contacts(m, qpos)
    assert len(ours[pair]) == 1
    assert np.degrees(np.arccos(abs(ours[pair][0, :2] @ towards))) < 6.0, ours[pair]
    assert len(ours[("object0:base", "table0")]) == 4
    multi = copy.deepcopy(m)
    multi.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    native = puck_contacts(multi, qpos)[pair]
    assert len(native) == 2 and np.degrees(np.arccos(abs(native[0, :2] @ towards))) > 25.0, native


@pytest.mark.parametrize("task", ["FetchPush", "FetchPickAndPlace"])
def test_random_actions_and_the_kick_stay_physical(task):
    env = warp_env(task)
    run = warp_run(task)
    rnd, kick = run["random"], run["sequences"]["kick"]
    assert np.isfinite(rnd["obs"]).all() and rnd["diverged"].sum() == 0
    assert kick["diverged"][0] == 1.0 and kick["diverged"][1:].sum() == 0 and np.isfinite(kick["obs"]).all()
    obj = rnd["obs"][..., 3:6]
    table = env.fm.mj_model.geom("table0")
    centre = env.fm.mj_model.body("table0").pos
    over = np.all(np.abs(obj[..., :2] - centre[:2]) < table.size[:2] - 0.03, axis=-1)
    assert obj[..., 2][over].min() > 0.4 + 0.015  # never through the table top
