"""Actor and critic networks: the baselines concat MLPs and goal-conditioned cross-attention.

Both families take normalised inputs (see ``phes_jax.normalizer``):
``actor(obs_n, goal_n) -> action`` in ``[-1, 1]`` and
``critic(obs_n, goal_n, action) -> q`` with the leading axes of the inputs.

* ``kind="mlp"`` (E0/E1): OpenAI baselines HER, ``layers`` x ``hidden`` ReLU
  layers on ``[obs, goal]`` (critic: ``[obs, goal, action]``), Xavier-uniform
  kernels and zero biases, ``tanh`` actor output.
* ``kind="attention"`` (E2/E3): the observation is cut into one token per
  semantic slice (the env's ``obs_tokens``), each a linear embedding of its
  slice plus a learned type embedding; the goal becomes one token per
  coordinate (``goal_tokens="coordinates"``), each a linear embedding of that
  coordinate plus a type embedding, optionally plus one token of the whole goal
  (``"coordinates+goal"``). ``attn_layers`` blocks of multi-head
  cross-attention (queries: state tokens; keys = values: goal tokens), each
  followed by residual + layer norm, a ReLU feed-forward, residual + layer norm
  (``norm="post"``, the first design; ``"pre"`` and ``"none"`` move or drop the
  norms), update the state tokens; they are pooled (``pooling``: their mean,
  all of them concatenated, or a learned query's attention over them),
  concatenated with the normalised observation and fed to the ``layers`` x
  ``hidden`` MLP head. The critic concatenates the action after the fusion, at
  the head's input.
* ``kind="attention-critic"`` / ``"attention-actor"`` (split): one half as
  ``"attention"`` builds it with the same fields (``hidden`` its head width),
  the other as ``"mlp"`` builds it with width ``mlp_hidden``
  (``NetworkConfig.half``); ``has_attention`` says which module has attention.

Because there are several keys, the softmax weights depend on state and goal
and the attended vector is not a linear map of the goal (the degenerate
single-query/single-key form is). The weights of every block are sown into the
``"intermediates"`` collection; ``attention_weights`` returns them.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Token, check_tokens, require

HALVES = ("actor", "critic")
# each kind's (actor, critic): the kind each half is built as
HALF_KINDS = {
    "mlp": ("mlp", "mlp"),
    "attention": ("attention", "attention"),
    "attention-critic": ("mlp", "attention"),
    "attention-actor": ("attention", "mlp"),
}
KINDS = tuple(HALF_KINDS)
SPLIT_KINDS = tuple(k for k, halves in HALF_KINDS.items() if len(set(halves)) > 1)
MLP_HIDDEN = 256  # default of NetworkConfig.mlp_hidden
GOAL_TOKENS = ("coordinates", "coordinates+goal")
NORMS = ("post", "pre", "none")
POOLINGS = ("mean", "flatten", "query")
ATTENTION_IMPLS = ("einsum", "broadcast", "affine")

_xavier = nn.initializers.xavier_uniform()
_type_init = nn.initializers.normal(stddev=0.02)
# Xavier-uniform for a stack of 1 -> features embeddings (one row per goal coordinate).
_coordinate_init = nn.initializers.variance_scaling(1.0, "fan_avg", "uniform", in_axis=(), batch_axis=0)


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Shape-defining options of the actor and critic.

    Attributes:
      kind: ``"mlp"`` (baselines concat MLP), ``"attention"`` (cross-attention fusion), or a split kind:
        ``"attention-critic"`` (attention critic, MLP actor) or ``"attention-actor"`` (attention actor, MLP
        critic), whose attention half is what ``"attention"`` builds and MLP half what ``"mlp"`` builds with
        width ``mlp_hidden`` (``half``).
      hidden: width of the MLP (for ``"attention"`` and the attention half of a split kind: of the MLP head).
      mlp_hidden: width of the MLP half of a split kind (its layers: ``layers``); with ``"mlp"`` or
        ``"attention"`` it must stay at its default (256): set ``hidden`` instead.
      layers: hidden layers of the MLP / head.
      embed_dim: token width of the attention (the kinds with attention only).
      heads: attention heads; must divide ``embed_dim``.
      attn_layers: cross-attention blocks (depth of the fusion).
      ff_dim: hidden width of each block's feed-forward.
      goal_tokens: ``"coordinates"`` (one token per goal coordinate) or
        ``"coordinates+goal"`` (plus one token of the whole goal).
      fold_goal_projection: compute each block's keys and values directly as an
        affine map of the goal token's input (the composition of the goal
        embedding and the key/value projection, the same function class) instead
        of embedding the goal tokens and projecting them; saves a matmul per block.
      attention_impl: how the (tiny: tokens x goal tokens x head width) attention
        contractions are computed, the same function each way: ``"einsum"``
        (batched matmuls), ``"broadcast"`` (elementwise products and sums,
        which the compiler can fuse with the softmax) or ``"affine"`` (the goal
        tokens' keys and values are affine in the goal, so the per-sample
        products become 2-D matmuls with parameter-only matrices, into which
        the query and output projections are folded: ``affine_attention``;
        ``pooling="query"`` folds its keys, values and output alike,
        ``QueryPool``; the same parameters; the fastest on a CPU, docs/BENCHMARKS.md).
      norm: where each block's layer norms sit: ``"post"`` (after each residual
        sum, the first design), ``"pre"`` (on the input of the attention's
        queries and of the feed-forward, residuals unnormalised, one layer norm
        after the last block) or ``"none"``.
      pooling: how the state tokens become the head's input: ``"mean"`` (their
        mean), ``"flatten"`` (all of them concatenated) or ``"query"`` (one
        learned query's multi-head attention over them).
    """

    kind: str = "mlp"
    hidden: int = 256
    mlp_hidden: int = MLP_HIDDEN
    layers: int = 3
    embed_dim: int = 64
    heads: int = 4
    attn_layers: int = 1
    ff_dim: int = 128
    goal_tokens: str = "coordinates"
    fold_goal_projection: bool = False
    attention_impl: str = "einsum"
    norm: str = "post"
    pooling: str = "mean"

    def validate(self) -> None:
        """Raises ``envs.base.ConfigError`` (a ``ValueError``) naming the bad field."""
        require(self.kind in KINDS, "kind", f"must be one of {KINDS}, got {self.kind!r}")
        for name in ("hidden", "mlp_hidden", "layers", "embed_dim", "heads", "attn_layers", "ff_dim"):
            value = getattr(self, name)
            require(isinstance(value, int) and value > 0, name, f"must be a positive int, got {value!r}")
        require(
            self.kind in SPLIT_KINDS or self.mlp_hidden == MLP_HIDDEN,
            "mlp_hidden",
            f"only a split kind {SPLIT_KINDS} has an MLP half for it to size; with kind={self.kind!r} "
            f"mlp_hidden={self.mlp_hidden} would be ignored: set the width with hidden instead (and leave "
            f"mlp_hidden at {MLP_HIDDEN})",
        )
        require(
            self.embed_dim % self.heads == 0,
            "heads",
            f"must divide embed_dim={self.embed_dim}, got {self.heads}; pick heads in "
            f"{[h for h in range(1, self.embed_dim + 1) if self.embed_dim % h == 0]}",
        )
        require(
            self.goal_tokens in GOAL_TOKENS, "goal_tokens", f"must be one of {GOAL_TOKENS}, got {self.goal_tokens!r}"
        )
        require(self.norm in NORMS, "norm", f"must be one of {NORMS}, got {self.norm!r}")
        require(self.pooling in POOLINGS, "pooling", f"must be one of {POOLINGS}, got {self.pooling!r}")
        require(
            self.attention_impl in ATTENTION_IMPLS,
            "attention_impl",
            f"must be one of {ATTENTION_IMPLS}, got {self.attention_impl!r}",
        )

    def attention_halves(self) -> tuple[str, ...]:
        """The halves (of ``HALVES``: ``"actor"``, ``"critic"``) that ``kind`` builds with attention."""
        return tuple(h for h, k in zip(HALVES, HALF_KINDS[self.kind]) if k == "attention")

    def half(self, name: str) -> NetworkConfig:
        """The config of kind ``"mlp"`` or ``"attention"`` that the actor or critic (``name``) is built from.

        For ``"mlp"`` and ``"attention"`` it is this config; in a split kind the attention half's is this config
        as kind ``"attention"`` and the MLP half's this config as kind ``"mlp"`` with ``hidden=mlp_hidden``
        (``mlp_hidden`` back at its default in both, as those kinds require).
        """
        if name not in HALVES:
            raise ValueError(f"half must be one of {HALVES}, got {name!r}")
        kind = HALF_KINDS[self.kind][HALVES.index(name)]
        hidden = self.mlp_hidden if self.kind in SPLIT_KINDS and kind == "mlp" else self.hidden
        return dataclasses.replace(self, kind=kind, hidden=hidden, mlp_hidden=MLP_HIDDEN)


