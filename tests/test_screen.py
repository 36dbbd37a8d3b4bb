"""The attention-design screen's grid (experiments/screen_attention_cpu.json, docs/ABLATION.md)."""

import shutil

import jax
import numpy as np
import pytest

import envs
from experiments import ablation, screen
from phes_jax import config as cfg
from phes_jax import networks

GRID = ablation.ROOT / "experiments" / "screen_attention_cpu.json"
SCREEN = ablation.load_grid(GRID)
SPLIT_NAMES = {c.name for c in SCREEN.controls if screen.is_split(c)}
DESIGNS = [
    j for j in ablation.jobs(SCREEN) if j.group == ablation.CONTROL and j.exp == "E2" and j.name not in SPLIT_NAMES
]
SPLITS = [j for j in ablation.jobs(SCREEN) if j.name in SPLIT_NAMES]
# what a design may change against E2 on the screen's schedule: the network and the learning rates
DESIGN_KEYS = ("network.", "ddpg.actor_lr", "ddpg.critic_lr")


def _params(network: networks.NetworkConfig) -> int:
    env = envs.make("FetchPush")
    nets = networks.make_networks(
        network,
        obs_size=env.observation_size,
        goal_size=env.goal_size,
        action_size=env.action_size,
        obs_tokens=env.obs_tokens,
    )
    return networks.param_count(jax.eval_shape(lambda rng: networks.init_params(nets, rng), jax.random.key(0)))


def test_the_screen_has_six_or_more_designs_and_the_e0_reference():
    assert len(DESIGNS) >= 6
    assert list(SCREEN.experiments) == ["E0"]


@pytest.mark.parametrize("job", DESIGNS, ids=[j.name for j in DESIGNS])
def test_each_design_is_size_matched_to_e0_and_uses_uniform_her(job):
    config = ablation.resolve(job)
    e0 = next(j for j in ablation.jobs(SCREEN) if (j.name, j.seed) == ("E0", job.seed))
    assert config.network.kind == "attention" and config.replay.kind == "her"
    reference = _params(ablation.resolve(e0).network)
    assert abs(_params(config.network) - reference) <= 0.02 * reference
    # against E2 on the same schedule, a design changes only its network and learning rates
    e2 = dict(cfg.flatten(cfg.merge(cfg.to_dict(ablation.resolve(e0)), {"network": cfg.load_preset("E2")["network"]})))
    ours = dict(cfg.flatten(cfg.to_dict(config)))
    changed = {k for k in ours if k != "description" and ours[k] != e2.get(k)}
    assert changed and all(k.startswith(DESIGN_KEYS) for k in changed), changed


def _half_params(network: networks.NetworkConfig) -> dict[str, int]:
    env = envs.make("FetchPush")
    nets = networks.make_networks(network, obs_size=env.observation_size, goal_size=env.goal_size,
                                  action_size=env.action_size, obs_tokens=env.obs_tokens)  # fmt: skip
    actor, critic = jax.eval_shape(lambda rng: networks.init_params(nets, rng), jax.random.key(0))
    return {"actor": networks.param_count(actor), "critic": networks.param_count(critic)}


def test_the_split_runs_pair_the_first_designs_attention_half_with_e0s_mlp_half_and_are_not_ranked():
    assert {j.name for j in SPLITS} == {"attn-critic", "attn-actor"}
    first = next(j for j in DESIGNS if j.name == "first")
    e0 = next(j for j in ablation.jobs(SCREEN) if (j.name, j.seed) == ("E0", first.seed))
    attention, mlp = _half_params(ablation.resolve(first).network), _half_params(ablation.resolve(e0).network)
    for job in SPLITS:
        config = ablation.resolve(job)
        assert config.replay.kind == "her"
        halves = _half_params(config.network)
        (with_attention,) = config.network.attention_halves()
        without = "actor" if with_attention == "critic" else "critic"
        assert job.name == f"attn-{with_attention}"
        assert halves[with_attention] == attention[with_attention] and halves[without] == mlp[without]
    # the rule ranks the designs only; SCREEN.md names each run's role
    text = (ablation.RESULTS.parent / GRID.stem / screen.SCREEN).read_text()
    for job in SPLITS:
        assert f"| {job.name} | split |" in text
    assert "| first | design |" in text and "| E0 | reference |" in text


