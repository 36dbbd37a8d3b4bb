"""The ``phes_jax.render`` command: bad input exits 2 before compiling; the checkpoint's chosen run is the one
restored; a trained FetchReach run becomes a video whose frames show the arm moving and the goal marker at the goal."""

import re

import imageio.v2 as imageio
import jax
import numpy as np
import pytest

from phes_jax import config as cfg
from phes_jax import render, run, train
from phes_jax.checkpoint import Checkpoints

GAMMAS = (0.9, 0.95)


def tiny(env: str, **top) -> cfg.Config:
    """The CPU default of E0 on ``env``, shrunk; ``top`` overrides top-level keys."""
    data = cfg.merge(cfg.load_preset("E0"), cfg.load_preset(cfg.CPU_PRESET))
    data = cfg.merge(data, {"env": env, "num_envs": 2, "batch_size": 32, "replay": {"capacity": 1000}, **top})
    return cfg.from_dict(cfg.set_key(data, "network.hidden", 8))


def write_run(folder, config: cfg.Config, epochs=()):
    """A run folder as ``phes_jax.run`` leaves it: ``config.json`` and a checkpoint of the fresh state per epoch."""
    folder.mkdir(parents=True)
    (folder / run.CONFIG_FILE).write_text(cfg.dumps(config))
    if not epochs:
        return None
    init, _ = train.batched(train.make_train(config))
    state = init(train.run_keys(config), cfg.batched_hparams(config))
    checkpoints = Checkpoints(folder / render.CHECKPOINTS)
    for epoch in epochs:
        checkpoints.save(epoch, state, {"wall_s": 0.0, "epoch": epoch, "compile_s": 0.0})
    checkpoints.close()
    return state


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
        ("point", [], r"PointReach run: PointReach has no MuJoCo model to render"),
        ("no_checkpoint", [], r"holds no checkpoint yet"),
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
