"""The FetchSlide strike family: scripted strikes that differ in speed, aim, offset and height, on the original
and on a physics of this project, from the same starts.

    python -m experiments.strike_family --out experiments/results --impl original [--episodes 400] \\
        [--first-seed 1000] [--original-python .venv-ref/bin/python]
    python -m experiments.strike_family --out experiments/results --impl c      # or warp

One strike (``experiments.scripted_transfer.slide``) can agree with the original by chance. The family
(``FAMILY``) varies what decides a strike: how fast the fingers come (``gain``), which point of their front
face meets the puck (``aim``: the far corner or the face's centre) and how far beside the puck's centre
(``offset``), and at what height (``height``). ``--impl original`` plays every strike on gymnasium-robotics
1.4.2's ``FetchSlide-v4`` (MuJoCo 3.11, the side environment; resets with seeds ``--first-seed``,
``--first-seed + 1``, ...) and writes each episode's outcome to ``OUT/strike_family_original_cpu.json``.
``--impl c`` / ``warp`` plays them from the same starts on this project's FetchSlide and writes
``OUT/strike_family_<impl>_cpu.json``, each strike against the original's episodes of that file (``compare``):
success (Wilson intervals, Newcombe's interval of the difference), the median final distance (bootstrap
intervals) and the two-sample Kolmogorov-Smirnov test of the final distances, and, the starts being the same
on both sides, how far each episode's puck comes to rest from where the original's did (``landing``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import platform
import re
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy import stats

import envs
from envs.fetch.env import TASKS, FetchEnv
from experiments import scripted_transfer as st
from phes_jax import evaluate

TASK = "FetchSlide"
Strike = st.Strike
FAMILY: dict[str, Strike] = {
    "corner": Strike(),
    "slow": Strike(gain=1.1),
    "fast": Strike(gain=2.0),
    "beside": Strike(offset=0.004),
    "inside": Strike(offset=-0.004),
    "face": Strike(aim=0.0),
    "low": Strike(height=0.0),
    "high": Strike(height=0.015),
}
MEDIAN_BOUND = 0.005  # metres between the medians of the final distance that count as the same
ORIGINAL_FILE = "strike_family_original_cpu.json"
DIGITS = 6  # decimals written per episode (metres: a micrometre)


def episodes(path: np.ndarray) -> dict[str, np.ndarray]:
    """``scripted_transfer.outcomes`` of a ``[T + 1, n, row]`` path and ``final_xy`` (``[n, 2]``, the puck at
    the end)."""
    return {**st.outcomes(path), "final_xy": path[-1, :, 3:5]}


def play(env: FetchEnv, strikes: dict[str, Strike], seeds: np.ndarray) -> dict[str, tuple[dict, float]]:
    """``(episodes, seconds)`` of each strike on ``env`` from the original's resets with ``seeds``."""
    starts = st.starts(TASK, seeds)
    out = {}
    for name, s in strikes.items():
        t = time.perf_counter()
        out[name] = episodes(st.play_mjx(env, functools.partial(st.strike, s), *starts)), time.perf_counter() - t
    return out


def play_original(python: Path, strikes: dict[str, Strike], seeds: np.ndarray, workers: int) -> dict:
    """``(episodes, seconds)`` of each strike on the original ``FetchSlide-v4`` (``python``'s side environment),
    and the versions it ran on."""
    out, versions = {}, None
    for name, s in strikes.items():
        act = jax.jit(jax.vmap(functools.partial(st.strike, s)))
        played = evaluate.play_original(
            python, f"{TASK}-{evaluate.ORIGINAL_VERSION}", seeds,
            lambda o, g: np.asarray(act(jnp.asarray(o, jnp.float32), jnp.asarray(g, jnp.float32))),
            workers, TASKS[TASK].episode_length, progress=False,
        )  # fmt: skip
        out[name], versions = (episodes(played.path), played.seconds), played.header["versions"]
    return {"strikes": out, "versions": versions}


def to_json(ep: dict[str, np.ndarray]) -> dict[str, list]:
    """Episodes as flat lists (``final_xy``: x0, y0, x1, ...) to ``DIGITS`` decimals (NaN: ``None``)."""
    return {k: [None if np.isnan(x) else float(x) for x in np.round(np.ravel(v), DIGITS)] for k, v in ep.items()}


def from_json(ep: dict[str, list]) -> dict[str, np.ndarray]:
    """``to_json``'s lists as arrays (``None``: NaN)."""
    out = {k: np.array([np.nan if x is None else x for x in v], np.float64) for k, v in ep.items()}
    return {**out, "final_xy": out["final_xy"].reshape(-1, 2)}


def dumps(result: dict[str, Any]) -> str:
    """``result`` as indented JSON with every list of numbers on one line."""
    text = json.dumps(result, indent=1)
    return re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m[1]) + "]", text) + "\n"


def landing(ours: dict[str, np.ndarray], original: dict[str, np.ndarray]) -> dict[str, float]:
    """How far each episode's puck comes to rest from where the original's did from the same start (mm):
    median and 90th percentile."""
    d = np.linalg.norm(ours["final_xy"] - original["final_xy"], axis=1) * 1e3
    return {"median": float(np.median(d)), "p90": float(np.percentile(d, 90))}