def _seed(score, first_learns=None):
    return screen.SeedResult(score, first_learns, None, score, score, 1.0, 1.0, "cpu, 2 CPUs")


def test_the_screen_score_is_the_mean_of_the_last_ten_epochs():
    epochs = np.arange(1, 61)
    values = np.where(epochs > 50, 0.8, 0.1)
    values[-1] = 0.7
    r = screen.seed_result(epochs, values, {"host": {"cpu": "x", "cpus": 2}})
    assert r.score == pytest.approx(0.79)
    assert r.first_learns == 51 and r.first_90 is None and r.best == pytest.approx(0.8)


def test_first_epoch_counts_a_float32_fraction_stored_just_under_its_level():
    # 45 of 50 episodes as the metrics store it (float32, read back as 0.89999998)
    values = np.array([0.5, float(np.float32(45) / np.float32(50)), 0.95])
    assert screen.first_epoch(np.arange(1, 4), values, 0.9) == 2
    assert screen.first_epoch(np.arange(1, 4), np.array([0.5, 0.88, 0.89]), 0.9) is None


def test_stage2_takes_the_three_best_and_breaks_ties_by_the_earlier_epoch_at_half():
    seed0 = {
        "a": _seed(0.90, 40),
        "b": _seed(0.89, 20),  # within 0.02 of a and earlier at 0.5: ahead of a
        "c": _seed(0.60, 30),
        "d": _seed(0.59, None),  # never at 0.5: stays behind c
        "e": _seed(0.10),
    }
    assert screen.stage2(seed0) == ["b", "a", "c"]


def test_the_rule_owes_seeds_then_chooses_only_a_design_that_learns_on_every_seed():
    designs = ["a", "b", "c", "d"]
    results = {"a": {0: _seed(0.9)}, "b": {0: _seed(0.8)}, "c": {0: _seed(0.7)}}
    assert screen.decide(designs, results).owed == [("d", 0)]
    results["d"] = {0: _seed(0.1)}
    decision = screen.decide(designs, results)
    assert decision.stage2 == ["a", "b", "c"] and ("a", 1) in decision.owed and decision.chosen is None
    results["a"].update({1: _seed(0.4)})  # a seed under 0.5: a is out, whatever its seed 2 will score
    results["b"].update({1: _seed(0.7), 2: _seed(0.6)})
    results["c"].update({1: _seed(0.8)})
    decision = screen.decide(designs, results)  # c's seed 2 can still change the choice (b or c)
    assert decision.chosen is None and decision.out == ("a",) and decision.owed == [("a", 2), ("c", 2)]
    results["c"][2] = _seed(0.8)
    decision = screen.decide(designs, results)  # a's seed 2 is owed but cannot change it: decided
    assert decision.chosen == "c" and decision.owed == [("a", 2)]  # 0.767 against b's 0.700
    results["a"][2] = _seed(1.0)  # a's best seeds do not bring it back
    assert screen.decide(designs, results).chosen == "c" and screen.decide(designs, results).owed == []
    for d in ("b", "c"):
        results[d][2] = _seed(0.2)
    decision = screen.decide(designs, results)
    assert decision.chosen is None and decision.none_learns
    del results["b"][2], results["c"][2]
    results["b"][1] = results["c"][1] = _seed(0.3)  # every design out before its seed 2: decided, seeds 2 owed
    decision = screen.decide(designs, results)
    assert decision.none_learns and decision.chosen is None and decision.owed == [("b", 2), ("c", 2)]


def test_screen_md_equals_what_the_committed_results_give(tmp_path):
    committed = ablation.RESULTS.parent / GRID.stem
    results = tmp_path / GRID.stem
    if committed.is_dir():
        shutil.copytree(committed, results)
    text = screen.build(results, SCREEN)
    assert (committed / screen.SCREEN).read_text() == text, "experiments/results/screen_attention_cpu: run make docs"
