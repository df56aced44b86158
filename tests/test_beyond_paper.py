"""The paper's claims (PAPER.md Sec. 6) and beyond: unknown mass over a wide range, rings of
N agents, a stiffening contact, the force level, sensor noise, a failing agent, the printed
sign of (13), and the reproduction script. Each test checks a physical claim against the
paper's numbers or a law derived here, so each can fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calt_env import plots
from calt_env.baselines import AdaptiveController
from calt_env.baselines.paper import reproduce
from calt_env.evaluation import metrics, rollout

G = 9.81
M_PAPER = 0.5  # kg, Sec. 6
WEIGHT_PAPER = 4.905  # N, Sec. 6
SQUEEZE_PAPER = 2.0  # N, Sec. 6


def velocity_error(rec, env=0, k=slice(None)):
    """|x_i' - v_d| (T, N) of the agents and |x_c' - v_d| (T,) of the payload."""
    v_d = rec.desired_velocity[k, env]
    agents = np.linalg.norm(rec.agent_velocity[k, env] - v_d[:, None], axis=-1)
    payload = np.linalg.norm(rec.payload_velocity[k, env] - v_d, axis=-1)
    return agents, payload


def window(rec, start, stop=None):
    stop = rec.time[-1] + 1e-9 if stop is None else stop
    return (rec.time >= start - 1e-9) & (rec.time <= stop + 1e-9)


def assert_paper_claims(rec, v_d_final):
    """Sec. 6: velocities -> v_d (2 % of |v_d|), sum Mhat -> 0.5 kg (1 %), f_x -> 0 and
    f_y -> +/-2.0 N (0.02 N, 1 % of the squeeze), sum f_z -> 4.905 N (1 %), checked over the
    last 0.2 s so that a transient passing through the band does not count."""
    assert rec.termination_reason == [None]
    last = window(rec, rec.time[-1] - 0.2)
    np.testing.assert_allclose(rec.desired_velocity[-1, 0], v_d_final, atol=1e-12)
    speed = np.linalg.norm(v_d_final)
    agents, payload = velocity_error(rec, k=last)
    assert agents.max() < 0.02 * speed and payload.max() < 0.02 * speed
    total = rec.mass_estimates[last, 0].sum(axis=-1)
    assert np.abs(total - M_PAPER).max() < 0.01 * M_PAPER
    f = rec.contact_force[last, 0]  # (t, N, 3)
    assert np.abs(f[..., 0]).max() < 0.02
    assert np.abs(f[:, 0, 1] - SQUEEZE_PAPER).max() < 0.02
    assert np.abs(f[:, 1, 1] + SQUEEZE_PAPER).max() < 0.02
    assert np.abs(f[..., 2].sum(axis=-1) - WEIGHT_PAPER).max() < 0.01 * WEIGHT_PAPER


# --- the paper's claims -----------------------------------------------------------------------
def test_paper_5_1_claims():
    rec = rollout(AdaptiveController(), "paper-5.1", seed=0, duration=2.0)
    assert_paper_claims(rec, (0.2, 0.0, 0.0))


def test_paper_5_2_claims():
    rec = rollout(AdaptiveController(), "paper-5.2", seed=0, duration=6.0)
    assert_paper_claims(rec, (0.0, 2.0, 0.0))
    # the turn of v_d from x to y happened: at 1.9 s v_d = (2, 0, 0) and it was tracked
    k = int(round(1.9 / 0.01))
    np.testing.assert_allclose(rec.desired_velocity[k, 0], (2.0, 0.0, 0.0))
    assert np.linalg.norm(rec.payload_velocity[k, 0] - (2.0, 0.0, 0.0)) < 0.02 * 2.0


# --- unknown mass anywhere in 0.1-2.0 kg ------------------------------------------------------
@pytest.fixture(scope="module")
def wide_mass_record():
    """20 payloads drawn from 0.1-2.0 kg, 5 s, the (x, y, z) partial inverse."""
    return rollout(
        AdaptiveController(),
        "paper-5.1",
        seed=7,
        n_envs=20,
        duration=5.0,
        payload_mass=(0.1, 2.0),
        inverse_coordinates=(0, 1, 2),
    )


def test_unknown_mass_anywhere_in_range(wide_mass_record):
    rec = wide_mass_record
    assert rec.payload_mass.min() < 0.4 and rec.payload_mass.max() > 1.6  # range covered
    assert rec.termination_reason == [None] * 20
    err = np.abs(rec.mass_estimates[-1].sum(axis=-1) - rec.payload_mass) / rec.payload_mass
    assert np.all(err < 0.01), err
    weight = rec.contact_force[-1, :, :, 2].sum(axis=-1)
    np.testing.assert_allclose(weight, rec.payload_mass * G, rtol=0.01)
    v_err = np.linalg.norm(rec.payload_velocity[-1] - rec.desired_velocity[-1], axis=-1)
    assert np.all(v_err < 0.02 * 0.2)


def test_descent_invariant(wide_mass_record):
    """xi_z = -Mhat' / (gamma g) integrates to z_i(t) - z_i(0) = -(Mhat_i(t) - Mhat_i(0)) /
    (gamma_i g): each agent descends in proportion to the weight it takes up. With dt-step
    Euler on sampled velocities the two sides differ by the last sample, dt v_z(t) (at most
    dt v_max = 1 cm during the transient, ~0 once settled)."""
    rec = wide_mass_record
    gamma = np.array([0.6, 0.4])
    dz = rec.agent_position[..., 2] - rec.agent_position[0, :, :, 2]  # (T, B, N)
    predicted = -(rec.mass_estimates - rec.mass_estimates[0]) / (gamma * G)
    residual = dz - predicted
    assert np.abs(dz).max() > 0.1  # the heavy payloads make the agents descend > 10 cm
    assert np.abs(residual).max() <= 0.01 * 1.0 + 1e-6  # dt v_max
    assert np.abs(residual[window(rec, 2.0)]).max() < 1e-3  # within a mm once settled
    assert np.abs(residual - 0.01 * rec.agent_velocity[..., 2]).max() < 1e-4


def test_default_inverse_limits_heavy_payloads():
    """Documents a limit: with the paper's (x, y, roll) inverse the end-effector descends by
    rolling the body, and the Sec. 5 arm reaches only ~6 cm below q(0), where the roll hits
    the singularity at pi/4. By the descent invariant the estimate sum can then only grow
    by about (gamma_1 + gamma_2) g * 0.064 m ~ 0.63 kg from 0.2 kg: a 2 kg payload is not
    estimated."""
    rec = rollout(AdaptiveController(), "paper-5.1", seed=0, duration=3.0, payload_mass=2.0)
    total = rec.mass_estimates[-1, 0].sum()
    assert abs(total - 2.0) / 2.0 > 0.5  # does not converge
    assert total < 0.2 + 1.0 * G * 0.07
    roll = np.abs(rec.q[-1, 0, :, 5])
    np.testing.assert_allclose(roll, math.pi / 4, atol=0.01)
    descent = rec.agent_position[0, 0, :, 2] - rec.agent_position[:, 0, :, 2]
    assert 0.04 < descent.max() < 0.07
    assert rec.mass_estimates[-1, 0].sum() - rec.mass_estimates[-100, 0].sum() < 1e-3  # stuck


# --- rings of N agents ------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3, 4, 6, 8])
def test_ring_of_n_agents(n):
    rec = rollout(AdaptiveController(), "ring", n_agents=n, seed=0, duration=5.0)
    assert rec.termination_reason == [None]
    mass = rec.payload_mass[0]
    assert mass == pytest.approx(0.25 * n)
    last = window(rec, 4.5)
    total = rec.mass_estimates[last, 0].sum(axis=-1)
    assert np.abs(total - mass).max() < 0.01 * mass
    agents, payload = velocity_error(rec, k=last)
    assert payload.max() < 0.02 * 0.2 and agents.max() < 0.02 * 0.2
    assert abs(rec.contact_force[-1, 0, :, 2].sum() - mass * G) < 0.01 * mass * G


# --- nonlinear contact ------------------------------------------------------------------------
def test_stiffening_contact_converges():
    """f = b |z|^2 z with b = 1e4 N/m^3 (assumption (10) holds away from z = 0)."""
    rec = rollout(
        AdaptiveController(),
        "paper-5.1",
        seed=0,
        duration=4.0,
        contact_model="stiffening",
        stiffness=1e4,
    )
    assert rec.termination_reason == [None]
    last = window(rec, 3.5)
    total = rec.mass_estimates[last, 0].sum(axis=-1)
    assert np.abs(total - M_PAPER).max() < 0.01 * M_PAPER
    agents, payload = velocity_error(rec, k=last)
    assert payload.max() < 0.02 * 0.2
    f = rec.contact_force[-1, 0]
    np.testing.assert_allclose(f[:, 1], (SQUEEZE_PAPER, -SQUEEZE_PAPER), atol=0.02)
    # the deformation of a cubic spring: |z| = (|f| / b)^(1/3)
    z = np.linalg.norm(rec.deformation[-1, 0], axis=-1)
    np.testing.assert_allclose(z, (np.linalg.norm(f, axis=-1) / 1e4) ** (1 / 3), rtol=1e-6)


# --- the force level --------------------------------------------------------------------------
def payload_mode_decay_rate(gain, k=100.0, m=6.0, n=2, mass=M_PAPER):
    """Amplitude decay rate (1/s) of the payload's oscillation on the springs in force mode.

    The payload (M) rings at w = sqrt(N k / M) = 20 rad/s. At that frequency a 6 kg agent
    with damping Gamma moves at v = k X / |i m w + Gamma|, so the agents dissipate
    N Gamma k^2 X^2 / (2 (m^2 w^2 + Gamma^2)) of the mode's energy M w^2 X^2 / 2:
    sigma = Gamma k / (2 (m^2 w^2 + Gamma^2)), largest at Gamma = m w = 120 N s/m.
    """
    w2 = n * k / mass
    return gain * k / (2.0 * (m * m * w2 + gain * gain))


def test_force_level_small_gain_payload_mode_is_slow():
    """Documents why the force level needs a larger Gamma than 20: with Gamma = 20 the
    sum of estimates settles within 1 % in ~10 s, but the payload keeps ringing on the
    springs and its oscillation decays at sigma ~ 0.068 /s (predicted above), so reaching 2 %
    of |v_d| from the initial ~0.45 m/s swing takes ~70 s. Measured here: the decay rate of
    the payload's vertical-velocity envelope between 2-3 s and 11-12 s."""
    rec = rollout(
        AdaptiveController(gain=20.0), "paper-5.1", seed=0, duration=12.0, action_mode="force"
    )
    assert rec.termination_reason == [None]
    total = rec.mass_estimates[window(rec, 11.0), 0].sum(axis=-1)
    assert np.abs(total - M_PAPER).max() < 0.01 * M_PAPER
    e_z = np.abs(rec.payload_velocity[:, 0, 2] - rec.desired_velocity[:, 0, 2])
    early, late = e_z[window(rec, 2.0, 3.0)].max(), e_z[window(rec, 11.0, 12.0)].max()
    sigma = math.log(early / late) / 9.0
    assert sigma == pytest.approx(payload_mode_decay_rate(20.0), rel=0.2)
    assert late > 0.02 * 0.2  # not converged after 12 s
    assert math.log(late / (0.02 * 0.2)) / sigma > 18.0  # > 30 s in all


