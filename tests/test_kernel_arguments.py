"""The kernels' argument tuples hold each entry at its named position: the physics' (state,
physics, derived: calt_env/physics/kernel/arguments.py) and the task kernel's (extra, task,
out: calt_env/task_kernel.py), as TransportSim, TransportTask and TransportBatch build them.
TransportBatch writes its per-step tuples out in order (by name they would cost time), so
this holds that order to the names."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

from calt_env import scenarios, task_kernel  # noqa: E402
from calt_env.batch import TransportBatch  # noqa: E402
from calt_env.physics import kernel  # noqa: E402


def test_pack_places_entries_by_position_and_wants_every_one():
    assert kernel.pack(3, {2: "c", 0: "a", 1: "b"}) == ("a", "b", "c")
    with pytest.raises(ValueError, match="positions 0..2"):
        kernel.pack(3, {0: "a", 2: "c"})


def test_the_step_gets_every_entry_at_its_position(monkeypatch):
    batch = TransportBatch(scenarios.make("ring", n_agents=3), n_envs=2)
    sim, task, config = batch.sim, batch.task, batch.config
    seen = {}

    def spy(*args):
        seen["args"] = args
        seen["v_d_now"] = sim.desired_velocity_buffer()
        args[9][task_kernel.REASON][:] = 0  # nothing ended (the kernel itself is not run)
        return 0

    monkeypatch.setattr(task_kernel, "step", spy)
    batch.step(np.zeros((2, 3, 3)))
    _, _, _, command, physics, state, derived, extra, task_args, out, layout = seen["args"]
    assert command is batch._command and layout == sim.layout_code
    assert state[kernel.Q] is sim.q and state[kernel.VEE] is sim._v_ee
    assert state[kernel.XC] is sim.payload_position and state[kernel.VC] is sim.payload_velocity
    assert all(
        derived[position] is array
        for position, array in (
            (kernel.OUT_X, sim.ee_position), (kernel.OUT_ELBOW, sim.elbow_position),
            (kernel.OUT_VELOCITY, sim.ee_velocity), (kernel.OUT_DEFORMATION, sim.deformation),
            (kernel.OUT_FORCE, sim.contact_force), (kernel.OUT_CONDITION, sim.condition),
        )
    )  # fmt: skip
    p = sim.params
    assert physics[kernel.OFFSETS] is p.offsets and physics[kernel.STIFFNESS] is p.stiffness
    assert physics[kernel.PAYLOAD_MASS] is p.payload_mass
    assert physics[kernel.AGENT_MASS] is p.agent_mass
    assert physics[kernel.AXES] is sim.arm.axes and physics[kernel.LINKS] is sim.arm.links
    assert tuple(physics[kernel.COORDINATES]) == config.coordinates
    assert physics[kernel.GRAVITY] == config.gravity
    assert physics[kernel.SINGULAR_THRESHOLD] == config.singular_threshold
    assert physics[kernel.MAX_DAMPING] == config.max_damping
    assert physics[kernel.SUBSTEP] == sim.h and physics[kernel.N_SUBSTEPS] == sim.n_substeps
    assert physics[kernel.WORK].shape == (2, 3, kernel.WORK_COLUMNS)
    assert physics[kernel.PATH_COUNTS] is sim.path_counts
    assert physics[kernel.STRUCTURE] == kernel.TWO_POSITIONS_ONE_ANGLE  # the ring: (x, y, roll)
    assert len(physics) == kernel.PHYSICS_SIZE and len(state) == kernel.STATE_SIZE
    assert len(derived) == kernel.DERIVED_SIZE

    assert len(extra) == task_kernel.EXTRA_SIZE
    assert extra[task_kernel.INTEGRAL] is sim.velocity_error_integral
    assert extra[task_kernel.ATTACHED] is sim.attached_bytes
    assert extra[task_kernel.V_D_NOW] is seen["v_d_now"]
    assert extra[task_kernel.V_D_NEXT].shape == (2, 3)
    assert extra[task_kernel.TIME] is sim.time and extra[task_kernel.STEPS] is sim.steps
    assert extra[task_kernel.NOISE].shape[-1] == 3
    assert extra[task_kernel.DT] == config.dt
    assert extra[task_kernel.STEP_LIMIT] == config.max_steps

    assert task_args is task.kernel_arguments and len(task_args) == task_kernel.TASK_SIZE
    assert task_args[task_kernel.SQUEEZE].shape == (3, 2)
    assert task_args[task_kernel.OBS_LAYOUT].shape == (8,)
    assert task_args[task_kernel.WEIGHTS].shape == (6,)
    assert task_args[task_kernel.LIMITS].shape == (3,)
    assert task_args[task_kernel.HAS_NOISE] is task.has_noise

    assert len(out) == task_kernel.OUT_SIZE
    assert out[task_kernel.OBS].shape == (2, 3, task.spec.obs_dim)
    assert out[task_kernel.OBS].dtype == np.float32
    assert out[task_kernel.REWARD].shape == (2, 3) and out[task_kernel.REWARD].dtype == float
    assert out[task_kernel.REASON].shape == (2,) and out[task_kernel.REASON].dtype == np.int64
    assert out[task_kernel.REWARD32].shape == (6,)
    assert out[task_kernel.REWARD32].dtype == np.float32
    assert out[task_kernel.EPISODE_RETURN] is batch.episode_return
