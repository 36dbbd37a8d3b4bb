"""Which parts of the original MJCF its free-space grip paths depend on, measured with MuJoCo C.

    python -m experiments.model_ablation --out experiments/results [--original-python .venv-ref/bin/python]

Replays every recorded 50-step run of every task (``tests/data/fetch_reference``,
recorded on MuJoCo 3.11) with this process's MuJoCo (3.17) and the original's
control law (``envs.fetch.fidelity.replay_c``) on

* the original MJCF (gymnasium-robotics 1.4.2's assets, found through the side
  environment's python), unchanged and with one change each: the head joints
  removed; the base's floor contact removed; the base welded to the world at
  its initial slide qpos (no slides, no floor contact); the base mesh replaced
  by the box this project's MJCF uses and every other robot mesh kept out of
  collisions;
* this project's MJCF with ``base="floor"`` (the default) and ``base="fixed"``,

and writes the largest grip-site distance from the recording per run (mm) to
``OUT/model_ablation_cpu.json``. The unchanged original row is MuJoCo 3.11 ->
3.17 alone; a change that moves a row away from it is one the paths depend on.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

import envs
from envs.fetch import fidelity, model, visual
from phes_jax import evaluate

TASKS = {"FetchReach": "reach.xml", "FetchPush": "push.xml", "FetchSlide": "slide.xml", "FetchPickAndPlace": "pick_and_place.xml"}
FINGERS = ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")


def _exclude_base_floor(spec: mujoco.MjSpec) -> None:
    e = spec.add_exclude()
    e.bodyname1, e.bodyname2 = "world", "robot0:base_link"


def _no_head(spec: mujoco.MjSpec, xml: str) -> None:
    for j in visual.FIXED_JOINTS:
        spec.delete(spec.joint(j))


def _no_floor(spec: mujoco.MjSpec, xml: str) -> None:
    _exclude_base_floor(spec)


def _welded(spec: mujoco.MjSpec, xml: str) -> None:
    model.weld_base(spec, xml)
    _exclude_base_floor(spec)


def _box_base(spec: mujoco.MjSpec, xml: str) -> None:
    """The base mesh becomes this project's base box (size and place read from its MJCF)."""
    for g in spec.geoms:
        if g.name.startswith("robot0:") and "finger" not in g.name and g.name != "robot0:base_link":
            g.contype = g.conaffinity = 0
    box = mujoco.MjSpec.from_file(str(model.ASSETS / xml)).geom("robot0:base_link")
    g = spec.geom("robot0:base_link")
    g.type, g.meshname = mujoco.mjtGeom.mjGEOM_BOX, ""
    g.size, g.pos, g.quat = box.size, box.pos, box.quat


VARIANTS: dict[str, Callable[[mujoco.MjSpec, str], None] | None] = {
    "original": None,
    "original, head joints removed": _no_head,
    "original, base-floor contact removed": _no_floor,
    "original, base welded to the world": _welded,
    "original, base box, other meshes not colliding": _box_base,
}


def original_model(assets: Path, xml: str, change: Callable | None) -> mujoco.MjModel:
    """The original MJCF of ``xml``, ``change``d, with the mocap weld as the original's reset leaves it."""
    spec = mujoco.MjSpec.from_file(str(assets / xml))
    if change is not None:
        change(spec, xml)
    m = spec.compile()
    m.eq_data[0, :10] = (0, 0, 0, 0, 0, 0, 1, 0, 0, 0)  # reset_mocap_welds: anchor 0, relpose identity
    return m


def replay_original(m: mujoco.MjModel, task: str, arrays: dict, meta: dict) -> dict[str, float]:
    """Max grip deviation (mm) of each recorded run of ``task`` on the original-layout model ``m``."""
    p = fidelity.PREFIX[task]
    info = meta["tasks"][p]
    fingers = np.array([m.joint(j).qposadr[0] for j in FINGERS])
    act = np.array([m.actuator(j).id for j in FINGERS]) if m.nu else np.zeros(0, int)
    out = {}
    for name in fidelity.sequences(arrays, task):
        d = mujoco.MjData(m)
        fidelity.map_joints(m, info, arrays[f"{p}/{name}/start_qpos"], arrays[f"{p}/{name}/start_qvel"], d.qpos, d.qvel)
        path = fidelity.replay_c(m, d, arrays[f"{p}/{name}/actions"], m.site("robot0:grip").id,
                                 m.body("robot0:gripper_link").id, act, fingers, info["block_gripper"], info["n_substeps"])  # fmt: skip
        out[name] = float(np.linalg.norm(path - arrays[f"{p}/{name}/grip"], axis=1).max() * 1e3)
    return out


def replay_ours(task: str, base: str, arrays: dict, meta: dict) -> dict[str, float]:
    """Max grip deviation (mm) of each recorded run of ``task`` on this project's MJCF with ``base``."""
    env = envs.make(task, impl="jax", base=base)
    p = fidelity.PREFIX[task]
    return {
        n: float(np.linalg.norm(fidelity.replay_mujoco(env, arrays, meta, n) - arrays[f"{p}/{n}/grip"], axis=1).max() * 1e3)
        for n in fidelity.sequences(arrays, task)
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for model_ablation_cpu.json")
    p.add_argument("--original-python", default=evaluate.DEFAULT_ORIGINAL_PYTHON,
                   help="python of the side environment with gymnasium-robotics 1.4.2 (its assets are read)")  # fmt: skip
    args = p.parse_args()
    if not Path(args.original_python).is_file():
        p.error(f"--original-python {args.original_python} does not exist (make reference-venv builds it)")
    assets = visual.original_assets(Path(args.original_python))
    arrays, meta = fidelity.load_reference()
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for label, change in VARIANTS.items():
        rows[label] = {t: replay_original(original_model(assets, xml, change), t, arrays, meta) for t, xml in TASKS.items()}
    for base in ("floor", "fixed"):
        rows[f"this MJCF, base={base}"] = {t: replay_ours(t, base, arrays, meta) for t in TASKS}
    result = {"engine": f"MuJoCo C {mujoco.__version__} (float64)", "recorded_on": meta["versions"],
              "metric": "max grip-site distance from the recorded run, mm", "rows": rows}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "model_ablation_cpu.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    for label, tasks in rows.items():
        values = [v for runs in tasks.values() for v in runs.values()]
        free = [v for runs in tasks.values() for n, v in runs.items() if n.startswith("free_")]
        print(f"{label:<50} free-space {min(free):.3f}-{max(free):.3f} mm, every run {min(values):.3f}-{max(values):.3f} mm")
    print(f"written {path}")


if __name__ == "__main__":
    main()
