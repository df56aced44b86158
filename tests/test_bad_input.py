"""Bad input, beyond actions: every rejected value raises ValueError naming its field, numpy
scalars pass wherever Python numbers do, and the sub-step count is capped."""

from __future__ import annotations

import re

import numpy as np
import pytest

import calt_env
from calt_env import TransportConfig
from calt_env.baselines import ZeroPolicy
from calt_env.envs.gym import TransportGymEnv, TransportVectorEnv
from calt_env.evaluation import rollout
from calt_env.physics.integration import MAX_SUBSTEPS
from calt_env.schedules import VelocitySchedule
from calt_env.task import NON_FINITE, OBS_LIMIT, REASONS


def _rejects(field: str, **kw) -> str:
    with pytest.raises(ValueError, match=rf"^{re.escape(field)}\b") as exc:
        TransportConfig(**kw)
    return str(exc.value)


# --- wrong types ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "field, value",
    [
        ("payload_mass", "0.5"),
        ("payload_mass", True),
        ("payload_mass", None),
        ("payload_mass", 1 + 2j),
        ("agent_mass", "6"),
        ("stiffness", ["100", "100"]),
        ("stiffness", [[1.0], 2.0]),  # ragged
        ("initial_q", "x"),
        ("dt", "0.01"),
        ("dt", np.complex128(0.01)),
        ("v_max", True),
        ("gravity", "9.81"),
        ("max_steps", True),
        ("max_steps", 2.0),
        ("max_steps", "200"),
        ("substeps", True),
        ("n_agents", True),
        ("failure_agent", True),
        ("failure_time", "1"),
        ("failure_time", np.nan),
        ("observe_time", "yes"),
        ("observe_time", 1),
        ("observe_configuration", None),
        ("observe_attitude", "yes"),
        ("observe_velocity_error_integral", np.float64(1.0)),
        ("contact_model", ["linear"]),
        ("contact_model", {"linear": 1}),
        ("action_mode", ["velocity"]),
        ("inverse_coordinates", (0, 1, True)),
        ("inverse_coordinates", ("0", "1", "2")),
        ("stiffness_scale_range", "1"),
        ("desired_velocity", None),
        ("desired_velocity", 5),
    ],
)
def test_wrong_type_rejected_naming_the_field(field, value):
    _rejects(field, **{field: value})


@pytest.mark.parametrize(
    "schedule, field",
    [
        ({"speed": "x"}, "desired_velocity.speed"),
        ({"speed": None}, "desired_velocity.speed"),
        ({"turn_start": [1.0]}, "desired_velocity.turn_start"),
        ({"segment_duration": 0}, "desired_velocity.segment_duration"),
        ({"kind": ["constant"]}, "desired_velocity.kind"),
        ({"velocity": ("a", 0, 0)}, "desired_velocity.velocity"),
        ({"velocity": (0.0, 0.0)}, "desired_velocity.velocity"),
        ({"nope": 1}, "desired_velocity"),
    ],
)
def test_bad_schedule_fields_rejected_naming_the_field(schedule, field):
    _rejects(field, desired_velocity=schedule)


def test_random_segments_per_episode_are_capped():
    schedule = VelocitySchedule("random-piecewise", segment_duration=1e-9)
    message = _rejects("desired_velocity.segment_duration", desired_velocity=schedule)
    assert "max_steps <=" in message


def test_numpy_scalars_accepted_where_python_numbers_are():
    cfg = TransportConfig(
        n_agents=np.int64(2),
        payload_mass=np.float32(0.5),
        dt=np.float64(0.01),
        max_steps=np.int32(50),
        substeps=np.int16(4),
        failure_agent=np.int64(1),
        failure_time=np.float32(1.0),
        v_max=np.float32(1.0),
        observe_time=np.bool_(True),
        termination_penalty=np.float16(10.0),
    )
    assert type(cfg.failure_time) is float and cfg.failure_time == 1.0
    assert type(cfg.max_steps) is int and type(cfg.observe_time) is bool
    assert type(cfg.dt) is float and type(cfg.n_agents) is int
    hash(cfg)  # stored as plain Python values


@pytest.mark.parametrize("n", [True, 2.5, 0, "2"])
def test_counts_rejected_in_every_front_end(n):
    with pytest.raises(ValueError, match="n_envs"):
        rollout(ZeroPolicy(), "paper-5.1", n_envs=n)
    with pytest.raises(ValueError, match="num_envs"):
        TransportVectorEnv(num_envs=n)


def test_a_vector_env_whose_init_raised_closes_quietly():
    """Gymnasium's VectorEnv.__del__ closes the half-built instance a bad num_envs left: it
    has no renderer yet, and closing it must not raise (an unraisable AttributeError)."""
    half_built = TransportVectorEnv.__new__(TransportVectorEnv)
    half_built.close_extras()


