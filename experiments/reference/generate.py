"""Record reference data from the original gymnasium-robotics Fetch environments.

Runs in the side venv that holds mujoco 3.11.0 and gymnasium-robotics 1.4.2
(``source .venv-ref/bin/activate``) and imports nothing from this project.
It writes ``tests/data/fetch_reference.npz`` (float64 arrays) and
``tests/data/fetch_reference.json`` (versions, seeds, task constants, the
definition of every action sequence, and the shape and meaning of every npz
key). The MJX environments are tested against these files.

Every recorded sequence starts from a state written over a normal reset
(``reset_to``): arm at the original's post-setup ``initial_qpos/initial_qvel``,
object at a fixed xy with the settled height, identity orientation and zero
velocity, a fixed goal, then ``mj_forward``. ``start_qpos``/``start_qvel`` are
saved with each sequence, and the generator replays every action sequence
open loop from that state and checks the paths are reproduced exactly.

Usage:
    python experiments/reference/generate.py [--out-dir tests/data]
"""

from __future__ import annotations

import argparse
import copy
import json
import pathlib
import platform

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
from gymnasium_robotics.utils import mujoco_utils, rotations

TASKS = {
    "reach": "FetchReach-v4",
    "push": "FetchPush-v4",
    "slide": "FetchSlide-v4",
    "pick_and_place": "FetchPickAndPlace-v4",
}
OBJECT_TASKS = ("push", "slide", "pick_and_place")
N_STEPS = 50
N_RESETS = 2000
START_SEED = 0  # seed of the reset that every overwritten start state begins from
LAYOUT_SEED = 0
RANDOM_ACTION_SEED = 7  # chosen so the random path stays in free space below z = 0.75
# Random-action episodes (uniform actions in [-1, 1]^4 from normal resets): the range the
# original's own fingers and object reach, the reference for the MJX stability test.
N_RANDOM_EPISODES = 256
RANDOM_EPISODES_SEED = 11
TABLE_EDGE = 0.03  # an object this close to the table's edge may be tipping off it: not counted as over the table
FINGER_JOINTS = ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")
GRIP_SITE = "robot0:grip"
OBJECT_SITE = "object0"
OBJECT_JOINT = "object0:joint"
GRIPPER_BODY = "robot0:gripper_link"
FINGER_BODIES = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")

LAYOUT_ACTIONS = np.array(
    [
        [0.5, 0.0, 0.8, 1.0],
        [0.0, 0.7, 0.5, -1.0],
        [-0.6, 0.0, 0.3, 0.4],
        [0.0, -0.5, 0.2, -0.6],
        [0.3, 0.3, -0.2, 1.0],
    ]
)
# Object free-joint velocity (linear xyz, angular xyz) set after the layout
# reset: the object is tossed up and tumbles through the 5 steps, so its
# euler angles and velocities are all informative.
LAYOUT_OBJECT_QVEL = np.array([0.3, -0.2, 1.5, 4.0, -2.0, 3.0])

# Free-space runs put the object here, relative to initial_gripper_xpos[:2];
# the gripper paths stay in y >= -0.07 of the start, >= 0.15 m away.
FREE_OBJECT_OFFSET = np.array([0.0, -0.25])
FREE_MIN_OBJECT_DISTANCE = 0.15
FREE_GOAL_OFFSET = np.array([0.05, 0.05, 0.1])
# Push/Slide start with the fingers resting on the table; free-space runs may
# touch it only before this step.
FREE_LIFT_OFF_STEPS = 3

SEQUENCE_DEFINITIONS = {
    "free_sine": (
        "a_t = [0.5 sin(2 pi t/25), 0.5 cos(2 pi t/25), 0.1 + 0.3 sin(2 pi t/50), "
        "sin(2 pi t/10)], t = 0..49"
    ),
    "free_random": (
        f"rng = numpy.random.default_rng({RANDOM_ACTION_SEED}); u = rng.uniform(-1, 1, (50, 4)); "
        "a = u; a[:, 2] = clip(0.5 u[:, 2] + 0.15, -1, 1)"
    ),
    "free_gripper": (
        "a_t = [0.3 sin(2 pi t/25), 0.3 cos(2 pi t/25), 0.1 + 0.2 sin(2 pi t/50), g_t], "
        "g = +1 (t<15), -1 (15<=t<30), +0.01 (30<=t<40), -0.01 (40<=t<50)"
    ),
}

