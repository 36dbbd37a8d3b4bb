"""The ``phes_jax.render`` command: bad input exits 2 before compiling; the checkpoint's chosen run is the one
restored; the meshes scene (``envs.fetch.visual``) puts every body where the physics model does and draws a state
as the original gymnasium-robotics draws it (where the primitives do not), and a joint the two models do not share
is an error naming it; a trained FetchReach run becomes a video whose frames show the arm moving and the goal marker
at the goal, and a png holds the frame asked for."""

import dataclasses
import io
import json
import re
import subprocess
import sys

import imageio.v2 as imageio
import jax
import mujoco
import numpy as np
import pytest

import envs
from envs.fetch import visual
from phes_jax import render, run
from tests.conftest import FETCH_TASKS, fetch_env, tiny, write_run
from tests.test_evaluate import original_python  # noqa: F401  (the side environment's fixture)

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
        ("sweep", ["--out", "video.gif"], r"name a \.mp4 or \.png file"),
        ("sweep", ["--frame", "3"], r"--frame 3 picks the frame of a \.png --out"),
        ("sweep", ["--out", "x.png", "--fps", "5"], r"--fps 5 is the video's frame rate; a \.png holds one frame"),
        ("sweep", ["--out", "x.png", "--episodes", "2", "--frame", "102"],
         r"--frame 102 is out of range: 2 episodes of 50 steps give 102 frames \(0 \.\.\. 101\)"),
        ("sweep", ["--original-python", "/nowhere/python"],
         r"--style meshes .*: /nowhere/python does not exist: make reference-venv builds the side environment "
         r"\(\.venv-ref\) with gymnasium-robotics 1\.4\.2; --style primitives draws the physics model's collision "
         r"primitives without it"),
        ("sweep", ["--original-python", sys.executable], rf"--style meshes .*: {re.escape(sys.executable)} has no "
         r"gymnasium_robotics: make reference-venv"),
        ("sweep", ["--style", "boxes"], r"--style: invalid choice: 'boxes'"),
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
    argv = [str(base / "sweep"), "--out", str(tmp_path / "v.mp4"), "--point", "1", "--seed-index", "1"]
    args = render.build_parser().parse_args([*argv, "--style", "primitives"])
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


# ---------------------------------------------------------------- the meshes scene against the original

SIZE = (240, 320)  # height, width of the compared pictures
DIFFERS = 16  # a pixel differs where a channel differs by more than this (of 255)
AGREE = 0.005  # the most pixels that may differ from the original's picture
BASES = ("floor", "fixed")
# A moved state: arm joints turned from the reset pose, the object shifted and turned (its free joint's qpos)
ARM = {"robot0:shoulder_pan_joint": 0.4, "robot0:shoulder_lift_joint": -0.3, "robot0:elbow_flex_joint": 0.5,
       "robot0:wrist_flex_joint": -0.6, "robot0:forearm_roll_joint": 0.8, "robot0:r_gripper_finger_joint": 0.04,
       "robot0:l_gripper_finger_joint": 0.04}  # fmt: skip
OBJECT_SHIFT, OBJECT_QUAT = np.array([0.08, -0.1, 0.0]), np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])
GOAL = np.array([1.2, 0.9, 0.5])
# The original's own picture (gymnasium-robotics 1.4.2 in the side environment, its render_mode="rgb_array" and
# default camera) of each requested state: the env is reset, then its joints are set by name (the head joints,
# which the project's physics fixes, keep the original's reset values), its mocap and its goal.
ORIGINAL_PICTURES = """
import json, sys
import gymnasium as gym, gymnasium_robotics, mujoco, numpy as np
gym.register_envs(gymnasium_robotics)
pictures = []
for r in json.loads(sys.stdin.read()):
    env = gym.make(r["env_id"], render_mode="rgb_array", width=r["width"], height=r["height"])
    env.reset(seed=0)
    u = env.unwrapped
    for name, q in r["qpos"].items():
        u._utils.set_joint_qpos(u.model, u.data, name, np.asarray(q))
    u.data.mocap_pos[:], u.data.mocap_quat[:], u.goal = r["mocap_pos"], r["mocap_quat"], np.asarray(r["goal"])
    mujoco.mj_forward(u.model, u.data)
    pictures.append(env.render())
    env.close()
np.save(sys.stdout.buffer, np.stack(pictures))
"""


