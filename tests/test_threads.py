"""numba's threading layer (calt_env/physics/threads.py): tbb where installed, a user's
choice kept, no env API changes the caller's thread settings, a process that stepped a
batched env can fork, concurrent Python threads do not abort, and a seeded PPO run is
reproducible in one process."""

from __future__ import annotations

import importlib.metadata
import multiprocessing
import os
import subprocess
import sys
import textwrap
import threading

import numba
import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info

import calt_env
from calt_env import scenarios
from calt_env.baselines import AdaptiveController
from calt_env.batch import TransportBatch
from calt_env.evaluation import rollout
from calt_env.physics import kernel, threads


def _thread_settings() -> tuple:
    pools = sorted((p["internal_api"], p["num_threads"]) for p in threadpool_info())
    return (torch.get_num_threads(), torch.get_num_interop_threads(), numba.get_num_threads(),
            tuple(pools))  # fmt: skip


def _every_api() -> None:
    """Reset and step every front end, batched (threaded kernel) and single, the TorchRL env
    among them."""
    B = 8
    threaded = kernel.PARALLEL_MIN_AGENTS // 4  # environments of 4 agents that launch threads
    assert kernel.use_threads(threaded, 4) and not kernel.use_threads(threaded - 1, 4)
    batch = TransportBatch(scenarios.make("ring", n_agents=4), n_envs=threaded)
    batch.reset(0)
    out = batch.step(np.zeros((threaded, 4, 3)))
    out.terminated[:3] = True
    batch.autoreset(out, out.terminated)
    rollout(AdaptiveController(), "paper-5.1", seed=0, n_envs=B, duration=0.1)
    venv = calt_env.make_vec_env("paper-5.1", n_envs=B, seed=0)
    venv.reset()
    venv.step(np.zeros((2 * B, 3), np.float32))
    vec = calt_env.make_gym_vec("calt_env/CooperativeTransport-v0", B)
    vec.reset(seed=0)
    vec.step(np.zeros(vec.action_space.shape, np.float32))
    env = calt_env.parallel_env("paper-5.1")
    env.reset(seed=0)
    env.step({a: np.zeros(3, np.float32) for a in env.agents})
    gym_env = calt_env.make_gym("calt_env/CooperativeTransport-v0")
    gym_env.reset(seed=0)
    gym_env.step(np.zeros(gym_env.action_space.shape, np.float32))
    # the TorchRL env, threaded, through episode ends (max_steps 3) and partial resets
    torch_env = calt_env.torchrl_env("ring", threaded, n_agents=4, seed=0, max_steps=3)
    td = torch_env.reset()
    for _ in range(5):
        td["agents", "action"] = torch.zeros(threaded, 4, 3)
        _, td = torch_env.step_and_maybe_reset(td)


def _tbb_installed() -> bool:
    try:
        importlib.metadata.distribution("tbb")
    except importlib.metadata.PackageNotFoundError:
        return False
    return sys.platform.startswith("linux")


def test_layer_is_tbb_where_installed_else_workqueue():
    _every_api()
    import numba

    expected = threads.PREFERRED if _tbb_installed() else threads.FALLBACK
    assert numba.threading_layer() == threads.LAYER == expected


# A child process: steps batched envs large enough to launch threads, split per thread and
# handed out (the same rewards), then forks a Pool whose workers launch threads too, and
# prints its layer, numba's and the threshold.
_FORKING_CHILD = textwrap.dedent(
    """
    import multiprocessing, sys
    if sys.argv[1] == "no-tbb":  # as on a machine without a loadable tbb
        sys.modules["numba.np.ufunc.tbbpool"] = None
    import numba, numpy as np
    from calt_env import scenarios
    from calt_env.batch import TransportBatch
    from calt_env.physics import kernel, threads

    def rollout(seed):
        batch = TransportBatch(scenarios.make("ring", n_agents=4), n_envs=B)
        batch.reset(seed)
        return float(batch.step(np.full((B, 4, 3), 0.1)).reward.sum())

    B = kernel.PARALLEL_MIN_AGENTS // 4 + kernel.CHUNK
    assert kernel.use_threads(B, 4)
    expected = [rollout(s) for s in (0, 1)]
    shared = kernel.SHARED_FROM, kernel.SHARE_RANGES
    kernel.SHARED_FROM, kernel.SHARE_RANGES = 0, 1  # the ranges handed out one at a time
    assert [rollout(s) for s in (0, 1)] == expected
    kernel.SHARED_FROM, kernel.SHARE_RANGES = shared
    with multiprocessing.get_context("fork").Pool(2) as pool:
        assert pool.map_async(rollout, [0, 1]).get(timeout=120) == expected
    print(threads.LAYER, numba.threading_layer(), kernel.PARALLEL_MIN_AGENTS)
    """
)


