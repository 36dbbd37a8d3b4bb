"""The policy file (``phes_jax.policy``): written from a checkpoint it holds that checkpoint's actors and normalisers
and round-trips exactly; its size is the actor's; ``phes_jax.render``, ``phes_jax.evaluate`` and
``experiments.attention_plot`` play a run folder that holds only it and its config, and say what is missing
otherwise; the ablation driver writes it beside each run's results."""

import json
import re
from pathlib import Path

import imageio.v2 as imageio
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import ablation, attention_plot, policy_precision
from phes_jax import config as cfg
from phes_jax import evaluate, networks, normalizer, policy, render, run, runfolder, train
from phes_jax.checkpoint import Checkpoints
from tests.conftest import tiny, write_results, write_run

EPOCH = 2
STEPS = 5  # env.episode_length of the test runs
REACH = {"impl": "c", "episode_length": STEPS}


def perturbed(config: cfg.Config, seed: int = 0) -> train.TrainState:
    """A fresh train state of every run of ``config`` whose online actors and normalisers are moved away from their
    initial values (and so from the target actors and from each other's)."""
    init, _ = train.batched(train.make_train(config))
    state = init(train.run_keys(config), cfg.batched_hparams(config))
    rng = np.random.default_rng(seed)

    def noise(x):
        return x + jnp.asarray(rng.normal(scale=0.3, size=x.shape), x.dtype)

    def stats(n: normalizer.NormState) -> normalizer.NormState:
        return normalizer.NormState(
            count=jnp.full(n.count.shape, 7, jnp.int32),
            mean=jnp.asarray(rng.normal(size=n.mean.shape), jnp.float32),
            m2=jnp.asarray(rng.uniform(1.0, 9.0, size=n.m2.shape), jnp.float32),
        )

    agent = state.agent
    agent = agent.replace(
        online=agent.online.replace(actor=jax.tree.map(noise, agent.online.actor)),
        obs_norm=stats(agent.obs_norm),
        goal_norm=stats(agent.goal_norm),
    )
    return state.replace(agent=agent)


def checkpointed(folder: Path, config: cfg.Config) -> train.TrainState:
    """A run folder with ``config.json`` and a checkpoint of ``perturbed(config)`` at ``EPOCH``; returns the state."""
    write_run(folder, config)
    state = perturbed(config)
    checkpoints = Checkpoints(folder / runfolder.CHECKPOINTS)
    checkpoints.save(EPOCH, state, {"wall_s": 0.0, "epoch": EPOCH, "compile_s": 0.0})
    checkpoints.close()
    return state


def policy_only(folder: Path, source: Path, dtype: str = policy.DTYPE) -> Path:
    """A run folder holding only ``source``'s ``config.json`` and the policy file written from its checkpoint."""
    folder.mkdir(parents=True)
    (folder / run.CONFIG_FILE).write_text((source / run.CONFIG_FILE).read_text())
    policy.export(source, out=folder / policy.FILE, dtype=dtype)
    return folder


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """FetchReach (MuJoCo C, 2 seeds, 5-step episodes) checkpointed at epoch 2, folders holding only its config
    and its policy file (float32, float16), and a folder holding only its config."""
    base = tmp_path_factory.mktemp("policy")
    config = tiny("FetchReach", seeds=2, env_overrides=REACH)
    state = checkpointed(base / "run", config)
    policy_only(base / "only", base / "run")
    policy_only(base / "only16", base / "run", "float16")
    write_run(base / "config-only", config)
    return base, config, state


def leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_the_policy_file_holds_the_checkpoints_actors_and_normalisers_and_round_trips_exactly(folders):
    base, config, state = folders
    written = policy.read(base / "only" / policy.FILE)
    again = policy.from_bytes(policy.to_bytes(written))
    assert jax.tree.structure(again) == jax.tree.structure(written) and again.spec == written.spec
    for a, b in zip(leaves(again), leaves(written)):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    assert written.spec.epoch == EPOCH and written.spec.runs == ("seed 0", "seed 1")
    assert written.spec.network == config.network and written.spec.dtype == "float32"
    # the online actors, not the targets (which the perturbation left behind), and the normalisers, bit for bit
    online, target = leaves(state.agent.online.actor), leaves(state.agent.target.actor)
    for got, want, other in zip(leaves(written.actor), online, target):
        np.testing.assert_array_equal(got, want)
        assert not np.array_equal(got, other)
    for got, want in zip(leaves((written.obs_norm, written.goal_norm)), leaves((state.agent.obs_norm, state.agent.goal_norm))):
        np.testing.assert_array_equal(got, want)
    # float16 stores the same parameters rounded
    half = policy.read(base / "only16" / policy.FILE)
    assert half.spec.dtype == "float16"
    for got, want in zip(leaves(half.actor), online):
        assert got.dtype == np.float16
        np.testing.assert_array_equal(got, want.astype(np.float16))
    # each run acts as its checkpointed agent does: exactly from float32, within float16's rounding from float16
    trainer = train.make_train(config)
    rng = np.random.default_rng(3)
    obs = jnp.asarray(rng.normal(size=(8, trainer.env.observation_size)), jnp.float32)
    goal = jnp.asarray(rng.normal(size=(8, trainer.env.goal_size)), jnp.float32)
    for r in range(2):
        agent = jax.tree.map(lambda x: x[r], state.agent)
        want = trainer.agent.act(agent, obs, goal, jax.random.PRNGKey(0), False)
        np.testing.assert_array_equal(policy.act(written, r, obs, goal), want)
        np.testing.assert_allclose(policy.act(half, r, obs, goal), want, atol=2e-2)
    assert not np.allclose(policy.act(written, 0, obs, goal), policy.act(written, 1, obs, goal))


@pytest.mark.parametrize("exp, actor_params", [("E0", 140_036), ("E2", 142_532)])
def test_a_fetchpush_runs_policy_file_is_its_actor_and_little_else(exp, actor_params):
    """The CPU study's one-seed FetchPush runs: the file is the actor's parameters (4 bytes each as float32, 2 as
    float16) plus a few KB, so no critic, target or optimizer state is in it."""
    job = next(j for j in ablation.jobs(ablation.load_grid(ablation.CPU_GRID)) if (j.task, j.label) == ("FetchPush", f"{exp}/seed0"))
    trainer = train.make_train(ablation.resolve(job))
    agent = trainer.agent.init(jax.random.PRNGKey(0), trainer.config.hparams.ddpg)
    agents = jax.tree.map(lambda x: x[None], agent)
    assert networks.param_count(agent.online.actor) == actor_params
    for dtype, width in (("float32", 4), ("float16", 2)):
        size = len(policy.to_bytes(policy.from_agents(agents, policy.make_spec(trainer, 150, dtype))))
        assert width * actor_params < size < width * actor_params + 4_000, (dtype, size)
    assert size < 400_000  # float16: under 400 KB a run


