"""Desired-velocity schedules v_d(t), evaluated for a batch of environments at once.

A schedule is a frozen description; `draw` samples its per-episode random parameters and
`evaluate` maps times (B,) to velocities (B, 3) in m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calt_env.checks import choice, float_array, number

SCHEDULE_KINDS = ("constant", "paper-turn", "smooth-turn", "random-piecewise")


@dataclass(frozen=True)
class VelocitySchedule:
    """Desired payload velocity v_d(t) in m/s.

    kinds:
      - "constant": v_d = `velocity` (paper Sec. 5.1 uses (0.2, 0, 0)).
      - "paper-turn": Sec. 5.2 exactly as printed, with s = `speed`: (s, 0, 0) for t <= t0,
        (s - s sin(t - t0), s sin(t - t0), 0) for t0 < t <= t0 + 2, (0, s, 0) afterwards.
        It jumps at t0 + 2 s (from about (0.09 s, 0.91 s, 0)), as the paper does.
      - "smooth-turn": the same curve, but the turn ends at t0 + pi/2 s where it meets
        (0, s, 0), so v_d is continuous.
      - "random-piecewise": constant segments of `segment_duration` s, each a horizontal
        velocity drawn uniformly in the disc of radius `speed` (drawn at reset).
    """

    kind: str = "constant"
    velocity: tuple[float, float, float] = (0.2, 0.0, 0.0)
    speed: float = 2.0
    turn_start: float = 2.0
    segment_duration: float = 1.0

    def __post_init__(self) -> None:
        choice("desired_velocity.kind", self.kind, SCHEDULE_KINDS, "schedule")
        velocity = tuple(float(v) for v in float_array("desired_velocity.velocity",
                                                       self.velocity).ravel())  # fmt: skip
        if len(velocity) != 3 or not all(math.isfinite(v) for v in velocity):
            raise ValueError(
                f"desired_velocity.velocity: must be 3 finite numbers (m/s), got {self.velocity!r}"
            )
        set_ = object.__setattr__
        set_(self, "velocity", velocity)
        set_(self, "speed", number("desired_velocity.speed", self.speed, minimum=0.0))
        set_(self, "turn_start", number("desired_velocity.turn_start", self.turn_start,
                                        minimum=0.0))  # fmt: skip
        set_(
            self,
            "segment_duration",
            number("desired_velocity.segment_duration", self.segment_duration, minimum=0.0,
                   strict=True),
        )  # fmt: skip

    @property
    def max_component(self) -> float:
        """Largest |v_d| component this schedule can produce (m/s)."""
        if self.kind == "constant":
            return max(abs(v) for v in self.velocity)
        return float(self.speed)

    def draw(self, rng: np.random.Generator, n_envs: int, horizon: float) -> np.ndarray:
        """Per-episode random parameters: segment velocities (n_envs, S, 3); S = 0 if none."""
        if self.kind != "random-piecewise":
            return np.zeros((n_envs, 0, 3))
        n_segments = int(math.ceil(horizon / self.segment_duration)) + 1
        radius = self.speed * np.sqrt(rng.uniform(size=(n_envs, n_segments)))
        angle = rng.uniform(0.0, 2.0 * np.pi, size=(n_envs, n_segments))
        segments = np.zeros((n_envs, n_segments, 3))
        segments[..., 0] = radius * np.cos(angle)
        segments[..., 1] = radius * np.sin(angle)
        return segments

    def evaluate(self, time: np.ndarray, params: np.ndarray) -> np.ndarray:
        """v_d at times `time` (B,) s, with `params` from `draw` (B, S, 3). Returns (B, 3)."""
        time = np.asarray(time, dtype=float)
        if self.kind == "constant":
            return np.broadcast_to(np.asarray(self.velocity), (time.shape[0], 3)).copy()
        if self.kind == "random-piecewise":
            index = np.minimum((time / self.segment_duration).astype(np.int64), params.shape[1] - 1)
            return params[np.arange(time.shape[0]), index]
        s = self.speed
        tau = time - self.turn_start  # (B,)
        turn_end = 2.0 if self.kind == "paper-turn" else np.pi / 2.0
        out = np.zeros((time.shape[0], 3))
        before = tau <= 0.0
        during = (tau > 0.0) & (tau <= turn_end)
        after = tau > turn_end
        out[before, 0] = s
        out[during, 0] = s - s * np.sin(tau[during])
        out[during, 1] = s * np.sin(tau[during])
        out[after, 1] = s
        return out