# Closed-loop scripts: per phase (grip-site target xyz, gripper action, steps,
# max |a_xyz|); each step a_xyz = clip(gain (target - grip_site) / 0.05, +-vmax).
PUSH_OBJECT_XY = np.array([1.30, 0.85])
PUSH_GOAL = np.array([1.45, 0.85, 0.42489])
GRASP_OBJECT_XY = np.array([1.40, 0.68])
GRASP_GOAL = np.array([1.40, 0.68, 0.60])
STRIKE_OBJECT_OFFSET = np.array([0.10, 0.0])  # from initial_gripper_xpos[:2]
STRIKE_GOAL_OFFSET = np.array([0.50, 0.0])


def _push_plan(grip0, obj_z):
    x, y = PUSH_OBJECT_XY
    return {
        "gain": 1.0,
        "phases": [
            {"name": "lift", "target": [grip0[0], grip0[1], 0.47], "gripper": 0.0, "steps": 4, "vmax": 1.0},
            {"name": "behind", "target": [x - 0.06, y, 0.47], "gripper": 0.0, "steps": 10, "vmax": 1.0},
            {"name": "descend", "target": [x - 0.06, y, obj_z], "gripper": 0.0, "steps": 8, "vmax": 1.0},
            {"name": "push", "target": [x + 0.07, y, obj_z], "gripper": 0.0, "steps": 20, "vmax": 0.5},
            {"name": "hold", "target": [x + 0.07, y, obj_z], "gripper": 0.0, "steps": 8, "vmax": 0.5},
        ],
    }


def _grasp_plan(grip0, obj_z):
    x, y = GRASP_OBJECT_XY
    return {
        "gain": 1.0,
        "phases": [
            {"name": "open_above", "target": [x, y, 0.50], "gripper": 1.0, "steps": 10, "vmax": 1.0},
            {"name": "descend", "target": [x, y, obj_z], "gripper": 1.0, "steps": 10, "vmax": 1.0},
            {"name": "close", "target": [x, y, obj_z], "gripper": -1.0, "steps": 8, "vmax": 1.0},
            {"name": "lift", "target": [x, y, 0.58], "gripper": -1.0, "steps": 22, "vmax": 0.5},
        ],
    }


def _strike_plan(grip0, obj_z):
    x, y = grip0[0], grip0[1]
    return {
        "gain": 2.0,
        "phases": [
            {"name": "level", "target": [x, y, obj_z + 0.005], "gripper": 0.0, "steps": 5, "vmax": 1.0},
            {"name": "strike", "target": [x + 0.2, y, obj_z + 0.005], "gripper": 0.0, "steps": 6, "vmax": 1.0},
            {"name": "retreat", "target": [x + 0.2, y, obj_z + 0.03], "gripper": 0.0, "steps": 39, "vmax": 1.0},
        ],
    }


class Probe:
    """Name-based reads of the original env's MuJoCo data (no env internals)."""

    def __init__(self, env):
        self.model = env.model
        self.data = env.data
        self.has_object = env.has_object
        self.dt = env.n_substeps * env.model.opt.timestep
        m = self.model
        self.grip_site = m.site(GRIP_SITE).id
        self.gripper_body = m.body(GRIPPER_BODY).id
        self.finger_bodies = [m.body(b).id for b in FINGER_BODIES]
        hand = [self.gripper_body, *self.finger_bodies]
        self.hand_geoms = np.flatnonzero(np.isin(m.geom_bodyid, hand))
        self.finger_qadr = [m.jnt_qposadr[m.joint(j).id] for j in FINGER_JOINTS]
        self.finger_vadr = [m.jnt_dofadr[m.joint(j).id] for j in FINGER_JOINTS]
        if self.has_object:
            self.object_site = m.site(OBJECT_SITE).id
            self.object_qadr = m.jnt_qposadr[m.joint(OBJECT_JOINT).id]
            self.object_vadr = m.jnt_dofadr[m.joint(OBJECT_JOINT).id]

    def grip(self, data=None):
        return (self.data if data is None else data).site_xpos[self.grip_site].copy()

    def object(self, data=None):
        return (self.data if data is None else data).site_xpos[self.object_site].copy()

    def finger_qpos(self):
        return self.data.qpos[self.finger_qadr].copy()

    def finger_qvel(self):
        return self.data.qvel[self.finger_vadr].copy()

    def gripper_quat(self):
        return self.data.xquat[self.gripper_body].copy()

    def site_velp(self, site):
        return mujoco_utils.get_site_xvelp(self.model, self.data, site)

    def site_velr(self, site):
        return mujoco_utils.get_site_xvelr(self.model, self.data, site)

    def hand_contacts(self):
        """Number of active contacts that involve a gripper-link or finger geom."""
        c = self.data.contact
        geoms = np.stack([c.geom1, c.geom2], axis=1)[: self.data.ncon]
        return float(np.isin(geoms, self.hand_geoms).any(axis=1).sum())

    def forwarded(self):
        """A copy of the data with kinematics recomputed from the current qpos."""
        d = copy.copy(self.data)
        mujoco.mj_forward(self.model, d)
        return d


