"""Rebuilds the measured figures of README.md and docs/ from the committed result files.

    python -m experiments.docs            # rewrites every generated block (make docs)
    python -m experiments.docs --check    # exit status 1, naming the files, where a block is out of date

Every table of measured figures in ``README.md`` and ``docs/*.md`` stands between
two marker lines,

    <!-- begin generated: NAME (python -m experiments.docs) -->
    <!-- end generated: NAME -->

and is built here from the files under ``experiments/results/`` alone (``BLOCKS``
maps each NAME to its builder); the text around the markers is written by hand
and quotes no measured figure. A table is built from whatever files of its
benchmark exist, so a new file (``bench_envs_<card>.json`` from another GPU, say)
adds its rows, each labelled with the device its file names. A file (or a JSONL
row) with an ``earlier_model`` entry was measured on an earlier Fetch model: its
rows say ``earlier`` in the ``model`` column and the entry is quoted under the
table. Files of a ``--small`` run (a benchmark script's CPU check) are left out.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import statistics
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from experiments import test_times
from phes_jax import config as cfg
from phes_jax import networks
from phes_jax.report import SUCCESS, TARGET, host_label, markdown_table

PROG = "experiments.docs"
ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path("experiments") / "results"
BEGIN = "<!-- begin generated: {name} (python -m experiments.docs) -->"
END = "<!-- end generated: {name} -->"
BLOCK = re.compile(
    r"<!-- begin generated: (?P<name>[\w-]+) \(python -m experiments\.docs\) -->\n.*?<!-- end generated: (?P=name) -->",
    re.DOTALL,
)
EARLIER = "earlier_model"
TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")


class DocsError(ValueError):
    """A doc names a block that does not exist, or a marker has no partner."""


@dataclasses.dataclass(frozen=True)
class Record:
    """One result: a JSON file, or one row of a JSONL file.

    Attributes:
      file: its file name, relative to the results folder.
      data: the parsed object.
    """

    file: str
    data: dict[str, Any]

    @property
    def device(self) -> str:
        """The device the record names (``device_kind`` or ``device``)."""
        return str(self.data.get("device_kind") or self.data.get("device") or "-")

    @property
    def model(self) -> str:
        """``earlier`` for a record measured on an earlier Fetch model, else ``current``."""
        return "earlier" if EARLIER in self.data else "current"

    def physics(self, row: dict[str, Any] | None = None) -> str:
        """The physics implementation of ``row`` (or of the record), ``-`` where none applies."""
        return str((row or {}).get("physics") or self.data.get("physics") or "-")


@dataclasses.dataclass(frozen=True)
class Context:
    """What a block builder reads: the repository, its results folder and the doc being written.

    Attributes:
      root: the repository root.
      results: the results folder.
      doc: the doc the block goes into (links are relative to its folder).
    """

    root: Path
    results: Path
    doc: Path

    def records(self, pattern: str) -> list[Record]:
        """Every record of the results files matching ``pattern``, by file name; ``--small`` runs left out."""
        found = []
        for path in sorted(self.results.glob(pattern)):
            rows = path.read_text().splitlines() if path.suffix == ".jsonl" else [path.read_text()]
            found += [Record(path.relative_to(self.results).as_posix(), json.loads(r)) for r in rows if r.strip()]
        return [r for r in found if not r.data.get("small")]

    def link(self, path: Path) -> str:
        """``path`` relative to the doc's folder, as a Markdown link target."""
        return Path(os.path.relpath(path, self.doc.parent)).as_posix()


# ---------------------------------------------------------------- formatting


def num(x: float | None, digits: int = 0) -> str:
    """``x`` with thousands separators and ``digits`` decimals; ``-`` for None."""
    return "-" if x is None else f"{x:,.{digits}f}"


def pct(x: float | None) -> str:
    """``x`` as a whole percentage; ``-`` for None."""
    return "-" if x is None else f"{x:.0%}"


def joined(values: Iterable[float], digits: int) -> str:
    """``values`` with ``digits`` decimals, separated by `` / ``."""
    return " / ".join(num(v, digits) for v in values)


def seed_list(seeds: Iterable[int]) -> str:
    """``seeds 0-2`` for consecutive seeds, else ``seeds 0, 3``; ``seed 0`` for one."""
    s = sorted(seeds)
    if len(s) == 1:
        return f"seed {s[0]}"
    return f"seeds {s[0]}-{s[-1]}" if s == list(range(s[0], s[-1] + 1)) else f"seeds {', '.join(map(str, s))}"


def span(values: Sequence[float], digits: int) -> str:
    """``min-max`` of ``values`` (one value alone if they are equal at ``digits`` decimals)."""
    low, high = num(min(values), digits), num(max(values), digits)
    return low if low == high else f"{low}-{high}"


def settings(overrides: dict[str, Any]) -> str:
    """Physics overrides but the implementation (its own column) as ``key=value`` text; ``default`` if none."""
    text = ", ".join(f"{k}={v}" for k, v in overrides.items() if k != "impl")
    return text or "default"


def tabled(
    ctx: Context, header: Sequence[str], rows: Sequence[tuple[Record, list[str]]], empty: str, files: bool = True
) -> str:
    """A table of ``(record, cells)`` rows, each ending with a link to its record's file; ``empty`` without rows.

    Where a row's record was measured on an earlier Fetch model, a ``model`` column says which rows
    were, and each distinct ``earlier_model`` entry is quoted under the table with its files.
    ``files=False`` leaves out the file column (the notes still name the files).
    """
    if not rows:
        return empty
    earlier = any(r.model == "earlier" for r, _ in rows)
    header = [*header, *(["model"] if earlier else []), *(["file"] if files else [])]
    body = []
    for r, cells in rows:
        link = f"[`{r.file}`]({ctx.link(ctx.results / r.file)})"
        body.append([*cells, *([r.model] if earlier else []), *([link] if files else [])])
    notes: dict[str, list[str]] = {}
    for r, _ in rows:
        if EARLIER in r.data and r.file not in notes.setdefault(r.data[EARLIER], []):
            notes[r.data[EARLIER]].append(r.file)
    lines = [markdown_table(header, body)]
    lines += [f"*earlier* ({', '.join(f'`{n}`' for n in names)}): {note}." for note, names in notes.items()]
    return "\n\n".join(lines)


def none_yet(pattern: str, command: str) -> str:
    """The sentence of a block whose results files do not exist yet."""
    return f"No `{pattern}` in `experiments/results/` yet; `{command}` writes one."


def curve_figures(ctx: Context, paths: Sequence[Path]) -> list[str]:
    """The learning-curve figures ``paths`` (``[cpu_]curves_<task>.png``) side by side in one paragraph, each
    named by its task; no paragraph without figures."""
    images = [f"![{p.stem.split('curves_')[-1]}]({ctx.link(p)})" for p in paths]
    return [" ".join(images)] if images else []


def with_notes(table: str, notes: Iterable[str]) -> str:
    """``table`` followed by a paragraph per note."""
    return "\n\n".join([table, *notes])


# ---------------------------------------------------------------- env speed (bench_envs)


def env_sections(record: Record) -> list[tuple[str, dict[str, Any]]]:
    """``(physics, section)`` of a ``bench_envs`` record: one per implementation it timed.

    The record's layout is that of ``experiments.bench_envs`` (sections under ``impls``) or, in files
    written before it timed several implementations, one section at the top level.
    """
    if "impls" in record.data:
        return [(m.get("physics", f"mjx-{impl}"), m) for impl, m in record.data["impls"].items()]
    return [(record.physics(), record.data)]


