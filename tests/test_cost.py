"""``experiments.cost``: the GPU-minute model reproduces the profiled epoch, scales exactly in cycles, updates and
epochs, carries an experiment to another task through E0's physics alone, and refuses what it cannot estimate;
``experiments.ablation --dry-run`` prints the estimates."""

import json
import shutil
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from experiments import ablation, cost
from phes_jax import config as cfg
from tests.conftest import write_results

# E0 and E2 profiled on FetchPush at 256 envs x 5 seeds with 10 cycles of 270 updates; E0's physics on FetchSlide
SIZES = {"num_envs": 256, "seeds": 5, "batch_size": 4864, "eval_episodes": 380}
E0_MS = {"rollout": 300.0, "insert": 20.0, "updates": 540.0, "sampling": 100.0, "evaluate": 400.0}
E2_MS = {"rollout": 350.0, "insert": 20.0, "updates": 1080.0, "sampling": 100.0, "evaluate": 450.0}
SLIDE_MS = {"rollout": 500.0, "evaluate": 700.0}


def record(tmp_path, **change):
    rows = [
        {"exp": exp, "env": "FetchPush", **SIZES, "updates_per_cycle": 270, "cycles_per_epoch": 10,
         "compile_s": compile_s, "epoch_s_median": epoch_s, "stage_ms_per_call": ms}
        for exp, ms, epoch_s, compile_s in (("E0", E0_MS, 9.0, 12.0), ("E2", E2_MS, 15.0, 30.0))
    ]  # fmt: skip
    tasks = [{"exp": "E0", "env": "FetchSlide", **SIZES, "updates_per_cycle": 270, "cycles_per_epoch": 10,
              "stage_ms_per_call": SLIDE_MS}]  # fmt: skip
    data = {"device_kind": "NVIDIA H100 80GB HBM3", "profile": rows, "profile_tasks": tasks, **change}
    path = tmp_path / "bench_train_profile_test.json"
    path.write_text(json.dumps(data))
    return path


def config(exp="E0", env="FetchPush", **top):
    data = cfg.merge(cfg.load_preset(exp), {"env": env, "num_envs": 256, "seeds": 5, "updates_per_cycle": 270,
                                            "cycles_per_epoch": 10, "epochs": 20, **top})
    return cfg.from_dict(data)


def test_the_profiled_epoch_is_reproduced_and_scales_in_cycles_updates_and_epochs(tmp_path):
    profile = cost.load_profile(record(tmp_path))
    assert profile.task == "FetchPush" and profile.device == "NVIDIA H100 80GB HBM3"
    assert cost.epoch_seconds(profile, "E0", config()) == pytest.approx(9.0)
    assert cost.epoch_seconds(profile, "E2", config("E2")) == pytest.approx(15.0)
    # E0: rest = 9000 - (10 * (300 + 20 + 540) + 400) = 0 ms; one gradient step 2 ms
    # 5 cycles of 540 updates: 5 * (300 + 20 + 540 * 2) + 400 + 0 = 7400 ms
    assert cost.epoch_seconds(profile, "E0", config(cycles_per_epoch=5, updates_per_cycle=540)) == pytest.approx(7.4)
    # E2: rest = 15000 - (10 * 1450 + 450) = 50 ms; step 4 ms; 10 cycles of 135 updates: 10 * (370 + 540) + 450 + 50
    assert cost.epoch_seconds(profile, "E2", config("E2", updates_per_cycle=135)) == pytest.approx(9.6)
    assert cost.run_minutes(profile, "E2", config("E2", epochs=40)) == pytest.approx((30.0 + 40 * 15.0) / 60)


def test_another_task_changes_the_physics_stages_only(tmp_path):
    profile = cost.load_profile(record(tmp_path))
    # E0 on Slide: rollout 500 and evaluate 700 instead of 300 and 400: +10 * 200 + 300 ms
    assert cost.epoch_seconds(profile, "E0", config(env="FetchSlide")) == pytest.approx(9.0 + 2.0 + 0.3)
    # E2 on Slide: its own networks' share carried over: 350 + 200 per cycle, 450 + 300 evaluation
    assert cost.epoch_seconds(profile, "E2", config("E2", env="FetchSlide")) == pytest.approx(15.0 + 2.3)


