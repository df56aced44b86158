"""Small helpers shared by test files."""

from __future__ import annotations

import numpy as np


def spy_steps(batch) -> list[np.ndarray]:
    """Record the observations (B, N, obs_dim) every batch step produces, before any reset
    (TransportBatch.step and the adapters that check their actions themselves both step
    through _step_checked)."""
    seen: list[np.ndarray] = []
    step = batch._step_checked

    def spy(action):
        out = step(action)
        seen.append(out.obs.copy())
        return out

    batch._step_checked = spy
    return seen
