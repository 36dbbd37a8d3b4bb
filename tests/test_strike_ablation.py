"""``experiments.strike_ablation``: the original's slide.xml, moved part by part to this project's MJCF under this
MuJoCo, strikes the puck as this project's MJCF does; among the options and the finger, puck and table geoms the
two compiled models differ in the solver iterations and in the puck contacts' flags."""

import mujoco
import numpy as np
import pytest

from envs.fetch import fidelity, model, visual
from experiments import strike_ablation as sa
from tests.conftest import reference
from tests.test_evaluate import ORIGINAL_PYTHON

FIRST, MOVED, LAST = sa.STEPS[0][0], "+ the head joints removed", sa.STEPS[-1][0]  # MOVED: the last on the MJCF
# metres between where the recorded strike leaves the puck on two rows: the MJCF's steps move it 0.5 mm at most
# from the first row's, native contacts with one point per pair and the table box 1.8 mm
BOUND = 1e-3


@pytest.fixture(scope="module")
def rows() -> dict[str, model.FetchModel]:
    """The compiled models of the first row, ``MOVED``, the last step and this project's MJCF."""
    assert ORIGINAL_PYTHON.is_file(), f"{ORIGINAL_PYTHON} is missing: make reference-venv builds it"
    found = sa.variants(visual.original_assets(ORIGINAL_PYTHON))
    return {label: model.build(sa.XML, found[label][1].physics, found[label][1].gripper_extra_height, found[label][0])
            for label in (FIRST, MOVED, LAST, sa.OURS)}  # fmt: skip


def test_the_models_differ_in_the_solver_iterations_and_the_collision_flags(rows):
    first, flags = rows[FIRST].mj_model, mujoco.mjtDisableBit
    assert sa.differences(first, rows[sa.OURS].mj_model) == {
        "opt.iterations": [100, 10], "opt.ls_iterations": [50, 10],
        "opt.disableflags": [int(flags.mjDSBL_NATIVECCD), int(flags.mjDSBL_MULTICCD)],
    }  # fmt: skip
    assert sa.differences(first, first) == {}


def strike_end(fm: model.FetchModel) -> np.ndarray:
    """Where the recorded strike (its actions, open loop, MuJoCo C in float64) leaves the puck on ``fm``."""
    arrays, meta = reference()
    p, info = "slide/strike", meta["tasks"]["slide"]
    m = fm.mj_model
    d = mujoco.MjData(m)
    fidelity.map_joints(m, info, arrays[f"{p}/start_qpos"], arrays[f"{p}/start_qvel"], d.qpos, d.qvel)
    return fidelity.replay_c(m, d, arrays[f"{p}/actions"], fm.object_site, fm.gripper_body, fm.finger_act,
                             fm.finger_qpos_adr, info["block_gripper"], info["n_substeps"])[-1]  # fmt: skip


def test_the_original_mjcf_moved_to_this_projects_strikes_as_it(rows):
    """The MJCF's steps leave the recorded strike's puck where the first row does; the puck contacts, the last
    steps, move it, to where this project's MJCF leaves it."""
    first, moved, last, ours = (strike_end(fm) for fm in rows.values())
    arrays, _ = reference()
    assert np.linalg.norm(first[:2] - arrays["slide/strike/obs"][0, 3:5]) > 0.4  # the puck slid
    assert np.linalg.norm(moved - first) < BOUND < np.linalg.norm(last - moved), (first, moved, last)
    assert np.linalg.norm(ours - last) < BOUND, (last, ours)
