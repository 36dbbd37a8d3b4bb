"""Wall clock of ``phes_jax.run`` as a user runs it: process start to exit, compile included.

Runs the command (default: what ``make run`` runs, without the install step)
in a fresh process with the persistent compilation cache off, so the compile
is that of a first run, and writes ``OUT/bench_run_<env>_<physics>_<tag>.json``
with the wall clock, the run's own summary (compile, training wall time,
final eval success, first epoch at 90%), the machine's CPU count and its load
average before and after (the cores may be shared).

    python -m experiments.bench_run --out experiments/results --tag cpu
    python -m experiments.bench_run --out /tmp -- --exp E0 --env FetchPush --epochs 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

from phes_jax import run

# what ``make run`` runs after its install step (the run folder is added)
MAKE_RUN = ["--exp", "E0", "--env", "FetchReach"]


def timed_run(run_args: list[str], folder: Path) -> dict:
    """Runs ``phes_jax.run RUN_ARGS --out FOLDER`` in a fresh process with the compilation cache off.

    Returns:
      The record: the command, its wall clock (process start to exit, compile included), the CPU count, the load
      average before and after, the run's compile and final-success lines, its config's schedule and its summary.

    Raises:
      SystemExit: the run failed (with the end of its stderr).
    """
    cmd = [sys.executable, "-m", "phes_jax.run", *run_args, "--out", str(folder), "--compile-cache", "off"]
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise SystemExit(f"phes_jax.run failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    summary = json.loads((folder / run.SUMMARY_FILE).read_text())
    config = json.loads((folder / run.CONFIG_FILE).read_text())
    return {
        "command": ["python", "-m", "phes_jax.run", *run_args],
        "wall_s": wall,
        "cpu_count": os.cpu_count(),
        "load_average_1_5_15_before": load_before,
        "load_average_1_5_15_after": os.getloadavg(),
        "jax": jax.__version__,
        "printed": [line for line in proc.stderr.splitlines() if "final eval" in line or "compiled" in line],
        "config": {k: config[k] for k in ("env", "num_envs", "seeds", "epochs", "cycles_per_epoch", "updates_per_cycle",
                                          "batch_size", "eval_episodes", "env_overrides")},  # fmt: skip
        "summary": summary,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for the JSON")
    p.add_argument("--tag", default="cpu", help="suffix of the file name (the machine)")
    p.add_argument("args", nargs="*", help="phes_jax.run arguments after --, default: make run's")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        result = timed_run(args.args or MAKE_RUN, Path(tmp) / "run")
    env, summary, wall = result["config"]["env"], result["summary"], result["wall_s"]
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"bench_run_{env}_{summary['physics']}_{args.tag}.json"
    path.write_text(json.dumps(result, indent=2))
    final = summary["final"]["eval/success"]["mean"]
    print(f"{env} on {summary['physics']}: {wall:.1f} s wall clock (compile {summary['compile_s']:.1f} s), "
          f"final eval success {final:.3f}; wrote {path}")  # fmt: skip


if __name__ == "__main__":
    main()