def make_env(env_id):
    """The unwrapped original env, straight after its constructor's setup."""
    return gym.make(env_id).unwrapped


def obs_vector(env):
    """The original's observation vector for the current data."""
    return env._get_obs()["observation"].copy()


def reset_to(env, probe, object_xy, goal):
    """Normal reset, then object at object_xy (settled z, identity quat, at rest) and goal."""
    env.reset(seed=START_SEED)
    if probe.has_object:
        a, v = probe.object_qadr, probe.object_vadr
        probe.data.qpos[a : a + 2] = object_xy
        probe.data.qpos[a + 2] = env.initial_qpos[a + 2]
        probe.data.qpos[a + 3 : a + 7] = [1.0, 0.0, 0.0, 0.0]
        probe.data.qvel[v : v + 6] = 0.0
    env.goal = np.asarray(goal, dtype=np.float64).copy()
    mujoco.mj_forward(probe.model, probe.data)


def setup_facts(env, probe):
    """Constants of the original's setup: initial grip, qpos, mocap, body poses."""
    out = {
        "mocap_pos": probe.data.mocap_pos[0].copy(),
        "mocap_quat": probe.data.mocap_quat[0].copy(),
        "initial_grip": env.initial_gripper_xpos.copy(),
        "initial_qpos": env.initial_qpos.copy(),
        "initial_qvel": env.initial_qvel.copy(),
    }
    if probe.has_object:
        out["height_offset"] = np.array(env.height_offset, dtype=np.float64)
    env.reset(seed=START_SEED)
    out["mocap_pos_after_reset"] = probe.data.mocap_pos[0].copy()
    out["mocap_quat_after_reset"] = probe.data.mocap_quat[0].copy()
    out["gripper_link_xpos"] = probe.data.xpos[probe.gripper_body].copy()
    out["gripper_link_xquat"] = probe.data.xquat[probe.gripper_body].copy()
    out["grip_site_xpos"] = probe.grip()
    out["finger_link_xpos"] = probe.data.xpos[probe.finger_bodies].copy()
    return out


def reset_distribution(env, probe):
    """Object xy (from the obs) and goal of resets with seeds 0..N_RESETS-1."""
    objects, goals = [], []
    for seed in range(N_RESETS):
        obs, _ = env.reset(seed=seed)
        goals.append(obs["desired_goal"].copy())
        if probe.has_object:
            objects.append(obs["observation"][3:5].copy())
    out = {"goals": np.array(goals)}
    if probe.has_object:
        out["objects"] = np.array(objects)
    return out


def random_extremes(env, probe):
    """Finger qpos range (reset states included), lowest object site z, and each episode's lowest object site z
    over the table's top (more than ``TABLE_EDGE`` inside its edges) over ``N_RANDOM_EPISODES`` random-action episodes."""
    rng = np.random.default_rng(RANDOM_EPISODES_SEED)
    table = probe.model.body("table0")
    centre, half = table.pos[:2].copy(), probe.model.geom_size[table.geomadr[0]][:2] - TABLE_EDGE
    fingers, object_z, lows = [], [], []
    for i in range(N_RANDOM_EPISODES):
        env.reset(seed=RANDOM_EPISODES_SEED + i)
        fingers.append(probe.finger_qpos())
        low = probe.object()[2] if probe.has_object else None
        for _ in range(N_STEPS):
            env.step(rng.uniform(-1.0, 1.0, 4))
            fingers.append(probe.finger_qpos())
            if probe.has_object:
                obj = probe.object()
                object_z.append(obj[2])
                if np.all(np.abs(obj[:2] - centre) < half):
                    low = min(low, obj[2])
        lows.append(low)
    out = {"finger_range": np.array([np.min(fingers), np.max(fingers)])}
    if probe.has_object:
        out["object_z_min"] = np.array(np.min(object_z))
        out["object_z_low_over_table"] = np.array(lows)
    return out


