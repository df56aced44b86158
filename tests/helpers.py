"""Small helpers shared by test files."""

from __future__ import annotations

import numpy as np


def spy_steps(batch) -> list[np.ndarray]:
    """Record the observations (B, N, obs_dim) every batch.step produces, before any reset."""
    seen: list[np.ndarray] = []
    step = batch.step

    def spy(action):
        out = step(action)
        seen.append(out.obs.copy())
        return out

    batch.step = spy
    return seen
