"""The ablation: grid planning, the generalization option, the report's numbers, and a tiny grid end to end."""

import itertools
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.base import ConfigError, replace_config
from envs.fetch.env import TASKS
from envs.point import PointReach
from experiments import ablation, attention_plot
from experiments import report as ablation_report
from phes_jax import config as cfg
from phes_jax import policy, report, run, runlog, train
from phes_jax.replay import storage as storage_lib
from phes_jax.types import Episodes
from tests.conftest import FAST_ENV, write_results

MAIN_TASKS = ("FetchPush", "FetchSlide", "FetchPickAndPlace")
TINY = {
    "num_envs": 4, "epochs": 2, "cycles_per_epoch": 2, "updates_per_cycle": 5, "batch_size": 32,
    "eval_episodes": 6, "replay.capacity": 2000, "checkpoint_every": 1, "network.hidden": 16,
    "network.layers": 1, "network.embed_dim": 8, "network.heads": 2, "network.ff_dim": 16,
}  # fmt: skip
LEFT_HALF = [-1.0, 0.0, -1.0, 1.0]


def point_grid(**controls):
    return ablation.parse_grid(
        {"seeds": 2, "experiments": ["E0", "E2"], "tasks": {"PointReach": TINY}, "controls": controls}
    )


# ---------------------------------------------------------------- grid planning


@pytest.fixture(scope="module")
def committed():
    grid = ablation.load_grid()
    return grid, {(j.task, j.name): j for j in ablation.jobs(grid)}


def flat(config):
    """A config's dotted keys, without its description (free text that states the run's own settings)."""
    return {k: v for k, v in cfg.flatten(cfg.to_dict(config)) if k != "description"}


def test_main_experiments_share_each_tasks_settings(committed):
    grid, jobs = committed
    assert grid.seeds == 5 and grid.experiments == ("E0", "E1", "E2", "E3")
    assert set(grid.task_names) == {"FetchReach", *MAIN_TASKS}
    for task, settings in grid.tasks:
        configs = {e: flat(ablation.resolve(jobs[(task, e)])) for e in grid.experiments}
        for key, value in settings:
            assert all(c[key] == value for c in configs.values()), (task, key)
        # E0-E3 differ only in the replay kind and the network (its kind and the size-matched head)
        allowed = {"replay.kind", "network.kind", "network.hidden", "description"}
        for exp, c in configs.items():
            differing = {k for k in c if c[k] != configs["E0"][k]}
            assert differing <= allowed, (task, exp, differing)
        assert configs["E3"]["replay.kind"] == "phes" and configs["E3"]["network.kind"] == "attention"
        assert all(c["seeds"] == 5 for c in configs.values())


def test_controls_set_what_they_claim(committed):
    _, jobs = committed
    for task in MAIN_TASKS:
        alpha0, e1 = ablation.resolve(jobs[(task, "E1-alpha0")]), ablation.resolve(jobs[(task, "E1")])
        assert alpha0.replay.kind == "phes" and alpha0.hparams.replay.alpha == 0.0
        assert {k for k, v in flat(alpha0).items() if flat(e1)[k] != v} == {"replay.alpha"}
    nohindsight, e0 = ablation.resolve(jobs[("FetchPush", "E0-nohindsight")]), ablation.resolve(
        jobs[("FetchPush", "E0")]
    )
    assert nohindsight.replay.strategy == "none" and nohindsight.replay.relabel_probability == 0.0
    assert {k for k, v in flat(nohindsight).items() if flat(e0)[k] != v} == {"replay.strategy"}
    for workers, task in ((8, "FetchPush"), (8, "FetchSlide"), (16, "FetchPickAndPlace")):
        c = ablation.resolve(jobs[(task, "baselines")])
        assert (c.num_envs, c.batch_size, c.eval_episodes, c.replay.capacity) == (
            2 * workers, 256 * workers, 20 * workers, workers * 10**6,
        )  # fmt: skip
        assert (c.cycles_per_epoch, c.updates_per_cycle, c.network.kind) == (50, 40, "mlp")
    gen = {n: ablation.resolve(jobs[("FetchPush", n)]) for n in ("gen-E0", "gen-E2")}
    assert gen["gen-E0"].env_kwargs == gen["gen-E2"].env_kwargs
    assert gen["gen-E0"].network.kind == "mlp" and gen["gen-E2"].network.kind == "attention"
    # the box is a valid training region of FetchPush (checked without building the MJX model)
    assert replace_config(TASKS["FetchPush"], gen["gen-E0"].env_kwargs).goal_box == (-0.15, 0.15, -0.15, 0.0)
    assert flat(gen["gen-E0"]) == {**flat(e0), "env.goal_box": [-0.15, 0.15, -0.15, 0.0]}


def test_19_workers_are_the_baselines_preset():
    preset = cfg.load_preset("baselines")
    schedule = ablation.baselines_schedule(19)
    assert schedule == {
        "num_envs": preset["num_envs"],
        "batch_size": preset["batch_size"],
        "eval_episodes": preset["eval_episodes"],
        "replay.capacity": preset["replay"]["capacity"],
    }
    with pytest.raises(ValueError, match="workers"):
        ablation.baselines_schedule(0)


def names(jobs):
    return sorted((j.task, j.name) for j in jobs)


def test_selection(committed):
    grid, jobs = committed
    assert names(ablation.select(grid)) == sorted(jobs)
    assert names(ablation.select(grid, tasks="FetchPush", exps="E0,E2")) == [("FetchPush", "E0"), ("FetchPush", "E2")]
    only = ablation.select(grid, only="controls", tasks="FetchSlide")
    assert names(only) == [("FetchSlide", "E1-alpha0"), ("FetchSlide", "baselines")]
    assert {j.name for j in ablation.select(grid, only="main")} == set(grid.experiments)
    both = ablation.select(grid, exps="E3", controls="gen-E0,gen-E2")
    assert names(both) == sorted(
        [(t, "E3") for t in grid.task_names] + [("FetchPush", "gen-E0"), ("FetchPush", "gen-E2")]
    )
    assert len(ablation.select(grid, controls="all")) == sum(len(c.settings) for c in grid.controls)
    for kwargs, message in [
        ({"tasks": "FetchPsh"}, "unknown task"),
        ({"exps": "E4"}, "unknown experiment"),
        ({"controls": "alpha0"}, "unknown control"),
        ({"only": "main", "controls": "baselines"}, "--only main"),
        ({"only": "controls", "exps": "E0"}, "--only controls"),
    ]:
        with pytest.raises(ValueError, match=message):
            ablation.select(grid, **kwargs)


def test_seed_runs_are_one_run_per_seed_in_seed_order_with_their_own_folders(tmp_path, capsys):
    grid = ablation.parse_grid({
        "seeds": 2, "seed_runs": True, "experiments": ["E0", "E2"], "order": {"experiments": ["E2", "E0"]},
        "tasks": {"PointReach": TINY},
    })  # fmt: skip
    ordered = ablation.ordered(grid, ablation.jobs(grid))
    assert [j.label for j in ordered] == ["E2/seed0", "E0/seed0", "E2/seed1", "E0/seed1"]
    job = ordered[3]
    assert job.folder(tmp_path) == tmp_path / "PointReach" / "E0" / "seed1"
    config = ablation.resolve(job)
    assert (config.seeds, config.seed) == (1, 1)
    vmapped = ablation.jobs(point_grid())
    assert [(j.label, ablation.resolve(j).seeds, ablation.resolve(j).seed) for j in vmapped] == [("E0", 2, 0), ("E2", 2, 0)]
    # the dry run of a grid file lists its one-seed runs
    grid_file = tmp_path / "mine.json"
    grid_file.write_text(json.dumps({"seeds": 1, "seed_runs": True, "experiments": ["E0"], "tasks": {"PointReach": TINY}}))
    assert ablation.main(["--grid", str(grid_file), "--dry-run", "--no-transfer"]) == 0
    out = capsys.readouterr().out
    assert "PointReach         E0/seed0        todo" in out and "--seeds 1 --size full --seed 0" in out