def _layout_record(env, probe):
    d = probe.data
    obs = env._get_obs()
    rec = {
        "obs": obs["observation"].copy(),
        "achieved_goal": obs["achieved_goal"].copy(),
        "desired_goal": obs["desired_goal"].copy(),
        "grip_xpos": probe.grip(),
        "grip_xpos_forward": probe.grip(probe.forwarded()),
        "finger_qpos": probe.finger_qpos(),
        "grip_velp": probe.site_velp(GRIP_SITE) * probe.dt,
        "finger_qvel": probe.finger_qvel() * probe.dt,
    }
    if probe.has_object:
        rec["object_xpos"] = probe.object()
        rec["object_xpos_forward"] = probe.object(probe.forwarded())
        rec["object_euler"] = rotations.mat2euler(d.site_xmat[probe.object_site].reshape(3, 3))
        rec["object_velp"] = probe.site_velp(OBJECT_SITE) * probe.dt
        rec["object_velr"] = probe.site_velr(OBJECT_SITE) * probe.dt
    return rec


def obs_layout(env, probe):
    """Obs and the raw quantities behind each slice, for a reset and 5 steps."""
    env.reset(seed=LAYOUT_SEED)
    if probe.has_object:
        v = probe.object_vadr
        probe.data.qvel[v : v + 6] = LAYOUT_OBJECT_QVEL
        mujoco.mj_forward(probe.model, probe.data)
    start_qpos, start_qvel = probe.data.qpos.copy(), probe.data.qvel.copy()
    records = [_layout_record(env, probe)]
    for a in LAYOUT_ACTIONS:
        env.step(a)
        records.append(_layout_record(env, probe))
    out = {k: np.array([r[k] for r in records]) for k in records[0]}
    out["actions"] = LAYOUT_ACTIONS.copy()
    out["start_qpos"] = start_qpos
    out["start_qvel"] = start_qvel
    return out


def _snapshot(env, probe):
    snap = {
        "obs": obs_vector(env),
        "qpos": probe.data.qpos.copy(),
        "qvel": probe.data.qvel.copy(),
        "grip": probe.grip(),
        "gripper_pos": probe.data.xpos[probe.gripper_body].copy(),
        "gripper_quat": probe.gripper_quat(),
        "finger_qpos": probe.finger_qpos(),
        "hand_contacts": probe.hand_contacts(),
    }
    if probe.has_object:
        snap["object"] = probe.object()
        a = probe.object_qadr
        snap["object_quat"] = probe.data.qpos[a + 3 : a + 7].copy()
    return snap


def rollout(env, probe, object_xy, goal, actions):
    """Replay actions open loop from reset_to(object_xy, goal); record paths."""
    reset_to(env, probe, object_xy, goal)
    start_qpos, start_qvel = probe.data.qpos.copy(), probe.data.qvel.copy()
    snaps, mocap_pos, mocap_quat, ctrl = [_snapshot(env, probe)], [], [], []
    for a in actions:
        env.step(a)
        snaps.append(_snapshot(env, probe))
        mocap_pos.append(probe.data.mocap_pos[0].copy())
        mocap_quat.append(probe.data.mocap_quat[0].copy())
        ctrl.append(probe.data.ctrl.copy())
    out = {k: np.array([s[k] for s in snaps]) for k in snaps[0]}
    out.update(
        actions=np.asarray(actions, dtype=np.float64),
        mocap_pos=np.array(mocap_pos),
        mocap_quat=np.array(mocap_quat),
        start_qpos=start_qpos,
        start_qvel=start_qvel,
        start_goal=np.asarray(goal, dtype=np.float64),
    )
    if probe.model.nu:
        out["ctrl"] = np.array(ctrl)
    if probe.has_object:
        out["start_object_xy"] = np.asarray(object_xy, dtype=np.float64)
    return out


