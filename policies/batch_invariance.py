"""Row padding that makes a network's per-row output independent of the batch it is computed in.

CPU matrix products (oneDNN/MKL behind torch.nn.Linear) take different code paths for small or
ragged batches, so row b's action changed in its last bits with the batch size (measured on the
teacher: every row differs for batches of 1-15, a few rows for 17 or 31, none for multiples of 16).
Bit changes grow over an episode into different rollouts. Padding every batch to a multiple of
:data:`ROW_BLOCK` rows (repeating the last row) gave bit-identical rows for every batch of 1-500
rows tried, with 1 and 2 threads, on this machine's CPU; it is an empirical property of the kernels,
checked by tests/eval, not a guarantee across CPUs or library builds.
"""

from __future__ import annotations

import numpy as np

#: Batches are padded to a multiple of this many rows.
ROW_BLOCK = 16


def padded_rows(batch: int, block: int = ROW_BLOCK) -> np.ndarray:
    """Indices 0..batch-1 followed by copies of batch-1 up to a multiple of `block` (>= block)."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    total = max(block, -(-batch // block) * block)
    return np.minimum(np.arange(total), batch - 1)
