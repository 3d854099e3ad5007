"""Incremental wheel encoders: quantised, optionally noisy wheel angles.

An encoder reports an integer count; ``counts_per_rev`` counts make one wheel revolution. The
default stands for a 1024-line quadrature encoder (4096 counts per motor revolution) behind a
26:1 gearbox. ``count_noise_std`` adds Gaussian noise (in counts) to every reading before
rounding, drawn from the generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from twin.validation import require_int, require_non_negative


@dataclass(frozen=True, kw_only=True)
class EncoderConfig:
    """Wheel encoder resolution and noise."""

    counts_per_rev: int = 4096 * 26
    count_noise_std: float = 0.0

    def __post_init__(self) -> None:
        require_int(self, "counts_per_rev", minimum=1)
        require_non_negative(self, "count_noise_std")

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / self.counts_per_rev


def read_counts(
    wheel_angles_rad: np.ndarray, config: EncoderConfig, noise_counts: np.ndarray | None = None
) -> np.ndarray:
    """Encoder counts (..., 4) int64 for true wheel angles (..., 4) rad.

    `noise_counts` (same shape) is the already drawn count noise (standard normal times
    ``count_noise_std``), or None for a noiseless reading.
    """
    counts = np.asarray(wheel_angles_rad, dtype=np.float64) * (1.0 / config.rad_per_count)
    if noise_counts is not None:
        counts = counts + noise_counts
    return np.floor(counts).astype(np.int64)


def draw_noise(config: EncoderConfig, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray | None:
    """Count noise for `shape` readings, or None when the encoder is noiseless (no draw)."""
    if config.count_noise_std == 0.0:
        return None
    return rng.normal(0.0, config.count_noise_std, size=shape)


@numba.njit(cache=True, inline="always")
def count(angle_rad: float, counts_per_rad: float, noise_counts: float) -> float:
    """One reading as an integer-valued float: floor(angle * counts_per_rad + noise)."""
    return math.floor(angle_rad * counts_per_rad + noise_counts)