def moved_state(fm) -> render.Frames:
    """A state of a physics model (``FetchModel``) away from its reset: ``ARM``, the object moved, ``GOAL``."""
    m, qpos = fm.mj_model, fm.qpos0.copy()
    for name, offset in ARM.items():
        qpos[m.joint(name).qposadr[0]] += offset
    if fm.object_qpos_adr >= 0:
        adr = fm.object_qpos_adr
        qpos[adr : adr + 3] += OBJECT_SHIFT
        qpos[adr + 3 : adr + 7] = OBJECT_QUAT
    data = fm.setup_data
    return render.Frames(qpos=qpos, mocap_pos=data.mocap_pos.copy(), mocap_quat=data.mocap_quat.copy(), goal=GOAL)


def by_joint(m: mujoco.MjModel, qpos: np.ndarray) -> dict[str, list[float]]:
    """``qpos`` of model ``m`` as ``{joint name: its qpos}``."""
    return {m.joint(j).name: q.tolist() for j, q in enumerate(np.split(qpos, m.jnt_qposadr[1:]))}


@pytest.fixture(scope="module")
def assets(original_python):  # noqa: F811  (the fixture imported above)
    return visual.original_assets(original_python)


def differing(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels of which some channel differs by more than ``DIFFERS``."""
    return float(np.mean(np.abs(a.astype(np.int16) - b).max(-1) > DIFFERS))


@pytest.mark.parametrize("base", BASES)
def test_the_meshes_scene_puts_every_body_where_the_physics_does(original_python, task, base):  # noqa: F811
    env = fetch_env(task) if base == "floor" else envs.make(task, impl="c", base=base)
    physics = env.fm.mj_model
    scene = render.make_scene(env, "meshes", original_python)
    frame = moved_state(env.fm)
    sim, drawn = mujoco.MjData(physics), mujoco.MjData(scene.model)
    sim.qpos[:], sim.mocap_pos[:], sim.mocap_quat[:] = frame.qpos, frame.mocap_pos, frame.mocap_quat
    mapping = scene.mapping
    drawn.qpos[:] = frame.qpos[mapping.qpos]
    drawn.mocap_pos[:], drawn.mocap_quat[:] = frame.mocap_pos[mapping.mocap], frame.mocap_quat[mapping.mocap]
    mujoco.mj_kinematics(physics, sim)
    mujoco.mj_kinematics(scene.model, drawn)
    bodies = set.intersection(*({m.body(b).name for b in range(m.nbody)} for m in (physics, scene.model)))
    assert {"robot0:gripper_link", "robot0:r_gripper_finger_link", "robot0:base_link"} <= bodies
    assert ("object0" in bodies) == env.config.has_object
    for name in bodies:
        np.testing.assert_allclose(drawn.body(name).xpos, sim.body(name).xpos, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(drawn.body(name).xquat, sim.body(name).xquat, atol=1e-9, err_msg=name)


@pytest.fixture(scope="module")
def original_pictures(original_python):  # noqa: F811
    """``{task: the original's picture of moved_state}``, drawn in one side-environment process."""
    requests = []
    for task in FETCH_TASKS:
        fm = fetch_env(task).fm
        frame = moved_state(fm)
        requests.append({"env_id": f"{task}-v4", "height": SIZE[0], "width": SIZE[1], "goal": GOAL.tolist(),
                         "qpos": by_joint(fm.mj_model, frame.qpos), "mocap_pos": frame.mocap_pos.tolist(),
                         "mocap_quat": frame.mocap_quat.tolist()})  # fmt: skip
    done = subprocess.run([str(original_python), "-c", ORIGINAL_PICTURES], input=json.dumps(requests).encode(),
                          capture_output=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    return dict(zip(FETCH_TASKS, np.load(io.BytesIO(done.stdout))))


def test_a_state_is_drawn_as_the_original_draws_it_and_the_primitives_are_not(
    original_python, original_pictures, task  # noqa: F811
):
    """At 320 x 240 and the original's camera, the fraction of pixels of which a channel differs from the original's
    picture by more than 16 of 255: the meshes scene 0 (every task, on Mesa's llvmpipe: MuJoCo 3.17 draws the
    original's MJCF as its 3.11 does), the primitives 0.066-0.079; the bound, 0.005, lies between. The meshes
    scene's picture of the reset state differs from the moved state's in 0.026-0.029 of them (bound 0.01)."""
    env = fetch_env(task)
    original, frame = original_pictures[task], moved_state(env.fm)
    pictures = {}  # style: (the moved state, the reset state)
    for style in render.STYLES:
        with render.SceneRenderer(render.make_scene(env, style, original_python), render.DEFAULT_CAMERA, *SIZE) as s:
            pictures[style] = s.draw(frame), s.draw(dataclasses.replace(frame, qpos=env.fm.qpos0))
    (meshes, reset), (primitives, _) = pictures["meshes"], pictures["primitives"]
    assert original.shape == meshes.shape == (*SIZE, 3)
    assert differing(meshes, original) < AGREE
    assert differing(primitives, original) > 10 * AGREE
    assert differing(reset, original) > 2 * AGREE  # the state is drawn: the reset state's picture is another


def test_joints_the_models_do_not_share_are_errors_naming_them(
    original_python, assets, monkeypatch, capsys, folders, tmp_path  # noqa: F811
):
    push = fetch_env("FetchPush").fm.mj_model
    original = mujoco.MjModel.from_xml_path(str(assets / "push.xml"))  # the head joints kept
    with pytest.raises(ValueError, match=r"joints \['robot0:head_pan_joint', 'robot0:head_tilt_joint'\] are in the "
                                         r"drawn model but not in the simulated model"):  # fmt: skip
        visual.mapping(push, original)
    fixed = envs.make("FetchPush", impl="c", base="fixed").fm.mj_model
    with pytest.raises(ValueError, match=r"joints \['robot0:slide0', 'robot0:slide1', 'robot0:slide2'\] are in the "
                                         r"simulated model but not in the drawn"):  # fmt: skip
        visual.mapping(push, fixed)
    spec = mujoco.MjSpec.from_file(str(assets / "push.xml"))
    for name in visual.FIXED_JOINTS:
        spec.delete(spec.joint(name))
    spec.joint("robot0:torso_lift_joint").type = mujoco.mjtJoint.mjJNT_HINGE
    with pytest.raises(ValueError, match=r"joint 'robot0:torso_lift_joint' is mjJNT_SLIDE in the simulated model "
                                         r"but mjJNT_HINGE in the drawn"):  # fmt: skip
        visual.mapping(push, spec.compile())
    assert np.array_equal(visual.mapping(push, push).qpos, np.arange(push.nq))

    # the command checks it before compiling anything: the original kept one head joint here
    monkeypatch.setattr(visual, "FIXED_JOINTS", visual.FIXED_JOINTS[:1])
    monkeypatch.setattr(render, "play", lambda *args: pytest.fail("the mismatch should stop the command first"))
    base, _ = folders
    argv = [str(base / "sweep"), "--out", str(tmp_path / "v.mp4"), "--original-python", str(original_python)]
    assert render.main(argv) == 2
    (line,) = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert re.fullmatch(r"phes_jax\.render: error: the original's .*reach\.xml cannot draw the FetchReach physics "
                        r"model: joint 'robot0:head_tilt_joint' is in the drawn model but not in the simulated model",
                        line), line  # fmt: skip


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
def test_a_trained_run_renders_with_the_goal_marker(
    reach_run, original_python, tmp_path, monkeypatch, capsys  # noqa: F811  (the fixture imported above)
):
    played, play = {}, render.play

    def spy(*args):
        played["frames"], played["success"] = out = play(*args)
        return out

    monkeypatch.setattr(render, "play", spy)
    video = tmp_path / "videos" / "reach.mp4"  # the folder is created
    common = [
        str(reach_run), "--episodes", "2", "--seed", "0", "--width", str(WIDTH), "--height", str(HEIGHT),
        "--distance", str(DISTANCE), "--original-python", str(original_python), "--compile-cache", "off",
    ]  # fmt: skip
    assert render.main([*common, "--out", str(video), "--fps", "10"]) == 0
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
    played_as = f"FetchReach epoch 1, seed index 0; episode successes {successes} ({sum(successes)} of 2)"
    assert line == (
        f"phes_jax.render: wrote {video}: {2 * steps} frames (2 episodes x {steps}), {WIDTH}x{HEIGHT} at 10 fps, "
        f"meshes style; {played_as}"
    )

    # a png holds the frame asked for, uncompressed: episode 1's third, the state after its second step
    still = tmp_path / "frame.png"
    assert render.main([*common, "--out", str(still), "--frame", str(steps + 2)]) == 0
    scene = render.make_scene(fetch_env("FetchReach"), "meshes", original_python)
    with render.SceneRenderer(scene, camera, HEIGHT, WIDTH) as s:
        want, other = (s.draw(jax.tree.map(lambda x: x[e, 2], played["frames"])) for e in (1, 0))
    np.testing.assert_array_equal(imageio.imread(still), want)
    assert differing(want, other) > 0.001  # the other episode's third frame (another goal) is another picture
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line == (
        f"phes_jax.render: wrote {still}: frame {steps + 2} of {2 * steps} (2 episodes x {steps}), "
        f"{WIDTH}x{HEIGHT}, meshes style; {played_as}"
    )