def env_entries(ctx: Context, key: str) -> list[tuple[Record, str, str, Any]]:
    """``(record, physics, name, entry)`` for every entry of the ``key`` section (``tasks``, ``presets``,
    ``profile``) of every ``bench_envs`` record."""
    return [
        (r, physics, name, entry)
        for r in ctx.records("bench_envs*.json")
        for physics, section in env_sections(r)
        for name, entry in section.get(key, {}).items()
    ]


def env_speed(ctx: Context) -> str:
    """Env steps/s of every task and batch size timed by ``experiments.bench_envs``."""
    rows = [
        (r, [r.device, physics, spec, num(t["batch"]), num(t["steps_per_s"]), num(t["compile_s"], 1)])
        for r, physics, spec, timings in env_entries(ctx, "tasks")
        for t in timings
    ]
    header = ["device", "physics", "task", "envs", "env steps/s", "compile s"]
    return tabled(ctx, header, rows, none_yet("bench_envs_*.json", "python -m experiments.bench_envs"))


def env_presets(ctx: Context) -> str:
    """FetchPush env steps/s under the physics presets, with the fidelity check where it was run."""
    rows = []
    for r, physics, name, entry in env_entries(ctx, "presets"):
        speed, fid = entry.get("speed", entry), entry.get("fidelity")  # earlier files: the timing at the top
        passes = "-" if fid is None else ("yes" if fid["passes"] else "no")
        cells = [r.device, physics, name, settings(entry["overrides"]), num(speed["batch"]), num(speed["steps_per_s"])]
        rows.append((r, [*cells, passes]))
    header = ["device", "physics", "preset", "overrides", "envs", "env steps/s", "fidelity bounds hold"]
    return tabled(ctx, header, rows, none_yet("bench_envs_*.json", "python -m experiments.bench_envs --presets"))


def env_profile(ctx: Context) -> str:
    """Milliseconds of each stage of a FetchPush substep, each stage jitted alone (``bench_envs --profile``)."""
    rows = [
        (r, [r.device, physics, name, num(p["batch"]), stage, num(ms, 2), pct(p["share"][stage])])
        for r, physics, name, p in env_entries(ctx, "profile")
        for stage, ms in p["ms"].items()
    ]
    header = ["device", "physics", "preset", "envs", "stage", "ms", "share"]
    return tabled(ctx, header, rows, none_yet("bench_envs_*.json", "python -m experiments.bench_envs --profile"))


def step_profile(ctx: Context, scopes: int = 4) -> str:
    """MJX-Warp's env step through XLA and on MuJoCo Warp alone, its counts and largest scopes (``profile_step``)."""
    rows = []
    for r in ctx.records("profile_step*.json"):
        for p in r.data["profiles"]:
            c, trace = p["trace"]["counts"], p["trace"]["scopes"]
            leaves = [k for k in trace if not any(o.startswith(k + "/") for o in trace)]
            largest = sorted(leaves, key=lambda k: -trace[k]["ms"])[:scopes]
            busy = p.get("kernels", {}).get("busy_share_of_raw")
            rows.append((r, [
                r.device, p["task"], num(p["batch"]), num(p["env"]["steps_per_s"]), num(p["raw"]["steps_per_s"]),
                num(p["raw_over_env"], 2), num(p["trace"]["ms_per_env_step"], 2), "-" if busy is None else pct(busy),
                num(c["contacts_per_world"]["mean"], 1), num(c["rows_per_world"]["mean"], 1),
                f"{num(c['solver_iterations']['mean'], 1)} / {num(c['solver_iterations']['max'])}",
                pct(c["at_iteration_limit"]),
                ", ".join(f"{k.rsplit('/', 1)[-1]} {pct(trace[k]['share'])}" for k in largest),
            ]))  # fmt: skip
    header = ["device", "task", "envs", "env step env steps/s", "MuJoCo Warp alone env steps/s", "alone / env",
              "traced ms per env step", "kernels busy", "contacts per world", "rows per world",
              "solver iterations mean / max", "at the limit", "largest scopes (share of the traced step)"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("profile_step_*.json", "python -m experiments.profile_step"))


def cpu_text(run: dict[str, Any]) -> str:
    """The CPU an original-env timing ran on (``bench_original``'s ``cpu`` entry), in a few words."""
    cpu = run.get("cpu", {})
    return f"{cpu.get('model', '-')}, {cpu.get('cpu_count', '-')} cores"


def original_runs(ctx: Context) -> list[tuple[Record, dict[str, Any]]]:
    """Every timing of the original envs: ``bench_original`` runs and the ``original`` part of ``bench_envs``."""
    runs = [(r, run) for r in ctx.records("bench_original*.json") for run in r.data["runs"]]
    return runs + [(r, r.data["original"]) for r in ctx.records("bench_envs*.json") if "original" in r.data]


def original_speed(ctx: Context) -> str:
    """The original gymnasium-robotics envs' steps/s (MuJoCo C on the CPU), wherever they were timed."""
    runs = original_runs(ctx)
    rows = []
    for r, run in runs:
        for task in TASKS:
            if task in run:
                t = run[task]
                vector = f"{num(t['vector_sps'])} ({t['num_envs']} envs)" if t.get("vector_sps") else "-"
                rows.append((r, [cpu_text(run), task, num(t["single_core_sps"]), vector]))
    header = ["CPU", "task", "env steps/s, one core", "env steps/s, vector env"]
    command = "python -m experiments.bench_envs --original-python .venv-ref/bin/python"
    notes = dict.fromkeys(f"`{r.file}`: {r.data['note']}" for r, _ in runs if "note" in r.data)
    return with_notes(tabled(ctx, header, rows, none_yet("bench_original_*.json", command)), notes)


# ---------------------------------------------------------------- training (bench_train)


def no_train_rows(part: str, command: str) -> str:
    """The sentence of a ``bench_train`` block whose part no file has measured yet."""
    return f"No `experiments/results/bench_train_*.json` holds `{part}` rows yet; `{command}` measures them."


def train_rows(ctx: Context, part: str) -> list[tuple[Record, dict[str, Any]]]:
    """The rows of ``part`` (``sps``, ``seeds``, ``to90``, ``profile``) of every ``bench_train`` record."""
    return [(r, row) for r in ctx.records("bench_train*.json") for row in r.data.get(part, [])]


def train_sps(ctx: Context) -> str:
    """Whole-loop env steps/s of E0-E3 (``bench_train --parts sps``)."""
    rows = [
        (r, [r.device, r.physics(s), s["exp"], s["env"], num(s["num_envs"]),
             f"{s['cycles_per_epoch']} x {s['updates_per_cycle']} x {s['batch_size']:,}", num(s["sps"]),
             num(s["epoch_s_median"], 2), num(s["compile_s"], 1)])
        for r, s in train_rows(ctx, "sps")
    ]  # fmt: skip
    header = ["device", "physics", "exp", "task", "envs", "cycles x updates x batch", "env steps/s", "epoch s",
              "compile s"]  # fmt: skip
    return tabled(ctx, header, rows, no_train_rows("sps", "python -m experiments.bench_train --parts sps"))


def train_seeds(ctx: Context) -> str:
    """Epoch time of E0 with several vmapped seeds against one (``bench_train --parts seeds``)."""
    rows = [
        (r, [r.device, r.physics(s), s["env"], num(s["num_envs"]), str(s["seeds"]), num(s["epoch_s_median"], 2),
             num(s["time_ratio_vs_1_seed"], 2), num(s["sps_all_seeds"])])
        for r, s in train_rows(ctx, "seeds")
    ]  # fmt: skip
    header = ["device", "physics", "task", "envs", "seeds", "epoch s", "x one seed", "env steps/s, all seeds"]
    return tabled(ctx, header, rows, no_train_rows("seeds", "python -m experiments.bench_train --parts seeds"))


