"""Config tree: presets, overrides, type checks, the traced grid (no compilation)."""

import json

import jax
import numpy as np
import pytest

from phes_jax import config as cfg
from phes_jax import networks, train


def small(**overrides):
    data = cfg.merge(cfg.load_preset("E0"), cfg.load_preset(cfg.CPU_PRESET))
    data = cfg.merge(data, {"env": "PointReach"})
    for key, value in overrides.items():
        data = cfg.set_key(data, key, value)
    return data


@pytest.mark.parametrize("name", [*cfg.EXPERIMENTS, cfg.CPU_PRESET])
def test_every_preset_is_valid_and_round_trips(name):
    data = cfg.load_preset(name)
    if name == cfg.CPU_PRESET:
        data = cfg.merge(cfg.load_preset("E0"), data)
    config = cfg.from_dict(data)
    assert cfg.from_dict(json.loads(cfg.dumps(config))) == config
    # a preset sets every key explicitly, so editing a class default cannot change an experiment; but for
    # network.mlp_hidden, which only a split network.kind uses (any other kind must hold its default)
    if name != cfg.CPU_PRESET:
        unused = set() if config.network.kind in networks.SPLIT_KINDS else {"network.mlp_hidden"}
        assert {k for k, _ in cfg.flatten(data)} >= (cfg.STATIC_KEYS | cfg.TRACED_KEYS) - unused


def test_a_tasks_cpu_preset_goes_over_the_cpu_default_and_the_cli_picks_it_by_task(monkeypatch):
    from phes_jax import run

    base = cfg.load_preset(cfg.CPU_PRESET)
    push = cfg.cpu_preset("FetchPush")
    own = cfg.load_preset(str(cfg.PRESET_DIR / f"{cfg.CPU_PRESET}_FetchPush.json"))
    assert push == cfg.merge(base, own) and push != base
    assert push["replay"]["capacity"] == base["replay"]["capacity"]  # what the task's file leaves to the default
    assert cfg.cpu_preset("FetchReach") == base  # no file of its own
    pnp = cfg.cpu_preset("FetchPickAndPlace")
    assert pnp["replay"]["capacity"] == 1_000_000 != base["replay"]["capacity"]  # E0's buffer, as measured
    assert (pnp["num_envs"], pnp["updates_per_cycle"]) == (own["num_envs"], own["updates_per_cycle"])
    # E1's own FetchPush schedule goes over the task's; E0 and a task without an E1 file keep the task's
    e1 = cfg.cpu_preset("FetchPush", "E1")
    e1_own = cfg.load_preset(str(cfg.PRESET_DIR / f"{cfg.CPU_PRESET}_FetchPush_E1.json"))
    assert e1 == cfg.merge(push, e1_own) and e1["updates_per_cycle"] != push["updates_per_cycle"]
    assert e1["num_envs"] == own["num_envs"]  # what E1's file leaves to the task's
    assert cfg.cpu_preset("FetchPush", "E0") == push and cfg.cpu_preset("FetchPickAndPlace", "E1") == pnp
    assert cfg.cpu_preset("FetchPush", str(cfg.PRESET_DIR / "E1.json")) == push  # a preset path names no schedule
    names = [p.name for p in cfg.cpu_preset_files("FetchPush", "E1")]  # what the CLI names as it starts
    assert names == ["cpu.json", "cpu_FetchPush.json", "cpu_FetchPush_E1.json"]
    assert [p.name for p in cfg.cpu_preset_files("FetchReach", "E1")] == ["cpu.json"]
    # the scope of each layer (what --help says it is for) inverts its name
    layers = cfg.cpu_preset_files("FetchPush", "E1")[1:]
    assert [cfg.cpu_preset_scope(p) for p in layers] == [("FetchPush", None), ("FetchPush", "E1")]
    assert cfg.cpu_preset_scope(cfg.PRESET_DIR / "cpu_FetchPickAndPlace_E3.json") == ("FetchPickAndPlace", "E3")
    monkeypatch.setattr(run, "_on_cpu", lambda: True)
    for argv in (["--env", "FetchPush"], ["--set", "env=FetchPush"]):
        config = run.resolve_config(run.build_parser().parse_args(argv), None)
        assert (config.num_envs, config.updates_per_cycle, config.eval_episodes) == (
            own["num_envs"], own["updates_per_cycle"], own["eval_episodes"])
    e1_run = run.resolve_config(run.build_parser().parse_args(["--exp", "E1", "--env", "FetchPush"]), None)
    assert (e1_run.updates_per_cycle, e1_run.epochs, e1_run.num_envs) == (
        e1["updates_per_cycle"], e1["epochs"], e1["num_envs"])
    reach = run.resolve_config(run.build_parser().parse_args(["--env", "FetchReach"]), None)
    assert reach.num_envs == base["num_envs"]
    full = run.resolve_config(run.build_parser().parse_args(["--env", "FetchPush", "--size", "full"]), None)
    assert full.num_envs == cfg.load_preset("E0")["num_envs"]