@pytest.mark.slow
@pytest.mark.filterwarnings(r"ignore:os\.fork\(\) was called:RuntimeWarning")  # the reader's ffmpeg subprocess
def test_render_and_evaluate_play_a_folder_holding_only_the_policy_file(folders, tmp_path, monkeypatch, capsys):
    base, config, state = folders
    folder = base / "only"
    assert sorted(p.name for p in folder.iterdir()) == sorted([run.CONFIG_FILE, policy.FILE])
    trainer = train.make_train(config)
    rng = np.random.default_rng(4)
    obs = jnp.asarray(rng.normal(size=(8, trainer.env.observation_size)), jnp.float32)
    goal = jnp.asarray(rng.normal(size=(8, trainer.env.goal_size)), jnp.float32)

    def acts_as_checkpointed(agent, r):
        want = trainer.agent.act(jax.tree.map(lambda x: x[r], state.agent), obs, goal, jax.random.PRNGKey(0), False)
        np.testing.assert_array_equal(trainer.agent.act(agent, obs, goal, jax.random.PRNGKey(0), False), want)

    played, play = {}, render.play

    def spy(plan, agent, *args):
        played["agent"] = agent
        return play(plan, agent, *args)

    monkeypatch.setattr(render, "play", spy)
    video = tmp_path / "only.mp4"
    argv = [str(folder), "--out", str(video), "--episodes", "1", "--seed-index", "1", "--width", "64", "--height", "48",
            "--style", "primitives", "--compile-cache", "off"]  # fmt: skip
    assert render.main(argv) == 0
    assert "(from its policy file)" in capsys.readouterr().err
    acts_as_checkpointed(played["agent"], 1)
    reader = imageio.get_reader(video)
    assert sum(1 for _ in reader) == STEPS + 1
    reader.close()

    mjx, play_mjx = {}, evaluate.play_mjx

    def spy_mjx(trainer_, agents, *args, **kwargs):
        mjx["agents"] = agents
        return play_mjx(trainer_, agents, *args, **kwargs)

    monkeypatch.setattr(evaluate, "play_mjx", spy_mjx)
    out = tmp_path / "transfer.json"
    argv = [str(folder), "--backend", "mjx", "--episodes", "2", "--out", str(out), "--compile-cache", "off"]
    assert evaluate.main(argv) == 0
    result = json.loads(out.read_text())
    assert (result["epoch"], result["episodes"], result["runs"]) == (EPOCH, 2, ["seed 0", "seed 1"])
    assert len(result["mjx"]["success"]) == 2 and "gymnasium" not in result
    for r in range(2):
        acts_as_checkpointed(jax.tree.map(lambda x: x[r], mjx["agents"]), r)


def error(capsys, main, argv, prog):
    assert main(argv) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith(f"{prog}: error:")]
    assert len(lines) == 1, lines
    return lines[0]


def test_a_folder_without_checkpoints_or_policy_file_or_with_a_wrong_one_is_refused(folders, tmp_path, capsys):
    base, config, _ = folders
    neither = r"holds neither a checkpoint \(checkpoints/.*\) nor a policy file \(policy\.msgpack: python -m phes_jax\.policy"
    video, result = str(tmp_path / "v.mp4"), str(tmp_path / "t.json")
    folder = str(base / "config-only")
    assert re.search(neither, error(capsys, render.main, [folder, "--out", video], "phes_jax.render"))
    assert re.search(neither, error(capsys, evaluate.main, [folder, "--backend", "mjx", "--out", result], "phes_jax.evaluate"))
    attention = tmp_path / "attention"
    write_run(attention, cfg.from_dict(cfg.set_key(cfg.to_dict(config), "network.kind", "attention")))
    assert re.search(neither, error(capsys, attention_plot.main, [str(attention)], "experiments.attention_plot"))
    # writing a policy file needs a checkpoint
    assert re.search(r"holds no checkpoint yet", error(capsys, policy.main, [folder], "phes_jax.policy"))
    assert not (base / "config-only" / policy.FILE).exists()
    # an epoch the policy file is not of
    message = error(capsys, render.main, [str(base / "only"), "--out", video, "--epoch", "3"], "phes_jax.render")
    assert re.search(r"--epoch 3: .* holds no checkpoint, only a policy file \(policy\.msgpack\) of epoch 2", message)
    # a file that is no policy file, and one written for another network than the folder's config
    broken = tmp_path / "broken"
    write_run(broken, config)
    (broken / policy.FILE).write_bytes(b"not msgpack at all")
    message = error(capsys, evaluate.main, [str(broken), "--backend", "mjx", "--out", result], "phes_jax.evaluate")
    assert re.search(r"policy\.msgpack: it cannot be read as a policy file", message)
    other = tmp_path / "other"
    write_run(other, cfg.from_dict(cfg.set_key(cfg.to_dict(config), "network.hidden", 16)))
    (other / policy.FILE).write_bytes((base / "only" / policy.FILE).read_bytes())
    message = error(capsys, render.main, [str(other), "--out", video], "phes_jax.render")
    assert re.search(r"policy\.msgpack does not match the run's config\.json in network \(the file's network: ", message)
    assert not Path(video).exists() and not Path(result).exists()