def paired(ours: dict[str, np.ndarray], original: dict[str, np.ndarray], start_xy: np.ndarray) -> dict[str, float]:
    """Episode by episode from the same starts (``start_xy``: the puck's, ``[n, 2]``): the median of how much
    further the puck slides here than in the original (``travel_mm``, signed) and the median and 90th
    percentile of the size of the difference in its heading (``heading_deg``, ``scripted_transfer.outcomes``;
    over the episodes where it moved on both sides)."""
    travel = [np.linalg.norm(e["final_xy"] - start_xy, axis=1) for e in (ours, original)]
    heading = np.abs(ours["heading"] - original["heading"])
    heading = heading[np.isfinite(heading)]
    return {"travel_mm": float(np.median(travel[0] - travel[1]) * 1e3), "heading_deg": float(np.median(heading)),
            "heading_p90_deg": float(np.percentile(heading, 90))}  # fmt: skip


def compare(ours: dict[str, np.ndarray], original: dict[str, np.ndarray], start_xy: np.ndarray) -> dict[str, Any]:
    """One strike's episodes on a physics against the original's from the same starts (the puck's:
    ``start_xy``).

    Returns:
      ``mjx`` / ``original``: ``scripted_transfer.summary`` of each; ``original_minus_mjx_95``: Newcombe's
      interval of the difference in success; ``median_difference_mm``: the physics' median final distance
      minus the original's; ``ks``: the two-sample Kolmogorov-Smirnov test of the final distances
      (``statistic``, ``p``); ``landing_mm``: ``landing``; ``paired``: ``paired``; ``within``: ``success`` (the
      physics' rate inside
      the original's Wilson interval) and ``median`` (its median final distance within ``MEDIAN_BOUND``).
    """
    mine, theirs = st.summary(ours), st.summary(original)
    low, high = st.difference_interval(original["success"], ours["success"])
    ks = stats.ks_2samp(ours["final_distance"], original["final_distance"])
    diff = mine["final_distance"]["value"] - theirs["final_distance"]["value"]
    return {
        "mjx": mine, "original": theirs, "original_minus_mjx_95": [low, high], "median_difference_mm": diff * 1e3,
        "ks": {"statistic": float(ks.statistic), "p": float(ks.pvalue)}, "landing_mm": landing(ours, original),
        "paired": paired(ours, original, start_xy),
        "within": {"success": st.within(mine, theirs)["success"], "median": bool(abs(diff) <= MEDIAN_BOUND)},
    }  # fmt: skip


def load_original(folder: Path) -> dict[str, Any]:
    """The original's episodes of ``folder/ORIGINAL_FILE`` (``--impl original``), each strike's as arrays."""
    data = json.loads((folder / ORIGINAL_FILE).read_text())
    data["strikes"] = {name: {**s, "episodes": from_json(s["episodes"])} for name, s in data["strikes"].items()}
    return data


def header(args: argparse.Namespace) -> dict[str, Any]:
    """What every file of the family records about the run."""
    return {"device": jax.devices()[0].device_kind, "platform": jax.devices()[0].platform, "jax": jax.__version__,
            "python": platform.python_version(), "impl": args.impl, "episodes": args.episodes,
            "first_seed": args.first_seed}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder of the JSON files")
    p.add_argument("--impl", required=True, choices=("original", "c", "warp"), help="where the strikes play")
    p.add_argument("--strikes", nargs="+", choices=list(FAMILY), default=list(FAMILY))
    p.add_argument("--episodes", type=int, default=400, help="episodes per strike (default 400)")
    p.add_argument("--first-seed", type=int, default=1000, help="reset seed of the first episode (default 1000)")
    p.add_argument("--original-python", default=evaluate.DEFAULT_ORIGINAL_PYTHON)
    p.add_argument("--workers", type=int, default=2, help="processes stepping the original (default 2)")
    args = p.parse_args()
    strikes = {name: FAMILY[name] for name in args.strikes}
    seeds = np.arange(args.first_seed, args.first_seed + args.episodes)
    args.out.mkdir(parents=True, exist_ok=True)
    result = header(args)
    if args.impl == "original":
        if not Path(args.original_python).is_file():
            p.error(f"--original-python {args.original_python} does not exist (make reference-venv builds it)")
        played = play_original(Path(args.original_python), strikes, seeds, args.workers)
        result["versions"] = played["versions"]
        result["strikes"] = {
            name: {"strike": dataclasses.asdict(strikes[name]), "summary": st.summary(ep), "seconds": round(s, 1),
                   "episodes": to_json(ep)}
            for name, (ep, s) in played["strikes"].items()
        }  # fmt: skip
        path = args.out / ORIGINAL_FILE
    else:
        original = load_original(args.out)
        if original["first_seed"] != args.first_seed or original["episodes"] < args.episodes:
            p.error(f"{ORIGINAL_FILE} holds episodes from seed {original['first_seed']} on, "
                    f"{original['episodes']} of them: play the original with these --first-seed / --episodes "
                    "first")  # fmt: skip
        env = envs.make(TASK, impl=args.impl)
        start_xy = st.starts(TASK, seeds)[0]
        result.update(physics=env.physics, mujoco=mujoco.__version__, original_versions=original["versions"])
        result["strikes"] = {}
        for name, (ep, s) in play(env, strikes, seeds).items():
            theirs = {k: v[: args.episodes] for k, v in original["strikes"][name]["episodes"].items()}
            result["strikes"][name] = {"strike": dataclasses.asdict(strikes[name]), **compare(ep, theirs, start_xy),
                                       "mjx_seconds": round(s, 1)}  # fmt: skip
        path = args.out / f"strike_family_{args.impl}_{jax.devices()[0].platform}.json"
    path.write_text(dumps(result))
    for name, r in result["strikes"].items():
        print(name, json.dumps({k: v for k, v in r.items() if k != "episodes"}), flush=True)
    print(f"written {path}")


if __name__ == "__main__":
    main()
