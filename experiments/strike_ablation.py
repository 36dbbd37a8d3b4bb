"""Which part of the FetchSlide MJCF the strike family depends on: the original's slide.xml moved part by part
towards this project's, each step played by MuJoCo C.

    python -m experiments.strike_ablation --out experiments/results [--episodes 400] \\
        [--original-python .venv-ref/bin/python]

``experiments.strike_family`` compares the family's strikes on the original (MuJoCo 3.11) with this project's
FetchSlide (MuJoCo 3.17). Two things differ between them: the release, and the MJCF. Here the release is held
at this process's MuJoCo and the MJCF moves, from gymnasium-robotics 1.4.2's own ``slide.xml`` (found
through the side environment's python) to this project's, one part at a time (``STEPS``, each on top of the
ones before):

* the original, libccd for convex pairs (``nativeccd`` disabled, as this project's MJCF had it on MuJoCo C)
  and the original's solver iterations (100 / 50);
* this project's options (10 / 10 iterations; the only other option the two differ in, ``differences``, is
  the collision flags, which the last two steps set);
* the puck's contacts (finger-puck, puck-table, puck-floor) as this project's explicit pairs, with their
  parameters;
* every contact as this project's explicit pairs: no other robot mesh collides, the finger-table and
  base-floor pairs;
* this project's base box in place of the base mesh;
* the head joints removed (this project fixes them);
* MuJoCo's native convex collisions with one contact per convex pair (``multiccd`` disabled): the original's
  MuJoCo 3.11 gave a pair with a margin (the finger boxes') one native contact, 3.17 gives it several;
* the puck's table pair on a massless box inside the puck (``envs.fetch.model.puck_contacts``), whose
  corners keep the resting puck on four table contacts without multicontact: this project's MJCF as MuJoCo C
  plays it.

Then ``NATIVE``, the original with MuJoCo 3.17's native convex collisions and multicontact (its defaults), and
``OURS``, this project's MJCF (``impl="c"``). The finger, puck and table geoms are the same in both files
(``differences`` lists every attribute of them and every option the compiled models differ in). Every row
plays each strike of ``strike_family.FAMILY`` from the original's starts and is compared with the original's
episodes (``strike_family_original_cpu.json``, MuJoCo 3.11) and, episode by episode, with the first row: how
far each puck comes to rest from where it did there (``strike_family.landing``). The recorded strike of the reference
data (open loop) is replayed on every row too (how far its puck ends from the recording's). Writes
``OUT/strike_ablation_cpu.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.fetch import fidelity, model, visual
from envs.fetch.env import TASKS, FetchConfig, FetchEnv
from experiments import model_ablation, strike_family
from experiments import scripted_transfer as st
from phes_jax import evaluate

TASK = strike_family.TASK
XML = "slide.xml"
KEPT = ("mjx", "median_difference_mm", "ks", "landing_mm", "paired", "within")  # of strike_family.compare
ORIGINAL_ITERATIONS = {"iterations": 100, "ls_iterations": 50}  # MuJoCo's defaults, which the original keeps
PUCK = "object0"
GEOMS = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link", PUCK, "table0")
GEOM_FIELDS = ("type", "size", "pos", "quat", "friction", "condim", "margin", "gap", "solref", "solimp", "solmix")
PAIR_FIELDS = ("condim", "friction", "solref", "solreffriction", "solimp", "margin", "gap")


def _libccd(spec: mujoco.MjSpec) -> None:
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)


def _pairs(spec: mujoco.MjSpec, geoms: Callable[[set[str]], bool]) -> None:
    """This project's explicit pairs whose geom names pass ``geoms`` added to ``spec``, with their parameters."""
    for pair in mujoco.MjSpec.from_file(str(model.ASSETS / XML)).pairs:
        if geoms({pair.geomname1, pair.geomname2}):
            p = spec.add_pair()
            p.geomname1, p.geomname2 = pair.geomname1, pair.geomname2
            for field in PAIR_FIELDS:
                setattr(p, field, getattr(pair, field))


def _puck_pairs(spec: mujoco.MjSpec) -> None:
    """The puck collides through this project's pairs alone."""
    _pairs(spec, lambda names: PUCK in names)
    spec.geom(PUCK).contype = spec.geom(PUCK).conaffinity = 0


def _all_pairs(spec: mujoco.MjSpec) -> None:
    """Every geom collides through this project's pairs alone."""
    _pairs(spec, lambda names: PUCK not in names)
    for g in spec.geoms:
        g.contype = g.conaffinity = 0


def _native_single(spec: mujoco.MjSpec) -> None:
    spec.option.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)


def _puck_box(spec: mujoco.MjSpec) -> None:
    model.puck_contacts(spec, "c")


def _box_base(spec: mujoco.MjSpec) -> None:
    model_ablation._box_base(spec, XML)


def _no_head(spec: mujoco.MjSpec) -> None:
    model_ablation._no_head(spec, XML)


# (label, change of the original's spec on top of the steps before, whether the project's options apply)
STEPS: tuple[tuple[str, Callable[[mujoco.MjSpec], None] | None, bool], ...] = (
    ("original, libccd, the original's iterations 100 / 50", _libccd, False),
    ("+ this project's iterations 10 / 10", None, True),
    ("+ the puck's contacts as this project's explicit pairs", _puck_pairs, True),
    ("+ every contact as this project's explicit pairs", _all_pairs, True),
    ("+ this project's base box", _box_base, True),
    ("+ the head joints removed", _no_head, True),
    ("+ native convex collisions, one contact per convex pair", _native_single, True),
    ("+ the puck's table pair on a box inside the puck", _puck_box, True),
)
NATIVE = "original, MuJoCo's native convex collisions, the original's iterations 100 / 50"
OURS = "this project's MJCF"


