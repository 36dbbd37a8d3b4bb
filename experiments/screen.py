"""The attention-design screen's table, figure and decision, rebuilt from its committed results.

    python -m experiments.screen [--grid experiments/screen_attention_cpu.json] [--results-dir DIR]

Reads ``RESULTS/<task>/<name>/seed<s>/`` as ``experiments.ablation`` copies them
for the screen's grid (default ``experiments/results/screen_attention_cpu/``) and
writes ``SCREEN.md`` and ``screen_curves.png`` there. It applies the rule that
docs/ABLATION.md ("The attention-design screen") wrote down before the first run:

1. a run's score is its mean eval success over the last ``SCORE_EPOCHS`` epochs;
2. stage 1 is seed 0 of every design; the ``STAGE2`` best seed-0 scores go on to
   seeds 1 and 2 (scores within ``TIE`` of each other are ordered by the earlier
   first epoch at ``LEARNS`` eval success);
3. the chosen design has the highest mean score over seeds 0-2 among the stage-2
   designs whose every seed scores at least ``LEARNS``; if none does, none is chosen.

The rule's state is printed as it stands: which designs are owed which seeds,
and the choice once every stage-2 seed is in.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments import ablation  # noqa: E402
from experiments import report  # noqa: E402
from phes_jax.report import markdown_table  # noqa: E402

PROG = "experiments.screen"
GRID = ablation.ROOT / "experiments" / "screen_attention_cpu.json"
SCREEN = "SCREEN.md"
FIGURE = "screen_curves.png"
SCORE_EPOCHS = 10
STAGE2 = 3
STAGE2_SEEDS = (0, 1, 2)
TIE = 0.02
LEARNS = 0.5
SUCCESS = report.SUCCESS


@dataclasses.dataclass(frozen=True)
class SeedResult:
    """One seed run of the screen.

    Attributes:
      score: mean eval success over the last ``SCORE_EPOCHS`` epochs.
      first_learns: first epoch with eval success >= ``LEARNS`` (None: never).
      first_90: first epoch with eval success >= 0.9 (None: never).
      final: eval success at the last epoch.
      best: the best eval success.
      sps: env steps per second (median over epochs).
      wall_s: wall time of the run.
      host: the host's CPU and CPU count.
    """

    score: float
    first_learns: int | None
    first_90: int | None
    final: float
    best: float
    sps: float
    wall_s: float
    host: str


def first_epoch(epochs: np.ndarray, values: np.ndarray, level: float) -> int | None:
    """The first epoch whose value reaches ``level`` (None: none does)."""
    hits = np.flatnonzero(values >= level)
    return int(epochs[hits[0]]) if hits.size else None


def seed_result(epochs: np.ndarray, values: np.ndarray, summary: dict) -> SeedResult:
    """A seed's ``SeedResult`` from its eval-success curve (``values [E]`` at ``epochs [E]``) and summary."""
    host = summary.get("host") or {}
    return SeedResult(
        score=float(np.mean(values[-SCORE_EPOCHS:])),
        first_learns=first_epoch(epochs, values, LEARNS),
        first_90=first_epoch(epochs, values, 0.9),
        final=float(values[-1]),
        best=float(np.max(values)),
        sps=float(summary.get("sps_median", float("nan"))),
        wall_s=float(summary.get("wall_time_s", float("nan"))),
        host=f"{host.get('cpu', '-')}, {host.get('cpus', '-')} CPUs",
    )


def stage2(seed0: dict[str, SeedResult]) -> list[str]:
    """The ``STAGE2`` designs that go on to seeds 1-2, best first, from their seed-0 results.

    Designs are ranked by score; one within ``TIE`` of the design above it is placed before it when it first
    reached ``LEARNS`` at an earlier epoch (never counts as after the last epoch).
    """
    never = float("inf")
    ranked = sorted(seed0, key=lambda n: -seed0[n].score)
    changed = True
    while changed:  # a stable bubble pass: ties broken by the earlier epoch at LEARNS
        changed = False
        for i in range(len(ranked) - 1):
            a, b = seed0[ranked[i]], seed0[ranked[i + 1]]
            earlier = (b.first_learns if b.first_learns is not None else never) < (
                a.first_learns if a.first_learns is not None else never
            )
            if a.score - b.score <= TIE and earlier:
                ranked[i], ranked[i + 1] = ranked[i + 1], ranked[i]
                changed = True
    return ranked[:STAGE2]


@dataclasses.dataclass(frozen=True)
class Decision:
    """Where the rule stands.

    Attributes:
      stage2: the designs that go on to seeds 1-2 (empty while stage 1 is incomplete).
      owed: ``(design, seed)`` runs the rule still needs.
      chosen: the chosen design; None while runs are owed or when none learns.
      none_learns: every stage-2 seed is in and no design has every seed at ``LEARNS`` or above.
    """

    stage2: list[str]
    owed: list[tuple[str, int]]
    chosen: str | None
    none_learns: bool


def decide(designs: Sequence[str], results: dict[str, dict[int, SeedResult]]) -> Decision:
    """Applies the screen's rule to the seed results of ``designs`` (``results[design][seed]``)."""
    missing = [(d, 0) for d in designs if 0 not in results.get(d, {})]
    if missing:
        return Decision([], missing, None, False)
    chosen_from = stage2({d: results[d][0] for d in designs})
    owed = [(d, s) for d in chosen_from for s in STAGE2_SEEDS if s not in results[d]]
    if owed:
        return Decision(chosen_from, owed, None, False)
    learned = [d for d in chosen_from if all(results[d][s].score >= LEARNS for s in STAGE2_SEEDS)]
    if not learned:
        return Decision(chosen_from, [], None, True)
    best = max(learned, key=lambda d: np.mean([results[d][s].score for s in STAGE2_SEEDS]))
    return Decision(chosen_from, [], best, False)