def test_ablation_presets_differ_only_in_replay_and_network_kind():
    flat = {name: dict(cfg.flatten(cfg.load_preset(name))) for name in ("E0", "E1", "E2", "E3")}
    kinds = {"E1": ("phes", "mlp"), "E2": ("her", "attention"), "E3": ("phes", "attention")}
    for name, (replay_kind, network_kind) in kinds.items():
        diff = {k for k in flat["E0"] if flat["E0"][k] != flat[name][k]} - {"description"}
        expected = {k for k, v in (("replay.kind", replay_kind), ("network.kind", network_kind)) if flat["E0"][k] != v}
        # the attention presets may also set the head width that matches E0's parameter count
        assert expected <= diff <= expected | ({"network.hidden"} if network_kind == "attention" else set())
        assert (flat[name]["replay.kind"], flat[name]["network.kind"]) == (replay_kind, network_kind)


def test_attention_presets_match_the_mlp_parameter_count():
    counts = {name: train.param_counts(train.make_train(cfg.from_dict(cfg.load_preset(name)))) for name in ("E0", "E2")}
    assert abs(counts["E2"]["total"] - counts["E0"]["total"]) <= 0.05 * counts["E0"]["total"], counts


def test_baselines_preset_reproduces_the_baselines_schedule():
    c = cfg.from_dict(cfg.load_preset("baselines"))
    assert c.num_envs == 19 * 2 and c.batch_size == 19 * 256
    assert (c.updates_per_cycle, c.cycles_per_epoch) == (40, 50)
    assert c.num_envs * 50 * c.cycles_per_epoch == 95_000  # env steps per epoch (T = 50)
    assert c.eval_episodes == 19 * 10 * 2
    assert c.replay.kind == "her" and c.network.kind == "mlp"


def test_command_line_strings_are_converted_to_field_types():
    c = cfg.from_dict(small(num_envs="12", **{"replay.alpha": "0.25", "network.fold_goal_projection": "true"}))
    assert c.num_envs == 12 and isinstance(c.num_envs, int)
    assert c.hparams.replay.alpha == 0.25
    assert c.network.fold_goal_projection is True


def test_static_and_traced_fields_land_in_their_parts():
    c = cfg.from_dict(small(**{"replay.k": "2", "replay.beta0": "0.5", "ddpg.gamma": "0.9"}))
    assert c.replay.k == 2
    assert c.hparams.replay.beta0 == 0.5 and c.hparams.ddpg.gamma == 0.9
    assert "replay.k" in cfg.STATIC_KEYS and "replay.beta0" in cfg.TRACED_KEYS
    assert not cfg.STATIC_KEYS & cfg.TRACED_KEYS


