"""Concat MLP and cross-attention networks: shapes, token layouts, parameter counts, attention."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.base import Token
from envs.fetch.env import OBJECT_TOKENS, REACH_TOKENS
from envs.point import PointReach
from phes_jax import networks as N

FETCH = dict(obs_size=25, goal_size=3, action_size=4, obs_tokens=OBJECT_TOKENS)
REACH = dict(obs_size=10, goal_size=3, action_size=4, obs_tokens=REACH_TOKENS)
POINT = dict(obs_size=4, goal_size=2, action_size=2, obs_tokens=PointReach.obs_tokens)
LAYOUTS = {"fetch": FETCH, "reach": REACH, "point": POINT}
SIZE_KEYS = ("obs_size", "goal_size", "action_size")
SMALL_ATTENTION = N.NetworkConfig(kind="attention", hidden=32, layers=2, embed_dim=16, heads=4, ff_dim=32)
# the split kinds' (actor, critic) halves, written out
SPLIT = {"attention-critic": ("mlp", "attention"), "attention-actor": ("attention", "mlp")}


@functools.lru_cache(maxsize=None)
def _build(config, layout="fetch"):
    """Networks and their initial ``(actor_params, critic_params)``, built once per test session.

    The key is an rbg key: its initialisers compile several times faster than threefry's on the CPU.
    """
    nets = N.make_networks(config, **LAYOUTS[layout])
    return nets, jax.jit(lambda rng: N.init_params(nets, rng))(jax.random.key(0, impl="rbg"))


@functools.lru_cache(maxsize=None)
def _jit(module, weights=False):
    """``module.apply`` (or ``attention_weights`` of ``module``), jitted once per module."""
    return jax.jit(functools.partial(N.attention_weights, module) if weights else module.apply)


def _weights(module, params, *inputs):
    return _jit(module, weights=True)(params, *inputs)


def _count(config, layout="fetch"):
    """Total parameters of actor and critic, from shapes only."""
    nets = N.make_networks(config, **LAYOUTS[layout])
    return N.param_count(jax.eval_shape(lambda rng: N.init_params(nets, rng), jax.random.key(0)))


def _inputs(sizes, batch=3, seed=1, scale=1.0):
    """Random inputs; batch 3 is the readout test's, so jitted functions compile once for all tests."""
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    return (
        scale * jax.random.normal(k1, (batch, sizes["obs_size"])),
        scale * jax.random.normal(k2, (batch, sizes["goal_size"])),
        jax.random.uniform(k3, (batch, sizes["action_size"]), minval=-1, maxval=1),
    )


@pytest.mark.parametrize(
    "field, value",
    [
        ("kind", "transformer"),
        ("heads", 3),
        ("hidden", 0),
        ("mlp_hidden", 0),
        ("attn_layers", -1),
        ("goal_tokens", "pairs"),
        ("attention_impl", "flash"),
        ("norm", "batch"),
        ("pooling", "max"),
    ],
)
def test_config_errors_name_the_field(field, value):
    config = dataclasses.replace(N.NetworkConfig(kind="attention"), **{field: value})
    with pytest.raises(ValueError, match=field):
        N.make_networks(config, **FETCH)


@pytest.mark.parametrize("kind", ["mlp", "attention"])
def test_mlp_hidden_with_a_kind_without_an_mlp_half_is_an_error_that_says_to_set_hidden(kind):
    with pytest.raises(ValueError, match=r"'mlp_hidden'.*kind='" + kind + r"' mlp_hidden=128 would be ignored: set the "
                       "width with hidden instead"):
        N.make_networks(N.NetworkConfig(kind=kind, mlp_hidden=128), **FETCH)
    N.NetworkConfig(kind=kind).validate()


@pytest.mark.parametrize("kind", SPLIT)
@pytest.mark.parametrize("value", [0, -8, 1.5])
def test_a_split_kinds_mlp_hidden_must_be_a_positive_int(kind, value):
    with pytest.raises(ValueError, match=r"'mlp_hidden': must be a positive int"):
        N.NetworkConfig(kind=kind, mlp_hidden=value).validate()
    N.NetworkConfig(kind=kind, mlp_hidden=128).validate()


@pytest.mark.parametrize(
    "tokens",
    [
        OBJECT_TOKENS[:-1],  # stops short of the observation
        OBJECT_TOKENS[:3] + OBJECT_TOKENS[4:],  # gap
        (Token("a", 0, 3), Token("b", 2, 25)),  # overlap
    ],
)
def test_layout_that_does_not_tile_the_observation_is_rejected(tokens):
    for kind in N.KINDS:
        with pytest.raises(ValueError, match="token layout"):
            N.make_networks(N.NetworkConfig(kind=kind), **{**FETCH, "obs_tokens": tokens})


