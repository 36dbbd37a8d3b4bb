"""The ``phes_jax.render`` command: bad input exits 2 before compiling; the checkpoint's chosen run is the one
restored; a trained FetchReach run becomes a video whose frames show the arm moving and the goal marker at the goal."""

import dataclasses
import re

import imageio.v2 as imageio
import jax
import numpy as np
import pytest

from phes_jax import render, run
from tests.conftest import fetch_env, tiny, write_run

GAMMAS = (0.9, 0.95)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Run folders: a FetchReach sweep (2 points x 2 seeds) checkpointed at epoch 1, the same without
    a checkpoint, a PointReach run, and an empty folder."""
    base = tmp_path_factory.mktemp("render-inputs")
    sweep = tiny("FetchReach", seeds=2, sweep={"ddpg.gamma": list(GAMMAS)})
    state = write_run(base / "sweep", sweep, epochs=(1,))
    write_run(base / "no_checkpoint", sweep)
    write_run(base / "point", tiny("PointReach"))
    (base / "empty").mkdir()
    return base, state


@pytest.fixture
def no_rollout(monkeypatch):
    """Fails the test if the command gets as far as restoring or compiling (bad input must stop before)."""

    def forbidden(*args):
        raise AssertionError("the input should have been rejected before restoring or compiling anything")

    monkeypatch.setattr(render, "restore_policy", forbidden)
    monkeypatch.setattr(render, "play", forbidden)


@pytest.mark.parametrize(
    "folder, extra, message",
    [
        ("missing", [], r"no run folder .*missing"),
        ("empty", [], r"holds no config\.json"),
        ("point", [], r"PointReach run: PointReach has no MuJoCo model; rendering draws the Fetch tasks"),
        ("no_checkpoint", [], r"holds neither a checkpoint \(checkpoints/.*\) nor a policy file \(policy\.msgpack"),
        ("sweep", ["--seed-index", "2"], r"--seed-index 2 is out of range: the run has 2 seeds \(0 \.\.\. 1\)"),
        ("sweep", ["--point", "2"], r"--point 2 is out of range: .*0: ddpg\.gamma=0\.9; 1: ddpg\.gamma=0\.95"),
        ("sweep", ["--epoch", "3"], r"--epoch 3: .* holds checkpoints of epochs \[1\] only"),
        ("sweep", ["--out", "video.gif"], r"name a \.mp4 file"),
        ("sweep", ["--width", "33"], r"--width: expected an even integer >= 16, got '33'"),
        ("sweep", ["--episodes", "0"], r"--episodes: expected an integer >= 1"),
        ("sweep", ["--fps", "nan"], r"--fps: expected a number"),
        ("sweep", ["--lookat", "1,2"], r"--lookat: expected X,Y,Z"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, folders, no_rollout, tmp_path, folder, extra, message):
    base, _ = folders
    assert render.main([str(base / folder), "--out", str(tmp_path / "video.mp4"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("phes_jax.render: error:")]
    assert len(errors) == 1, err
    assert re.search(message, errors[0]), errors[0]
    assert not (tmp_path / "video.mp4").exists()


def test_out_is_required(capsys, folders, no_rollout):
    base, _ = folders
    assert render.main([str(base / "sweep")]) == 2
    assert "the following arguments are required: --out" in capsys.readouterr().err


def test_the_chosen_run_of_the_chosen_epoch_is_restored(folders, tmp_path):
    base, state = folders
    args = render.build_parser().parse_args(
        [str(base / "sweep"), "--out", str(tmp_path / "v.mp4"), "--point", "1", "--seed-index", "1"]
    )
    plan = render.prepare(args)
    assert (plan.run, plan.epoch, plan.label) == (3, 1, "ddpg.gamma=0.95")
    agent = render.restore_policy(plan)
    want = jax.tree.map(lambda x: x[3], state.agent)
    assert jax.tree.structure(agent) == jax.tree.structure(want)
    for got, expected in zip(jax.tree.leaves(agent), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(expected))
    # run 3 is seed 1 at the second grid point: the other seed has other weights, the other point another gamma
    assert float(agent.hparams.gamma) == pytest.approx(GAMMAS[1])
    other_seed = jax.tree.map(lambda x: x[2], state.agent.online.actor)
    assert not all(map(np.array_equal, jax.tree.leaves(agent.online.actor), jax.tree.leaves(other_seed)))


# ---------------------------------------------------------------- a trained FetchReach run, rendered

EPISODE = 10  # steps per episode (env.episode_length): 11 frames each
WIDTH, HEIGHT, DISTANCE = 320, 240, 1.2  # the original's camera, closer: the 2 cm goal sphere spans ~10 pixels
MARKER_TOLERANCE = 4.0  # pixels between the red blob's centroid and the goal's projection (the blob's radius ~5)


@pytest.fixture(scope="module")
def reach_run(tmp_path_factory):
    """A FetchReach run of one tiny epoch (E0 at the smallest sizes), trained by the command itself."""
    out = tmp_path_factory.mktemp("render-run") / "reach"
    argv = [
        "--exp", "E0", "--env", "FetchReach", "--num-envs", "2", "--epochs", "1", "--cycles", "1", "--updates", "2",
        "--batch-size", "32", "--eval-episodes", "2", "--set", "network.hidden=32",
        "--set", f"env.episode_length={EPISODE}", "--out", str(out), "--compile-cache", "off",
    ]  # fmt: skip
    assert run.main(argv) == 0
    return out


def project(points: np.ndarray, camera: render.Camera, fovy: float) -> np.ndarray:
    """Pixel ``(row, col)`` of world ``points [..., 3]`` in a free MuJoCo camera's ``HEIGHT x WIDTH`` picture.

    MuJoCo's free camera sits at ``lookat - distance * forward`` with ``forward`` from azimuth
    and elevation; the picture is an OpenGL perspective of vertical field of view ``fovy`` degrees.
    """
    az, el = np.radians(camera.azimuth), np.radians(camera.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    up = np.array([-np.sin(el) * np.cos(az), -np.sin(el) * np.sin(az), np.cos(el)])
    right = np.cross(forward, up)
    v = points - (np.asarray(camera.lookat) - camera.distance * forward)
    depth, half = v @ forward, np.tan(np.radians(fovy) / 2)
    x = (v @ right) / (depth * half * WIDTH / HEIGHT)
    y = (v @ up) / (depth * half)
    return np.stack([(1 - y) / 2 * HEIGHT, (1 + x) / 2 * WIDTH], axis=-1)


def red_pixels(picture: np.ndarray) -> np.ndarray:
    """``(row, col)`` of the pixels of the goal sphere's colour (pure red, shaded); nothing else in the scene is red."""
    r, g, b = np.moveaxis(picture.astype(np.int16), -1, 0)
    return np.argwhere((r > 100) & (r - g > 50) & (r - b > 50))