def test_the_driver_writes_the_policy_file_of_a_done_pair_from_its_checkpoint(tmp_path, capsys):
    grid_file = tmp_path / "grid.json"
    tiny_set = {"num_envs": 2, "epochs": 1, "cycles_per_epoch": 1, "updates_per_cycle": 1, "batch_size": 16,
                "eval_episodes": 2, "replay.capacity": 500, "network.hidden": 8, "network.layers": 1}  # fmt: skip
    grid_file.write_text(json.dumps({"seeds": 2, "seed_runs": True, "experiments": ["E0"],
                                     "tasks": {"PointReach": tiny_set}}))  # fmt: skip
    runs_dir, results_dir = tmp_path / "runs", tmp_path / "results"
    with_run, without = ablation.jobs(ablation.load_grid(grid_file))
    state = checkpointed(with_run.folder(runs_dir), ablation.resolve(with_run))
    for job in (with_run, without):
        write_results(job, job.folder(results_dir))
    argv = ["--grid", str(grid_file), "--runs-dir", str(runs_dir), "--results-dir", str(results_dir), "--no-transfer"]
    for extra in ([], ["--budget", "5", "--cost-profile", "none"]):
        (with_run.folder(results_dir) / policy.FILE).unlink(missing_ok=True)
        assert ablation.main(argv + extra) == 0, extra
        out = capsys.readouterr().out
        assert f"phes_jax.policy {with_run.folder(runs_dir)} --out {with_run.folder(results_dir) / policy.FILE}" in out
        assert f"E0/seed1: no {policy.FILE} in its results and no checkpoint in {without.folder(runs_dir)}" in out
        written = policy.read(with_run.folder(results_dir) / policy.FILE)
        assert written.spec.epoch == EPOCH
        for got, want in zip(leaves(written.actor), leaves(state.agent.online.actor)):
            np.testing.assert_array_equal(got, want)
        assert not (without.folder(results_dir) / policy.FILE).exists()
    # a done pair that has its policy file runs nothing
    assert ablation.main(argv) == 0
    assert "phes_jax.policy" not in capsys.readouterr().out


def test_the_attention_plot_reads_the_half_with_attention_and_refuses_one_without(tmp_path, capsys):
    """By default the actor where it has attention, else the critic; a half without attention is an error naming
    the one with it, before anything is read or compiled."""
    config = tiny("PointReach")
    for kind, default in (("attention", "actor"), ("attention-critic", "critic"), ("attention-actor", "actor")):
        network = cfg.from_dict(cfg.set_key(cfg.to_dict(config), "network.kind", kind)).network
        assert attention_plot.choose_network(network, None, tmp_path) == default
        for half in network.attention_halves():
            assert attention_plot.choose_network(network, half, tmp_path) == half
    for kind, asked, message in (
        ("mlp", [], r"network\.kind='mlp', which has no attention"),
        ("attention-critic", ["--network", "actor"], r"whose actor has no attention; pass --network critic$"),
        ("attention-actor", ["--network", "critic"], r"whose critic has no attention; pass --network actor$"),
    ):
        folder = tmp_path / kind
        write_run(folder, cfg.from_dict(cfg.set_key(cfg.to_dict(config), "network.kind", kind)))
        assert re.search(message, error(capsys, attention_plot.main, [str(folder), *asked], attention_plot.PROG))
        assert not (folder / attention_plot.FILE).exists()


