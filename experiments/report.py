"""Rebuilds the ablation report (``REPORT.md`` and its figures) from the committed result files alone.

    python -m experiments.report [--results-dir experiments/results/ablation] [--grid experiments/ablation.json]

Reads, for every ``RESULTS/<task>/<name>/``, ``metrics.jsonl``, ``summary.json``
and ``config.json`` (and ``attention.json`` and ``transfer.json`` where present), as
``experiments.ablation`` copies them; no GPU, run folder or checkpoint is
needed, and a partial grid is reported as far as it goes, the pairs of the grid
without results listed as not run. Statistics over seeds come from rliable:
interquartile means (IQM) with 95% stratified-bootstrap percentile intervals,
probabilities of improvement with their intervals; epochs and env steps to 90%
are those of the seed-mean curve (``phes_jax.report.first_reaching``). The
text states only what the numbers say (which intervals overlap, which side of
0.5 an interval lies on); the conclusion is left to a hand-written section,
which a rebuild keeps as it is.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rliable import library as rly  # noqa: E402

from experiments import ablation, attention_plot  # noqa: E402
from phes_jax import config as cfg  # noqa: E402
from phes_jax import report as run_report  # noqa: E402
from phes_jax.report import markdown_table  # noqa: E402
from phes_jax import evaluate, run, runlog  # noqa: E402

PROG = "experiments.report"
REPORT = "REPORT.md"
REFERENCE = "E0"
# The 2 x 2's other two contrasts, beside each run against E0: one factor changed, the other on in both.
CONTRASTS = (("E3", "E1", "Attention, both with PHES"), ("E3", "E2", "PHES, both with attention"))
SANITY_TASKS = ("FetchReach",)  # reported, but left out of the across-task aggregates
SUCCESS, HELDOUT, TARGET = run_report.SUCCESS, run_report.HELDOUT_SUCCESS, run_report.TARGET
LEVEL = 0.95
CONCLUSION_START = (
    "<!-- conclusion: written by hand; python -m experiments.report keeps what stands between these markers -->"
)
CONCLUSION_END = "<!-- end of conclusion -->"
CONCLUSION_PLACEHOLDER = "_To be written by hand from the numbers above._"


@dataclasses.dataclass(frozen=True)
class Published:
    """A published DDPG + HER result read off a learning curve.

    Attributes:
      workers: MPI workers of the published run (2 envs each).
      epoch: the epoch read off.
      success: median test success of the published seeds at that epoch.
    """

    workers: int
    epoch: int
    success: float


# TianhongDai/hindsight-experience-replay (a PyTorch port of OpenAI baselines HER): README,
# figures/results.png, median of 5 seeds, trained with `mpirun -np 8` (FetchPush, FetchSlide) and
# `mpirun -np 16` (FetchPickAndPlace), per worker 2 rollouts, batch 256, 50 cycles x 40 updates per
# epoch; values read off the figure.
PUBLISHED = {
    "FetchPush": Published(workers=8, epoch=20, success=0.98),
    "FetchPickAndPlace": Published(workers=16, epoch=35, success=0.90),
    "FetchSlide": Published(workers=8, epoch=80, success=0.65),
}
PUBLISHED_SOURCE = "TianhongDai/hindsight-experience-replay README, figures/results.png (median of 5 seeds)"


@dataclasses.dataclass(frozen=True)
class Run:
    """The committed results of one (task, name) pair.

    Attributes:
      task: the env.
      name: the experiment or control.
      rows: ``metrics.jsonl`` rows (one per seed and epoch).
      summary: ``summary.json``.
      config: ``config.json``.
      attention: ``attention.json``, or None.
      transfer: ``transfer.json`` (``phes_jax.evaluate``: the policies on MJX and on the original), or None.
      seed_configs: for the runs of a grid with ``seed_runs``, pooled here: each seed's ``config.json`` by seed;
        None for one run of vmapped seeds.
      seed_summaries: likewise each seed's ``summary.json`` by seed (None for one run of vmapped seeds).
      seed_transfers: likewise each seed's ``transfer.json`` (or None) by seed (None for one run of vmapped seeds).
    """

    task: str
    name: str
    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    config: dict[str, Any]
    attention: dict[str, Any] | None
    transfer: dict[str, Any] | None = None
    seed_configs: dict[int, dict[str, Any]] | None = None
    seed_summaries: dict[int, dict[str, Any]] | None = None
    seed_transfers: dict[int, dict[str, Any] | None] | None = None

    def curve(self, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(epochs [E], env steps per seed [E], values [E, seeds])`` of ``key``."""
        epochs, values = run_report.by_epoch(self.rows, key)
        _, steps = run_report.by_epoch(self.rows, runlog.STEP_KEY)
        return epochs, steps.mean(axis=1), values

    def final(self, key: str) -> np.ndarray:
        """``[seeds]`` values of ``key`` at the last epoch."""
        return self.curve(key)[2][-1]

    def seed_rows(self, seed: int) -> list[dict[str, Any]]:
        """The ``metrics.jsonl`` rows of one seed."""
        return [row for row in self.rows if row["seed"] == seed]

    def first_steps(self) -> np.ndarray:
        """``[seeds]`` env steps of each seed's first evaluation at 90% (``TARGET``); inf where none was."""
        seeds = sorted({row["seed"] for row in self.rows})
        steps = [run_report.first_reaching(self.seed_rows(s))[1] for s in seeds]
        return np.array([np.inf if n is None else n for n in steps], np.float64)

    def has(self, key: str) -> bool:
        """Whether the metric ``key`` was logged."""
        return key in self.rows[0]


def _read(folder: Path) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any], Any, Any]:
    """A results folder's rows, summary, config, attention weights and transfer (the last two None if absent)."""
    attention, transfer = folder / ablation.ATTENTION_FILE, folder / ablation.TRANSFER_FILE
    return (
        runlog.read_rows(folder),
        json.loads((folder / run.SUMMARY_FILE).read_text()),
        json.loads((folder / run.CONFIG_FILE).read_text()),
        json.loads(attention.read_text()) if attention.is_file() else None,
        json.loads(transfer.read_text()) if transfer.is_file() else None,
    )