def train_to90(ctx: Context) -> str:
    """E0 trained to 90% eval success, one seed (``bench_train --parts to90``), and the figures drawn from it."""
    rows = []
    for r, t in train_rows(ctx, "to90"):
        success = t["eval_success_by_epoch"]
        if t["reached_epoch"]:
            reached = f"epoch {t['reached_epoch']} ({num(t['env_steps'])} env steps)"
        else:
            reached = f"not within {len(success)} epochs"
        rows.append((r, [
            r.device, r.physics(t), t["env"], num(t["num_envs"]), num(t["updates_per_cycle"]), reached,
            num(success[-1], 2) if success else "-", num(t["wall_s_without_compile"]), num(t["compile_s"]),
            num(t["wall_s_with_compile"]),
        ]))  # fmt: skip
    header = ["device", "physics", "task", "envs", "updates/cycle", "90% reached", "last eval success",
              "training s", "compile s", "total s"]  # fmt: skip
    table = tabled(ctx, header, rows, no_train_rows("to90", "python -m experiments.bench_train --parts to90"))
    figures = [f"![{p.name}]({ctx.link(p)})" for p in sorted(ctx.results.glob("to90_*.png"))] if rows else []
    return with_notes(table, figures)


def train_profile(ctx: Context) -> str:
    """Each stage's share of an epoch (``bench_train --parts profile``: what ``experiments.cost`` reads)."""
    found = train_rows(ctx, "profile")
    stages = list(dict.fromkeys(k for _, p in found for k in p["epoch_share"]))
    rows = [
        (r, [r.device, r.physics(p), p["exp"], p["env"], f"{p['num_envs']} x {p['seeds']}",
             num(p["epoch_s_median"], 2), *(pct(p["epoch_share"].get(s)) for s in stages), num(p["compile_s"], 1)])
        for r, p in found
    ]  # fmt: skip
    header = ["device", "physics", "exp", "task", "envs x seeds", "epoch s", *stages, "compile s"]
    return tabled(ctx, header, rows, no_train_rows("profile", "bash experiments/gpu_benchmarks.sh OUT profile"))


def whole_runs(ctx: Context) -> str:
    """Whole ``phes_jax.run`` commands timed from start to exit, compile included (``experiments.bench_run``)."""
    rows = []
    for r in ctx.records("bench_run_*.json"):
        d, summary = r.data, r.data["summary"]
        c, final = d["config"], summary["final"]["eval/success"]
        reach = summary["first_reaching_0.9"]["eval/success"]["epoch"]
        rows.append((r, [
            summary["device"], summary["physics"], c["env"], f"{c['num_envs']} x {c['seeds']}",
            f"{c['epochs']} x {c['cycles_per_epoch']} x {c['updates_per_cycle']}", num(summary["env_steps_per_seed"]),
            num(d["wall_s"]), num(summary["compile_s"], 1), num(final["mean"], 2), "-" if reach is None else str(reach),
            num(summary["sps_median"]), f"{d['cpu_count']} ({span(d['load_average_1_5_15_before'][:1], 1)})",
        ]))  # fmt: skip
    header = ["device", "physics", "task", "envs x seeds", "epochs x cycles x updates", "env steps per seed",
              "wall s", "compile s", "final eval success", "first 90% epoch", "env steps/s", "cores (load before)"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("bench_run_*.json", "python -m experiments.bench_run"))


# ---------------------------------------------------------------- replay, agent, compile, scaling


def replay_costs(ctx: Context) -> str:
    """PHES sampling and priority updates per gradient step against uniform HER and a DDPG update (``bench_replay``)."""
    rows = []
    for r in ctx.records("bench_replay*.json"):
        us = {(x["capacity"], x["batch"], x["name"]): x["us"] for x in r.data["results"]}
        per = {(t["capacity"], t["batch"], t["branching"], t["variant"]): t for t in r.data["targets"]}
        for capacity, batch, branching in dict.fromkeys((c, b, f) for c, b, f, _ in per):
            cells = [r.device, num(capacity), num(batch), num(us.get((capacity, batch, "her/sample")), 1),
                     num(us.get((capacity, batch, "ddpg/update")), 1), str(branching)]  # fmt: skip
            for variant in ("sample+update", "cycle"):
                t = per.get((capacity, batch, branching, variant))
                cells.append("-" if t is None else
                             f"{num(t['us'], 1)} ({pct(t['fraction_of_ddpg'])}, {num(t['ratio_to_uniform'], 2)}x)")
            rows.append((r, cells))
    header = ["device", "transitions", "batch", "uniform HER sample us", "DDPG update us", "tree fan-out",
              "PHES sample + priority update us (of DDPG, x uniform)",
              "PHES, a cycle's batches at once, us per step (of DDPG, x uniform)"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("bench_replay_*.json", "python -m experiments.bench_replay"))


def network_text(network: dict[str, Any]) -> str:
    """A network config in a few words: kind, widths, a pooling other than the mean (of a split kind: each half's)."""
    config = networks.NetworkConfig(**network)

    def text(c: networks.NetworkConfig) -> str:
        head = f"{c.layers} x {c.hidden}"
        if c.kind == "mlp":
            return f"mlp {head}"
        pooling = "" if c.pooling == "mean" else f", {c.pooling} pooling"
        return f"attention, embed {c.embed_dim}, {c.heads} heads{pooling}, head {head}"

    if config.kind not in networks.SPLIT_KINDS:
        return text(config)
    return "; ".join(f"{half} {text(config.half(half))}" for half in networks.HALVES)


def update_ms(r: Record) -> dict[tuple[str, int, str], float]:
    """``{(variant, batch, measure): ms per update}`` of a ``bench_agent`` record."""
    return {(x["variant"], x["batch"], x["measure"]): x["ms_per_update"] for x in r.data["results"]}


def agent_costs(ctx: Context) -> str:
    """Milliseconds per DDPG update of each network variant (``bench_agent``)."""
    rows = []
    for r in ctx.records("bench_agent*.json"):
        ms = update_ms(r)
        per_flop = r.data.get("per_flop_ratio_to_mlp", {})
        for (variant, batch, measure), value in ms.items():
            v, mlp = r.data["variants"][variant], ms.get(("mlp", batch, measure))
            ratio = per_flop.get(f"{variant}/{batch}/{measure}", 1.0 if variant == "mlp" and per_flop else None)
            rows.append((r, [
                r.device, variant, network_text(v["network"]), num(v["params"]["total"]), num(batch), measure,
                num(value, 3), num(value / mlp, 2) if mlp else "-", "-" if ratio is None else num(ratio, 2),
            ]))  # fmt: skip
    header = ["device", "variant", "network", "parameters", "batch", "measure", "ms per update", "x mlp",
              "time per FLOP x mlp"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("bench_agent_*.json", "python -m experiments.bench_agent"))


PROFILE_SHARE = 0.02  # modules under this share of an update's operation time are summed into one row


