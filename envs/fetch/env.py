"""MJX Fetch tasks: Reach, Push, Slide and PickAndPlace (gymnasium-robotics 1.4.2, ``-v4``).

Control, observation, reset and reward follow the original's
``envs/fetch/fetch_env.py`` and ``utils/mujoco_utils.py`` step for step:

* before each action the mocap is put at the gripper body's current pose, the
  position delta ``0.05 * a[:3]`` is added and the quaternion ``[1, 0, 1, 0]``
  is *added* to the body quaternion (MuJoCo normalises mocap quaternions);
* PickAndPlace's two position actuators get ``ctrl = finger qpos + a[3]``;
  Reach, Push and Slide ignore ``a[3]`` and pin both finger qpos to 0 after
  the substeps (then a forward pass, as the original's ``_step_callback``);
* ``n_substeps`` physics steps per env step (``physics.advance``: MuJoCo C's
  ``mj_step``, MJX-Warp's ``mjx.step``, or MJX-JAX's plus the C engine's weld
  reference term that it lacks); as with ``mj_step``, positions in the
  observation come from the forward pass of the last substep;
* site velocities are ``jac(site) @ qvel``, times ``dt = n_substeps * timestep``.

With ``goal_box`` set, the goals' xy is drawn from that box of the goal range
(``reset(rng)``) or from the rest of it (``reset(rng, heldout=True)``); the
height is drawn as without it (see ``envs.base``).

A step whose state is not finite, or whose velocities exceed
``max_qvel``, is replaced by a fresh reset of that env (same goal), counted
in ``metrics["diverged"]``; a step in which MJX-Warp dropped contacts or
constraint rows (its buffers are sized so that it cannot, for up to
``worlds`` envs per call) is counted in ``metrics["overflow"]``.

The physics implementation (``impl``) is resolved once, at construction:
``env.config.impl`` is ``"c"``, ``"jax"`` or ``"warp"``, never ``"auto"``.
States of all three are ``mjx.Data`` and merge with ``mjx.Data.where``:
MJX-Warp's contact pool is shared by all worlds of a call, so a
``jax.tree.map`` select over ``Data`` would break it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.base import GoalEnv, State, Token, check_tokens, register, replace_config, require
from envs.base import check_goal_box, check_heldout, region_xy
from envs.fetch import physics
from envs.fetch.model import BASES, CONES, GRIPPER_QUAT, PUCKS, FetchModel, Physics, build

PRECISIONS = ("highest", "high", "default")
MAX_POS_DELTA = 0.05
CONTROL_DT = 0.04

OBJECT_TOKENS = (
    Token("grip_pos", 0, 3),
    Token("object_pos", 3, 6),
    Token("object_rel_pos", 6, 9),
    Token("gripper_state", 9, 11),
    Token("object_rot", 11, 14),
    Token("object_velp", 14, 17),
    Token("object_velr", 17, 20),
    Token("grip_velp", 20, 23),
    Token("gripper_vel", 23, 25),
)
REACH_TOKENS = (
    Token("grip_pos", 0, 3),
    Token("gripper_state", 3, 5),
    Token("grip_velp", 5, 8),
    Token("gripper_vel", 8, 10),
)


@dataclasses.dataclass(frozen=True)
class FetchConfig:
    """Every constant of a Fetch task (the original's values by default) and the physics options.

    Task constants are those of the original's ``__init__``; ``n_substeps * timestep``
    must stay the original's 0.04 s control period. ``impl`` picks the physics
    implementation: ``"c"`` (MuJoCo's C engine on the host, CPU devices only),
    ``"warp"`` (MJX-Warp), ``"jax"`` (MJX-JAX) or ``"auto"`` (warp where the default
    device is a CUDA GPU and warp-lang imports, c where it is the CPU, else jax).
    ``worlds`` is the most envs one call steps (every vmapped axis multiplied:
    seeds x envs); MJX-Warp's contact pool is sized for that many. ``puck`` is the
    Slide puck's shape: the original's ``"cylinder"`` (MuJoCo C and MJX-Warp) or a
    ``puck_sides``-gon ``"prism"`` (MJX-JAX has no cylinder-box collision);
    ``"auto"`` takes the cylinder where the physics can collide it. The solver runs 10 Newton and 10
    line-search iterations, not the original's 100 / 50: in float32 the original's
    tolerance (1e-8) is never met, so MJX would run all of them every substep,
    while 10 / 10 give the fidelity of 100 / 50 on the recorded runs (docs/FIDELITY.md,
    "Solver iterations"). ``base`` is how the robot's base stands: ``"floor"`` (the
    original: on its three damped slides, held up by a floor contact) or
    ``"fixed"`` (welded to the world: 3 dofs and 4 always-active contacts fewer,
    and free-space grip paths further from the original's; docs/FIDELITY.md,
    "What the paths depend on").
    ``iterations``, ``ls_iterations``, ``cone``, ``floor_contact`` (the object's),
    ``base``, ``puck_sides`` and ``matmul_precision`` trade fidelity for speed.
    ``goal_box`` (``(x_min, x_max, y_min, y_max)`` in metres from the centre of the
    goal range, within ``[-target_range, target_range]``) restricts the training
    goals' xy to that box and holds the rest of the range out for evaluation;
    ``None`` (the original) draws them from the whole range.
    """

    xml: str
    has_object: bool
    block_gripper: bool
    gripper_extra_height: float
    target_in_the_air: bool
    target_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    obj_range: float = 0.15
    target_range: float = 0.15
    distance_threshold: float = 0.05
    episode_length: int = 50
    in_air_probability: float = 0.5
    max_in_air_height: float = 0.45
    min_object_gripper_distance: float = 0.1
    n_substeps: int = 20
    timestep: float = 0.002
    iterations: int = 10
    ls_iterations: int = 10
    cone: str = "pyramidal"
    floor_contact: bool = True
    base: str = "floor"
    puck: str = "auto"
    puck_sides: int = 16
    max_qvel: float = 1e3
    matmul_precision: str = "highest"
    goal_box: tuple[float, float, float, float] | None = None
    impl: str = "auto"
    worlds: int = 4096

    def validate(self) -> None:
        """Raises ``ConfigError`` naming the first invalid field."""
        for key in ("obj_range", "target_range", "distance_threshold", "timestep", "max_qvel"):
            require(getattr(self, key) > 0, key, f"must be > 0, got {getattr(self, key)}")
        for key in ("episode_length", "n_substeps", "iterations", "ls_iterations", "worlds"):
            val = getattr(self, key)
            require(isinstance(val, int) and val > 0, key, f"must be a positive int, got {val!r}")
        require(
            abs(self.n_substeps * self.timestep - CONTROL_DT) < 1e-9,
            "timestep",
            f"n_substeps * timestep must be the original's control period {CONTROL_DT} s, got "
            f"{self.n_substeps} * {self.timestep}; set timestep={CONTROL_DT / self.n_substeps:g}",
        )
        require(self.cone in CONES, "cone", f"must be one of {sorted(CONES)}, got {self.cone!r}")
        require(self.base in BASES, "base", f"must be one of {BASES}, got {self.base!r}")
        require(0.0 <= self.in_air_probability <= 1.0, "in_air_probability", "must lie in [0, 1]")
        require(self.max_in_air_height >= 0, "max_in_air_height", "must be >= 0")
        require(
            0 <= self.min_object_gripper_distance < self.obj_range * np.sqrt(2),
            "min_object_gripper_distance",
            "must be >= 0 and smaller than the object range's half-diagonal, or no object position is valid",
        )
        require(isinstance(self.puck_sides, int) and self.puck_sides >= 6, "puck_sides", "must be an int >= 6")
        require(self.puck in ("auto", *PUCKS), "puck", f"must be 'auto' or one of {PUCKS}, got {self.puck!r}")
        require(self.impl in ("auto", *physics.IMPLS), "impl", f"must be 'auto' or one of {physics.IMPLS}, got {self.impl!r}")
        require(len(self.target_offset) == 3, "target_offset", "must have 3 entries")
        check_goal_box(self.goal_box, self.target_range)
        require(
            self.matmul_precision in PRECISIONS,
            "matmul_precision",
            f"must be one of {PRECISIONS} (physics matmuls; 'default' lets GPUs use TF32), got {self.matmul_precision!r}",
        )

    @property
    def physics(self) -> Physics:
        return Physics(
            n_substeps=self.n_substeps,
            timestep=self.timestep,
            iterations=self.iterations,
            ls_iterations=self.ls_iterations,
            cone=self.cone,
            floor_contact=self.floor_contact,
            base=self.base,
            puck=self.puck,
            puck_sides=self.puck_sides,
            impl=self.impl,
        )


TASKS: dict[str, FetchConfig] = {
    "FetchReach": FetchConfig(
        xml="reach.xml", has_object=False, block_gripper=True, gripper_extra_height=0.2, target_in_the_air=True
    ),
    "FetchPush": FetchConfig(
        xml="push.xml", has_object=True, block_gripper=True, gripper_extra_height=0.0, target_in_the_air=False
    ),
    "FetchSlide": FetchConfig(
        xml="slide.xml",
        has_object=True,
        block_gripper=True,
        gripper_extra_height=-0.02,
        target_in_the_air=False,
        target_offset=(0.4, 0.0, 0.0),
        obj_range=0.1,
        target_range=0.3,
    ),
    "FetchPickAndPlace": FetchConfig(
        xml="pick_and_place.xml", has_object=True, block_gripper=False, gripper_extra_height=0.2, target_in_the_air=True
    ),
}
# The FetchConfig fields that set how the physics computes, not what the task is: a run that overrides only
# these (and ``goal_box``, which restricts training goals) plays the original's task.
PHYSICS_FIELDS = (
    "n_substeps",
    "timestep",
    "iterations",
    "ls_iterations",
    "cone",
    "floor_contact",
    "base",
    "puck",
    "puck_sides",
    "max_qvel",
    "matmul_precision",
    "impl",
    "worlds",
)
TOLERANCE = {"FetchReach": 0.05, "FetchPush": 0.07, "FetchSlide": 0.20, "FetchPickAndPlace": 0.07}


def mat2euler(mat: jax.Array) -> jax.Array:
    """The original's ``rotations.mat2euler`` for one ``[3, 3]`` rotation matrix."""
    cy = jnp.sqrt(mat[2, 2] ** 2 + mat[1, 2] ** 2)
    cond = cy > np.finfo(np.float64).eps * 4.0
    z = jnp.where(cond, -jnp.arctan2(mat[0, 1], mat[0, 0]), -jnp.arctan2(-mat[1, 0], mat[1, 1]))
    y = -jnp.arctan2(-mat[0, 2], cy)
    x = jnp.where(cond, -jnp.arctan2(mat[1, 2], mat[2, 2]), 0.0)
    return jnp.stack([x, y, z])


class FetchEnv(GoalEnv):
    """One Fetch task as a Brax ``Env`` over MJX; see the module docstring."""

    goal_size = 3

    def __init__(self, name: str, config: FetchConfig, spec: mujoco.MjSpec | None = None):
        """Task ``name`` under ``config``; ``spec``: an MJCF to build in place of ``assets/<config.xml>`` (one with
        the same names: the original's, or a variant of it), its puck as it stands (see ``model.build``)."""
        config.validate()
        impl = physics.resolve_impl(config.impl)
        puck = ("prism" if impl == "jax" else "cylinder") if config.puck == "auto" else config.puck
        require(
            not (impl == "jax" and puck == "cylinder"),
            "puck",
            "'cylinder' needs impl='c' or 'warp' (MJX-JAX has no cylinder-box collision); use puck='prism'",
        )
        config = dataclasses.replace(config, impl=impl, puck=puck)
        self.name = name
        self.config = config
        self.obs_tokens = OBJECT_TOKENS if config.has_object else REACH_TOKENS
        check_tokens(self.obs_tokens, self.obs_tokens[-1].stop)
        self.tolerance = TOLERANCE[name]
        self.spec = None if spec is None else spec.copy()
        self.fm: FetchModel = build(config.xml, config.physics, config.gripper_extra_height, spec)
        physics.check_model(self.fm.mj_model, impl)
        self.sys, self._data0 = physics.place(self.fm.mj_model, self.fm.setup_data, impl, config.worlds)
        self._initial_grip = jnp.asarray(self.fm.initial_grip, jnp.float32)
        self._obs0 = self._obs(self._data0)

    @staticmethod
    def default_config(name: str) -> FetchConfig:
        """The original's constants for task ``name``."""
        return TASKS[name]

    @property
    def dt(self) -> float:
        return self.config.n_substeps * self.config.timestep

    @property
    def physics(self) -> str:
        return "mujoco-c" if self.config.impl == "c" else f"mjx-{self.config.impl}"

    @property
    def shards_over_devices(self) -> bool:
        # MJX-Warp's custom calls, and MuJoCo C's host callback, take every world of a call on one device
        return self.config.impl == "jax"

    def sized_for(self, worlds: int) -> "FetchEnv":
        """This task with MJX-Warp's contact pool sized for ``worlds`` envs per call (others: itself)."""
        if self.config.impl != "warp" or worlds == self.config.worlds:
            return self
        return FetchEnv(self.name, dataclasses.replace(self.config, worlds=worlds), self.spec)

    # -- observation --------------------------------------------------------------
    def _site_vel(self, data: mjx.Data, site: int, mask: np.ndarray) -> tuple[jax.Array, jax.Array]:
        point = data.site_xpos[site]
        root = self.fm.mj_model.body_rootid[self.fm.mj_model.site_bodyid[site]]
        offset = point - data.subtree_com[root]
        cdof = data.cdof
        jacp = (cdof[:, 3:] + jnp.cross(cdof[:, :3], offset)) * mask[:, None]
        jacr = cdof[:, :3] * mask[:, None]
        return data.qvel @ jacp, data.qvel @ jacr

    def _obs(self, data: mjx.Data) -> jax.Array:
        fm, dt = self.fm, self.dt
        grip_pos = data.site_xpos[fm.grip_site]
        grip_velp = self._site_vel(data, fm.grip_site, fm.grip_dof_mask)[0] * dt
        gripper_state = data.qpos[fm.finger_qpos_adr]
        gripper_vel = data.qvel[fm.finger_qvel_adr] * dt
        if not self.config.has_object:
            return jnp.concatenate([grip_pos, gripper_state, grip_velp, gripper_vel])
        object_pos = data.site_xpos[fm.object_site]
        object_rot = mat2euler(data.site_xmat[fm.object_site])
        velp, velr = self._site_vel(data, fm.object_site, fm.object_dof_mask)
        return jnp.concatenate(
            [
                grip_pos,
                object_pos,
                object_pos - grip_pos,
                gripper_state,
                object_rot,
                velp * dt - grip_velp,
                velr * dt,
                grip_velp,
                gripper_vel,
            ]
        )

    def _achieved(self, obs: jax.Array) -> jax.Array:
        return obs[3:6] if self.config.has_object else obs[0:3]

    def _goal_obs(self, obs: jax.Array, goal: jax.Array) -> dict[str, jax.Array]:
        return {"observation": obs, "achieved_goal": self._achieved(obs), "desired_goal": goal}

    # -- reset --------------------------------------------------------------------
    def sample_object_xy(self, rng: jax.Array) -> jax.Array:
        """Initial grip xy + U(-obj_range, obj_range)^2, redrawn until >= min distance from the gripper."""
        grip_xy = self._initial_grip[:2]
        r = self.config.obj_range

        def draw(carry):
            key, _ = carry
            key, sub = jax.random.split(key)
            return key, grip_xy + jax.random.uniform(sub, (2,), minval=-r, maxval=r)

        def invalid(carry):
            return jnp.linalg.norm(carry[1] - grip_xy) < self.config.min_object_gripper_distance

        return jax.lax.while_loop(invalid, draw, (rng, grip_xy))[1]

    def sample_goal(self, rng: jax.Array, heldout=False) -> jax.Array:
        """The original's ``_sample_goal``; with ``goal_box``, xy from its training or held-out region.

        Raises:
          ValueError: ``heldout`` is asked for without a ``goal_box``.
        """
        c = self.config
        k1, k2, k3 = jax.random.split(rng, 3)
        offset = jax.random.uniform(k1, (3,), minval=-c.target_range, maxval=c.target_range)
        check_heldout(c.goal_box, heldout)
        if c.goal_box is not None:
            offset = offset.at[:2].set(region_xy(jax.random.fold_in(k1, 1), c.goal_box, c.target_range, heldout))
        goal = self._initial_grip + offset
        if not c.has_object:
            return goal
        goal = goal + jnp.asarray(c.target_offset, jnp.float32)
        z = jnp.float32(self.fm.height_offset)
        if c.target_in_the_air:
            lift = jax.random.uniform(k3, (), minval=0.0, maxval=c.max_in_air_height)
            z = z + jnp.where(jax.random.uniform(k2) < c.in_air_probability, lift, 0.0)
        return goal.at[2].set(z)

    def reset_to(self, object_xy: jax.Array | None, goal: jax.Array, rng: jax.Array | None = None) -> State:
        """The reset state with the object at ``object_xy`` (ignored for Reach) and ``goal``.

        Only the object's qpos differs from the setup state, so its observation is
        the setup observation with the object entries moved (the object rests,
        unrotated, at its setup height); ``tests/test_fetch_env.py`` checks this
        against a full forward pass.
        """
        data, obs = physics.fresh(self._data0), self._obs0
        if self.config.has_object:
            adr = self.fm.object_qpos_adr
            data = data.replace(qpos=data.qpos.at[adr : adr + 2].set(object_xy))
            obj = jnp.concatenate([object_xy, obs[5:6]])
            obs = obs.at[3:6].set(obj).at[6:9].set(obj - obs[0:3])
        goal = jnp.asarray(goal, jnp.float32)
        ag = self._achieved(obs)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=data,
            obs=self._goal_obs(obs, goal),
            reward=self.compute_reward(ag, goal),
            done=zero,
            metrics={"is_success": self.is_success(ag, goal), "diverged": zero, "overflow": zero},
            info={
                "steps": jnp.zeros((), jnp.int32),
                "rng": jax.random.PRNGKey(0) if rng is None else rng,
            },
        )

    def reset(self, rng: jax.Array, heldout=False) -> State:
        """Fresh object position (object tasks) and goal, from the setup state.

        Args:
          rng: key.
          heldout: with ``goal_box``: draw the goal from the held-out region (bool, or a traced bool).
        """
        k_obj, k_goal, k_next = jax.random.split(rng, 3)
        xy = self.sample_object_xy(k_obj) if self.config.has_object else None
        return self.reset_to(xy, self.sample_goal(k_goal, heldout), k_next)

    # -- step ---------------------------------------------------------------------
    def physics_step(self, data: mjx.Data, action: jax.Array) -> mjx.Data:
        """One env step of the original's control: mocap and finger targets, then the substeps."""
        fm = self.fm
        data = physics.clear_overflow(data)
        action = jnp.clip(action, -1.0, 1.0)
        gripper = jnp.zeros(()) if self.config.block_gripper else action[3]
        if fm.finger_act.size:
            ctrl = data.ctrl.at[fm.finger_act].set(data.qpos[fm.finger_qpos_adr] + gripper)
            data = data.replace(ctrl=ctrl)
        body = fm.gripper_body
        data = data.replace(
            mocap_pos=(data.xpos[body] + action[:3] * MAX_POS_DELTA)[None],
            mocap_quat=(data.xquat[body] + GRIPPER_QUAT)[None],
        )
        # blocked fingers: the original pins their qpos to 0 after the substeps, then runs mj_forward
        pin = fm.finger_qpos_adr if self.config.block_gripper else np.zeros(0, np.int32)
        with jax.default_matmul_precision(self.config.matmul_precision):
            return physics.advance(self.sys, data, self.config.n_substeps, pin)

    def step(self, state: State, action: jax.Array) -> State:
        """Applies ``action``; ``done`` is 1 once ``episode_length`` steps have run."""
        data = self.physics_step(state.pipeline_state, action)
        overflow = physics.overflowed(data)
        obs = self._obs(data)
        bad = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)) & jnp.all(jnp.isfinite(obs)))
        bad = bad | jnp.any(jnp.abs(data.qvel) > self.config.max_qvel)
        goal = state.obs["desired_goal"]
        rng, k_obj = jax.random.split(state.info["rng"])
        fresh = self.reset_to(self.sample_object_xy(k_obj) if self.config.has_object else None, goal)
        data = data.where(bad, fresh.pipeline_state)
        obs = jnp.where(bad, fresh.obs["observation"], obs)
        ag = self._achieved(obs)
        steps = state.info["steps"] + 1
        return state.replace(
            pipeline_state=data,
            obs=self._goal_obs(obs, goal),
            reward=self.compute_reward(ag, goal),
            done=(steps >= self.config.episode_length).astype(jnp.float32),
            metrics={
                "is_success": self.is_success(ag, goal),
                "diverged": bad.astype(jnp.float32),
                "overflow": overflow.astype(jnp.float32),
            },
            info={**state.info, "steps": steps, "rng": rng},
        )


def _factory(name: str):
    def make(**overrides: Any) -> FetchEnv:
        return FetchEnv(name, replace_config(TASKS[name], overrides))

    make.__doc__ = f"``{name}`` with validated config overrides (see ``FetchConfig``)."
    return make


def _resolve(overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` with the physics implementation chosen (``physics.resolve_impl``)."""
    return {**overrides, "impl": physics.resolve_impl(overrides.get("impl", "auto"))}


for _name in TASKS:
    register(_name, _factory(_name), _resolve)
