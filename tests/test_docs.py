"""The README and docs/: generated tables up to date, commands that run as written, nothing outside the repository.

No physics is compiled here: the generated tables are rebuilt from the
committed result files (``experiments.docs``), and each README command is run
with ``--help``, ``--dry-run`` or ``make -n``.
"""

import dataclasses
import json
import re
import runpy
import shlex
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from experiments import ablation, cpu_schedule, docs, report
from phes_jax import report as run_report
from phes_jax.networks import NetworkConfig
from test_ablation import fabricate

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
README_LIMIT = 8000
FIX = "run make docs"


# ---------------------------------------------------------------- generated tables


def test_generated_docs_equal_what_the_committed_results_give():
    built = docs.build(ROOT)
    assert ROOT / "README.md" in built and ROOT / "docs" / "BENCHMARKS.md" in built
    stale = [str(doc.relative_to(ROOT)) for doc, (old, new) in built.items() if old != new]
    assert not stale, f"{stale}: the generated tables differ from experiments/results/; {FIX}"


def test_every_block_is_used_by_some_doc():
    used = {name for doc in docs.docs(ROOT) for name in docs.block_names(doc.read_text())}
    assert used == set(docs.BLOCKS), f"blocks no doc shows: {sorted(set(docs.BLOCKS) - used)}"


def test_ablation_report_equals_what_the_committed_results_give(tmp_path):
    results = tmp_path / "ablation"
    shutil.copytree(ablation.RESULTS, results)
    cpu_results = ablation.RESULTS.parent / ablation.CPU_GRID.stem
    report.build(results, ablation.load_grid(), cpu=(cpu_results, ablation.load_grid(ablation.CPU_GRID)))
    committed = (ablation.RESULTS / report.REPORT).read_text()
    assert (results / report.REPORT).read_text() == committed, f"experiments/results/ablation/REPORT.md: {FIX}"


def test_every_results_file_feeds_a_table(monkeypatch):
    read = set()
    records = docs.Context.records

    def recording(self, pattern):
        found = records(self, pattern)
        read.update(r.file for r in found)
        return found

    monkeypatch.setattr(docs.Context, "records", recording)
    docs.build(ROOT)
    files = {p.name for p in (ROOT / docs.RESULTS).iterdir() if p.suffix in (".json", ".jsonl")}
    assert files <= read, f"no generated table reads {sorted(files - read)}: give experiments/docs.py a block for it"


def block(name: str, root: Path, doc: str = "docs/X.md") -> str:
    """Block ``name`` built from ``root/experiments/results``, as it would stand in ``doc``."""
    return docs.BLOCKS[name](docs.Context(root, root / docs.RESULTS, root / doc))


def bench_envs(device: str, physics: str, sps: float, **extra) -> dict:
    """A ``bench_envs`` record in the layout the script writes now."""
    timing = {"batch": 4096, "compile_s": 3.0, "median_s": 1.0, "steps_per_s": sps, "diverged_in_last_step": 0.0}
    impl = physics.removeprefix("mjx-")
    return {"device": device, "impls": {impl: {"physics": physics, "tasks": {"FetchPush": [timing]}}}, **extra}


@pytest.fixture
def results_root(tmp_path):
    """A repository root whose results folder the test fills."""
    (tmp_path / docs.RESULTS).mkdir(parents=True)
    return tmp_path


def write(root: Path, name: str, data: dict) -> None:
    (root / docs.RESULTS / name).write_text(json.dumps(data))


def table_rows(text: str) -> list[list[str]]:
    """The body rows of the first Markdown table of ``text``, as cells."""
    lines = [line for line in text.splitlines() if line.startswith("|")][2:]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines]