def agent_profile(ctx: Context) -> str:
    """Where each network variant's update spends its operation time (``experiments.profile_agent``), by module
    (the innermost module of a group, actor and critic together), one column per pass."""
    from experiments.profile_agent import STAGES as PROFILE_PASSES  # the passes its groups are named by

    rows = []
    for r in ctx.records("profile_agent*.json"):
        for variant, v in r.data["variants"].items():
            total = v["op_ms_per_update"]
            head = f"{variant} ({num(v['mflop_per_update'])} MFLOP)"
            by_module: dict[str, dict[str, float]] = {}
            for name, ms in v["ms_per_update_by_group"].items():
                stage, path = name.split(": ", 1)
                module = path.split("/")[-1]
                module = f"{module}: attention step, residual" if module.startswith("block_") else module
                by_module.setdefault(module, dict.fromkeys(PROFILE_PASSES, 0.0))[stage] += ms
            ordered = sorted(by_module.items(), key=lambda kv: -sum(kv[1].values()))
            rest = dict.fromkeys(PROFILE_PASSES, 0.0)
            for module, passes in ordered:
                if sum(passes.values()) < PROFILE_SHARE * total:
                    rest = {k: rest[k] + passes[k] for k in PROFILE_PASSES}
                    continue
                rows.append((r, [head, module, *(num(passes[k], 3) for k in PROFILE_PASSES),
                                 pct(sum(passes.values()) / total)]))  # fmt: skip
            rows.append((r, [head, f"the rest (modules under {pct(PROFILE_SHARE)} each)",
                             *(num(rest[k], 3) for k in PROFILE_PASSES), pct(sum(rest.values()) / total)]))  # fmt: skip
            rows.append((r, [head, "all operations (every thread)", *("" for _ in PROFILE_PASSES), num(total, 3)]))
    header = ["variant", "module", *(f"{k}, ms" for k in PROFILE_PASSES), "share"]
    return tabled(ctx, header, rows, none_yet("profile_agent_*.json", "python -m experiments.profile_agent"))


def test_runs(ctx: Context) -> str:
    """Each measured ``make test`` on a fresh clone (``experiments.test_times``): install, tests, outcome, host."""
    rows = [
        (r, [f"`{d['label']}`", f"`{d['commit'][:7]}`", host_label(d),
             " / ".join(f"{x:.1f}" for x in (d["load_average_1_5_15_before"][0], d["load_average_1_5_15_after"][0])),
             num(d["install_s"]), num(d["make_test_s"]), num(d["install_s"] + d["make_test_s"]), num(d["pytest_s"]),
             f"{d['test_count'] - d['failures'] - d['errors'] - d['skipped']} / {d['test_count']}"])
        for r in ctx.records("test_times_*.json")
        for d in [r.data]
    ]  # fmt: skip
    header = ["record", "commit", "host", "1-min load before / after", "install, s", "make test, s", "in all, s",
              "pytest's total, s", "passed / tests"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("test_times_*.json", f"python -m {test_times.PROG}"))


def test_files(ctx: Context) -> str:
    """Seconds per test file in each ``experiments.test_times`` record, split into compiling and child processes."""
    records = ctx.records("test_times_*.json")
    if not records:
        return none_yet("test_times_*.json", f"python -m {test_times.PROG}")
    files = [test_times.by_file(r.data["tests"]) for r in records]
    names = sorted(set().union(*files), key=lambda f: -files[0].get(f, {}).get("s", 0.0))
    totals = [{k: sum(f[n][k] for n in f) for k in ("tests", *test_times.COLUMNS[1:])} for f in files]
    rows = []
    for name, cells in [*((n, [f.get(n) for f in files]) for n in names), ("all tests", totals)]:
        row = [f"`{name}`" if name != "all tests" else name]
        for c in cells:
            row += ["-"] * 4 if c is None else [num(c["tests"]), *(num(c[k]) for k in test_times.COLUMNS[1:])]
        rows.append(row)
    header = ["file"]
    for r in records:
        label = r.data["label"]
        header += [f"{label}: tests", f"{label}: s", f"{label}: compiling, s", f"{label}: child CPU, s"]
    return markdown_table(header, rows)


def compile_split(ctx: Context) -> str:
    """The evaluation rollout's share of the epoch's compile (``experiments.compile_split``)."""
    rows = [
        (r, [r.device, r.physics(), d["exp"], d["env"], num(d["sizes"]["num_envs"]), num(d["epoch"]["lower_s"], 1),
             num(d["epoch"]["compile_s"], 1), num(d["evaluate"]["compile_s"], 1),
             pct(d["evaluate_share"]["compile_s"]), pct(d["evaluate_share"]["hlo_chars"])])
        for r in ctx.records("compile_split*.json")
        for d in [r.data]
    ]  # fmt: skip
    header = ["device", "physics", "exp", "task", "envs", "epoch lowering s", "epoch compile s",
              "evaluation compile s", "evaluation's share of the compile", "of the HLO"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("compile_split_*.json", "python -m experiments.compile_split"))


def render_costs(ctx: Context) -> str:
    """Milliseconds per frame of ``phes_jax.render``'s drawing and encoding, per style (``bench_render``)."""
    rows = [
        (r, [f"{d['host']['cpu']}, {d['host']['cpus']} CPUs", f"{d['mujoco_gl']}: {s['gl_renderer']}", s["style"],
             "x".join(map(str, d["size"])), num(s["frames"]), num(s["draw_ms_median"], 1),
             "-".join(num(q, 1) for q in s["draw_ms_quartiles"]), num(1e3 / s["draw_ms_median"], 1),
             num(s["encode_ms_per_frame"], 1), d["note"] or "-"])
        for r in ctx.records("bench_render*.json")
        for d in [r.data]
        for s in d["styles"]
    ]  # fmt: skip
    header = ["host", "OpenGL", "style", "size", "frames", "draw ms per frame (median)", "quartiles", "frames/s",
              "H.264 encode ms per frame", "meanwhile"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("bench_render_*.json", "python -m experiments.bench_render"))


def policy_precision(ctx: Context) -> str:
    """A policy's success on the original in float32 and float16, on the same episodes (``policy_precision``)."""
    rows = [
        (r, [e["folder"].removeprefix("experiments/results/"), e["region"], run["run"], str(e["epoch"]),
             num(run["episodes"]), f"{run['float32']:.3f}", f"{run['float16']:.3f}", f"{run['difference']:+.3f}",
             f"[{run['difference_ci95'][0]:+.3f}, {run['difference_ci95'][1]:+.3f}]",
             f"{run['lost']} / {run['gained']}", f"{run['mcnemar_p']:.2f}", f"{r.data['host']['cpu']}, {r.data['host']['cpus']} CPUs"])
        for r in ctx.records("policy_precision*.json")
        for e in r.data["entries"]
        for run in e["runs"]
    ]  # fmt: skip
    header = ["run folder", "goals", "run", "epoch", "episodes", "float32", "float16", "difference",
              "95% interval", "lost / gained", "McNemar p", "host"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("policy_precision_*.json", "python -m experiments.policy_precision"))


def scaling(ctx: Context) -> str:
    """Whole-loop env steps/s on 1, 2, 4, 8 devices (``experiments.bench_scaling``)."""
    rows = [
        (r, [f"{r.data['num_devices']} x {r.device}", part, s["exp"], s["env"], str(s["devices"]),
             f"{s['mesh']['runs']} x {s['mesh']['envs']}", num(s["sps"]), num(s["speedup"], 2),
             num(s["efficiency"], 2), num(s["compile_s"], 1)])
        for r in ctx.records("bench_scaling*.json")
        for part in ("runs", "envs")
        for s in r.data.get(part, [])
    ]  # fmt: skip
    header = ["host", "split", "exp", "task", "devices", "mesh runs x envs", "env steps/s", "speed-up", "efficiency",
              "compile s"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("bench_scaling_*.json", "python -m experiments.bench_scaling"))