def test_repeated_token_names_are_rejected():
    tokens = (Token("pos", 0, 2), Token("pos", 2, 4))
    with pytest.raises(ValueError, match="unique"):
        N.make_networks(SMALL_ATTENTION, obs_size=4, goal_size=2, action_size=2, obs_tokens=tokens)


# the attention designs of the screen (docs/ABLATION.md), at test size
DESIGNS = {
    "pre-norm": dataclasses.replace(SMALL_ATTENTION, norm="pre"),
    "no-norm": dataclasses.replace(SMALL_ATTENTION, norm="none"),
    "flatten": dataclasses.replace(SMALL_ATTENTION, pooling="flatten"),
    "query-pool": dataclasses.replace(SMALL_ATTENTION, pooling="query"),
}


SPLITS = {kind: dataclasses.replace(SMALL_ATTENTION, kind=kind, mlp_hidden=48) for kind in SPLIT}


@pytest.mark.parametrize("layout", ["fetch", "reach", "point"])
@pytest.mark.parametrize(
    "config",
    [N.NetworkConfig(), SMALL_ATTENTION, *DESIGNS.values(), *SPLITS.values()],
    ids=["mlp", "attention", *DESIGNS, *SPLITS],
)
def test_shapes(config, layout):
    sizes = LAYOUTS[layout]
    nets = N.make_networks(config, **sizes)
    params = jax.eval_shape(lambda rng: N.init_params(nets, rng), jax.random.key(0))
    obs, goal, action = (jax.ShapeDtypeStruct((5, 7, sizes[k]), jnp.float32) for k in SIZE_KEYS)
    assert jax.eval_shape(nets.actor.apply, params[0], obs, goal).shape == (5, 7, sizes["action_size"])
    assert jax.eval_shape(nets.critic.apply, params[1], obs, goal, action).shape == (5, 7)


@pytest.mark.parametrize("config", [N.NetworkConfig(), SMALL_ATTENTION], ids=["mlp", "attention"])
def test_outputs_are_bounded_and_vary_with_the_inputs(config):
    nets, (actor_p, critic_p) = _build(config)
    obs, goal, action = _inputs(FETCH, scale=5.0)
    pi = _jit(nets.actor)(actor_p, obs, goal)
    q = _jit(nets.critic)(critic_p, obs, goal, action)
    assert float(jnp.max(jnp.abs(pi))) <= 1.0
    assert float(jnp.min(jnp.std(pi, 0))) > 1e-3 and float(jnp.std(q)) > 1e-3
    # The critic in two parts (features shared by Q(s, a) and Q(s, pi)) is the same function.
    @jax.jit
    def two_parts(params, obs, goal, action):
        features = nets.critic.apply(params, obs, goal, method="features")
        return nets.critic.apply(params, features, action, method="value")

    np.testing.assert_allclose(two_parts(critic_p, obs, goal, action), q, rtol=1e-5, atol=1e-6)


def test_mlp_is_the_baselines_network():
    nets, (actor_p, critic_p) = _build(N.NetworkConfig())
    dense = lambda n_in, n_out: (n_in + 1) * n_out  # noqa: E731
    assert N.param_count(actor_p) == dense(28, 256) + 2 * dense(256, 256) + dense(256, 4)
    assert N.param_count(critic_p) == dense(32, 256) + 2 * dense(256, 256) + dense(256, 1)
    # Forward pass by hand: relu layers, tanh output; zero biases and Xavier-uniform kernels at init.
    obs, goal, action = _inputs(FETCH)
    layers = [actor_p["params"]["mlp"][f"Dense_{i}"] for i in range(4)]
    x = np.concatenate([obs, goal], -1)
    for i, layer in enumerate(layers):
        assert not np.any(layer["bias"])
        fan_in, fan_out = layer["kernel"].shape
        assert np.max(np.abs(layer["kernel"])) <= np.sqrt(6 / (fan_in + fan_out))
        x = x @ layer["kernel"] + layer["bias"]
        x = np.maximum(x, 0) if i < 3 else np.tanh(x)
    np.testing.assert_allclose(nets.actor.apply(actor_p, obs, goal), x, atol=1e-5)


