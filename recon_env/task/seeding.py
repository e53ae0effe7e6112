"""Episode seeds: an explicit non-negative integer, or fresh OS entropy recorded as one.

Every entry point (the closed loop, the batched team, the TorchRL env, the CLI) turns the
user's ``seed`` into an integer here, so a run without a seed can still be replayed from the
seed it reports.
"""

from __future__ import annotations

from typing import cast

import numpy as np


def resolve_seed(seed: int | None) -> int:
    """An explicit seed, or fresh OS entropy turned into a recorded integer seed."""
    if seed is None:
        return int(cast(int, np.random.SeedSequence().entropy))  # drawn: an int
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
    return int(seed)