# ---------------------------------------------------------------- fidelity


def fidelity_tasks(ctx: Context) -> list[tuple[Record, str, str, dict[str, Any]]]:
    """``(record, physics, task, entry)`` of every task of every ``experiments.fidelity`` record.

    ``physics`` names the implementation and the record's other overrides (``mjx-warp (puck=prism)``).
    """
    out = []
    for r in ctx.records("fidelity*.json"):
        overrides = settings(r.data.get("overrides", {}))
        for task, t in r.data["tasks"].items():
            out.append((r, t["physics"] if overrides == "default" else f"{t['physics']} ({overrides})", task, t))
    return out


def free_space(ctx: Context) -> str:
    """Free-space grip paths against the original's recording and MuJoCo C on the same MJCF."""
    rows = []
    for r, physics, task, t in fidelity_tasks(ctx):
        runs = {k: v for k, v in t["sequences_mm"].items() if k.startswith("free")}
        rows.append((r, [
            physics, task, num(t["initial_grip_mm"], 3), ", ".join(runs),
            joined((v["grip_max"] for v in runs.values()), 3),
            joined((v["grip_max_vs_mujoco_c"] for v in runs.values()), 3),
            joined((v["grip_max_mujoco_c"] for v in runs.values()), 3),
        ]))  # fmt: skip
    header = ["physics", "task", "initial grip mm", "runs", "grip path max mm vs the original",
              "vs MuJoCo C (same MJCF)", "MuJoCo C vs the original"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("fidelity_*.json", "python -m experiments.fidelity"))


def contact_runs(ctx: Context) -> str:
    """The scripted contact runs (push, grasp, strike): where the object ends, against the original."""
    rows = [
        (r, [physics, task, name, num(v["object_final"], 2),
             f"{num(v['object_moved'], 1)} ({num(v['object_moved_ref'], 1)})",
             f"{num(v['lift'], 1)} ({num(v['lift_ref'], 1)})", num(v["grip_max"], 3)])
        for r, physics, task, t in fidelity_tasks(ctx)
        for name, v in t["sequences_mm"].items()
        if not name.startswith("free")
    ]  # fmt: skip
    header = ["physics", "task", "run", "object ends mm from the original's", "object moved mm (original)",
              "rise mm (original)", "grip path max mm"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("fidelity_*.json", "python -m experiments.fidelity"))


def model_ablation(ctx: Context) -> str:
    """MuJoCo C replaying the original's recording on the original MJCF and its variants (``model_ablation``)."""
    used = ctx.records("model_ablation*.json")
    rows = []
    for r in used:
        for variant, tasks in r.data["rows"].items():
            every = [v for runs in tasks.values() for v in runs.values()]
            cells = [span(list(tasks[t].values()), 3) if t in tasks else "-" for t in TASKS]
            rows.append((r, [variant, *cells, span(every, 3)]))
    table = tabled(ctx, ["MJCF", *TASKS, "every run"], rows,
                   none_yet("model_ablation_*.json", "python -m experiments.model_ablation"))  # fmt: skip
    about = [f"`{r.file}`: {r.data['metric']}, {r.data['engine']}, replaying a recording made on MuJoCo "
             f"{r.data['recorded_on']['mujoco']}." for r in used]  # fmt: skip
    return with_notes(table, about)


def iterations(ctx: Context) -> str:
    """Fidelity under solver iterations and other physics settings (``experiments.fidelity_iterations``)."""
    rows = []
    for r in ctx.records("fidelity_iterations*.jsonl"):
        d, runs = r.data, r.data["sequences_mm"]
        contact = {k: v for k, v in runs.items() if "object_final_mm" in v and not k.startswith("free")}
        rows.append((r, [
            d["task"], r.physics(), f"{d['iterations']} / {d['ls_iterations']}", settings(d.get("overrides", {})),
            ", ".join(runs), joined((v["grip_max_mm"] for v in runs.values()), 2),
            ", ".join(f"{k} {num(v['object_final_mm'], 1)}" for k, v in contact.items()) or "-",
            num(max(v.get("lift_mm", 0.0) for v in runs.values()), 1),
        ]))  # fmt: skip
    header = ["task", "physics", "iterations / line search", "other settings", "runs", "grip path max mm",
              "object ends mm from the original's", "largest object rise mm"]  # fmt: skip
    command = "python -m experiments.fidelity_iterations"
    return tabled(ctx, header, rows, none_yet("fidelity_iterations_*.jsonl", command))


def stability(ctx: Context) -> str:
    """Random-action episodes at scale: resets by the divergence guard, dropped contacts, the object and fingers."""
    rows = []
    for r in ctx.records("stability*.json"):
        for task, e in r.data["tasks"].items():
            z = e.get("object_z_min_over_table")
            rows.append((r, [
                r.device, e["physics"], task, num(e["episodes"]), num(e["batch"]), num(e["diverged"]),
                num(e["nonfinite"]), num(e["overflow"]), "-" if z is None else num(z, 4),
                f"{num(e['finger_min'] * 1e3, 1)} to {num(e['finger_max'] * 1e3, 1)}",
                "yes" if e["through_table"] else "no",
            ]))  # fmt: skip
    header = ["device", "physics", "task", "episodes", "envs per batch", "steps reset by the guard",
              "non-finite steps", "steps with dropped contacts", "lowest object z over the table m", "fingers mm",
              "object through the table"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("stability_*.json", "python -m experiments.stability"))


def interval(stat: dict[str, Any], digits: int) -> str:
    """``value [low, high]`` of a ``scripted_transfer.summary`` statistic."""
    low, high = stat["95"]
    return f"{num(stat['value'], digits)} [{num(low, digits)}, {num(high, digits)}]"


def scripted_transfer(ctx: Context) -> str:
    """Hand-written controllers on MJX and on the original: success, heading spread and final distance with
    their 95% intervals, the interval of the difference in success, and how far the object turned."""
    rows = []
    for r in ctx.records("scripted_transfer*.json"):
        for task, t in r.data["tasks"].items():
            low, high = t["original_minus_mjx_95"]
            yaw = t.get("final_abs_yaw")
            turn = "-" if yaw is None else " / ".join(
                f"{num(yaw[side]['mean'], 2)}, {num(yaw[side]['p90'], 2)}, {pct(yaw[side]['over_0.3'])}"
                for side in ("mjx", "original"))  # fmt: skip
            stats = [
                "-" if k not in t["mjx"] else f"{interval(t['mjx'][k], d)} / {interval(t['original'][k], d)}"
                for k, d in (("success", 3), ("heading_spread", 1), ("final_distance", 3))
            ]
            outside = [k.replace("_", " ") for k, inside in t["within_original_95"].items() if not inside]
            rows.append((r, [
                task, t["physics"], num(r.data["episodes"]), *stats, f"[{num(low, 3)}, {num(high, 3)}]",
                ", ".join(outside) or "none", turn,
            ]))  # fmt: skip
    header = ["task", "physics", "episodes", "success (MJX / original)", "heading spread deg (MJX / original)",
              "median final distance m (MJX / original)", "original - MJX success, 95% interval",
              "MJX outside the original's interval", "object's final yaw rad: mean, p90, over 0.3 rad (MJX / original)"]  # fmt: skip
    return tabled(ctx, header, rows, none_yet("scripted_transfer_*.json", "python -m experiments.scripted_transfer"))


