"""The render-only Fetch models: the original's visual scene, driven by the physics model's state.

The physics MJCF (``assets/``, :mod:`envs.fetch.model`) draws its collision
primitives. gymnasium-robotics 1.4.2 ships the Fetch's meshes, materials and
textures with its task MJCFs (``gymnasium_robotics/envs/assets``: ``fetch/*.xml``,
``stls/fetch/``, ``textures/``); :func:`original_assets` finds them in the side
environment of ``make reference-venv`` (they are not copied into this repository),
and :func:`build` compiles a task's original MJCF with the physics model's joints:
the head joints, which the physics MJCF fixes, removed, and with ``base="fixed"``
the base welded as :func:`envs.fetch.model.weld_base` welds it. Nothing here
changes the physics models.

:func:`mapping` pairs the two models' joints and mocap bodies by name, so a
simulated state (``qpos``, ``mocap_pos``, ``mocap_quat``) is drawn as it is; a
joint or mocap body of one model that the other lacks, or has of another type,
is an error naming it.
"""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import mujoco
import numpy as np

from envs.fetch import model

# Joints of the original's robot.xml that the physics MJCF fixes (its assets/robot.xml says why).
FIXED_JOINTS = ("robot0:head_pan_joint", "robot0:head_tilt_joint")
_FIND = "import importlib.util as u; s = u.find_spec('gymnasium_robotics'); print(s.origin if s else '')"
_WIDTH = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}  # qpos per joint; slide, hinge: 1


@dataclasses.dataclass(frozen=True)
class Mapping:
    """Where a drawn model's state comes from in a simulated model's.

    Attributes:
      qpos: ``[drawn nq]`` indices into the simulated ``qpos``.
      mocap: ``[drawn nmocap]`` indices into the simulated mocap bodies.
    """

    qpos: np.ndarray
    mocap: np.ndarray


def original_assets(python: Path) -> Path:
    """The original's Fetch asset folder (``gymnasium_robotics/envs/assets/fetch``) in the side environment
    whose interpreter is ``python``; the package is located, not imported.

    Raises:
      ValueError: ``python`` does not exist or cannot run, or has no gymnasium-robotics with Fetch assets
        (the message says to run ``make reference-venv``).
    """
    install = "make reference-venv builds the side environment (.venv-ref) with gymnasium-robotics 1.4.2"
    if not Path(python).is_file():
        raise ValueError(f"{python} does not exist: {install}")
    try:
        found = subprocess.run([str(python), "-c", _FIND], capture_output=True, text=True, check=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        raise ValueError(f"{python} cannot run ({e}): {install}") from e
    origin = found.stdout.strip()
    if not origin:
        raise ValueError(f"{python} has no gymnasium_robotics: {install}")
    assets = Path(origin).parent / "envs" / "assets" / "fetch"
    if not assets.is_dir():
        raise ValueError(f"{python}'s gymnasium_robotics has no Fetch assets ({assets}): {install}")
    return assets


def build(assets: Path, xml: str, base: str) -> mujoco.MjModel:
    """The original's task MJCF ``assets/xml`` as gymnasium-robotics draws it, with the physics model's joints.

    Args:
      assets: the original's Fetch asset folder (:func:`original_assets`).
      xml: the task file (``FetchConfig.xml``).
      base: ``FetchConfig.base``; ``"fixed"`` welds the base to the world.

    Raises:
      ValueError: the original's MJCF has no joint of ``FIXED_JOINTS`` (another version than 1.4.2's).
    """
    spec = mujoco.MjSpec.from_file(str(Path(assets) / xml))
    for name in FIXED_JOINTS:
        joint = spec.joint(name)
        if joint is None:
            raise ValueError(f"the original's {xml} has no joint {name!r} (gymnasium-robotics 1.4.2 has)")
        spec.delete(joint)
    if base == "fixed":
        model.weld_base(spec, xml)
    return spec.compile()


def _joints(m: mujoco.MjModel, which: str) -> dict[str, int]:
    names = {}
    for j in range(m.njnt):
        name = m.joint(j).name
        if not name or name in names:
            raise ValueError(f"joint {j} of the {which} model has {'a repeated' if name else 'no'} name {name!r}")
        names[name] = j
    return names


def _mocaps(m: mujoco.MjModel) -> dict[str, int]:
    return {m.body(b).name: int(m.body_mocapid[b]) for b in range(m.nbody) if m.body_mocapid[b] >= 0}


def _same_names(simulated: set[str], drawn: set[str], one: str, many: str) -> None:
    """Raises ValueError naming the names (of ``one`` kind, ``many`` of them) that only one model has."""
    for names, here, there in ((simulated - drawn, "simulated", "drawn"), (drawn - simulated, "drawn", "simulated")):
        if names:
            what = f"{one} {sorted(names)[0]!r} is" if len(names) == 1 else f"{many} {sorted(names)} are"
            raise ValueError(f"{what} in the {here} model but not in the {there} model")


def mapping(simulated: mujoco.MjModel, drawn: mujoco.MjModel) -> Mapping:
    """Pairs the joints and mocap bodies of ``drawn`` with ``simulated``'s, by name.

    Raises:
      ValueError: joints or mocap bodies that only one model has, a joint of another type in the other, or an
        unnamed or repeated joint name; the message names them.
    """
    sim_joints, drawn_joints = _joints(simulated, "simulated"), _joints(drawn, "drawn")
    _same_names(set(sim_joints), set(drawn_joints), "joint", "joints")
    qpos = np.zeros(drawn.nq, dtype=np.int64)
    for name, j in drawn_joints.items():
        i = sim_joints[name]
        kind, other = mujoco.mjtJoint(drawn.jnt_type[j]), mujoco.mjtJoint(simulated.jnt_type[i])
        if kind != other:
            raise ValueError(f"joint {name!r} is {other.name} in the simulated model but {kind.name} in the drawn")
        width = _WIDTH.get(kind, 1)
        src, dst = simulated.jnt_qposadr[i], drawn.jnt_qposadr[j]
        qpos[dst : dst + width] = np.arange(src, src + width)
    sim_mocaps, drawn_mocaps = _mocaps(simulated), _mocaps(drawn)
    _same_names(set(sim_mocaps), set(drawn_mocaps), "mocap body", "mocap bodies")
    mocap = np.zeros(drawn.nmocap, dtype=np.int64)
    for name, k in drawn_mocaps.items():
        mocap[k] = sim_mocaps[name]
    return Mapping(qpos=qpos, mocap=mocap)