@pytest.mark.parametrize(
    "change, message",
    [
        ({"seed": 3}, "unknown field"),
        ({"tasks": {"FetchPsh": {}}}, "unknown task"),
        ({"experiments": ["E0", "E9"]}, "unknown experiment"),
        ({"controls": {"x": {"exp": "E0", "tasks": {"PointReach": {"workers": 8}}}}}, "use it with exp 'baselines'"),
        ({"controls": {"x": {"exp": "E0", "tasks": {"FetchSlide": {}}}}}, "not a grid task"),
        ({"controls": {"E0": {"exp": "E0", "tasks": {"PointReach": {}}}}}, "main experiment's"),
        ({"controls": {"x": {"exp": "E0", "tasks": {"PointReach": {}}, "sett": {}}}}, "unknown field"),
        ({"seed_runs": "yes"}, "'seed_runs' must be true or false"),
        ({"controls": {"x": {"exp": "E0", "tasks": {"PointReach": {}}, "versus": ["E2"]}}}, "'versus': 'E2' is not a main"),
        ({"controls": {"x": {"exp": "E0", "tasks": {"PointReach": {}}, "versus": "E0"}}}, "expected a list of names"),
    ],
)
def test_bad_grid_files(change, message):
    data = {"seeds": 1, "experiments": ["E0"], "tasks": {"PointReach": {}}, **change}
    with pytest.raises(ValueError, match=message):
        ablation.parse_grid(data)


def test_states_skip_done_flag_stale_resume_interrupted(tmp_path, capsys):
    grid = point_grid(**{"gen-E0": {"exp": "E0", "set": {"env.goal_box": LEFT_HALF}, "tasks": {"PointReach": {}}}})
    e0, e2, gen = ablation.jobs(grid)
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    # a reworded description is no other run: nothing trains by it
    reworded = cfg.to_dict(ablation.resolve(e0))
    reworded["description"] = "E0, described in other words"
    write_results(e0, e0.folder(results_dir), reworded)
    stale = cfg.to_dict(ablation.resolve(e2))
    stale["epochs"] = 7
    stale["description"] = "E2, described in other words"
    write_results(e2, e2.folder(results_dir), stale)
    gen.folder(runs_dir).mkdir(parents=True)
    (gen.folder(runs_dir) / run.CONFIG_FILE).write_text("{}")
    assert ablation.state(e0, runs_dir, results_dir) == (ablation.DONE, [])
    where, diff = ablation.state(e2, runs_dir, results_dir)
    assert where == ablation.STALE and diff == ["epochs: saved 7, now 2"]
    assert ablation.state(gen, runs_dir, results_dir) == (ablation.RESUME, [])
    grid_file = tmp_path / "grid.json"
    grid_file.write_text(json.dumps({"seeds": 2, "experiments": ["E0", "E2", "E3"], "tasks": {"PointReach": TINY}}))
    argv = ["--grid", str(grid_file), "--runs-dir", str(runs_dir), "--results-dir", str(results_dir)]
    assert ablation.main([*argv, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "3 pairs: 1 todo, 0 resume, 1 done, 1 stale" in out
    assert "epochs: saved 7, now 2" in out
    line = next(x for x in out.splitlines() if x.split()[1] == "E3")
    assert "todo" in line and "--exp E3 --env PointReach --seeds 2 --size full" in line and "--set epochs=2" in line
    assert not ablation.jobs(ablation.load_grid(grid_file))[2].folder(runs_dir).exists()
    assert ablation.main([*argv, "--dry-run", "--set", "epochs=3"]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"seeds": 2, "experiments": ["E0"], "tasks": {"PointReach": {"env.goal_box": [0, 2, 0, 1]}}})
    )
    assert ablation.main(["--grid", str(bad), "--dry-run"]) == 2
    assert "goal_box" in capsys.readouterr().err


# ---------------------------------------------------------------- the generalization option


def test_main_fetch_experiments_and_generalization_controls_are_played_on_the_original_after_training(
    tmp_path, monkeypatch, capsys
):
    grid_file = tmp_path / "grid.json"
    grid_file.write_text(json.dumps({
        "seeds": 2, "experiments": ["E0", "E2"], "tasks": {"FetchReach": TINY, "PointReach": TINY},
        "controls": {
            "E1-alpha0": {"exp": "E1", "set": {"replay.alpha": 0.0}, "tasks": {"FetchReach": {}}},
            "gen-E0": {"exp": "E0", "set": {"env.goal_box": [-0.15, 0.15, -0.15, 0.0]},
                       "tasks": {"FetchReach": {}, "PointReach": {"env.goal_box": LEFT_HALF}}},
        },
    }))  # fmt: skip
    grid = ablation.load_grid(grid_file)
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    python = tmp_path / "ref-python"
    python.write_text("")
    argv = ["--grid", str(grid_file), "--runs-dir", str(runs_dir), "--results-dir", str(results_dir)]
    argv += ["--original-python", str(python), "--transfer-episodes", "7"]
    commands = []

    def fake_run(command, **kwargs):
        """Records the command; a phes_jax.run leaves the files copy_results reads (and a checkpoint folder)."""
        commands.append(command)
        if command[2] == "phes_jax.run":
            out = Path(command[command.index("--out") + 1])
            job = next(j for j in ablation.jobs(grid) if j.folder(runs_dir) == out)
            write_results(job, out)
            (out / runlog.CSV).write_text("")
            (out / "checkpoints").mkdir()
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(ablation.subprocess, "run", fake_run)
    reach_e2 = next(j for j in ablation.jobs(grid) if (j.task, j.name) == ("FetchReach", "E2"))
    write_results(reach_e2, reach_e2.folder(results_dir))  # done before, without a transfer and its run folder
    assert ablation.main(argv) == 1
    assert "FetchReach E2 (no transfer.json, and neither a run folder nor a policy.msgpack to play it from" in (
        capsys.readouterr().err
    )
    plays = [c for c in commands if c[2] == "phes_jax.evaluate"]
    # FetchReach E0 and the goal-box control (evaluate plays both its regions): not PointReach, not the alpha
    # control, not the done E2 without a run folder
    assert [c[3] for c in plays] == [str(runs_dir / "FetchReach" / name) for name in ("E0", "gen-E0")]
    for play, name in zip(plays, ("E0", "gen-E0")):
        assert play[play.index("--out") + 1] == str(results_dir / "FetchReach" / name / ablation.TRANSFER_FILE)
        assert play[play.index("--original-python") + 1] == str(python)
        assert play[play.index("--episodes") + 1] == "7"
        assert "--region" not in play  # a goal-box run plays both regions by default
    # every finished run's policy file is written into its results folder, right after its results are copied
    trained_folders = [c[c.index("--out") + 1] for c in commands if c[2] == "phes_jax.run"]
    written = [c for c in commands if c[2] == "phes_jax.policy"]
    assert [c[3] for c in written] == trained_folders
    for c in written:
        job = next(j for j in ablation.jobs(grid) if str(j.folder(runs_dir)) == c[3])
        assert c[c.index("--out") + 1] == str(job.folder(results_dir) / ablation.POLICY_FILE)
        trained_at = next(i for i, d in enumerate(commands) if d[2] == "phes_jax.run" and d[d.index("--out") + 1] == c[3])
        assert commands.index(c) == trained_at + 1
    trained = [c[c.index("--env") + 1] + " " + c[c.index("--exp") + 1] for c in commands if c[2] == "phes_jax.run"]
    assert sorted(trained) == ["FetchReach E0", "FetchReach E0", "FetchReach E1", "PointReach E0", "PointReach E0",
                               "PointReach E2"]  # fmt: skip
    jobs = {(j.task, j.name): j for j in ablation.jobs(grid)}
    assert [ablation.transfer_reserve(jobs[k]) for k in [("FetchReach", "E0"), ("FetchReach", "gen-E0"),
            ("FetchReach", "E1-alpha0"), ("PointReach", "gen-E0")]] == [60.0, 120.0, 0.0, 0.0]  # fmt: skip

    # a done pair whose run folder is still there gets its transfer without training again
    commands.clear()
    shutil.rmtree(results_dir / "FetchReach" / "E2")
    write_results(reach_e2, reach_e2.folder(results_dir))
    (reach_e2.folder(runs_dir) / "checkpoints").mkdir(parents=True)
    assert ablation.main([*argv, "--tasks", "FetchReach", "--exps", "E2"]) == 0
    assert [c[2] for c in commands] == ["phes_jax.evaluate"]
    # so does a done generalization control
    commands.clear()
    (results_dir / "FetchReach" / "gen-E0" / ablation.TRANSFER_FILE).unlink(missing_ok=True)
    assert ablation.main([*argv, "--tasks", "FetchReach", "--controls", "gen-E0"]) == 0
    assert [(c[2], c[3]) for c in commands] == [("phes_jax.evaluate", str(runs_dir / "FetchReach" / "gen-E0"))]
    # a done pair whose run folder is gone is played from the policy file in its results
    commands.clear()
    shutil.rmtree(runs_dir / "FetchReach" / "E2")
    (results_dir / "FetchReach" / "E2" / ablation.TRANSFER_FILE).unlink(missing_ok=True)
    (results_dir / "FetchReach" / "E2" / ablation.POLICY_FILE).write_bytes(b"")
    assert ablation.main([*argv, "--tasks", "FetchReach", "--exps", "E2"]) == 0
    assert [(c[2], c[3]) for c in commands] == [("phes_jax.evaluate", str(results_dir / "FetchReach" / "E2"))]
    # a grid that plays its controls plays the alpha control too (still not PointReach's: not a Fetch task)
    played = ablation.parse_grid({**json.loads(grid_file.read_text()), "play_controls": True})
    assert [(j.task, j.name) for j in ablation.jobs(played) if ablation.transfers(j)] == [
        ("FetchReach", n) for n in ("E0", "E2", "E1-alpha0", "gen-E0")]
    with pytest.raises(cfg.ConfigError, match="'play_controls' must be true or false"):
        ablation.parse_grid({**json.loads(grid_file.read_text()), "play_controls": "yes"})
    # without the side environment the grid stops before running anything, unless told to leave transfers out
    commands.clear()
    missing = [*argv[:-4], "--original-python", str(tmp_path / "nowhere")]
    assert ablation.main([*missing, "--tasks", "FetchReach"]) == 2
    assert "does not exist: make reference-venv" in capsys.readouterr().err and not commands
    assert ablation.main([*missing, "--tasks", "PointReach"]) == 0  # nothing to transfer there


