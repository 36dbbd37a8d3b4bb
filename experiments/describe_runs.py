"""Rewrites the ``description`` of committed run configs to say what each run's own settings are.

    python -m experiments.describe_runs [--check]

A run's ``config.json`` carries a free-text ``description``. ``phes_jax.run``
writes it as ``phes_jax.run.run_description``: its preset's text, the run's
schedule and every key set apart from the preset. Runs made before that carry
their preset's text alone, which on the CPU grids states a schedule the runs
did not have (the GPU presets' 256 envs and 270 updates of batch 4864 per
cycle). This command gives every committed run config under
``experiments/results/`` the description ``run_description`` gives it now, and
changes no other key (nothing trains by the description, and
``phes_jax.run.differences`` does not compare it, so no run becomes stale).

The preset of a run in a grid's results folder is its job's (``ablation.jobs``
of ``experiments/ablation.json``, ``ablation_cpu.json`` and
``screen_attention_cpu.json``); of any other run config, the preset its
description starts with (``E0: ...``). ``--check`` changes nothing and exits 1
if a description would change.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from experiments import ablation
from phes_jax import config as cfg
from phes_jax import run

PROG = "experiments.describe_runs"
RESULTS = ablation.ROOT / "experiments" / "results"
GRIDS = (ablation.GRID, ablation.CPU_GRID, ablation.ROOT / "experiments" / "screen_attention_cpu.json")


def presets() -> dict[Path, str]:
    """``config.json`` path -> preset of every run folder of the committed grids' results."""
    out = {}
    for grid_file in GRIDS:
        results = RESULTS / grid_file.stem
        for job in ablation.jobs(ablation.load_grid(grid_file)):
            out[(job.folder(results) / run.CONFIG_FILE).resolve()] = job.exp
    return out


def preset_of(path: Path, data: dict, known: dict[Path, str]) -> str:
    """The preset of the run config at ``path``: its grid job's, or the one its description starts with.

    Raises:
      ConfigError: neither.
    """
    if path.resolve() in known:
        return known[path.resolve()]
    head = str(data.get("description", "")).split(":", 1)[0].strip()
    if head in cfg.EXPERIMENTS:
        return head
    raise cfg.ConfigError(f"{path}: no grid job and no preset name at the start of its description")


def describe(path: Path, known: dict[Path, str]) -> tuple[dict, dict]:
    """``(saved, rewritten)`` config dicts of ``path``: the same but for ``description``."""
    saved = json.loads(path.read_text())
    rewritten = {**saved, "description": run.run_description(saved, preset_of(path, saved, known))}
    return saved, rewritten


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrites (or, ``--check``, checks) every committed run config's description; returns 0, or 1 when
    ``--check`` finds one that would change."""
    p = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if a description would change")
    args = p.parse_args(argv)
    known = presets()
    changed = []
    for path in sorted(RESULTS.rglob(run.CONFIG_FILE)):
        saved, rewritten = describe(path, known)
        assert {k: v for k, v in saved.items() if k != "description"} == {
            k: v for k, v in rewritten.items() if k != "description"
        }
        if saved["description"] == rewritten["description"]:
            continue
        changed.append(path)
        if not args.check:
            path.write_text(json.dumps(rewritten, indent=2) + "\n")
    verb = "would change" if args.check else "rewrote"
    for path in changed:
        print(f"{PROG}: {verb} the description of {path.relative_to(ablation.ROOT)}")
    print(f"{PROG}: {len(changed)} run config(s) {verb}")
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