def scripted_actions(env, probe, object_xy, goal, plan):
    """Run the closed-loop script from reset_to(object_xy, goal); return its actions."""
    reset_to(env, probe, object_xy, goal)
    actions = []
    for phase in plan["phases"]:
        target = np.asarray(phase["target"])
        for _ in range(phase["steps"]):
            err = target - probe.grip()
            xyz = np.clip(plan["gain"] * err / 0.05, -phase["vmax"], phase["vmax"])
            a = np.append(xyz, phase["gripper"])
            env.step(a)
            actions.append(a)
    assert len(actions) == N_STEPS, len(actions)
    return np.array(actions), probe.grip()


def free_actions(name):
    """The (50, 4) open-loop actions of a free-space sequence (SEQUENCE_DEFINITIONS)."""
    t = np.arange(N_STEPS)
    w = 2 * np.pi / 25
    if name == "free_sine":
        return np.stack(
            [0.5 * np.sin(w * t), 0.5 * np.cos(w * t), 0.1 + 0.3 * np.sin(2 * np.pi * t / 50), np.sin(2 * np.pi * t / 10)],
            axis=1,
        )
    if name == "free_random":
        u = np.random.default_rng(RANDOM_ACTION_SEED).uniform(-1.0, 1.0, (N_STEPS, 4))
        a = u.copy()
        a[:, 2] = np.clip(0.5 * u[:, 2] + 0.15, -1.0, 1.0)
        return a
    if name == "free_gripper":
        g = np.concatenate([np.full(15, 1.0), np.full(15, -1.0), np.full(10, 0.01), np.full(10, -0.01)])
        return np.stack([0.3 * np.sin(w * t), 0.3 * np.cos(w * t), 0.1 + 0.2 * np.sin(2 * np.pi * t / 50), g], axis=1)
    raise ValueError(f"unknown free-space sequence {name!r}")


def free_sequences(task, env, probe):
    """Free-space sequences with the object parked away from the gripper's path."""
    grip0 = env.initial_gripper_xpos
    object_xy = grip0[:2] + FREE_OBJECT_OFFSET
    goal = grip0 + FREE_GOAL_OFFSET
    names = ["free_sine", "free_random"] + (["free_gripper"] if task == "pick_and_place" else [])
    out, stats = {}, {}
    for name in names:
        rec = rollout(env, probe, object_xy, goal, free_actions(name))
        touching = np.flatnonzero(rec["hand_contacts"])
        assert touching.size == 0 or touching.max() < FREE_LIFT_OFF_STEPS, f"{task}/{name}: gripper touched something at t={touching}"
        stats[name] = {
            "grip_z_range": [float(rec["grip"][:, 2].min()), float(rec["grip"][:, 2].max())],
            "hand_contact_steps": touching.tolist(),
        }
        if probe.has_object:
            dist = np.linalg.norm(rec["grip"][:, :2] - object_xy, axis=1).min()
            moved = np.linalg.norm(rec["object"] - rec["object"][0], axis=1).max()
            assert dist > FREE_MIN_OBJECT_DISTANCE, f"{task}/{name}: gripper came {dist:.3f} m near the object"
            assert moved < 1e-3, f"{task}/{name}: object moved {moved:.4f} m"
            stats[name].update(min_object_distance=float(dist), object_displacement=float(moved))
        out[name] = rec
    return out, stats


