"""The Fetch tasks on MuJoCo's C engine (``impl="c"``): the choice, exactness against ``mj_step``, vmap and resets.

The recorded runs are replayed on it in ``tests/test_fetch_env.py``, and
``tests/test_run.py`` trains on it under vmapped seeds and resumes a killed run.
"""

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.base import ConfigError
from envs.fetch import c_engine, fidelity, physics
from tests.conftest import FETCH_TASKS, control_start, fetch_env, reference

ROOT = Path(__file__).resolve().parents[1]
CONTROL_STEPS = 5


# -- choosing the implementation -------------------------------------------------------------------
def test_auto_is_c_on_the_cpu_and_the_choice_is_recorded():
    assert envs.make("FetchReach").config.impl == "c"
    assert envs.resolve("FetchPush", {}) == {"impl": "c"}
    env = fetch_env("FetchSlide")
    assert (env.config.impl, env.config.puck, env.physics) == ("c", "cylinder", "mujoco-c")
    assert env.fm.mj_model.geom("object0").type == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert not env.shards_over_devices and env.sized_for(64) is env


def test_c_on_a_gpu_is_a_clear_error(monkeypatch):
    gpu = types.SimpleNamespace(platform="gpu", client=types.SimpleNamespace(platform_version="cuda 12.8"))
    monkeypatch.setattr(physics.jax, "devices", lambda: [gpu])
    with pytest.raises(ConfigError, match=r"'impl'.*'c' steps MuJoCo's C engine on the host.*not gpu.*impl='warp'"):
        physics.resolve_impl("c")
    monkeypatch.setattr(physics, "warp_available", lambda: True)
    assert physics.resolve_impl("auto") == "warp"
    monkeypatch.setattr(physics, "warp_available", lambda: False)
    assert physics.resolve_impl("auto") == "jax"


# -- the engine -----------------------------------------------------------------------------------
def _pin(env) -> np.ndarray:
    return env.fm.finger_qpos_adr if env.config.block_gripper else np.zeros(0, np.int32)


def _mj_control_step(env, m, d) -> None:
    """What the original does after setting the controls: the substeps, then blocked fingers pinned and mj_forward."""
    mujoco.mj_step(m, d, nstep=env.config.n_substeps)
    if env.config.block_gripper:
        d.qpos[env.fm.finger_qpos_adr] = 0.0
        mujoco.mj_forward(m, d)


def _differences(ours, d: mujoco.MjData) -> dict[str, float]:
    """Largest difference of each state and derived field of ``ours`` (``mjx.Data``) from ``d``."""
    names = [name for name, _ in c_engine.STATE] + list(c_engine.DERIVED)
    diff = {n: np.abs(np.ravel(np.asarray(getattr(ours, n), np.float64)) - np.ravel(getattr(d, n))) for n in names}
    return {n: float(x.max(initial=0.0)) for n, x in diff.items()}


def float64_differences(task: str) -> dict:
    """Run with ``jax_enable_x64`` (float64 ``mjx.Data``): how far the env's physics on MuJoCo C is from
    MuJoCo C itself over ``CONTROL_STEPS`` control steps of a recorded run, per field. ``substeps``: the
    substeps (``physics.advance``) against ``mj_step`` and the pin, the controls set alike in both (by numpy,
    ``fidelity.set_controls``); ``control``: the env's control steps (``physics_step``: the control law in
    XLA, then the substeps) against ``fidelity.replay_c``'s."""
    env, fm = fetch_env(task), fetch_env(task).fm
    m, d = control_start(env)
    arrays, meta = reference()
    p, name = fidelity.PREFIX[task], fidelity.sequences(arrays, task)[0]
    actions = arrays[f"{p}/{name}/actions"][:CONTROL_STEPS]
    substeps = jax.jit(lambda x: physics.advance(env.sys, x, env.config.n_substeps, _pin(env)))
    ours = c_engine.put_data(m, d)
    for i, a in enumerate(actions):
        if i:
            fidelity.set_controls(d, a, fm.gripper_body, fm.finger_act, fm.finger_qpos_adr, env.config.block_gripper)
        ours = substeps(ours.replace(ctrl=d.ctrl, mocap_pos=d.mocap_pos, mocap_quat=d.mocap_quat))
        _mj_control_step(env, m, d)
    result = {"dtype": str(ours.qpos.dtype), "moved": float(np.abs(d.qvel).max()), "substeps": _differences(ours, d)}

    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = fidelity.map_state(env, meta, arrays[f"{p}/{name}/start_qpos"], arrays[f"{p}/{name}/start_qvel"])
    mujoco.mj_forward(m, d)
    data, step = c_engine.put_data(m, d), jax.jit(env.physics_step)
    for a in actions:
        data = step(data, jnp.asarray(a))
    fidelity.replay_c(m, d, actions, fm.grip_site, fm.gripper_body, fm.finger_act, fm.finger_qpos_adr,
                      env.config.block_gripper, env.config.n_substeps)  # fmt: skip
    result["control"] = _differences(data, d)
    return result


