"""TransportConfig and scenarios.make validation: every bad value is a ValueError naming its
field; per-agent broadcasting; frozen configs; the sub-step bound on explicit `substeps`."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calt_env import scenarios
from calt_env.config import TransportConfig


def _raises_naming(field: str, fn, *args, **kwargs) -> ValueError:
    """Call fn and check it raises ValueError whose message names `field`."""
    with pytest.raises(ValueError) as info:
        fn(*args, **kwargs)
    assert field in str(info.value), f"message does not name {field!r}: {info.value}"
    return info.value


# --- n_agents ----------------------------------------------------------------------------
@pytest.mark.parametrize("n", [0, -1, -5, 1.5, "2", None, True])
def test_n_agents_must_be_positive_integer(n):
    _raises_naming("n_agents", TransportConfig, n_agents=n)


def test_n_agents_one_is_accepted_with_matching_per_agent_fields():
    cfg = TransportConfig(
        n_agents=1,
        joint_axes=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
        link_vectors=((0.0, 0.0, -0.2), (0.0, 0.2, 0.0)),
        initial_q=(0.0, 0.0, 0.7, 0.0, 0.0, -0.1, 0.0, 0.0),
        squeeze_setpoints=(0.0, 0.0),
    )
    assert cfg.n_agents == 1
    assert len(cfg.stiffness) == 1 and len(cfg.agent_mass) == 1


def test_n_agents_mismatch_with_per_agent_table_is_rejected():
    # The default per-agent tables (initial_q, ...) have two rows: 3 agents cannot use them.
    with pytest.raises(ValueError):
        TransportConfig(n_agents=3)


# --- payload mass -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "mass",
    [0.0, -0.5, (0.0, 1.0), (-1.0, 2.0), (2.0, 0.2), (1.0, 0.5), float("nan"), float("inf")],
)
def test_payload_mass_rejected(mass):
    _raises_naming("payload_mass", TransportConfig, payload_mass=mass)


def test_payload_mass_range_low_above_high_via_make():
    _raises_naming("payload_mass", scenarios.make, "paper-5.1", payload_mass=(2.0, 0.2))


def test_payload_mass_scalar_and_range_accepted():
    assert TransportConfig(payload_mass=0.7).payload_mass_range == (0.7, 0.7)
    assert TransportConfig(payload_mass=(0.2, 2.0)).payload_mass_range == (0.2, 2.0)


# --- stiffness, agent mass, dt --------------------------------------------------------------
@pytest.mark.parametrize("k", [0.0, -100.0, (100.0, 0.0), (-1.0, 100.0)])
def test_stiffness_must_be_positive(k):
    _raises_naming("stiffness", TransportConfig, stiffness=k)


@pytest.mark.parametrize("m", [0.0, -6.0, (6.0, 0.0), (-1.0, 6.0)])
def test_agent_mass_must_be_positive(m):
    _raises_naming("agent_mass", TransportConfig, agent_mass=m)


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf")])
def test_dt_must_be_positive(dt):
    _raises_naming("dt", TransportConfig, dt=dt)


def test_dt_via_make_and_replace():
    _raises_naming("dt", scenarios.make, "paper-5.2", dt=-1.0)
    _raises_naming("dt", TransportConfig().replace, dt=0.0)


@pytest.mark.parametrize("field", ["stiffness", "agent_mass"])
def test_per_agent_wrong_length_rejected(field):
    _raises_naming(field, TransportConfig, **{field: (1.0, 2.0, 3.0)})


# --- squeeze setpoints (16) -----------------------------------------------------------------
@pytest.mark.parametrize(
    "setpoints",
    [
        ((0.0, 2.0), (0.0, 2.0)),  # y sums to 4
        ((1.0, 2.0), (0.0, -2.0)),  # x sums to 1
        ((0.5, 0.0), (0.5, 0.0)),  # x sums to 1
        ((0.0, 1e-3), (0.0, 0.0)),  # small but clearly non-zero
    ],
)
def test_squeeze_setpoints_must_sum_to_zero(setpoints):
    _raises_naming("squeeze_setpoints", TransportConfig, squeeze_setpoints=setpoints)


def test_squeeze_setpoints_balanced_accepted():
    cfg = TransportConfig(squeeze_setpoints=((1.5, -3.0), (-1.5, 3.0)))
    assert np.allclose(np.sum(cfg.squeeze_setpoints, axis=0), 0.0)


def test_squeeze_setpoints_ring_must_sum_to_zero():
    sp = np.zeros((4, 2))
    sp[0, 0] = 1.0
    _raises_naming("squeeze_setpoints", scenarios.make, "ring", n_agents=4, squeeze_setpoints=sp)


# --- unknown keywords and names ---------------------------------------------------------------
def test_unknown_keyword_via_make():
    err = _raises_naming("bogus", scenarios.make, "paper-5.1", bogus=1)
    assert "unknown" in str(err).lower()


@pytest.mark.parametrize("name", ["paper-5.2", "ring", "randomized"])
def test_unknown_keyword_via_make_every_scenario(name):
    _raises_naming("bogus", scenarios.make, name, bogus=1)


def test_unknown_keyword_via_replace():
    _raises_naming("bogus", TransportConfig().replace, bogus=1)
    _raises_naming("not_a_field", scenarios.make("ring").replace, not_a_field=2.0)


def test_unknown_scenario_name():
    err = _raises_naming("scenario", scenarios.make, "paper-9.9")
    assert "paper-9.9" in str(err)


@pytest.mark.parametrize("model", ["quadratic", "", "Linear"])
def test_unknown_contact_model(model):
    _raises_naming("contact_model", TransportConfig, contact_model=model)


@pytest.mark.parametrize("mode", ["torque", "", "Velocity"])
def test_unknown_action_mode(mode):
    _raises_naming("action_mode", TransportConfig, action_mode=mode)


@pytest.mark.parametrize(
    "coords",
    [(0, 1), (0, 1, 5, 6), (0, 0, 5), (0, 1, 8), (-1, 1, 5), (0, 1, "x"), (0, 1, 5.5), 5],
)
def test_bad_inverse_coordinates(coords):
    _raises_naming("inverse_coordinates", TransportConfig, inverse_coordinates=coords)


def test_good_inverse_coordinates_accepted():
    assert TransportConfig(inverse_coordinates=(0, 1, 5)).inverse_coordinates == (0, 1, 5)
    assert TransportConfig(inverse_coordinates=[1, 0, 5]).inverse_coordinates == (1, 0, 5)


# --- explicit substeps versus the derived bound ---------------------------------------------
def test_stiff_spring_with_one_substep_raises():
    _raises_naming("substeps", TransportConfig, stiffness=2.5e5, substeps=1)
    _raises_naming("substeps", scenarios.make, "paper-5.1", stiffness=2.5e5, substeps=1)


@pytest.mark.parametrize("action_mode", ["velocity", "force"])
@pytest.mark.parametrize("contact_model, stiffness", [("linear", 2.5e5), ("stiffening", 1e7)])
def test_substeps_bound_is_sharp(action_mode, contact_model, stiffness):
    base = {"action_mode": action_mode, "contact_model": contact_model, "stiffness": stiffness}
    derived = TransportConfig(**base).n_substeps
    assert derived > 1  # this stiffness does need sub-stepping at dt = 0.01 s
    _raises_naming("substeps", TransportConfig, substeps=derived - 1, **base)
    for n in (derived, derived + 1, 3 * derived):
        cfg = TransportConfig(substeps=n, **base)
        assert cfg.n_substeps == n


def test_substeps_bound_grows_with_stiffness_and_dt():
    soft = TransportConfig(stiffness=100.0).n_substeps
    stiff = TransportConfig(stiffness=2.5e5).n_substeps
    assert stiff > soft
    assert TransportConfig(stiffness=2.5e5, dt=0.04).n_substeps > stiff


def test_substeps_bound_uses_lightest_payload():
    heavy = TransportConfig(stiffness=2.5e5, payload_mass=2.0).n_substeps
    ranged = TransportConfig(stiffness=2.5e5, payload_mass=(0.2, 2.0)).n_substeps
    assert ranged == TransportConfig(stiffness=2.5e5, payload_mass=0.2).n_substeps
    assert ranged > heavy


@pytest.mark.parametrize("n", [0, -1, 2.5, "4"])
def test_substeps_must_be_positive_integer(n):
    _raises_naming("substeps", TransportConfig, substeps=n)


def test_the_substep_count_is_resolved_once_and_is_not_a_field(monkeypatch):
    """config.py resolves the count on construction and keeps it: n_substeps reads it, and
    fields(), asdict() (train.provenance's env fingerprint hashes them) and == are those
    of the fields alone."""
    import pickle

    from calt_env import config as config_module

    calls = []
    resolve = config_module.resolve_substeps
    monkeypatch.setattr(
        config_module, "resolve_substeps", lambda *a: calls.append(a) or resolve(*a)
    )
    cfg = TransportConfig(stiffness=2.5e5)
    assert len(calls) == 1 and calls[0][1] is None  # the config's own `substeps`
    assert [cfg.n_substeps for _ in range(3)] == [resolve(cfg.substep_inputs, None)] * 3
    assert len(calls) == 1
    assert "n_substeps" not in {f.name for f in dataclasses.fields(TransportConfig)}
    assert not any("substeps" in k and k != "substeps" for k in dataclasses.asdict(cfg))
    clone = pickle.loads(pickle.dumps(cfg))
    assert clone == cfg and clone.n_substeps == cfg.n_substeps
    assert cfg.replace(dt=0.04).n_substeps > cfg.n_substeps  # a replace resolves anew


# --- paper scenarios take exactly two agents; the ring takes 2 to 16 -----------------------
@pytest.mark.parametrize("name", ["paper-5.1", "paper-5.2"])
@pytest.mark.parametrize("n", [1, 3, 4])
def test_paper_scenarios_reject_other_agent_counts(name, n):
    _raises_naming("n_agents", scenarios.make, name, n_agents=n)


@pytest.mark.parametrize("n", [0, 1, 17, 32, -2, 2.5, "4"])
def test_ring_rejects_agent_count_outside_2_to_16(n):
    _raises_naming("n_agents", scenarios.make, "ring", n_agents=n)


@pytest.mark.parametrize("n", [2, 16, np.int64(5)])
def test_ring_accepts_agent_counts_2_to_16(n):
    assert scenarios.make("ring", n_agents=n).n_agents == int(n)


# --- broadcast and immutability -------------------------------------------------------------
def test_scalar_per_agent_fields_broadcast():
    cfg = TransportConfig(stiffness=50.0, agent_mass=3.0)
    assert cfg.stiffness == (50.0, 50.0)
    assert cfg.agent_mass == (3.0, 3.0)
    ring = scenarios.make("ring", n_agents=5, stiffness=80.0, agent_mass=4.5)
    assert ring.stiffness == (80.0,) * 5
    assert ring.agent_mass == (4.5,) * 5


def test_per_agent_sequences_kept_in_order():
    cfg = TransportConfig(stiffness=(90.0, 110.0), agent_mass=[5.0, 7.0])
    assert cfg.stiffness == (90.0, 110.0)
    assert cfg.agent_mass == (5.0, 7.0)


def test_per_agent_tables_broadcast():
    one_arm = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0))
    cfg = TransportConfig(joint_axes=one_arm)
    assert np.asarray(cfg.joint_axes).shape == (2, 2, 3)
    assert np.allclose(np.asarray(cfg.joint_axes), np.asarray(one_arm)[None])


def test_config_is_frozen():
    cfg = scenarios.make("paper-5.1")
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_agents = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.payload_mass = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.desired_velocity.speed = 5.0


def test_config_is_hashable_and_replace_copies():
    cfg = scenarios.make("paper-5.1")
    hash(cfg)
    other = cfg.replace(payload_mass=0.8)
    assert other.payload_mass == 0.8
    assert cfg.payload_mass == 0.5
    assert other is not cfg


def test_make_passes_config_through_with_overrides():
    cfg = scenarios.make("paper-5.1")
    out = scenarios.make(cfg, dt=0.02)
    assert out.dt == 0.02 and cfg.dt != 0.02
    _raises_naming("bogus", scenarios.make, cfg, bogus=1)


@pytest.mark.parametrize("name", ["singular_threshold", "max_damping"])
def test_damping_scales_must_not_underflow_when_squared(name):
    """Squared in the damped gain: a value whose square underflows to 0 is refused, with the
    field and its bound named; the bound itself is accepted."""
    from calt_env.config import MIN_DAMPING_SCALE

    with pytest.raises(ValueError, match=f"{name}: must be a finite number >= 1e-150"):
        TransportConfig(**{name: 1e-160})
    # force mode: no kinematic rate, so the sub-step count does not refuse a tiny damping
    config = TransportConfig(action_mode="force", **{name: MIN_DAMPING_SCALE})
    assert getattr(config, name) == MIN_DAMPING_SCALE
    assert MIN_DAMPING_SCALE**2 > 0.0
