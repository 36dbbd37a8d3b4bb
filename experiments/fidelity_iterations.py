"""Fidelity of the MJX tasks at several solver iteration counts, one env at a time (CPU-sized).

For each ``ITERATIONS/LS_ITERATIONS`` setting, every recorded 50-step run of the
task is replayed with the jitted single-env ``env.step`` and compared with the
original's path: max grip-site deviation, final object deviation, the object's
rise and the finger deviation, in millimetres. Unbatched, so it runs on a CPU in
minutes where ``experiments.fidelity`` (vmapped, with random episodes) needs a GPU
at the original's 100 iterations. Appends one JSON line per (task, setting).

    python -m experiments.fidelity_iterations FetchPush 10/10 100/50 --out experiments/results/fidelity_iterations_cpu.jsonl
    python -m experiments.fidelity_iterations FetchPush 10/10 --set n_substeps=10 --set timestep=0.004 --out ...
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

import envs
from envs.fetch import fidelity
from phes_jax import report


def replay(task: str, iterations: int, ls_iterations: int, overrides: dict | None = None) -> dict:
    """Deviations (mm) of every recorded run of ``task`` under the solver setting and env ``overrides``."""
    arrays, meta = fidelity.load_reference()
    p = fidelity.PREFIX[task]
    env = envs.make(task, iterations=iterations, ls_iterations=ls_iterations, **(overrides or {}))
    step = jax.jit(env.step)
    start = jax.jit(lambda q, v, g: fidelity.state_at(env, q, v, g))
    fingers = slice(9, 11) if env.config.has_object else slice(3, 5)
    out = {}
    for name in fidelity.sequences(arrays, task):
        q, v = fidelity.map_state(env, meta, arrays[f"{p}/{name}/start_qpos"], arrays[f"{p}/{name}/start_qvel"])
        s = start(q, v, arrays[f"{p}/{name}/start_goal"])
        obs = [np.asarray(s.obs["observation"])]
        for a in arrays[f"{p}/{name}/actions"]:
            s = step(s, a)
            obs.append(np.asarray(s.obs["observation"]))
        ours, ref = np.stack(obs), arrays[f"{p}/{name}/obs"]
        r = {
            "grip_max_mm": float(np.linalg.norm(ours[:, :3] - ref[:, :3], axis=1).max() * 1e3),
            "finger_max_mm": float(np.abs(ours[:, fingers] - ref[:, fingers]).max() * 1e3),
        }
        if env.config.has_object:
            r["object_final_mm"] = float(np.linalg.norm(ours[-1, 3:6] - ref[-1, 3:6]) * 1e3)
            r["lift_mm"] = float((ours[:, 5].max() - ours[0, 5]) * 1e3)
            r["lift_ref_mm"] = float((ref[:, 5].max() - ref[0, 5]) * 1e3)
        out[name] = r
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("task", choices=sorted(fidelity.PREFIX))
    p.add_argument("settings", nargs="+", help="ITERATIONS/LS_ITERATIONS, e.g. 10/10")
    p.add_argument("--out", type=Path, required=True, help="JSON-lines file to append to")
    p.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
        help="env override for every setting, e.g. n_substeps=10 (values read as JSON)",
    )
    args = p.parse_args(argv)
    overrides = {}
    for item in args.sets:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"--set {item!r}: expected KEY=VALUE")
        overrides[key] = json.loads(value)
    for setting in args.settings:
        it, ls = (int(x) for x in setting.split("/"))
        t0 = time.perf_counter()
        row = {
            "task": args.task,
            "iterations": it,
            "ls_iterations": ls,
            "overrides": overrides,
            "device": report.host()["cpu"],
            "jax": jax.__version__,
            "sequences_mm": replay(args.task, it, ls, overrides),
        }
        row["seconds"] = time.perf_counter() - t0
        with args.out.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
