"""Replays the original's recorded runs on the MJX tasks and measures how far they drift apart.

The reference (``tests/data/fetch_reference.npz``, made by
``experiments/reference/generate.py`` in a gymnasium-robotics 1.4.2 side
environment) holds, per task, start states and open-loop action sequences
with the original's observation, qpos and qvel paths. Here each start state
is mapped joint by joint onto the MJX model (the joints the reimplementation
fixes are dropped), every sequence runs in one jitted, vmapped rollout, and
:func:`compare` reduces the paths to the numbers the tests bound and
docs/FIDELITY.md tables.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.base import State
from envs.fetch import physics
from envs.fetch.env import GRIPPER_QUAT, MAX_POS_DELTA, FetchEnv

REFERENCE = Path(__file__).resolve().parents[2] / "tests" / "data" / "fetch_reference"
PREFIX = {"FetchReach": "reach", "FetchPush": "push", "FetchSlide": "slide", "FetchPickAndPlace": "pick_and_place"}
CONTACT_SEQUENCES = {"push", "grasp", "strike"}


def load_reference() -> tuple[dict[str, np.ndarray], dict]:
    """The reference arrays (``name -> array``) and metadata."""
    with np.load(f"{REFERENCE}.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, json.loads(Path(f"{REFERENCE}.json").read_text())


def sequences(arrays: dict[str, np.ndarray], task: str) -> list[str]:
    """Names of the task's recorded 50-step sequences (free-space and contact runs)."""
    prefix = PREFIX[task] + "/"
    names = {k[len(prefix) :].split("/")[0] for k in arrays if k.startswith(prefix) and k.endswith("/actions")}
    return sorted(n for n in names if arrays[f"{prefix}{n}/actions"].shape[0] == 50)


def map_state(env: FetchEnv, meta: dict, qpos_ref: np.ndarray, qvel_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Maps the original's qpos/qvel onto the MJX model by joint name."""
    qpos, qvel = env.fm.qpos0.copy(), env.fm.qvel0.copy()
    map_joints(env.fm.mj_model, meta["tasks"][PREFIX[env.name]], qpos_ref, qvel_ref, qpos, qvel)
    return qpos, qvel


def map_joints(
    m: mujoco.MjModel, info: dict, qpos_ref: np.ndarray, qvel_ref: np.ndarray, qpos: np.ndarray, qvel: np.ndarray
) -> None:
    """Writes the original's qpos/qvel (its joint layout: ``info``, a task of the reference metadata) into
    ``qpos``/``qvel`` of model ``m``, joint by joint by name; every joint of ``m`` must be in the original."""
    ref_q = dict(zip(info["joint_names"], info["joint_qposadr"]))
    ref_v = dict(zip(info["joint_names"], info["joint_dofadr"]))
    width = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}
    for j in range(m.njnt):
        nq, nv = width.get(int(m.jnt_type[j]), (1, 1))
        name = m.joint(j).name
        qpos[m.jnt_qposadr[j] : m.jnt_qposadr[j] + nq] = qpos_ref[ref_q[name] : ref_q[name] + nq]
        qvel[m.jnt_dofadr[j] : m.jnt_dofadr[j] + nv] = qvel_ref[ref_v[name] : ref_v[name] + nv]


def state_at(env: FetchEnv, qpos: jax.Array, qvel: jax.Array, goal: jax.Array) -> State:
    """A reset state moved to ``qpos``/``qvel`` (forward pass run, observation recomputed)."""
    obj_xy = qpos[env.fm.object_qpos_adr : env.fm.object_qpos_adr + 2] if env.config.has_object else None
    state = env.reset_to(obj_xy, goal)
    with jax.default_matmul_precision(env.config.matmul_precision):
        data = physics.forward(env.sys, state.pipeline_state.replace(qpos=qpos, qvel=qvel))
    obs = env._obs(data)
    return state.replace(pipeline_state=data, obs={**state.obs, "observation": obs, "achieved_goal": env._achieved(obs)})


def rollout(env: FetchEnv, state: State, actions: jax.Array) -> dict[str, jax.Array]:
    """Runs ``actions [T, A]`` from ``state``; paths include the start (``T + 1`` rows)."""

    def body(s, a):
        s = env.step(s, a)
        d = s.pipeline_state
        return s, (s.obs["observation"], d.qpos, d.qvel, s.metrics["diverged"])

    _, (obs, qpos, qvel, diverged) = jax.lax.scan(body, state, actions)
    d0 = state.pipeline_state
    cat = lambda x0, xs: jnp.concatenate([x0[None], xs])
    return {
        "obs": cat(state.obs["observation"], obs),
        "qpos": cat(d0.qpos, qpos),
        "qvel": cat(d0.qvel, qvel),
        "diverged": diverged,
    }


