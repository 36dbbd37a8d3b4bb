"""Test setup: CPU only, float32, offscreen MuJoCo rendering, and one compiled MJX Fetch env per task per session."""

import os

os.environ["JAX_PLATFORMS"] = "cpu"
# before any test module imports MuJoCo (which picks its GL backend on import), as phes_jax.render does
os.environ.setdefault("MUJOCO_GL", "egl")

import functools  # noqa: E402

import pytest  # noqa: E402

FETCH_TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")


@functools.lru_cache(maxsize=None)
def fetch_env(name: str):
    """One env object per task per session, so jitted functions keyed on it compile once."""
    import envs

    return envs.make(name)


@functools.lru_cache(maxsize=None)
def reference():
    """The original's recorded data (``tests/data/fetch_reference.*``)."""
    from envs.fetch import fidelity

    return fidelity.load_reference()


@functools.lru_cache(maxsize=None)
def fetch_run(name: str):
    """Every recorded run, a divergence kick and 16 random-action episodes of ``name``, once per session."""
    from envs.fetch import fidelity

    arrays, meta = reference()
    return fidelity.run_task(fetch_env(name), arrays, meta, n_random=16)


def control_start(env):
    """``(m, d)``: MuJoCo C data at the start of ``env``'s first recorded free-space run, with its first
    action applied to the mocap (what one control step of the env steps from)."""
    import mujoco
    import numpy as np

    from envs.fetch import fidelity
    from envs.fetch.env import GRIPPER_QUAT, MAX_POS_DELTA

    arrays, meta = reference()
    p, name = fidelity.PREFIX[env.name], fidelity.sequences(arrays, env.name)[0]
    m = env.fm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = fidelity.map_state(env, meta, arrays[f"{p}/{name}/start_qpos"], arrays[f"{p}/{name}/start_qvel"])
    mujoco.mj_forward(m, d)
    a = np.clip(arrays[f"{p}/{name}/actions"][0], -1.0, 1.0)
    d.mocap_pos[0] = d.xpos[env.fm.gripper_body] + a[:3] * MAX_POS_DELTA
    d.mocap_quat[0] = d.xquat[env.fm.gripper_body] + GRIPPER_QUAT
    return m, d


@pytest.fixture(params=FETCH_TASKS)
def task(request):
    return request.param