@pytest.mark.parametrize("gain", [None, 120.0])
def test_force_level_converges_with_a_matched_gain(gain):
    """Force mode with the default Gamma = 80 N s/m and with Gamma = m w = 120 N s/m (the
    fastest payload-mode decay above, sigma ~ 0.2 /s): measured, the sum of estimates
    settles within 1 % at ~7.3 s / ~10.4 s and the payload velocity within 2 % of |v_d| at
    ~22.5 s / ~20.5 s (Gamma = 200: 17.3 s / 23.7 s). 26 s leaves a margin of 2-4 s."""
    assert payload_mode_decay_rate(120.0) > 2.5 * payload_mode_decay_rate(20.0)
    rec = rollout(
        AdaptiveController(gain=gain), "paper-5.1", seed=0, duration=26.0, action_mode="force"
    )
    assert rec.termination_reason == [None]
    m = metrics(rec)
    assert m["mass_settling_time"][0] < 24.0
    assert m["velocity_settling_time"][0] < 24.0
    last = window(rec, 24.0)
    total = rec.mass_estimates[last, 0].sum(axis=-1)
    assert np.abs(total - M_PAPER).max() < 0.01 * M_PAPER
    agents, payload = velocity_error(rec, k=last)
    assert agents.max() < 0.02 * 0.2 and payload.max() < 0.02 * 0.2
    f = rec.contact_force[-1, 0]
    assert abs(f[:, 2].sum() - WEIGHT_PAPER) < 0.01 * WEIGHT_PAPER
    np.testing.assert_allclose(f[:, 1], (SQUEEZE_PAPER, -SQUEEZE_PAPER), atol=0.02)


