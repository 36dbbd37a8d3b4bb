"""``experiments.model_ablation``: the original MJCF, stepped by this MuJoCo, replays its own recording, and
loses it without the base's floor support (the finding the floor-supported base of ``envs/fetch`` rests on)."""

from envs.fetch import fidelity, visual
from experiments import model_ablation as ma
from tests.test_evaluate import ORIGINAL_PYTHON


def test_the_original_needs_its_floor_supported_base():
    assert ORIGINAL_PYTHON.is_file(), f"{ORIGINAL_PYTHON} is missing: make reference-venv builds it"
    assets = visual.original_assets(ORIGINAL_PYTHON)
    arrays, meta = fidelity.load_reference()
    for label, bound in [("original", (0.0, 0.1)), ("original, base box, other meshes not colliding", (0.0, 0.1)),
                         ("original, base-floor contact removed", (0.2, 1.0)),
                         ("original, base welded to the world", (0.8, 3.0))]:  # fmt: skip
        runs = ma.replay_original(ma.original_model(assets, "push.xml", ma.VARIANTS[label]), "FetchPush", arrays, meta)
        assert set(runs) == {"free_random", "free_sine", "push"}
        assert all(bound[0] <= mm <= bound[1] for mm in runs.values()), (label, runs)
    ours = ma.replay_ours("FetchPush", "floor", arrays, meta)
    assert max(ours.values()) <= 0.1, ours