def contact_sequence(task, env, probe):
    """The task's scripted contact sequence: Push push, PnP grasp, Slide strike."""
    grip0 = env.initial_gripper_xpos
    obj_z = env.initial_qpos[probe.object_qadr + 2]
    if task == "push":
        name, object_xy, goal, plan = "push", PUSH_OBJECT_XY, PUSH_GOAL, _push_plan(grip0, obj_z)
    elif task == "pick_and_place":
        name, object_xy, goal, plan = "grasp", GRASP_OBJECT_XY, GRASP_GOAL, _grasp_plan(grip0, obj_z)
    else:
        object_xy = grip0[:2] + STRIKE_OBJECT_OFFSET
        goal = np.append(object_xy + STRIKE_GOAL_OFFSET, obj_z)
        name, plan = "strike", _strike_plan(grip0, obj_z)
    actions, final_grip = scripted_actions(env, probe, object_xy, goal, plan)
    rec = rollout(env, probe, object_xy, goal, actions)
    assert np.array_equal(rec["grip"][-1], final_grip), f"{task}/{name}: open-loop replay diverged"
    obj = rec["object"]
    stats = {
        "object_displacement_xy": float(np.linalg.norm(obj[-1, :2] - obj[0, :2])),
        "object_lift": float(obj[:, 2].max() - obj[0, 2]),
        "final_object_lift": float(obj[-1, 2] - obj[0, 2]),
    }
    if task == "push":
        assert stats["object_displacement_xy"] > 0.08, stats
    elif task == "pick_and_place":
        assert stats["final_object_lift"] > 0.05, stats
    else:
        assert stats["object_displacement_xy"] > 0.2, stats
        assert abs(obj[:, 2] - obj[0, 2]).max() < 5e-3, "the puck left the table"
    plan = {**plan, "object_xy": list(map(float, object_xy)), "goal": list(map(float, goal))}
    return name, rec, plan, stats


def check_replay(env, probe, rec):
    """Open-loop replay of a recorded sequence reproduces it bit for bit."""
    object_xy = rec.get("start_object_xy")
    again = rollout(env, probe, object_xy, rec["start_goal"], rec["actions"])
    for k in ("obs", "qpos", "qvel"):
        assert np.array_equal(again[k], rec[k]), f"replay mismatch in {k}"


FACT_MEANINGS = {
    "initial_grip": "env.initial_gripper_xpos: grip site after the constructor's setup (read before the final mj_forward, so one substep stale); goals are sampled around it",
    "height_offset": "env.height_offset: object site z after setup (scalar)",
    "initial_qpos": "env.initial_qpos: qpos restored by every reset (object xy then resampled)",
    "initial_qvel": "env.initial_qvel: qvel restored by every reset (not zero: the arm is still settling)",
    "mocap_pos": "mocap position after setup, before any reset (the setup target)",
    "mocap_quat": "mocap quaternion after setup, before any reset",
    "mocap_pos_after_reset": "mocap position after a reset (mj_resetData puts it back to the model default)",
    "mocap_quat_after_reset": "mocap quaternion after a reset",
    "gripper_link_xpos": "world position of body robot0:gripper_link after reset",
    "gripper_link_xquat": "world quaternion (w,x,y,z) of body robot0:gripper_link after reset",
    "grip_site_xpos": "world position of site robot0:grip after reset (fresh mj_forward)",
    "finger_link_xpos": "world positions of bodies robot0:r_gripper_finger_link, robot0:l_gripper_finger_link after reset",
}
RESET_MEANINGS = {
    "objects": "object xy from obs[3:5] after env.reset(seed=i), i = 0..1999",
    "goals": "desired_goal after env.reset(seed=i), i = 0..1999",
}
RANDOM_MEANINGS = {
    "finger_range": f"[min, max] of both finger joints' qpos, after the reset and each step, over {N_RANDOM_EPISODES} episodes of {N_STEPS} uniform random actions, env.reset(seed={RANDOM_EPISODES_SEED} + i), actions from numpy.random.default_rng({RANDOM_EPISODES_SEED})",
    "object_z_min": "lowest object0 site z over the same episodes",
    "object_z_low_over_table": f"per episode, the lowest object0 site z (the reset state included) while the site is over the table0 box's top, more than {TABLE_EDGE} m inside its edges (the gripper can press the object into the table)",
}
LAYOUT_MEANINGS = {
    "obs": "observation vector after the layout reset and after each of the 5 layout steps",
    "achieved_goal": "achieved_goal at the same times",
    "desired_goal": "desired_goal at the same times",
    "actions": "the 5 layout actions",
    "start_qpos": "qpos after the layout reset (and object qvel set)",
    "start_qvel": "qvel after the layout reset (object free-joint qvel set to obs_layout.object_qvel)",
    "grip_xpos": "data.site_xpos of robot0:grip as left by the step (obs[0:3])",
    "grip_xpos_forward": "robot0:grip site position after an extra mj_forward on a copy of the data (differs from grip_xpos where the step leaves kinematics one substep stale: PickAndPlace)",
    "finger_qpos": "qpos of r_gripper_finger_joint, l_gripper_finger_joint (obs[9:11]; Reach obs[3:5])",
    "grip_velp": "site robot0:grip linear velocity (jacp @ qvel) * dt (obs[20:23]; Reach obs[5:8])",
    "finger_qvel": "qvel of r, l finger joints * dt (obs[23:25]; Reach obs[8:10])",
    "object_xpos": "data.site_xpos of object0 (obs[3:6]; obs[6:9] = object_xpos - grip_xpos)",
    "object_xpos_forward": "object0 site position after an extra mj_forward on a copy of the data",
    "object_euler": "rotations.mat2euler(site_xmat of object0) (obs[11:14])",
    "object_velp": "site object0 linear velocity (jacp @ qvel) * dt, absolute (obs[14:17] = object_velp - grip_velp)",
    "object_velr": "site object0 angular velocity (jacr @ qvel) * dt (obs[17:20])",
}
SEQUENCE_MEANINGS = {
    "actions": "the 50 actions, as passed to env.step",
    "obs": "observation vector at t = 0..50 (t = 0: the start state)",
    "qpos": "full qpos at t = 0..50 (joint order: json tasks.<task>.joint_names / joint_qposadr)",
    "qvel": "full qvel at t = 0..50",
    "grip": "data.site_xpos of robot0:grip at t = 0..50, as the obs reads it",
    "gripper_pos": "data.xpos of body robot0:gripper_link at t = 0..50 (mocap_pos[t] = gripper_pos[t] + 0.05 actions[t, :3])",
    "gripper_quat": "data.xquat of body robot0:gripper_link at t = 0..50",
    "finger_qpos": "qpos of r, l finger joints at t = 0..50",
    "object": "data.site_xpos of object0 at t = 0..50",
    "object_quat": "object free-joint quaternion (w,x,y,z) from qpos at t = 0..50",
    "mocap_pos": "data.mocap_pos after each step (the target the step's action set)",
    "mocap_quat": "data.mocap_quat after each step (gripper_quat[t] + [1,0,1,0], not normalised)",
    "ctrl": "data.ctrl after each step (actuator order l, r: finger_qpos[t, ::-1] + actions[t, 3], unclamped)",
    "hand_contacts": "number of active contacts involving a gripper-link or finger geom at t = 0..50",
    "start_qpos": "qpos of the start state (after reset_to)",
    "start_qvel": "qvel of the start state",
    "start_goal": "goal of the start state",
    "start_object_xy": "object xy of the start state (z = initial_qpos object z, identity quat, zero velocity)",
}


