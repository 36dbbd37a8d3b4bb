"""The CPU schedule sweep: wall clock to 90% eval success of E0 (or E1) at several schedules, on this machine.

    python -m experiments.cpu_schedule --out experiments/results --task FetchPush \\
        --points 16x40x256 32x80x256x5 --seeds 0 [--target 0.9] [--time-limit 600]
    python -m experiments.cpu_schedule --out experiments/results --task FetchPush --exp E1 \\
        --points 16x40x256 --alpha 0.6 0.8 --beta0 0.4 --seeds 0

Each point ``NxUxB[xC]`` is a schedule of an unchanged experiment's
algorithm (``--exp``: E0, uniform HER, future k = 4, the baselines MLP and
DDPG, by default; E1, the same with PHES, whose priority exponent and
importance-sampling exponent at the start are the further axes ``--alpha``
and ``--beta0``, each point run at every pair of them): N
envs, U updates of batch B per cycle of N x 50 new transitions, C cycles per
epoch (default ``--cycles``), ``--eval-episodes`` test episodes after every
epoch, a buffer of ``--capacity`` transitions (E0's 1e6 by default). PHES
anneals its importance-sampling exponent to 1 over the run's planned epochs,
those of ``--max-env-steps``, which its rows record. Every (point, seed) runs as one fresh ``phes_jax.run`` process with the
compilation cache off (``experiments.bench_run.timed_run``) and
``--until-success TARGET --sustain K``, so the process ends after the first
epoch at which the mean of the last K evaluations reaches the target (K = 1:
the first evaluation at it; rows written before K was recorded are K = 1):
its wall clock, compile included, is the time to the target. A run that has
not reached it within ``--time-limit`` seconds
(or ``--max-env-steps``) records that it did not. Every run is then played
for ``--transfer-episodes`` episodes on the project's env and on the original
gymnasium-robotics env (``phes_jax.evaluate``, the side environment
``--original-python``).

``OUT/cpu_schedule_<task>_<tag>.json`` holds one row per (point, seed) and is
rewritten after each run; rows of other points and seeds already in the file
are kept, so a sweep can go on over several invocations. The printed table
(``table``) is the same one docs/TRAINING.md shows.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

from experiments.bench_run import timed_run
from phes_jax import evaluate, report, run
from phes_jax.report import markdown_table

EPISODE_STEPS = 50
CAPACITY = 1_000_000
EXPERIMENTS = ("E0", "E1")  # the MLP experiments; their rows without "exp" are E0's
PRIORITIZED = ("E1",)  # the experiments whose replay reads alpha and beta0


def parse_point(text: str, cycles: int) -> dict[str, int]:
    """``"NxUxB"`` or ``"NxUxBxC"`` as ``num_envs``, ``updates_per_cycle``, ``batch_size``, ``cycles_per_epoch``.

    Raises:
      argparse.ArgumentTypeError: not three or four positive integers joined by ``x``.
    """
    parts = text.split("x")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (3, 4) or min(values) < 1:
        raise argparse.ArgumentTypeError(f"a point is NxUxB or NxUxBxC (positive integers), got {text!r}")
    n, u, b, *c = values
    return {"num_envs": n, "updates_per_cycle": u, "batch_size": b, "cycles_per_epoch": c[0] if c else cycles}


def point_name(point: dict[str, int]) -> str:
    """The point as ``NxUxBxC``."""
    keys = ("num_envs", "updates_per_cycle", "batch_size", "cycles_per_epoch")
    return "x".join(str(point[k]) for k in keys)


def ratio(point: dict[str, int]) -> float:
    """Transitions sampled per new one: ``U * B / (N * 50)``."""
    return point["updates_per_cycle"] * point["batch_size"] / (point["num_envs"] * EPISODE_STEPS)


def priorities(exp: str, alphas: Sequence[float] | None, beta0s: Sequence[float] | None) -> list[dict[str, float]]:
    """The PHES settings a point runs at: every ``(alpha, beta0)`` pair for a prioritized ``exp`` (``[{}]``, the
    preset's own, for E1 when neither is given), ``[{}]`` for E0.

    Raises:
      SystemExit: ``--alpha`` or ``--beta0`` given for an experiment whose replay does not read them.
    """
    if exp not in PRIORITIZED:
        if alphas or beta0s:
            raise SystemExit(f"--alpha and --beta0 set PHES's exponents; {exp} samples uniformly: use --exp E1")
        return [{}]
    pairs = [{"alpha": a, "beta0": b} for a in (alphas or [None]) for b in (beta0s or [None])]
    return [{k: v for k, v in pair.items() if v is not None} for pair in pairs]


def run_args(
    task: str, point: dict[str, int], seed: int, eval_episodes: int, epochs: int, capacity: int = CAPACITY,
    exp: str = "E0", priority: dict[str, float] | None = None,
) -> list[str]:
    """The ``phes_jax.run`` arguments of one (point, seed): ``exp`` at that schedule (with ``priority``'s
    ``replay.alpha`` / ``replay.beta0``), one seed."""
    return [
        "--exp", exp, "--env", task, "--size", "full", "--seeds", "1", "--seed", str(seed),
        "--num-envs", str(point["num_envs"]), "--updates", str(point["updates_per_cycle"]),
        "--batch-size", str(point["batch_size"]), "--cycles", str(point["cycles_per_epoch"]),
        "--eval-episodes", str(eval_episodes), "--epochs", str(epochs), "--checkpoint-every", str(epochs),
        "--set", f"replay.capacity={capacity}", "--progress", "epoch",
        *[a for k, v in sorted((priority or {}).items()) for a in ("--set", f"replay.{k}={v}")],
    ]  # fmt: skip


def measure(args: argparse.Namespace, point: dict[str, int], seed: int, priority: dict[str, float]) -> dict[str, Any]:
    """Trains one (point, seed) of ``args.exp`` at ``priority`` (``priorities``) to the target (or the limits),
    plays it on both envs; returns its row."""
    steps_per_epoch = point["num_envs"] * EPISODE_STEPS * point["cycles_per_epoch"]
    epochs = math.ceil(args.max_env_steps / steps_per_epoch)
    argv = run_args(args.task, point, seed, args.eval_episodes, epochs, args.capacity, args.exp, priority)
    argv += ["--until-success", str(args.target), "--sustain", str(args.sustain), "--time-limit", str(args.time_limit)]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "run"
        record = timed_run(argv, folder)
        transfer_file = folder / evaluate.RESULT_FILE
        played = subprocess.run(
            [sys.executable, "-m", "phes_jax.evaluate", str(folder), "--episodes", str(args.transfer_episodes),
             "--original-python", args.original_python, "--out", str(transfer_file)], capture_output=True, text=True,
        )  # fmt: skip
        if played.returncode:
            raise SystemExit(f"phes_jax.evaluate failed ({played.returncode}):\n{played.stderr[-3000:]}")
        transfer = json.loads(transfer_file.read_text())
        hparams = json.loads((folder / run.CONFIG_FILE).read_text())["replay"]
        curve = [
            {"epoch": r["epoch"], "env_steps": r["train/env_steps"], "wall_s": r["time/wall_s"], "success": r[report.SUCCESS]}
            for r in (json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines())
        ]  # fmt: skip
    summary = record["summary"]
    return with_target({
        "exp": args.exp,
        **({"alpha": hparams["alpha"], "beta0": hparams["beta0"], "planned_epochs": epochs}
           if args.exp in PRIORITIZED else {}),
        "point": point_name(point),
        **point,
        "capacity": args.capacity,
        "ratio": ratio(point),
        "seed": seed,
        "eval_episodes": args.eval_episodes,
        "target": args.target,
        "sustain": args.sustain,
        "wall_s": record["wall_s"],
        "compile_s": summary["compile_s"],
        "sps_median": summary["sps_median"],
        "success_last_epoch": curve[-1]["success"],
        "played_episodes": args.transfer_episodes,
        "played_mjx": transfer["mjx"]["mean"],
        "played_original": transfer["gymnasium"]["mean"],
        "physics": summary["physics"],
        "host": summary["host"],
        "load_average_1_5_15_before": record["load_average_1_5_15_before"],
        "load_average_1_5_15_after": record["load_average_1_5_15_after"],
        "curve": curve,
    })


def with_target(row: dict[str, Any]) -> dict[str, Any]:
    """The row with what its curve says about the target: ``reached``, the ``epoch`` and ``env_steps`` of the first
    evaluation at which the mean of the last ``sustain`` (``sustain_of``) reaches the target (the last epoch where
    none does), ``wall_to_target_s`` (the process's wall clock at that
    epoch: the curve's training wall clock plus the start-up before it) and ``played_after_epoch`` (the run's last
    epoch, whose policy was played)."""
    curve = row["curve"]
    index = report.first_sustained([c["success"] for c in curve], row["target"], sustain_of(row))
    hit = None if index is None else curve[index]
    at = hit or curve[-1]
    start_up = row["wall_s"] - curve[-1]["wall_s"]
    return {
        **row,
        "reached": hit is not None,
        "wall_to_target_s": at["wall_s"] + start_up if hit else None,
        "epoch": at["epoch"],
        "env_steps": at["env_steps"],
        "played_after_epoch": curve[-1]["epoch"],
    }


def sustain_of(row: dict[str, Any]) -> int:
    """How many evaluations' mean a row's target counts (rows measured before it was recorded: 1)."""
    return row.get("sustain", 1)


def method(row: dict[str, Any]) -> str:
    """A row's experiment, with PHES's exponents where it has them: ``E0``, ``E1 (alpha 0.6, beta0 0.4)``."""
    exp = row.get("exp", "E0")
    return f"{exp} (alpha {row['alpha']:g}, beta0 {row['beta0']:g})" if exp in PRIORITIZED else exp


def key(row: dict[str, Any]) -> tuple[Any, ...]:
    """What identifies a row: a new measurement of the same key replaces it."""
    return (method(row), row["point"], row["capacity"], row["target"], sustain_of(row), row["seed"])


def table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of the rows, by schedule (envs, updates, batch, cycles, buffer) and seed: sampled per new
    transition, wall clock and env steps to the target, and the success of the policy played afterwards on both
    envs (that of the run's last epoch, which is later than the target's where the run went on), and the host (rows
    measured before runs recorded it: "not recorded")."""
    header = ["experiment", "envs x updates x batch x cycles", "buffer", "sampled / new", "seed",
              "target: success / mean of last",
              "wall clock to target (s)",
              "env steps", "env steps/s", "played after epoch", "played: project", "played: original",
              "load at start / end", "host"]  # fmt: skip
    body = [
        [method(r), r["point"], f"{r['capacity']:.0e}".replace("+0", ""), f"{r['ratio']:.1f}", str(r["seed"]), f"{r['target']:g} / {sustain_of(r)}",
         f"{r['wall_to_target_s']:.0f}" if r["reached"] else f"not in {r['wall_s']:.0f}",
         f"{r['env_steps']:,.0f}", f"{r['sps_median']:,.0f}", str(r["played_after_epoch"]), f"{r['played_mjx']:.2f}",
         f"{r['played_original']:.2f}",
         f"{r['load_average_1_5_15_before'][0]:.1f} / {r['load_average_1_5_15_after'][0]:.1f}", report.host_label(r)]
        for r in sorted(rows, key=lambda r: (method(r), r["num_envs"], r["updates_per_cycle"], r["batch_size"],
                                             r["cycles_per_epoch"], r["capacity"], r["target"], sustain_of(r), r["seed"]))
    ]  # fmt: skip
    return markdown_table(header, body)


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for cpu_schedule_<task>_<tag>.json")
    p.add_argument("--task", default="FetchPush", help="the task (default: FetchPush)")
    p.add_argument("--exp", choices=EXPERIMENTS, default="E0", help="the experiment trained (default: E0)")
    p.add_argument("--points", nargs="+", required=True, metavar="NxUxB[xC]", help="schedules to measure")
    p.add_argument("--alpha", type=run.number(float, 0), nargs="+",
                   help="with --exp E1: PHES priority exponents to run every point at (default: the preset's)")
    p.add_argument("--beta0", type=run.number(float, 0), nargs="+",
                   help="with --exp E1: importance-sampling exponents at the start (default: the preset's)")
    p.add_argument("--cycles", type=run.number(int, 1), default=10, help="cycles per epoch of points without C")
    p.add_argument("--seeds", type=run.number(int, 0), nargs="+", default=[0], help="seeds of every point")
    p.add_argument("--target", type=run.number(float, 0), default=0.9, help="eval success to reach (default 0.9)")
    p.add_argument("--sustain", type=run.number(int, 1), default=run.SUSTAIN,
                   help=f"the target counts the mean of this many latest evaluations (default {run.SUSTAIN})")
    p.add_argument("--eval-episodes", type=run.number(int, 1), default=50, help="test episodes per epoch (default 50)")
    p.add_argument("--time-limit", type=run.number(float, 1), default=600.0,
                   help="seconds a run may train before it counts as not reaching the target (default 600)")
    p.add_argument("--max-env-steps", type=run.number(int, 1), default=2_000_000,
                   help="env steps a run may take (default 2e6)")
    p.add_argument("--transfer-episodes", type=run.number(int, 1), default=100,
                   help="episodes played on each env after training (default 100)")
    p.add_argument("--original-python", default=evaluate.DEFAULT_ORIGINAL_PYTHON,
                   help="python of the side environment with the original envs (make reference-venv)")
    p.add_argument("--capacity", type=run.number(int, 1), default=CAPACITY,
                   help=f"replay buffer capacity in transitions (default {CAPACITY:.0e})")
    p.add_argument("--tag", default="cpu", help="suffix of the file name (the machine)")
    args = p.parse_args(argv)
    points = [parse_point(text, args.cycles) for text in args.points]
    settings = priorities(args.exp, args.alpha, args.beta0)
    path = args.out / f"cpu_schedule_{args.task}_{args.tag}.json"
    data = json.loads(path.read_text()) if path.is_file() else {
        "benchmark": "cpu_schedule", "task": args.task, "cpu_count": os.cpu_count(), "rows": [],
    }  # fmt: skip
    for point in points:
        for priority in settings:
            for seed in args.seeds:
                row = measure(args, point, seed, priority)
                data["rows"] = [r for r in data["rows"] if key(r) != key(row)] + [row]
                args.out.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(data, indent=1) + "\n")
                print(table([row]).splitlines()[-1], flush=True)
    print(table(data["rows"]))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
