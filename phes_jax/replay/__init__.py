"""On-device hindsight replay: uniform HER and PHES prioritized replay over relabelled transitions.

``make_buffer(config, ...)`` returns a ``Buffer`` of pure functions
(``init / add / sample / sample_steps / update_priorities / relabel / stats``)
over a ``BufferState`` pytree; see ``phes_jax.replay.buffer`` for the sampling
distribution and for when priorities are refreshed.
"""

from phes_jax.replay.buffer import Buffer, BufferState, make_buffer
from phes_jax.replay.config import ReplayConfig, ReplayConfigError, ReplayHParams

__all__ = ["Buffer", "BufferState", "ReplayConfig", "ReplayConfigError", "ReplayHParams", "make_buffer"]
