"""Consistency of the committed reference data recorded from the original Fetch envs.

The fixture (``tests/data/fetch_reference.{npz,json}``) is written by
``experiments/reference/generate.py`` from gymnasium-robotics 1.4.2. These
tests need numpy only: they check that every documented array is present with
its shape, and that the recorded data shows the facts the MJX envs are built
on (docs/DESIGN.md, section 3): initial grip positions, reset distributions, the
observation layout, the mocap/actuator control law and the contact scripts.
"""

import json
import pathlib

import numpy as np
import pytest

DATA = pathlib.Path(__file__).parent / "data"
TASKS = ("reach", "push", "slide", "pick_and_place")
OBJECT_TASKS = ("push", "slide", "pick_and_place")
BLOCKED_TASKS = ("reach", "push", "slide")
OBS_DIM = {"reach": 10, "push": 25, "slide": 25, "pick_and_place": 25}
SEQUENCES = {
    "reach": ("free_sine", "free_random"),
    "push": ("free_sine", "free_random", "push"),
    "slide": ("free_sine", "free_random", "strike"),
    "pick_and_place": ("free_sine", "free_random", "free_gripper", "grasp"),
}
DESIGN_INITIAL_GRIP = {
    "reach": [1.3418, 0.7491, 0.5347],
    "pick_and_place": [1.3418, 0.7491, 0.5347],
    "push": [1.3631, 0.7491, 0.4160],
    "slide": [1.0133, 0.7492, 0.4155],
}
DESIGN_HEIGHT_OFFSET = {"push": 0.42489, "pick_and_place": 0.42489, "slide": 0.42000}
N_RESETS = 2000
N_RANDOM_EPISODES = 256
T = 50
DT = 0.04
GRIPPER_ROT = np.array([1.0, 0.0, 1.0, 0.0])