@pytest.mark.parametrize(
    "exp, env, top, message",
    [
        ("E1", "FetchPush", {}, r"does not profile E1 \(it has E0, E2\)"),
        ("E0", "FetchPickAndPlace", {}, r"no rollout of FetchPickAndPlace \(bench_train --profile-tasks"),
        ("E0", "FetchPush", {"num_envs": 1024, "updates_per_cycle": 1080}, r"at num_envs=256; the run has num_envs=1024"),
        ("E2", "FetchPush", {"seeds": 1}, r"at seeds=5; the run has seeds=1"),
        ("E0", "FetchPush", {"eval_episodes": 100}, r"at eval_episodes=380; the run has eval_episodes=100"),
    ],
)
def test_what_the_record_cannot_estimate_is_an_error(tmp_path, exp, env, top, message):
    profile = cost.load_profile(record(tmp_path))
    with pytest.raises(cost.CostError, match=message):
        cost.epoch_seconds(profile, exp, config(exp, env, **top))


def test_unusable_records(tmp_path):
    with pytest.raises(cost.CostError, match="no profile record .*: measure one on the GPU"):
        cost.load_profile(tmp_path / "none.json")
    with pytest.raises(cost.CostError, match="holds no profile rows"):
        cost.load_profile(record(tmp_path, profile=[]))
    data = json.loads(record(tmp_path).read_text())
    data["profile"][1]["env"] = "FetchSlide"
    mixed = tmp_path / "mixed.json"
    mixed.write_text(json.dumps(data))
    with pytest.raises(cost.CostError, match="on several tasks"):
        cost.load_profile(mixed)


def test_dry_run_prints_each_pairs_minutes_and_the_total(tmp_path, capsys):
    grid = tmp_path / "grid.json"
    settings = {"num_envs": 256, "updates_per_cycle": 270, "epochs": 20}
    grid.write_text(json.dumps({"seeds": 5, "experiments": ["E0", "E2"],
                                "tasks": {"FetchPush": settings, "FetchSlide": {**settings, "epochs": 60}},
                                "controls": {"E1-alpha0": {"exp": "E1", "set": {"replay.alpha": 0.0},
                                                           "tasks": {"FetchPush": {}}}}}))  # fmt: skip
    argv = ["--grid", str(grid), "--runs-dir", str(tmp_path / "runs"), "--results-dir", str(tmp_path / "results")]
    assert ablation.main([*argv, "--dry-run", "--cost-profile", str(record(tmp_path))]) == 0
    out = capsys.readouterr().out
    lines = {tuple(line.split()[:2]): line for line in out.splitlines() if line.startswith("Fetch")}
    # the presets' cycles (10) and 20 / 60 epochs: E0 Push 12 s + 20 * 9 s; E2 Slide 30 s + 60 * 17.3 s
    assert "    3.2 GPU min  phes_jax.run" in lines["FetchPush", "E0"]
    assert f"{(30 + 60 * 17.3) / 60:7.1f} GPU min" in lines["FetchSlide", "E2"]
    total = (12 + 20 * 9.0 + 30 + 20 * 15.0 + 12 + 60 * 11.3 + 30 + 60 * 17.3) / 60
    assert f"main pairs: {total:.1f} GPU min estimated for 4 of 4" in out
    assert "controls: 0.0 GPU min estimated for 0 of 1" in out
    assert "no estimate: " in out and "does not profile E1" in out



def test_budget_shares_run_whole_pairs_then_whole_epochs_of_the_next():
    a, b, c, d = ("a", "b", "c", "d")
    # compile 60 s, 30 s an epoch; a: 4 epochs (3 min), b: 10 epochs, c: 6 epochs, d: done but not collected
    shares = ablation.budget_shares([(a, 0, 4, 60.0, 30.0), (b, 2, 10, 60.0, 30.0), (c, 0, 6, 60.0, 30.0),
                                     (d, 5, 5, 60.0, 30.0)], 5.0)  # fmt: skip
    assert [(s.job, s.epochs, s.runs) for s in shares] == [(a, 4, True), (b, 2, True), (c, 0, False), (d, 0, True)]
    assert shares[0].minutes == pytest.approx(3.0) and shares[0].owed == 0.0
    # b: 120 s left = its compile and 2 epochs; 6 of its 8 left are owed, with a compile again
    assert shares[1].minutes == pytest.approx(2.0) and shares[1].owed == pytest.approx((60 + 6 * 30) / 60)
    assert shares[2].minutes == 0.0 and shares[2].owed == pytest.approx(4.0)
    assert ablation.off_estimate(2.3, 2.0) == "" and "+30%" in ablation.off_estimate(2.6, 2.0)
    assert "-25%" in ablation.off_estimate(1.5, 2.0)


