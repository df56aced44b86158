"""Scripted controllers for calt_env, each a calt_env.policy.Policy.

- `AdaptiveController`: the paper's adaptive decentralized law, sign corrected (PAPER.md Sec. 3).
- `KnownMassController`: Bai & Wen (2010) with the true mass, an oracle.
- `ZeroPolicy`, `RandomPolicy`: lower references.
"""

from calt_env.baselines.adaptive import AdaptiveController
from calt_env.baselines.gains import default_gamma
from calt_env.baselines.known_mass import KnownMassController
from calt_env.baselines.trivial import RandomPolicy, ZeroPolicy

__all__ = [
    "AdaptiveController",
    "KnownMassController",
    "RandomPolicy",
    "ZeroPolicy",
    "default_gamma",
]
