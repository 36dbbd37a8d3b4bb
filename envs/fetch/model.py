"""Builds the MuJoCo model of a Fetch task and runs the original's arm setup, in numpy.

Everything here happens once, at env construction, on the CPU with plain
MuJoCo: load the task MJCF (``assets/``), give the Slide puck the shape the
physics implementation collides (the original's cylinder on MuJoCo C and MJX-Warp, a
convex prism mesh on MJX-JAX, which has no cylinder-box collision; the cylinder's
contacts are set up by :func:`puck_contacts`), apply the
physics options of the config, look up every id, and replay the original's
``_env_setup`` (gymnasium-robotics 1.4.2 ``fetch_env.py``) to get the initial
state that every reset starts from. :func:`bounds` sizes MJX-Warp's contact
and constraint buffers from the model.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

ASSETS = Path(__file__).parent / "assets"

# The original's initial qpos of the object joint, per task file (its ``initial_qpos``).
OBJECT_QPOS0 = {
    "push.xml": (1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0),
    "pick_and_place.xml": (1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0),
    "slide.xml": (1.7, 1.1, 0.41, 1.0, 0.0, 0.0, 0.0),
}
# The original's initial qpos of the base slides (robot0:slide0..2), per task file.
BASE_QPOS0 = {
    "reach.xml": (0.4049, 0.48, 0.0),
    "push.xml": (0.405, 0.48, 0.0),
    "pick_and_place.xml": (0.405, 0.48, 0.0),
    "slide.xml": (0.05, 0.48, 0.0),
}
BASE_SLIDES = ("robot0:slide0", "robot0:slide1", "robot0:slide2")
GRIPPER_SETUP_OFFSET = np.array([-0.498, 0.005, -0.431])
GRIPPER_QUAT = np.array([1.0, 0.0, 1.0, 0.0])
SETUP_STEPS = 10
CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
PUCKS = ("cylinder", "prism")
BASES = ("floor", "fixed")

_G = mujoco.mjtGeom
# The most contacts MuJoCo Warp's narrow phase (3.17) writes for one geom pair, by the pair's
# types: box-box and plane-box clip up to 8 points (collision_primitive_core.py), plane-cylinder
# 4, the convex (GJK/EPA multi-contact) path 4 (collision_convex.py). Pairs not listed here
# are refused by :func:`bounds`.
PAIR_CONTACTS = {
    frozenset({_G.mjGEOM_BOX}): 8,
    frozenset({_G.mjGEOM_PLANE, _G.mjGEOM_BOX}): 8,
    frozenset({_G.mjGEOM_PLANE, _G.mjGEOM_CYLINDER}): 4,
    frozenset({_G.mjGEOM_PLANE, _G.mjGEOM_MESH}): 4,
    frozenset({_G.mjGEOM_BOX, _G.mjGEOM_CYLINDER}): 4,
    frozenset({_G.mjGEOM_BOX, _G.mjGEOM_MESH}): 4,
}


def puck_vertices(radius: float, half_height: float, sides: int) -> np.ndarray:
    """Vertices of the regular ``sides``-gon prism inscribed in the puck cylinder.

    The mass comes from the geom's ``mass`` attribute, so the puck weighs what
    the original's does; its inertia is the prism's.
    """
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    top = np.concatenate([ring, np.full((sides, 1), half_height)], axis=1)
    bottom = np.concatenate([ring, np.full((sides, 1), -half_height)], axis=1)
    return np.concatenate([top, bottom]).astype(np.float64)


@dataclasses.dataclass(frozen=True)
class Physics:
    """Physics options (``FetchConfig`` holds their defaults, the original's)."""

    n_substeps: int
    timestep: float
    iterations: int
    ls_iterations: int
    cone: str
    floor_contact: bool
    base: str
    puck: str
    puck_sides: int
    impl: str


@dataclasses.dataclass(frozen=True)
class FetchModel:
    """A compiled task model, its ids and the initial state after the arm setup.

    Attributes:
      mj_model: the compiled ``mujoco.MjModel``.
      grip_site, object_site: site ids (``object_site`` is -1 without object).
      gripper_body: body id of ``robot0:gripper_link`` (the mocap weld target).
      object_qpos_adr, object_qvel_adr: addresses of the free joint (-1 without object).
      finger_qpos_adr, finger_qvel_adr: ``[r, l]`` finger joint addresses.
      finger_act: actuator ids driving the ``[r, l]`` fingers (empty when none).
      grip_dof_mask, object_dof_mask: ``[nv]`` 0/1 masks of the dofs that move each site.
      qpos0, qvel0: the state after the original's setup (the reset state).
      initial_grip: grip site position after setup (goal sampling centre).
      height_offset: object site height after setup (0 without object).
      setup_data: ``mujoco.MjData`` at the reset state (forward computed).
    """

    mj_model: mujoco.MjModel
    grip_site: int
    object_site: int
    gripper_body: int
    object_qpos_adr: int
    object_qvel_adr: int
    finger_qpos_adr: np.ndarray
    finger_qvel_adr: np.ndarray
    finger_act: np.ndarray
    grip_dof_mask: np.ndarray
    object_dof_mask: np.ndarray
    qpos0: np.ndarray
    qvel0: np.ndarray
    initial_grip: np.ndarray
    height_offset: float
    setup_data: mujoco.MjData


def _compile(xml: str, physics: Physics, spec: mujoco.MjSpec | None) -> mujoco.MjModel:
    puck = xml == "slide.xml" and spec is None  # a given spec's puck keeps its shape and contacts
    spec = mujoco.MjSpec.from_file(str(ASSETS / xml)) if spec is None else spec.copy()
    if puck and physics.puck == "prism":
        geom = spec.geom("object0")
        radius, half_height = geom.size[0], geom.size[1]
        mesh = spec.add_mesh()
        mesh.name = "puck"
        mesh.uservert = puck_vertices(radius, half_height, physics.puck_sides).ravel()
        geom.type = mujoco.mjtGeom.mjGEOM_MESH
        geom.meshname = "puck"
        for pair in spec.pairs:
            if "object0" in (pair.geomname1, pair.geomname2):
                pair.margin = 0.0  # MJX-JAX collides meshes without margins
    if puck and physics.puck == "cylinder":
        puck_contacts(spec, physics.impl)
    if not physics.floor_contact:
        for pair in list(spec.pairs):
            if {pair.geomname1, pair.geomname2} == {"object0", "floor0"}:
                spec.delete(pair)
    if physics.base == "fixed":
        weld_base(spec, xml)
    model = spec.compile()
    model.opt.timestep = physics.timestep
    model.opt.iterations = physics.iterations
    model.opt.ls_iterations = physics.ls_iterations
    model.opt.cone = CONES[physics.cone]
    return model


def puck_contacts(spec: mujoco.MjSpec, impl: str) -> None:
    """The Slide cylinder puck's contacts on MuJoCo C and MJX-Warp (``impl``): native convex collisions (MuJoCo C:
    slide.xml's ``nativeccd="disable"`` cleared; MJX-Warp has no other) with one contact per convex pair
    (multicontact off), and the puck's table pair moved to a massless box inside it whose bottom face is the
    puck's and whose corners lie on the rim, on the puck's x and y axes.

    The original's MuJoCo 3.11 meets a finger edge striking the puck's side, a box-cylinder pair with the
    finger's margin, with its native convex collision, mostly on one contact whose normal runs from the edge to
    the puck's axis. MuJoCo 3.17 (C and MJX-Warp alike) gives such a pair two rim contacts with the finger face's
    normal, so a struck puck goes where the face points; libccd (``nativeccd="disable"``, MuJoCo C only) sends
    it along the right line but a little faster, and a little off, than the original
    (docs/FIDELITY.md, "The strike family"). With ``multiccd`` disabled, a box-cylinder pair makes one native
    contact, as the original's. It would leave the puck resting on the table on one contact too; box-box pairs
    keep their multiple contacts (a primitive collision, independent of ``multiccd``: MuJoCo C's always,
    MJX-Warp's with ``nativeccd`` disabled), and the box's four bottom corners are where the original's rim
    contacts with a resting puck lie.
    """
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    if impl == "c":
        spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
    puck = spec.geom("object0")
    radius, half_height = puck.size[0], puck.size[1]
    base = spec.body("object0").add_geom()
    base.name = "object0:base"
    base.type = mujoco.mjtGeom.mjGEOM_BOX
    base.size = [radius / np.sqrt(2), radius / np.sqrt(2), half_height]
    base.quat = [np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)]  # 45 degrees about z: corners on the axes
    base.mass = 0.0
    base.group = 3
    base.contype = base.conaffinity = 0
    for pair in spec.pairs:
        if {pair.geomname1, pair.geomname2} == {"object0", "table0"}:
            pair.geomname1, pair.geomname2 = "object0:base", "table0"


