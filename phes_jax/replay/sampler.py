"""A b-ary sum tree over float32 priorities: O(B b log_b N) sampling and updates.

Layout. Level 0 holds the leaves (the priorities), stored as ``[rows_0, b]``:
leaf ``i`` sits at ``(i // b, i % b)``. Node ``n`` of level ``l >= 1`` holds the
sum of row ``n`` of level ``l - 1`` and sits at ``(n // b, n % b)`` of level
``l``. The top level has a single row whose ``b`` entries are the root's
children. Padding entries are zero. Next to each sum level ``l >= 1`` a min
level holds the smallest *positive* leaf under each node (``inf`` if none),
which gives the importance-weight normalisation in O(b).

Sampling (``sample``) descends all draws at once, one level per step: a draw
at node ``n`` gathers row ``n`` of the level below, takes its prefix sums and
picks child ``c`` with a *fresh* uniform ``u`` in ``[0, row sum)``. Drawing
anew at each level (instead of carrying one ``u`` down, as the textbook sum
tree does) removes the float32 resolution limit: one float32 uniform cannot
address more than 2^23 leaves, while here each level only chooses among ``b``
children. The probability of a leaf is the product of the per-level
conditionals ``v_child / sum(row)``, which telescopes to ``p_i / total``
because every stored node is the sum of its row.

Costs, for ``B`` draws or writes and depth ``D = ceil(log_b N)``: ``sample``
gathers ``D + 1`` rows of ``b`` floats per draw; ``set_leaves`` writes the
leaves and gathers and rewrites one row per level per leaf; ``set_blocks``
(contiguous episodes) refreshes each block's ancestors as contiguous ranges.
Memory is ``N (1 + 2 / (b - 1))`` floats.

Float32 drift. Internal nodes are never updated by adding deltas: every write
recomputes the touched ancestors from their rows (``_propagate``), so each
node always equals the float32 sum of its children and no error accumulates
over any number of updates. The pick ``c = #{j: prefix_j <= u}`` lands on a
positive child unless rounding interferes (``u`` rounding up to the row sum,
or prefix sums that are not monotone because the backend sums them in a tree
order); then the last positive child of the row is taken. A positive node
always has a positive child (a float32 sum of non-negative numbers is zero only
if they all are), so no zero-priority or padding leaf is ever drawn from a
tree with a positive total.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct


@dataclasses.dataclass(frozen=True)
class TreeLayout:
    """Static shape of a sum tree.

    Attributes:
      num_leaves: number of real leaves ``N``.
      branching: fan-out ``b``.
      rows: rows of each level, level 0 (leaves) first; the last level has one row.
      nodes: real entries of each level (``nodes[0] = N``, ``nodes[l] = rows[l-1]``).
    """

    num_leaves: int
    branching: int
    rows: tuple[int, ...]
    nodes: tuple[int, ...]

    @staticmethod
    def build(num_leaves: int, branching: int) -> "TreeLayout":
        """The layout of a tree with ``num_leaves`` leaves and fan-out ``branching``."""
        if num_leaves < 1 or branching < 2:
            raise ValueError(f"a sum tree needs >= 1 leaf and branching >= 2, got {num_leaves}, {branching}")
        nodes, rows = [num_leaves], [math.ceil(num_leaves / branching)]
        while rows[-1] > 1:
            nodes.append(rows[-1])
            rows.append(math.ceil(rows[-1] / branching))
        return TreeLayout(num_leaves, branching, tuple(rows), tuple(nodes))

    @property
    def depth(self) -> int:
        """Number of levels above the leaves (0 when all leaves fit in the top row)."""
        return len(self.rows) - 1


@struct.dataclass
class TreeState:
    """Sum tree arrays.

    Attributes:
      sums: per level ``[rows_l, b]`` float32; ``sums[0]`` are the leaf priorities.
      mins: per level ``l >= 1`` (``mins[l-1]``), ``[rows_l, b]`` smallest positive leaf below each node.
    """

    sums: tuple[jax.Array, ...]
    mins: tuple[jax.Array, ...]


def init(layout: TreeLayout) -> TreeState:
    """An all-zero tree (nothing can be drawn until a positive leaf is set)."""
    b = layout.branching
    sums = tuple(jnp.zeros((r, b), jnp.float32) for r in layout.rows)
    mins = tuple(jnp.full((r, b), jnp.inf, jnp.float32) for r in layout.rows[1:])
    return TreeState(sums=sums, mins=mins)


def leaves(layout: TreeLayout, tree: TreeState) -> jax.Array:
    """The ``[N]`` leaf priorities."""
    return tree.sums[0].reshape(-1)[: layout.num_leaves]


def total(tree: TreeState) -> jax.Array:
    """Sum of all priorities."""
    return jnp.sum(tree.sums[-1])


def min_positive(tree: TreeState) -> jax.Array:
    """Smallest positive priority (``inf`` when every leaf is zero)."""
    if not tree.mins:
        top = tree.sums[0]
        return jnp.min(jnp.where(top > 0, top, jnp.inf))
    return jnp.min(tree.mins[-1])


def _propagate(layout: TreeLayout, tree: TreeState, sums0: jax.Array, parents: list[jax.Array]) -> TreeState:
    """Recomputes the nodes ``parents[l-1]`` of each level ``l >= 1`` from their rows.

    Duplicated node ids are harmless: each copy writes the same recomputed value.
    """
    b = layout.branching
    sums, mins = [sums0], []
    for level in range(1, len(layout.rows)):
        node = parents[level - 1]
        row = sums[level - 1][node]
        if level == 1:
            row_min = jnp.min(jnp.where(row > 0, row, jnp.inf), axis=-1)
        else:
            row_min = jnp.min(mins[level - 2][node], axis=-1)
        at = (node // b, node % b)
        sums.append(tree.sums[level].at[at].set(jnp.sum(row, axis=-1)))
        mins.append(tree.mins[level - 1].at[at].set(row_min))
    return TreeState(sums=tuple(sums), mins=tuple(mins))


def set_leaves(layout: TreeLayout, tree: TreeState, index: jax.Array, value: jax.Array) -> TreeState:
    """Sets leaves ``index [M]`` to ``value [M]`` (non-negative) and refreshes their ancestors.

    A duplicated index keeps one of its values (which one is unspecified); the
    ancestors are recomputed from whichever was written, so the tree stays exact.
    """
    b = layout.branching
    sums0 = tree.sums[0].at[index // b, index % b].set(value.astype(jnp.float32))
    parents = [index // b]
    for _ in range(2, len(layout.rows)):
        parents.append(parents[-1] // b)
    return _propagate(layout, tree, sums0, parents)


def set_blocks(layout: TreeLayout, tree: TreeState, start: jax.Array, value: jax.Array) -> TreeState:
    """Sets the contiguous leaf blocks ``[start_e, start_e + S)`` to ``value [E, S]``.

    Refreshes each block's ancestors as contiguous node ranges, so the cost is
    O(E (S + b log_b N)) instead of the O(E S b log_b N) of ``set_leaves``.
    """
    b = layout.branching
    span = value.shape[1]
    index = (start[:, None] + jnp.arange(span)).reshape(-1)
    sums0 = tree.sums[0].at[index // b, index % b].set(value.reshape(-1).astype(jnp.float32))
    parents, first = [], start
    for level in range(1, len(layout.rows)):
        first = first // b
        count = min((span - 1) // b**level + 2, layout.nodes[level])
        node = first[:, None] + jnp.arange(count)
        parents.append(jnp.minimum(node, layout.nodes[level] - 1).reshape(-1))
    return _propagate(layout, tree, sums0, parents)


def _pick(row: jax.Array, u: jax.Array) -> jax.Array:
    """Child ``c`` of each row ``[M, b]`` with probability ``row_c / sum(row)``, from uniforms ``u [M]``.

    A zero child is never returned for a row with a positive entry: should
    rounding select one (``u * sum`` rounding up to the sum, or prefix sums
    computed in an order that makes them non-monotone), the last positive
    child is taken instead.
    """
    b = row.shape[-1]
    prefix = jnp.cumsum(row, axis=-1)
    target = u * prefix[:, -1]
    c = jnp.minimum(jnp.sum(prefix <= target[:, None], axis=-1), b - 1)
    chosen = jnp.take_along_axis(row, c[:, None], axis=-1)[:, 0]
    last_positive = jnp.max(jnp.where(row > 0, jnp.arange(b), 0), axis=-1)
    return jnp.where(chosen > 0, c, last_positive)


def sample(layout: TreeLayout, tree: TreeState, rng: jax.Array, num: int) -> tuple[jax.Array, jax.Array]:
    """Draws ``num`` leaves with replacement, ``P(i) = p_i / total``.

    Args:
      layout: the tree's static layout.
      tree: the tree; its total must be positive.
      rng: PRNG key.
      num: number of draws (static).

    Returns:
      ``(index [num] int32, priority [num] float32)`` of the drawn leaves.
    """
    b = layout.branching
    u = jax.random.uniform(rng, (len(layout.rows), num))
    row = jnp.broadcast_to(tree.sums[-1][0], (num, b))
    node = _pick(row, u[-1])
    for level in range(len(layout.rows) - 2, -1, -1):
        row = tree.sums[level][node]
        node = node * b + _pick(row, u[level])
    priority = jnp.take_along_axis(row, (node % b)[:, None], axis=-1)[:, 0]
    return node.astype(jnp.int32), priority
