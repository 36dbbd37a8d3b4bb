"""What storing a policy file's parameters in float16 changes in how the policy plays: paired episodes on the original.

    python -m experiments.policy_precision RUN [RUN ...] [--episodes 1000] [--region train]
        [--out experiments/results/policy_precision_cpu.json]

For each run folder (its checkpoint or float32 ``policy.msgpack``), the policy plays the same episodes of the
original ``Fetch*-v4`` (reset seeds ``0 .. episodes - 1``, as ``phes_jax.evaluate``) twice: with its parameters as
trained (float32) and with them rounded to float16 (``policy.from_agents`` with ``dtype="float16"``, computing in
float32 as a float16 policy file does). The episodes pair up, so the difference of the success rates is read from
the episodes whose outcome differs: ``lost`` (a success in float32 only) and ``gained`` (in float16 only). The
result holds both rates, the difference with its 95% interval (normal approximation of the paired difference) and
the exact McNemar p-value (a two-sided binomial test of ``gained`` among ``lost + gained``), with the host
(``report.host``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy import stats

from phes_jax import evaluate, policy, report

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "policy_precision_cpu.json"
Z95 = 1.959964


def paired(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Paired comparison of per-episode successes ``a`` (float32) and ``b`` (float16), both ``[n]`` bool.

    Returns the rates, ``difference = mean(b) - mean(a)`` with its 95% interval, ``lost`` / ``gained`` counts
    and the exact McNemar p-value (1.0 when no episode differs).
    """
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"need two equal non-empty 1-D outcome arrays, got {a.shape} and {b.shape}")
    n = a.size
    lost, gained = int(np.sum(a & ~b)), int(np.sum(~a & b))
    diff = (gained - lost) / n
    se = float(np.sqrt(max((lost + gained) / n - diff**2, 0.0) / n))
    p = 1.0 if lost + gained == 0 else float(stats.binomtest(gained, lost + gained, 0.5).pvalue)
    return {
        "episodes": n,
        "float32": float(a.mean()),
        "float16": float(b.mean()),
        "difference": diff,
        "difference_ci95": [diff - Z95 * se, diff + Z95 * se],
        "lost": lost,
        "gained": gained,
        "mcnemar_p": p,
    }


def measure(folder: Path, episodes: int, region: str | None, original_python: str) -> dict[str, Any]:
    """Plays ``folder``'s policies (every run) in float32 and float16 on the same episodes of the original."""
    argv = [str(folder), "--backend", "gymnasium", "--episodes", str(episodes), "--original-python", original_python,
            "--out", str(Path("/tmp") / "policy_precision_unused.json")]  # fmt: skip
    plan = evaluate.prepare(evaluate.build_parser().parse_args(argv))
    agents = policy.restore(plan.trainer, plan.source)
    spec = policy.make_spec(plan.trainer, plan.epoch, "float16")
    half = policy.agent_state(policy.from_agents(agents, spec))
    played = {}
    for name, state in (("float32", agents), ("float16", half)):
        acting = evaluate.agent_policy(plan.trainer.agent, state, plan.config.num_runs)
        played[name] = evaluate.play_plan_original(plan, acting, region).success.astype(bool)
    runs = policy.run_labels(plan.config)
    per_run = [
        {"run": label, **paired(played["float32"][i * episodes:(i + 1) * episodes],
                                played["float16"][i * episodes:(i + 1) * episodes])}
        for i, label in enumerate(runs)
    ]  # fmt: skip
    return {"folder": str(folder.resolve().relative_to(ROOT)) if folder.resolve().is_relative_to(ROOT) else str(folder),
            "env": plan.config.env, "epoch": plan.epoch, "region": region or "all", "runs": per_run}  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    p = argparse.ArgumentParser(prog="python -m experiments.policy_precision", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folders (a checkpoint or a float32 policy.msgpack)")
    p.add_argument("--episodes", type=int, default=1000, help="episodes per run on the original (default: 1000)")
    p.add_argument("--region", choices=evaluate.REGIONS,
                   help="a run trained on part of the goal range: play goals of this region (default: the whole range)")
    p.add_argument("--original-python", default=str(ROOT / ".venv-ref" / "bin" / "python"),
                   help="python of the side environment with gymnasium-robotics 1.4.2")
    p.add_argument("--out", default=str(OUT), help=f"result file, entries merged by folder (default: {OUT.name})")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Measures every run folder and merges the entries into ``--out``."""
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        print("policy_precision: --episodes must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    result = json.loads(out.read_text()) if out.is_file() else {"entries": []}
    result["host"] = report.host()
    for folder in map(Path, args.runs):
        entry = measure(folder, args.episodes, args.region, args.original_python)
        result["entries"] = [e for e in result["entries"] if (e["folder"], e["region"]) != (entry["folder"],
                                                                                         entry["region"])]
        result["entries"].append(entry)
        out.write_text(json.dumps(result, indent=2) + "\n")
        for r in entry["runs"]:
            print(f"{entry['folder']} {entry['region']} {r['run']}: float32 {r['float32']:.3f}, float16 "
                  f"{r['float16']:.3f}, difference {r['difference']:+.3f} [{r['difference_ci95'][0]:+.3f}, "
                  f"{r['difference_ci95'][1]:+.3f}], lost {r['lost']}, gained {r['gained']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