@pytest.mark.slow
@pytest.mark.filterwarnings(r"ignore:os\.fork\(\) was called:RuntimeWarning")  # the reader's ffmpeg subprocess
def test_a_trained_run_renders_with_the_goal_marker(reach_run, tmp_path, monkeypatch, capsys):
    played, play = {}, render.play

    def spy(*args):
        played["frames"], played["success"] = out = play(*args)
        return out

    monkeypatch.setattr(render, "play", spy)
    video = tmp_path / "videos" / "reach.mp4"  # the folder is created
    argv = [
        str(reach_run), "--out", str(video), "--episodes", "2", "--seed", "0", "--fps", "10",
        "--width", str(WIDTH), "--height", str(HEIGHT), "--distance", str(DISTANCE), "--compile-cache", "off",
    ]  # fmt: skip
    assert render.main(argv) == 0
    frames, success = played["frames"], played["success"]
    steps = EPISODE + 1
    assert frames.qpos.shape[:2] == frames.goal.shape[:2] == (2, steps)

    reader = imageio.get_reader(video)
    pictures = np.stack([p for p in reader])
    assert reader.get_meta_data()["fps"] == 10
    reader.close()
    assert pictures.shape == (2 * steps, HEIGHT, WIDTH, 3) and pictures.dtype == np.uint8
    assert all(p.std() > 20 for p in pictures), "blank frames"
    episodes = pictures.reshape(2, steps, HEIGHT, WIDTH, 3)
    for ep in episodes:  # the arm moves: a visible part of the picture changes within each episode
        assert np.mean(np.abs(ep[-1].astype(np.int16) - ep[0]).max(-1) > 40) > 0.01

    # the red sphere is drawn at the goal: its centroid is the goal's projection in every frame
    camera = dataclasses.replace(render.DEFAULT_CAMERA, distance=DISTANCE)
    where = project(frames.goal, camera, fetch_env("FetchReach").fm.mj_model.vis.global_.fovy)
    for e in range(2):
        for t in range(steps):
            red = red_pixels(episodes[e, t])
            assert len(red) >= 20, f"episode {e} frame {t}: no goal marker ({len(red)} red pixels)"
            miss = np.linalg.norm(red.mean(0) - where[e, t])
            assert miss < MARKER_TOLERANCE, f"episode {e} frame {t}: marker {miss:.1f} px from the goal"
    # the two goals are far enough apart on screen that a marker left at the first goal fails above
    assert np.linalg.norm(where[0, 0] - where[1, 0]) > 2 * MARKER_TOLERANCE

    line = capsys.readouterr().out.strip().splitlines()[-1]
    successes = [int(s) for s in success]
    assert line == (
        f"phes_jax.render: wrote {video}: {2 * steps} frames (2 episodes x {steps}), {WIDTH}x{HEIGHT} at 10 fps; "
        f"FetchReach epoch 1, seed index 0; episode successes {successes} ({sum(successes)} of 2)"
    )