@pytest.fixture(scope="module")
def ref():
    with np.load(DATA / "fetch_reference.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def meta():
    return json.loads((DATA / "fetch_reference.json").read_text())


def _obs_slices(task):
    """Named slices of the observation vector, as gymnasium-robotics concatenates it."""
    if task == "reach":
        return {"grip": (0, 3), "finger_qpos": (3, 5), "grip_velp": (5, 8), "finger_qvel": (8, 10)}
    return {
        "grip": (0, 3),
        "object": (3, 6),
        "object_rel": (6, 9),
        "finger_qpos": (9, 11),
        "object_euler": (11, 14),
        "object_velp_rel": (14, 17),
        "object_velr": (17, 20),
        "grip_velp": (20, 23),
        "finger_qvel": (23, 25),
    }


def test_versions_are_the_reference(meta):
    assert meta["versions"]["mujoco"] == "3.11.0"
    assert meta["versions"]["gymnasium_robotics"] == "1.4.2"


def test_every_documented_key_is_present_with_its_shape(ref, meta):
    assert set(ref) == set(meta["keys"])
    for key, doc in meta["keys"].items():
        assert list(ref[key].shape) == doc["shape"], key
        assert doc["meaning"], key
        assert ref[key].dtype == np.float64, key
        assert np.isfinite(ref[key]).all(), key


@pytest.mark.parametrize("task", TASKS)
def test_task_arrays_have_expected_shapes(ref, meta, task):
    info = meta["tasks"][task]
    nq, nv, d = info["nq"], info["nv"], OBS_DIM[task]
    assert info["obs_dim"] == d
    assert len(info["joint_names"]) == len(info["joint_qposadr"])
    expected = {
        "initial_grip": (3,),
        "initial_qpos": (nq,),
        "initial_qvel": (nv,),
        "mocap_pos": (3,),
        "mocap_quat": (4,),
        "gripper_link_xpos": (3,),
        "grip_site_xpos": (3,),
        "finger_link_xpos": (2, 3),
        "resets/goals": (N_RESETS, 3),
        "obs_layout/obs": (6, d),
        "obs_layout/actions": (5, 4),
        "obs_layout/grip_xpos": (6, 3),
        "obs_layout/finger_qpos": (6, 2),
        "obs_layout/finger_qvel": (6, 2),
        "obs_layout/grip_velp": (6, 3),
        "random/finger_range": (2,),
    }
    if task in OBJECT_TASKS:
        expected.update(
            {
                "height_offset": (),
                "resets/objects": (N_RESETS, 2),
                "obs_layout/object_xpos": (6, 3),
                "obs_layout/object_euler": (6, 3),
                "obs_layout/object_velp": (6, 3),
                "obs_layout/object_velr": (6, 3),
                "random/object_z_min": (),
                "random/object_z_low_over_table": (N_RANDOM_EPISODES,),
            }
        )
    for seq in SEQUENCES[task]:
        expected.update(
            {
                f"{seq}/actions": (T, 4),
                f"{seq}/obs": (T + 1, d),
                f"{seq}/qpos": (T + 1, nq),
                f"{seq}/qvel": (T + 1, nv),
                f"{seq}/grip": (T + 1, 3),
                f"{seq}/finger_qpos": (T + 1, 2),
                f"{seq}/start_qpos": (nq,),
                f"{seq}/start_qvel": (nv,),
                f"{seq}/start_goal": (3,),
            }
        )
        if task in OBJECT_TASKS:
            expected.update({f"{seq}/object": (T + 1, 3), f"{seq}/start_object_xy": (2,)})
    for key, shape in expected.items():
        assert ref[f"{task}/{key}"].shape == shape, key


@pytest.mark.parametrize("task", TASKS)
def test_initial_grip_matches_design(ref, task):
    np.testing.assert_allclose(ref[f"{task}/initial_grip"], DESIGN_INITIAL_GRIP[task], atol=1e-3)
    # The reset state's fresh kinematics put the grip site within 0.3 mm of it.
    np.testing.assert_allclose(ref[f"{task}/grip_site_xpos"], ref[f"{task}/initial_grip"], atol=3e-4)


@pytest.mark.parametrize("task", OBJECT_TASKS)
def test_object_height_offset_matches_design(ref, task):
    assert abs(float(ref[f"{task}/height_offset"]) - DESIGN_HEIGHT_OFFSET[task]) < 1e-4


@pytest.mark.parametrize("task", TASKS)
def test_obs_slices_are_the_raw_quantities(ref, task):
    """Each observation slice equals the MuJoCo quantity it is documented to be."""
    lay = {k.split("/")[-1]: v for k, v in ref.items() if k.startswith(f"{task}/obs_layout/")}
    obs = lay["obs"]
    raw = {
        "grip": lay["grip_xpos"],
        "finger_qpos": lay["finger_qpos"],
        "grip_velp": lay["grip_velp"],
        "finger_qvel": lay["finger_qvel"],
    }
    if task in OBJECT_TASKS:
        raw.update(
            object=lay["object_xpos"],
            object_rel=lay["object_xpos"] - lay["grip_xpos"],
            object_euler=lay["object_euler"],
            object_velp_rel=lay["object_velp"] - lay["grip_velp"],
            object_velr=lay["object_velr"],
        )
        np.testing.assert_array_equal(lay["achieved_goal"], lay["object_xpos"])
        # The object is tossed and tumbles: every euler and velocity component is informative.
        assert np.abs(lay["object_euler"][1:]).min() > 0.02
        assert np.abs(lay["object_velr"]).min() > 1e-3
        assert np.abs(lay["object_velp"][:, 2]).min() > 1e-3
    else:
        np.testing.assert_array_equal(lay["achieved_goal"], lay["grip_xpos"])
    slices = _obs_slices(task)
    assert set(slices) == set(raw)
    assert max(stop for _, stop in slices.values()) == obs.shape[1]
    for name, (start, stop) in slices.items():
        np.testing.assert_allclose(obs[:, start:stop], raw[name], rtol=0, atol=1e-12, err_msg=name)
    # The gripper moved: velocity slices are not trivially zero.
    assert np.abs(lay["grip_velp"][1:]).max() > 5e-3


@pytest.mark.parametrize("task", TASKS)
def test_step_leaves_kinematics_stale_only_without_blocked_gripper(ref, task):
    """Blocked tasks run mj_forward after the step; PickAndPlace reads one-substep-old sites."""
    lay_grip = ref[f"{task}/obs_layout/grip_xpos"]
    fresh = ref[f"{task}/obs_layout/grip_xpos_forward"]
    gap = np.abs(lay_grip - fresh).max()
    if task in BLOCKED_TASKS:
        assert gap < 1e-12
    else:
        assert gap > 5e-4


@pytest.mark.parametrize("task", TASKS)
def test_mocap_control_law(ref, task):
    """mocap = gripper body pos + 0.05 a[:3]; mocap quat = body quat + [1,0,1,0]."""
    for seq in SEQUENCES[task]:
        p = f"{task}/{seq}"
        a = ref[f"{p}/actions"]
        np.testing.assert_allclose(ref[f"{p}/mocap_pos"], ref[f"{p}/gripper_pos"][:-1] + 0.05 * a[:, :3], atol=1e-12)
        np.testing.assert_allclose(ref[f"{p}/mocap_quat"], ref[f"{p}/gripper_quat"][:-1] + GRIPPER_ROT, atol=1e-12)


def test_pick_and_place_finger_targets_are_relative(ref):
    for seq in SEQUENCES["pick_and_place"]:
        p = f"pick_and_place/{seq}"
        expected = ref[f"{p}/finger_qpos"][:-1, ::-1] + ref[f"{p}/actions"][:, 3:4]
        np.testing.assert_allclose(ref[f"{p}/ctrl"], expected, atol=1e-12)
    fingers = ref["pick_and_place/free_gripper/finger_qpos"]
    assert fingers[15].min() > 0.045  # opened by +1
    assert fingers[30].max() < 0.005  # closed by -1
    assert 0.02 < fingers[40].min() and fingers[40].max() < 0.055  # +0.01 targets open it step by step


@pytest.mark.parametrize("task", BLOCKED_TASKS)
def test_blocked_fingers_are_pinned_after_every_step(ref, task):
    for seq in SEQUENCES[task]:
        fingers = ref[f"{task}/{seq}/finger_qpos"]
        assert np.all(fingers[1:] == 0.0), seq


@pytest.mark.parametrize("task", TASKS)
def test_random_action_finger_range(ref, task):
    low, high = ref[f"{task}/random/finger_range"]
    if task in BLOCKED_TASKS:  # pinned at 0 after every step; the reset state keeps the setup's last few um
        assert -1e-5 < low <= 0.0 <= high < 2e-3
    else:  # the fingers open fully and close, passing their soft limits [0, 0.05] by a few mm at most
        assert -0.005 < low < 0.0 and 0.05 < high < 0.06


@pytest.mark.parametrize("task", TASKS)
def test_sequences_start_from_their_start_state(ref, meta, task):
    info = meta["tasks"][task]
    for seq in SEQUENCES[task]:
        p = f"{task}/{seq}"
        np.testing.assert_array_equal(ref[f"{p}/qpos"][0], ref[f"{p}/start_qpos"])
        np.testing.assert_array_equal(ref[f"{p}/qvel"][0], ref[f"{p}/start_qvel"])
        np.testing.assert_array_equal(ref[f"{p}/obs"][:, :3], ref[f"{p}/grip"])
        start, stop = _obs_slices(task)["finger_qpos"]
        np.testing.assert_array_equal(ref[f"{p}/obs"][:, start:stop], ref[f"{p}/finger_qpos"])
        if task in OBJECT_TASKS:
            adr = info["joint_qposadr"][info["joint_names"].index("object0:joint")]
            obj = ref[f"{p}/start_qpos"][adr : adr + 7]
            np.testing.assert_array_equal(obj[:2], ref[f"{p}/start_object_xy"])
            np.testing.assert_array_equal(obj[3:], [1.0, 0.0, 0.0, 0.0])
            np.testing.assert_array_equal(ref[f"{p}/obs"][:, 3:6], ref[f"{p}/object"])
            # Arm state is the original's reset state.
            arm = np.ones(info["nq"], bool)
            arm[adr : adr + 7] = False
            np.testing.assert_array_equal(ref[f"{p}/start_qpos"][arm], ref[f"{task}/initial_qpos"][arm])


@pytest.mark.parametrize("task", OBJECT_TASKS)
def test_free_sequences_do_not_touch_the_object(ref, task):
    for seq in SEQUENCES[task]:
        if not seq.startswith("free_"):
            continue
        p = f"{task}/{seq}"
        obj = ref[f"{p}/object"]
        assert np.linalg.norm(obj - obj[0], axis=1).max() < 1e-3
        assert np.linalg.norm(ref[f"{p}/grip"][:, :2] - ref[f"{p}/start_object_xy"], axis=1).min() > 0.15
        assert np.flatnonzero(ref[f"{p}/hand_contacts"]).max(initial=0) < 3
        assert np.abs(ref[f"{p}/grip"][-1] - ref[f"{p}/grip"][0]).max() > 0.05  # the gripper did move


def test_push_moves_the_object(ref):
    obj = ref["push/push/object"]
    assert np.linalg.norm(obj[-1, :2] - obj[0, :2]) > 0.05
    assert obj[-1, 0] - obj[0, 0] > 0.05  # along +x, as scripted
    assert np.abs(obj[:, 2] - obj[0, 2]).max() < 0.01  # pushed, not lifted
    assert ref["push/push/hand_contacts"].max() > 0


def test_grasp_lifts_the_object(ref):
    obj = ref["pick_and_place/grasp/object"]
    grip = ref["pick_and_place/grasp/grip"]
    assert obj[-1, 2] - obj[0, 2] > 0.05
    assert np.linalg.norm(obj[-1] - grip[-1]) < 0.02  # still held between the fingers
    fingers = ref["pick_and_place/grasp/finger_qpos"][-1]
    assert 0.015 < fingers.min() and fingers.max() < 0.03  # closed on a 5 cm block


def test_strike_slides_the_puck(ref):
    puck = ref["slide/strike/object"]
    grip = ref["slide/strike/grip"]
    assert puck[-1, 0] - puck[0, 0] > 0.2
    assert np.abs(puck[:, 2] - puck[0, 2]).max() < 5e-3  # stays on the table
    assert puck[-1, 0] - grip[-1, 0] > 0.2  # it slid on, away from the gripper
    np.testing.assert_allclose(puck[-1], puck[-2], atol=1e-4)  # and came to rest


@pytest.mark.parametrize("task", OBJECT_TASKS)
def test_object_reset_distribution(ref, meta, task):
    info = meta["tasks"][task]
    r = info["obj_range"]
    rel = ref[f"{task}/resets/objects"] - ref[f"{task}/initial_grip"][:2]
    assert np.abs(rel).max() <= r
    assert np.linalg.norm(rel, axis=1).min() >= 0.1  # rejection sampling away from the gripper
    assert np.abs(rel).max(axis=0).min() > 0.97 * r  # the whole square is covered
    # Uniform on the square minus the disc: mean near 0, |x| spread near uniform's.
    np.testing.assert_allclose(rel.mean(axis=0), 0.0, atol=0.1 * r)
    assert len(np.unique(rel[:, 0])) == N_RESETS


@pytest.mark.parametrize("task", TASKS)
def test_goal_reset_distribution(ref, meta, task):
    info = meta["tasks"][task]
    r = info["target_range"]
    goals = ref[f"{task}/resets/goals"]
    rel = goals - ref[f"{task}/initial_grip"] - np.array(info["target_offset"])
    axes = 3 if task == "reach" else 2
    assert np.abs(rel[:, :axes]).max() <= r
    assert np.abs(rel[:, :axes]).max(axis=0).min() > 0.97 * r
    if task in OBJECT_TASKS:
        h = float(ref[f"{task}/height_offset"])
        lift = goals[:, 2] - h
        if info["target_in_the_air"]:
            in_air = lift > 0
            assert 0.45 < in_air.mean() < 0.55
            assert lift.min() == 0.0 and lift.max() <= 0.45
        else:
            np.testing.assert_array_equal(goals[:, 2], h)