def weld_base(spec: mujoco.MjSpec, xml: str) -> None:
    """Welds the robot's base to the world where the original's initial slide qpos puts it: the slides and
    any explicit pair of the base's geom are removed (``env.base="fixed"``)."""
    for name in BASE_SLIDES:
        spec.delete(spec.joint(name))
    base = spec.body("robot0:base_link")
    base.pos = np.asarray(base.pos) + np.asarray(BASE_QPOS0[xml])
    for pair in list(spec.pairs):
        if "robot0:base_link" in (pair.geomname1, pair.geomname2):
            spec.delete(pair)


def _dof_mask(model: mujoco.MjModel, body: int) -> np.ndarray:
    """1 for each dof whose joint lies on the path from ``body`` to the world."""
    mask = np.zeros(model.nv)
    for dof in range(model.nv):
        b = body
        while b > 0:
            if model.dof_bodyid[dof] == b:
                mask[dof] = 1.0
                break
            b = model.body_parentid[b]
    return mask


def _id(model, kind, name) -> int:
    return mujoco.mj_name2id(model, kind, name)


def build(xml: str, physics: Physics, gripper_extra_height: float, spec: mujoco.MjSpec | None = None) -> FetchModel:
    """Compiles ``assets/xml`` and replays the original's arm setup.

    ``spec``, an MJCF of the task ``xml`` with the same names (the original's, or a variant of it), is compiled
    in place of ``assets/xml`` with the physics options but its own puck: the Slide puck's shape and contacts
    (``physics.puck``, :func:`puck_contacts`) are set on ``assets/`` alone.

    The setup (gymnasium-robotics ``MujocoFetchEnv._env_setup``): base slides
    and object joint at the original's initial qpos, forward, mocap to the grip site plus
    ``[-0.498, 0.005, -0.431 + gripper_extra_height]`` with quaternion
    ``[1, 0, 1, 0]``, 10 control steps. Its final qpos/qvel is the reset state.
    """
    model = _compile(xml, physics, spec)
    data = mujoco.MjData(model)
    has_object = xml in OBJECT_QPOS0
    obj_joint = _id(model, mujoco.mjtObj.mjOBJ_JOINT, "object0:joint")
    if physics.base == "floor":
        for name, q in zip(BASE_SLIDES, BASE_QPOS0[xml]):
            data.qpos[model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = q
    if has_object:
        adr = model.jnt_qposadr[obj_joint]
        data.qpos[adr : adr + 7] = OBJECT_QPOS0[xml]
    mujoco.mj_forward(model, data)

    grip_site = _id(model, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
    data.mocap_pos[0] = GRIPPER_SETUP_OFFSET + np.array([0, 0, gripper_extra_height]) + data.site_xpos[grip_site]
    data.mocap_quat[0] = GRIPPER_QUAT
    for _ in range(SETUP_STEPS):
        mujoco.mj_step(model, data, nstep=physics.n_substeps)
    qpos0, qvel0 = data.qpos.copy(), data.qvel.copy()
    initial_grip = data.site_xpos[grip_site].copy()
    object_site = _id(model, mujoco.mjtObj.mjOBJ_SITE, "object0") if has_object else -1
    height_offset = float(data.site_xpos[object_site][2]) if has_object else 0.0

    # The reset state, as the original's _reset_sim leaves it (mj_resetData, then qpos/qvel).
    mujoco.mj_resetData(model, data)
    data.qpos[:], data.qvel[:] = qpos0, qvel0
    mujoco.mj_forward(model, data)

    fingers = [
        _id(model, mujoco.mjtObj.mjOBJ_JOINT, f"robot0:{s}_gripper_finger_joint") for s in ("r", "l")
    ]
    finger_act = [
        _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"robot0:{s}_gripper_finger_joint") for s in ("r", "l")
    ]
    gripper_body = _id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0:gripper_link")
    object_body = _id(model, mujoco.mjtObj.mjOBJ_BODY, "object0")
    return FetchModel(
        mj_model=model,
        grip_site=grip_site,
        object_site=object_site,
        gripper_body=gripper_body,
        object_qpos_adr=int(model.jnt_qposadr[obj_joint]) if has_object else -1,
        object_qvel_adr=int(model.jnt_dofadr[obj_joint]) if has_object else -1,
        finger_qpos_adr=model.jnt_qposadr[fingers].astype(np.int32),
        finger_qvel_adr=model.jnt_dofadr[fingers].astype(np.int32),
        finger_act=np.array([a for a in finger_act if a >= 0], dtype=np.int32),
        grip_dof_mask=_dof_mask(model, model.site_bodyid[grip_site]),
        object_dof_mask=_dof_mask(model, object_body) if has_object else np.zeros(model.nv),
        qpos0=qpos0,
        qvel0=qvel0,
        initial_grip=initial_grip,
        height_offset=height_offset,
        setup_data=data,
    )


@dataclasses.dataclass(frozen=True)
class Bounds:
    """Per-world upper bounds of a model's contacts and constraint rows (see :func:`bounds`)."""

    contacts: int
    rows: int


def bounds(model: mujoco.MjModel) -> Bounds:
    """The most contacts and constraint rows one world of ``model`` can have at once.

    Contacts: every explicit pair at the most points its geom types produce
    (``PAIR_CONTACTS``). Rows: 6 per weld, each contact's rows (pyramidal cone:
    ``2 (condim - 1)``, 1 for condim 1; elliptic: ``condim``), one per limited
    joint (only one side of a range can be violated) and one per dof with
    friction loss. MJX-Warp's contact pool holds ``contacts`` times the worlds of
    one call and its constraint arrays ``rows`` per world, so neither can overflow.

    Raises:
      ValueError: the model collides geoms outside explicit pairs, has a pair of
        types without a known bound, or has equalities other than welds or tendons.
    """
    if np.any((model.geom_contype != 0) | (model.geom_conaffinity != 0)):
        raise ValueError("envs.fetch.model.bounds covers explicit <pair> contacts only; set contype=conaffinity=0")
    if model.ntendon or not np.all(model.eq_type == mujoco.mjtEq.mjEQ_WELD):
        raise ValueError("envs.fetch.model.bounds covers weld equalities and no tendons")
    pyramidal = model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    contacts = rows = 0
    for p in range(model.npair):
        types = frozenset(_G(model.geom_type[g]) for g in (model.pair_geom1[p], model.pair_geom2[p]))
        if types not in PAIR_CONTACTS:
            raise ValueError(f"no contact bound for pair {p} of geom types {sorted(t.name for t in types)}")
        n, condim = PAIR_CONTACTS[types], int(model.pair_dim[p])
        contacts += n
        rows += n * ((1 if condim == 1 else 2 * (condim - 1)) if pyramidal else condim)
    rows += 6 * model.neq + int(np.sum(model.jnt_limited)) + int(np.sum(model.dof_frictionloss > 0))
    return Bounds(contacts=contacts, rows=rows)
