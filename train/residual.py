"""A residual learner: PPO's action added to the paper's adaptive law, gated to vanish at the
law's equilibrium.

Each agent i runs its own adaptive law (calt_env.baselines.AdaptiveController, with the gains
tuned for the setting) on its local observation o_i, giving the law's action a_i^law and its
estimate Mhat_i. The policy sees (o_i, Mhat_i, g_i) and outputs delta_i in [-1, 1]^3; the
agent applies

    a_i = clip(a_i^law + bound * g_i * delta_i, -1, 1),

where the gate g_i in [0, 1] is, by construction, zero at the law's equilibrium:

  * "force": g_i = min(1, |fhat_i^d - f_i| / force_scale), the law's own force error
    (fhat_i^d = (f_ix^d, f_iy^d, Mhat_i g), eq. (15)). At the law's equilibrium the agent
    moves at v_d, so its command v_d + K (fhat_i^d - f_i) says f_i = fhat_i^d: g_i = 0 there,
    so the law's equilibrium stays one. It is not the only one: the gate grows linearly in
    the force error, with slope bound / force_scale (0.3 per N by default) above the law's
    own K / action_scale (0.1 per N on (b)), so a residual opposing the law's force feedback
    can cancel it and hold f_i != fhat_i^d (seen in a review: squeeze errors of 0.2-0.6 N
    kept to 8 s). A gate that cannot, quadratic in the error or with bound / force_scale
    below K / action_scale, is the next step; the benchmark uses the time gate.
  * "time": g_i = exp(-t / time_constant): the residual shapes the transient only; after a
    few time constants (about 1 s at 0.25 s) the closed loop is the law's, whatever the
    residual. It cannot act on a transient that comes later (the 5.2 turn starts at 2 s),
    and exp(-t / tau) tells the policy the time, which the other learners do not observe.

The law itself is never changed: its estimate integrates its own (13) on the observation
whatever the residual does, so a residual can bias the transient the estimate sees but not
the law. `ResidualVecEnv` is the training side (an SB3 VecEnv wrapper over
calt_env.make_vec_env), `ResidualPolicy` the evaluation side (a calt_env Policy); both call
`ResidualLaw`, so training and evaluation compose the action with the same code.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from calt_env.baselines.tuning import AdaptiveGains
from calt_env.task import TaskSpec

GATES = ("force", "time")
EXTRA_FEATURES = 2  # Mhat_i (kg) and the gate g_i, appended to the observation


@dataclass(frozen=True)
class ResidualSettings:
    """The residual's shape and the adaptive law under it.

    bound: largest |residual| per action component, in normalized action units (0, 1].
    gate: "force" or "time" (the module docstring).
    force_scale: N, the force error at which the force gate opens fully.
    time_constant: s, the time gate's decay.
    initial_estimate (kg), gamma_scale, gain: the adaptive law's AdaptiveGains.
    """

    bound: float = 0.3
    gate: str = "force"
    force_scale: float = field(default=1.0, metadata={"unit": "N"})
    time_constant: float = field(default=0.25, metadata={"unit": "s"})
    initial_estimate: float = 0.1
    gamma_scale: float = 1.0
    gain: float = 0.1

    def __post_init__(self) -> None:
        if self.gate not in GATES:
            raise ValueError(f"gate: must be one of {GATES}, got {self.gate!r}")
        if not (isinstance(self.bound, (int, float)) and 0.0 < self.bound <= 1.0):
            raise ValueError(f"bound: must lie in (0, 1], got {self.bound!r}")
        for name in ("force_scale", "time_constant", "gamma_scale", "gain"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        if not math.isfinite(self.initial_estimate):
            raise ValueError(
                f"initial_estimate: must be finite (kg), got {self.initial_estimate!r}"
            )

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ResidualSettings:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown residual setting(s) {unknown}; known: {sorted(known)}")
        return cls(**values)

    @property
    def law(self) -> AdaptiveGains:
        return AdaptiveGains(self.initial_estimate, self.gamma_scale, self.gain)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class ResidualLaw:
    """The adaptive law of B environments x N agents and the gate, composing the action.

    observe(obs) before each step gives the policy's observation (B, N, obs_dim + 2) and keeps
    the law's action and the gate for combine(residual), which returns the applied action.
    """

    def __init__(self, settings: ResidualSettings, spec: TaskSpec, n_envs: int) -> None:
        self.settings, self.spec, self.n_envs = settings, spec, n_envs
        self.controller = settings.law.controller(spec.n_agents)
        self.controller.reset(spec, n_envs)
        self.steps = np.zeros(n_envs)  # control steps since each episode began
        self._law_action = np.zeros((n_envs, spec.n_agents, 3))
        self._gate = np.zeros((n_envs, spec.n_agents))

    @property
    def mass_estimates(self) -> np.ndarray:
        """Mhat (B, N) kg."""
        return self.controller.mass_estimates

    def reset_envs(self, mask: np.ndarray) -> None:
        """Restart the estimates and clocks of the environments where mask (B,) is True."""
        mask = np.asarray(mask, dtype=bool)
        self.controller.reset_envs(mask)
        self.steps[mask] = 0.0

    def gate(self, obs: np.ndarray) -> np.ndarray:
        """g (B, N) in [0, 1] for observations (B, N, obs_dim) and the current estimates."""
        s = self.settings
        if s.gate == "time":
            t = self.steps * self.spec.dt
            return np.broadcast_to(np.exp(-t / s.time_constant)[:, None], obs.shape[:2]).copy()
        layout = self.spec.obs_layout
        error = np.empty(obs.shape[:2] + (3,))
        error[..., :2] = (
            obs[..., layout["squeeze_setpoint"]] - obs[..., layout["contact_force"]][..., :2]
        )
        error[..., 2] = (
            self.mass_estimates * self.spec.gravity - obs[..., layout["contact_force"]][..., 2]
        )
        return np.minimum(1.0, np.linalg.norm(error, axis=-1) / s.force_scale)

    def augment(self, obs: np.ndarray) -> np.ndarray:
        """(o_i, Mhat_i, g_i) (B, N, obs_dim + 2) without stepping the law (a terminal
        observation's)."""
        return np.concatenate(
            [obs, self.mass_estimates[..., None], self.gate(obs)[..., None]], axis=-1
        ).astype(np.float32)

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """Step the law on obs (B, N, obs_dim): keep its action and the gate, advance Mhat and
        the clocks; returns the policy's observation (B, N, obs_dim + 2), with the estimate
        the law's action used."""
        augmented = self.augment(obs)
        self._gate = augmented[..., -1].astype(float)
        self._law_action = self.controller.act(obs)
        self.steps += 1.0
        return augmented

    def combine(self, residual: np.ndarray) -> np.ndarray:
        """The applied action (B, N, 3): the law's plus bound x gate x residual, clipped."""
        delta = np.clip(np.asarray(residual, dtype=float), -1.0, 1.0)
        action = self._law_action + self.settings.bound * self._gate[..., None] * delta
        return np.clip(action, -1.0, 1.0)


def make_residual_vec_env(venv, settings: ResidualSettings):
    """ResidualVecEnv over calt_env.make_vec_env's VecEnv (B x N entries, env-major)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from calt_env.task import observation_space

    class ResidualVecEnv(VecEnvWrapper):
        """The policy acts with the residual; the wrapped env gets the composed action."""

        def __init__(self) -> None:
            spec = venv.task_spec
            super().__init__(venv, observation_space=observation_space(spec.obs_dim + 2))
            self.spec, self.n_agents = spec, spec.n_agents
            self.law = ResidualLaw(settings, spec, venv.num_envs // spec.n_agents)

        def _grid(self, flat: np.ndarray) -> np.ndarray:
            return flat.reshape(self.law.n_envs, self.n_agents, -1)

        def reset(self) -> np.ndarray:
            obs = self.venv.reset()
            self.law.reset_envs(np.ones(self.law.n_envs, dtype=bool))
            return self.law.observe(self._grid(obs)).reshape(self.num_envs, -1)

        def step_async(self, actions: np.ndarray) -> None:
            composed = self.law.combine(self._grid(np.asarray(actions)))
            self.venv.step_async(composed.reshape(self.num_envs, 3).astype(np.float32))

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            ended = np.asarray(dones, dtype=bool).reshape(self.law.n_envs, self.n_agents)
            ended = ended.any(axis=1)
            if ended.any():  # the terminal observations, augmented, for SB3's bootstrapping
                terminal = np.zeros((self.law.n_envs, self.n_agents, self.spec.obs_dim))
                rows = np.flatnonzero(np.repeat(ended, self.n_agents))
                terminal.reshape(self.num_envs, -1)[rows] = [
                    infos[k]["terminal_observation"] for k in rows
                ]
                augmented = self.law.augment(terminal).reshape(self.num_envs, -1)
                for k in rows:
                    infos[k]["terminal_observation"] = augmented[k]
                self.law.reset_envs(ended)
            obs = self.law.observe(self._grid(obs)).reshape(self.num_envs, -1)
            return obs, rewards, dones, infos

    return ResidualVecEnv()


class ResidualPolicy:
    """A trained residual run as a calt_env Policy: the adaptive law plus the model's residual
    (deterministic), composed by ResidualLaw as in training. `normalizer` is the VecNormalize
    the model was trained behind (frozen), or None."""

    def __init__(self, model, normalizer, settings: ResidualSettings) -> None:
        self.model, self.normalizer, self.settings = model, normalizer, settings
        self.law: ResidualLaw | None = None

    @property
    def mass_estimates(self) -> np.ndarray:
        return self.law.mass_estimates if self.law is not None else np.zeros((0, 0))

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        self.law = ResidualLaw(self.settings, spec, n_envs)

    def reset_envs(self, mask: np.ndarray) -> None:
        self.law.reset_envs(mask)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.law is None:
            raise RuntimeError("ResidualPolicy.act() before reset(spec, n_envs)")
        augmented = self.law.observe(obs)
        flat = augmented.reshape(-1, augmented.shape[-1])
        if self.normalizer is not None:
            flat = self.normalizer.normalize_obs(flat)
        residual, _ = self.model.predict(flat, deterministic=True)
        return self.law.combine(np.asarray(residual).reshape(obs.shape[0], obs.shape[1], 3))
