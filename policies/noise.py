"""One way for every stochastic policy to turn its ``generator`` argument into a noise tensor."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def draw_noise(shape: tuple[int, ...], generator: Any) -> torch.Tensor:
    """Standard normal float32 noise of `shape` (B, ...) from whatever `generator` a runner passed.

    * per-row noise (``twin.noise.EpisodeNoise``, or any object with ``batch_size`` and
      ``standard_normal(shape_per_row)``): row b keyed by its episode and step, so an episode's
      actions do not depend on the batch it runs in; ``shape[0]`` must equal its ``batch_size``;
    * a ``torch.Generator``, a ``numpy.random.Generator`` or an int seed: one draw for the batch;
    * None: a fresh OS-seeded numpy generator (not reproducible).
    """
    shape = tuple(int(d) for d in shape)
    if isinstance(generator, torch.Generator):
        return torch.randn(shape, generator=generator)
    if generator is None or (isinstance(generator, (int, np.integer)) and not isinstance(generator, bool)):
        generator = np.random.default_rng(generator)
    if isinstance(generator, np.random.Generator):
        return torch.from_numpy(generator.standard_normal(shape).astype(np.float32))
    if hasattr(generator, "standard_normal") and hasattr(generator, "batch_size"):
        if not shape or shape[0] != generator.batch_size:
            raise ValueError(f"per-row noise has {generator.batch_size} rows but the policy asked for shape {shape}")
        out = np.asarray(generator.standard_normal(shape[1:]), dtype=np.float32)
        if out.shape != shape:
            raise ValueError(f"per-row noise returned shape {out.shape}, expected {shape}")
        return torch.from_numpy(out)
    raise TypeError("generator must be per-row noise (twin.noise.EpisodeNoise), a torch.Generator, "
                    f"np.random.Generator, int seed or None, got {type(generator).__name__}")