def strike_family(ctx: Context) -> str:
    """The FetchSlide strike family (``experiments.strike_family``) on this project's physics against the
    original, strike by strike, from the same starts."""
    used = ctx.records("strike_family_*.json")
    rows = []
    for r in used:
        for name, t in r.data["strikes"].items() if r.data["impl"] != "original" else ():
            s, paired, (low, high) = t["strike"], t["paired"], t["original_minus_mjx_95"]
            rows.append((r, [
                r.physics(), name,
                f"{num(s['gain'], 1)} / {num(s['aim'], 1)} / {num(s['offset'] * 1e3, 0)} / {num(s['height'] * 1e3, 1)}",
                f"{interval(t['mjx']['success'], 3)} / {interval(t['original']['success'], 3)}",
                f"[{num(low, 3)}, {num(high, 3)}]",
                f"{interval(t['mjx']['final_distance'], 3)} / {interval(t['original']['final_distance'], 3)}",
                num(t["median_difference_mm"], 1), num(t["ks"]["p"], 2),
                f"{num(t['landing_mm']['median'], 1)} / {num(t['landing_mm']['p90'], 1)}", num(paired["travel_mm"], 1),
                f"{num(paired['heading_deg'], 2)} / {num(paired['heading_p90_deg'], 2)}",
                ", ".join(k for k, inside in t["within"].items() if not inside) or "none",
            ]))  # fmt: skip
    header = ["physics", "strike", "gain / aim / offset mm / height mm", "success (physics / original)",
              "original - physics success, 95% interval", "median final distance m (physics / original)",
              "difference of the medians mm", "KS p (final distances)", "lands mm from the original's: median / p90",
              "slides further than the original mm (median)", "heading difference deg: median / p90",
              "outside (success interval, median within 5 mm)"]  # fmt: skip
    notes = [
        f"`{r.file}`: the original's episodes ({', '.join(f'{k} {v}' for k, v in r.data['versions'].items())}), "
        f"{num(r.data['episodes'])} a strike from reset seeds {r.data['first_seed']}-"
        f"{r.data['first_seed'] + r.data['episodes'] - 1}; each physics' file plays as many from the same starts."
        for r in used if r.data["impl"] == "original"
    ]  # fmt: skip
    table = tabled(ctx, header, rows, none_yet("strike_family_*.json", "python -m experiments.strike_family"))
    return with_notes(table, notes)


def signed_span(values: Sequence[float], digits: int) -> str:
    """``min to max`` of ``values``, which may be negative (one value alone if they are equal at ``digits``)."""
    low, high = num(min(values), digits), num(max(values), digits)
    return low if low == high else f"{low} to {high}"


def strike_ablation(ctx: Context) -> str:
    """The strike family on the original's MJCF moved part by part towards this project's
    (``experiments.strike_ablation``): each row's figures, min-max over the strikes."""
    used = ctx.records("strike_ablation*.json")
    rows = []
    for r in used:
        for label, row in r.data["rows"].items():
            s = list(row["strikes"].values())
            inside = [sum(x["within"][k] for x in s) for k in ("success", "median")]
            rows.append((r, [
                label, num(row["recorded_strike_mm"], 1),
                span([x["from_first_row"]["landing_mm"]["median"] for x in s], 1),
                span([x["landing_mm"]["median"] for x in s], 1), signed_span([x["paired"]["travel_mm"] for x in s], 1),
                span([x["paired"]["heading_deg"] for x in s], 2),
                signed_span([x["median_difference_mm"] for x in s], 1),
                f"{inside[0]} / {inside[1]} of {len(s)}",
            ]))  # fmt: skip
    header = ["MJCF", "recorded strike: puck ends mm from the recording's", "lands mm from the first row's (median)",
              "lands mm from the original's (median)", "slides further than the original mm (median)",
              "heading difference from the original deg (median)", "median final distance minus the original's mm",
              "strikes inside the original's success interval / with the median within 5 mm"]  # fmt: skip
    notes = [
        f"`{r.file}`: {r.data['engine']}, {num(r.data['episodes'])} episodes a strike from reset seeds "
        f"{r.data['first_seed']}-{r.data['first_seed'] + r.data['episodes'] - 1}; the original: MuJoCo "
        f"{r.data['original_versions']['mujoco']}. Of the options and the finger, puck and table geoms' "
        "attributes, the first row's compiled model and this project's differ in "
        + ("; ".join(f"`{k}` ({v[0]} / {v[1]})" for k, v in r.data["differences"].items()) or "none") + "."
        for r in used
    ]  # fmt: skip
    table = tabled(ctx, header, rows, none_yet("strike_ablation_*.json", "python -m experiments.strike_ablation"))
    return with_notes(table, notes)


def policy_transfer(ctx: Context) -> str:
    """Trained policies played on MJX and on the original (``phes_jax.evaluate``'s ``transfer.json``)."""
    used = ctx.records("transfer_*.json")
    rows = [
        (r, [d["env"], str(d["epoch"]), str(len(d["runs"])), num(d["episodes"]), d["mjx"]["physics"],
             num(d["mjx"]["mean"], 2), d["gymnasium"]["env_id"], num(d["gymnasium"]["mean"], 2)])
        for r in used
        for d in [r.data]
    ]  # fmt: skip
    header = ["task", "epoch", "runs", "episodes per run", "physics", "success on MJX", "original", "success there"]
    trained = [f"`{r.file}`: trained by {r.data['trained_by']}." for r in used if "trained_by" in r.data]
    table = tabled(ctx, header, rows, none_yet("transfer_*.json", "python -m phes_jax.evaluate RUN"))
    return with_notes(table, trained)


def cpu_schedule(ctx: Context) -> str:
    """The CPU schedule sweep: wall clock and env steps to 90% per experiment and schedule (``experiments.cpu_schedule``)."""
    from experiments import cpu_schedule as sweep  # its table

    rows = []
    for r in ctx.records("cpu_schedule_*.json"):
        note = (f"`{r.file}`: {r.data['task']}, {r.data['cpu_count']} CPU cores (`load at start / end`: the 1-minute load "
                f"average as the run started and as it ended); each run played afterwards for "
                f"{r.data['rows'][0]['played_episodes']} episodes on both envs.")  # fmt: skip
        rows.append(with_notes(sweep.table(r.data["rows"]), [note]))
    return "\n\n".join(rows) or none_yet("cpu_schedule_*.json", "python -m experiments.cpu_schedule")


def peer_runs(ctx: Context) -> dict[tuple[str, str], list[Record]]:
    """The peers' runs (``experiments/peers/sb3_her.py``) by ``(library and algorithm, task)``."""
    found: dict[tuple[str, str], list[Record]] = {}
    for r in ctx.records("peers/*.json"):
        name = f"{r.data['library'].split(',')[0]} {r.data['algo'].upper()} + HER"
        found.setdefault((name, r.data["env"].split("-")[0]), []).append(r)
    return found


def busy(record: dict[str, Any], cores: int) -> bool:
    """Whether a run shared the machine: a 1-minute load average of twice the cores or more as it ended."""
    return record["load_average_1_5_15_after"][0] >= 2 * cores


def to_target(
    walls: Sequence[float | None], steps: Sequence[Any], best: Sequence[tuple[float, float]], shared: Sequence[bool]
) -> list[str]:
    """Cells of runs to 90%: the median wall clock over the seeds (``-`` where half or more did not reach it), each
    seed's (or, for one that did not reach it, its last wall clock and best success: ``best``) and env steps; a
    wall clock measured while other jobs ran (``shared``) is marked ``*``, and so is a median over such runs."""
    median = statistics.median(math.inf if w is None else w for w in walls)  # a run that never reached it: last
    each = " / ".join((f"not in {num(end)} (best {b:.2f})" if w is None else num(w)) + "*" * s
                      for w, (end, b), s in zip(walls, best, shared))  # fmt: skip
    return [num(median if math.isfinite(median) else None) + "*" * (any(shared) and math.isfinite(median)), each,
            " / ".join("-" if w is None else num(n) for w, n in zip(walls, steps))]  # fmt: skip