@pytest.mark.parametrize(
    "box, message",
    [
        ([0.0, 1.0, 0.0], "four numbers"),
        ([0.0, "1", 0.0, 1.0], "four numbers"),
        ([0.5, 0.2, 0.0, 1.0], "x_min < x_max"),
        ([0.0, 0.5, 0.3, 0.3], "y_min < y_max"),
        ([-1.2, 0.0, -1.0, 1.0], "outside the goal range"),
        ([-1.0, 1.0, -1.0, 1.0], "covers the whole goal range"),
        ([0.0, float("nan"), 0.0, 1.0], "four numbers"),
    ],
)
def test_goal_box_must_be_a_proper_part_of_the_goal_range(box, message):
    with pytest.raises(ConfigError, match=message):
        envs.make("PointReach", goal_box=box)


def test_fetch_goal_box_is_checked_against_the_target_range():
    ok = replace_config(TASKS["FetchSlide"], {"goal_box": [-0.3, 0.0, -0.3, 0.3]})
    assert ok.goal_box == (-0.3, 0.0, -0.3, 0.3)  # JSON lists become tuples: the config stays immutable
    with pytest.raises(ConfigError, match=r"outside the goal range \[-0.15, 0.15\]"):
        replace_config(TASKS["FetchPush"], {"goal_box": [-0.3, 0.0, -0.15, 0.15]})


def draw_goals(env, n, heldout):
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    return np.asarray(jax.jit(jax.vmap(lambda k: env.reset(k, heldout).obs["desired_goal"]))(keys))


def test_point_goals_come_from_the_box_and_heldout_goals_uniformly_from_the_rest():
    box = (-0.5, 1.0, -1.0, 0.25)  # held out: x < -0.5 (area 1.0) and y > 0.25 for x >= -0.5 (area 1.125)
    env = envs.make("PointReach", goal_box=list(box))
    n = 8000
    train_goals = draw_goals(env, n, False)
    assert np.all((train_goals[:, 0] >= box[0]) & (train_goals[:, 0] <= box[1]))
    assert np.all((train_goals[:, 1] >= box[2]) & (train_goals[:, 1] <= box[3]))
    # uniform in the box: each coordinate's mean and spread are the box's (sd of the mean < 0.005)
    assert np.allclose(train_goals.mean(0), [0.25, -0.375], atol=0.02)
    assert np.allclose(train_goals.std(0), [1.5 / np.sqrt(12), 1.25 / np.sqrt(12)], atol=0.02)
    held = draw_goals(env, n, True)
    inside = (held[:, 0] >= box[0]) & (held[:, 0] <= box[1]) & (held[:, 1] >= box[2]) & (held[:, 1] <= box[3])
    assert not inside.any() and np.all(np.abs(held) <= 1.0)
    # uniform over the L-shaped rest: the left strip holds 1.0 / 2.125 of it (binomial sd 0.0056)
    assert abs(np.mean(held[:, 0] < box[0]) - 1.0 / 2.125) < 0.025
    top = held[held[:, 0] >= box[0]]
    assert abs(top[:, 0].mean() - 0.25) < 0.03 and abs(top[:, 1].mean() - 0.625) < 0.02
    # the flag may be traced: a vmapped mix follows it per env
    keys = jax.random.split(jax.random.PRNGKey(2), 200)
    flags = jnp.arange(200) % 2 == 1
    mixed = np.asarray(jax.jit(jax.vmap(env.reset))(keys, flags).obs["desired_goal"])
    assert np.all(mixed[::2, 1] <= box[3]) and np.all((mixed[1::2, 0] < box[0]) | (mixed[1::2, 1] > box[3]))


def test_heldout_goals_without_a_box_are_an_error():
    with pytest.raises(ValueError, match="need a goal_box"):
        envs.make("PointReach").reset(jax.random.PRNGKey(0), True)


def test_fetch_goals_move_only_in_xy():
    # PickAndPlace: its goal heights are random too (half in the air), and must not change with the box
    env = envs.make("FetchPickAndPlace", goal_box=[-0.15, 0.0, 0.05, 0.15])
    plain = envs.make("FetchPickAndPlace")
    keys = jax.random.split(jax.random.PRNGKey(3), 500)
    grip = np.asarray(env._initial_grip)
    heights = np.asarray(jax.jit(jax.vmap(plain.sample_goal))(keys))[:, 2]
    for heldout, slack in ((False, 1e-6), (True, -1e-6)):  # float32 rounding at the box edges
        goals = np.asarray(jax.jit(jax.vmap(lambda k: env.sample_goal(k, heldout)))(keys))
        x, y = (goals[:, :2] - grip[:2]).T
        in_box = (x >= -0.15 - slack) & (x <= 0.0 + slack) & (y >= 0.05 - slack) & (y <= 0.15 + slack)
        assert np.all(in_box != heldout) and np.all(np.abs([x, y]) <= 0.15 + 1e-6)
        assert np.array_equal(goals[:, 2], heights) and np.ptp(heights) > 0.1


