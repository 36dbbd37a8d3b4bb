"""The attention-design screen's grid (experiments/screen_attention_cpu.json, docs/ABLATION.md)."""

import jax
import pytest

import envs
from experiments import ablation
from phes_jax import config as cfg
from phes_jax import networks

GRID = ablation.ROOT / "experiments" / "screen_attention_cpu.json"
SCREEN = ablation.load_grid(GRID)
DESIGNS = [j for j in ablation.jobs(SCREEN) if j.group == ablation.CONTROL]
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
    e0 = next(j for j in ablation.jobs(SCREEN) if j.name == "E0")
    assert config.network.kind == "attention" and config.replay.kind == "her"
    reference = _params(ablation.resolve(e0).network)
    assert abs(_params(config.network) - reference) <= 0.02 * reference
    # against E2 on the same schedule, a design changes only its network and learning rates
    e2 = dict(cfg.flatten(cfg.merge(cfg.to_dict(ablation.resolve(e0)), {"network": cfg.load_preset("E2")["network"]})))
    ours = dict(cfg.flatten(cfg.to_dict(config)))
    changed = {k for k in ours if k != "description" and ours[k] != e2.get(k)}
    assert changed and all(k.startswith(DESIGN_KEYS) for k in changed), changed
