"""The paper's adaptive decentralized controller (Thapa, Bai & Acosta 2018, Sec. 3), batched.

Each agent i keeps its own estimate Mhat_i of the payload mass, from its own observation only:

    corrected law (default):  Mhat_i' = -gamma_i g (x_i' - v_d)^T e3
    printed law (13):         Mhat_i' = +gamma_i (x_i' - v_d)^T e3      (sign="printed")

The printed sign makes the Lyapunov cross term grow instead of cancel (PAPER.md Sec. 3,
docs/paper.md); it is kept only to show the erratum. The corrected law is the one of the
authors' MATLAB code, with the g factor. Setpoint (15): fhat_i^d = (f_ix^d, f_iy^d, Mhat_i g).
Command: velocity mode (54) x_i' = K_i (fhat_i^d - f_i) + v_d; force mode (14)
F_i = -Gamma_i (x_i' - v_d) + fhat_i^d. The estimate is integrated with the control period dt
(explicit Euler at the sample instants, as a digital controller would).
"""

from __future__ import annotations

import numpy as np

from calt_env.baselines.gains import DEFAULT_FORCE_GAIN, DEFAULT_VELOCITY_GAIN, default_gamma
from calt_env.baselines.stability import check_sampled_loop
from calt_env.policy import force_feedback_action
from calt_env.task import TaskSpec

PAPER_INITIAL_ESTIMATE = 0.1  # kg, Mhat_i(0) of Sec. 6
SIGNS = ("corrected", "printed")


class AdaptiveController:
    """The adaptive law for B environments of N agents; estimates are shaped (B, N).

    gamma: adaptation gains (scalar or (N,)); None: `default_gamma(N)`.
    gain: K_i in m/(s N) (velocity mode) or Gamma_i in N s/m (force mode), scalar or (N,);
      None: 0.1 (Sec. 6) or baselines.known_mass.DEFAULT_FORCE_GAIN (80).
    initial_estimate: Mhat_i(0) in kg, scalar or (N,); default 0.1 (Sec. 6).
    sign: "corrected" (default) or "printed" (eq. (13) as printed, diverges).
    It reads only the observation and the TaskSpec, never the simulator's state.
    """

    def __init__(
        self,
        gamma: float | np.ndarray | None = None,
        gain: float | np.ndarray | None = None,
        initial_estimate: float | np.ndarray = PAPER_INITIAL_ESTIMATE,
        sign: str = "corrected",
    ) -> None:
        if sign not in SIGNS:
            raise ValueError(f"sign: must be one of {SIGNS}, got {sign!r}")
        for name, value in (("gamma", gamma), ("gain", gain)):
            if value is not None and (
                not np.all(np.isfinite(value)) or np.any(np.asarray(value) <= 0.0)
            ):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        if not np.all(np.isfinite(initial_estimate)):
            raise ValueError(f"initial_estimate: must be finite (kg), got {initial_estimate!r}")
        self.gamma_setting, self.gain_setting = gamma, gain
        self.initial_estimate = np.asarray(initial_estimate, dtype=float)
        self.sign = sign
        self.spec: TaskSpec | None = None
        self.mass_estimates = np.zeros((0, 0))

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        """Start B = n_envs episodes: every estimate back to Mhat_i(0)."""
        N = spec.n_agents
        self.spec = spec
        self.gamma = _per_agent(
            "gamma", default_gamma(N) if self.gamma_setting is None else self.gamma_setting, N
        )
        default_gain = (
            DEFAULT_VELOCITY_GAIN if spec.action_mode == "velocity" else (DEFAULT_FORCE_GAIN)
        )
        self.gain = _per_agent(
            "gain", default_gain if self.gain_setting is None else self.gain_setting, N
        )
        self._initial = _per_agent("initial_estimate", self.initial_estimate, N)
        self.mass_estimates = np.tile(self._initial, (n_envs, 1))  # (B, N) kg
        # Warns if the loop sampled at dt grows while the continuous one decays; needs the
        # plant (spec.config), which a bare TaskSpec does not hold: then nothing is checked.
        check_sampled_loop(spec, self.gain, self.gamma, self.sign)

    def reset_envs(self, mask: np.ndarray) -> None:
        """Restart the estimates of the environments where mask (B,) is True."""
        self.mass_estimates[np.asarray(mask, dtype=bool)] = self._initial

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Normalized actions (B, N, 3) from observations (B, N, obs_dim); updates Mhat."""
        spec = self.spec
        if spec is None:
            raise RuntimeError("AdaptiveController.act() before reset(spec, n_envs)")
        if obs.shape[:2] != self.mass_estimates.shape:
            raise ValueError(
                f"obs: expected shape ({self.mass_estimates.shape[0]}, {spec.n_agents}, "
                f"{spec.obs_dim}) after reset(n_envs={self.mass_estimates.shape[0]}), "
                f"got {obs.shape}"
            )
        g = spec.gravity
        action = force_feedback_action(obs, spec, self.mass_estimates * g, self.gain)  # (15)
        layout = spec.obs_layout
        v_z = obs[..., layout["velocity"]][..., 2].astype(float)
        xi_z = v_z - obs[..., layout["desired_velocity"]][..., 2].astype(float)
        if self.sign == "corrected":
            rate = -self.gamma * g * xi_z  # corrected (13), as in the authors' code
        else:
            rate = self.gamma * xi_z  # (13) exactly as printed
        self.mass_estimates = self.mass_estimates + spec.dt * rate
        return action


def _per_agent(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected a scalar or shape ({n},), got {arr.shape}")
    return arr.copy()