@pytest.mark.parametrize("kind", SPLIT)
def test_a_split_kind_builds_the_attention_half_of_attention_and_the_mlp_half_of_mlp(kind):
    """Each half is the module, parameter shapes and function (on the reference's parameters) that
    ``"attention"`` or ``"mlp"`` builds from the same fields (``"mlp"``: width ``mlp_hidden``, 48, not the head
    width 32); the MLP half's parameter count is also the hand count."""
    nets = N.make_networks(SPLITS[kind], **FETCH)
    shapes = jax.eval_shape(lambda rng: N.init_params(nets, rng), jax.random.key(0))
    references = {"attention": SMALL_ATTENTION, "mlp": dataclasses.replace(SMALL_ATTENTION, kind="mlp", hidden=48)}
    dense = lambda n_in, n_out: (n_in + 1) * n_out  # noqa: E731
    mlp_counts = {
        "actor": dense(28, 48) + dense(48, 48) + dense(48, 4),
        "critic": dense(32, 48) + dense(48, 48) + dense(48, 1),
    }
    inputs = _inputs(FETCH, scale=2.0)
    assert SPLITS[kind].attention_halves() == tuple(h for h, k in zip(N.HALVES, SPLIT[kind]) if k == "attention")
    for i, (half, half_kind) in enumerate(zip(N.HALVES, SPLIT[kind])):
        ref_nets, ref_params = _build(references[half_kind])
        module, ref = getattr(nets, half), getattr(ref_nets, half)
        assert module == ref and N.has_attention(module) == (half_kind == "attention"), half
        assert jax.tree.map(jnp.shape, shapes[i]) == jax.tree.map(jnp.shape, ref_params[i])
        assert N.param_count(shapes[i]) == N.param_count(ref_params[i])
        if half_kind == "mlp":
            assert N.param_count(shapes[i]) == mlp_counts[half]
        args = inputs[: 2 + i]  # the critic also takes the action
        out = jax.jit(module.apply)(ref_params[i], *args)  # compiled from the split's own module
        np.testing.assert_array_equal(out, _jit(ref)(ref_params[i], *args))
        assert float(jnp.std(out)) > 1e-3
    mlp = SPLIT[kind].index("mlp")
    with pytest.raises(ValueError, match="has no attention"):
        N.attention_weights(getattr(nets, N.HALVES[mlp]), shapes[mlp], *inputs[: 2 + mlp])


def test_size_matched_attention_has_the_mlp_parameter_count():
    mlp_count = _count(N.NetworkConfig())
    assert mlp_count == 280325
    matched = N.size_matched(N.NetworkConfig(kind="attention"), **FETCH)
    assert matched.kind == "attention" and matched.embed_dim == 64 and matched.hidden % 8 == 0
    assert _count(N.NetworkConfig(kind="attention")) > 1.3 * mlp_count  # so matching had work to do
    error = abs(_count(matched) - mlp_count)
    assert error / mlp_count < 0.03
    for other in (matched.hidden - 8, matched.hidden + 8):
        assert error <= abs(_count(dataclasses.replace(matched, hidden=other)) - mlp_count)


def test_each_state_token_embeds_only_its_own_slice():
    emb = N.StateTokens(OBJECT_TOKENS, 8)
    obs = jax.random.normal(jax.random.key(0), (25,))
    params = emb.init(jax.random.key(1), obs)
    base = emb.apply(params, obs)
    for i, tok in enumerate(OBJECT_TOKENS):
        moved = emb.apply(params, obs.at[tok.start].add(1.0))
        changed = np.flatnonzero(np.max(np.abs(np.asarray(moved - base)), axis=-1) > 1e-6)
        assert changed.tolist() == [i], tok.name
        np.testing.assert_allclose(moved[i] - base[i], params["params"]["kernel"][tok.start], atol=1e-5)
    # Each token's rows of the kernel are Xavier-uniform with that token's fan-in.
    kernel = np.asarray(params["params"]["kernel"])
    for tok in (OBJECT_TOKENS[0], OBJECT_TOKENS[3]):
        limit = np.sqrt(6 / (tok.stop - tok.start + 8))
        rows = np.abs(kernel[tok.start : tok.stop])
        assert rows.max() <= limit and rows.max() > 0.5 * limit