def _epoch(n: int | None) -> str:
    return "-" if n is None else str(n)


def load(results_dir: Path, task: str) -> tuple[dict[str, dict[int, SeedResult]], dict[str, report.Run]]:
    """Every seed run of ``task`` in the screen's results: ``SeedResult`` by name and seed, and the pooled runs."""
    runs = {name: r for (t, name), r in report.load_runs(results_dir).items() if t == task}
    results = {}
    for name, r in runs.items():
        epochs, _, values = r.curve(SUCCESS)
        seeds = sorted(r.seed_summaries or {0: r.summary})
        summaries = r.seed_summaries or {0: r.summary}
        results[name] = {s: seed_result(epochs, values[:, i], summaries[s]) for i, s in enumerate(seeds)}
    return results, runs


def plot(runs: dict[str, report.Run], references: Sequence[str], path: Path) -> None:
    """Eval success against epoch of every run (E0 in black, its other references grey and dashed), one line per
    design and seed."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, r in sorted(runs.items()):
        epochs, _, values = r.curve(SUCCESS)
        for i in range(values.shape[1]):
            style = dict(lw=1)
            if name in references:
                style = dict(color="black", lw=2) if name == report.REFERENCE else dict(color="grey", lw=1, ls="--")
            ax.plot(epochs, values[:, i], label=name if i == 0 else None, **style)
    ax.set_xlabel("epoch (8,000 env steps)")
    ax.set_ylabel("eval success")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def build(results_dir: Path, grid: ablation.Grid) -> str:
    """Writes ``SCREEN.md`` (and the figure, once a run is in) into ``results_dir``; returns the text."""
    (task, _), = grid.tasks
    designs = [c.name for c in grid.controls if c.exp != report.REFERENCE]
    references = [report.REFERENCE, *(c.name for c in grid.controls if c.exp == report.REFERENCE)]
    results, runs = load(results_dir, task) if results_dir.is_dir() else ({}, {})
    decision = decide(designs, results)
    lines = [
        "# The attention-design screen",
        "",
        "Generated by `python -m experiments.screen` from the committed runs; the schedule, the designs and the "
        "rule are in docs/ABLATION.md (\"The attention-design screen\"), written before the first run. "
        f"Score: mean eval success over the last {SCORE_EPOCHS} epochs.",
        "",
        f"Grid: {grid.description}",
        "",
    ]
    rows = []
    for name in [*references, *designs]:
        params = runs[name].summary.get("params", {}).get("total") if name in runs else None
        for seed, r in sorted(results.get(name, {}).items()):
            rows.append([
                name, str(seed), "-" if params is None else f"{params:,}", f"{r.score:.3f}", f"{r.final:.2f}",
                f"{r.best:.2f}", _epoch(r.first_learns), _epoch(r.first_90), f"{r.sps:,.0f}",
                f"{r.wall_s / 60:.1f}", r.host,
            ])  # fmt: skip
        if name not in results:
            rows.append([name, "-", "-", "not run", "-", "-", "-", "-", "-", "-", "-"])
    header = ["run", "seed", "parameters", "score", "final", "best", f"first epoch at {LEARNS}",
              "first epoch at 0.9", "env steps/s", "wall min", "host"]  # fmt: skip
    lines += [markdown_table(header, rows), ""]
    if runs:
        plot(runs, references, results_dir / FIGURE)
        lines += [f"![eval success of every screen run]({FIGURE})", ""]
    lines.append("## The rule, as it stands")
    lines.append("")
    if not decision.stage2:
        owed = ", ".join(d for d, _ in decision.owed)
        lines.append(f"Stage 1 is owed seed 0 of: {owed}.")
    else:
        lines.append(f"Stage 2 (seeds 1-2): {', '.join(decision.stage2)} (the best seed-0 scores).")
        lines.append("")
        if decision.owed:
            lines.append("Owed: " + ", ".join(f"{d} seed {s}" for d, s in decision.owed) + ".")
        elif decision.none_learns:
            lines.append(
                f"No stage-2 design scores at least {LEARNS} on every seed: no design learns FetchPush with "
                "uniform HER at this schedule, and the first design stays E2/E3's network."
            )
        else:
            means = {d: np.mean([results[d][s].score for s in STAGE2_SEEDS]) for d in decision.stage2}
            lines.append(
                f"Chosen: **{decision.chosen}** (mean score {means[decision.chosen]:.3f} over seeds 0-2; "
                + ", ".join(f"{d} {m:.3f}" for d, m in means.items() if d != decision.chosen)
                + ")."
            )
    text = "\n".join(lines) + "\n"
    results_dir.mkdir(parents=True, exist_ok=True)
    (results_dir / SCREEN).write_text(text)
    return text


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--grid", type=Path, default=GRID, help=f"the screen's grid file (default: {GRID})")
    p.add_argument("--results-dir", type=Path, default=None,
                   help="its results (default: experiments/results/<grid file name>)")  # fmt: skip
    args = p.parse_args(argv)
    results = args.results_dir or ablation.RESULTS.parent / args.grid.stem
    try:
        grid = ablation.load_grid(args.grid)
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    build(results, grid)
    print(f"{PROG}: wrote {results / SCREEN}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