def test_a_new_card_adds_rows_labelled_with_its_device_and_earlier_models_are_marked(results_root):
    earlier = bench_envs("NVIDIA H100", "mjx-jax", 100.0, earlier_model="base welded")
    write(results_root, "bench_envs_h100.json", earlier)
    write(results_root, "bench_envs_h200.json", bench_envs("NVIDIA H200", "mjx-warp", 300.0))
    write(results_root, "bench_envs_small.json", bench_envs("cpu", "mjx-warp", 1.0, small=True))
    text = block("env-speed", results_root)
    rows = table_rows(text)
    assert [(r[0], r[1], r[4], r[-2]) for r in rows] == [
        ("NVIDIA H100", "mjx-jax", "100", "earlier"),
        ("NVIDIA H200", "mjx-warp", "300", "current"),
    ]
    assert rows[1][-1] == "[`bench_envs_h200.json`](../experiments/results/bench_envs_h200.json)"
    assert "*earlier* (`bench_envs_h100.json`): base welded." in text


def test_the_readme_headline_prefers_the_current_model(results_root):
    write(results_root, "bench_envs_h100.json", bench_envs("NVIDIA H100", "mjx-jax", 100.0, earlier_model="old"))
    assert [r[1] for r in table_rows(block("headline", results_root, "README.md"))] == ["100 at 4,096 envs"]
    write(results_root, "bench_envs_h100_warp.json", bench_envs("NVIDIA H100", "mjx-warp", 300.0))
    text = block("headline", results_root, "README.md")
    assert [(r[1], r[3]) for r in table_rows(text)] == [("300 at 4,096 envs", "mjx-warp")]
    assert "*earlier*" not in text and "model" not in text.splitlines()[0]


STABILITY = {"device": "NVIDIA H200", "tasks": {"FetchPush": {
    "physics": "mjx-warp", "batch": 65536, "episodes": 262144, "env_steps": 13107200, "diverged": 3.0, "overflow": 0.0,
    "nonfinite": 0.0, "finger_min": -0.001, "finger_max": 0.0, "object_z_min_over_table": 0.4196, "object_z_min": 0.4,
    "seconds": 10.0, "through_table": False}}}  # fmt: skip
SCALING = {"device_kind": "NVIDIA H100", "num_devices": 2, "runs": [{
    "exp": "E0", "env": "FetchPush", "devices": 2, "mesh": {"runs": 2, "envs": 1}, "sps": 2000.0, "speedup": 1.9,
    "efficiency": 0.95, "compile_s": 30.0}], "envs": []}  # fmt: skip
TRAIN = {"device_kind": "NVIDIA H100", "sps": [], "to90": [], "seeds": [{
    "exp": "E0", "env": "FetchPush", "physics": "mjx-warp", "num_envs": 256, "seeds": 5, "compile_s": 60.0,
    "epoch_s_median": 12.0, "time_ratio_vs_1_seed": 1.5, "sps_all_seeds": 53333.3}], "profile": [{
    "exp": "E1", "env": "FetchPush", "physics": "mjx-warp", "num_envs": 256, "seeds": 5, "epoch_s_median": 10.0,
    "compile_s": 50.0, "epoch_share": {"env rollout": 0.5, "evaluation": 0.25, "rest": 0.25}}]}  # fmt: skip
STEP_PROFILE = {"device": "NVIDIA H100", "profiles": [{
    "task": "FetchPush", "batch": 65536, "env": {"steps_per_s": 280000.0}, "raw": {"steps_per_s": 350000.0},
    "raw_over_env": 1.25, "kernels": {"busy_share_of_raw": 0.8},
    "trace": {"ms_per_env_step": 190.0, "counts": {
        "contacts_per_world": {"mean": 11.84}, "rows_per_world": {"mean": 62.2}, "solver_iterations": {
            "mean": 3.44, "max": 10.0}, "at_iteration_limit": 0.05},
        "scopes": {"step": {"ms": 190.0, "share": 1.0}, "step/forward": {"ms": 180.0, "share": 0.95},
                   "step/forward/solve": {"ms": 100.0, "share": 0.53}, "step/forward/collision": {"ms": 60.0, "share":
                   0.32}, "step/euler": {"ms": 10.0, "share": 0.05}}}}]}  # fmt: skip