def describe(key):
    """Meaning of an npz key ``task/name``, ``task/resets|obs_layout/name`` or ``task/sequence/name``."""
    parts = key.split("/")
    if len(parts) == 2:
        return FACT_MEANINGS[parts[1]]
    if parts[1] == "resets":
        return RESET_MEANINGS[parts[2]]
    if parts[1] == "obs_layout":
        return LAYOUT_MEANINGS[parts[2]]
    if parts[1] == "random":
        return RANDOM_MEANINGS[parts[2]]
    return f"sequence {parts[1]}: {SEQUENCE_MEANINGS[parts[2]]}"


def generate():
    arrays, tasks_meta = {}, {}
    for task, env_id in TASKS.items():
        env = make_env(env_id)
        probe = Probe(env)
        m = probe.model
        facts = setup_facts(env, probe)
        arrays.update({f"{task}/{k}": v for k, v in facts.items()})
        arrays.update({f"{task}/resets/{k}": v for k, v in reset_distribution(env, probe).items()})
        arrays.update({f"{task}/obs_layout/{k}": v for k, v in obs_layout(env, probe).items()})
        arrays.update({f"{task}/random/{k}": v for k, v in random_extremes(env, probe).items()})
        free, free_stats = free_sequences(task, env, probe)
        sequences = {name: {"definition": SEQUENCE_DEFINITIONS[name], **free_stats[name]} for name in free}
        seqs = dict(free)
        if task in OBJECT_TASKS:
            name, rec, plan, stats = contact_sequence(task, env, probe)
            seqs[name] = rec
            sequences[name] = {"definition": "closed-loop script, actions replayed open loop", "plan": plan, **stats}
        for name, rec in seqs.items():
            check_replay(env, probe, rec)
            arrays.update({f"{task}/{name}/{k}": v for k, v in rec.items()})
        if task in OBJECT_TASKS:
            sequences["free_object_xy"] = list(map(float, env.initial_gripper_xpos[:2] + FREE_OBJECT_OFFSET))
        sequences["free_goal"] = list(map(float, env.initial_gripper_xpos + FREE_GOAL_OFFSET))
        joint_names = [m.joint(j).name for j in range(m.njnt)]
        tasks_meta[task] = {
            "env_id": env_id,
            "nq": int(m.nq),
            "nv": int(m.nv),
            "nu": int(m.nu),
            "obs_dim": int(arrays[f"{task}/obs_layout/obs"].shape[1]),
            "joint_names": joint_names,
            "joint_qposadr": [int(m.jnt_qposadr[j]) for j in range(m.njnt)],
            "joint_dofadr": [int(m.jnt_dofadr[j]) for j in range(m.njnt)],
            "actuator_names": [m.actuator(i).name for i in range(m.nu)],
            "n_substeps": int(env.n_substeps),
            "timestep": float(m.opt.timestep),
            "dt": float(probe.dt),
            "block_gripper": bool(env.block_gripper),
            "has_object": bool(env.has_object),
            "obj_range": float(env.obj_range),
            "target_range": float(env.target_range),
            "target_offset": np.broadcast_to(env.target_offset, (3,)).astype(float).tolist(),
            "target_in_the_air": bool(env.target_in_the_air),
            "distance_threshold": float(env.distance_threshold),
            "gripper_extra_height": float(env.gripper_extra_height),
            "sequences": sequences,
        }
        env.close()
    meta = {
        "generator": "experiments/reference/generate.py",
        "versions": {
            "mujoco": mujoco.__version__,
            "gymnasium": gym.__version__,
            "gymnasium_robotics": gymnasium_robotics.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "seeds": {
            "resets": f"env.reset(seed=i) for i in 0..{N_RESETS - 1}",
            "start_reset": START_SEED,
            "obs_layout_reset": LAYOUT_SEED,
            "random_actions": RANDOM_ACTION_SEED,
            "random_episodes": f"env.reset(seed={RANDOM_EPISODES_SEED} + i), i < {N_RANDOM_EPISODES}; actions numpy.random.default_rng({RANDOM_EPISODES_SEED}).uniform(-1, 1, 4)",
        },
        "n_steps": N_STEPS,
        "n_resets": N_RESETS,
        "obs_layout": {
            "actions": LAYOUT_ACTIONS.tolist(),
            "object_qvel": LAYOUT_OBJECT_QVEL.tolist(),
            "note": "env.reset(seed=obs_layout_reset); object free-joint qvel set to object_qvel; mj_forward; 5 steps",
        },
        "reset_to": (
            "env.reset(seed=start_reset); object qpos = [x, y, initial_qpos object z, 1, 0, 0, 0]; "
            "object qvel = 0; env.goal = goal; mj_forward. Arm qpos/qvel are initial_qpos/initial_qvel."
        ),
        "free_object_offset": FREE_OBJECT_OFFSET.tolist(),
        "free_goal_offset": FREE_GOAL_OFFSET.tolist(),
        "tasks": tasks_meta,
        "keys": {k: {"shape": list(v.shape), "meaning": describe(k)} for k, v in sorted(arrays.items())},
    }
    return arrays, meta


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = pathlib.Path(__file__).resolve().parents[2]
    parser.add_argument("--out-dir", type=pathlib.Path, default=root / "tests" / "data")
    args = parser.parse_args()
    arrays, meta = generate()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    npz_path = args.out_dir / "fetch_reference.npz"
    np.savez_compressed(npz_path, **{k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()})
    (args.out_dir / "fetch_reference.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"wrote {npz_path} ({npz_path.stat().st_size / 1e6:.2f} MB, {len(arrays)} arrays)")
    for task, t in meta["tasks"].items():
        grip = np.round(arrays[f"{task}/initial_grip"], 5).tolist()
        stats = {k: v for k, v in t["sequences"].items() if isinstance(v, dict)}
        print(task, "initial_grip", grip)
        for name, st in stats.items():
            print("   ", name, {k: v for k, v in st.items() if k not in ("definition", "plan")})

if __name__ == "__main__":
    main()