def peers(ctx: Context, files: bool = True) -> str:
    """The project against Stable-Baselines3 on the same CPU: wall clock from process start to the first
    evaluation at 90% success, FetchReach and FetchPush; ``files=False``: without the file column."""
    from experiments import cpu_schedule as sweep  # which evaluations a row's target counts

    rows: list[tuple[str, Record, list[str]]] = []
    shared: list[bool] = []  # each run's busy(): whether the table needs its note
    for r in ctx.records("cpu_schedule_*.json"):
        by_point: dict[tuple[str, str, int, float, int], list[dict[str, Any]]] = {}
        for row in r.data["rows"]:
            rule = (row["target"], sweep.sustain_of(row))
            by_point.setdefault((sweep.method(row), row["point"], row["capacity"], *rule), []).append(row)
        # the short table (files=False) keeps, of a point measured with several stopping rules, the strictest
        # (the highest target, then the longest mean)
        strictest: dict[tuple[str, str, int], tuple[float, int]] = {}
        for (exp, point, capacity, target, sustain), runs in by_point.items():
            if len(runs) >= 3:
                strictest[exp, point, capacity] = max((target, sustain), strictest.get((exp, point, capacity), (0, 0)))
        for (exp, point, capacity, target, sustain), runs in by_point.items():
            at = f" at {pct(target)}" if target != TARGET else ""
            if len(runs) >= 3 and (files or (target, sustain) == strictest[exp, point, capacity]):
                busy_runs = [busy(x, r.data["cpu_count"]) for x in runs]
                shared += busy_runs
                cells = to_target([x["wall_to_target_s"] for x in runs], [x["env_steps"] for x in runs],
                                  [(x["wall_s"], max(c["success"] for c in x["curve"])) for x in runs], busy_runs)  # fmt: skip
                buffer = f"buffer {capacity:.0e}".replace("+0", "")
                if files:
                    what = f"phes_jax {exp} ({runs[0]['physics']}), {point}, {buffer}"
                    what += f", mean of last {sustain} evals{at}" if sustain > 1 else (f", first eval{at}" if at else "")
                    what += f", {seed_list(x['seed'] for x in runs)}"
                else:  # the README's short table: the experiment, schedule and stopping rule only
                    what = f"phes_jax {exp.split()[0]}, {point}, {buffer}"
                    what += f", mean of {sustain}{at}" if sustain > 1 else (f", first{at}" if at else "")
                rows.append((r.data["task"], r, [r.data["task"], what, *cells]))
    for (name, task), records in sorted(peer_runs(ctx).items()):
        d = [x.data for x in records]
        busy_runs = [busy(x, x["cpu_count"]) for x in d]
        shared += busy_runs
        cells = to_target([x["wall_to_target_s"] for x in d], [x.get("env_steps_to_target") for x in d],
                          [(x["evaluations"][-1]["wall_s"], max(e["success"] for e in x["evaluations"])) for x in d],
                          busy_runs)  # fmt: skip
        rows.append((task, records[0], [task, f"{name}, {seed_list(x['seed'] for x in d)}", *cells]))
    rows.sort(key=lambda row: TASKS.index(row[0]))
    header = ["task", "run", "median wall clock to 90% (s)", "each seed (s)", "env steps to 90%"]
    table = tabled(ctx, header, [(r, cells) for _, r, cells in rows], none_yet("peers/*.json", "make peers"), files)
    if files and any(shared):
        table += ("\n\n`*`: measured while other jobs shared the machine (a 1-minute load average of twice the cores or "
                  "more as it ended): its env steps hold, its wall clock is longer than on a quiet machine.")  # fmt: skip
    return table


def ablation_cpu(ctx: Context) -> str:
    """The CPU schedule's study: final success per experiment (IQM over its one-seed runs) and its curves."""
    from experiments import ablation, report  # the report's statistics (rliable)

    folder = ctx.results / ablation.CPU_GRID.stem
    grid = ablation.load_grid(ablation.CPU_GRID)
    runs = report.load_runs(folder)
    report_link = ctx.link(ctx.results / "ablation" / report.REPORT)
    table = []
    for task in grid.task_names:
        cells = [task]
        for exp in grid.experiments:
            r = runs.get((task, exp))
            if r is None:
                cells.append("not run")
                continue
            n = r.summary["seeds"]
            cells.append(f"{report.iqm(r.final(SUCCESS), 2000, 0)} ({n} seed{'s' * (n != 1)})")
        table.append(cells)
    figures = curve_figures(ctx, sorted((ctx.results / "ablation").glob("cpu_curves_*.png")))
    text = (
        f"The same study on a CPU at its own schedules (`experiments/ablation_cpu.json`, {grid.seeds} seeds): final "
        f"eval success, IQM over seeds [95% bootstrap CI]; [report]({report_link}), section \"{report.CPU_SECTION}\"."
    )
    return with_notes(text, [markdown_table(["task", *grid.experiments], table), *figures])


# ---------------------------------------------------------------- README


def headline(ctx: Context) -> str:
    """The README's few speed figures, one row per device and physics they were measured on.

    A figure measured on the current Fetch model replaces those of earlier models.
    """
    rows: list[tuple[Record, list[str]]] = []
    best: dict[tuple, tuple[float, int, Record]] = {}
    for r, physics, spec, timings in env_entries(ctx, "tasks"):
        for t in timings if spec == "FetchPush" and r.device != "cpu" else []:  # the CPU's: in BENCHMARKS.md
            key = (r.device, physics, r.model)
            if key not in best or t["steps_per_s"] > best[key][0]:
                best[key] = (t["steps_per_s"], t["batch"], r)
    for (device, physics, _), (sps, batch, r) in best.items():
        what = "FetchPush env steps/s, the best of the env counts timed"
        rows.append((r, [what, f"{num(sps)} at {num(batch)} envs", device, physics]))
    fastest: dict[tuple, tuple[dict[str, Any], Record]] = {}
    for r, t in train_rows(ctx, "to90"):
        key = (r.device, r.physics(t), r.model)
        if t["env"] == "FetchPush" and t["reached_epoch"] and (
            key not in fastest or t["wall_s_without_compile"] < fastest[key][0]["wall_s_without_compile"]
        ):
            fastest[key] = (t, r)
    for (device, physics, _), (t, r) in fastest.items():
        figure = f"{num(t['wall_s_without_compile'])} s of training + {num(t['compile_s'])} s compile"
        rows.append((r, ["E0 learns FetchPush to 90% eval success, one seed", f"{figure} ({t['num_envs']} envs)",
                         device, physics]))  # fmt: skip
    by_physics: dict[tuple[str, str], list[Record]] = {}
    for r in ctx.records("bench_run_FetchReach_*.json"):
        cpu = cfg.load_preset(cfg.CPU_PRESET)
        if all(cpu[k] == v for k, v in r.data["config"].items() if k in cpu) and r.data["summary"]["device"] == "cpu":
            by_physics.setdefault((f"{r.data['cpu_count']} CPU cores", r.data["summary"]["physics"]), []).append(r)
    for (device, physics), found in by_physics.items():
        wall = [r.data["wall_s"] for r in found]
        final = [r.data["summary"]["final"]["eval/success"]["mean"] for r in found]
        figure = f"{span(wall, 0)} s, compile included; final eval success {span(final, 2)} ({len(found)} seeds)"
        rows.append((found[0], ["`make run` without a GPU: E0 on FetchReach, the CPU default", figure, device, physics]))
    wanted = (1_000_000, 4096, cfg.load_preset("E1")["replay"]["tree_branching"], "sample+update")
    for r in ctx.records("bench_replay*.json"):
        for t in r.data["targets"]:
            if (t["capacity"], t["batch"], t["branching"], t["variant"]) == wanted:
                figure = f"{num(t['us'], 1)} us, {pct(t['fraction_of_ddpg'])} of a DDPG update"
                what = "PHES sample + priority update per gradient step (1e6 transitions, batch 4096)"
                rows.append((r, [what, figure, r.device, "-"]))
    for r in ctx.records("bench_agent*.json"):
        pair = [update_ms(r).get((v, 4096, "full")) for v in ("mlp", "attn_matched")]
        if None not in pair:
            what = "DDPG update, batch 4096: MLP / size-matched cross-attention"
            rows.append((r, [what, f"{joined(pair, 2)} ms", r.device, "-"]))
    by_cpu: dict[tuple[str, str], tuple[Record, list[float]]] = {}
    for r, run in original_runs(ctx):
        if "FetchPush" in run:
            by_cpu.setdefault((r.file, cpu_text(run)), (r, []))[1].append(run["FetchPush"]["single_core_sps"])
    for (_, cpu), (r, sps) in by_cpu.items():
        rows.append((r, ["the original FetchPush (MuJoCo C), env steps/s on one CPU core", span(sps, 0), cpu, "-"]))
    current = {cells[0] for r, cells in rows if r.model == "current"}
    rows = [(r, cells) for r, cells in rows if r.model == "current" or cells[0] not in current]
    link = ctx.link(ctx.root / "docs" / "BENCHMARKS.md")
    table = tabled(ctx, ["what", "figure", "device", "physics"], rows, "No speed figures yet.", files=False)
    return f"{table}\n\nEvery table, how it was measured, how to repeat it: [docs/BENCHMARKS.md]({link})."