def tokenwise(layer: nn.Module, x: jax.Array) -> jax.Array:
    """``layer`` applied to every token of ``x [..., tokens, features]`` as one 2-D array ``[rows, features]``.

    The same numbers as ``layer(x)``: a ``Dense`` or ``LayerNorm`` acts on the last axis alone. On a CPU,
    XLA runs the matmuls of 2-D operands (forward and gradients) much faster than those of 3-D ones.
    """
    y = layer(x.reshape(-1, x.shape[-1]))
    return y.reshape(*x.shape[:-1], y.shape[-1])


def goal_basis(goal_size: int) -> jax.Array:
    """``[goal_size + 1, goal_size]``: the zero goal, then each unit goal (where an affine map is read off)."""
    return jnp.concatenate([jnp.zeros((1, goal_size)), jnp.eye(goal_size)])


def affine_attention(
    x: jax.Array,
    q_proj: tuple[jax.Array, jax.Array],
    kv_basis: jax.Array,
    goal: jax.Array,
    heads: int,
    out_proj: tuple[jax.Array, jax.Array],
) -> tuple[jax.Array, jax.Array]:
    """Multi-head attention of the state tokens over goal tokens whose keys and values are affine in the goal,
    with its query and output projections.

    Every goal token's keys and values are an affine function of the goal (a linear embedding of the goal,
    then a linear projection), ``kv[g] = c[g] + sum_j goal[j] A[j, g]``; ``kv_basis`` holds that function at
    the zero goal (``c``) and at each unit goal (``c + A[j]``). The per-sample products of the attention then
    become 2-D matmuls with parameter-only matrices: the logits are ``sum_j goal_ext[j] (q @ MK_j)`` and the
    output ``(weights * goal_ext) @ MV`` (``goal_ext = [1, goal]``). The query projection ``q = x @ Wq + bq``
    is folded into ``MK`` and the output projection into ``MV`` (``Wq @ MK``, ``MV @ Wo``: parameter-only
    products), so neither is applied to the tokens. The same function as the ``einsum`` form.

    Args:
      x: ``[..., S, E]`` the input of the query projection (the state tokens, or their layer norm).
      q_proj: ``(kernel [E, E], bias [E])`` of the query projection.
      kv_basis: ``[goal_size + 1, G, 2E]`` keys and values of the goal tokens of ``goal_basis``.
      goal: ``[..., goal_size]`` the normalised goal.
      heads: attention heads (dividing ``E``).
      out_proj: ``(kernel [E, E], bias [E])`` of the output projection.

    Returns:
      ``(weights [..., heads, S, G], out [..., S, E])``: ``out`` is the output projection of the attended values.
    """
    (wq, bq), (wo, bo) = q_proj, out_proj
    e = wq.shape[-1]
    d = e // heads
    n_basis, n_goal = kv_basis.shape[:2]
    coef = jnp.concatenate([kv_basis[:1], kv_basis[1:] - kv_basis[:1]])  # [J + 1, G, 2E]: c, then A[j]
    goal_ext = jnp.concatenate([jnp.ones((*goal.shape[:-1], 1), goal.dtype), goal], -1)  # [..., J + 1]
    keys = coef[..., :e].reshape(n_basis, n_goal, heads, d)
    values = coef[..., e:].reshape(n_basis, n_goal, heads, d)
    mk = jnp.einsum("ihd,jghd->ijgh", wq.reshape(-1, heads, d), keys).reshape(wq.shape[0], -1)
    bk = jnp.einsum("hd,jghd->jgh", bq.reshape(heads, d), keys).reshape(-1)
    mv = jnp.einsum("jghd,hdo->jgho", values, wo.reshape(heads, d, -1)).reshape(-1, wo.shape[-1])
    parts = (x.reshape(-1, x.shape[-1]) @ mk + bk).reshape(*x.shape[:-1], n_basis, n_goal, heads)
    logits = jnp.sum(parts * goal_ext[..., None, :, None, None], -3)  # [..., S, G, H]
    weights = jax.nn.softmax(logits * d**-0.5, axis=-2)
    spread = weights[..., None, :, :] * goal_ext[..., None, :, None, None]  # [..., S, J + 1, G, H]
    out = spread.reshape(-1, n_basis * n_goal * heads) @ mv + bo
    return jnp.moveaxis(weights, -1, -3), out.reshape(*x.shape[:-1], wo.shape[-1])