def test_trainer_evaluates_on_training_and_heldout_goals():
    data = cfg.merge(cfg.load_preset("E0"), cfg.load_preset("cpu"))
    for key, value in {**TINY, "env": "PointReach", "env.goal_box": LEFT_HALF, "eval_episodes": 40}.items():
        data = cfg.set_key(data, key, value)
    trainer = train.make_train(cfg.from_dict(data))
    state = trainer.init(jax.random.PRNGKey(0), trainer.config.hparams)
    metrics, test = jax.jit(trainer.evaluate)(state.agent, jax.random.PRNGKey(1))
    goals = np.asarray(test.goal[:, 0])
    assert goals.shape == (80, 2)
    assert np.all(goals[:40, 0] <= 0.0) and np.all(goals[40:, 0] > 0.0)  # training half, then the held-out half
    assert {"eval/success", "eval/heldout_success", "eval/final_distance", "eval/heldout_final_distance"} <= set(
        metrics
    )
    final = np.linalg.norm(np.asarray(test.ag[:, -1] - test.goal[:, -1]), axis=-1)
    assert float(metrics["eval/heldout_final_distance"]) == pytest.approx(final[40:].mean(), rel=1e-5)
    assert float(metrics["eval/final_distance"]) == pytest.approx(final[:40].mean(), rel=1e-5)


# ---------------------------------------------------------------- attention inputs


def test_the_driver_reads_the_attention_of_every_run_with_attention_in_either_half(tmp_path, monkeypatch):
    critic = {"exp": "E0", "set": {"network.kind": "attention-critic"}, "tasks": {"PointReach": {}}}
    grid = point_grid(**{"E0-critic": critic})
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    plotted = []

    def fake_run(command, **kwargs):
        """A phes_jax.run that logs every epoch; the policy file and attention plot commands only recorded."""
        if command[2] == "phes_jax.run":
            out = Path(command[command.index("--out") + 1])
            write_results(next(j for j in ablation.jobs(grid) if j.folder(runs_dir) == out), out)
            (out / "metrics.csv").write_text("")
        elif command[2] == "experiments.attention_plot":
            plotted.append(Path(command[3]).name)  # the run folder
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(ablation.subprocess, "run", fake_run)
    for job in ablation.jobs(grid):
        outcome = ablation.execute(job, runs_dir, results_dir, resume=False, transfer=None)
        assert outcome.finished and outcome.status == 0, job.label
    assert sorted(plotted) == ["E0-critic", "E2"]


def test_recent_inputs_are_the_last_stored_episodes_across_the_ring_end():
    storage = storage_lib.init(capacity_episodes=4, episode_length=2, obs_size=1, goal_size=1, action_size=1)
    for i in range(5):  # the fifth episode overwrites slot 0
        marks = jnp.full((1, 3, 1), float(i))
        episodes = Episodes(obs=marks, ag=marks, goal=marks[:, :2], action=marks[:, :2])
        storage, _ = storage_lib.write(storage, episodes)
    obs, goal = attention_plot.recent_inputs(storage, 2)
    assert np.asarray(obs).ravel().tolist() == [4.0, 4.0, 3.0, 3.0]  # newest first, the final obs left out
    assert np.asarray(goal).ravel().tolist() == [4.0, 4.0, 3.0, 3.0]
    with pytest.raises(ValueError, match="holds 4 episodes"):
        attention_plot.recent_inputs(storage, 5)


# ---------------------------------------------------------------- the report, on fabricated results

STEPS_PER_EPOCH = 128_000
E0_FINAL = [0.2, 0.0, 0.4, 0.2, 0.2]  # IQM 0.2
E1_FINAL = [0.6, 1.0, 0.4, 0.6, 0.4]  # IQM 0.533: sorted (0.4, 0.4, 0.6, 0.6, 1.0), the middle three
REPS = 1000
# final policies on MJX and on the original, per seed: E0 keeps its success, E1 loses more than a fifth
TRANSFERS = {
    "E0": ([0.9, 0.8, 0.9, 1.0, 0.9], [0.9, 0.8, 0.8, 1.0, 0.9]),
    "E1": ([1.0, 1.0, 0.9, 1.0, 1.0], [0.6, 0.6, 0.9, 0.7, 0.7]),  # change per seed (-.4 -.4 0 -.3 -.3): IQM -0.333
}


# gen-E0's final policies in both goal regions, per seed: (MJX, original)
GEN_TRANSFER = {
    "train": ([0.9, 1.0, 0.8, 1.0, 0.9], [0.9, 1.0, 0.9, 1.0, 0.8]),
    "heldout": ([0.4, 0.2, 0.3, 0.5, 0.4], [0.1, 0.2, 0.3, 0.2, 0.1]),  # IQM of the middle three: 0.367 and 0.167
}


def fabricate(results_dir, grid, task, name, finals, *, config_change=None, heldout=None):
    """A results folder with ``finals [epochs][seeds]`` eval success and known timings."""
    job = next(j for j in ablation.jobs(grid) if (j.task, j.name) == (task, name))
    rows = []
    for e, values in enumerate(finals, start=1):
        for s, v in enumerate(values):
            row = {
                "epoch": e, "seed": s, report.SUCCESS: v, f"{report.SUCCESS}@0.07": min(1.0, v + 0.1),
                runlog.STEP_KEY: STEPS_PER_EPOCH * e, "time/sps": 5000.0 + 10 * e, "time/wall_s": 60.0 * e,
            }  # fmt: skip
            if heldout is not None:
                row[report.HELDOUT_SUCCESS] = heldout[e - 1][s]
            rows.append(row)
    folder = job.folder(results_dir)
    folder.mkdir(parents=True)
    (folder / runlog.JSONL).write_text("".join(json.dumps(r) + "\n" for r in rows))
    config = cfg.to_dict(ablation.resolve(job))
    config.update(config_change or {})
    (folder / run.CONFIG_FILE).write_text(json.dumps(config))
    summary = report.summarize(rows, {"params": {"total": 280_325}, "device": "fabricated"})
    report.write_summary(folder / run.SUMMARY_FILE, summary)


def exact_bootstrap_interval(values, statistic):
    """The 2.5/97.5% percentiles of ``statistic`` over all n^n equally likely resamples, and their margin.

    The margin is how far the cumulative probability at each percentile's plateau
    edges lies from 2.5% / 97.5%: a bootstrap of ``REPS`` resamples (sd of the
    empirical CDF there ~0.005 at 1000) lands on the same plateau when it is > 0.015.
    """
    stats = np.array([statistic(np.array(c)) for c in itertools.product(values, repeat=len(values))])
    low, high = np.percentile(stats, [2.5, 97.5])
    margin = min(
        min(abs(np.mean(stats < q) - p), abs(np.mean(stats <= q) - p)) for q, p in ((low, 0.025), (high, 0.975))
    )
    return low, high, margin


def middle_three_mean(x):
    return np.sort(x)[1:4].mean()


def test_bootstrap_intervals_do_not_depend_on_numpys_global_rng():
    # rliable draws its resampling indices from np.random: the report's intervals must not move with what ran before
    x, y = np.array([[0.7], [0.9], [0.8]]), np.array([[0.84], [0.92], [0.98], [0.75]])
    found = set()
    for outside in range(4):
        np.random.seed(outside)
        found.add((ablation_report.improvement(x, y, 200, 0), ablation_report.iqm(y[:, 0], 200, 0)))
    assert len(found) == 1, found
    np.random.seed(5)
    expected = np.random.random(3)
    np.random.seed(5)
    ablation_report.improvement(x, y, 200, 0)
    np.testing.assert_array_equal(np.random.random(3), expected)  # the caller's global state is left as it was


