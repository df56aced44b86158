"""The scripted controllers' default gains (Sec. 6 of the paper and the authors' code).

Lowest module of calt_env.baselines: the laws (known_mass.py, adaptive.py) and the sampled-loop
check (stability.py) all read these, so none of them has to import another for a number.
"""

from __future__ import annotations

import numpy as np

DEFAULT_VELOCITY_GAIN = 0.1  # K_i, m/(s N): Sec. 6
# Gamma_i, N s/m. At the force level the payload bounces on the springs at omega =
# sqrt(N k / M_c) and only the agents' damping removes it: the bounce decays at
# Gamma k / (2 (m^2 omega^2 + Gamma^2)), fastest at Gamma = m omega (120 N s/m for the paper's
# 6 kg agents, k = 100 N/m, 0.5 kg). k is unknown to the controller, so this is a rule of
# thumb; 80 keeps most of that decay while the estimates adapt faster than at 120.
DEFAULT_FORCE_GAIN = 80.0
PAPER_GAMMA = (0.6, 0.4)  # gamma_i, Sec. 6 / the authors' code, two agents


def default_gamma(n_agents: int) -> np.ndarray:
    """Adaptation gains gamma_i (N,) for N agents, kg s / m^2 (per unit g (x' - v_d)_z).

    N = 2 gives the paper's (0.6, 0.4); for N agents the pattern 0.6, 0.4, 0.6, ... repeats.
    Each agent's estimate converges to its own share of the weight, so keeping each agent's
    gain keeps the paper's per-agent adaptation speed whatever N is (scaling the gains down
    with N instead lets the payload sag further while the estimates are low, which drives
    the arms toward the roll singularity: the arm reaches only about 6 cm down from q(0)).
    The unequal gains keep the split between agents non-trivial, as in the paper.
    """
    if n_agents < 1:
        raise ValueError(f"n_agents: must be >= 1, got {n_agents}")
    return np.resize(np.asarray(PAPER_GAMMA, dtype=float), n_agents)