@pytest.mark.slow
def test_attention_weights_of_a_folder_holding_only_the_policy_file(tmp_path, capsys):
    """Without a replay, the inputs are deterministic episodes of each seed's policy; the weights are its actor's
    on them."""
    data = cfg.to_dict(tiny("PointReach", seeds=2))
    for key, value in (("network.kind", "attention"), ("network.embed_dim", 8), ("network.heads", 2), ("network.ff_dim", 8)):
        data = cfg.set_key(data, key, value)
    config = cfg.from_dict(data)
    state = checkpointed(tmp_path / "run", config)
    folder = policy_only(tmp_path / "only", tmp_path / "run")
    out = tmp_path / "attention.json"
    assert attention_plot.main([str(folder), "--out", str(out), "--episodes", "3"]) == 0
    record = json.loads(out.read_text())
    trainer = train.make_train(config)
    assert record["epoch"] == EPOCH and record["seeds"] == 2
    assert record["observations_per_seed"] == 3 * trainer.env.episode_length
    assert "deterministic episodes of each seed's policy" in record["inputs"]
    agents = state.agent
    inputs = attention_plot.played_inputs(trainer, agents, 3)
    for r, (obs, goal) in enumerate(inputs):
        agent = jax.tree.map(lambda x: x[r], agents)
        want = networks.attention_weights(trainer.networks.actor, agent.online.actor, *trainer.agent.normalize(agent, obs, goal))
        np.testing.assert_allclose(record["weights"][r], np.asarray(jnp.mean(want, axis=1)), atol=2e-6)
    assert not np.allclose(record["weights"][0], record["weights"][1])

    # the critic's weights are its own (at the actor's actions), and a policy file, holding no critic, has none
    critic = attention_plot.attention_record(trainer, agents, inputs, EPOCH, "played", "critic")
    assert critic["network"] == "critic" and record["network"] == "actor"
    for r, (obs, goal) in enumerate(inputs):
        agent = jax.tree.map(lambda x: x[r], agents)
        normalized = trainer.agent.normalize(agent, obs, goal)
        action = trainer.networks.actor.apply(agent.online.actor, *normalized)
        want = networks.attention_weights(trainer.networks.critic, agent.online.critic, *normalized, action)
        np.testing.assert_allclose(critic["weights"][r], np.asarray(jnp.mean(want, axis=1)), atol=2e-6)
    assert not np.allclose(critic["weights"], record["weights"], atol=1e-3)
    message = r"holds a policy file \(policy\.msgpack\) and no checkpoint: .* the critic's attention needs the run's"
    refused = error(capsys, attention_plot.main, [str(folder), "--network", "critic"], attention_plot.PROG)
    assert re.search(message, refused)


def test_the_paired_float16_comparison_reads_the_difference_from_the_discordant_episodes():
    a = np.array([1, 1, 1, 0, 0], bool)
    b = np.array([1, 0, 1, 1, 1], bool)
    r = policy_precision.paired(a, b)
    assert (r["lost"], r["gained"]) == (1, 2)
    assert r["float32"] == pytest.approx(0.6) and r["float16"] == pytest.approx(0.8)
    assert r["difference"] == pytest.approx(0.2)
    half = 1.959964 * np.sqrt((3 / 5 - 0.2**2) / 5)
    assert r["difference_ci95"] == pytest.approx([0.2 - half, 0.2 + half])
    assert r["mcnemar_p"] == pytest.approx(1.0)
    # ten episodes gained, none lost: the exact two-sided McNemar p is 2 / 2**10
    many = policy_precision.paired(np.zeros(100, bool), np.arange(100) < 10)
    assert many["mcnemar_p"] == pytest.approx(2 / 2**10)
    assert many["difference_ci95"][0] > 0
    same = policy_precision.paired(a, a)
    assert same["difference"] == 0 and same["difference_ci95"] == [0, 0] and same["mcnemar_p"] == 1.0
    with pytest.raises(ValueError, match="equal non-empty"):
        policy_precision.paired(a, b[:4])