@pytest.fixture(scope="module")
def fabricated(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    grid = ablation.load_grid()
    results = base / "results"
    ramp = lambda final, means: [[m] * 5 for m in means] + [final]  # noqa: E731
    fabricate(results, grid, "FetchPush", "E0", ramp(E0_FINAL, [0.1, 0.3, 0.5]))
    fabricate(results, grid, "FetchPush", "E1", ramp(E1_FINAL, [0.2, 0.85, 0.92]))  # 90% at epoch 3
    fabricate(results, grid, "FetchPush", "E2", ramp(E0_FINAL, [0.1, 0.2, 0.3]), config_change={"seed": 9})
    fabricate(results, grid, "FetchPush", "E1-alpha0", ramp(E1_FINAL, [0.2, 0.3, 0.4]))
    push = [[0.5] * 5] * 19 + [[0.99, 1.0, 1.0, 0.99, 1.0]] + [[1.0] * 5] * 10  # median CI at epoch 20: [0.99, 1]
    fabricate(results, grid, "FetchPush", "baselines", push)
    pick = [[0.3] * 5] * 34 + [[0.5, 0.6, 0.6, 0.7, 0.8]] + [[0.8] * 5] * 15  # median CI at epoch 35: [0.5, 0.8]
    fabricate(results, grid, "FetchPickAndPlace", "baselines", pick)
    train_region = ramp([0.8, 1.0, 0.8, 1.0, 0.8], [0.5, 0.6, 0.7])
    held = ramp([0.2, 0.4, 0.4, 0.6, 0.2], [0.1, 0.2, 0.3])  # drop per seed (0.6, 0.6, 0.4, 0.4, 0.6): IQM 0.533
    fabricate(results, grid, "FetchPush", "gen-E0", train_region, heldout=held)
    fabricate(results, grid, "FetchPush", "gen-E2", train_region, heldout=ramp([1.0] * 5, [0.5, 0.6, 0.7]))
    (results / "FetchPush" / "gen-E0" / ablation.TRANSFER_FILE).write_text(json.dumps({
        "env": "FetchPush", "epoch": 4, "episodes": 100, "seed": 0, "runs": [f"seed {i}" for i in range(5)],
        "goal_box": [-0.15, 0.15, -0.15, 0.0], "regions": {
            region: {"mjx": {"success": mjx, "physics": "mjx-warp"}, "gymnasium": {"success": original}}
            for region, (mjx, original) in GEN_TRANSFER.items()
        },
    }))  # fmt: skip
    for name, (mjx, original) in TRANSFERS.items():
        (results / "FetchPush" / name / ablation.TRANSFER_FILE).write_text(json.dumps({
            "env": "FetchPush", "epoch": 4, "episodes": 100, "seed": 0, "runs": [f"seed {i}" for i in range(5)],
            "mjx": {"success": mjx, "mean": float(np.mean(mjx)), "physics": "mjx-warp"},
            "gymnasium": {"success": original, "mean": float(np.mean(original)), "env_id": "FetchPush-v4"},
        }))  # fmt: skip
    previous = results / ablation_report.REPORT
    previous.write_text(
        f"old text\n{ablation_report.CONCLUSION_START}\nThe human wrote this.\n{ablation_report.CONCLUSION_END}\n"
    )
    (results / "stale_figure.png").write_bytes(b"")
    path = ablation_report.build(results, grid, reps=REPS)
    return results, path.read_text()


def table_row(text, section, name):
    block = text.split(section, 1)[1]
    return next(line for line in block.splitlines() if line.startswith(f"| {name} |")).split(" | ")


def test_report_table_matches_hand_computation(fabricated):
    _, text = fabricated
    low, high, margin = exact_bootstrap_interval(E1_FINAL, middle_three_mean)
    assert margin > 0.015 and (low, high) == pytest.approx((0.4, 0.8667), abs=1e-4)  # inside [min, max]
    e1 = table_row(text, "### FetchPush", "E1")
    assert e1[3] == f"{middle_three_mean(np.array(E1_FINAL)):.3f} [{low:.3f}, {high:.3f}]" == "0.533 [0.400, 0.867]"
    # 90% at epoch 3, 60 s an epoch; median SPS over 4 epochs
    assert e1[5:9] == ["3", f"{3 * STEPS_PER_EPOCH:,}", "3.0 min", "5,025"]
    assert e1[9:11] == ["4.0 min", "280,325 |"]
    e0 = table_row(text, "### FetchPush", "E0")
    low, high, _ = exact_bootstrap_interval(E0_FINAL, middle_three_mean)
    assert e0[3] == f"0.200 [{low:.3f}, {high:.3f}]"
    assert e0[4] == "0.300 [{:.3f}, {:.3f}] @ 0.07 m".format(
        *exact_bootstrap_interval(np.array(E0_FINAL) + 0.1, middle_three_mean)[:2]
    )
    assert e0[5:8] == ["not reached", "not reached", "not reached"]
    # P(E1 > E0): 24 of the 25 seed pairs won and one tie (0.4 vs 0.4) counted half
    assert "P(E1 > E0) = 0.960 [" in text
    assert "E1 vs E0: final success IQM 0.533 [0.400, 0.867] vs 0.200 [" in text
    assert "epoch of 90% mean success: 3 vs not reached" in text
    # every E1 seed first evaluates at 90% at epoch 3, no E0 seed ever: every pair won, in every resample
    assert "epoch of 90% mean success: 3 vs not reached; each seed's first evaluation at 90%: P(E1 in fewer env " \
           "steps than E0) = 1.000 [1.000, 1.000], above 0.5." in text  # fmt: skip
    # neither E2 nor E0 gets there: every pair a tie
    assert "P(E2 in fewer env steps than E0) = 0.500 [0.500, 0.500], contains 0.5." in text


def test_a_seeds_first_90_percent_counts_a_rounded_evaluation_and_never_is_slowest():
    rows = [
        {"epoch": e, "seed": s, report.SUCCESS: v, runlog.STEP_KEY: 1000 * e}
        for e, values in enumerate([[0.5, 0.2, 0.9], [0.8999999761581421, 0.4, 0.95], [0.7, 0.6, 1.0]], start=1)
        for s, v in enumerate(values)
    ]  # fmt: skip
    run_ = ablation_report.Run("FetchPush", "E1", rows, {"seeds": 3}, {}, None)
    np.testing.assert_array_equal(run_.first_steps(), [2000, np.inf, 1000])  # 45 of 50 in float32 is 90%


def test_report_baselines_generalization_controls_and_missing(fabricated):
    results, text = fabricated
    assert "FetchPush (8 workers here, 8 published): at epoch 20 our median success is 1.000 [0.990, 1.000] " \
           "against the published 0.98: ahead." in text  # fmt: skip
    assert "FetchPickAndPlace (16 workers here, 16 published): at epoch 35 our median success is " \
           "0.600 [0.500, 0.800] against the published 0.90: behind." in text  # fmt: skip
    generalization = text.split("## Generalization", 1)[1].split("\n## ", 1)[0]
    gen = table_row(generalization, "### FetchPush", "gen-E0")
    low, high, margin = exact_bootstrap_interval([-0.6, -0.6, -0.4, -0.4, -0.6], middle_three_mean)
    assert margin > 0.015
    assert gen[1:3] == ["5", "[-0.15, 0.15, -0.15, 0.0]"] and gen[5] == f"-0.533 [{low:.3f}, {high:.3f}]"
    assert gen[6] == "- |"  # the reference itself
    # gen-E2 changes by (+0.2, 0, +0.2, 0, +0.2): IQM 0.133, every seed above every gen-E0 seed
    assert table_row(generalization, "### FetchPush", "gen-E2")[5:] == ["0.133 [0.000, 0.200]", "1.000 [1.000, 1.000] |"]
    assert "gen-E2 vs gen-E0: held-out success IQM 1.000 [1.000, 1.000] vs 0.333 [" in generalization
    assert "P(gen-E2 > gen-E0) = 1.000 [1.000, 1.000], above 0.5" in generalization
    assert "P(gen-E2 drops less than gen-E0) = 1.000 [1.000, 1.000], above 0.5" in generalization
    assert "![FetchPush training region and held-out goals](generalization_FetchPush.png)" in generalization
    # gen-E0 played in both regions (the vmapped seeds' one transfer.json); gen-E2 not yet
    played = {r[1]: r for r in (line.split(" | ") for line in generalization.splitlines()) if r[0] == "| gen-E0"
              and len(r) > 8}  # fmt: skip
    assert played["training region"][2:5] == ["5 of 5", "4", "100"]
    assert played["held-out goals"][5].startswith("0.367 [") and played["held-out goals"][6].startswith("0.167 [")
    assert "Not played on the original in both goal regions yet: gen-E2." in generalization
    assert "Each seed run" not in generalization  # no seed runs in this grid
    assert (
        "E1-alpha0 vs E1: final success IQM 0.533 [0.400, 0.867] vs 0.533 [0.400, 0.867]: the intervals overlap" in text
    )
    # a control's sentence carries the speed of learning too: one E1-alpha0 seed (final 1.0) first reaches 90% at
    # epoch 4, after every E1 seed (epoch 3), the others never
    assert "contains 0.5; each seed's first evaluation at 90%: P(E1-alpha0 in fewer env steps than E1) = 0.000 " \
           "[0.000, 0.000], below 0.5." in text  # fmt: skip
    missing = text.split("## Missing", 1)[1]
    for task, name in [
        ("FetchPush", "E3"),
        ("FetchSlide", "E0"),
        ("FetchPush", "E0-nohindsight"),
        ("FetchSlide", "baselines"),
    ]:
        assert f"| {task} | {name} | not run |" in missing
    assert "| FetchPush | E2 | made with another config than the grid's: seed: saved 9, now 0 |" in missing
    assert "Needs every main experiment on at least two non-sanity tasks; all present on: none." in text
    # the hand-written conclusion survives the rebuild; figures are the report's own, the stale one is gone
    assert "The human wrote this." in text and "old text" not in text
    figures = sorted(p.name for p in results.glob("*.png"))
    assert figures == ["baselines_vs_published.png", "curves_FetchPush.png", "generalization_FetchPush.png",
                       "probability_of_improvement.png"]
    for name in figures:
        assert f"]({name})" in text


def test_report_transfer_table_and_findings(fabricated):
    _, text = fabricated
    section = text.split("## The policies on the original environments", 1)[1].split("\n## ", 1)[0]
    rows = [line.split(" | ") for line in section.splitlines() if line.startswith("| FetchPush |")]
    e0, e1 = (next(r for r in rows if r[1] == name) for name in ("E0", "E1"))
    assert e0[2:4] == ["4", "100"] and e0[7:] == ["0 of 5", "mjx-warp |"]
    assert e1[4].startswith("1.000 [") and e1[5].startswith(f"{middle_three_mean(np.array(TRANSFERS['E1'][1])):.3f} [")
    low, high, margin = exact_bootstrap_interval([-0.4, -0.4, 0.0, -0.3, -0.3], middle_three_mean)
    assert margin > 0.015 and e1[6] == f"-0.333 [{low:.3f}, {high:.3f}]" == "-0.333 [-0.400, -0.100]"
    assert e1[7] == "4 of 5"  # 0.9 of 0.9 keeps more than four fifths
    assert "FetchPush E1 loses more than a fifth of its success on the original: mean over seeds 0.980 on MJX, " \
           "0.700 on the original." in section  # fmt: skip
    assert "FetchPush E0 loses" not in section
    assert "Not played on the original yet: FetchPush E2." in section


def test_report_transfer_row_of_a_policy_played_on_the_original_only(tmp_path):
    grid = ablation.load_grid()
    fabricate(tmp_path, grid, "FetchPickAndPlace", "E3", [[0.5] * 5, [0.9] * 5])
    original = [0.94, 0.88, 0.84, 0.91, 0.88]  # IQM of the middle three: 0.890
    (tmp_path / "FetchPickAndPlace" / "E3" / ablation.TRANSFER_FILE).write_text(json.dumps({
        "env": "FetchPickAndPlace", "epoch": 2, "episodes": 100, "seed": 0, "runs": [f"seed {i}" for i in range(5)],
        "gymnasium": {"success": original, "mean": float(np.mean(original)), "env_id": "FetchPickAndPlace-v4"},
    }))  # fmt: skip
    text = ablation_report.build(tmp_path, grid, reps=REPS).read_text()
    section = text.split("## The policies on the original environments", 1)[1].split("\n## ", 1)[0]
    row = next(line for line in section.splitlines() if line.startswith("| FetchPickAndPlace | E3 |")).split(" | ")
    assert row[2:5] == ["2", "100", "not played"] and row[5].startswith("0.890 [") and row[6:] == ["-", "-", "- |"]
    assert "Played on the original only, not on their MJX env: FetchPickAndPlace E3." in section
    assert "Not played on the original yet" not in section


def test_report_statistics_equal_rliables_to_the_bit():
    """The report's IQM and probability of improvement are rliable's, on ties, unequal sample sizes, equal
    columns and several tasks; the bootstrap calls them on every resample."""
    from rliable import metrics

    rng = np.random.default_rng(0)
    for trial in range(300):
        runs_x, runs_y, tasks = rng.integers(1, 9), rng.integers(1, 9), rng.integers(1, 4)
        x = rng.integers(0, 5, (runs_x, tasks)) / 4.0 if trial % 2 else rng.uniform(0, 1, (runs_x, tasks))
        y = rng.integers(0, 5, (runs_y, tasks)) / 4.0 if trial % 2 else rng.uniform(0, 1, (runs_y, tasks))
        if trial % 7 == 0:
            y = x.copy()
        assert ablation_report._iqm(x)[0] == metrics.aggregate_iqm(x), x
        assert ablation_report._improvement(x, y) == metrics.probability_of_improvement(x, y), (x, y)
    assert ablation_report._improvement(np.array([[1.0], [0.0]]), np.array([[0.0], [0.0]])) == 0.75  # 2 wins, 2 ties
    with pytest.raises(ValueError, match="NaN"):
        ablation_report.improvement(np.array([[np.nan], [1.0]]), np.array([[0.0], [1.0]]), 10, 0)


def test_report_of_no_results_lists_every_pair_as_not_run(tmp_path):
    grid = ablation.load_grid()
    text = ablation_report.build(tmp_path, grid).read_text()
    missing = text.split("## Missing", 1)[1]
    assert missing.count("| not run |") == len(ablation.jobs(grid)) == 25
    assert ablation_report.CONCLUSION_PLACEHOLDER in text and not list(tmp_path.glob("*.png"))


# ---------------------------------------------------------------- a tiny real grid, end to end


@pytest.mark.slow
def test_tiny_pointreach_grid_end_to_end(tmp_path):
    grid_file = tmp_path / "grid.json"
    grid_file.write_text(json.dumps({
        "seeds": 2, "experiments": ["E2"], "tasks": {"PointReach": TINY},
        "controls": {"gen-E0": {"exp": "E0", "set": {"env.goal_box": LEFT_HALF}, "tasks": {"PointReach": {}}}},
    }))  # fmt: skip
    results, runs_dir = tmp_path / "results", tmp_path / "runs"
    argv = [sys.executable, "-m", "experiments.ablation", "--grid", str(grid_file)]
    argv += ["--runs-dir", str(runs_dir), "--results-dir", str(results)]
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=root, env=FAST_ENV, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert sorted(p.name for p in (results / "PointReach" / "E2").iterdir()) == [
        ablation.ATTENTION_FILE, run.CONFIG_FILE, runlog.CSV, runlog.JSONL, ablation.POLICY_FILE, run.SUMMARY_FILE,
    ]  # fmt: skip
    assert sorted(p.name for p in (results / "PointReach" / "gen-E0").iterdir()) == sorted(
        [*ablation.RESULT_FILES, ablation.POLICY_FILE]
    )
    assert policy.read(results / "PointReach" / "E2" / ablation.POLICY_FILE).spec.runs == ("seed 0", "seed 1")
    rows = runlog.read_rows(results / "PointReach" / "gen-E0")
    assert len(rows) == 4 and all(0.0 <= r[report.HELDOUT_SUCCESS] <= 1.0 for r in rows)
    attention = json.loads((results / "PointReach" / "E2" / ablation.ATTENTION_FILE).read_text())
    weights = np.asarray(attention["weights"])
    assert weights.shape == (2, 1, 2, 2, 2)  # seeds, blocks, heads, state tokens (pos, vel), goal tokens
    assert np.allclose(weights.sum(-1), 1.0, atol=1e-5)
    assert attention["state_tokens"] == ["pos", "vel"] and attention["goal_tokens"] == ["goal[0]", "goal[1]"]
    assert (
        attention["epoch"] == 2
        and attention["observations_per_seed"] == 16 * PointReach.default_config().episode_length
    )
    # a second call finds every pair done and runs nothing
    again = subprocess.run(argv, capture_output=True, text=True, cwd=root, env=FAST_ENV, timeout=300)
    assert again.returncode == 0 and "2 pairs: 0 todo, 0 resume, 2 done, 0 stale" in again.stdout
    assert "phes_jax.run:" not in again.stderr
    text = ablation_report.build(results, ablation.load_grid(grid_file), reps=200).read_text()
    assert "![PointReach E2 attention](attention_PointReach_E2.png)" in text
    assert (results / "attention_PointReach_E2.png").stat().st_size > 0
    assert "| gen-E0 | 2 | [-1.0, 0.0, -1.0, 1.0] |" in text
    assert "Every pair of the grid has results." in text


def test_sigterm_stops_the_driver_and_the_pair_it_runs(tmp_path):
    grid_file = tmp_path / "grid.json"
    grid_file.write_text(json.dumps({"seeds": 1, "experiments": ["E0"], "tasks": {"PointReach": {**TINY, "epochs": 10_000}}}))
    argv = [sys.executable, "-m", "experiments.ablation", "--grid", str(grid_file), "--no-transfer"]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--results-dir", str(tmp_path / "results")]
    root = Path(__file__).resolve().parents[1]
    folder = tmp_path / "runs" / "PointReach" / "E0"
    driver = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=root, env=FAST_ENV)
    deadline = time.time() + 300
    while not runlog.read_rows(folder) and driver.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert driver.poll() is None and runlog.read_rows(folder), "the pair should be training"
    with pytest.raises(cfg.ConfigError, match="in use by another run"):
        run.hold_run_folder(folder)
    driver.send_signal(signal.SIGTERM)
    _, err = driver.communicate(timeout=60)
    assert driver.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "stopped by signal 15" in err
    # the pair's process is gone with the driver: its lock on the run folder went with it
    run.hold_run_folder(folder).close()