def original_spec(assets: Path) -> mujoco.MjSpec:
    """The original's ``slide.xml`` with the mocap weld as the original's reset leaves it (anchor 0, relpose
    identity: ``reset_mocap_welds``)."""
    spec = mujoco.MjSpec.from_file(str(assets / XML))
    spec.equalities[0].data[:10] = (0, 0, 0, 0, 0, 0, 1, 0, 0, 0)
    return spec


def variants(assets: Path) -> dict[str, tuple[mujoco.MjSpec | None, FetchConfig]]:
    """Every row's MJCF and config (MuJoCo C): ``STEPS`` on the original's spec, ``NATIVE`` and ``OURS`` (spec
    ``None``: this project's MJCF); ``FetchEnv(TASK, config, spec)`` builds a row's env."""
    config = dataclasses.replace(TASKS[TASK], impl="c", puck="cylinder")
    original = dataclasses.replace(config, **ORIGINAL_ITERATIONS)
    spec, rows = original_spec(assets), {}
    for label, change, ours in STEPS:
        if change is not None:
            change(spec)
        rows[label] = spec.copy(), config if ours else original
    rows[NATIVE] = original_spec(assets), original
    rows[OURS] = None, config
    return rows


def differences(a: mujoco.MjModel, b: mujoco.MjModel) -> dict[str, dict[str, list]]:
    """The options (``opt.*``) and the attributes of the finger, puck and table geoms (``geom.NAME.*``) in
    which the compiled models ``a`` and ``b`` differ: ``{name: [a's, b's]}``."""
    out = {}
    for field in dir(a.opt):
        x, y = getattr(a.opt, field), getattr(b.opt, field)
        if not field.startswith("_") and isinstance(x, (int, float, np.ndarray)) and not np.array_equal(x, y):
            out[f"opt.{field}"] = [np.asarray(x).tolist(), np.asarray(y).tolist()]
    for name in GEOMS:
        for field in GEOM_FIELDS:
            x, y = getattr(a.geom(name), field), getattr(b.geom(name), field)
            if not np.allclose(x, y):
                out[f"geom.{name}.{field}"] = [np.asarray(x).tolist(), np.asarray(y).tolist()]
    return out


def recorded_strike(env: FetchEnv) -> float:
    """Where the reference data's strike (its recorded actions, open loop) leaves the puck on ``env``: mm from
    where it came to rest in the recording."""
    arrays, meta = fidelity.load_reference()
    p = f"{fidelity.PREFIX[env.name]}/strike"
    qpos, qvel = fidelity.map_state(env, meta, arrays[f"{p}/start_qpos"], arrays[f"{p}/start_qvel"])
    goal, actions = jnp.asarray(arrays[f"{p}/start_goal"]), jnp.asarray(arrays[f"{p}/actions"])
    obs = jax.jit(fidelity.replay, static_argnums=0)(env, qpos, qvel, goal, actions)["obs"]
    return float(np.linalg.norm(np.asarray(obs)[-1, 3:6] - arrays[f"{p}/obs"][-1, 3:6]) * 1e3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder of strike_family_original_cpu.json and the JSON")
    p.add_argument("--episodes", type=int, default=400, help="episodes per strike and row (default 400)")
    p.add_argument("--original-python", default=evaluate.DEFAULT_ORIGINAL_PYTHON,
                   help="the side environment's python (gymnasium-robotics 1.4.2; its assets are read)")  # fmt: skip
    args = p.parse_args()
    if not Path(args.original_python).is_file():
        p.error(f"--original-python {args.original_python} does not exist (make reference-venv builds it)")
    original = strike_family.load_original(args.out)
    if original["episodes"] < args.episodes:
        p.error(f"{strike_family.ORIGINAL_FILE} holds {original['episodes']} episodes a strike, fewer than --episodes")
    seeds = original["first_seed"] + np.arange(args.episodes)
    start_xy = st.starts(TASK, seeds)[0]
    envs_ = {label: FetchEnv(TASK, config, spec)
             for label, (spec, config) in variants(visual.original_assets(Path(args.original_python))).items()}
    first = next(iter(envs_))
    result = {"engine": f"MuJoCo C {mujoco.__version__}", "original_versions": original["versions"],
              "episodes": args.episodes, "first_seed": int(seeds[0]),
              "differences": differences(envs_[first].fm.mj_model, envs_[OURS].fm.mj_model), "rows": {}}  # fmt: skip
    path = args.out / "strike_ablation_cpu.json"
    played: dict[str, dict] = {}
    for label, env in envs_.items():
        played[label] = {name: ep for name, (ep, _) in strike_family.play(env, strike_family.FAMILY, seeds).items()}
        row = result["rows"][label] = {"recorded_strike_mm": recorded_strike(env), "strikes": {}}
        for name, ep in played[label].items():
            theirs = {k: v[: args.episodes] for k, v in original["strikes"][name]["episodes"].items()}
            c = strike_family.compare(ep, theirs, start_xy)
            row["strikes"][name] = {k: c[k] for k in KEPT} | {"from_first_row": {
                "landing_mm": strike_family.landing(ep, played[first][name]),
                "paired": strike_family.paired(ep, played[first][name], start_xy)}}  # fmt: skip
        path.write_text(json.dumps(result, indent=1) + "\n")
        landings = [x["from_first_row"]["landing_mm"]["median"] for x in row["strikes"].values()]
        print(f"{label}: recorded strike {row['recorded_strike_mm']:.1f} mm, landing from the first row "
              f"{min(landings):.2f}-{max(landings):.2f} mm (median over episodes)", flush=True)
    print(f"written {path}")


if __name__ == "__main__":
    main()
