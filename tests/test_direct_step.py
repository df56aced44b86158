"""The batch's step calls the compiled kernel for its argument types directly, skipping
numba's dispatch (task_kernel.compiled_step); the arrays it hands over never change type
(calt_env/kept.py). Both must change no result."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import calt_env
from calt_env import scenarios, task_kernel
from calt_env.batch import TransportBatch
from calt_env.physics import kernel


def _batches(monkeypatch, B: int, **overrides):
    """Two batches of one config and seed: the first steps through the compiled kernel
    directly, the second through numba's dispatcher at every step."""
    config = scenarios.make("ring", n_agents=3, max_steps=40, **overrides)
    direct, dispatched = TransportBatch(config, B), TransportBatch(config, B)
    direct.reset(seed=4), dispatched.reset(seed=4)
    found = task_kernel.compiled_step

    def only_for(layout_code, args):  # the dispatched batch never gets a compiled kernel
        return found(layout_code, args) if args[3] is direct._command else None

    monkeypatch.setattr(task_kernel, "compiled_step", only_for)
    return direct, dispatched


@pytest.mark.parametrize("overrides", [{}, {"force_noise": 0.2}], ids=["plain", "noisy"])
def test_the_direct_call_changes_no_result(monkeypatch, overrides):
    B = 5
    direct, dispatched = _batches(monkeypatch, B, **overrides)
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(90):
        action = rng.uniform(-1.0, 1.0, (B, 3, 3))
        a, b = direct.step(action), dispatched.step(action)
        for x, y in zip(
            (a.obs, a.reward, a.reason, a.action), (b.obs, b.reward, b.reason, b.action)
        ):
            np.testing.assert_array_equal(x, y)
        ended = a.terminated | a.truncated
        if ended.any():
            ends += 1
            np.testing.assert_array_equal(
                direct.autoreset(a, ended), dispatched.autoreset(b, ended)
            )
        if t == 0:
            assert direct._direct is not None and dispatched._direct is None
    assert ends > 0  # resets happened between direct calls
    for x, y in zip(direct.sim.state_arrays(), dispatched.sim.state_arrays()):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(direct.episode_return, dispatched.episode_return)
    np.testing.assert_array_equal(direct.sim.path_counts, dispatched.sim.path_counts)


def test_threaded_batches_keep_numba_dispatch():
    n_envs = kernel.PARALLEL_MIN_AGENTS  # x 3 agents: threads
    batch = TransportBatch(scenarios.make("ring", n_agents=3), n_envs)
    batch.reset(seed=0)
    assert kernel.use_threads(n_envs, 3)
    batch.step(np.zeros((n_envs, 3, 3)))
    assert batch._direct is None


def test_the_kernel_is_found_again_for_new_task_arguments_and_after_pickling(monkeypatch):
    config = scenarios.make("paper-5.1")
    batch = TransportBatch(config, 3)
    batch.reset(seed=1)
    calls = []
    found = task_kernel.compiled_step
    monkeypatch.setattr(task_kernel, "compiled_step", lambda *a: calls.append(1) or found(*a))
    for _ in range(3):
        batch.step(np.zeros((3, 2, 3)))
    assert len(calls) == 1
    squeeze, offsets, weights, limits, noisy = batch.task.kernel_arguments
    twice = weights.copy()
    twice[:4] *= 2.0  # every step cost term doubled (the caps stay)
    before = batch.step(np.full((3, 2, 3), 0.3)).reward
    batch.task.kernel_arguments = (squeeze, offsets, twice, limits, noisy)
    after = batch.step(np.full((3, 2, 3), 0.3)).reward
    assert len(calls) == 2  # found again for the new tuple, which the step used
    assert (after < before).all()
    clone = pickle.loads(pickle.dumps(batch))
    assert clone._direct is None
    np.testing.assert_array_equal(
        clone.step(np.zeros((3, 2, 3))).obs, batch.step(np.zeros((3, 2, 3))).obs
    )
    assert clone._direct is not None and len(calls) == 3


def test_assigning_a_kept_array_writes_into_it():
    """sim.q = x copies x into the array the kernels hold: the object, its dtype and its
    layout stay, and the next step starts from x."""
    venv = calt_env.make_vec_env("paper-5.1", n_envs=2, seed=0)
    twin = calt_env.make_vec_env("paper-5.1", n_envs=2, seed=0)
    venv.reset(), twin.reset()
    sim = venv.batch.sim
    q = sim.q
    moved = np.asfortranarray(q + 0.01)  # another layout: copied in, not bound
    sim.q = moved
    twin.batch.sim.q[...] = moved
    assert sim.q is q and q.flags.c_contiguous and np.array_equal(q, moved)
    assert sim.state_arrays()[0] is q
    actions = np.full((4, 3), 0.2, np.float32)
    for got, want in zip(venv.step(actions)[:3], twin.step(actions)[:3]):
        np.testing.assert_array_equal(got, want)
    sim.time = 0.5  # broadcast into the (B,) clock
    assert sim.time.tolist() == [0.5, 0.5]
    with pytest.raises(ValueError, match="payload_velocity: could not broadcast"):
        sim.payload_velocity = np.zeros(4)
    with pytest.raises(ValueError, match="episode_return"):
        venv.batch.episode_return = np.zeros((3, 3))
    with pytest.raises(ValueError, match="q: not a numeric array"):
        sim.q = None  # numpy would cast it to NaN
    with pytest.raises(AttributeError, match="cannot be deleted"):
        del sim.q  # a new q bound after it would not be the one the kernels hold
    counts = sim.path_counts
    sim.path_counts = np.zeros_like(counts)  # the kernel's counts: written into, too
    venv.step(actions)
    assert sim.path_counts is counts and sim.path_counts[:, :3].sum() == 2
    sim.some_new_attribute = np.zeros(2)  # attributes not kept are bound as usual
    sim.some_new_attribute = np.ones(3)
    assert sim.some_new_attribute.shape == (3,)


def test_compiled_step_decides_itself_that_a_threaded_shape_keeps_dispatch(monkeypatch):
    """task_kernel.compiled_step, not its caller, asks kernel.use_threads: for a shape that
    runs threaded it gives no compiled code, though the serial kernel has code for it."""
    batch = TransportBatch(scenarios.make("paper-5.1"), 3)
    batch.reset(seed=0)
    seen = []
    step = task_kernel.step
    monkeypatch.setattr(task_kernel, "step", lambda *a: seen.append(a) or step(*a))
    batch.step(np.zeros((3, 2, 3)))
    *args, layout_code = seen[0]
    assert task_kernel.compiled_step(layout_code, tuple(args)) is not None
    shapes = []
    monkeypatch.setattr(kernel, "use_threads", lambda *shape: shapes.append(shape) or True)
    assert task_kernel.compiled_step(layout_code, tuple(args)) is None
    assert shapes == [(3, 2)]  # the action's (B, N)