RENDER = {"device": "cpu", "host": {"cpu": "AMD EPYC", "cpus": 2}, "mujoco_gl": "egl", "size": [640, 480], "note": "",
          "styles": [{"style": "meshes", "gl_renderer": "llvmpipe", "frames": 100, "draw_ms_median": 40.0,
                      "draw_ms_quartiles": [38.04, 42.0], "encode_ms_per_frame": 12.34}]}  # fmt: skip


@pytest.mark.parametrize(
    "name, file, data, cells",
    [
        ("stability", "stability_h200.json", STABILITY,
         ["NVIDIA H200", "mjx-warp", "FetchPush", "262,144", "65,536", "3", "0", "0", "0.4196", "-1.0 to 0.0", "no"]),
        ("scaling", "bench_scaling_h100_x2.json", SCALING,
         ["2 x NVIDIA H100", "runs", "E0", "FetchPush", "2", "2 x 1", "2,000", "1.90", "0.95", "30.0"]),
        ("train-seeds", "bench_train_h100.json", TRAIN,
         ["NVIDIA H100", "mjx-warp", "FetchPush", "256", "5", "12.00", "1.50", "53,333"]),
        ("train-profile", "bench_train_h100.json", TRAIN,
         ["NVIDIA H100", "mjx-warp", "E1", "FetchPush", "256 x 5", "10.00", "50%", "25%", "25%", "50.0"]),
        ("step-profile", "profile_step_h100.json", STEP_PROFILE,
         ["NVIDIA H100", "FetchPush", "65,536", "280,000", "350,000", "1.25", "190.00", "80%", "11.8", "62.2",
          "3.4 / 10", "5%", "solve 53%, collision 32%, euler 5%"]),
        ("render", "bench_render_cpu.json", RENDER,
         ["AMD EPYC, 2 CPUs", "egl: llvmpipe", "meshes", "640x480", "100", "40.0", "38.0-42.0", "25.0", "12.3", "-"]),
    ],
)  # fmt: skip
def test_a_record_in_its_scripts_layout_gives_its_row(results_root, name, file, data, cells):
    write(results_root, file, data)
    (row,) = table_rows(block(name, results_root))
    assert row[:-1] == cells and row[-1].startswith(f"[`{file}`]")


def test_an_update_profile_sums_each_module_per_pass_and_the_small_ones_into_one_row(results_root):
    groups = {"backward: AttentionActor/fusion/block_0": 4.0, "forward (no grad): AttentionCritic/AttentionCritic"
              ".features/fusion/block_0": 2.0, "outside the networks: add": 3.0,
              "backward: AttentionActor/head/Dense_1": 0.15, "forward (grad): AttentionCritic.value/head/Dense_2": 0.1}
    variant = {"ms_per_update_untraced": 8.5, "ms_per_update_traced": 9.0, "op_ms_per_update": 9.25,
               "mflop_per_update": 1464.5, "ms_per_update_by_group": groups}  # fmt: skip
    write(results_root, "profile_agent_cpu.json", {"device_kind": "cpu", "variants": {"attn": variant}})
    rows = [r[1:-1] for r in table_rows(block("agent-profile", results_root))]
    assert rows == [
        ["block_0: attention step, residual", "2.000", "0.000", "4.000", "0.000", "65%"],
        ["add", "0.000", "0.000", "0.000", "3.000", "32%"],
        ["the rest (modules under 2% each)", "0.000", "0.100", "0.150", "0.000", "3%"],
        ["all operations (every thread)", "", "", "", "", "9.250"],
    ]


def test_a_block_without_results_says_how_to_make_them(results_root):
    assert block("env-speed", results_root) == docs.none_yet("bench_envs_*.json", "python -m experiments.bench_envs")