@pytest.fixture(scope="module")
def float64_runs() -> dict:
    """``float64_differences`` of every task, from one subprocess with float64 JAX."""
    code = f"import json; from tests.test_c_engine import float64_differences as f; print(json.dumps({{t: f(t) for t in {FETCH_TASKS!r}}}))"
    env = {**os.environ, "JAX_ENABLE_X64": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("task", FETCH_TASKS)
def test_one_control_step_is_mj_step_exactly_in_float64(float64_runs, task):
    """After 5 control steps every state field (time, qpos, qvel, the warm start, ...) and every derived
    field the env reads is bit-identical to ``mj_step``'s: the same engine from the same state (a warm start
    dropped between control steps moves qvel by 2e-15 to 5e-15 here: not bit-identical)."""
    run = float64_runs[task]
    assert run["dtype"] == "float64" and run["moved"] > 0.05  # the arm moves
    assert all(v == 0.0 for v in run["substeps"].values()), run["substeps"]
    # the control law (mocap = gripper pose + 0.05 a) runs in XLA, which fuses the multiply-add: one
    # rounding instead of numpy's two moves the mocap target by an ulp, and the paths by ~1e-13 after 5 steps
    assert max(run["control"].values()) < 1e-11, run["control"]


@pytest.mark.parametrize("task", FETCH_TASKS)
def test_one_control_step_in_float32_is_mj_step_to_float32_rounding(task):
    """The default float32 state: the C engine steps in float64 from the rounded state, so one control step
    is ``mj_step``'s to float32 rounding (MJX-Warp's bounds, tests/test_warp.py: 2e-3 rad/s and 1e-4 rad)."""
    env = fetch_env(task)
    m, d = control_start(env)
    ours = jax.jit(lambda x: physics.advance(env.sys, x, env.config.n_substeps, _pin(env)))(c_engine.put_data(m, d))
    assert ours.qpos.dtype == jnp.float32
    _mj_control_step(env, m, d)
    assert np.abs(np.asarray(ours.qpos) - d.qpos).max() < 1e-6
    assert np.abs(np.asarray(ours.qvel) - d.qvel).max() < 2e-5
    assert np.abs(np.asarray(ours.site_xpos) - d.site_xpos).max() < 1e-6


def test_results_do_not_depend_on_the_threads_or_the_batch():
    """An env alone, or among others on one or two threads, steps to the same bits."""
    env = fetch_env("FetchPush")
    data = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(2), 6)).pipeline_state
    move = jax.random.uniform(jax.random.PRNGKey(3), data.mocap_pos.shape, minval=-0.05, maxval=0.05)
    data = data.replace(mocap_pos=data.mocap_pos + move)

    def qpos(engine, d):
        return np.asarray(jax.jit(jax.vmap(lambda x: physics.advance(engine, x, 20, _pin(env)).qpos))(d))

    one, two = (c_engine.Engine(env.fm.mj_model, n) for n in (1, 2))
    batch = qpos(one, data)
    assert np.abs(batch - batch[0]).max() > 1e-3  # the envs differ
    np.testing.assert_array_equal(batch, qpos(two, data))
    np.testing.assert_array_equal(batch[4:5], qpos(two, jax.tree.map(lambda x: x[4:5], data)))


# -- vmap, resets and the divergence guard --------------------------------------------------------
def test_nested_vmap_scan_and_the_guard_reset_only_the_diverged_env():
    """Seeds x envs (two vmaps) in a scan are one callback per step; an env MuJoCo C resets itself (a qvel
    past its limit of 1e10) and one the guard catches (1e5 > max_qvel) are replaced by fresh resets, the
    others run on as they would alone."""
    env = fetch_env("FetchPush")
    keys = jax.random.split(jax.random.PRNGKey(7), 6).reshape(2, 3, -1)
    states = jax.vmap(jax.vmap(env.reset))(keys)
    kick = np.zeros((2, 3))
    kick[0, 1], kick[1, 2] = 1e12, 1e5
    actions = jax.random.uniform(jax.random.PRNGKey(8), (4, 2, 3, env.action_size), minval=-1, maxval=1)

    def episode(kick):
        qvel = states.pipeline_state.qvel.at[..., env.fm.object_qvel_adr].add(jnp.asarray(kick, jnp.float32))
        s = states.replace(pipeline_state=states.pipeline_state.replace(qvel=qvel))

        def body(s, a):
            s = jax.vmap(jax.vmap(env.step))(s, a)
            return s, (s.obs["observation"], s.pipeline_state.qpos, s.metrics["diverged"])

        return jax.lax.scan(body, s, actions)[1]

    run = jax.jit(episode)
    obs, qpos, diverged = map(np.asarray, run(kick))
    calm_obs, _, calm_div = map(np.asarray, run(np.zeros((2, 3))))
    assert np.isfinite(obs).all() and np.isfinite(qpos).all()
    assert calm_div.sum() == 0
    assert diverged[0].tolist() == [[0, 1, 0], [0, 0, 1]] and diverged[1:].sum() == 0
    keep = kick == 0
    np.testing.assert_array_equal(obs[:, keep], calm_obs[:, keep])
    arm = slice(0, env.fm.object_qpos_adr)
    for i, j in ((0, 1), (1, 2)):
        np.testing.assert_allclose(qpos[0, i, j, arm], env.fm.qpos0[arm], atol=1e-6)  # reset to the setup arm