def replay(
    env: FetchEnv, qpos: jax.Array, qvel: jax.Array, goal: jax.Array, actions: jax.Array
) -> dict[str, jax.Array]:
    """:func:`rollout` of ``actions`` from :func:`state_at` ``qpos``/``qvel``/``goal``, in one program: MJX-JAX
    then compiles the start's forward pass with the steps (on a CPU ~35% less compile than as two programs)."""
    return rollout(env, state_at(env, qpos, qvel, goal), actions)


# MJX-JAX: one episode at a time (on a CPU a vmapped MJX-JAX rollout of a few dozen episodes
# runs for tens of minutes, one env at a time takes seconds per episode after one compile).
# MuJoCo C and MJX-Warp: every episode in one vmapped rollout (one host callback, or one call of
# Warp's CPU kernels, which cost per call, hardly per world, steps them all).
_replay = jax.jit(replay, static_argnums=0)
_reset = jax.jit(lambda env, rng: env.reset(rng), static_argnums=0)
_batch_rollout = jax.jit(jax.vmap(rollout, in_axes=(None, 0, 0)), static_argnums=0)
_batch_state_at = jax.jit(jax.vmap(state_at, in_axes=(None, 0, 0, 0)), static_argnums=0)


def kick_state(env: FetchEnv) -> tuple[np.ndarray, np.ndarray]:
    """The reset state with a velocity no stable simulation reaches (object, or wrist joint, at 1e5)."""
    qvel = env.fm.qvel0.copy()
    adr = env.fm.object_qvel_adr if env.config.has_object else env.fm.finger_qvel_adr[0] - 1
    qvel[adr] = 1e5
    return env.fm.qpos0.copy(), qvel


def run_task(env: FetchEnv, arrays: dict[str, np.ndarray], meta: dict, n_random: int, seed: int = 0) -> dict:
    """Replays the task's recorded runs, a divergence kick and ``n_random`` random-action episodes.

    The recorded runs are the 50-step sequences plus ``obs_layout`` (its 5
    actions padded with zeros). ``kick`` starts from :func:`kick_state` with
    random actions, so the divergence guard must fire on its first step. On
    MuJoCo C and MJX-Warp every episode runs in one vmapped rollout (MJX-Warp:
    ``env.config.worlds`` must hold them all), on MJX-JAX one at a time.

    Returns:
      ``{"sequences": {name: paths}, "random": paths}``, paths as numpy arrays from :func:`rollout`.
    """
    p = PREFIX[env.name]
    names = sequences(arrays, env.name) + ["obs_layout"]
    rng = np.random.default_rng(seed)
    T, A = env.episode_length, env.action_size
    starts = [map_state(env, meta, arrays[f"{p}/{n}/start_qpos"], arrays[f"{p}/{n}/start_qvel"]) for n in names]
    starts.append(kick_state(env))
    goals = [arrays[f"{p}/{n}/start_goal"] if n != "obs_layout" else arrays[f"{p}/obs_layout/desired_goal"][0] for n in names]
    goals.append(goals[0])
    actions = [np.pad(arrays[f"{p}/{n}/actions"], ((0, T - arrays[f"{p}/{n}/actions"].shape[0]), (0, 0))) for n in names]
    actions.append(rng.uniform(-1, 1, (T, A)))
    actions = np.concatenate([np.stack(actions), rng.uniform(-1, 1, (n_random, T, A))])
    resets = [_reset(env, k) for k in jax.random.split(jax.random.PRNGKey(seed), n_random)]
    qpos = np.stack([q for q, _ in starts] + [np.asarray(r.pipeline_state.qpos) for r in resets])
    qvel = np.stack([v for _, v in starts] + [np.asarray(r.pipeline_state.qvel) for r in resets])
    goal = np.stack(goals + [np.asarray(r.obs["desired_goal"]) for r in resets]).astype(np.float32)
    if env.config.impl != "jax":
        if env.config.impl == "warp" and len(actions) > env.config.worlds:
            raise ValueError(f"{len(actions)} episodes in one rollout need the env built with worlds >= {len(actions)}")
        out = jax.tree.map(np.asarray, _batch_rollout(env, _batch_state_at(env, qpos, qvel, goal), actions))
    else:
        paths = [jax.tree.map(np.asarray, _replay(env, *episode)) for episode in zip(qpos, qvel, goal, actions)]
        out = jax.tree.map(lambda *x: np.stack(x), *paths)
    names.append("kick")
    k = len(names)
    return {
        "sequences": {n: jax.tree.map(lambda x, i=i: x[i], out) for i, n in enumerate(names)},
        "random": jax.tree.map(lambda x: x[k:], out),
    }