def test_the_study_results_in_the_readme(results_root):
    shutil.copy(ROOT / "experiments" / "ablation.json", results_root / "experiments")
    assert "has not been run yet" in block("ablation", results_root, "README.md")
    grid = ablation.load_grid()
    fabricate(results_root / docs.RESULTS / "ablation", grid, "FetchPush", "E0", [[0.5] * 5, [0.8] * 5])
    for task in ("FetchPush", "FetchSlide"):
        (results_root / docs.RESULTS / "ablation" / f"curves_{task}.png").write_bytes(b"")
    text = block("ablation", results_root, "README.md")
    rows = {r[0]: r[1:] for r in table_rows(text)}
    assert rows["FetchPush"] == ["0.800 [0.800, 0.800]", "not run", "not run", "not run"]
    assert rows["FetchSlide"] == ["not run"] * 4
    figures = "![FetchPush](experiments/results/ablation/curves_FetchPush.png) "
    figures += "![FetchSlide](experiments/results/ablation/curves_FetchSlide.png)"
    assert text.endswith("\n\n" + figures)  # side by side, each named by its task


def test_check_names_a_stale_doc_and_a_rebuild_fixes_it(results_root, capsys):
    write(results_root, "bench_envs_h200.json", bench_envs("NVIDIA H200", "mjx-warp", 300.0))
    (results_root / "docs").mkdir()
    empty = f"{docs.BEGIN.format(name='env-speed')}\n{docs.END.format(name='env-speed')}"
    (results_root / "README.md").write_text(f"# x\n\n{empty}\n")
    assert docs.main(["--root", str(results_root), "--check"]) == 1
    assert f"README.md is out of date: {FIX}" in capsys.readouterr().err
    assert docs.main(["--root", str(results_root)]) == 0
    assert "NVIDIA H200" in (results_root / "README.md").read_text()
    assert docs.main(["--root", str(results_root), "--check"]) == 0


@pytest.mark.parametrize(
    "text, message",
    [
        (f"{docs.BEGIN.format(name='nonesuch')}\n{docs.END.format(name='nonesuch')}\n", "no builder"),
        (f"{docs.BEGIN.format(name='env-speed')}\n", "do not pair up"),
        (f"{docs.BEGIN.format(name='env-speed')}\n{docs.END.format(name='agent')}\n", "do not pair up"),
    ],
)
def test_bad_markers_are_errors(results_root, text, message):
    with pytest.raises(docs.DocsError, match=message):
        docs.render(text, docs.Context(results_root, results_root / docs.RESULTS, results_root / "README.md"))


def test_runs_to_target_take_the_median_over_seeds_with_misses_counted_as_slowest():
    walls, steps, best = [30.0, None, 10.0], [300, None, 100], [(30.0, 0.9), (50.0, 0.4), (10.0, 0.95)]
    quiet = [False] * 3
    assert docs.to_target(walls, steps, best, quiet) == ["30", "30 / not in 50 (best 0.40) / 10", "300 / - / 100"]
    none = docs.to_target([None, None, 10.0], [None, None, 100], [(60.0, 0.1), (70.0, 0.2), (10.0, 0.9)], quiet)
    assert none[0] == "-"
    # a wall clock measured beside other jobs is marked, and so is the median it enters
    assert docs.to_target(walls, steps, best, [False, False, True])[:2] == ["30*", "30 / not in 50 (best 0.40) / 10*"]
    assert docs.busy({"load_average_1_5_15_after": [4.1, 3, 2]}, 2) and not docs.busy({"load_average_1_5_15_after": [3.9, 3, 2]}, 2)
    assert docs.seed_list([2, 0, 1]) == "seeds 0-2" and docs.seed_list([0, 3]) == "seeds 0, 3"
    assert docs.seed_list([4]) == "seed 4"


