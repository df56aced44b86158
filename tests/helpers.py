"""Small helpers shared by test files."""

from __future__ import annotations

import numpy as np


def spy_steps(batch) -> list[np.ndarray]:
    """Record the observations (B, N, obs_dim) every batch step produces, before any reset
    (TransportBatch.step and the adapters that check their actions themselves all step
    through _advance)."""
    seen: list[np.ndarray] = []
    advance = batch._advance

    def spy(*args):
        obs, ended = advance(*args)
        seen.append(obs.copy())
        return obs, ended

    batch._advance = spy
    return seen
