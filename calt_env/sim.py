"""The batched transport simulation: B environments of N agents, advanced together.

`TransportSim` owns the state arrays and the per-episode parameters. It knows nothing about
rewards or APIs: it resets (all or some environments) from a caller's Generator and advances
by one control step under a held command in physical units.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calt_env.checks import integer
from calt_env.config import TransportConfig
from calt_env.kept import KeepsArrays
from calt_env.physics import kernel
from calt_env.physics.contact import CONTACT_MODELS
from calt_env.physics.dynamics import DynamicsParams
from calt_env.physics.manipulator import ArmGeometry

# reset_rows: the payload starts at the agents' mean (a configured start is finite:
# TransportConfig rejects any other)
_NO_START = np.full(3, np.nan)
_NO_NOISE = np.zeros((0, 3))  # reset_rows: no start noise


class TransportSim(KeepsArrays):
    """B environments of the cooperative-transport physics.

    State (after `reset` and every `step`):
      q (B, N, 8); payload_position, payload_velocity (B, 3) m, m/s;
      ee_position, ee_velocity (B, N, 3): end-effector position and realized velocity;
      deformation (B, N, 3) m; contact_force (B, N, 3) N, the force on the payload now;
      condition (B, N): condition number of J_s; time (B,) s; steps (B,) control steps.
    Per-episode parameters: payload_mass (B,) kg, stiffness (B, N), offsets (B, N, 3) m,
    schedule_params (B, S, 3) for the desired-velocity schedule.
    Every array is updated in place (time and steps too): copy what is to be kept.
    Assigning one writes into it (sim.q = x copies x in): the kernels hold these arrays.
    """

    # The arrays the kernels are handed at every step: assigning writes into them (kept.py).
    kept = frozenset(
        {"q", "payload_position", "payload_velocity", "ee_position", "ee_velocity",
         "elbow_position", "deformation", "contact_force", "condition", "time", "steps",
         "attached_bytes", "velocity_error_integral", "_v_ee", "path_counts"}
    )  # fmt: skip

    def __init__(self, config: TransportConfig, n_envs: int = 1) -> None:
        n_envs = integer("n_envs", n_envs, minimum=1)  # the one check of every front end
        self.config = config
        self.n_envs = B = int(n_envs)
        N = config.n_agents
        self.n_substeps = config.n_substeps
        self.h = config.dt / self.n_substeps
        self.arm = ArmGeometry.from_config(config.joint_axes, config.link_vectors)
        self._q0 = np.asarray(config.initial_q, dtype=float)  # (N, 8)
        self._start = _NO_START  # x_c(0) (3,) m for reset_rows
        if config.payload_initial_position is not None:
            self._start = np.asarray(config.payload_initial_position, dtype=float)
        self._zero_command = np.zeros((B, N, 3))  # what reset observes under
        self._mass_range = config.payload_mass_range  # (low, high) kg (a property: computed)
        self.q = np.zeros((B, N, 8))
        self.payload_position = np.zeros((B, 3))
        self.payload_velocity = np.zeros((B, 3))
        self._v_ee = np.zeros((B, N, 3))  # integrated end-effector velocity (force mode)
        self.ee_position = np.zeros((B, N, 3))
        self.ee_velocity = np.zeros((B, N, 3))
        self.elbow_position = np.zeros((B, N, 3))
        self.deformation = np.zeros((B, N, 3))
        self.contact_force = np.zeros((B, N, 3))
        self.condition = np.ones((B, N))
        self.time = np.zeros(B)
        self.steps = np.zeros(B, dtype=np.int64)
        # False once an agent has let go. Kept as bytes (no bool array enters the kernels:
        # task_kernel.step), so that a step needs no view of it: see `attached`.
        self.attached_bytes = np.ones((B, N), dtype=np.uint8)
        # int_0^t (x_i' - v_d) dt (B, N, 3) m, by the rectangle rule on the control samples:
        # the velocity observed at a step's start is the one held over that step.
        self.velocity_error_integral = np.zeros((B, N, 3))
        # Built once: the arrays in them are never replaced (KeepsArrays).
        self._state = kernel.pack(
            kernel.STATE_SIZE,
            {kernel.Q: self.q, kernel.XC: self.payload_position,
             kernel.VC: self.payload_velocity, kernel.VEE: self._v_ee},
        )  # fmt: skip
        self._derived = kernel.pack(
            kernel.DERIVED_SIZE,
            {kernel.OUT_X: self.ee_position, kernel.OUT_ELBOW: self.elbow_position,
             kernel.OUT_VELOCITY: self.ee_velocity, kernel.OUT_DEFORMATION: self.deformation,
             kernel.OUT_FORCE: self.contact_force, kernel.OUT_CONDITION: self.condition},
        )  # fmt: skip
        self.params = DynamicsParams(
            contact=CONTACT_MODELS[config.contact_model],
            arm=self.arm,
            payload_mass=np.full(B, config.payload_mass_range[0]),
            stiffness=np.tile(np.asarray(config.stiffness), (B, 1)),
            agent_mass=np.asarray(config.agent_mass, dtype=float),
            offsets=np.zeros((B, N, 3)),
            gravity=config.gravity,
            force_level=config.action_mode == "force",
            coordinates=config.coordinates,
            singular_threshold=config.singular_threshold,
            max_damping=config.max_damping,
        )
        # With J_s = I (quadrotor-position coordinates) every velocity is realizable.
        self._project_velocity = self.params.force_level and not set(config.coordinates) <= {
            0,
            1,
            2,
        }
        # Its arrays are the ones reset() and apply_failure() write in place.
        self._physics_arguments = self.params.kernel_arguments(
            self._project_velocity, self.h, self.n_substeps, exact=config.propagator == "exact"
        )
        # Control steps per environment since construction, by path (counted by the kernel):
        # [:, kernel.EXACT] all in closed form, [:, kernel.RK4] all on the RK4 sub-steps,
        # [:, kernel.MIXED] some of each; [:, kernel.RK4_AGENTS] agent-steps on RK4.
        self.path_counts = self._physics_arguments[kernel.PATH_COUNTS]
        self._layout_code = kernel.layout_code(
            config.coordinates, force_level=self.params.force_level
        )
        horizon = config.max_steps * config.dt
        self.schedule_params = config.desired_velocity.draw(np.random.default_rng(0), B, horizon)
        self._constant_v_d = None
        if config.desired_velocity.kind == "constant":
            self._constant_v_d = config.desired_velocity.evaluate(self.time, self.schedule_params)
        self._update_desired_velocity()

    # ------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, mask: np.ndarray | None = None) -> None:
        """Start new episodes in the environments where `mask` (B,) is True (all if None).

        Draws the payload mass, stiffness factors, initial perturbations and the schedule's
        random parameters from `rng`. The load starts undeformed (PAPER.md Sec. 1): r_i =
        x_i(0) - x_c(0), then the payload is offset by the deformation noise, if any.
        """
        idx = np.arange(self.n_envs) if mask is None else np.flatnonzero(mask)
        if idx.size:
            self._start_episodes(idx, self._draw_episodes(rng, idx.size))

    def reset_each(self, rngs: Sequence[np.random.Generator], rows: np.ndarray) -> None:
        """Start new episodes in the environments rows (n,) (distinct), environment rows[k]
        drawing from rngs[k] exactly what reset(rngs[k], mask) with only that row True
        would: for a batch whose environments each follow a stream of their own. The
        draws are made environment by environment, the rest in one pass for all rows."""
        rows = np.asarray(rows, dtype=np.int64)
        if len(rngs) != rows.size:
            raise ValueError(f"rngs: one Generator per row ({rows.size}), got {len(rngs)}")
        if rows.size == 0:
            return
        draws = [self._draw_episodes(rng, 1) for rng in rngs]
        merged = tuple(None if parts[0] is None else np.concatenate(parts) for parts in zip(*draws))
        self._start_episodes(rows, merged)

    def _draw_episodes(self, rng: np.random.Generator, n: int) -> tuple:
        """What n new episodes draw from rng, in this order: payload mass (n,), stiffness
        factors (n, N), start noise of q's position (n, N, 3) and angles (n, N, 5), of the
        payload's deformation (n, 3), the schedule's parameters (n, S, 3); None where the
        config draws nothing."""
        cfg, N = self.config, self.config.n_agents
        lo, hi = self._mass_range
        mass = rng.uniform(lo, hi, size=n) if hi > lo else None
        s_lo, s_hi = cfg.stiffness_scale_range
        scale = rng.uniform(s_lo, s_hi, size=(n, N)) if s_hi > s_lo else None
        position = angle = deformation = schedule = None
        if cfg.initial_position_noise > 0.0:
            position = rng.normal(0.0, cfg.initial_position_noise, size=(n, N, 3))
        if cfg.initial_angle_noise > 0.0:
            angle = rng.normal(0.0, cfg.initial_angle_noise, size=(n, N, 5))
        if cfg.initial_deformation_noise > 0.0:
            deformation = rng.normal(0.0, cfg.initial_deformation_noise, size=(n, 3))
        if self.schedule_params.shape[1] > 0:
            schedule = cfg.desired_velocity.draw(rng, n, cfg.max_steps * cfg.dt)
        return mass, scale, position, angle, deformation, schedule

    def _start_episodes(self, idx: np.ndarray, draws: tuple) -> None:
        """Reset the environments idx (n,) with the draws of _draw_episodes(rng, n)."""
        cfg, N, n = self.config, self.config.n_agents, idx.size
        mass, scale, position, angle, deformation, schedule = draws
        self.params.payload_mass[idx] = self._mass_range[0] if mass is None else mass
        scale = cfg.stiffness_scale_range[0] if scale is None else scale
        self.params.stiffness[idx] = np.asarray(cfg.stiffness) * scale
        q = np.broadcast_to(self._q0, (n, N, 8)).copy()
        if position is not None:
            q[..., 0:3] += position
        if angle is not None:
            q[..., 3:8] += angle
        start_noise = _NO_NOISE if deformation is None else deformation
        # q, rest, offsets, payload and the derived quantities, in one kernel pass
        kernel.reset_rows(
            idx,
            q,
            self._start,
            start_noise,
            self.state_arrays(),
            self.physics_arguments(),
            self.derived_arrays(),
            self._zero_command,
        )
        self.time[idx] = 0.0
        self.steps[idx] = 0
        self.attached[idx] = True
        self.velocity_error_integral[idx] = 0.0
        if schedule is not None:
            self.schedule_params[idx] = schedule
        self._update_desired_velocity()

    def desired_velocity(self) -> np.ndarray:
        """v_d at the current time of each environment, (B, 3) m/s (evaluated once per reset
        and step, when the time changes). Read only: the array may be shared between steps."""
        view = self._v_d.view()
        view.flags.writeable = False
        return view

    def desired_velocity_buffer(self) -> np.ndarray:
        """The writable (B, 3) array behind desired_velocity(), for the kernels (numba compiles
        a read-only array as another type). Not to be modified."""
        return self._v_d

    def _update_desired_velocity(self) -> None:
        self._v_d = self._desired_velocity_ahead(0)

    def _desired_velocity_ahead(self, steps: int) -> np.ndarray:
        """v_d (B, 3) `steps` control steps after each environment's current time; a constant
        schedule's one array, shared (not copied)."""
        if self._constant_v_d is not None:
            return self._constant_v_d
        time = self.time + steps * self.config.dt if steps else self.time
        return self.config.desired_velocity.evaluate(time, self.schedule_params)

    def step(self, command: np.ndarray) -> None:
        """Advance every environment by one control step dt under `command` (B, N, 3).

        The command (end-effector velocity in m/s, or applied force in N) is held over dt;
        the coupled ODE is integrated with n_substeps RK4 steps, so the contact force seen
        after the step is the force acting on the payload at that instant. The integration
        is the fused kernel of physics/kernel/ (the numpy derivatives of tests/reference.py
        are its reference, tested equal to round-off).
        """
        command = np.ascontiguousarray(command, dtype=float)
        if command.shape != self.q.shape[:2] + (3,):
            raise ValueError(
                f"command: expected shape {self.q.shape[:2] + (3,)}, got {command.shape}"
            )
        if not np.all(np.isfinite(command)):
            raise ValueError("command: contains NaN or inf")

        self.apply_failure()
        self.velocity_error_integral += self.config.dt * (self.ee_velocity - self._v_d[:, None, :])

        # In place: q, payload_position, payload_velocity, _v_ee advance; the derived arrays
        # (positions, velocities, deformation, force, condition) are written from the result.
        kernel.advance_observe(
            self.state_arrays(),
            command,
            self.physics_arguments(),
            self.derived_arrays(),
            self._layout_code,
        )
        self.advance_clock()

    @property
    def attached(self) -> np.ndarray:
        """(B, N) bool: whether agent i still holds the payload (False once it has let go).
        A view of attached_bytes, which the kernels read, made at each access (a view kept
        beside it would not survive pickling as a view); assigning writes into it."""
        return self.attached_bytes.view(bool)

    @attached.setter
    def attached(self, value: np.ndarray) -> None:
        self.attached_bytes[...] = value

    @property
    def layout_code(self) -> int:
        """kernel.layout_code of the coordinates at this level: which compiled step kernels
        this simulation (and a TransportBatch over it) runs."""
        return self._layout_code

    def state_arrays(self) -> tuple[np.ndarray, ...]:
        """(q, payload_position, payload_velocity, _v_ee): the state the kernel integrates
        (one tuple, the same at every call)."""
        return self._state

    def derived_arrays(self) -> tuple[np.ndarray, ...]:
        """(ee_position, elbow_position, ee_velocity, deformation, contact_force, condition):
        what the kernel derives from the state after each step (one tuple, the same at
        every call)."""
        return self._derived

    def physics_arguments(self) -> tuple:
        """The kernel's per-episode parameters and constants (`physics`: see
        physics/kernel/arguments.py)."""
        return self._physics_arguments

    def advance_clock(self) -> None:
        """After a step: t += dt, steps += 1, and v_d at the new time."""
        self.time += self.config.dt
        self.steps += 1
        self._update_desired_velocity()

    def set_desired_velocity(self, v_d: np.ndarray) -> None:
        """Install v_d (B, 3) at the current time, as computed by next_desired_velocity()
        before a step that advanced the clock itself (the fused task kernel)."""
        if v_d is not self._v_d:  # a constant schedule's is the same array every step
            self._v_d = v_d

    def next_desired_velocity(self) -> np.ndarray:
        """v_d (B, 3) m/s one control step ahead, at t + dt."""
        return self._desired_velocity_ahead(1)

    def apply_failure(self) -> None:
        """From failure_time on, the failing agent lets go: its contact stiffness is zero."""
        cfg = self.config
        if cfg.failure_agent is None:
            return
        failing = (self.time >= cfg.failure_time - 1e-9) & self.attached[:, cfg.failure_agent]
        if failing.any():
            self.attached[failing, cfg.failure_agent] = False
            self.params.stiffness[failing, cfg.failure_agent] = 0.0

    def is_finite(self) -> np.ndarray:
        """(B,) True where every state variable is finite."""
        return (
            np.isfinite(self.q).all(axis=(1, 2))
            & np.isfinite(self.payload_position).all(axis=1)
            & np.isfinite(self.payload_velocity).all(axis=1)
            & np.isfinite(self._v_ee).all(axis=(1, 2))
            & np.isfinite(self.contact_force).all(axis=(1, 2))
        )

    def energy(self) -> np.ndarray:
        """Mechanical energy (B,) J: payload kinetic + gravitational + contact potentials,
        plus the end-effector kinetic energy in force mode (agents' weight is compensated)."""
        p = self.params
        e = (
            0.5
            * p.payload_mass
            * np.einsum("bi,bi->b", self.payload_velocity, self.payload_velocity)
        )
        e = e + p.payload_mass * p.gravity * self.payload_position[:, 2]
        e = e + p.contact.energy(self.deformation, p.stiffness).sum(axis=1)
        if p.force_level:
            e = e + 0.5 * np.einsum("n,bni,bni->b", p.agent_mass, self._v_ee, self._v_ee)
        return e