def test_an_evaluation_of_45_in_50_episodes_reaches_90_percent_despite_float32_rounding():
    nine_tenths = float(np.float32(45) / np.float32(50))  # 0.89999998: as the trainer records it
    assert nine_tenths < 0.9 and run_report.reaches(nine_tenths) and not run_report.reaches(float(np.float32(0.88)))
    rows = [{"epoch": e, "seed": s, "eval/success": v, "train/env_steps": 100 * e}
            for e, values in ((1, (0.5, 0.6)), (2, (nine_tenths, nine_tenths)), (3, (1.0, 1.0))) for s, v in enumerate(values)]
    assert run_report.first_reaching(rows) == (2, 200)
    # a schedule row: the target's epoch, env steps and wall clock (start-up added) from the curve, not the last epoch
    curve = [{"epoch": e, "env_steps": 8000 * e, "wall_s": 10.0 * e, "success": v}
             for e, v in ((1, 0.2), (2, nine_tenths), (3, 0.92))]  # fmt: skip
    row = cpu_schedule.with_target({"target": 0.9, "wall_s": 35.0, "curve": curve})
    assert (row["reached"], row["epoch"], row["env_steps"], row["played_after_epoch"]) == (True, 2, 16000, 3)
    assert row["wall_to_target_s"] == pytest.approx(25.0)  # 20 s of training and the 5 s before the first epoch
    missed = cpu_schedule.with_target({"target": 0.95, "wall_s": 35.0, "curve": curve})
    assert (missed["reached"], missed["wall_to_target_s"], missed["epoch"]) == (False, None, 3)
    # sustained: the mean of the last 2 first reaches 0.9 at epoch 3 ((0.9 + 0.92) / 2), not at epoch 2
    row = cpu_schedule.with_target({"target": 0.9, "sustain": 2, "wall_s": 35.0, "curve": curve})
    assert (row["reached"], row["epoch"]) == (True, 3) and row["wall_to_target_s"] == pytest.approx(35.0)
    assert cpu_schedule.with_target({"target": 0.9, "sustain": 3, "wall_s": 35.0, "curve": curve})["reached"] is False


def test_a_schedule_sweep_of_e1_runs_every_priority_pair_and_keeps_its_rows_apart_from_e0s():
    pairs = cpu_schedule.priorities("E1", [0.6, 0.8], [0.4])
    assert pairs == [{"alpha": 0.6, "beta0": 0.4}, {"alpha": 0.8, "beta0": 0.4}]
    assert cpu_schedule.priorities("E1", None, None) == [{}] and cpu_schedule.priorities("E0", None, None) == [{}]
    with pytest.raises(SystemExit, match="--exp E1"):
        cpu_schedule.priorities("E0", [0.6], None)  # E0's uniform sampler would ignore it silently
    point = cpu_schedule.parse_point("16x40x256", 10)
    argv = cpu_schedule.run_args("FetchPush", point, 1, 50, 100, 100_000, "E1", pairs[1])
    assert argv[argv.index("--exp") + 1] == "E1"
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == ["replay.capacity=100000", "replay.alpha=0.8", "replay.beta0=0.4"]
    assert "replay.alpha" not in " ".join(cpu_schedule.run_args("FetchPush", point, 1, 50, 100))
    # an old row (no "exp") is E0's; E1 rows at other exponents, and E0's, are other keys, so none replaces another
    # and a stricter target is another key too
    base = {"point": "16x40x256x10", "capacity": 100_000, "target": 0.9, "sustain": 3, "seed": 0}
    rows = [base, {**base, "exp": "E1", "alpha": 0.6, "beta0": 0.4}, {**base, "exp": "E1", "alpha": 0.8, "beta0": 0.4},
            {**base, "target": 0.95}]  # fmt: skip
    assert [cpu_schedule.method(r) for r in rows] == ["E0", "E1 (alpha 0.6, beta0 0.4)", "E1 (alpha 0.8, beta0 0.4)", "E0"]
    assert len({cpu_schedule.key(r) for r in rows}) == 4 and cpu_schedule.key({**base, "exp": "E0"}) == cpu_schedule.key(base)