@pytest.mark.parametrize("goal_tokens, n_tokens", [("coordinates", 3), ("coordinates+goal", 4)])
def test_goal_tokens(goal_tokens, n_tokens):
    emb = N.GoalTokens(3, 8, goal_tokens == "coordinates+goal")
    goal = jnp.array([0.3, -1.0, 2.0])
    params = emb.init(jax.random.key(1), goal)
    base = emb.apply(params, goal)
    assert base.shape == (n_tokens, 8)
    for j in range(3):
        changed = np.flatnonzero(np.max(np.abs(np.asarray(emb.apply(params, goal.at[j].add(1.0)) - base)), -1) > 1e-6)
        assert changed.tolist() == ([j, 3] if n_tokens == 4 else [j])


@pytest.mark.parametrize(
    "config",
    [
        SMALL_ATTENTION,
        dataclasses.replace(SMALL_ATTENTION, attn_layers=2, goal_tokens="coordinates+goal", fold_goal_projection=True),
    ],
    ids=["default", "deep+whole-goal+folded"],
)
def test_attention_weights_are_distributions_that_follow_the_goal(config):
    nets, (actor_p, critic_p) = _build(config)
    obs, goal, action = _inputs(FETCH, scale=2.0)
    n_goal = 3 + (config.goal_tokens == "coordinates+goal")
    for module, params, inputs in ((nets.actor, actor_p, (obs, goal)), (nets.critic, critic_p, (obs, goal, action))):
        w = _weights(module, params, *inputs)
        assert w.shape == (config.attn_layers, 3, config.heads, 9, n_goal)
        assert float(jnp.min(w)) > 0
        np.testing.assert_allclose(jnp.sum(w, -1), 1.0, atol=1e-5)
        # Different state tokens attend differently, and the weights move with the goal.
        assert float(jnp.max(jnp.std(w, axis=-2))) > 1e-2
        w_other = _weights(module, params, obs, -goal, *inputs[2:])
        assert float(jnp.max(jnp.abs(w_other - w))) > 1e-2


def _perturbed(params, scale=0.1):
    """``params`` plus noise: every bias non-zero, so that a dropped bias term of a folded map shows."""
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(7), len(leaves))
    return jax.tree.unflatten(tree, [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)])


IMPLEMENTATIONS = {
    "broadcast": {"attention_impl": "broadcast"},
    "affine": {"attention_impl": "affine"},
    "affine-goal-token": {"attention_impl": "affine", "goal_tokens": "coordinates+goal", "attn_layers": 2},
    "affine-folded": {"attention_impl": "affine", "fold_goal_projection": True},
    "affine-pre-norm": {"attention_impl": "affine", "norm": "pre", "attn_layers": 2},
    "affine-flatten": {"attention_impl": "affine", "pooling": "flatten"},
    "affine-query-pool": {"attention_impl": "affine", "pooling": "query"},
}


@pytest.mark.parametrize("changes", IMPLEMENTATIONS.values(), ids=IMPLEMENTATIONS.keys())
def test_attention_implementations_compute_the_same_function(changes):
    """Same parameters (names, shapes, initial values), outputs, attention weights and critic gradients as einsum."""
    same = {k: v for k, v in changes.items() if k != "attention_impl"}
    nets, params = _build(dataclasses.replace(SMALL_ATTENTION, **same))
    other, other_params = _build(dataclasses.replace(SMALL_ATTENTION, **changes))
    assert jax.tree.structure(other_params) == jax.tree.structure(params)
    for got, expected in zip(jax.tree.leaves(other_params), jax.tree.leaves(params)):
        np.testing.assert_array_equal(got, expected)
    actor_p, critic_p = _perturbed(params)
    obs, goal, action = _inputs(FETCH, scale=2.0)
    np.testing.assert_allclose(_weights(other.actor, actor_p, obs, goal), _weights(nets.actor, actor_p, obs, goal),
                               atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(
        _jit(other.actor)(actor_p, obs, goal), _jit(nets.actor)(actor_p, obs, goal), rtol=1e-5, atol=1e-6
    )
    q, expected_q = _jit(other.critic)(critic_p, obs, goal, action), _jit(nets.critic)(critic_p, obs, goal, action)
    np.testing.assert_allclose(q, expected_q, rtol=1e-5, atol=1e-5 * float(jnp.max(jnp.abs(expected_q))))
    grads = [
        jax.jit(jax.grad(lambda p, m=m: jnp.sum(jnp.sin(m.apply(p, obs, goal, action)))))(critic_p)
        for m in (other.critic, nets.critic)
    ]
    for got, expected in zip(jax.tree.leaves(grads[0]), jax.tree.leaves(grads[1])):
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(expected))))


def test_attention_weights_of_an_mlp_is_an_error():
    nets, (actor_p, _) = _build(N.NetworkConfig())
    with pytest.raises(ValueError, match="kind='attention'"):
        N.attention_weights(nets.actor, actor_p, *_inputs(FETCH)[:2])


