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
and the choice once no owed run can change it: a design with a seed under
``LEARNS`` is out whatever its other seeds score, so the choice is made once
every stage-2 design still in has all its seeds (the owed seeds of the designs
out are listed too: they complete stage 2's table).

Not every control is a design: E0's (``exp`` E0) are references, and a control
of a split kind (``network.kind`` in ``networks.SPLIT_KINDS``: attention in one
half only) asks where the first design fails, so the rule does not rank it. The
goal-use diagnostics (``phes_jax.diagnostics``: ``DIAGNOSTICS``) of every run
that logged them are tabulated (means over the last ``SCORE_EPOCHS`` epochs) and
drawn against epoch in ``screen_diagnostics.png``.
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
from phes_jax import networks  # noqa: E402
from phes_jax.report import markdown_table, reaches  # noqa: E402

PROG = "experiments.screen"
GRID = ablation.ROOT / "experiments" / "screen_attention_cpu.json"
SCREEN = "SCREEN.md"
FIGURE = "screen_curves.png"
DIAGNOSTICS_FIGURE = "screen_diagnostics.png"
# the goal-use diagnostics (phes_jax.diagnostics) and their column names
DIAGNOSTICS = (
    ("diag/q_goal_gap", "Q goal gap"),
    ("diag/q_state_spread", "Q spread"),
    ("diag/pi_goal_gap", "actor goal gap"),
    ("train/goal_moved", "block moved"),
    ("diag/actor_attention_entropy", "actor entropy"),
    ("diag/critic_attention_entropy", "critic entropy"),
)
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
      played: success on the original (``transfer.json``'s gymnasium section), or None where not played.
      diagnostics: the mean over the last ``SCORE_EPOCHS`` epochs of each ``DIAGNOSTICS`` key the run logged.
    """

    score: float
    first_learns: int | None
    first_90: int | None
    final: float
    best: float
    sps: float
    wall_s: float
    host: str
    played: float | None = None
    diagnostics: dict[str, float] = dataclasses.field(default_factory=dict)


def first_epoch(epochs: np.ndarray, values: np.ndarray, level: float) -> int | None:
    """The first epoch whose value reaches ``level`` (``phes_jax.report.reaches``: a float32 fraction stored
    just under it counts; None: none does)."""
    hits = np.flatnonzero(reaches(values, level))
    return int(epochs[hits[0]]) if hits.size else None


def seed_result(
    epochs: np.ndarray,
    values: np.ndarray,
    summary: dict,
    transfer: dict | None = None,
    diagnostics: dict[str, float] | None = None,
) -> SeedResult:
    """A seed's ``SeedResult`` from its eval-success curve (``values [E]`` at ``epochs [E]``), summary, transfer
    record (None: not played) and diagnostics."""
    host = summary.get("host") or {}
    played = (transfer or {}).get("gymnasium", {}).get("mean")
    return SeedResult(
        score=float(np.mean(values[-SCORE_EPOCHS:])),
        first_learns=first_epoch(epochs, values, LEARNS),
        first_90=first_epoch(epochs, values, 0.9),
        final=float(values[-1]),
        best=float(np.max(values)),
        sps=float(summary.get("sps_median", float("nan"))),
        wall_s=float(summary.get("wall_time_s", float("nan"))),
        host=f"{host.get('cpu', '-')}, {host.get('cpus', '-')} CPUs",
        played=None if played is None else float(played),
        diagnostics=dict(diagnostics or {}),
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
      owed: ``(design, seed)`` runs the rule still asks for.
      chosen: the chosen design; None while an owed run could change it, or when none learns.
      none_learns: no owed run can change it, and no design has every seed at ``LEARNS`` or above.
      out: the stage-2 designs with a seed under ``LEARNS``: not chosen whatever their owed seeds score.
    """

    stage2: list[str]
    owed: list[tuple[str, int]]
    chosen: str | None
    none_learns: bool
    out: tuple[str, ...] = ()


def decide(designs: Sequence[str], results: dict[str, dict[int, SeedResult]]) -> Decision:
    """Applies the screen's rule to the seed results of ``designs`` (``results[design][seed]``)."""
    missing = [(d, 0) for d in designs if 0 not in results.get(d, {})]
    if missing:
        return Decision([], missing, None, False)
    chosen_from = stage2({d: results[d][0] for d in designs})
    owed = [(d, s) for d in chosen_from for s in STAGE2_SEEDS if s not in results[d]]
    out = tuple(d for d in chosen_from if any(r.score < LEARNS for r in results[d].values()))
    if any(d not in out for d, _ in owed):  # a design still in has seeds to come: they can change the choice
        return Decision(chosen_from, owed, None, False, out)
    learned = [d for d in chosen_from if d not in out]  # every seed in, each at LEARNS or above
    if not learned:
        return Decision(chosen_from, owed, None, True, out)
    best = max(learned, key=lambda d: np.mean([results[d][s].score for s in STAGE2_SEEDS]))
    return Decision(chosen_from, owed, best, False, out)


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
        transfers = r.seed_transfers or {0: r.transfer}
        logged = {key: r.curve(key)[2][-SCORE_EPOCHS:] for key, _ in DIAGNOSTICS if r.has(key)}
        results[name] = {
            s: seed_result(epochs, values[:, i], summaries[s], transfers.get(s),
                           {key: float(np.mean(v[:, i])) for key, v in logged.items()})
            for i, s in enumerate(seeds)
        }  # fmt: skip
    return results, runs


def is_split(control: ablation.Control) -> bool:
    """Whether a control's network is of a split kind (attention in one half only): not a design."""
    pairs = [pair for _, settings in control.settings for pair in settings]
    return any(key == "network.kind" and value in networks.SPLIT_KINDS for key, value in pairs)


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


def plot_diagnostics(runs: dict[str, report.Run], references: Sequence[str], path: Path) -> None:
    """Every ``DIAGNOSTICS`` key against epoch, one panel each, one line per run and seed that logged it (E0's
    references in black)."""
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharex=True)
    for ax, (key, title) in zip(axes.flat, DIAGNOSTICS):
        for name, r in sorted(runs.items()):
            if not r.has(key):
                continue
            epochs, _, values = r.curve(key)
            style = dict(color="black", lw=2) if name in references else dict(lw=1)
            for i in range(values.shape[1]):
                ax.plot(epochs, values[:, i], label=name if i == 0 else None, **style)
        ax.set_title(f"{title} ({key})", fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("epoch")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, ncol=6, loc="lower center")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def build(results_dir: Path, grid: ablation.Grid) -> str:
    """Writes ``SCREEN.md`` (and the figures, once a run is in) into ``results_dir``; returns the text."""
    (task, _), = grid.tasks
    designs = [c.name for c in grid.controls if c.exp != report.REFERENCE and not is_split(c)]
    splits = [c.name for c in grid.controls if is_split(c)]
    references = [report.REFERENCE, *(c.name for c in grid.controls if c.exp == report.REFERENCE)]
    role = {**{n: "reference" for n in references}, **{n: "design" for n in designs}, **{n: "split" for n in splits}}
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
    rows, diag_rows = [], []
    for name in [*references, *designs, *splits]:
        params = runs[name].summary.get("params", {}).get("total") if name in runs else None
        for seed, r in sorted(results.get(name, {}).items()):
            rows.append([
                name, role[name], str(seed), "-" if params is None else f"{params:,}", f"{r.score:.3f}",
                f"{r.final:.2f}", f"{r.best:.2f}", _epoch(r.first_learns), _epoch(r.first_90),
                "-" if r.played is None else f"{r.played:.2f}", f"{r.sps:,.0f}", f"{r.wall_s / 60:.1f}", r.host,
            ])  # fmt: skip
            if r.diagnostics:
                diag_rows.append([name, role[name], str(seed), f"{r.score:.3f}",
                                  *(f"{r.diagnostics[k]:.3f}" if k in r.diagnostics else "-" for k, _ in DIAGNOSTICS)])
        if name not in results:
            rows.append([name, role[name], "-", "-", "not run", "-", "-", "-", "-", "-", "-", "-", "-"])
    header = ["run", "role", "seed", "parameters", "score", "final", "best", f"first epoch at {LEARNS}",
              "first epoch at 0.9", f"{task}-v4 played", "env steps/s", "wall min", "host"]  # fmt: skip
    lines += [markdown_table(header, rows), "",
              f"Roles: E0's runs are references, a design is ranked by the rule, a split run (attention in one "
              f"half only: {', '.join(splits) or 'none'}) asks where the first design fails and is not ranked. "
              f"{task}-v4 played: success of the final policy on the original, 100 episodes.", ""]  # fmt: skip
    if runs:
        plot(runs, references, results_dir / FIGURE)
        lines += [f"![eval success of every screen run]({FIGURE})", ""]
    if diag_rows:
        plot_diagnostics(runs, references, results_dir / DIAGNOSTICS_FIGURE)
        lines += [
            "## What the networks make of the goal",
            "",
            f"Means over the last {SCORE_EPOCHS} epochs of the goal-use diagnostics (docs/TRAINING.md): the "
            "critic's |Q(s, g, a) - Q(s, g', a)| over shuffled goals beside the spread of Q, the actor's "
            "|pi(s, g) - pi(s, g')|, the fraction of training episodes that moved the block, and the attention's "
            "entropy over the goal tokens (1: uniform), for the runs that logged them.",
            "",
            markdown_table(["run", "role", "seed", "score", *(title for _, title in DIAGNOSTICS)], diag_rows),
            "",
            f"![the diagnostics against epoch]({DIAGNOSTICS_FIGURE})",
            "",
        ]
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
            lines.append("")
        if decision.out:
            low = {d: min(results[d], key=lambda s: results[d][s].score) for d in decision.out}
            lines.append(
                f"Out (a seed under {LEARNS}, whatever the others score): "
                + ", ".join(f"{d} (seed {s}: {results[d][s].score:.3f})" for d, s in low.items())
                + (", so their owed seeds cannot change the decision." if decision.chosen or decision.none_learns
                   else ".")
            )
            lines.append("")
        if decision.none_learns:
            lines.append(
                f"No stage-2 design scores at least {LEARNS} on every seed: no design learns FetchPush with "
                "uniform HER at this schedule, and the first design stays E2/E3's network."
            )
        elif decision.chosen:
            means = {d: np.mean([results[d][s].score for s in STAGE2_SEEDS]) for d in decision.stage2
                     if d not in decision.out}  # fmt: skip
            others = ", ".join(f"{d} {m:.3f}" for d, m in means.items() if d != decision.chosen)
            lines.append(
                f"Chosen: **{decision.chosen}** (mean score {means[decision.chosen]:.3f} over seeds 0-2, every seed "
                f"at {LEARNS} or above{'; ' + others if others else ''})."
            )
        while lines[-1] == "":
            lines.pop()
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