class DenseParams(nn.Module):
    """The parameters of an ``nn.Dense(features, kernel_init=xavier_uniform)`` of the same name, unapplied.

    The same names (``kernel [in_features, features]``, ``bias [features]``), shapes, initialisers and initial
    values, so parameters and checkpoints of either load in the other; for a map that is folded into a
    parameter-only matrix instead of applied to the activations.
    """

    features: int

    @nn.compact
    def __call__(self, in_features: int) -> tuple[jax.Array, jax.Array]:
        """``(kernel, bias)``."""
        kernel = self.param("kernel", _xavier, (in_features, self.features), jnp.float32)
        return kernel, self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)


class MLP(nn.Module):
    """ReLU MLP as baselines' ``nn``: Xavier-uniform kernels, zero biases, linear output."""

    features: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.features[:-1]:
            x = nn.relu(nn.Dense(width, kernel_init=_xavier)(x))
        return nn.Dense(self.features[-1], kernel_init=_xavier)(x)


class StateTokens(nn.Module):
    """One token per observation slice: a linear embedding of the slice plus a type embedding.

    Row ``k`` of the ``kernel`` ``[obs_size, embed_dim]`` embeds observation entry
    ``k``, so token ``i`` is ``obs[start_i:stop_i] @ kernel[start_i:stop_i] + type[i]``,
    an independent linear map of its own slice. All tokens come from a single
    matmul with the block-diagonal matrix that masks the kernel.
    """

    tokens: tuple[Token, ...]
    embed_dim: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """``[..., obs_size] -> [..., n_tokens, embed_dim]``."""
        n, size = len(self.tokens), self.tokens[-1].stop
        member = np.zeros((size, n, 1), np.float32)  # member[k, i] = 1 if entry k belongs to token i
        for i, t in enumerate(self.tokens):
            member[t.start : t.stop, i] = 1.0
        # Xavier-uniform with each token's own fan-in, as a per-token Dense would have.
        fan_in = np.concatenate([np.full(t.stop - t.start, t.stop - t.start) for t in self.tokens])[:, None]
        limit = np.sqrt(6.0 / (fan_in + self.embed_dim)).astype(np.float32)

        def init(key, shape):
            return limit * jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)

        kernel = self.param("kernel", init, (size, self.embed_dim))
        types = self.param("type", _type_init, (n, self.embed_dim))
        x = obs @ (member * kernel[:, None, :]).reshape(size, n * self.embed_dim)
        return x.reshape(*obs.shape[:-1], n, self.embed_dim) + types