def test_env_overrides_are_kept_as_kwargs():
    c = cfg.from_dict(small(**{"env.max_step": "0.2"}))
    assert c.env_kwargs == {"max_step": 0.2}


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"num_envs": "2.5"}, "'num_envs': must be an integer"),
        ({"epochs": "0"}, "'epochs': must be >= 1"),
        ({"batch_size": "-3"}, "'batch_size': must be >= 1"),
        ({"batch_size": "200000"}, "larger than the buffer can hold"),
        ({"replay.kind": "per"}, "kind"),
        ({"replay.alpha": "1.5"}, "alpha"),
        ({"ddpg.gamma": "high"}, "'ddpg.gamma': must be a number"),
        ({"network.heads": "3"}, "heads"),
    ],
)
def test_invalid_values_name_the_key(overrides, message):
    with pytest.raises(ValueError, match=message):
        cfg.from_dict(small(**overrides))


def test_unknown_keys_are_errors():
    with pytest.raises(cfg.ConfigError, match="unknown option 'replay.alpah'"):
        small(**{"replay.alpah": "0.3"})
    with pytest.raises(cfg.ConfigError, match="unknown key"):
        cfg.from_dict({**small(), "epochz": 3})


def test_sweep_builds_the_grid_of_traced_values():
    data = cfg.set_sweep(small(seeds="2"), "replay.alpha", ["0.0", "0.6"])
    data = cfg.set_sweep(data, "ddpg.gamma", ["0.9", "0.95", "0.98"])
    c = cfg.from_dict(data)
    assert (c.num_points, c.num_runs) == (6, 12)
    points = cfg.point_hparams(c)
    assert [label for label, _ in points][:2] == ["replay.alpha=0,ddpg.gamma=0.9", "replay.alpha=0,ddpg.gamma=0.95"]
    hp = cfg.batched_hparams(c)
    assert hp.replay.alpha.shape == (12,) and hp.replay.alpha.dtype == np.float32
    # run r = point r // seeds, seed r % seeds
    np.testing.assert_allclose(hp.replay.alpha, [0.0] * 6 + [0.6] * 6)
    np.testing.assert_allclose(hp.ddpg.gamma, np.tile(np.repeat([0.9, 0.95, 0.98], 2), 2), rtol=1e-6)
    # untouched traced values are the config's
    np.testing.assert_allclose(hp.replay.beta0, np.full(12, c.hparams.replay.beta0))
    assert jax.tree.structure(hp) == jax.tree.structure(c.hparams)


@pytest.mark.parametrize("key", ["network.hidden", "num_envs", "replay.k"])
def test_sweeping_a_static_field_says_to_run_separate_runs(key):
    with pytest.raises(cfg.ConfigError, match="shape-defining.*separate run"):
        cfg.from_dict(cfg.set_sweep(small(), key, ["1", "2"]))


def test_sweep_values_are_validated_per_point():
    with pytest.raises(ValueError, match="sweep point replay.alpha=1.5"):
        cfg.from_dict(cfg.set_sweep(small(), "replay.alpha", ["0.5", "1.5"]))


def test_help_lists_every_key_with_its_meaning():
    rows = cfg.key_help(cfg.load_preset("E0"))
    keys = {k for k, *_ in rows}
    assert keys == (cfg.STATIC_KEYS | cfg.TRACED_KEYS)
    assert all(meaning for _, _, _, meaning in rows)
    assert {k for k, _, traced, _ in rows if traced} == cfg.TRACED_KEYS


def test_a_saved_config_without_a_newer_field_compares_as_its_default():
    """A config saved before a field existed ran with its default: not a difference; any other value is."""
    from phes_jax import run

    now = cfg.to_dict(cfg.from_dict(cfg.load_preset("E2")))
    saved = json.loads(json.dumps(now))
    del saved["network"]["norm"]
    assert run.differences(saved, now) == []
    changed = cfg.set_key(now, "network.norm", "pre")
    assert run.differences(saved, changed) == ["network.norm: saved 'post', now 'pre'"]
    assert run.differences(now, cfg.set_key(now, "network.hidden", 200)) == ["network.hidden: saved 208, now 200"]
