"""The compile-ahead helper process (:mod:`recon_env.sim.kernels.ahead` starts it).

Run as ``python -m recon_env.sim._compile_ahead``: resets a one-environment core of the paper
preset and advances it once, which compiles the broadcast and the step's kernels in the
argument types every API passes, into the cache the process that started it uses. Waiting
for that process's compilations and loading them is the kernels' compile locks' job."""

from __future__ import annotations

import numpy as np

from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore


def main() -> tuple[np.ndarray, np.ndarray]:
    core = ReconCore(ReconConfig.paper(), 1)
    core.reset([np.random.default_rng(0)])
    return core.advance(np.zeros((1, core.N, 2)), np.zeros((1, core.M)))


if __name__ == "__main__":
    main()