def pool_seeds(task: str, name: str, folders: dict[int, Path]) -> Run:
    """One ``Run`` of the one-seed runs ``folders`` (by seed) of a grid with ``seed_runs``.

    The rows keep their seed (``seed`` set to the run's), the summary is recomputed from the pooled rows (its
    env steps/s and wall time: the median over the runs), the transfers are joined seed by seed (only when every
    run has one, of the same epoch and episodes), the attention weights are the first seed's.
    """
    rows, summaries, configs, transfers, attention = [], [], {}, [], None
    for seed, folder in sorted(folders.items()):
        seed_rows, summary, config, weights, transfer = _read(folder)
        rows += [{**r, "seed": seed} for r in seed_rows]
        summaries.append(summary)
        configs[seed] = config
        transfers.append(transfer)
        attention = attention or weights
    extra = {k: v for k, v in summaries[0].items() if k in ("params", "device", "physics", "devices", "processes")}
    summary = run_report.summarize(rows, {
        **extra, "compile_s": float(np.median([s["compile_s"] for s in summaries])), "seed_runs": sorted(folders),
    })  # fmt: skip
    summary["sps_median"] = float(np.median([r["time/sps"] for r in rows]))
    summary["wall_time_s"] = float(np.median([s["wall_time_s"] for s in summaries]))
    joined = None
    same = {(t["epoch"], t["episodes"], json.dumps(t.get("goal_box"))) for t in transfers if t is not None}
    if all(t is not None for t in transfers) and len(same) == 1:
        joined = {**transfers[0], "runs": [f"seed {s}" for s in sorted(folders)]}

        def join(sections: list[dict[str, Any]], into: dict[str, Any]) -> None:
            for backend in evaluate.BACKENDS:
                if all(backend in t for t in sections):
                    success = [x for t in sections for x in t[backend]["success"]]
                    into[backend] = {**sections[0][backend], "success": success, "mean": float(np.mean(success))}
                else:
                    into.pop(backend, None)

        join(transfers, joined)
        if "regions" in joined:
            joined["regions"] = {}
            for region in evaluate.REGIONS:
                if all(region in t.get("regions", {}) for t in transfers):
                    join([t["regions"][region] for t in transfers], joined["regions"].setdefault(region, {}))
    return Run(task, name, rows, summary, configs[min(configs)], attention, joined, configs,
               dict(zip(sorted(folders), summaries)), dict(zip(sorted(folders), transfers)))  # fmt: skip


def load_runs(results_dir: Path) -> dict[tuple[str, str], Run]:
    """Every ``results_dir/<task>/<name>/`` holding a ``summary.json``, keyed by ``(task, name)``; the one-seed
    runs ``results_dir/<task>/<name>/seed<s>/`` of a grid with ``seed_runs`` pooled into one (``pool_seeds``)."""
    runs = {}
    for summary in sorted(Path(results_dir).glob(f"*/*/{run.SUMMARY_FILE}")):
        folder = summary.parent
        rows, summary_, config, attention, transfer = _read(folder)
        runs[(folder.parent.name, folder.name)] = Run(
            folder.parent.name, folder.name, rows, summary_, config, attention, transfer
        )
    seeded: dict[tuple[str, str], dict[int, Path]] = {}
    for summary in sorted(Path(results_dir).glob(f"*/*/{ablation.SEED_FOLDER}*/{run.SUMMARY_FILE}")):
        folder = summary.parent
        seed = folder.name[len(ablation.SEED_FOLDER):]
        if seed.isdigit():
            seeded.setdefault((folder.parent.parent.name, folder.parent.name), {})[int(seed)] = folder
    for (task, name), folders in seeded.items():
        runs[(task, name)] = pool_seeds(task, name, folders)
    return runs


# ---------------------------------------------------------------- statistics (rliable)


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A point estimate and its 95% bootstrap interval."""

    value: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.value:.3f} [{self.low:.3f}, {self.high:.3f}]"

    def overlaps(self, other: "Estimate") -> bool:
        """Whether the two intervals share a point."""
        return self.low <= other.high and other.low <= self.high


# rliable's two statistics, computed as rliable computes them (tests/test_ablation.py: equal to the bit on tied,
# untied and unequal-sized samples) but without scipy's per-call argument handling, which costs ~20x the
# arithmetic when the bootstrap calls a statistic on each of thousands of resamples of a handful of seeds.
def _iqm(scores: np.ndarray) -> np.ndarray:
    """``metrics.aggregate_iqm``: scipy's 25% trimmed mean over runs and tasks (partition, then the mean)."""
    a = np.ravel(scores)
    low = int(0.25 * a.size)
    return np.array([np.mean(np.partition(a, (low, a.size - low - 1))[low : a.size - low])])


def _improvement(x: np.ndarray, y: np.ndarray) -> np.floating:
    """``metrics.probability_of_improvement``: per task the Mann-Whitney U of ``x`` over ``y`` (pairs won, ties
    counted a half) over the pairs, 0.5 where the two columns are equal; the mean over tasks."""
    per_task = []
    for a, b in zip(x.T, y.T):
        if np.array_equal(a, b):
            per_task.append(0.5)
            continue
        u = np.sum(a[:, None] > b[None, :]) + 0.5 * np.sum(a[:, None] == b[None, :])
        per_task.append(u / (len(a) * len(b)))
    return np.mean(per_task)


def _median(scores: np.ndarray) -> np.ndarray:
    return np.array([np.median(scores)])  # over runs (rliable's aggregate_median is a median over tasks)


def _curve_mean(scores: np.ndarray) -> np.ndarray:
    return np.mean(scores, axis=(0, 1))  # [runs, 1, epochs] -> [epochs]


def _curve_median(scores: np.ndarray) -> np.ndarray:
    return np.median(scores, axis=(0, 1))