def test_budget_runs_the_owed_pairs_in_the_grids_order_and_pauses_the_one_that_does_not_fit(
    tmp_path, capsys, monkeypatch
):
    grid_file = tmp_path / "grid.json"
    settings = {"num_envs": 256, "updates_per_cycle": 270, "epochs": 20}
    grid_file.write_text(json.dumps({
        "seeds": 5, "experiments": ["E0", "E2"],
        "order": {"tasks": ["FetchPush"], "experiments": ["E2", "E0"]},
        "tasks": {"FetchSlide": {**settings, "epochs": 60}, "FetchPush": settings},
        "controls": {"E1-alpha0": {"exp": "E1", "set": {"replay.alpha": 0.0}, "tasks": {"FetchPush": {}}}},
    }))  # fmt: skip
    grid = ablation.load_grid(grid_file)
    assert [(j.task, j.name) for j in ablation.ordered(grid, ablation.jobs(grid))] == [
        ("FetchPush", "E2"), ("FetchPush", "E0"), ("FetchPush", "E1-alpha0"), ("FetchSlide", "E2"),
        ("FetchSlide", "E0"),
    ]  # fmt: skip
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    argv = ["--grid", str(grid_file), "--runs-dir", str(runs_dir), "--results-dir", str(results_dir),
            "--cost-profile", str(record(tmp_path)), "--no-transfer"]  # fmt: skip
    commands = []
    # the budget's clock: each fake run takes its estimate times `pace` (the cost model's compile and epoch seconds)
    clock, pace = [0.0], [1.0]
    seconds = {("FetchPush", "E2"): (30, 15.0), ("FetchPush", "E0"): (12, 9.0), ("FetchSlide", "E2"): (30, 17.3),
               ("FetchSlide", "E0"): (12, 11.3)}  # fmt: skip
    monkeypatch.setattr(ablation, "time", SimpleNamespace(monotonic=lambda: clock[0], perf_counter=time.perf_counter))

    def fake_run(command, **kwargs):
        """A phes_jax.run that logs every epoch it was asked for (all, or --stop-after N)."""
        if command[2] != "phes_jax.run":  # E2's attention plot
            return subprocess.CompletedProcess(command, 0)
        commands.append(command)
        out = Path(command[command.index("--out") + 1])
        job = next(j for j in ablation.jobs(grid) if j.folder(runs_dir) == out)
        epochs = int(command[command.index("--stop-after") + 1]) if "--stop-after" in command else None
        epochs = epochs or ablation.resolve(job).epochs
        write_results(job, out, epochs=epochs)
        (out / "metrics.csv").write_text("")
        compile_s, epoch_s = seconds[job.task, job.name]
        clock[0] += pace[0] * (compile_s + epochs * epoch_s)
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(ablation.subprocess, "run", fake_run)
    # 10 min: Push E2 (30 + 20 * 15 s) and E0 (12 + 20 * 9 s) whole, 78 s left: Slide E2 compiles (30 s) and
    # trains 2 epochs of 17.3 s; Slide E0 (12 s + 11.3 s an epoch) gets no epoch in the 13.4 s left
    assert ablation.main([*argv, "--budget", "10"]) == 0
    out = capsys.readouterr().out
    trained = [(c[c.index("--env") + 1], c[c.index("--exp") + 1], "--stop-after" in c and c[c.index("--stop-after") + 1])
               for c in commands]  # fmt: skip
    assert trained == [("FetchPush", "E2", False), ("FetchPush", "E0", False), ("FetchSlide", "E2", "2")]
    assert (results_dir / "FetchPush" / "E2" / "summary.json").is_file()
    assert not (results_dir / "FetchSlide" / "E2").exists()  # paused: nothing copied before its last epoch
    assert "paused after epoch 2" in out and "the cost model is off" in out  # the fake runs took no time
    owed = (30 + 58 * 17.3) / 60 + (12 + 60 * 11.3) / 60
    assert f"still owed: {owed:.1f} GPU min" in out
    assert "not run: FetchPush E1-alpha0 (no estimate: " in out

    # the next budget resumes the paused pair from its checkpoint; a done pair trained on the profile's card
    # whose wall time is half again its estimate is named
    commands.clear()
    monkeypatch.setattr(ablation, "latest_epoch", lambda folder: 2 if "FetchSlide" in str(folder) else None)
    summary_file = results_dir / "FetchPush" / "E2" / "summary.json"
    summary = json.loads(summary_file.read_text())
    summary_file.write_text(json.dumps({**summary, "device": "NVIDIA H100 80GB HBM3", "wall_time_s": 330 * 1.5}))
    assert ablation.main([*argv, "--budget", "100", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert not commands
    plan = {tuple(line.split()[:2]): line for line in out.splitlines() if line.startswith("  Fetch")}
    assert "epochs 3-60 of 60" in plan["FetchSlide", "E2"] and "epochs 1-60 of 60" in plan["FetchSlide", "E0"]
    assert ("FetchPush", "E2") not in plan  # done
    assert "1 done pair(s) on NVIDIA H100 80GB HBM3 checked" in out
    assert "FetchPush E2: measured 8.2 min against 5.5 estimated (+50%)" in out

    # runs that take half their estimate leave the other half to the pairs after them: planned again as each
    # starts, Push E2 (165 s) and E0 (96 s) leave 339 s: Slide E2 compiles and trains (339 - 30) // 17.3 = 17
    # epochs in 162 s, and the 177 s left give Slide E0 (177 - 12) // 11.3 = 14
    for folder in (runs_dir, results_dir):
        shutil.rmtree(folder)
    commands.clear()
    clock[0], pace[0] = 0.0, 0.5
    assert ablation.main([*argv, "--budget", "10"]) == 0
    capsys.readouterr()
    trained = [(c[c.index("--env") + 1], c[c.index("--exp") + 1], "--stop-after" in c and c[c.index("--stop-after") + 1])
               for c in commands]  # fmt: skip
    assert trained == [("FetchPush", "E2", False), ("FetchPush", "E0", False), ("FetchSlide", "E2", "17"),
                       ("FetchSlide", "E0", "14")]


def test_budget_without_a_cost_model_runs_the_owed_pairs_in_order_until_one_runs_out_of_time(tmp_path, capsys,
                                                                                             monkeypatch):
    grid_file = tmp_path / "grid.json"
    settings = {"num_envs": 256, "updates_per_cycle": 270, "epochs": 20}
    grid_file.write_text(json.dumps({
        "seeds": 5, "experiments": ["E0", "E2"], "order": {"tasks": ["FetchPush"], "experiments": ["E2", "E0"]},
        "tasks": {"FetchSlide": settings, "FetchPush": settings}, "controls": {},
    }))  # fmt: skip
    grid = ablation.load_grid(grid_file)
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    argv = ["--grid", str(grid_file), "--runs-dir", str(runs_dir), "--results-dir", str(results_dir),
            "--cost-profile", "none", "--no-transfer"]  # fmt: skip
    commands = []

    def fake_run(command, **kwargs):
        """A phes_jax.run that trains every epoch, except that the second pair runs out of time after 3."""
        if command[2] != "phes_jax.run":
            return subprocess.CompletedProcess(command, 0)
        commands.append(command)
        out = Path(command[command.index("--out") + 1])
        job = next(j for j in ablation.jobs(grid) if j.folder(runs_dir) == out)
        write_results(job, out, epochs=3 if len(commands) == 2 else ablation.resolve(job).epochs)
        (out / "metrics.csv").write_text("")
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(ablation.subprocess, "run", fake_run)
    assert ablation.main([*argv, "--budget", "30", "--dry-run"]) == 0
    plan = capsys.readouterr().out
    assert "no cost model" in plan and "epochs 1-20 of 20 (no estimate)" in plan and not commands
    assert ablation.main([*argv, "--budget", "30"]) == 0
    out = capsys.readouterr().out
    trained = [(c[c.index("--env") + 1], c[c.index("--exp") + 1]) for c in commands]
    assert trained == [("FetchPush", "E2"), ("FetchPush", "E0")]  # FetchSlide waits behind the paused pair
    limits = [float(c[c.index("--time-limit") + 1]) for c in commands]
    assert all(limit <= 30 * 60 for limit in limits) and limits[1] <= limits[0]
    assert "--stop-after" not in commands[0] and "--stop-after" not in commands[1]
    assert (results_dir / "FetchPush" / "E2" / "summary.json").is_file()
    assert not (results_dir / "FetchPush" / "E0").exists()
    owed = out[out.index("still owed (no estimate)"):]
    assert "FetchPush          E0              after epoch 3 of 20" in owed
    assert "FetchSlide         E2              after epoch 0 of 20" in owed and "FetchSlide         E0" in owed
    assert "paused after epoch 3" in out


def test_a_one_seed_run_is_estimated_from_its_other_seeds_runs_with_the_same_config(tmp_path):
    grid = ablation.parse_grid({"seeds": 3, "seed_runs": True, "experiments": ["E0", "E2"],
                                "tasks": {"FetchPush": {"num_envs": 16, "epochs": 10}}})  # fmt: skip
    jobs = {(j.name, j.seed): j for j in ablation.jobs(grid)}
    for (name, seed), (compile_s, wall_s, change) in {
        ("E0", 0): (20.0, 320.0, {}), ("E0", 2): (30.0, 430.0, {}), ("E2", 0): (50.0, 5000.0, {"batch_size": 64}),
    }.items():
        job = jobs[name, seed]
        write_results(job, job.folder(tmp_path), {**cfg.to_dict(ablation.resolve(job)), **change}, epochs=10)
        summary_file = job.folder(tmp_path) / "summary.json"
        summary = json.loads(summary_file.read_text())
        summary_file.write_text(json.dumps({**summary, "compile_s": compile_s, "wall_time_s": wall_s}))
    # E0 seed 1: the median of (20 s, 30 s) to compile and of (30 s, 40 s) an epoch
    assert ablation.measured_timing(jobs["E0", 1], tmp_path) == pytest.approx((25.0, 35.0))
    assert ablation.measured_timing(jobs["E2", 1], tmp_path) is None  # its only sibling ran another config
    assert ablation.measured_timing(ablation.jobs(ablation.parse_grid(
        {"seeds": 3, "experiments": ["E0"], "tasks": {"FetchPush": {}}}))[0], tmp_path) is None  # vmapped seeds


def test_budget_without_a_cost_model_gives_no_run_an_epoch_bound_from_its_estimate(tmp_path, capsys, monkeypatch):
    grid_file = tmp_path / "grid.json"
    grid_file.write_text(json.dumps({"seeds": 3, "seed_runs": True, "experiments": ["E0"],
                                     "tasks": {"FetchPush": {"num_envs": 16, "epochs": 10}}}))  # fmt: skip
    grid = ablation.load_grid(grid_file)
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    first = next(j for j in ablation.jobs(grid) if j.seed == 0)
    write_results(first, first.folder(results_dir), cfg.to_dict(ablation.resolve(first)), epochs=10)
    summary_file = first.folder(results_dir) / "summary.json"
    summary = json.loads(summary_file.read_text())
    # seed 0 took 20 s to compile and 30 s an epoch: seeds 1 and 2 are estimated at 320 s each
    summary_file.write_text(json.dumps({**summary, "compile_s": 20.0, "wall_time_s": 320.0}))
    commands = []

    def fake_run(command, **kwargs):
        """A phes_jax.run that trains every epoch at once (faster than its estimate); the driver's later steps
        (the policy file) succeed without doing anything."""
        if "phes_jax.run" not in command:
            return subprocess.CompletedProcess(command, 0)
        commands.append(command)
        out = Path(command[command.index("--out") + 1])
        job = next(j for j in ablation.jobs(grid) if j.folder(runs_dir) == out)
        write_results(job, out, epochs=10)
        (out / "metrics.csv").write_text("")
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(ablation.subprocess, "run", fake_run)
    argv = ["--grid", str(grid_file), "--runs-dir", str(runs_dir), "--results-dir", str(results_dir),
            "--cost-profile", "none", "--no-transfer", "--budget", "2"]  # fmt: skip
    assert ablation.main(argv) == 0
    out = capsys.readouterr().out
    assert "E0/seed1        epochs 1-3 of 10" in out  # the plan: (120 - 20) // 30 epochs fit by the estimate
    # each run is bound by the minutes left only, so the faster run trains whole and the next seed still runs
    assert [c[c.index("--seed") + 1] for c in commands] == ["1", "2"]
    assert all("--stop-after" not in c and float(c[c.index("--time-limit") + 1]) <= 120 for c in commands)
    assert (results_dir / "FetchPush" / "E0" / "seed1" / "summary.json").is_file()