def test_the_cpu_grids_controls_change_alpha_only():
    cpu_grid = ablation.load_grid(ablation.CPU_GRID)
    jobs = {(j.task, j.name, j.seed): j for j in ablation.jobs(cpu_grid)}
    for control, exp, versus in (("E3-alpha0", "E3", "E2"), ("E1-alpha0", "E1", "E0")):
        spec = next(c for c in cpu_grid.controls if c.name == control)
        assert (spec.exp, spec.versus, [t for t, _ in spec.settings]) == (exp, (versus,), ["FetchPush"])
        for seed in range(cpu_grid.seeds):
            mine, theirs = (flat(ablation.resolve(jobs[("FetchPush", n, seed)])) for n in (control, exp))
            assert {k for k, v in mine.items() if theirs[k] != v} == {"replay.alpha"} and mine["replay.alpha"] == 0.0
            assert mine["replay.kind"] == "phes" and mine["seed"] == seed
        other = flat(ablation.resolve(jobs[("FetchPush", versus, 0)]))
        assert {k for k, v in mine.items() if other[k] != v} >= {"replay.kind", "replay.alpha", "seed"}


def test_the_cpu_grids_seed_runs_are_pooled_into_their_own_section(tmp_path):
    cpu_grid = ablation.load_grid(ablation.CPU_GRID)
    assert cpu_grid.seed_runs and cpu_grid.task_names == ["FetchPush", "FetchPickAndPlace"]
    cpu_results = tmp_path / "cpu"
    finals = {("E0", 0): 0.2, ("E0", 1): 0.5, ("E0", 2): 0.8, ("E2", 0): 0.9, ("E2", 1): 0.7, ("E3", 0): 0.6,
              ("E3-alpha0", 0): 0.4, ("E3-alpha0", 1): 0.3}  # fmt: skip
    for (name, seed), final in finals.items():
        job = next(j for j in ablation.jobs(cpu_grid) if (j.name, j.seed) == (name, seed))
        folder = job.folder(cpu_results)
        folder.mkdir(parents=True)
        rows = [{"epoch": e, "seed": 0, report.SUCCESS: final * e / 2, runlog.STEP_KEY: 8000 * e,
                 "time/sps": 1000.0 + 100 * seed, "time/wall_s": 10.0 * e} for e in (1, 2)]  # fmt: skip
        (folder / runlog.JSONL).write_text("".join(json.dumps(r) + "\n" for r in rows))
        config = cfg.to_dict(ablation.resolve(job))
        if (name, seed) == ("E2", 1):
            config["batch_size"] = 128
        (folder / run.CONFIG_FILE).write_text(json.dumps(config))
        summary = report.summarize(rows, {"params": {"total": 280_325}, "compile_s": 10.0, "device": "cpu"})
        if (name, seed) == ("E0", 1):  # the only run with its host recorded
            summary["host"] = {"cpu": "Some CPU", "cpus": 2}
        report.write_summary(folder / run.SUMMARY_FILE, summary)
        (folder / ablation.TRANSFER_FILE).write_text(json.dumps({
            "env": "FetchPush", "epoch": 2, "episodes": 100, "seed": 0, "runs": ["seed 0"],
            "mjx": {"success": [final], "mean": final, "physics": "mujoco-c"},
            "gymnasium": {"success": [final - 0.1], "mean": final - 0.1, "env_id": "FetchPush-v4"},
        }))  # fmt: skip
    pooled = ablation_report.load_runs(cpu_results)
    e0 = pooled["FetchPush", "E0"]
    assert sorted(e0.seed_configs) == [0, 1, 2] and e0.summary["seeds"] == 3
    np.testing.assert_allclose(e0.final(report.SUCCESS), [0.2, 0.5, 0.8])
    assert e0.summary["sps_median"] == pytest.approx(1100.0)
    np.testing.assert_allclose(e0.transfer["gymnasium"]["success"], [0.1, 0.4, 0.7])
    gpu_results = tmp_path / "gpu"
    previous = gpu_results / ablation_report.REPORT
    gpu_results.mkdir()
    previous.write_text(f"{ablation_report.CPU_CONCLUSION_START}\nKept.\n{ablation_report.CONCLUSION_END}\n")
    text = ablation_report.build(gpu_results, ablation.load_grid(), reps=200, cpu=(cpu_results, cpu_grid)).read_text()
    cpu_text = text.split(f"## {ablation_report.CPU_SECTION}", 1)[1]
    row = table_row(cpu_text, "### FetchPush", "E0")
    assert row[1] == "3" and row[3].startswith("0.500 [")  # the mean of three (IQM trims none of 3)
    assert table_row(cpu_text, "### FetchPush", "E2")[1] == "2"
    # each seed run on its own row: its 90% (seed-mean success final * epoch / 2), ends, plays, speed and host
    block = cpu_text.split("#### FetchPush, each seed run", 1)[1].split("####", 1)[0]
    seeds = {tuple(cells[:2]): cells[2:] for line in block.splitlines() if line.startswith("| E")
             for cells in [line.strip("| ").split(" | ")]}  # fmt: skip
    assert list(seeds) == [("E0", "0"), ("E0", "1"), ("E0", "2"), ("E2", "0"), ("E2", "1"), ("E3", "0")]
    assert seeds["E0", "1"] == ["not reached", "0.50", "0.50", "0.50 / 0.40", "1,100", "0.3 min", "Some CPU, 2 CPUs"]
    assert seeds["E2", "0"][:4] == ["16,000 (epoch 2)", "0.90", "0.90", "0.90 / 0.80"]
    assert seeds["E0", "0"][-1] == "not recorded"
    settings = table_row(cpu_text, "### Settings", "FetchPush | E0")
    assert settings[7] == "3 (a run each)"  # the pooled seed runs, not one run's config seeds
    missing = cpu_text.split("Missing and mismatched pairs", 1)[1]
    assert "| FetchPush | E0/seed3 | not run |" in missing and "| FetchPush | E0/seed0 |" not in missing
    assert "| FetchPush | E2/seed1 | made with another config than the grid's: batch_size" in missing
    assert "| FetchPush | E1/seed0 | not run |" in missing
    assert "| FetchPickAndPlace | E0/seed0 | not run |" in missing and "### FetchPickAndPlace" in cpu_text
    # one seed has no interval: the sentence gives the two values and says so, with no overlap or P(E3 > E0)
    assert "E3 vs E0: final success 0.600 vs 0.500 (1 and 3 seeds: no interval or probability of improvement yet)" in cpu_text
    assert "E2 vs E0: final success IQM" in cpu_text and "P(E3 > E0)" not in cpu_text
    # the 2 x 2's other contrasts: PHES with attention on in both (E3 vs E2), the one without E1 left out
    assert "- PHES, both with attention: E3 vs E2: final success 0.600 vs 0.800 (1 and 2 seeds: no interval or " \
           "probability of improvement yet); epoch of 90% mean success: not reached vs not reached." in cpu_text  # fmt: skip
    assert "E3 vs E1" not in cpu_text and "Attention, both with PHES" not in cpu_text
    assert (gpu_results / "cpu_curves_FetchPush.png").is_file()
    # a control beside its preset's run and the main experiment it is set against
    control = cpu_text.split("#### FetchPush: E3-alpha0", 1)[1].split("\n### ", 1)[0]
    assert [table_row(control, "| run |", n)[1] for n in ("E3-alpha0", "E3", "E2")] == ["2", "1", "2"]
    assert "- E3-alpha0 vs E3: final success 0.350 vs 0.600 (2 and 1 seeds: no interval" in control
    assert "- E3-alpha0 vs E2: final success IQM 0.350 [" in control and "P(E3-alpha0 > E2) = 0.000 [" in control
    assert "#### FetchPush: E1-alpha0" not in cpu_text  # no results yet: no section of its own
    assert "| FetchPush | E1-alpha0/seed0 | not run |" in missing and "| FetchPush | E3-alpha0/seed0 |" not in missing
    assert cpu_text.count("### Conclusion") == 1 and "Kept." in cpu_text
    assert "Kept." not in text.split(f"## {ablation_report.CPU_SECTION}", 1)[0]  # the GPU grid's conclusion is apart