def ablation_results(ctx: Context) -> str:
    """The study's final success per task and experiment (IQM over seeds, as in its report) and its curves."""
    from experiments import ablation, report  # the report's statistics (rliable)

    folder = ctx.results / "ablation"
    grid = ablation.load_grid(ctx.root / "experiments" / "ablation.json")
    runs = report.load_runs(folder)
    report_link, guide = ctx.link(folder / report.REPORT), ctx.link(ctx.root / "docs" / "ABLATION.md")
    if not any((t, e) in runs for t in grid.task_names for e in grid.experiments):
        return (
            f"The E0-E3 grid (`experiments/ablation.json`: {', '.join(grid.task_names)}, {grid.seeds} seeds each) "
            "has not been run yet. `make ablation` runs it on a GPU, pair after pair (or a part of it: "
            '`make ablation ABLATION_ARGS="--tasks FetchPush --exps E0,E2"`, or what fits a window of GPU '
            'time: `ABLATION_ARGS="--budget 30"`), and rebuilds its '
            f"[report]({report_link}); `make docs` then puts its table and learning curves here. "
            f"[docs/ABLATION.md]({guide}) says what it runs."
        )
    rows = []
    for task in grid.task_names:
        cells = []
        for exp in grid.experiments:
            r = runs.get((task, exp))
            cells.append("not run" if r is None else str(report.iqm(r.final(SUCCESS), 2000, 0)))
        rows.append([task, *cells])
    figures = curve_figures(ctx, sorted(folder.glob("curves_*.png")))
    text = (
        "Final eval success (last epoch), interquartile mean over seeds [95% stratified-bootstrap interval], "
        f"from `experiments/results/ablation/`; the [report]({report_link}) has the rest."
    )
    return with_notes(text, [markdown_table(["task", *grid.experiments], rows), *figures])


BLOCKS: dict[str, Callable[[Context], str]] = {
    "ablation": ablation_results,
    "ablation-cpu": ablation_cpu,
    "cpu-schedule": cpu_schedule,
    "peers": peers,
    "peers-summary": lambda ctx: peers(ctx, files=False),
    "headline": headline,
    "env-speed": env_speed,
    "env-presets": env_presets,
    "env-profile": env_profile,
    "step-profile": step_profile,
    "original-speed": original_speed,
    "train-sps": train_sps,
    "train-seeds": train_seeds,
    "train-to90": train_to90,
    "train-profile": train_profile,
    "whole-runs": whole_runs,
    "replay": replay_costs,
    "agent": agent_costs,
    "agent-profile": agent_profile,
    "compile": compile_split,
    "test-runs": test_runs,
    "test-files": test_files,
    "render": render_costs,
    "policy-precision": policy_precision,
    "scaling": scaling,
    "free-space": free_space,
    "contact": contact_runs,
    "model-ablation": model_ablation,
    "iterations": iterations,
    "stability": stability,
    "scripted-transfer": scripted_transfer,
    "strike-family": strike_family,
    "strike-ablation": strike_ablation,
    "policy-transfer": policy_transfer,
}


# ---------------------------------------------------------------- the docs


def docs(root: Path) -> list[Path]:
    """The files that may hold generated blocks: ``README.md`` and ``docs/*.md``."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def block_names(text: str) -> list[str]:
    """The names of the generated blocks of ``text``, in order."""
    return [m["name"] for m in BLOCK.finditer(text)]


def render(text: str, ctx: Context) -> str:
    """``text`` with every generated block rebuilt from the results.

    Raises:
      DocsError: a block with no builder, or a begin marker without its end (or the reverse).
    """
    begins = re.findall(r"<!-- begin generated: ([\w-]+)", text)
    ends = re.findall(r"<!-- end generated: ([\w-]+)", text)
    if begins != ends or len(begins) != len(block_names(text)):
        raise DocsError(f"{ctx.doc}: generated-block markers do not pair up (begin: {begins}, end: {ends})")
    unknown = sorted(set(begins) - set(BLOCKS))
    if unknown:
        raise DocsError(f"{ctx.doc}: no builder for block(s) {unknown}; known: {sorted(BLOCKS)}")

    def rebuild(m: re.Match) -> str:
        name = m["name"]
        return f"{BEGIN.format(name=name)}\n{BLOCKS[name](ctx).strip()}\n{END.format(name=name)}"

    return BLOCK.sub(rebuild, text)


def build(root: Path = ROOT, results: Path | None = None) -> dict[Path, tuple[str, str]]:
    """``{doc: (committed text, rebuilt text)}`` of every doc with generated blocks.

    Args:
      root: the repository (its ``README.md`` and ``docs/``).
      results: the results folder (default: ``root/experiments/results``).
    """
    results = root / RESULTS if results is None else results
    out = {}
    for doc in docs(root):
        text = doc.read_text()
        if block_names(text):
            out[doc] = (text, render(text, Context(root, results, doc)))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command; returns 0, 1 (``--check``: out of date) or 2 (a bad block)."""
    p = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=ROOT, help="the repository (default: this one)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a generated block is out of date")
    args = p.parse_args(argv)
    try:
        built = build(args.root)
    except DocsError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    changed = [doc for doc, (old, new) in built.items() if old != new]
    if args.check:
        for doc in changed:
            print(f"{PROG}: {doc.relative_to(args.root)} is out of date: run make docs", file=sys.stderr)
        return 1 if changed else 0
    for doc in changed:
        doc.write_text(built[doc][1])
    print(f"{PROG}: {len(built)} docs with generated blocks, {len(changed)} rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
