"""The fused task step (calt_env/task_kernel.py) against its numpy oracle in tests/reference.py.

TransportBatch.step runs physics, observation, reward and termination in one kernel call.
The oracle runs the same step as separate parts: TransportSim.step for the physics, then the
numpy observation, termination and reward of tests/reference.py, with the same noise sample.
"""

from __future__ import annotations

import numpy as np
import pytest

from calt_env import scenarios, task, task_kernel
from calt_env.batch import TransportBatch
from calt_env.physics import kernel
from tests.reference import task_observe, task_reward, task_termination

CASES = {
    "paper-5.1": {},
    "ring-limits": dict(scenario="ring", n_agents=3, max_deformation=0.06, min_separation=0.5),
    "ring-roll": dict(scenario="ring", n_agents=3, max_roll=0.2),
    "noisy-observe-all": dict(
        scenario="randomized",
        force_noise=0.3,
        observe_configuration=True,
        observe_attitude=True,
        observe_time=True,
        observe_velocity_error_integral=True,
        max_steps=7,
    ),
    "force-failure": dict(
        scenario="paper-5.1", action_mode="force", failure_agent=1, failure_time=0.05
    ),
    # another compile-time layout than (0, 1, 5)'s: the angle first, positions z then x (the
    # fused kernel is compiled for it, the oracle's TransportSim.step reads it at run time)
    "ring-pitch-layout": dict(scenario="ring", n_agents=3, inverse_coordinates=(4, 2, 0)),
}


def _pair(case: dict, B: int):
    case = dict(case)
    config = scenarios.make(case.pop("scenario", "paper-5.1"), **case)
    fused, oracle = TransportBatch(config, B), TransportBatch(config, B)
    fused.reset(seed=3)
    oracle.reset(seed=3)
    return config, fused, oracle


def _oracle_step(config, batch: TransportBatch, action: np.ndarray):
    """One step the slow way, drawing the same noise sample from the same Generator."""
    sim = batch.sim
    clipped = np.clip(action, -1.0, 1.0)
    sim.step(clipped * config.action_scale)
    noise = batch.task.force_noise(batch.rng, clipped.shape)
    obs = task_observe(config, sim, noise)
    reason = task_termination(config, sim)
    terminated = (reason > 0) & (reason != task.MAX_STEPS)
    return obs, task_reward(config, sim, clipped, terminated), reason