def replay_mujoco(env: FetchEnv, arrays: dict[str, np.ndarray], meta: dict, name: str) -> np.ndarray:
    """Replays sequence ``name`` on the same MJCF with MuJoCo's C engine (float64), in numpy.

    Comparing this path with the original measures the reimplemented *model*;
    comparing the MJX env's path with it measures the *engine* (MJX against
    MuJoCo C).

    Returns:
      ``[T + 1, 3]`` grip-site path.
    """
    fm, m = env.fm, env.fm.mj_model
    p = PREFIX[env.name]
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = map_state(env, meta, arrays[f"{p}/{name}/start_qpos"], arrays[f"{p}/{name}/start_qvel"])
    return replay_c(m, d, arrays[f"{p}/{name}/actions"], fm.grip_site, fm.gripper_body, fm.finger_act,
                    fm.finger_qpos_adr, env.config.block_gripper, env.config.n_substeps)  # fmt: skip


def replay_c(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    actions: np.ndarray,
    site: int,
    gripper_body: int,
    finger_act: np.ndarray,
    finger_qpos_adr: np.ndarray,
    block_gripper: bool,
    n_substeps: int,
) -> np.ndarray:
    """The original's control law on any Fetch MJCF, stepped by MuJoCo C from ``d``'s qpos/qvel: mocap
    re-based on the gripper body, finger ``ctrl = qpos + a``, blocked fingers pinned then a forward pass.

    Returns:
      ``[T + 1, 3]`` path of site ``site`` (the grip's in the fidelity replays).
    """
    mujoco.mj_forward(m, d)
    path = [d.site_xpos[site].copy()]
    for a in actions:
        set_controls(d, a, gripper_body, finger_act, finger_qpos_adr, block_gripper)
        mujoco.mj_step(m, d, nstep=n_substeps)
        if block_gripper:
            d.qpos[finger_qpos_adr] = 0.0
            mujoco.mj_forward(m, d)
        path.append(d.site_xpos[site].copy())
    return np.asarray(path)


def set_controls(
    d: mujoco.MjData, action: np.ndarray, gripper_body: int, finger_act: np.ndarray, finger_qpos_adr: np.ndarray,
    block_gripper: bool,
) -> None:
    """The original's controls for ``action`` (clipped to [-1, 1]) in ``d``: the mocap at the gripper body's
    pose (``d``'s forward pass) moved by ``0.05 * a[:3]``, quaternion ``+ [1, 0, 1, 0]``; finger ``ctrl =
    qpos + a[3]`` (``+ 0`` when blocked)."""
    a = np.clip(action, -1.0, 1.0)
    if len(finger_act):
        d.ctrl[finger_act] = d.qpos[finger_qpos_adr] + (0.0 if block_gripper else a[3])
    d.mocap_pos[0] = d.xpos[gripper_body] + a[:3] * MAX_POS_DELTA
    d.mocap_quat[0] = d.xquat[gripper_body] + np.asarray(GRIPPER_QUAT)


def compare(env: FetchEnv, arrays: dict[str, np.ndarray], run: dict) -> dict[str, dict[str, float]]:
    """Deviation of each replayed sequence from the original, in metres.

    Keys per sequence: ``grip_max`` (max grip-site distance over the 51 states),
    ``finger_max`` (max finger-qpos difference), and for object tasks
    ``object_final`` / ``object_max`` (object-site distance), ``object_moved`` and
    ``object_moved_ref`` (distance the object travelled here / in the original),
    ``lift`` / ``lift_ref`` (max rise of the object's height).
    """
    p = PREFIX[env.name]
    obj = env.config.has_object
    fingers = slice(9, 11) if obj else slice(3, 5)
    result = {}
    for name, paths in run["sequences"].items():
        if name in ("obs_layout", "kick"):
            continue
        ref = arrays[f"{p}/{name}/obs"]
        ours = paths["obs"]
        r = {
            "grip_max": float(np.linalg.norm(ours[:, 0:3] - ref[:, 0:3], axis=1).max()),
            "finger_max": float(np.abs(ours[:, fingers] - ref[:, fingers]).max()),
        }
        if obj:
            dist = np.linalg.norm(ours[:, 3:6] - ref[:, 3:6], axis=1)
            r.update(
                object_final=float(dist[-1]),
                object_max=float(dist.max()),
                object_moved=float(np.linalg.norm(ours[-1, 3:6] - ours[0, 3:6])),
                object_moved_ref=float(np.linalg.norm(ref[-1, 3:6] - ref[0, 3:6])),
                lift=float(ours[:, 5].max() - ours[0, 5]),
                lift_ref=float(ref[:, 5].max() - ref[0, 5]),
            )
        result[name] = r
    return result
