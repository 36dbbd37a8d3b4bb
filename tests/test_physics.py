"""``envs.fetch.physics.substep`` takes the C engine's steps: ``mjx.step`` alone does not."""

import jax
import mujoco
import numpy as np
import pytest
from conftest import control_start, fetch_env
from mujoco import mjx

from envs.fetch import physics


def _start(task: str):
    env = fetch_env(task, "jax")
    return (env, *control_start(env))


def _run(step, mx, dx, n):
    return jax.jit(lambda d: jax.lax.fori_loop(0, n, lambda _, x: step(mx, x), d))(dx)


@pytest.mark.slow
def test_substep_follows_mj_step_where_mjx_step_drifts():
    env, m, d = _start("FetchReach")
    mx, dx = env.sys, mjx.put_data(m, d)
    n = env.config.n_substeps
    ours = _run(physics.substep, mx, dx, n)
    plain = _run(mjx.step, mx, dx, n)
    mujoco.mj_step(m, d, nstep=n)
    err = lambda x: float(np.abs(np.asarray(x.qvel) - d.qvel).max())
    # float32: one control step (20 substeps) of the corrected step stays at rounding level;
    # without the Jdot*v weld term the arm's velocities are off by ~2e-2 rad/s after 20 substeps
    assert err(ours) < 2e-4, err(ours)
    assert err(plain) > 5e-3, err(plain)
    assert float(np.abs(np.asarray(ours.qpos) - d.qpos).max()) < 1e-5


def test_weld_jdotv_is_the_c_engines_reference_term():
    """The correction equals what MuJoCo C adds to the weld rows' reference acceleration."""
    env, m, d = _start("FetchReach")
    mujoco.mj_step(m, d)  # the arm moves: Jdot * v is not zero
    mujoco.mj_forward(m, d)
    kbip = d.efc_KBIP.reshape(-1, 4)[:6]
    without = -kbip[:, 1] * d.efc_vel[:6] - kbip[:, 0] * kbip[:, 2] * (d.efc_pos[:6] - d.efc_margin[:6])
    c_term = d.efc_aref[:6] - without
    mx = env.sys
    # jitted: MJX's forward stages dispatched op by op take several times one compile of them on a CPU
    jdotv = jax.jit(lambda x: physics.weld_jdotv(mx, mjx.fwd_velocity(mx, mjx.fwd_position(mx, x)), 0))
    ours = -np.asarray(jdotv(mjx.put_data(m, d)))
    assert np.abs(c_term).max() > 1e-2  # the term matters here
    np.testing.assert_allclose(ours, c_term, atol=2e-4 * np.abs(c_term).max() + 1e-6)


def test_check_model_refuses_what_substep_does_not_cover():
    env = fetch_env("FetchReach", "jax")
    m = env.fm.mj_model
    physics.check_model(m, "jax")
    spec = mujoco.MjSpec.from_string(
        "<mujoco><option integrator='RK4'/><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="Euler"):
        physics.check_model(spec.compile(), "jax")