def _readout(obs, goals, frozen_goal=None, n_keys=None):
    """Hand computation of the first block's attention readout ``W_o sum_j a_ij v_j + b_o`` (SMALL_ATTENTION, Fetch).

    Returns ``(readout [n_goals, S, E], weights [n_goals, H, S, G])``. With
    ``frozen_goal`` the weights are those of that goal and only the values move;
    with ``n_keys=1`` only the first goal token is attended (the single-key form).
    """
    config = SMALL_ATTENTION
    p = jax.tree.map(np.asarray, _build(config)[1][0]["params"]["fusion"])
    e, h = config.embed_dim, config.heads
    kernel = p["state_tokens"]["kernel"]
    x = np.stack([obs[t.start : t.stop] @ kernel[t.start : t.stop] for t in OBJECT_TOKENS])
    x = x + p["state_tokens"]["type"]
    blk = p["block_0"]
    q = (x @ blk["q"]["kernel"] + blk["q"]["bias"]).reshape(-1, h, e // h)

    def keys_values(goal):
        tokens = goal[:, None] * p["goal_tokens"]["coordinate"] + p["goal_tokens"]["type"]
        kv = (tokens @ blk["kv"]["kernel"] + blk["kv"]["bias"])[:n_keys]
        return kv[:, :e].reshape(-1, h, e // h), kv[:, e:].reshape(-1, h, e // h)

    def weights(goal):
        k, _ = keys_values(goal)
        logits = np.einsum("shd,ghd->hsg", q, k) / np.sqrt(e // h)
        z = np.exp(logits - logits.max(-1, keepdims=True))
        return z / z.sum(-1, keepdims=True)

    outs, ws = [], []
    for goal in goals:
        w = weights(goal if frozen_goal is None else frozen_goal)
        _, v = keys_values(goal)
        attended = np.einsum("hsg,ghd->shd", w, v).reshape(-1, e)
        outs.append(attended @ blk["out"]["kernel"] + blk["out"]["bias"])
        ws.append(w)
    return np.stack(outs), np.stack(ws)


def test_attention_readout_is_not_a_linear_map_of_the_goal():
    """The non-degeneracy proof.

    The values are affine in the goal, so with attention weights that ignore the
    goal (the single-key form, where softmax over one key is 1) the readout of
    every state token is ``A g + c``: its second difference along any goal
    segment vanishes and its goal-dependence is the same for every state. Here
    the second difference is large, it vanishes once the weights are frozen (so
    the non-linearity comes through the weights), and the goal's effect differs
    between states; the same checks on the single-key form find it affine.
    """
    rng = np.random.default_rng(0)
    obs_a, obs_b = rng.normal(size=(2, 25)) * 2
    g1, g2 = rng.uniform(-3, 3, size=(2, 3))
    goals = np.stack([g1, g2, (g1 + g2) / 2])

    out, w = _readout(obs_a, goals)
    nets, (actor_p, _) = _build(SMALL_ATTENTION)
    sown = _weights(nets.actor, actor_p, jnp.asarray(obs_a)[None].repeat(3, 0), jnp.asarray(goals))
    np.testing.assert_allclose(w, sown[0], atol=1e-5)  # the hand computation is the module's attention
    scale = np.abs(out[0] - out[1]).max()
    assert np.abs(out[0] + out[1] - 2 * out[2]).max() > 0.1 * scale

    frozen, _ = _readout(obs_a, goals, frozen_goal=goals[2])
    assert np.abs(frozen[0] + frozen[1] - 2 * frozen[2]).max() < 1e-5 * scale

    out_b, _ = _readout(obs_b, goals)
    assert np.abs((out[0] - out[1]) - (out_b[0] - out_b[1])).max() > 0.1 * scale

    # Control: the single-key form (same parameters, one goal token); the same checks find it affine.
    d_out, d_w = _readout(obs_a, goals, n_keys=1)
    np.testing.assert_allclose(d_w, 1.0)
    d_scale = np.abs(d_out[0] - d_out[1]).max()
    assert d_scale > 0.1 * scale
    assert np.abs(d_out[0] + d_out[1] - 2 * d_out[2]).max() < 1e-5 * d_scale
    d_out_b, _ = _readout(obs_b, goals, n_keys=1)
    assert np.abs((d_out[0] - d_out[1]) - (d_out_b[0] - d_out_b[1])).max() < 1e-5 * d_scale


def _reference_actor(params, config, obs, goal):
    """The attention actor written out with plain ``jnp`` on ``[batch, tokens, features]`` arrays, from its params."""
    p = params["params"]
    f = p["fusion"]

    def dense(q, x):
        return x @ q["kernel"] + q["bias"]

    def norm(q, x):
        mean = x.mean(-1, keepdims=True)
        var = ((x - mean) ** 2).mean(-1, keepdims=True)
        return (x - mean) / jnp.sqrt(var + 1e-6) * q["scale"] + q["bias"]

    st = f["state_tokens"]
    x = jnp.stack([obs[:, t.start : t.stop] @ st["kernel"][t.start : t.stop] for t in OBJECT_TOKENS], 1) + st["type"]
    gt = f["goal_tokens"]
    tokens = goal[:, :, None] * gt["coordinate"]
    if config.goal_tokens == "coordinates+goal":
        tokens = jnp.concatenate([tokens, (goal @ gt["whole"])[:, None]], 1)
    tokens = tokens + gt["type"]
    e, h = config.embed_dim, config.heads
    post, pre = config.norm == "post", config.norm == "pre"
    for i in range(config.attn_layers):
        b = f[f"block_{i}"]
        kv = dense(b["kv"], tokens)
        k, v = kv[..., :e].reshape(*kv.shape[:2], h, -1), kv[..., e:].reshape(*kv.shape[:2], h, -1)
        q = dense(b["q"], norm(b["ln_attn"], x) if pre else x).reshape(*x.shape[:2], h, -1)
        w = jax.nn.softmax(jnp.einsum("bshd,bghd->bhsg", q, k) / np.sqrt(e // h), -1)
        attended = jnp.einsum("bhsg,bghd->bshd", w, v).reshape(x.shape)
        x = x + dense(b["out"], attended)
        x = norm(b["ln_attn"], x) if post else x
        x = x + dense(b["ff_out"], jax.nn.relu(dense(b["ff_in"], norm(b["ln_ff"], x) if pre else x)))
        x = norm(b["ln_ff"], x) if post else x
    if pre:
        x = norm(f["ln_final"], x)
    if config.pooling == "flatten":
        pooled = x.reshape(x.shape[0], -1)
    elif config.pooling == "query":
        pool = f["pool"]
        pk, pv = jnp.split(dense(pool["kv"], x), 2, -1)
        scores = jnp.einsum("bshd,hd->bsh", pk.reshape(*x.shape[:2], h, -1), pool["query"]) / np.sqrt(e // h)
        pw = jax.nn.softmax(scores, 1)
        pooled = dense(pool["out"], jnp.einsum("bsh,bshd->bhd", pw, pv.reshape(*x.shape[:2], h, -1)).reshape(-1, e))
    else:
        pooled = x.mean(1)
    hidden = jnp.concatenate([pooled, obs], -1)
    layers = sorted(p["head"], key=lambda name: int(name.split("_")[-1]))
    for name in layers[:-1]:
        hidden = jax.nn.relu(dense(p["head"][name], hidden))
    return jnp.tanh(dense(p["head"][layers[-1]], hidden))


@pytest.mark.parametrize(
    "changes",
    [
        {"goal_tokens": "coordinates"},
        {"goal_tokens": "coordinates+goal"},
        {"norm": "pre"},
        {"norm": "none"},
        {"pooling": "flatten"},
        {"pooling": "query", "attention_impl": "affine"},
    ],
    ids=["first-design", "goal-token", "pre-norm", "no-norm", "flatten", "query-pool-affine"],
)
def test_attention_actor_and_its_gradient_match_the_written_out_formula(changes):
    """Each design's actor computes its textbook function (two blocks), gradients included."""
    config = dataclasses.replace(SMALL_ATTENTION, attn_layers=2, **changes)
    nets, (actor_p, _) = _build(config)
    obs, goal, _ = _inputs(FETCH, scale=2.0)
    np.testing.assert_allclose(
        _jit(nets.actor)(actor_p, obs, goal), _reference_actor(actor_p, config, obs, goal), rtol=1e-5, atol=1e-6
    )
    grads = [
        jax.grad(lambda p, f=f: jnp.sum(jnp.sin(3.0 * f(p))))(actor_p)
        for f in (lambda p: nets.actor.apply(p, obs, goal), lambda p: _reference_actor(p, config, obs, goal))
    ]
    for got, expected in zip(jax.tree.leaves(grads[0]), jax.tree.leaves(grads[1])):
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
