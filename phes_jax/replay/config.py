"""Static replay options (``ReplayConfig``) and traced replay scalars (``ReplayHParams``)."""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np
from flax import struct

KINDS = ("her", "phes")
STRATEGIES = ("future", "final", "episode", "random", "none")
INSERT_PRIORITIES = ("td", "max")


class ReplayConfigError(ValueError):
    """A replay option or a call's static arguments are invalid; the message says how to fix it."""


def _require(cond: bool, field: str, message: str) -> None:
    if not cond:
        raise ReplayConfigError(f"invalid replay option {field!r}: {message}")


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Shape-defining replay options (static under ``jit``).

    Attributes:
      kind: ``"her"`` (uniform sampling, goals relabelled at sample time as in
        OpenAI baselines) or ``"phes"`` (prioritized replay over stored
        relabelled transitions).
      strategy: hindsight goal strategy: ``"future"`` (achieved goal at a
        uniformly drawn ``t'`` in ``[t+1, T]``), ``"final"`` (achieved goal at
        ``T``), ``"episode"`` (``t'`` uniform in ``[0, T]``), ``"random"`` (an
        achieved goal of a uniformly drawn stored episode and time), ``"none"``.
      k: relabelling ratio. ``"her"`` relabels a sampled transition with
        probability ``1 - 1/(1+k)``; ``"phes"`` stores ``k`` relabelled goals per
        step next to the original goal, ``k + 1`` prioritized transitions in all
        (one when ``strategy="none"``).
      capacity: stored environment steps; the buffer holds
        ``capacity // episode_length`` whole episodes, FIFO.
      insert_priority: ``"phes"`` only: priority of new transitions, ``"td"``
        (``|TD|`` of the current critic, from ``add``'s ``priority_fn``) or
        ``"max"`` (the largest priority seen so far, as in PER).
      tree_branching: ``"phes"`` only: fan-out of the sum tree holding the
        priorities (2 gives a binary sum tree).
    """

    kind: str = "her"
    strategy: str = "future"
    k: int = 4
    capacity: int = 1_000_000
    insert_priority: str = "td"
    tree_branching: int = 128

    def validate(self) -> None:
        """Raises ``ReplayConfigError`` naming the first invalid field."""
        _require(self.kind in KINDS, "kind", f"must be one of {KINDS}, got {self.kind!r}")
        _require(self.strategy in STRATEGIES, "strategy", f"must be one of {STRATEGIES}, got {self.strategy!r}")
        _require(
            isinstance(self.k, int) and not isinstance(self.k, bool) and self.k >= 0,
            "k",
            f"must be an int >= 0 (relabelled goals per stored step), got {self.k!r}",
        )
        _require(
            isinstance(self.capacity, int) and not isinstance(self.capacity, bool) and self.capacity > 0,
            "capacity",
            f"must be a positive int (stored environment steps), got {self.capacity!r}",
        )
        _require(
            self.insert_priority in INSERT_PRIORITIES,
            "insert_priority",
            f"must be one of {INSERT_PRIORITIES}, got {self.insert_priority!r}",
        )
        _require(
            isinstance(self.tree_branching, int) and self.tree_branching >= 2,
            "tree_branching",
            f"must be an int >= 2, got {self.tree_branching!r}",
        )

    @property
    def relabel_probability(self) -> float:
        """Probability ``1 - 1/(1+k)`` that a uniformly sampled transition carries a hindsight goal."""
        return 0.0 if self.strategy == "none" else 1.0 - 1.0 / (1.0 + self.k)

    @property
    def goals_per_step(self) -> int:
        """``"phes"``: prioritized transitions per stored step (original goal + ``k`` hindsight goals)."""
        return 1 if self.strategy == "none" else 1 + self.k


@struct.dataclass
class ReplayHParams:
    """Traced replay scalars (sweepable under ``jax.vmap``); only ``"phes"`` reads them.

    Attributes:
      alpha: priority exponent, ``p = (|TD| + eps) ** alpha``; 0 gives uniform sampling.
      beta0: importance-sampling exponent at the start of training, annealed
        linearly to 1 by the end (``progress = 1``).
      eps: added to ``|TD|`` so that no transition gets zero priority.
    """

    alpha: float = 0.6
    beta0: float = 0.4
    eps: float = 1e-6

    def validate(self) -> None:
        """Checks concrete values (scalars or batched arrays for a sweep).

        Raises:
          ReplayConfigError: ``alpha`` or ``beta0`` outside ``[0, 1]``, ``eps``
            negative or not finite, or a value that is traced (call ``validate``
            outside ``jit``/``vmap``, on the concrete hyperparameters).
        """
        for name, lo, hi in (("alpha", 0.0, 1.0), ("beta0", 0.0, 1.0), ("eps", 0.0, math.inf)):
            value = getattr(self, name)
            _require(
                not isinstance(value, jax.core.Tracer),
                name,
                "is traced; validate the concrete ReplayHParams before jit/vmap",
            )
            arr = np.asarray(value, dtype=np.float64)
            ok = bool(np.all(np.isfinite(arr)) and np.all(arr >= lo) and np.all(arr <= hi))
            _require(ok, name, f"must lie in [{lo}, {hi}] and be finite, got {arr.tolist()}")

    def is_concrete(self) -> bool:
        """Whether every field is a concrete value (not traced), so ``validate`` can run."""
        return not any(isinstance(v, jax.core.Tracer) for v in (self.alpha, self.beta0, self.eps))
