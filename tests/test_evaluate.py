"""``phes_jax.evaluate``: the worker's framing; episodes on the original envs (gymnasium-robotics 1.4.2 in the side
environment of ``make reference-venv``) reproduce across worker counts and score a scripted policy as the original
does; goals restricted to a goal box's regions by rejection over reset seeds lie in the region asked; each run's agent
acts on its own rows; bad input exits 2 before compiling; a run folder's policies are played on both backends (a
goal-box run's in both goal regions) and the result file keeps only sections of the same setting."""

import io
import json
import os
import re
from pathlib import Path

import jax
import numpy as np
import pytest

from phes_jax import config as cfg
from phes_jax import evaluate, gym_worker, train
from tests.conftest import fetch_env, tiny, write_run

ROOT = Path(__file__).resolve().parents[1]
ORIGINAL_PYTHON = Path(os.environ.get("PHES_ORIGINAL_PYTHON", ROOT / evaluate.DEFAULT_ORIGINAL_PYTHON))


@pytest.fixture(scope="module")
def original_python() -> Path:
    assert ORIGINAL_PYTHON.is_file(), (
        f"{ORIGINAL_PYTHON} is missing: make reference-venv builds the side environment (make test does)"
    )
    return ORIGINAL_PYTHON


def reach_controller(obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Moves the grip (``observation[:3]``) straight to the desired goal: solves FetchReach when both are read right."""
    actions = np.zeros((obs.shape[0], 4))
    actions[:, :3] = np.clip((goal - obs[:, :3]) * 10.0, -1.0, 1.0)
    return actions


def test_framing_round_trip_and_truncation():
    stream = io.BytesIO()
    arrays = [np.arange(6, dtype=np.int64), np.random.default_rng(0).normal(size=(3, 5)), np.zeros((0, 4))]
    for a in arrays:
        gym_worker.send(stream, a)
    whole = stream.getvalue()
    stream.seek(0)
    for a in arrays:
        got = gym_worker.receive(stream)
        assert got.dtype == a.dtype and got.shape == a.shape
        np.testing.assert_array_equal(got, a)
    assert gym_worker.receive(stream) is None  # the end, between messages
    for cut in (3, len(whole) - 1):  # inside the length, inside the array
        with pytest.raises(EOFError):
            truncated = io.BytesIO(whole[:cut])
            while gym_worker.receive(truncated) is not None:
                pass


def test_original_episodes_reproduce_and_score_a_scripted_reach(original_python):
    seeds = np.arange(24)
    one = evaluate.play_original(original_python, "FetchReach-v4", seeds, reach_controller, 1, 50, progress=False)
    three = evaluate.play_original(original_python, "FetchReach-v4", seeds, reach_controller, 3, 50, progress=False)
    np.testing.assert_array_equal(one.final, three.final)  # the shares are stitched back in seed order
    assert one.header["versions"]["gymnasium_robotics"] == "1.4.2"
    assert one.header["sizes"] == {"observation": 10, "achieved_goal": 3, "desired_goal": 3}
    assert one.success.mean() >= 0.95, one.success
    # the original's success is the final grip within 0.05 m of the goal
    distance = np.linalg.norm(one.final[:, 10:13] - one.final[:, 13:16], axis=1)
    np.testing.assert_array_equal(one.success, (distance < 0.05).astype(float))
    # other seeds, other goals; standing still reaches almost none of them
    other = evaluate.play_original(original_python, "FetchReach-v4", seeds + 100, reach_controller, 2, 50, False)
    assert not np.allclose(other.final[:, 13:16], one.final[:, 13:16])
    still = evaluate.play_original(
        original_python, "FetchReach-v4", seeds, lambda o, g: np.zeros((len(o), 4)), 2, 50, progress=False
    )
    assert still.success.mean() <= 0.1


def test_original_refuses_another_episode_length_and_reports_a_failing_worker(original_python):
    with pytest.raises(ValueError, match=r"FetchPush-v4 ends its episodes after 50 steps; the run's env after 40"):
        evaluate.play_original(original_python, "FetchPush-v4", np.arange(2), reach_controller, 1, 40, False)
    with pytest.raises(RuntimeError, match=r"(?s)gym_worker.py\) stopped with status 1.*FetchNope"):
        evaluate.play_original(original_python, "FetchNope-v4", np.arange(2), reach_controller, 2, 50, False)


def test_in_region_splits_the_goal_range_at_the_box():
    box = (-0.1, 0.1, -0.15, 0.0)
    offsets = np.array([[0.0, -0.05], [0.05, 0.05], [-0.12, -0.1], [0.1, 0.0], [0.14, -0.14]])
    inside = np.array([True, False, False, True, False])
    np.testing.assert_array_equal(gym_worker.in_region(offsets, box, "train"), inside)
    np.testing.assert_array_equal(gym_worker.in_region(offsets, box, "heldout"), ~inside)
    with pytest.raises(ValueError, match="unknown goal region 'test'"):
        gym_worker.in_region(offsets, box, "test")
    # the reset seeds of a region are a fixed function of (seed, episode, try), different for each
    assert gym_worker.region_seed(0, 3, 1) == gym_worker.region_seed(0, 3, 1)
    assert len({gym_worker.region_seed(s, i, j) for s in (0, 1) for i in range(5) for j in range(5)}) == 50


def test_original_goals_are_restricted_to_the_region_asked(original_python):
    """FetchSlide: its goal range is centred 0.4 m ahead of the gripper (target_offset), so a centre measured
    from the gripper alone would put every goal outside the box."""
    box, seed, episodes = (-0.3, 0.3, -0.3, 0.0), 7, np.arange(10)
    still = lambda o, g: np.zeros((len(o), 4))  # noqa: E731
    played = {
        region: evaluate.play_original(original_python, "FetchSlide-v4", episodes, still, 2, 50, progress=False,
                                       goals=evaluate.GoalRegion(seed, box, region))
        for region in evaluate.REGIONS
    }  # fmt: skip
    centre = np.asarray(played["train"].header["goal_centre"])
    np.testing.assert_allclose(centre, evaluate.goal_centre(fetch_env("FetchSlide")), atol=evaluate.CENTRE_TOLERANCE)
    x0, x1, y0, y1 = box
    for region, episodes_played in played.items():
        offset = episodes_played.path[0][:, 28:30] - centre  # desired_goal's xy after the reset
        inside = (offset[:, 0] >= x0) & (offset[:, 0] <= x1) & (offset[:, 1] >= y0) & (offset[:, 1] <= y1)
        assert inside.all() if region == "train" else not inside.any(), (region, offset)
        assert (np.abs(offset) <= 0.3).all()  # the original's own range
        # each episode's reset seed is the first try of its (seed, episode) sequence whose goal is in the region
        tries = episodes_played.resets
        assert (tries >= 1).all()
        assert episodes_played.reset_seeds.tolist() == [
            gym_worker.region_seed(seed, i, t - 1) for i, t in zip(episodes, tries)
        ]
    # the first try of an episode is in exactly one of the two regions: one region takes it, the other goes on
    assert (np.minimum(played["train"].resets, played["heldout"].resets) == 1).all()
    assert (np.maximum(played["train"].resets, played["heldout"].resets) > 1).all()
    goals = [played[r].path[0][:, 28:31] for r in evaluate.REGIONS]
    assert not np.isclose(goals[0], goals[1]).all(axis=1).any()


def test_each_run_acts_on_its_own_rows():
    config = tiny("FetchReach", seeds=3)
    trainer = train.make_train(config)
    init, _ = train.batched(trainer)
    agents = init(train.run_keys(config), cfg.batched_hparams(config)).agent
    episodes = 4
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(3 * episodes, 10))
    goal = rng.normal(size=(3 * episodes, 3))
    actions = evaluate.agent_policy(trainer.agent, agents, 3)(obs, goal)
    assert actions.shape == (3 * episodes, 4)
    for r in range(3):
        agent = jax.tree.map(lambda x: x[r], agents)
        rows = slice(r * episodes, (r + 1) * episodes)
        want = trainer.agent.act(agent, obs[rows].astype(np.float32), goal[rows].astype(np.float32),
                                 jax.random.PRNGKey(5), False)
        np.testing.assert_allclose(actions[rows], np.asarray(want), rtol=1e-5, atol=1e-6)
    assert not np.allclose(actions[:episodes], actions[episodes : 2 * episodes])  # the seeds' agents differ


# ---------------------------------------------------------------- the command


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Run folders: FetchReach on MuJoCo C (2 seeds) checkpointed at epoch 1, runs that change the task or the
    goal range, a PointReach run."""
    base = tmp_path_factory.mktemp("evaluate-inputs")
    write_run(base / "reach", tiny("FetchReach", seeds=2, env_overrides={"impl": "c"}), epochs=(1,))
    write_run(base / "threshold", tiny("FetchReach", env_overrides={"distance_threshold": 0.1}), epochs=(1,))
    box = {"impl": "c", "goal_box": [-0.15, 0.0, -0.15, 0.15]}
    write_run(base / "box", tiny("FetchReach", env_overrides=box), epochs=(1,))
    write_run(base / "box-threshold", tiny("FetchReach", env_overrides={**box, "distance_threshold": 0.1}),
              epochs=(1,))
    write_run(base / "point", tiny("PointReach"))
    return base


@pytest.mark.parametrize(
    "folder, extra, message",
    [
        ("missing", [], r"no run folder .*missing"),
        ("point", [], r"PointReach run: PointReach has no MuJoCo model; evaluate plays the Fetch tasks"),
        ("threshold", [], r"changes the task \(env\.distance_threshold=0\.1\); .* only the physics options"),
        ("box-threshold", [], r"changes the task \(env\.distance_threshold=0\.1\); .* \(goal_box\) may differ"),
        ("reach", ["--region", "heldout"], r"--region heldout: the run has no env\.goal_box, .*drop --region"),
        ("box", ["--region", "inside"], r"--region: invalid choice: 'inside'"),
        ("reach", ["--original-python", "/nowhere/python"], r"/nowhere/python does not exist: make reference-venv"),
        ("reach", ["--epoch", "2"], r"--epoch 2: .* holds checkpoints of epochs \[1\] only"),
        ("reach", ["--episodes", "0"], r"--episodes: expected an integer >= 1, got '0'"),
        ("reach", ["--backend", "brax"], r"--backend: invalid choice: 'brax'"),
        ("reach", ["--out", "result.txt"], r"name a \.json file"),
        ("reach", ["--out", "/proc/x/result.json"], r"--out /proc/x cannot be written"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, monkeypatch, original_python, folders, folder, extra, message):
    def forbidden(*args):
        raise AssertionError("the input should have been rejected before anything was played")

    monkeypatch.setattr(evaluate, "execute", forbidden)
    argv = [str(folders / folder), "--original-python", str(original_python), *extra]
    assert evaluate.main(argv) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("phes_jax.evaluate: error:")]
    assert len(errors) == 1 and re.search(message, errors[0]), errors


def test_a_run_is_played_on_both_backends(capsys, original_python, folders):
    folder = folders / "reach"
    common = [str(folder), "--original-python", str(original_python), "--compile-cache", "off", "--workers", "2"]
    assert evaluate.main([*common, "--episodes", "4"]) == 0
    result = json.loads((folder / evaluate.RESULT_FILE).read_text())
    assert (result["env"], result["epoch"], result["episodes"], result["seed"]) == ("FetchReach", 1, 4, 0)
    assert result["runs"] == ["seed 0", "seed 1"]
    assert result["mjx"]["physics"] == "mujoco-c"
    assert result["gymnasium"]["env_id"] == "FetchReach-v4"
    assert result["gymnasium"]["versions"]["gymnasium_robotics"] == "1.4.2"
    for backend in evaluate.BACKENDS:
        success = result[backend]["success"]
        assert len(success) == 2 and all(s in (0.0, 0.25, 0.5, 0.75, 1.0) for s in success)
        assert result[backend]["mean"] == pytest.approx(np.mean(success))
    table = capsys.readouterr().out
    assert re.search(r"seed 1 +\d\.\d{3} +\d\.\d{3} +[+-]\d\.\d{3}", table), table

    # one backend again at the same setting keeps the other's section; at another setting drops it
    assert evaluate.main([*common, "--episodes", "4", "--backend", "mjx"]) == 0
    again = json.loads((folder / evaluate.RESULT_FILE).read_text())
    assert again["gymnasium"] == result["gymnasium"] and again["mjx"]["success"] == result["mjx"]["success"]
    assert evaluate.main([*common, "--episodes", "2", "--backend", "mjx"]) == 0
    assert "gymnasium" not in json.loads((folder / evaluate.RESULT_FILE).read_text())


def test_a_goal_box_run_is_played_in_both_regions(capsys, original_python, folders):
    folder = folders / "box"
    common = [str(folder), "--original-python", str(original_python), "--compile-cache", "off", "--workers", "2"]
    assert evaluate.main([*common, "--episodes", "4"]) == 0
    result = json.loads((folder / evaluate.RESULT_FILE).read_text())
    assert result["goal_box"] == [-0.15, 0.0, -0.15, 0.15] and list(result["regions"]) == list(evaluate.REGIONS)
    assert not any(b in result for b in evaluate.BACKENDS)  # no section mixes the two regions
    for region in evaluate.REGIONS:
        played = result["regions"][region]
        assert played["mjx"]["physics"] == "mujoco-c" and played["gymnasium"]["env_id"] == "FetchReach-v4"
        assert played["gymnasium"]["resets_per_episode"] >= 1.0
        for backend in evaluate.BACKENDS:
            assert len(played[backend]["success"]) == 1
    table = capsys.readouterr().out
    assert "train mjx" in table and "heldout gymnasium" in table
    assert re.search(r"seed 0( +\d\.\d{3}){2} +[+-]\d\.\d{3}( +\d\.\d{3}){2} +[+-]\d\.\d{3}", table), table

    # the run's env draws each region's goals: from the box, from the rest of the range
    trainer = train.make_train(cfg.from_dict(json.loads((folder / "config.json").read_text())))
    init, _ = train.batched(trainer)
    agents = init(train.run_keys(trainer.config), cfg.batched_hparams(trainer.config)).agent
    centre = evaluate.goal_centre(trainer.env)
    goals = {r: evaluate.play_mjx(trainer, agents, 16, 0, heldout=r == "heldout")[1] for r in evaluate.REGIONS}
    for region, drawn in goals.items():
        assert gym_worker.in_region(drawn[:, :2] - centre, result["goal_box"], region).all(), region
    with pytest.raises(ValueError, match="outside the heldout region"):
        evaluate.check_goals("test", goals["train"], centre, result["goal_box"], "heldout")

    # one region and backend again at the same setting keeps the others' sections
    assert evaluate.main([*common, "--episodes", "4", "--region", "heldout", "--backend", "mjx"]) == 0
    again = json.loads((folder / evaluate.RESULT_FILE).read_text())
    assert again["regions"]["train"] == result["regions"]["train"]
    assert again["regions"]["heldout"]["gymnasium"] == result["regions"]["heldout"]["gymnasium"]