# --- sensor noise -----------------------------------------------------------------------------
def test_force_noise_band():
    """force_noise = 0.1 N (white, per axis, per step) enters the command as K n = 1 cm/s
    and the estimate as gamma g dt K n per step; the loop keeps it bounded. Measured over
    16 seeds, t in 1-10 s: |sum Mhat - M| / M has rms ~0.45 % and max ~2.1 %; the time-mean
    of the sum is within 0.1 % of M. Stated bands, with margin: max < 5 %, rms < 1 %,
    time-mean within 0.5 %, payload velocity error < 0.05 m/s."""
    rec = rollout(
        AdaptiveController(), "paper-5.1", seed=0, n_envs=16, duration=8.0, force_noise=0.1
    )
    assert rec.termination_reason == [None] * 16
    last = window(rec, 2.0)
    total = rec.mass_estimates[last].sum(axis=-1)  # (t, B)
    rel = (total - M_PAPER) / M_PAPER
    assert np.abs(rel).max() < 0.05
    assert np.sqrt(np.mean(rel**2)) < 0.01
    assert np.abs(rel.mean(axis=0)).max() < 0.005
    assert np.abs(rel).max() > 0.002  # the noise does reach the estimates
    v_err = np.linalg.norm(rec.payload_velocity[last] - rec.desired_velocity[last], axis=-1)
    assert v_err.max() < 0.05


