"""Per-row policy noise keyed by (seed, episode, step): a stochastic policy's draws for episode k.

A stochastic policy (the diffusion teacher, its students) used to draw its noise from one generator
per batch, so episode k's rollout depended on which other episodes shared its batch. Here row b's
noise depends only on ``(seed, episode_ids[b], step[b])``, the number of earlier draws from the
same object, and the requested shape: episode k of seed s is the same rollout whatever the batch
size, chunking, slot or episode count, in every world and runner that builds its noise this way.

The stream is the SplitMix64 hashing of ``twin.crowd.scenarios.stream_key`` (which already keys the
scenes and the visibility) with its own stream id :data:`STREAM_POLICY_NOISE`, one more mixing round
for the step and one for the draw index, then Box-Muller on consecutive U[0, 1) doubles. Everything
runs in one compiled loop over all rows (B = 500 rows of 100 x 2 normals take well under 1 ms).

Usage (a runner, once per world step)::

    noise = EpisodeNoise(seed, episode_ids, step)
    action = policy.act(obs, generator=noise)     # policies call noise.standard_normal((nfe, 2))
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from twin.crowd.scenarios import GOLDEN64, STREAM_SCENARIO, STREAM_VISIBILITY, mix64, stream_key

#: Stream id of policy noise in ``stream_key(seed, episode, stream)``; distinct from the scene streams.
STREAM_POLICY_NOISE = 2
assert STREAM_POLICY_NOISE not in (STREAM_SCENARIO, STREAM_VISIBILITY)

#: Seeds and episode ids are keyed as 64-bit words; [0, 2**63) keeps them distinct (no 2**64 aliasing)
#: and representable as int64 everywhere they are stored (numpy, CSV, JSON, torch).
SEED_LIMIT = 2**63


def check_seed(seed: object, name: str = "seed") -> int:
    """`seed` as an int in [0, 2**63), or a ValueError naming `name` and the value."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"{name} must be an integer in [0, 2**63), got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"{name} must be in [0, 2**63) (seeds are keyed as 64-bit words), got {int(seed)}")
    return int(seed)


class EpisodeNoise:
    """Standard normal draws for B rows, row b keyed by (seed, episode_ids[b], step[b]).

    Passed to ``policy.act(state, generator=noise)``. Each call of :meth:`standard_normal` on one
    object is an independent draw (a draw counter is part of the key), so a policy that needs two
    noise arrays per action gets two different ones, reproducibly, as long as it asks in a fixed order.
    """

    def __init__(self, seed: int, episode_ids, step) -> None:
        self.seed = check_seed(seed)
        ids = np.asarray(episode_ids)
        if ids.ndim != 1:
            raise ValueError(f"EpisodeNoise.episode_ids must be 1-D, got shape {ids.shape}")
        if ids.size and (ids.min() < 0 or not np.issubdtype(ids.dtype, np.integer)):
            raise ValueError("EpisodeNoise.episode_ids must be non-negative integers")
        steps = np.broadcast_to(np.asarray(step), ids.shape)
        if steps.size and (not np.issubdtype(steps.dtype, np.integer) or steps.min() < 0):
            raise ValueError(f"EpisodeNoise.step must be non-negative integers, got {step!r}")
        self.episode_ids = ids.astype(np.uint64)
        self.step = steps.astype(np.uint64)
        self._draws = 0

    @property
    def batch_size(self) -> int:
        return int(self.episode_ids.shape[0])

    def select(self, rows) -> EpisodeNoise:
        """The noise of a sub-batch (a boolean mask or integer indices), draw counter reset."""
        return EpisodeNoise(self.seed, self.episode_ids[rows].astype(np.int64), self.step[rows].astype(np.int64))

    def standard_normal(self, shape_per_row: tuple[int, ...] | int = ()) -> np.ndarray:
        """(B, *shape_per_row) float32 standard normals; row b depends only on its key, the draw index and shape."""
        shape = (int(shape_per_row),) if isinstance(shape_per_row, (int, np.integer)) else tuple(shape_per_row)
        if any(d < 0 for d in shape):
            raise ValueError(f"shape_per_row must be non-negative, got {shape}")
        n = math.prod(shape)
        out = np.empty((self.batch_size, n), np.float32)
        _fill_normals(np.uint64(self.seed), self.episode_ids, self.step, np.uint64(self._draws), out)
        self._draws += 1
        return out.reshape((self.batch_size, *shape))


@njit(cache=True)
def _fill_normals(seed, episode_ids, steps, draw, out):
    two_pi = 2.0 * np.pi
    n = out.shape[1]
    for b in range(out.shape[0]):
        key = stream_key(seed, episode_ids[b], np.uint64(STREAM_POLICY_NOISE))
        state = mix64(mix64(key ^ (steps[b] + GOLDEN64)) ^ (draw + GOLDEN64))
        for i in range(0, n, 2):
            state += GOLDEN64
            u1 = float(mix64(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
            state += GOLDEN64
            u2 = float(mix64(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
            r = np.sqrt(-2.0 * np.log(1.0 - u1))  # 1 - u1 in (0, 1]: no log(0)
            out[b, i] = r * np.cos(two_pi * u2)
            if i + 1 < n:
                out[b, i + 1] = r * np.sin(two_pi * u2)
