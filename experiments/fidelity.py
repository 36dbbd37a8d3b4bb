"""Fidelity report: how far each MJX Fetch task drifts from the original on the recorded runs.

Runs ``envs.fetch.fidelity`` (the same replay the tests bound) for every task,
optionally under physics overrides, and writes ``fidelity.json`` with the
initial-grip error and, per recorded sequence, the grip/finger/object
deviations in millimetres, for the MJX env and (grip path) for the same MJCF
stepped by MuJoCo's C engine (and the MJX path's distance from that C path:
the engine's own deviation). docs/FIDELITY.md's tables come from these files (``make docs``).

    python -m experiments.fidelity --out experiments/results
    python -m experiments.fidelity --out /tmp --tasks FetchPush --set iterations=10
    python -m experiments.fidelity --out /tmp --set impl=warp
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

import envs
from envs.fetch import fidelity

TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")


def parse_overrides(items: list[str]) -> dict:
    """``["iterations=10", "cone=elliptic"]`` -> ``{"iterations": 10, "cone": "elliptic"}``."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set takes key=value, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def report(task: str, overrides: dict) -> dict:
    """Initial-grip error and per-sequence deviations (mm) of ``task``."""
    env = envs.make(task, **overrides)
    arrays, meta = fidelity.load_reference()
    prefix = fidelity.PREFIX[task]
    run = fidelity.run_task(env, arrays, meta, n_random=8)
    dev = fidelity.compare(env, arrays, run)
    for name, d in dev.items():
        c_path = fidelity.replay_mujoco(env, arrays, meta, name)
        d["grip_max_mujoco_c"] = float(np.linalg.norm(c_path - arrays[f"{prefix}/{name}/grip"], axis=1).max())
        d["grip_max_vs_mujoco_c"] = float(np.linalg.norm(run["sequences"][name]["obs"][:, 0:3] - c_path, axis=1).max())
    return {
        "physics": env.physics,
        "initial_grip_mm": float(np.abs(env.fm.initial_grip - arrays[f"{prefix}/initial_grip"]).max() * 1e3),
        "sequences_mm": {s: {k: v * 1e3 for k, v in d.items()} for s, d in dev.items()},
        "random_diverged": float(run["random"]["diverged"].sum()),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="physics/config overrides")
    args = p.parse_args(argv)
    overrides = parse_overrides(args.set)
    result = {"device": jax.devices()[0].device_kind, "overrides": overrides, "tasks": {}}
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "".join(f"_{k}-{v}" for k, v in overrides.items())
    path = args.out / f"fidelity{suffix}.json"
    for task in args.tasks:
        result["tasks"][task] = report(task, overrides)
        path.write_text(json.dumps(result, indent=2))
        print(task, json.dumps(result["tasks"][task]), flush=True)
    print(f"\nwrote {path}")
    print(f"{'task':<18}{'sequence':<14}{'grip MJX':>10}{'grip C':>10}{'MJX-C':>8}{'fingers':>10}{'object end':>12}{'moved/orig':>16}")
    for task, r in result["tasks"].items():
        print(f"{task:<18}{'initial grip':<14}{r['initial_grip_mm']:>10.2f}")
        for seq, d in r["sequences_mm"].items():
            obj = f"{d['object_final']:>12.2f}{d['object_moved']:>8.0f}/{d['object_moved_ref']:<7.0f}" if "object_final" in d else ""
            print(f"{'':<18}{seq:<14}{d['grip_max']:>10.2f}{d['grip_max_mujoco_c']:>10.2f}{d['grip_max_vs_mujoco_c']:>8.3f}"
                  f"{d['finger_max']:>10.2f}{obj}")


if __name__ == "__main__":
    sys.exit(main())