# --- a failing agent --------------------------------------------------------------------------
def test_one_agent_fails_mid_run():
    """Ring of 4 without squeeze; agent 1 lets go at 5 s. Its contact force drops to 0, so
    its own law drives its estimate to 0 (Mhat' = -gamma g K Mhat g); the other three take
    up its share, and their sum re-converges to the full mass."""
    rec = rollout(
        AdaptiveController(),
        "ring",
        n_agents=4,
        squeeze_setpoints=(0.0, 0.0),
        failure_agent=1,
        failure_time=5.0,
        seed=0,
        duration=15.0,
    )
    assert rec.termination_reason == [None]
    mass = rec.payload_mass[0]
    est = rec.mass_estimates[:, 0]  # (T, 4)
    before = window(rec, 4.5, 4.95)
    assert np.abs(est[before].sum(axis=-1) - mass).max() < 0.01 * mass
    assert est[before, 1].min() > 0.15  # agent 1 carried a real share before failing
    after = window(rec, 12.0)
    others = est[after][:, [0, 2, 3]].sum(axis=-1)
    assert np.abs(others - mass).max() < 0.01 * mass
    assert np.abs(est[after, 1]).max() < 0.01 * mass
    np.testing.assert_allclose(rec.contact_force[window(rec, 5.05), 0, 1], 0.0, atol=1e-9)
    assert abs(rec.contact_force[-1, 0, :, 2].sum() - mass * G) < 0.01 * mass * G
    _, payload = velocity_error(rec, k=after)
    assert payload.max() < 0.02 * 0.2