def _forking_child(case: str, **layer: str) -> list[str]:
    """_FORKING_CHILD's output, run with the caller's environment and `layer` in it (any
    NUMBA_THREADING_LAYER of the caller's dropped)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    done = subprocess.run(
        [sys.executable, "-c", _FORKING_CHILD, case], env=dict(env, **layer),
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done.stdout.split()


def test_a_users_layer_is_kept():
    """NUMBA_THREADING_LAYER=workqueue: the layer is the user's (with its threshold), a
    threaded batched step runs, and a fork-based Pool whose workers launch threads works."""
    assert _forking_child("as-is", NUMBA_THREADING_LAYER="workqueue") == [
        "workqueue", "workqueue", "2048",
    ]  # fmt: skip


def test_without_tbb_the_layer_is_workqueue():
    """Where tbb does not load, the fallback: workqueue, its threshold, and fork works."""
    assert _forking_child("no-tbb") == ["workqueue", "workqueue", "2048"]


@pytest.mark.parametrize("n_threads", [1, 2])
def test_no_api_changes_thread_settings(n_threads):
    before_torch = torch.get_num_threads()
    try:
        torch.set_num_threads(n_threads)
        before = _thread_settings()
        _every_api()
        assert _thread_settings() == before
    finally:
        torch.set_num_threads(before_torch)


# paper-5.1's 2 agents in enough environments to launch threads
_THREADED_ENVS = kernel.PARALLEL_MIN_AGENTS // 2 + kernel.CHUNK


def _batched_rollout(seed: int) -> float:
    assert kernel.use_threads(_THREADED_ENVS, 2)
    record = rollout(
        AdaptiveController(), "paper-5.1", seed=seed, n_envs=_THREADED_ENVS, duration=0.2
    )
    return float(record.payload_velocity[-1, :, 0].mean())


def test_forked_pool_runs_batched_rollouts():
    """After a threaded kernel ran here, a fork-based Pool still runs batched rollouts that
    launch threads in the children (under numba's omp layer the child was killed, or the
    pool hung)."""
    _every_api()  # launches the threaded kernel here first
    expected = [_batched_rollout(s) for s in (0, 1)]
    context = multiprocessing.get_context("fork")
    with context.Pool(2) as pool:
        result = pool.map_async(_batched_rollout, [0, 1]).get(timeout=120)
    assert result == expected


def test_concurrent_threads_share_the_kernel():
    """Two Python threads stepping batched envs at once: one uses the thread pool, the other
    the serial build (workqueue would abort the process on a concurrent launch)."""
    B = kernel.PARALLEL_MIN_AGENTS // 2  # paper-5.1's 2 agents: enough to launch threads
    batches = [TransportBatch(scenarios.make("paper-5.1"), n_envs=B) for _ in range(2)]
    reference = TransportBatch(scenarios.make("paper-5.1"), n_envs=B)
    for b in (*batches, reference):
        b.reset(3)
    action = np.full((B, 2, 3), 0.05)
    errors = []

    def run(batch) -> None:
        try:
            for _ in range(100):
                batch.step(action)
        except Exception as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    workers = [threading.Thread(target=run, args=(b,)) for b in batches]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=120)
    run(reference)
    assert not errors
    for b in batches:
        np.testing.assert_array_equal(b.sim.q, reference.sim.q)


def test_seeded_ppo_is_bit_identical_in_one_process():
    from stable_baselines3 import PPO

    def trained() -> list[np.ndarray]:
        venv = calt_env.make_vec_env("paper-5.1", n_envs=4, seed=3)
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=128, n_epochs=2, seed=3)
        model.learn(1024)
        return [p.detach().numpy().copy() for p in model.policy.parameters()]

    first, second = trained(), trained()
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)


def test_range_chunk_cuts_loops_into_pieces_from_shared_from_agents_on():
    assert kernel.range_chunk(kernel.SHARED_FROM // 4, 4) == kernel.SHARE_RANGES > 0
    assert kernel.range_chunk(kernel.SHARED_FROM // 8, 8) == kernel.SHARE_RANGES
    assert kernel.range_chunk(kernel.SHARED_FROM // 4 - 1, 4) == 0


def test_call_runs_the_kernel_with_the_chunk_and_puts_the_callers_back():
    previous = numba.set_parallel_chunksize(3)
    try:
        assert threads.call(numba.get_parallel_chunksize, None, chunk=8) == 8
        assert numba.get_parallel_chunksize() == 3

        def failing(*_):
            raise RuntimeError("kernel failed")

        with pytest.raises(RuntimeError, match="kernel failed"):
            threads.call(failing, failing, chunk=4)
        assert numba.get_parallel_chunksize() == 3
        with pytest.raises(ValueError):  # numba refuses the chunk: the lock is released
            threads.call(failing, failing, chunk=-1)
        assert threads.call(numba.get_parallel_chunksize, None, chunk=5) == 5
    finally:
        numba.set_parallel_chunksize(previous)


@pytest.mark.parametrize("n_envs", [kernel.SHARED_FROM // 4, kernel.SHARED_FROM // 4 - 1])
def test_every_threaded_range_loop_is_called_with_its_chunk(monkeypatch, n_envs):
    """The task step and the simulation's step and advance pass range_chunk to threads.call
    (a spy on the call, which runs the serial build)."""
    chunks = []

    def spy(threaded, serial, *args, chunk):
        chunks.append(chunk)
        return serial(*args)

    monkeypatch.setattr(threads, "call", spy)
    batch = TransportBatch(scenarios.make("ring", n_agents=4), n_envs=n_envs)
    batch.step(np.zeros((n_envs, 4, 3)))
    sim = batch.sim
    sim.step(np.zeros((n_envs, 4, 3)))
    kernel.advance(sim.state_arrays(), np.zeros((n_envs, 4, 3)), sim.physics_arguments())
    assert chunks == [kernel.range_chunk(n_envs, 4)] * 3


def test_a_loop_cut_into_single_ranges_steps_as_the_serial_build(monkeypatch):
    """Threads balancing pieces of one range of kernel.CHUNK environments (threads.call's
    chunk) give the serial build's results bit for bit."""
    B = max(3 * kernel.CHUNK, kernel.PARALLEL_MIN_AGENTS // 4) + 5  # the last range partial
    assert kernel.use_threads(B, 4)
    batches = [TransportBatch(scenarios.make("ring", n_agents=4), n_envs=B) for _ in range(2)]
    for b in batches:
        b.reset(11)
    actions = np.random.default_rng(2).uniform(-1.0, 1.0, (5, B, 4, 3))
    monkeypatch.setattr(kernel, "SHARED_FROM", 0)
    monkeypatch.setattr(kernel, "SHARE_RANGES", 1)
    pieces = [batches[0].step(a) for a in actions]
    with monkeypatch.context() as m:
        m.setattr(kernel, "use_threads", lambda *_: False)
        serial = [batches[1].step(a) for a in actions]
    for p, s in zip(pieces, serial, strict=True):
        np.testing.assert_array_equal(p.obs, s.obs)
        np.testing.assert_array_equal(p.reward, s.reward)
    np.testing.assert_array_equal(batches[0].sim.q, batches[1].sim.q)