def test_the_short_peers_table_keeps_a_points_strictest_stopping_rule(results_root):
    def row(seed, sustain, wall, target=0.9):
        return {"exp": "E1", "alpha": 0.6, "beta0": 0.4, "point": "16x40x256x10", "capacity": 100_000,
                "target": target, "sustain": sustain, "seed": seed, "physics": "mujoco-c", "wall_to_target_s": wall,
                "env_steps": 500_000, "wall_s": wall, "curve": [{"success": 0.95}],
                "load_average_1_5_15_after": [1.0, 1.0, 1.0]}  # fmt: skip

    rows = [row(s, 3, 200.0 + s) for s in range(3)] + [row(s, 5, 190.0 + s) for s in range(3)]
    rows.append(row(0, 8, 150.0))  # one seed at a stricter rule: too few for a row, so it hides nothing
    write(results_root, "cpu_schedule_FetchPush_cpu.json", {"task": "FetchPush", "cpu_count": 2, "rows": rows})
    full = [r[1] for r in table_rows(block("peers", results_root))]
    short = [(r[1], r[2]) for r in table_rows(block("peers-summary", results_root))]
    assert len(full) == 2 and any("mean of last 3 evals" in w for w in full)
    assert len(short) == 1 and short[0][0] == "phes_jax E1, 16x40x256x10, buffer 1e5, mean of 5" and short[0][1] == "191"
    # a higher target is stricter than a longer mean at 90%, and both tables name it
    rows += [row(s, 2, 300.0 + s, target=0.95) for s in range(3)]
    write(results_root, "cpu_schedule_FetchPush_cpu.json", {"task": "FetchPush", "cpu_count": 2, "rows": rows})
    full = [r[1] for r in table_rows(block("peers", results_root))]
    short = [(r[1], r[2]) for r in table_rows(block("peers-summary", results_root))]
    assert len(full) == 3 and any("mean of last 2 evals at 95%" in w for w in full)
    assert short == [("phes_jax E1, 16x40x256x10, buffer 1e5, mean of 2 at 95%", "301")]


def test_a_sustained_success_is_the_mean_of_the_last_evaluations_once_there_are_enough():
    values = [0.2, 0.95, 0.7, 0.9, 0.95, 0.92]  # one lucky evaluation at epoch 2
    assert run_report.first_sustained(values, 0.9, 1) == 1
    assert run_report.first_sustained(values, 0.9, 2) == 4  # (0.9 + 0.95) / 2; (0.95 + 0.7) / 2 is not
    assert run_report.first_sustained(values, 0.9, 3) == 5
    assert run_report.first_sustained(values, 0.96, 1) is None
    # fewer evaluations than the window: not yet, however good they are
    assert not run_report.sustained([1.0, 1.0], 0.9, 3) and run_report.sustained([0.5, 1.0, 1.0, 1.0], 0.9, 3)


def test_a_network_is_described_by_its_widths_and_a_split_one_half_by_half():
    assert docs.network_text(dataclasses.asdict(NetworkConfig())) == "mlp 3 x 256"
    split = dataclasses.asdict(NetworkConfig(kind="attention-critic", hidden=208, mlp_hidden=128))
    assert docs.network_text(split) == "actor mlp 3 x 128; critic attention, embed 64, 4 heads, head 3 x 208"
    split["kind"] = "attention-actor"
    assert docs.network_text(split) == "actor attention, embed 64, 4 heads, head 3 x 208; critic mlp 3 x 128"


def test_markdown_table():
    assert run_report.markdown_table(["a", "b"], [[1, "x"]]) == "| a | b |\n|---|---|\n| 1 | x |"


# ---------------------------------------------------------------- the README


def bash_commands(text: str) -> list[list[str]]:
    """Every command of the fenced ``bash`` blocks of ``text``, split as a shell would (comments dropped)."""
    commands = []
    for body in re.findall(r"```bash\n(.*?)```", text, re.DOTALL):
        for line in body.replace("\\\n", " ").splitlines():
            argv = shlex.split(line, comments=True)
            if argv:
                commands.append(argv)
    return commands


def test_readme_is_short_and_opens_with_the_two_commands():
    text = README.read_text()
    assert len(text) <= README_LIMIT, f"README.md is {len(text)} characters, over {README_LIMIT}"
    before, _, rest = text.partition("```bash\n")
    title, *paragraphs = [p for p in before.strip().split("\n\n") if p.strip()]
    assert title.startswith("# ") and len(paragraphs) == 1, "README.md: a title and one paragraph, then the commands"
    assert bash_commands("```bash\n" + rest.split("```", 1)[0] + "```") == [["make", "run"], ["make", "test"]]