# --- the printed sign of (13) -----------------------------------------------------------------
@pytest.mark.parametrize("gamma", [0.2, 0.6, (0.6, 0.4), 2.0])
def test_printed_sign_diverges(gamma):
    """Erratum: Mhat' = +gamma xi_z as printed. The sagging payload drives the agents down
    (xi_z < 0), so the printed law lowers the estimates, which lets the payload sag more:
    the error of the sum grows from 0.3 kg and the arms are driven into the roll singularity
    at pi/4, where the payload keeps bouncing and never reaches v_d."""
    rec = rollout(
        AdaptiveController(gamma=np.asarray(gamma), sign="printed"),
        "paper-5.1",
        seed=0,
        duration=2.0,
    )
    live = rec.alive[:, 0]
    err = np.abs(rec.mass_estimates[live, 0].sum(axis=-1) - M_PAPER)
    t = rec.time[live]
    assert err[0] == pytest.approx(0.3)
    assert err[-1] > err[np.searchsorted(t, 0.5)] > err[0]  # grows over time
    assert err[-1] / M_PAPER > 0.6  # ends far off
    if rec.termination_reason == [None]:
        assert np.all(np.abs(rec.q[-1, 0, :, 5]) > 0.75)  # at the roll singularity
        assert metrics(rec)["velocity_settling_time"][0] == math.inf


@pytest.mark.parametrize("gamma", [0.6, (0.6, 0.4), 2.0])
def test_corrected_sign_converges(gamma):
    """The same gains with the corrected sign converge (gamma = 2 rings a little: measured
    settling within 1 % at 2.3 s, so 3.5 s are run; gamma = 0.2 is merely slow, > 6 s)."""
    rec = rollout(AdaptiveController(gamma=np.asarray(gamma)), "paper-5.1", seed=0, duration=3.5)
    total = rec.mass_estimates[window(rec, 3.0), 0].sum(axis=-1)
    assert np.abs(total - M_PAPER).max() < 0.01 * M_PAPER
    assert metrics(rec)["mass_settling_time"][0] < 3.0


# --- the reproduction -------------------------------------------------------------------------
def test_reproduce_writes_figures_and_table(tmp_path):
    rows = reproduce(tmp_path)
    pngs = sorted(p.name for p in tmp_path.glob("fig*.png"))
    assert [name[:5] for name in pngs] == [f"fig{k:02d}" for k in range(2, 12)]
    for name in pngs:
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    table = (tmp_path / "results.md").read_text()
    assert len(rows) == 2 * 9  # per scenario: 2 + 1 velocities, sum, 2 f_x, 2 f_y, sum f_z
    assert {r.scenario for r in rows} == {"paper-5.1", "paper-5.2"}
    bad = [(r.scenario, r.quantity, r.reached) for r in rows if not r.ok]
    assert not bad
    assert "| NO |" not in table and table.count("| yes |") == len(rows)
    for name in pngs:
        assert name in table


def test_animate_writes_a_gif(tmp_path):
    rec = rollout(AdaptiveController(), "ring", n_agents=3, seed=0, duration=0.2)
    path = tmp_path / "run.gif"
    plots.animate(rec, path)
    data = path.read_bytes()
    assert data[:6] in (b"GIF87a", b"GIF89a") and len(data) > 1000