# --- the sub-step cap ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "overrides, drivers",
    [
        ({"v_max": 1e12}, ["v_max", "max_damping", "dt"]),
        ({"v_max": 1e30}, ["v_max", "max_damping", "dt"]),
        ({"max_damping": 1e-12}, ["v_max", "max_damping", "dt"]),
        ({"max_damping": 1e-3}, ["v_max", "max_damping", "dt"]),
        ({"payload_mass": 1e-300}, ["stiffness", "payload_mass", "dt"]),
        ({"stiffness": 1e150}, ["stiffness", "payload_mass", "dt"]),
        ({"stiffness": 1e308, "stiffness_scale_range": (1.0, 10.0)}, ["stiffness", "dt"]),
        ({"stiffness": 1e9, "action_mode": "force"}, ["stiffness", "agent_mass", "dt"]),
        ({"contact_model": "stiffening", "stiffness": 1e12}, ["max_deformation", "stiffness"]),
    ],
)
def test_substeps_beyond_the_cap_are_refused_naming_the_drivers(overrides, drivers):
    message = _rejects("substeps", **overrides)
    assert f"MAX_SUBSTEPS = {MAX_SUBSTEPS}" in message
    for name in drivers:
        assert name in message


def test_the_value_the_cap_message_asks_for_is_accepted():
    message = _rejects("substeps", max_damping=1e-3)
    needed = float(re.search(r"max_damping >= ([0-9.e+-]+)", message).group(1))
    cfg = TransportConfig(max_damping=needed * 1.01)
    assert cfg.n_substeps <= MAX_SUBSTEPS
    message = _rejects("substeps", v_max=1e12)
    v_max = float(re.search(r"v_max <= ([0-9.e+-]+)", message).group(1))
    assert TransportConfig(v_max=v_max * 0.99).n_substeps <= MAX_SUBSTEPS
    _rejects("substeps", substeps=MAX_SUBSTEPS + 1)


# --- runtime -------------------------------------------------------------------------------
def test_state_saturates_at_the_bound_beyond_float32():
    env = calt_env.parallel_env("paper-5.1")
    env.reset(seed=0)
    env.sim.payload_velocity[0] = (1e300, -1e300, 5e38)
    env.sim.payload_position[0, 0] = np.nan
    state = env.state()
    np.testing.assert_array_equal(state[3:6], [OBS_LIMIT, -OBS_LIMIT, OBS_LIMIT])
    assert state[0] == 0.0
    assert env.state_space.contains(state)


def test_nan_in_infos_only_on_the_non_finite_step():
    """infos report the raw state (documented): NaN appears, with the non_finite code."""
    env = calt_env.parallel_env("paper-5.1")
    env.reset(seed=0)
    env.sim.payload_velocity[0, 0] = np.nan
    _, _, terms, _, infos = env.step({a: np.zeros(3, np.float32) for a in env.possible_agents})
    info = infos["am_0"]
    assert info["termination_code"] == NON_FINITE and all(terms.values())
    assert env.termination_reasons[info["termination_code"]] == "non_finite"
    assert np.isnan(info["payload_velocity"]).any()


def test_every_info_value_is_numeric():
    env = calt_env.parallel_env("ring", n_agents=3)
    _, infos = env.reset(seed=0)
    for _ in range(3):
        for info in infos.values():
            for key, value in info.items():
                assert np.asarray(value).dtype.kind in "iuf", key
        *_, infos = env.step({a: np.zeros(3, np.float32) for a in env.possible_agents})
    assert REASONS is env.termination_reasons is calt_env.REASONS


def test_vector_env_list_of_seeds_seeds_each_environment():
    seeds = [5, 9, 5]
    vec = TransportVectorEnv(num_envs=3, scenario="randomized")
    obs, _ = vec.reset(seed=seeds)
    for b, s in enumerate(seeds):
        single, _ = TransportGymEnv("randomized").reset(seed=s)
        np.testing.assert_array_equal(obs[b], single)
        np.testing.assert_array_equal(
            vec.batch.sim.params.payload_mass[b],
            _single_mass("randomized", s),
        )
    assert not np.array_equal(obs[0], obs[1])
    again, _ = vec.reset(seed=seeds)
    np.testing.assert_array_equal(obs, again)
    with pytest.raises(ValueError, match="one per environment"):
        vec.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2, -3])


def _single_mass(scenario: str, seed: int) -> float:
    env = TransportGymEnv(scenario)
    env.reset(seed=seed)
    return env.batch.sim.params.payload_mass[0]


@pytest.mark.parametrize("seed", ["0", 1.5, True, -1])
def test_bad_seeds_and_durations_name_the_argument(seed):
    env = calt_env.parallel_env("paper-5.1")
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seed)
    with pytest.raises(ValueError, match="duration"):
        rollout(ZeroPolicy(), "paper-5.1", duration=str(seed))