def run_module(module: str, args: list[str], monkeypatch) -> int:
    """``python -m module args`` in this process; its exit status."""
    monkeypatch.setattr(sys, "argv", [module, *args])
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as e:
        return 0 if e.code is None else e.code
    return 0


@pytest.mark.filterwarnings("ignore:.*found in sys.modules:RuntimeWarning")  # runpy re-running an imported module
@pytest.mark.parametrize("argv", bash_commands(README.read_text()), ids=" ".join)
def test_readme_command_runs_as_written(argv, monkeypatch, tmp_path, capsys):
    if argv[0] == "make":
        done = subprocess.run(["make", "-n", *argv[1:]], cwd=ROOT, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
    elif argv[:3] == ["pip", "install", "-e"]:
        target, extras = re.fullmatch(r"(.*?)(?:\[(.*)\])?", argv[3]).groups()
        assert (ROOT / target / "pyproject.toml").is_file()
        declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
        assert set((extras or "").split(",")) - {""} <= set(declared), f"{argv[3]}: extras not in pyproject.toml"
    elif argv[:2] == ["python", "-m"]:
        monkeypatch.chdir(tmp_path)  # a dry run checks that --out can be written, here
        assert run_module(argv[2], ["--help"], monkeypatch) == 0
        if "--dry-run" in capsys.readouterr().out:
            assert run_module(argv[2], [*argv[3:], "--dry-run"], monkeypatch) == 0, capsys.readouterr().err
    else:
        pytest.fail(f"README.md command {shlex.join(argv)!r}: tests/test_docs.py has no check for it")


def test_every_relative_link_of_the_docs_exists():
    broken = []
    for doc in docs.docs(ROOT):
        for target in re.findall(r"\]\(([^)\s]+)\)", doc.read_text()):
            path = target.split("#")[0]
            if path and not re.match(r"[a-z]+://", path) and not (doc.parent / path).exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target}")
    assert not broken, broken


# ---------------------------------------------------------------- the repository speaks of the project only


def repository_texts():
    """``(path, text)`` of every text file git tracks or would track, this file left out."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True
    )
    assert listed.returncode == 0, listed.stderr
    for name in listed.stdout.splitlines():
        path = ROOT / name
        if path.is_file() and path != Path(__file__).resolve():
            try:
                yield name, path.read_text()
            except UnicodeDecodeError:
                continue


# development-process words; pytest's "per session" / "test session" (fixture scope) is allowed
PROCESS = re.compile(
    r"\bissues? #?\d+|\b(?:the|an|this|that) issue\b|\bissue.s\b|\bsessions?\b|\bdevice (?:calls?|commands?|starts?|tools?|machines?)\b|\bcalls? [1-9]\b"
    r"|\bcarry (?:\.gpu|limit|as shown)",
    re.IGNORECASE,
)
PYTEST_SESSION = re.compile(r"\b(?:per|test) session\b|scope=\"session\"", re.IGNORECASE)
OUTSIDE = re.compile(r"(?<![\w.-])(?:\.\./)*shared/")


def offending_lines(matches) -> list[str]:
    """``path:line: text`` of every line of the repository's texts for which ``matches(path, line)`` holds."""
    return [
        f"{name}:{i}: {line.strip()[:100]}"
        for name, text in repository_texts()
        for i, line in enumerate(text.splitlines(), 1)
        if matches(name, line)
    ]


def test_no_development_process_words():
    found = offending_lines(lambda name, line: PROCESS.search(PYTEST_SESSION.sub("", line)))
    assert not found, found


def test_nothing_points_outside_the_repository():
    assert (ROOT / "docs" / "DESIGN.md").is_file()
    found = offending_lines(
        lambda name, line: OUTSIDE.search(line)
        or (not name.startswith("docs/") and re.search(r"(?<!docs/)\bDESIGN\.md", line))
    )
    assert not found, found