def bootstrap(scores: Any, fn: Callable[..., np.ndarray], reps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """rliable's stratified-bootstrap point estimate and 95% percentile interval of ``fn(scores)``.

    Args:
      scores: ``[runs, tasks(, ...)]`` array, or a tuple of them for a pairwise ``fn``.
      fn: the statistic.
      reps: bootstrap resamples.
      seed: seed of the resampling (the report is reproducible).

    Returns:
      ``(point [K], interval [2, K])``.
    """
    # rliable's stratified bootstraps draw their resampling indices from numpy's global RNG (np.random.choice),
    # whatever random_state they are given: seed it for this call, and give the caller its state back
    outside = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            # rliable hands arch its RandomState the way arch now deprecates; the draws are unchanged
            warnings.simplefilter("ignore", FutureWarning)
            point, interval = rly.get_interval_estimates(
                {"x": scores}, fn, reps=reps, confidence_interval_size=LEVEL, random_state=np.random.RandomState(seed)
            )
    finally:
        np.random.set_state(outside)
    return np.atleast_1d(point["x"]), np.asarray(interval["x"]).reshape(2, -1)


def estimate(scores: Any, fn: Callable[..., np.ndarray], reps: int, seed: int) -> Estimate:
    """``bootstrap`` of a scalar statistic."""
    point, interval = bootstrap(scores, fn, reps, seed)
    return Estimate(float(point[0]), float(interval[0, 0]), float(interval[1, 0]))


def iqm(values: np.ndarray, reps: int, seed: int) -> Estimate:
    """IQM over seeds of one task's ``values [seeds]`` (or over runs and tasks of ``[seeds, tasks]``)."""
    return estimate(np.asarray(values, np.float64).reshape(len(values), -1), _iqm, reps, seed)


def improvement(x: np.ndarray, y: np.ndarray, reps: int, seed: int) -> Estimate:
    """Probability that a run of ``x`` beats one of ``y``, ``[seeds, tasks]`` each, averaged over tasks."""
    if np.isnan(x).any() or np.isnan(y).any():
        raise ValueError("probability of improvement of scores with NaN: no order between a NaN and a score")
    return estimate((np.asarray(x, np.float64), np.asarray(y, np.float64)), _improvement, reps, seed)


def side_of_half(p: Estimate) -> str:
    """Where a probability-of-improvement interval lies with respect to 0.5."""
    if p.low > 0.5:
        return "above 0.5"
    if p.high < 0.5:
        return "below 0.5"
    return "contains 0.5"


# ---------------------------------------------------------------- formatting


def _steps(n: int | None) -> str:
    return "not reached" if n is None else f"{n:,}"


def _epoch(n: int | None) -> str:
    return "not reached" if n is None else str(n)


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


def tolerance_key(run: Run) -> str | None:
    """The run's looser-tolerance success metric (``eval/success@<m>``), if it logged one."""
    keys = [k for k in run_report.success_keys(run.rows) if k.startswith(SUCCESS + "@")]
    return keys[0] if keys else None


def run_row(ctx: "Context", r: Run) -> list[str]:
    """A table row: final success IQM [CI] (task threshold, looser tolerance), 90% reach, speed, size."""
    tol = tolerance_key(r)
    epoch, steps = run_report.first_reaching(r.rows)
    walls = [row["time/wall_s"] for row in r.rows if row["epoch"] == epoch]
    return [
        r.name,
        str(r.summary["seeds"]),
        str(r.summary["epochs"]),
        str(ctx.final_iqm(r)),
        f"{ctx.final_iqm(r, tol)} @ {tol.split('@')[1]} m" if tol else "-",
        _epoch(epoch),
        _steps(steps),
        _minutes(float(np.median(walls))) if walls else "not reached",
        f"{r.summary['sps_median']:,.0f}",
        _minutes(r.summary["wall_time_s"]),
        f"{r.summary['params']['total']:,}",
    ]


RUN_HEADER = [
    "run", "seeds", "epochs", "final success IQM [95% CI]", "at looser tolerance", "epochs to 90%",
    "env steps to 90% (per seed)", "wall clock to 90%", "env steps/s (of a run)", "wall time", "parameters",
]  # fmt: skip


# ---------------------------------------------------------------- the sections


@dataclasses.dataclass(frozen=True)
class Context:
    """What every section reads: the grid, the runs, where figures go and the bootstrap settings; ``heading``:
    what a section's heading starts with before its own ``#`` (``#``: ``##`` sections), ``prefix``: of the figures'
    file names (each grid of the report has its own)."""

    grid: ablation.Grid
    runs: dict[tuple[str, str], Run]
    folder: Path
    reps: int
    seed: int
    memo: dict[tuple, Estimate] = dataclasses.field(default_factory=dict, compare=False, repr=False)
    heading: str = "#"
    prefix: str = ""

    def final_iqm(self, r: Run, key: str = SUCCESS) -> Estimate:
        """IQM over seeds of ``key`` at the run's last epoch, with its interval (computed once)."""
        memo_key = ("iqm", r.task, r.name, key)
        if memo_key not in self.memo:
            self.memo[memo_key] = iqm(r.final(key), self.reps, self.seed)
        return self.memo[memo_key]

    def improvement(self, a: Run, b: Run, key: str = SUCCESS) -> Estimate:
        """P(a run of ``a`` ends with a higher ``key`` than one of ``b``), with its interval (computed once)."""
        memo_key = ("poi", a.task, a.name, b.task, b.name, key)
        if memo_key not in self.memo:
            self.memo[memo_key] = improvement(a.final(key)[:, None], b.final(key)[:, None], self.reps, self.seed)
        return self.memo[memo_key]

    def sooner(self, a: Run, b: Run) -> Estimate:
        """P(a seed of ``a`` first evaluates at 90% after fewer env steps than one of ``b``; a seed that never did
        counts as the slowest, two such a tie), with its interval (computed once)."""
        memo_key = ("sooner", a.task, a.name, b.task, b.name)
        if memo_key not in self.memo:
            self.memo[memo_key] = improvement(-a.first_steps()[:, None], -b.first_steps()[:, None], self.reps, self.seed)
        return self.memo[memo_key]

    def get(self, task: str, name: str) -> Run | None:
        """The run of ``(task, name)``, or None."""
        return self.runs.get((task, name))

    @property
    def controls(self) -> dict[str, ablation.Control]:
        """The grid's controls by name."""
        return {c.name: c for c in self.grid.controls}

    def preset(self, name: str) -> str | None:
        """The preset of a grid run: the experiment itself, a control's ``exp``; None for a name outside the grid."""
        if name in self.grid.experiments:
            return name
        control = self.controls.get(name)
        return control.exp if control is not None else None

    def kind(self, r: Run) -> str:
        """``main``, ``baselines`` (exp ``baselines``), ``generalization`` (held-out eval) or ``control``."""
        if r.name in self.grid.experiments:
            return "main"
        if r.has(HELDOUT):
            return "generalization"
        return "baselines" if self.preset(r.name) == "baselines" else "control"


def settings_section(ctx: Context) -> str:
    """The settings the committed runs used, per task and run, from their ``config.json``; ``seeds``: those
    committed (pooled over the seed runs of a grid with ``seed_runs``)."""
    rows = []
    for (task, name), r in sorted(ctx.runs.items()):
        c = r.config
        overrides = ", ".join(f"{k}={json.dumps(v)}" for k, v in c["env_overrides"].items()) or "-"
        rows.append([
            task, name, c["num_envs"], c["cycles_per_epoch"], c["updates_per_cycle"], c["batch_size"],
            c["epochs"], f"{r.summary['seeds']}{' (a run each)' if ctx.grid.seed_runs else ''}",
            f"{r.summary['env_steps_per_seed']:,}", c["replay"]["kind"],
            c["network"]["kind"], overrides, r.summary.get("device", "-"),
        ])  # fmt: skip
    header = [
        "task", "run", "envs", "cycles/epoch", "updates/cycle", "batch", "epochs", "seeds",
        "env steps per seed", "replay", "network", "env overrides", "device",
    ]  # fmt: skip
    head = f"{ctx.heading}# Settings"
    return f"{head}\n\n" + markdown_table(header, rows) if rows else f"{head}\n\nNo results yet."


def save_success_figure(ctx: Context, fig: Any, ax: Any, title: str, name: str) -> Path:
    """Finishes a figure of eval success against env steps (the 90% line, axes, legend) and saves it as
    ``ctx.folder / (ctx.prefix + name)``."""
    ax.axhline(TARGET, color="gray", linestyle=":", linewidth=0.8)
    ax.set(xlabel="env steps per seed", ylabel="eval success rate", ylim=(-0.02, 1.02), title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = ctx.folder / f"{ctx.prefix}{name}"
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_learning_curves(ctx: Context, task: str, names: Sequence[str]) -> Path | None:
    """Eval success vs env steps per seed of ``names`` on ``task``: seed mean, 95% bootstrap band of the mean."""
    present = [ctx.get(task, n) for n in names if ctx.get(task, n) is not None]
    if not present:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for i, r in enumerate(present):
        _, steps, values = r.curve(SUCCESS)
        point, band = bootstrap(values.T[:, None, :], _curve_mean, ctx.reps, ctx.seed)
        ax.plot(steps, point, color=f"C{i}", label=f"{r.name} (mean of {values.shape[1]} seeds)")
        ax.fill_between(steps, band[0], band[1], color=f"C{i}", alpha=0.2, linewidth=0)
    return save_success_figure(ctx, fig, ax, task, f"curves_{task}.png")


def compare(ctx: Context, a: Run, b: Run, key: str = SUCCESS, what: str = "final success") -> str:
    """A sentence comparing runs ``a`` and ``b`` on final ``key``: IQMs, whether the intervals overlap, P(a > b);
    with one seed on a side, the two values only (there is no interval yet)."""
    mine, theirs = ctx.final_iqm(a, key), ctx.final_iqm(b, key)
    if min(a.summary["seeds"], b.summary["seeds"]) < 2:
        return (f"{a.name} vs {b.name}: {what} {mine.value:.3f} vs {theirs.value:.3f} ({a.summary['seeds']} and "
                f"{b.summary['seeds']} seeds: no interval or probability of improvement yet)")  # fmt: skip
    if mine.overlaps(theirs):
        relation = "the intervals overlap"
    else:
        relation = f"the intervals do not overlap ({a.name} {'above' if mine.low > theirs.high else 'below'})"
    p = ctx.improvement(a, b, key)
    return f"{a.name} vs {b.name}: {what} IQM {mine} vs {theirs}: {relation}; P({a.name} > {b.name}) = {p}, {side_of_half(p)}"


def sooner_fact(ctx: Context, a: Run, b: Run) -> str:
    """The clause of ``Context.sooner`` for runs ``a`` and ``b`` (each seed's first evaluation at 90%), or "" while
    a side has fewer than two seeds."""
    if min(x.summary["seeds"] for x in (a, b)) < 2:
        return ""
    p = ctx.sooner(a, b)
    return f"; each seed's first evaluation at 90%: P({a.name} in fewer env steps than {b.name}) = {p}, {side_of_half(p)}"


def comparison_facts(ctx: Context, task: str) -> list[str]:
    """Sentences comparing E1/E2/E3 with E0 on ``task``, then the ``CONTRASTS`` (E3 with E1 and with E2), each
    from the intervals alone, with the epochs of 90% mean success and, with two seeds or more on each side, the
    probability that a seed reaches its first 90% sooner (``Context.sooner``); pairs with a side not run are left
    out."""
    pairs = [(name, REFERENCE, "") for name in ctx.grid.experiments if name != REFERENCE]
    pairs += [(a, b, f"{label}: ") for a, b, label in CONTRASTS]
    facts = []
    for a, b, label in pairs:
        runs = ctx.get(task, a), ctx.get(task, b)
        if any(r is None for r in runs):
            continue
        reach = [_epoch(run_report.first_reaching(x.rows)[0]) for x in runs]
        fact = f"{label}{compare(ctx, *runs)}; epoch of 90% mean success: {reach[0]} vs {reach[1]}"
        facts.append(fact + sooner_fact(ctx, *runs) + ".")
    return facts


def task_section(ctx: Context, task: str) -> str:
    """Table, learning curves and comparison sentences of the main experiments on ``task``."""
    rows = [run_row(ctx, r) for n in ctx.grid.experiments if (r := ctx.get(task, n)) is not None]
    parts = [f"{ctx.heading}## {task}" + (" (sanity task)" if task in SANITY_TASKS else "")]
    if not rows:
        return parts[0] + "\n\nNo main experiment has results yet."
    parts.append(markdown_table(RUN_HEADER, rows))
    figure = plot_learning_curves(ctx, task, ctx.grid.experiments)
    parts.append(f"![{task} learning curves]({figure.name})")
    parts += [f"- {fact}" for fact in comparison_facts(ctx, task)]
    return "\n\n".join(parts)


def seeds_section(ctx: Context, task: str) -> str:
    """One row per seed run of the main experiments on ``task`` (a grid with ``seed_runs``): when it first
    evaluated at 90%, where it ended, how it played on both envs, and its speed with the host it ran on."""
    rows = []
    for name in ctx.grid.experiments:
        r = ctx.get(task, name)
        if r is None or r.seed_summaries is None:
            continue
        t, played = r.transfer, {}
        if t is not None and all(b in t for b in evaluate.BACKENDS):  # joined seed by seed (pool_seeds)
            played = dict(zip(sorted(r.seed_summaries), zip(*(t[b]["success"] for b in evaluate.BACKENDS))))
        for seed, summary in sorted(r.seed_summaries.items()):
            mine = r.seed_rows(seed)
            epoch, steps = run_report.first_reaching(mine)
            _, values = run_report.by_epoch(mine, SUCCESS)
            rows.append([
                name, str(seed), "not reached" if epoch is None else f"{steps:,} (epoch {epoch})",
                f"{values[-1, 0]:.2f}", f"{values.max():.2f}",
                " / ".join(f"{x:.2f}" for x in played[seed]) if seed in played else "not played",
                f"{summary['sps_median']:,.0f}", _minutes(summary["wall_time_s"]), run_report.host_label(summary),
            ])  # fmt: skip
    header = [
        "run", "seed", "env steps to 90% (epoch)", "final success", "best evaluation",
        "played: project / original", "env steps/s", "wall time", "host",
    ]  # fmt: skip
    return f"{ctx.heading}## {task}, each seed run\n\n" + markdown_table(header, rows) if rows else ""


def aggregate_section(ctx: Context) -> str:
    """IQM over runs and tasks and probability of improvement over E0, stratified over the tasks all share."""
    tasks = [
        t for t in ctx.grid.task_names
        if t not in SANITY_TASKS and all(ctx.get(t, n) is not None for n in ctx.grid.experiments)
    ]  # fmt: skip
    head = "## Across tasks"
    if len(tasks) < 2:
        return f"{head}\n\nNeeds every main experiment on at least two non-sanity tasks; all present on: {', '.join(tasks) or 'none'}."
    seeds = {ctx.get(t, n).summary["seeds"] for t in tasks for n in ctx.grid.experiments}
    if len(seeds) > 1:
        return f"{head}\n\nThe runs on {tasks} have different numbers of seeds ({sorted(seeds)}); no aggregate."
    scores = {n: np.stack([ctx.get(t, n).final(SUCCESS) for t in tasks], axis=1) for n in ctx.grid.experiments}
    rows = []
    for name, s in scores.items():
        p = "-" if name == REFERENCE else str(improvement(s, scores[REFERENCE], ctx.reps, ctx.seed))
        rows.append([name, str(iqm(s, ctx.reps, ctx.seed)), p])
    return (
        f"{head}\n\nFinal success on {', '.join(tasks)} ({seeds.pop()} seeds each; bootstrap stratified over tasks).\n\n"
        + markdown_table(["run", "IQM over runs and tasks [95% CI]", f"P(run > {REFERENCE}) [95% CI]"], rows)
    )


def plot_improvement(ctx: Context) -> Path | None:
    """Probability of improvement of E1/E2/E3 over E0 per task, with 95% intervals."""
    entries = []
    for task in ctx.grid.task_names:
        ref = ctx.get(task, REFERENCE)
        for name in ctx.grid.experiments:
            r = ctx.get(task, name)
            if ref is None or r is None or name == REFERENCE:
                continue
            entries.append((f"{task}: {name} > {REFERENCE}", ctx.improvement(r, ref)))
    if not entries:
        return None
    fig, ax = plt.subplots(figsize=(6.0, 0.6 + 0.32 * len(entries)), dpi=120)
    for i, (label, p) in enumerate(entries):
        ax.errorbar(p.value, i, xerr=[[p.value - p.low], [p.high - p.value]], fmt="o", color="C0", capsize=3)
    ax.axvline(0.5, color="gray", linestyle=":", linewidth=0.8)
    ax.set_yticks(range(len(entries)), [label for label, _ in entries], fontsize=7)
    ax.invert_yaxis()
    ax.set(xlim=(-0.02, 1.02), xlabel="probability of improvement (final success), 95% bootstrap interval")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    path = ctx.folder / f"{ctx.prefix}probability_of_improvement.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def controls_section(ctx: Context) -> str:
    """Each control beside the main run of its preset and of the main experiments it is set ``versus``, per task,
    with a sentence on each pair: final success (``compare``) and the speed of learning (``sooner_fact``)."""
    head = f"{ctx.heading}# Controls"
    parts = [head]
    for name, control in ctx.controls.items():
        if control.exp == "baselines":
            continue
        for task, _ in control.settings:
            r = ctx.get(task, name)
            if r is None or ctx.kind(r) != "control":
                continue
            refs = {other: ctx.get(task, other) for other in (control.exp, *control.versus)}
            rows = [run_row(ctx, x) for x in (r, *refs.values()) if x is not None]
            text = [f"{ctx.heading}## {task}: {name}", control.about, markdown_table(RUN_HEADER, rows)]
            for other, ref in refs.items():
                if ref is not None:
                    text.append(f"- {compare(ctx, r, ref)}{sooner_fact(ctx, r, ref)}.")
                else:
                    text.append(f"- {other} on {task}: not run, nothing to compare with.")
            parts.append("\n\n".join(text))
    return "\n\n".join(parts) if len(parts) > 1 else f"{head}\n\nNo control has results yet."


def baselines_section(ctx: Context) -> str:
    """E0 at the baselines schedule against the published medians: figure and where ours stands."""
    present = [
        (task, r) for (task, name), r in sorted(ctx.runs.items()) if ctx.kind(r) == "baselines" and task in PUBLISHED
    ]
    head = f"## E0 at the baselines schedule vs published curves\n\nPublished: {PUBLISHED_SOURCE}."
    if not present:
        return head + "\n\nNo baselines run has results yet."
    fig, axes = plt.subplots(1, len(present), figsize=(4.2 * len(present), 3.4), dpi=120, squeeze=False)
    facts = []
    for ax, (task, r) in zip(axes[0], present):
        ref = PUBLISHED[task]
        epochs, _, values = r.curve(SUCCESS)
        point, band = bootstrap(values.T[:, None, :], _curve_median, ctx.reps, ctx.seed)
        ax.plot(epochs, point, color="C0", label=f"ours: median of {values.shape[1]} seeds")
        ax.fill_between(epochs, band[0], band[1], color="C0", alpha=0.2, linewidth=0)
        ax.plot([ref.epoch], [ref.success], "r*", markersize=10, label=f"published median ({ref.workers} workers)")
        ax.axhline(ref.success, color="r", linestyle=":", linewidth=0.8)
        ax.set(xlabel="epoch", ylabel="eval success rate", ylim=(-0.02, 1.02), title=f"{task} ({r.name})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
        workers = r.config["num_envs"] // ablation.ENVS_PER_WORKER
        if ref.epoch not in set(epochs.tolist()):
            facts.append(f"{task}: the run has {int(epochs[-1])} epochs, fewer than the published epoch {ref.epoch}.")
            continue
        ours = estimate(values[list(epochs).index(ref.epoch)][:, None], _median, ctx.reps, ctx.seed)
        if ours.low > ref.success:
            where = "ahead"
        elif ours.high < ref.success:
            where = "behind"
        else:
            where = "level (the published value lies in our interval)"
        facts.append(
            f"{task} ({workers} workers here, {ref.workers} published): at epoch {ref.epoch} our median success "
            f"is {ours} against the published {ref.success:.2f}: {where}."
        )
    fig.tight_layout()
    path = ctx.folder / "baselines_vs_published.png"
    fig.savefig(path)
    plt.close(fig)
    return "\n\n".join([head, f"![baselines vs published]({path.name})", *[f"- {f}" for f in facts]])


GENERALIZATION_HEADER = [
    "run", "seeds", "training goal box", "final success, training region IQM [95% CI]",
    "final success, held-out goals IQM [95% CI]", "change per seed (held-out - training) IQM [95% CI]",
    f"P(drop smaller than the {REFERENCE} control's) [95% CI]",
]  # fmt: skip


def generalization_runs(ctx: Context, task: str) -> list[Run]:
    """The runs on ``task`` that evaluate on held-out goals (``env.goal_box``), in the grid's order of controls."""
    order = [c.name for c in ctx.grid.controls]
    gens = [r for (t, _), r in ctx.runs.items() if t == task and ctx.kind(r) == "generalization"]
    return sorted(gens, key=lambda r: (order.index(r.name) if r.name in order else len(order), r.name))


def heldout_change(r: Run) -> np.ndarray:
    """``[seeds]`` final held-out success minus final training-region success (negative: a drop)."""
    return r.final(HELDOUT) - r.final(SUCCESS)


def smaller_drop(ctx: Context, a: Run, b: Run) -> Estimate:
    """P(a run of ``a`` drops less from the training region to the held-out goals than one of ``b``): the
    probability of improvement of the change per seed (held-out - training), computed once."""
    memo_key = ("drop", a.task, a.name, b.task, b.name)
    if memo_key not in ctx.memo:
        ctx.memo[memo_key] = improvement(heldout_change(a)[:, None], heldout_change(b)[:, None], ctx.reps, ctx.seed)
    return ctx.memo[memo_key]


def plot_generalization(ctx: Context, task: str, gens: Sequence[Run]) -> Path:
    """Eval success on the training region (solid) and on held-out goals (dashed) vs env steps per seed of the
    generalization runs on ``task``: seed mean with a 95% bootstrap band of the mean."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for i, r in enumerate(gens):
        for key, style, what in ((SUCCESS, "-", "training region"), (HELDOUT, "--", "held-out goals")):
            _, steps, values = r.curve(key)
            point, band = bootstrap(values.T[:, None, :], _curve_mean, ctx.reps, ctx.seed)
            ax.plot(steps, point, color=f"C{i}", linestyle=style,
                    label=f"{r.name}, {what} (mean of {values.shape[1]} seeds)")  # fmt: skip
            ax.fill_between(steps, band[0], band[1], color=f"C{i}", alpha=0.15, linewidth=0)
    title = f"{task}: training region and held-out goals"
    return save_success_figure(ctx, fig, ax, title, f"generalization_{task}.png")


def played_regions(r: Run) -> dict[int, tuple[dict[str, Any], dict[str, dict[str, float]]]]:
    """The seeds of ``r`` whose final policy was played in both goal regions on both backends: seed ->
    ``(its transfer.json, {region: {backend: success}})``; each seed run's own file (a grid with ``seed_runs``), or
    the one file of vmapped seeds."""
    if r.seed_transfers is not None:
        items = [(seed, t, 0) for seed, t in sorted(r.seed_transfers.items()) if t is not None]
    else:
        items = [(i, r.transfer, i) for i in range(r.summary["seeds"])] if r.transfer is not None else []
    played = {}
    for seed, t, i in items:
        regions = t.get("regions", {})
        if all(region in regions and all(b in regions[region] for b in evaluate.BACKENDS)
               for region in evaluate.REGIONS):  # fmt: skip
            played[seed] = (t, {region: {b: float(regions[region][b]["success"][i]) for b in evaluate.BACKENDS}
                                for region in evaluate.REGIONS})  # fmt: skip
    return played


def generalization_played(ctx: Context, gens: Sequence[Run]) -> tuple[list[list[str]], list[str]]:
    """Rows of the generalization runs' final policies played on MJX and on the original, per goal region (IQM
    over the seeds played), and the names of the runs with no seed played in both regions yet."""
    rows, missing = [], []
    for r in gens:
        played = played_regions(r)
        if not played:
            missing.append(r.name)
            continue
        files = [t for t, _ in played.values()]
        epochs, episodes = (", ".join(sorted({str(t[k]) for t in files})) for k in ("epoch", "episodes"))
        for region in evaluate.REGIONS:
            mjx, original = (np.array([values[region][b] for _, values in played.values()]) for b in evaluate.BACKENDS)
            rows.append([
                r.name, "training region" if region == "train" else "held-out goals",
                f"{len(played)} of {r.summary['seeds']}", epochs, episodes, str(iqm(mjx, ctx.reps, ctx.seed)),
                str(iqm(original, ctx.reps, ctx.seed)), str(iqm(original - mjx, ctx.reps, ctx.seed)),
                files[0]["regions"][region]["mjx"]["physics"],
            ])  # fmt: skip
    return rows, missing


def generalization_seeds(ctx: Context, gens: Sequence[Run]) -> list[list[str]]:
    """One row per seed run of the generalization runs (a grid with ``seed_runs``): final success on both
    regions, the change, and how it played in both regions on both envs."""
    rows = []
    for r in gens:
        if r.seed_summaries is None:
            continue
        played = played_regions(r)
        for seed in sorted(r.seed_summaries):
            mine = r.seed_rows(seed)
            train_, held = (run_report.by_epoch(mine, key)[1][-1, 0] for key in (SUCCESS, HELDOUT))
            cells = [
                " / ".join(f"{played[seed][1][region][b]:.2f}" for b in evaluate.BACKENDS) if seed in played
                else "not played" for region in evaluate.REGIONS
            ]  # fmt: skip
            rows.append([r.name, str(seed), f"{train_:.2f}", f"{held:.2f}", f"{held - train_:+.2f}", *cells])
    return rows


def drop_comparison(ctx: Context, a: Run, b: Run) -> str:
    """A sentence comparing the change per seed (held-out - training) of runs ``a`` and ``b``: both IQMs and
    P(``a`` drops less than ``b``)."""
    p = smaller_drop(ctx, a, b)
    return (f"{a.name} vs {b.name}: change per seed (held-out - training) IQM "
            f"{iqm(heldout_change(a), ctx.reps, ctx.seed)} vs {iqm(heldout_change(b), ctx.reps, ctx.seed)}; "
            f"P({a.name} drops less than {b.name}) = {p}, {side_of_half(p)}")  # fmt: skip


def generalization_section(ctx: Context) -> str:
    """Per task, the generalization runs (``env.goal_box``): final success on the training region and on the
    held-out goals, the change per seed and P(a smaller drop than the E0 control's), the ``CONTRASTS`` between
    their presets (E3's control with E1's and with E2's), their curves, how their policies play in both regions on
    MJX and on the original, and (``seed_runs``) each seed run."""
    head = f"{ctx.heading}# Generalization to held-out goals"
    tasks = [t for t in ctx.grid.task_names if generalization_runs(ctx, t)]
    if not tasks:
        return head + "\n\nNo generalization run has results yet."
    parts = [head + "\n\n"
             "Runs trained on goals from `env.goal_box` only, every evaluation scoring goals from the box (the training "
             "region, `eval/success`) and from the rest of the goal range (held-out goals, `eval/heldout_success`). "
             "Final success is the last epoch's; the change per seed is its held-out minus its training-region "
             "success (negative: a drop), and P(drop smaller) the probability that a seed of the run changes by "
             f"more (drops less) than a seed of the control of {REFERENCE}."]  # fmt: skip
    for task in tasks:
        gens = generalization_runs(ctx, task)
        by_preset: dict[str | None, Run] = {}  # the first run of each preset, in the grid's order
        for r in gens:
            by_preset.setdefault(ctx.preset(r.name), r)
        reference = by_preset.get(REFERENCE)
        rows = []
        for r in gens:
            if r is reference or reference is None:
                p = "-"
            elif min(r.summary["seeds"], reference.summary["seeds"]) < 2:
                p = "needs 2 seeds a side"
            else:
                p = str(smaller_drop(ctx, r, reference))
            rows.append([
                r.name, str(r.summary["seeds"]), json.dumps(r.config["env_overrides"].get("goal_box")),
                str(ctx.final_iqm(r)), str(ctx.final_iqm(r, HELDOUT)),
                str(iqm(heldout_change(r), ctx.reps, ctx.seed)), p,
            ])  # fmt: skip
        figure = plot_generalization(ctx, task, gens)
        text = [f"{ctx.heading}## {task}", markdown_table(GENERALIZATION_HEADER, rows),
                f"![{task} training region and held-out goals]({figure.name})"]  # fmt: skip
        for r in gens:
            if reference is None or r is reference:
                continue
            text.append(f"- {compare(ctx, r, reference, HELDOUT, 'held-out success')}.")
            text.append(f"- {compare(ctx, r, reference)} (training region).")
            if min(r.summary["seeds"], reference.summary["seeds"]) >= 2:
                text.append(f"- {drop_comparison(ctx, r, reference)}.")
        if reference is None:
            text.append(f"- No control of {REFERENCE} on {task} has results: nothing to compare the others with.")
        for a, b, label in CONTRASTS:
            if a in by_preset and b in by_preset:
                x, y = by_preset[a], by_preset[b]
                text.append(f"- {label}: {compare(ctx, x, y, HELDOUT, 'held-out success')}.")
                if min(x.summary["seeds"], y.summary["seeds"]) >= 2:
                    text.append(f"- {label}: {drop_comparison(ctx, x, y)}.")
        played, missing = generalization_played(ctx, gens)
        if played:
            text.append(
                f"Played on the original (`Fetch*-{evaluate.ORIGINAL_VERSION}`, goals restricted to each region by "
                "rejection over its reset seeds) and on MJX, the same number of episodes per seed and region "
                "(`python -m phes_jax.evaluate`):\n\n" + markdown_table([
                    "run", "goals", "seeds played", "epoch", "episodes per seed", "MJX success IQM [95% CI]",
                    "original success IQM [95% CI]", "change per seed (original - MJX) IQM", "MJX physics",
                ], played)
            )  # fmt: skip
        if missing:
            text.append(f"- Not played on the original in both goal regions yet: {', '.join(missing)}.")
        seeds = generalization_seeds(ctx, gens)
        if seeds:
            text.append("Each seed run:\n\n" + markdown_table([
                "run", "seed", "final success, training region", "final success, held-out", "change",
                "played, training region: project / original", "played, held-out: project / original",
            ], seeds))  # fmt: skip
        parts.append("\n\n".join(text))
    return "\n\n".join(parts)


def transfer_section(ctx: Context) -> str:
    """The main experiments' final policies on MJX and on the original gymnasium-robotics envs, per task."""
    head = (
        f"{ctx.heading}# The policies on the original environments\n\n"
        "Each seed's final policy played deterministically on its MJX env and on gymnasium-robotics' "
        f"`Fetch*-{evaluate.ORIGINAL_VERSION}` (MuJoCo C), the same episodes per seed on both "
        "(`python -m phes_jax.evaluate`); success is the last step within the task's threshold on both."
    )
    rows, facts, missing, original_only = [], [], [], []
    for task in ctx.grid.task_names:
        for name in ctx.grid.experiments:
            r = ctx.get(task, name)
            if r is None or task not in ablation.FETCH_TASKS:
                continue
            t = r.transfer
            if t is None or "gymnasium" not in t:
                missing.append(f"{task} {name}")
                continue
            if "mjx" not in t:  # played on the original alone (evaluate --backend gymnasium)
                original = np.asarray(t["gymnasium"]["success"])
                rows.append([task, name, str(t["epoch"]), str(t["episodes"]), "not played",
                             str(iqm(original, ctx.reps, ctx.seed)), "-", "-", "-"])  # fmt: skip
                original_only.append(f"{task} {name}")
                continue
            mjx, original = (np.asarray(t[b]["success"]) for b in evaluate.BACKENDS)
            losing = int(np.sum(original < (1 - evaluate.LOSS_FLAG) * mjx))
            rows.append([
                task, name, str(t["epoch"]), str(t["episodes"]), str(iqm(mjx, ctx.reps, ctx.seed)),
                str(iqm(original, ctx.reps, ctx.seed)), str(iqm(original - mjx, ctx.reps, ctx.seed)),
                f"{losing} of {len(mjx)}", t["mjx"]["physics"],
            ])  # fmt: skip
            if original.mean() < (1 - evaluate.LOSS_FLAG) * mjx.mean():
                facts.append(
                    f"{task} {name} loses more than a fifth of its success on the original: mean over seeds "
                    f"{mjx.mean():.3f} on MJX, {original.mean():.3f} on the original. This is a difference between "
                    "the environments, not between the experiments."
                )
    header = [
        "task", "run", "epoch", "episodes per seed", "MJX success IQM [95% CI]", "original success IQM [95% CI]",
        "change per seed (original - MJX) IQM", "seeds losing > 1/5", "MJX physics",
    ]  # fmt: skip
    parts = [head, markdown_table(header, rows) if rows else "No main experiment has been played on the original yet."]
    parts += [f"- {fact}" for fact in facts]
    if original_only:
        parts.append(f"- Played on the original only, not on their MJX env: {', '.join(original_only)}.")
    if missing:
        parts.append(f"- Not played on the original yet: {', '.join(missing)}.")
    return "\n\n".join(parts)


def attention_section(ctx: Context) -> str:
    """The attention figures of the runs whose attention weights are committed."""
    parts = [f"{ctx.heading}# Attention (E2/E3 actors)"]
    for (task, name), r in sorted(ctx.runs.items()):
        if r.attention is None:
            continue
        path = ctx.folder / f"{ctx.prefix}attention_{task}_{name}.png"
        path = attention_plot.plot_attention(r.attention, path, f"{task} {name}")
        parts.append(f"![{task} {name} attention]({path.name})")
    if len(parts) == 1:
        return (
            parts[0] + "\n\nNo attention weights committed yet (`experiments.ablation` writes them after E2/E3 runs)."
        )
    return "\n\n".join(parts)


def missing_section(ctx: Context) -> str:
    """Grid pairs (one-seed runs of a grid with ``seed_runs``) without results ("not run"), results made with
    another config, results outside the grid."""
    rows = []
    for j in ablation.jobs(ctx.grid):
        r = ctx.get(j.task, j.name)
        saved = None if r is None else r.config if j.seed is None else (r.seed_configs or {}).get(j.seed)
        if saved is None:
            rows.append([j.task, j.label, "not run"])
            continue
        diff = run.differences(saved, cfg.to_dict(ablation.resolve(j)))
        if diff:
            rows.append([j.task, j.label, "made with another config than the grid's: " + "; ".join(diff)])
    known = {(j.task, j.name) for j in ablation.jobs(ctx.grid)}
    rows += [[t, n, "in the results but not in the grid"] for (t, n) in sorted(ctx.runs) if (t, n) not in known]
    head = f"{ctx.heading}# Missing and mismatched pairs"
    return head + "\n\n" + (markdown_table(["task", "run", "state"], rows) if rows else "Every pair of the grid has results.")


def conclusion(previous: str | None, heading: str = "#", start: str = CONCLUSION_START) -> str:
    """The hand-written conclusion kept from ``previous`` (the old report), or the placeholder; ``start``: the
    marker line it follows (each part of the report has its own)."""
    text = CONCLUSION_PLACEHOLDER
    if previous and start in previous and CONCLUSION_END in previous.split(start, 1)[-1]:
        text = previous.split(start, 1)[1].split(CONCLUSION_END, 1)[0].strip()
    return f"{heading}# Conclusion\n\n{start}\n{text}\n{CONCLUSION_END}"


CPU_SECTION = "The CPU study"
CPU_CONCLUSION_START = CONCLUSION_START.replace("conclusion:", "conclusion of the CPU schedule:")


def cpu_part(ctx: Context, previous: str | None) -> str:
    """The report of the CPU grid (``experiments/ablation_cpu.json``): its own settings, experiments, curves,
    probability of improvement, controls, generalization controls, transfer, attention weights, missing runs and
    conclusion, under one ``##`` section."""
    figure = plot_improvement(ctx)
    return "\n\n".join([
        f"## {CPU_SECTION}\n\nIts own configuration, not pooled with the GPU grid above: {ctx.grid.description}",
        settings_section(ctx),
        "\n\n".join(part for t in ctx.grid.task_names for part in (task_section(ctx, t), seeds_section(ctx, t)) if part),
        f"{ctx.heading}# Probability of improvement over E0\n\n"
        + (f"![probability of improvement, CPU schedule]({figure.name})" if figure else "No pair with E0 has results yet."),
        controls_section(ctx),
        generalization_section(ctx),
        transfer_section(ctx),
        attention_section(ctx),
        missing_section(ctx),
        conclusion(previous, ctx.heading, CPU_CONCLUSION_START),
    ])  # fmt: skip


def build(
    results_dir: Path,
    grid: ablation.Grid,
    reps: int = 2000,
    seed: int = 0,
    cpu: tuple[Path, ablation.Grid] | None = None,
) -> Path:
    """Writes ``results_dir/REPORT.md`` and its PNG figures from the result files; returns the report's path.

    ``cpu``: the results folder and grid of the study at the CPU schedule, reported in its own section after the
    GPU grid's. Figures of an earlier build are removed first, so none outlives its run.
    """
    folder = Path(results_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / REPORT
    previous = path.read_text() if path.is_file() else None
    for old in folder.glob("*.png"):
        old.unlink()
    ctx = Context(grid, load_runs(folder), folder, reps, seed)
    figure = plot_improvement(ctx)
    sections = [
        "# E0-E3 ablation report\n\n"
        f"Generated by `python -m {PROG}` from the files under this folder (no hand edits outside the "
        f"conclusion). Statistics over seeds: rliable, {reps} stratified-bootstrap resamples (seed {seed}), "
        f"95% percentile intervals; final success is the eval success at the last epoch (IQM over seeds); "
        f"epochs and env steps to 90% are where the seed-mean eval success first reaches {TARGET}.\n\n"
        f"Grid: {grid.description}",
        settings_section(ctx),
        "## Main experiments\n\n" + "\n\n".join(task_section(ctx, t) for t in grid.task_names),
        aggregate_section(ctx),
        "## Probability of improvement over E0\n\n"
        + (f"![probability of improvement]({figure.name})" if figure else "No pair with E0 has results yet."),
        controls_section(ctx),
        baselines_section(ctx),
        generalization_section(ctx),
        transfer_section(ctx),
        attention_section(ctx),
        missing_section(ctx),
        conclusion(previous),
    ]
    if cpu is not None:
        cpu_dir, cpu_grid = cpu
        sections.append(cpu_part(Context(cpu_grid, load_runs(cpu_dir), folder, reps, seed, heading="##",
                                         prefix="cpu_"), previous))  # fmt: skip
    path.write_text("\n\n".join(sections) + "\n")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command; returns 0, or 2 for a bad grid file."""
    p = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    p.add_argument("--results-dir", default=str(ablation.RESULTS), help="the ablation's results (default: %(default)s)")
    p.add_argument("--grid", default=str(ablation.GRID), help="the grid file (default: %(default)s)")
    p.add_argument("--cpu-grid", default=str(ablation.CPU_GRID),
                   help="the grid file of the CPU schedule's study, reported in its own section (default: %(default)s)")
    p.add_argument("--cpu-results-dir", default=str(ablation.RESULTS.parent / ablation.CPU_GRID.stem),
                   help="its results (default: %(default)s)")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default: %(default)s)")
    args = p.parse_args(argv)
    try:
        grid = ablation.load_grid(Path(args.grid))
        cpu_grid = ablation.load_grid(Path(args.cpu_grid))
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    cpu = (Path(args.cpu_results_dir), cpu_grid)
    print(f"{PROG}: wrote {build(Path(args.results_dir), grid, args.reps, args.seed, cpu)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