class GoalTokens(nn.Module):
    """Goal tokens: each coordinate (and optionally the whole goal) linearly embedded plus a type embedding."""

    goal_size: int
    features: int
    whole_goal: bool

    @nn.compact
    def __call__(self, goal: jax.Array) -> jax.Array:
        """``[..., goal_size] -> [..., n_goal_tokens, features]``."""
        kernel = self.param("coordinate", _coordinate_init, (self.goal_size, self.features))
        x = goal[..., :, None] * kernel
        if self.whole_goal:
            whole = self.param("whole", _xavier, (self.goal_size, self.features))
            x = jnp.concatenate([x, (goal @ whole)[..., None, :]], axis=-2)
        return x + self.param("type", _type_init, x.shape[-2:])


class CrossAttentionBlock(nn.Module):
    """Multi-head cross-attention (Q: state tokens, K = V: goal tokens) and a feed-forward, each with a residual;
    layer norms after each residual (``norm="post"``), on the inputs of both (``"pre"``) or none.

    Sows the attention weights ``[..., heads, n_state_tokens, n_goal_tokens]``
    (they sum to 1 over the goal tokens) into ``intermediates/attention_weights``.
    """

    config: NetworkConfig
    goal_size: int

    @nn.compact
    def __call__(self, x: jax.Array, goal: jax.Array, goal_tokens: jax.Array | None) -> jax.Array:
        """Updates the state tokens ``x`` ``[..., S, E]`` with what they read from the goal.

        Args:
          x: state tokens.
          goal: ``[..., goal_size]`` normalised goal (used with ``fold_goal_projection``).
          goal_tokens: ``[..., G, E]`` embedded goal tokens (``None`` with ``fold_goal_projection``).
        """
        cfg = self.config
        e, h = cfg.embed_dim, cfg.heads
        affine = cfg.attention_impl == "affine"
        if cfg.fold_goal_projection:
            whole = cfg.goal_tokens == "coordinates+goal"
            source = goal_basis(self.goal_size) if affine else goal
            kv = GoalTokens(self.goal_size, 2 * e, whole, name="goal_kv")(source)
        else:
            kv = tokenwise(nn.Dense(2 * e, kernel_init=_xavier, name="kv"), goal_tokens)
        pre = cfg.norm == "pre"
        q_in = tokenwise(nn.LayerNorm(name="ln_attn"), x) if pre else x
        if affine:
            q_proj, out_proj = DenseParams(e, name="q")(e), DenseParams(e, name="out")(e)
            weights, update = affine_attention(q_in, q_proj, kv, goal, h, out_proj)
        else:
            k = kv[..., :e].reshape(*kv.shape[:-1], h, e // h)
            v = kv[..., e:].reshape(*kv.shape[:-1], h, e // h)
            q = tokenwise(nn.Dense(e, kernel_init=_xavier, name="q"), q_in).reshape(*x.shape[:-1], h, e // h)
            if cfg.attention_impl == "einsum":
                logits = jnp.einsum("...shd,...ghd->...hsg", q, k)
            else:  # [..., S, 1, H, d] * [..., 1, G, H, d] summed over d -> [..., H, S, G]
                logits = jnp.moveaxis(jnp.sum(q[..., :, None, :, :] * k[..., None, :, :, :], -1), -1, -3)
            weights = jax.nn.softmax(logits * (e // h) ** -0.5, axis=-1)
            if cfg.attention_impl == "einsum":
                attended = jnp.einsum("...hsg,...ghd->...shd", weights, v)
            else:  # [..., S, G, H, 1] * [..., 1, G, H, d] summed over G -> [..., S, H, d]
                w = jnp.moveaxis(weights, -3, -1)
                attended = jnp.sum(w[..., None] * v[..., None, :, :, :], -3)
            update = tokenwise(nn.Dense(e, kernel_init=_xavier, name="out"), attended.reshape(x.shape))
        self.sow("intermediates", "attention_weights", weights)
        x = x + update
        if cfg.norm == "post":
            x = tokenwise(nn.LayerNorm(name="ln_attn"), x)
        ff_in = tokenwise(nn.LayerNorm(name="ln_ff"), x) if pre else x
        ff_in = tokenwise(nn.Dense(cfg.ff_dim, kernel_init=_xavier, name="ff_in"), ff_in)
        x = x + tokenwise(nn.Dense(e, kernel_init=_xavier, name="ff_out"), nn.relu(ff_in))
        return tokenwise(nn.LayerNorm(name="ln_ff"), x) if cfg.norm == "post" else x


class CrossAttentionFusion(nn.Module):
    """State tokens attend to goal tokens through ``attn_layers`` blocks; returns the pooled tokens (``pooling``)."""

    config: NetworkConfig
    obs_tokens: tuple[Token, ...]
    goal_size: int

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """``obs [..., obs_size]``, ``goal [..., goal_size]`` -> ``[..., embed_dim]``
        (``pooling="flatten"``: ``[..., S * embed_dim]``)."""
        cfg = self.config
        x = StateTokens(self.obs_tokens, cfg.embed_dim, name="state_tokens")(obs)
        goal_tokens = None
        if not cfg.fold_goal_projection:
            whole = cfg.goal_tokens == "coordinates+goal"
            source = goal_basis(self.goal_size) if cfg.attention_impl == "affine" else goal
            goal_tokens = GoalTokens(self.goal_size, cfg.embed_dim, whole, name="goal_tokens")(source)
        for i in range(cfg.attn_layers):
            x = CrossAttentionBlock(cfg, self.goal_size, name=f"block_{i}")(x, goal, goal_tokens)
        if cfg.norm == "pre":
            x = tokenwise(nn.LayerNorm(name="ln_final"), x)
        if cfg.pooling == "flatten":
            return x.reshape(*x.shape[:-2], -1)
        if cfg.pooling == "query":
            return QueryPool(cfg.heads, cfg.attention_impl == "affine", name="pool")(x)
        return jnp.mean(x, axis=-2)


class QueryPool(nn.Module):
    """One learned query's multi-head attention over the tokens ``[..., S, E] -> [..., E]``.

    With ``affine`` (``attention_impl="affine"``) the keys, values and output projection are never applied to
    the tokens: the scores are ``x @ (Wk_h query_h)``, the pooled value of head ``h`` is
    ``(sum_s w[s, h] x[s]) @ Wv_h + bv_h`` (the weights sum to 1), and the value and output projections are one
    parameter-only matrix; the same function and parameters as the plain form. Sows its weights
    ``[..., heads, S]`` into ``intermediates/pool_weights``.
    """

    heads: int
    affine: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        e = x.shape[-1]
        d = e // self.heads
        query = self.param("query", _type_init, (self.heads, d))
        if self.affine:
            (w_kv, b_kv), (w_out, b_out) = DenseParams(2 * e, name="kv")(e), DenseParams(e, name="out")(e)
            w_k, w_v = w_kv[:, :e].reshape(e, self.heads, d), w_kv[:, e:].reshape(e, self.heads, d)
            score = jnp.einsum("ihd,hd->ih", w_k, query)  # [E, H]: each head's keys composed with its query
            scores = (x.reshape(-1, e) @ score).reshape(*x.shape[:-1], self.heads)
            scores = scores + jnp.sum(b_kv[:e].reshape(self.heads, d) * query, -1)
            weights = jax.nn.softmax(scores * d**-0.5, axis=-2)  # [..., S, H]
            read = jnp.sum(weights[..., None] * x[..., :, None, :], axis=-3)  # [..., H, E]: sum_s w[s, h] x[s]
            m = jnp.einsum("ihd,hdo->hio", w_v, w_out.reshape(self.heads, d, e)).reshape(self.heads * e, e)
            pooled = read.reshape(*x.shape[:-2], self.heads * e) @ m + (b_kv[e:] @ w_out + b_out)
        else:
            kv = tokenwise(nn.Dense(2 * e, kernel_init=_xavier, name="kv"), x)
            k = kv[..., :e].reshape(*x.shape[:-1], self.heads, d)
            v = kv[..., e:].reshape(*x.shape[:-1], self.heads, d)
            weights = jax.nn.softmax(jnp.sum(k * query, -1) * d**-0.5, axis=-2)  # [..., S, H]
            attended = jnp.sum(weights[..., None] * v, axis=-3).reshape(*x.shape[:-2], e)
            pooled = nn.Dense(e, kernel_init=_xavier, name="out")(attended)
        self.sow("intermediates", "pool_weights", jnp.moveaxis(weights, -1, -2))
        return pooled


class ConcatActor(nn.Module):
    """Baselines actor: ``tanh(MLP([obs, goal]))``."""

    config: NetworkConfig
    action_size: int

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """``[..., obs_size], [..., goal_size] -> [..., action_size]`` in ``[-1, 1]``."""
        cfg = self.config
        mlp = MLP((cfg.hidden,) * cfg.layers + (self.action_size,), name="mlp")
        return jnp.tanh(mlp(jnp.concatenate([obs, goal], -1)))


class ConcatCritic(nn.Module):
    """Baselines critic: ``MLP([obs, goal, action])``."""

    config: NetworkConfig

    def setup(self):
        self.mlp = MLP((self.config.hidden,) * self.config.layers + (1,))

    def features(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """The action-independent part of the input: ``[obs, goal]``."""
        return jnp.concatenate([obs, goal], -1)

    def value(self, features: jax.Array, action: jax.Array) -> jax.Array:
        """``q [...]`` from ``features(obs, goal)`` and ``action [..., action_size]``."""
        return self.mlp(jnp.concatenate([features, action], -1))[..., 0]

    def __call__(self, obs: jax.Array, goal: jax.Array, action: jax.Array) -> jax.Array:
        """``[..., obs_size], [..., goal_size], [..., action_size] -> q [...]``."""
        return self.value(self.features(obs, goal), action)


class AttentionActor(nn.Module):
    """``tanh(MLP([fusion(obs, goal), obs]))``."""

    config: NetworkConfig
    obs_tokens: tuple[Token, ...]
    goal_size: int
    action_size: int

    @nn.compact
    def __call__(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """``[..., obs_size], [..., goal_size] -> [..., action_size]`` in ``[-1, 1]``."""
        cfg = self.config
        fused = CrossAttentionFusion(cfg, self.obs_tokens, self.goal_size, name="fusion")(obs, goal)
        head = MLP((cfg.hidden,) * cfg.layers + (self.action_size,), name="head")
        return jnp.tanh(head(jnp.concatenate([fused, obs], -1)))


class AttentionCritic(nn.Module):
    """``MLP([fusion(obs, goal), obs, action])``: the action joins after the fusion."""

    config: NetworkConfig
    obs_tokens: tuple[Token, ...]
    goal_size: int

    def setup(self):
        cfg = self.config
        self.fusion = CrossAttentionFusion(cfg, self.obs_tokens, self.goal_size)
        self.head = MLP((cfg.hidden,) * cfg.layers + (1,))

    def features(self, obs: jax.Array, goal: jax.Array) -> jax.Array:
        """The action-independent part: ``[fusion(obs, goal), obs]``."""
        return jnp.concatenate([self.fusion(obs, goal), obs], -1)

    def value(self, features: jax.Array, action: jax.Array) -> jax.Array:
        """``q [...]`` from ``features(obs, goal)`` and ``action [..., action_size]``."""
        return self.head(jnp.concatenate([features, action], -1))[..., 0]

    def __call__(self, obs: jax.Array, goal: jax.Array, action: jax.Array) -> jax.Array:
        """``[..., obs_size], [..., goal_size], [..., action_size] -> q [...]``."""
        return self.value(self.features(obs, goal), action)


@dataclasses.dataclass(frozen=True)
class Networks:
    """The actor and critic modules of one agent (parameters live in the agent state).

    Attributes:
      actor: ``actor.apply(params, obs_n, goal_n) -> action [..., action_size]``.
      critic: ``critic.apply(params, obs_n, goal_n, action) -> q [...]``; also in two parts,
        ``critic.apply(params, obs_n, goal_n, method="features") -> features`` and
        ``critic.apply(params, features, action, method="value") -> q``: the action joins
        after the features, so one pass of the features serves ``Q(s, a)`` and ``Q(s, pi(s))``.
      config: the validated ``NetworkConfig``.
      obs_size, goal_size, action_size: input / output sizes the modules were built for.
    """

    actor: nn.Module
    critic: nn.Module
    config: NetworkConfig
    obs_size: int
    goal_size: int
    action_size: int


def make_networks(
    config: NetworkConfig, *, obs_size: int, goal_size: int, action_size: int, obs_tokens: tuple[Token, ...]
) -> Networks:
    """Builds the actor and critic of ``config.kind``, each from its ``config.half``.

    Args:
      config: network options.
      obs_size, goal_size, action_size: sizes of the observation, goal and action.
      obs_tokens: the env's ``obs_tokens``, tiling ``[0, obs_size)``; one state token per entry.

    Raises:
      ValueError: invalid ``config``, a token layout that does not tile the
        observation, or repeated token names.
    """
    config.validate()
    obs_tokens = tuple(obs_tokens)
    check_tokens(obs_tokens, obs_size)
    names = [t.name for t in obs_tokens]
    if len(set(names)) != len(names):
        raise ValueError(f"obs_tokens names must be unique, got {names}; rename the repeated tokens")
    actor_config, critic_config = config.half("actor"), config.half("critic")
    if actor_config.kind == "attention":
        actor: nn.Module = AttentionActor(actor_config, obs_tokens, goal_size, action_size)
    else:
        actor = ConcatActor(actor_config, action_size)
    if critic_config.kind == "attention":
        critic: nn.Module = AttentionCritic(critic_config, obs_tokens, goal_size)
    else:
        critic = ConcatCritic(critic_config)
    return Networks(actor, critic, config, obs_size, goal_size, action_size)


def init_params(networks: Networks, rng: jax.Array) -> tuple[Any, Any]:
    """Initial ``(actor_params, critic_params)`` from one key."""
    k_actor, k_critic = jax.random.split(rng)
    obs = jnp.zeros((1, networks.obs_size))
    goal = jnp.zeros((1, networks.goal_size))
    action = jnp.zeros((1, networks.action_size))
    return networks.actor.init(k_actor, obs, goal), networks.critic.init(k_critic, obs, goal, action)


def param_count(params: Any) -> int:
    """Number of scalars in a parameter pytree."""
    return int(sum(x.size for x in jax.tree.leaves(params)))


def goal_token_names(config: NetworkConfig, goal_size: int) -> list[str]:
    """Names of the goal tokens in the order the attention sees them: ``goal[0]``, ... (and ``goal``)."""
    names = [f"goal[{i}]" for i in range(goal_size)]
    return names + ["goal"] if config.goal_tokens == "coordinates+goal" else names


def has_attention(module: nn.Module) -> bool:
    """Whether ``module`` (``networks.actor`` or ``networks.critic``) is a cross-attention network."""
    return isinstance(module, (AttentionActor, AttentionCritic))


def attention_weights(module: nn.Module, params: Any, *inputs: jax.Array) -> jax.Array:
    """Attention weights of every cross-attention block of an actor or critic.

    Args:
      module: ``networks.actor`` or ``networks.critic``, with attention (``has_attention``).
      params: its parameters.
      *inputs: the module's inputs (``obs_n, goal_n`` for the actor, plus ``action`` for the critic).

    Returns:
      ``[attn_layers, ..., heads, n_state_tokens, n_goal_tokens]``; row ``[l, ..., h, i, :]``
      is how state token ``i`` distributes its attention over the goal tokens.

    Raises:
      ValueError: ``module`` has no attention (an MLP: ``kind="mlp"``, or the MLP half of a split kind).
    """
    if not has_attention(module):
        raise ValueError(
            f"{type(module).__name__} has no attention; build the networks with kind='attention', or with "
            "'attention-actor' / 'attention-critic' for attention in the actor / critic alone"
        )
    _, state = module.apply(params, *inputs, mutable=["intermediates"])
    fusion = state["intermediates"]["fusion"]
    return jnp.stack([fusion[f"block_{i}"]["attention_weights"][0] for i in range(module.config.attn_layers)])


def size_matched(
    config: NetworkConfig,
    *,
    obs_size: int,
    goal_size: int,
    action_size: int,
    obs_tokens: tuple[Token, ...],
    reference: NetworkConfig = NetworkConfig(),
) -> NetworkConfig:
    """An attention config whose head width makes actor + critic as large as ``reference``'s.

    Every attention option of ``config`` is kept; only ``hidden`` (the head
    width, a multiple of 8) is chosen so the total parameter count of actor and
    critic is closest to that of ``reference`` (by default the baselines 3 x 256 MLPs).

    Raises:
      ValueError: ``config`` is not ``kind="attention"``, or the attention
        alone (head width 8) is already larger than ``reference``.
    """
    if config.kind != "attention":
        raise ValueError(
            f"size_matched: config.kind must be 'attention', got {config.kind!r}; for a split kind "
            f"{SPLIT_KINDS}, size-match the kind='attention' config, then set kind (its attention half keeps that "
            "head width)"
        )
    sizes = dict(obs_size=obs_size, goal_size=goal_size, action_size=action_size, obs_tokens=obs_tokens)

    def count(cfg: NetworkConfig) -> int:
        networks = make_networks(cfg, **sizes)
        return param_count(jax.eval_shape(lambda rng: init_params(networks, rng), jax.random.key(0)))

    target = count(reference)
    # The count is exactly quadratic in the head width: fit it at three widths and solve.
    xs = np.array([8.0, 16.0, 32.0])
    ys = np.array([count(dataclasses.replace(config, hidden=int(w))) for w in xs], np.float64)
    a, b, c = np.linalg.solve(np.stack([xs**2, xs, np.ones(3)], 1), ys)
    if ys[0] > target:
        raise ValueError(
            f"size_matched: the attention part alone has more parameters ({int(ys[0])}) than the "
            f"reference ({target}); reduce embed_dim, ff_dim or attn_layers"
        )
    width = (-b + np.sqrt(b * b - 4 * a * (c - target))) / (2 * a)
    low = max(8, 8 * int(width // 8))
    best = min((low, low + 8), key=lambda w: abs(a * w * w + b * w + c - target))
    return dataclasses.replace(config, hidden=best)