def test_the_cpu_grids_generalization_part_from_seed_runs(tmp_path):
    cpu_grid = ablation.load_grid(ablation.CPU_GRID)
    cpu_results = tmp_path / "cpu"
    # (training region, held-out) final success per seed run
    finals = {("gen-E0", 0): (0.9, 0.5), ("gen-E0", 1): (1.0, 0.4), ("gen-E0", 2): (0.8, 0.5),
              ("gen-E1", 0): (1.0, 0.9), ("gen-E1", 1): (0.9, 0.9),
              ("gen-E3", 0): (1.0, 0.7), ("gen-E3", 1): (0.9, 0.5)}  # fmt: skip
    played = {("gen-E0", 0): ((0.9, 0.8), (0.5, 0.3)), ("gen-E0", 1): ((1.0, 1.0), (0.3, 0.2))}
    for (name, seed), (inside, held) in finals.items():
        job = next(j for j in ablation.jobs(cpu_grid) if (j.name, j.seed) == (name, seed))
        folder = job.folder(cpu_results)
        folder.mkdir(parents=True)
        rows = [{"epoch": e, "seed": 0, report.SUCCESS: inside * e / 2, report.HELDOUT_SUCCESS: held * e / 2,
                 runlog.STEP_KEY: 8000 * e, "time/sps": 1000.0, "time/wall_s": 10.0 * e} for e in (1, 2)]  # fmt: skip
        (folder / runlog.JSONL).write_text("".join(json.dumps(r) + "\n" for r in rows))
        (folder / run.CONFIG_FILE).write_text(json.dumps(cfg.to_dict(ablation.resolve(job))))
        report.write_summary(folder / run.SUMMARY_FILE, report.summarize(rows, {"params": {"total": 1}, "compile_s": 1.0}))
        if (name, seed) in played:
            regions = {region: {"mjx": {"success": [mjx], "physics": "mujoco-c"}, "gymnasium": {"success": [original]}}
                       for region, (mjx, original) in zip(("train", "heldout"), played[name, seed])}  # fmt: skip
            (folder / ablation.TRANSFER_FILE).write_text(json.dumps({
                "env": "FetchPush", "epoch": 2, "episodes": 100, "seed": 0, "runs": ["seed 0"],
                "goal_box": [-0.15, 0.15, -0.15, 0.0], "regions": regions,
            }))  # fmt: skip
    gpu_results = tmp_path / "gpu"
    text = ablation_report.build(gpu_results, ablation.load_grid(), reps=200, cpu=(cpu_results, cpu_grid)).read_text()
    assert "No generalization run has results yet." in text.split(f"## {ablation_report.CPU_SECTION}", 1)[0]
    part = text.split(f"## {ablation_report.CPU_SECTION}", 1)[1].split("### Generalization to held-out goals", 1)[1]
    part = part.split("\n### ", 1)[0]
    e0, e1 = (table_row(part, "#### FetchPush", name) for name in ("gen-E0", "gen-E1"))
    # gen-E0 changes by (-0.4, -0.6, -0.3): the IQM of three is their mean; gen-E1 by (-0.1, 0.0)
    assert e0[1:7] == ["3", "[-0.15, 0.15, -0.15, 0.0]", e0[3], "0.467 [0.400, 0.500]", e0[5], "- |"]
    assert e0[3].startswith("0.900 [") and e0[5].startswith("-0.433 [")
    assert e1[5].startswith("-0.050 [") and e1[6] == "1.000 [1.000, 1.000] |"  # every gen-E1 seed drops less
    assert "P(gen-E1 drops less than gen-E0) = 1.000 [1.000, 1.000], above 0.5." in part
    assert "gen-E1 vs gen-E0: held-out success IQM 0.900 [0.900, 0.900] vs 0.467 [" in part
    assert (gpu_results / "cpu_generalization_FetchPush.png").stat().st_size > 0
    assert "](cpu_generalization_FetchPush.png)" in part
    # played in both regions: the two seeds of gen-E0 that have a transfer.json; gen-E1 none yet
    rows = {tuple(r[:2]): r for r in (line.split(" | ") for line in part.splitlines()) if len(r) == 9}
    assert rows["| gen-E0", "training region"][2:5] == ["2 of 3", "2", "100"]
    assert [rows["| gen-E0", "held-out goals"][i] for i in (5, 6)] == ["0.400 [0.300, 0.500]", "0.250 [0.200, 0.300]"]
    assert "Not played on the original in both goal regions yet: gen-E1, gen-E3." in part
    # the 2 x 2's contrast within PHES: gen-E3 (changes -0.3, -0.4) against gen-E1 (-0.1, 0.0); no gen-E2 yet
    assert ("- Attention, both with PHES: gen-E3 vs gen-E1: held-out success IQM 0.600 [0.500, 0.700] vs 0.900 "
            "[0.900, 0.900]: the intervals do not overlap (gen-E3 below); P(gen-E3 > gen-E1) = 0.000") in part
    assert ("- Attention, both with PHES: gen-E3 vs gen-E1: change per seed (held-out - training) IQM -0.350 "
            "[-0.400, -0.300] vs -0.050 [") in part
    assert "P(gen-E3 drops less than gen-E1) = 0.000 [0.000, 0.000], below 0.5." in part
    assert "PHES, both with attention" not in part
    seeds = {tuple(r[:2]): r[2:] for r in (line.strip("| ").split(" | ") for line in part.split("Each seed run", 1)[1]
             .splitlines()) if r[0].startswith("gen-")}  # fmt: skip
    assert seeds["gen-E0", "0"] == ["0.90", "0.50", "-0.40", "0.90 / 0.80", "0.50 / 0.30"]
    assert seeds["gen-E0", "2"] == ["0.80", "0.50", "-0.30", "not played", "not played"]
    assert seeds["gen-E1", "1"][:3] == ["0.90", "0.90", "+0.00"]