# The serial build (1, 6 environments) and the threaded one: two ranges, the second partial,
# with the threshold lowered so that they launch threads
@pytest.mark.parametrize("B", [1, 6, "threaded"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_fused_step_matches_the_numpy_task(name, B, monkeypatch):
    if B == "threaded":
        B = kernel.CHUNK + 5
        monkeypatch.setattr(kernel, "PARALLEL_MIN_AGENTS", 1)
        assert kernel.use_threads(B, 1)
    config, fused, oracle = _pair(CASES[name], B)
    rng = np.random.default_rng(11)
    reasons = set()
    for k in range(25):
        action = rng.uniform(-2.0, 2.0, (B, config.n_agents, 3))  # half of it clipped
        if k == 12:  # a non-finite state in the last environment, in both copies
            fused.sim.payload_velocity[-1] = np.nan
            oracle.sim.payload_velocity[-1] = np.nan
        out = fused.step(action)
        obs, reward, reason = _oracle_step(config, oracle, action)
        np.testing.assert_array_equal(out.reason, reason)
        np.testing.assert_array_equal(out.terminated, (reason > 0) & (reason != task.MAX_STEPS))
        np.testing.assert_array_equal(out.truncated, reason == task.MAX_STEPS)
        np.testing.assert_array_equal(out.obs, obs)
        np.testing.assert_allclose(out.reward, reward, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(out.action, np.clip(action, -1.0, 1.0))
        for a, b in zip(fused.sim.state_arrays(), oracle.sim.state_arrays()):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(
            fused.sim.velocity_error_integral, oracle.sim.velocity_error_integral
        )
        reasons.update(int(r) for r in reason)
    assert task.NON_FINITE in reasons  # the injected NaN was caught
    expected = {"ring-limits": {task.DEFORMATION, task.COLLISION}, "ring-roll": {task.ROLL}}
    assert expected.get(name, set()) <= reasons, reasons  # the tight limits were hit


def _everything(batch: TransportBatch) -> list:
    """What a step could change or draw: the simulation's arrays, the Generator's state."""
    sim = batch.sim
    arrays = [*sim.state_arrays(), *sim.derived_arrays(), sim.velocity_error_integral,
              sim.attached, sim.time, sim.steps, sim.params.stiffness, sim.path_counts]  # fmt: skip
    return [a.copy() for a in arrays] + [repr(batch.rng.bit_generator.state)]


@pytest.mark.parametrize(
    "case",
    [{}, CASES["noisy-observe-all"], dict(CASES["force-failure"], failure_time=0.0)],
    ids=["kernel-refuses", "noise-checked-first", "failure-checked-first"],
)
@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_non_finite_action_changes_and_draws_nothing(case, bad):
    """Refused before anything changes or draws: by the kernel itself where nothing comes
    before it, by the batch first where the step would draw noise or let an agent go."""
    config, fused, _ = _pair(case, 3)
    before = _everything(fused)
    action = np.zeros((3, config.n_agents, 3))
    action[2, 1, 0] = bad
    with pytest.raises(ValueError, match="action: contains NaN or inf"):
        fused.step(action)
    for a, b in zip(before, _everything(fused)):
        np.testing.assert_array_equal(a, b)
    assert fused.sim.steps.tolist() == [0, 0, 0]
    out = fused.step(np.zeros_like(action))  # and the batch steps on as if nothing happened
    assert fused.sim.steps.tolist() == [1, 1, 1] and np.isfinite(out.obs).all()


def test_the_kernel_refuses_a_non_finite_action_itself():
    """task_kernel.step returns REFUSED, having written nothing, when called without a check."""
    config, fused, _ = _pair({}, 2)
    action = np.zeros((2, config.n_agents, 3))
    action[0, 0, 2] = np.nan
    before = _everything(fused)
    sim, B, N = fused.sim, 2, config.n_agents
    obs = np.full((B, N, fused.spec.obs_dim), 7.0, np.float32)
    reward, reason, clipped = np.full((B, N), 7.0), np.full(B, 7), np.full((B, N, 3), 7.0)
    extra = (sim.velocity_error_integral, sim.attached_bytes, sim.desired_velocity_buffer(),
             sim.next_desired_velocity(), sim.time, sim.steps, np.zeros((1, 1, 3)),
             config.dt, config.max_steps)  # fmt: skip
    code = task_kernel.step(
        action, config.action_scale, clipped, np.zeros((B, N, 3)), sim.physics_arguments(),
        sim.state_arrays(), sim.derived_arrays(), extra, fused.task.kernel_arguments,
        (obs, reward, reason, np.full(B * N, 7.0, np.float32), fused.episode_return),
        sim.layout_code,
    )  # fmt: skip
    assert code == task_kernel.REFUSED
    assert (obs == 7.0).all() and (reward == 7.0).all() and (reason == 7).all()
    assert (clipped == 7.0).all()
    for a, b in zip(before, _everything(fused)):
        np.testing.assert_array_equal(a, b)


def test_observations_saturate_and_zero_non_finite_entries():
    config, fused, _ = _pair({"observe_configuration": True}, 1)
    layout = fused.spec.obs_layout
    fused.sim.q[0, 0, 0] = 5e7  # beyond OBS_LIMIT
    fused.sim.q[0, 0, 1] = -1e39  # beyond float32's range: saturates too, never reads inf
    fused.sim.q[0, 1, 0] = np.nan
    obs = fused.task.observe(fused.sim, fused.rng)
    q_slice = layout["configuration"]
    assert obs[0, 0, q_slice][0] == np.float32(task.OBS_LIMIT)
    assert obs[0, 0, q_slice][1] == -np.float32(task.OBS_LIMIT)
    assert obs[0, 1, q_slice][0] == 0.0
    assert np.isfinite(obs).all()


@pytest.mark.parametrize("B", [1, 6])
def test_a_released_agent_is_never_torn(B):
    """A deformation over the limit tears the payload only where the agent still holds it."""
    config, fused, oracle = _pair({"max_deformation": 0.3}, B)
    for batch in (fused, oracle):
        batch.sim.attached[:, 0] = False
        batch.sim.params.stiffness[:, 0] = 0.0
        batch.sim.attached[1::2, 0] = True  # odd environments: still holding, so torn
        batch.sim.q[:, 0, 0] += 0.5  # agent 0's end-effector 0.5 m away from its grip point
    out = fused.step(np.zeros((B, config.n_agents, 3)))
    _, _, reason = _oracle_step(config, oracle, np.zeros((B, config.n_agents, 3)))
    expected = np.where(np.arange(B) % 2 == 1, task.DEFORMATION, 0)
    np.testing.assert_array_equal(out.reason, expected)
    np.testing.assert_array_equal(reason, expected)
    np.testing.assert_array_equal(out.terminated, expected > 0)


def test_desired_velocity_is_read_only():
    """The constant schedule's v_d is one array for the whole run: users get a read-only view."""
    _, fused, _ = _pair({}, 2)
    v_d = fused.sim.desired_velocity()
    with pytest.raises(ValueError, match="read-only"):
        v_d += 1.0
    fused.step(np.zeros((2, 2, 3)))
    np.testing.assert_array_equal(fused.sim.desired_velocity(), [[0.2, 0.0, 0.0]] * 2)


@pytest.mark.parametrize("B", [1, 6])
def test_autoreset_observes_only_the_reset_environments(B):
    """autoreset: fresh observations (with their own noise draw) where an episode ended, the
    step's own observations, untouched, everywhere else."""
    case = dict(CASES["noisy-observe-all"], max_steps=3)
    config, fused, oracle = _pair(case, B)
    rng = np.random.default_rng(5)
    for _ in range(2):  # steps 1, 2: nothing ends; step 3: every environment truncates
        action = rng.uniform(-0.2, 0.2, (B, config.n_agents, 3))
        fused.step(action)
        _oracle_step(config, oracle, action)
    fused.sim.steps[1::2] = 0  # the odd environments are not done at the next step
    oracle.sim.steps[1::2] = 0
    action = rng.uniform(-0.2, 0.2, (B, config.n_agents, 3))
    out = fused.step(action)
    step_obs, _, reason = _oracle_step(config, oracle, action)
    ended = out.truncated | out.terminated
    np.testing.assert_array_equal(ended, reason > 0)
    assert ended.any()
    obs = fused.autoreset(out, ended)
    oracle.sim.reset(oracle.rng, ended)
    rows = np.flatnonzero(ended)
    noise = np.zeros((B, config.n_agents, 3))
    noise[rows] = oracle.task.force_noise(oracle.rng, (rows.size, config.n_agents, 3))
    fresh = task_observe(config, oracle.sim, noise)
    np.testing.assert_array_equal(obs[ended], fresh[ended])
    np.testing.assert_array_equal(obs[~ended], step_obs[~ended])
    np.testing.assert_array_equal(out.obs, step_obs)  # the step's own array is not modified


def test_observing_some_rows_checks_its_arguments():
    _, fused, _ = _pair({}, 3)
    task_, sim = fused.task, fused.sim
    with pytest.raises(ValueError, match="out"):
        task_.observe(sim, fused.rng, rows=[0])
    out = np.zeros((3, 2, fused.spec.obs_dim), np.float32)
    with pytest.raises(ValueError, match="rows"):
        task_.observe(sim, fused.rng, rows=[3], out=out)
    task_.observe(sim, fused.rng, rows=[1], out=out)
    assert not out[0].any() and out[1].any() and not out[2].any()


@pytest.mark.parametrize("size", [1, 7, 4096 + 3])
def test_all_finite_agrees_with_numpy_on_every_kind_of_float(size):
    """task_kernel.all_finite reads the exponent bits: every non-finite value, whatever its
    sign or payload, and no finite one (the largest, the subnormals, the zeros) must trip it,
    at every position (the start, the vectorized body, the tail)."""
    from calt_env.task_kernel import all_finite

    payload_nan = np.array([0x7FF0000000000001], np.int64).view(np.float64)[0]  # signalling
    specials = [np.nan, -np.nan, np.inf, -np.inf, payload_nan]
    finite = [0.0, -0.0, 5e-324, -5e-324, np.finfo(float).max, -np.finfo(float).max, 1.0]
    for position in sorted({0, size // 2, size - 1}):
        for value in specials + finite:
            arr = np.random.default_rng(size).uniform(-1e3, 1e3, (size, 1, 1))
            arr.ravel()[position] = value
            assert all_finite(arr) == bool(np.isfinite(arr).all()), (value, position)


def test_all_finite_on_other_dtypes_and_layouts():
    """Other dtypes and layouts take numpy's path: a float32 infinity (exponent bits
    0x7F8..., finite if read as int64) and a non-finite entry of a strided view count."""
    from calt_env.task_kernel import all_finite

    single = np.ones((4, 3), np.float32)
    assert all_finite(single)
    single[2, 1] = np.inf
    assert not all_finite(single)
    strided = np.ones((6, 4))[:, ::2]
    assert all_finite(strided)
    strided[3, 1] = np.nan
    assert not all_finite(strided)


def test_layout_codes_decode_to_the_runtime_layout():
    """kernel.layout_code packs every choice of two positions and one angle into the code
    the step kernel is compiled for, and _layout_of decodes it to what _layout reads from
    the coordinates at run time; other coordinates, and every one in force mode, get
    RUNTIME_LAYOUT."""
    from itertools import permutations

    from numba import njit

    @njit
    def both(code, coords):
        return kernel._layout_of(code, coords), kernel._layout(coords)

    assert kernel.layout_code((0, 1, 5), force_level=False) == 0 + 3 * 1 + 9 * 5
    codes = set()
    for coords in permutations(range(8), 3):
        code = kernel.layout_code(coords, force_level=False)
        # in force mode no coordinates take the angle path, which the codes are for
        assert kernel.layout_code(coords, force_level=True) == kernel.RUNTIME_LAYOUT
        if kernel.closed_form_family(coords) != kernel.TWO_POSITIONS_ONE_ANGLE:
            assert code == kernel.RUNTIME_LAYOUT, coords
            continue
        decoded, runtime = both(code, np.array(coords, dtype=np.int64))
        assert decoded == runtime, coords
        codes.add(code)
    assert len(codes) == 6 * 5  # ordered position pairs x angles
