"""The RL benchmark's protocol: its settings, learners, seeds and tuned hyperparameters.

Every setting draws each episode's initial condition (quadrotor positions, angles and the
payload's offset) and, in (b), its payload mass, so the held-out episodes really differ.
Seeds: training runs use TRAIN_SEEDS; learning curves, tuning and the tuned reference's gain
use the VALIDATION_SEED episodes; the table uses only the TEST_SEED episodes, never seen while
training or tuning. Each seed seeds one numpy Generator that draws all of its episodes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Per-episode variety, as in the "randomized" scenario: std of each quadrotor-position
# coordinate (m), of each attitude and joint angle (rad), and of the payload's offset (m).
VARIETY = {
    "initial_position_noise": 0.01,
    "initial_angle_noise": 0.02,
    "initial_deformation_noise": 0.005,
}

LEARNERS = {  # SB3 learners: train.ppo's --memory option, and the residual on the law
    "none": "PPO, memoryless",
    "integral": "PPO + error integral",
    "recurrent": "RecurrentPPO (LSTM)",
    "residual": "PPO residual on the tuned adaptive law",
}
# BenchMARL's learners (train/marl.py, the .venv-benchmarl venv): one policy shared by the
# agents, the setting's tuned PPO values where BenchMARL has the knob.
MARL_LEARNERS = {
    "mappo": "BenchMARL MAPPO",
    "ippo": "BenchMARL IPPO",
    "masac": "BenchMARL MASAC",
}
ALL_LEARNERS = {**LEARNERS, **MARL_LEARNERS}
# The memory option (train.ppo --memory) each learner trains with; the residual learner's
# policy is memoryless, its adaptive law below it keeps the estimate.
MEMORY_OF = {
    "none": "none", "integral": "integral", "recurrent": "recurrent", "residual": "none",
    **dict.fromkeys(MARL_LEARNERS, "none"),
}  # fmt: skip
TRAIN_SEEDS = (0, 1, 2, 3, 4)
TEST_SEED = 10_000  # the held-out episodes of the table
VALIDATION_SEED = 20_000  # learning curves, tuning, the tuned reference's gain
TEST_EPISODES = 100
HYPERPARAMETERS = Path(__file__).with_name("hyperparameters.json")


@dataclass(frozen=True)
class Setting:
    """One benchmark setting: a scenario with overrides and its training budget.

    timesteps: agent-steps per training run of the full benchmark (each environment step is
    N agent-steps).
    """

    key: str
    title: str
    scenario: str
    overrides: dict[str, Any] = field(default_factory=dict)
    timesteps: int = 500_000


# Every setting varies, per episode, something a controller must adapt to (the payload mass
# and, on (a) and (c), the contact stiffness), beside the initial condition: no test episode is
# another's copy up to noise. Horizons are long enough that the tuned adaptive law settles in
# the first half of every validation episode (python -m train.tune --learner adaptive prints
# its longest settling time): 4 s where it settled by 1.4 s ((a)) and 1.8 s ((b)), 10 s for
# the 5.2 turn (4.1 s), 5 s on the ring (1.8 s). A learner that only wins the transient then
# pays for any steady-state bias over the second half.
# Budgets (agent-steps per run, the same for every learner of a setting, rounded up to whole
# rollouts): (b), the setting of the comparison, 1.2M; (a) 400k, (c) and (d) 600k, so that
# the whole table (RecurrentPPO trains at about a third of PPO's rate) takes about 3 hours of
# this 2-core machine.
#
# The settings on the paper's (x, y, roll) inverse let each agent observe its own angles
# (observe_attitude: psi, theta, phi and the two joints, what an IMU and joint encoders
# measure). There a steady vertical end-effector velocity turns the roll without bound, and
# the episode ends at max_roll: without the roll in the observation that end cannot be seen
# coming. The choice was first made from test episodes (on (d), at an older commit, two seeds
# with the local observation alone lifted the payload until every test episode ended at the
# roll limit); checked since on validation only (docs/training.md, "What the agents see of
# themselves"): on (d), PPO + integral at the full budget, the best validation return of
# seeds 0 / 1 is -20.8 / -66.3 with the angles and -28.5 / -91.7 without them.
# (b) uses the quadrotor-altitude inverse, which moves positions only, so its angles stay at
# their initial values and observing them would add nothing. It does so because with the
# paper's (x, y, roll) the arm cannot reach far enough down for heavy payloads, for any
# controller (docs/paper.md, "A limit of the kinematic level").
ATTITUDE = {"observe_attitude": True}
STIFFNESS = {"stiffness_scale_range": (0.5, 2.0)}
SETTINGS = {
    s.key: s
    for s in (
        Setting(
            "a",
            "paper-5.1, payload 0.25-0.75 kg, stiffness x0.5-2",
            "paper-5.1",
            {"payload_mass": (0.25, 0.75), **STIFFNESS, "max_steps": 400, **VARIETY, **ATTITUDE},
            400_000,
        ),
        Setting(
            "b",
            "unknown mass 0.2-2 kg (paper-5.1, altitude inverse)",
            "paper-5.1",
            {
                "payload_mass": (0.2, 2.0),
                "inverse_coordinates": (0, 1, 2),
                "max_steps": 400,
                **VARIETY,
            },
            1_200_000,
        ),
        Setting(
            "c",
            "the 5.2 turn, payload 0.25-0.75 kg, stiffness x0.5-2",
            "paper-5.2",
            {"payload_mass": (0.25, 0.75), **STIFFNESS, "max_steps": 1000, **VARIETY, **ATTITUDE},
            600_000,
        ),
        Setting(
            "d",
            "N = 4 ring, payload 0.5-2 kg",
            "ring",
            {"n_agents": 4, "payload_mass": (0.5, 2.0), **VARIETY, **ATTITUDE},
            600_000,
        ),
    )
}


def setting(key: str) -> Setting:
    """The setting named key (a, b, c or d); ValueError names the known keys."""
    if key not in SETTINGS:
        raise ValueError(f"setting: unknown key {key!r}; known: {tuple(SETTINGS)}")
    return SETTINGS[key]


def tuned_hyperparameters(key: str, learner: str, path: Path = HYPERPARAMETERS) -> dict:
    """The PPO hyperparameters `python -m train.tune` found for the setting: those tuned for
    this learner, else those tuned for another SB3 learner on the same setting (the PPO part
    of the search space is the same), else {} (train.ppo.PPOSettings' defaults)."""
    found = _sb3_entry(key, learner, path)
    if found is None:
        return {}
    table, name = found
    return dict(_resolve(table, key, name)["params"])


def _sb3_entry(key: str, learner: str, path: Path) -> tuple[dict, str] | None:
    """(the hyperparameter table, the learner whose entry of setting `key` serves `learner`:
    its own, else another SB3 learner's), or None where the setting has no entry."""
    table = json.loads(path.read_text()) if path.exists() else {}
    entries = table.get(key, {})
    for name in (learner, *LEARNERS):
        if name in entries:
            return table, name
    return None


def _resolve(table: dict, key: str, learner: str) -> dict:
    """The entry of table[key][learner], following one `same_as: [setting, learner]` (the
    parameters tuned on another setting, used here too); ValueError names a broken link."""
    entry = table[key][learner]
    if "same_as" not in entry:
        return entry
    where = f"{HYPERPARAMETERS.name}: {key}/{learner} same_as {entry['same_as']!r}"
    try:
        other_key, other_learner = entry["same_as"]
        target = table[other_key][other_learner]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{where} names no entry") from None
    if "params" not in target:
        raise ValueError(f"{where}: that entry has no params (a same_as may not chain)")
    return target


def hyperparameter_source(key: str, learner: str, path: Path = HYPERPARAMETERS) -> str:
    """Where tuned_hyperparameters(key, learner) comes from, in words, for the tables."""
    found = _sb3_entry(key, learner, path)
    if found is None:
        return "train.ppo.PPOSettings' defaults (untuned)"
    table, name = found
    same_as = table[key][name].get("same_as")
    target = _resolve(table, key, name)  # a broken link is named here too
    horizon = target.get("horizon_s")
    when = ""
    if horizon is not None:
        from calt_env import scenarios

        other = SETTINGS[same_as[0] if same_as else key]
        config = scenarios.make(other.scenario, **other.overrides)
        if abs(config.max_steps * config.dt - horizon) > 1e-9:
            when = f" (at a {horizon:g} s horizon, before that setting's horizon changed)"
    if same_as is None:
        return f"tuned on this setting for {LEARNERS[name]}{when}"
    other_key, other_learner = same_as
    return f"tuned on ({other_key}) for {LEARNERS[other_learner]}{when}, not on this setting"


ADAPTIVE_ENTRY = "adaptive_law"  # hyperparameters.json [setting][...]: the tuned law's gains
RESIDUAL_ENTRY = "residual_shape"  # [setting][...]: the residual's bound and gate


def adaptive_gains(key: str, path: Path = HYPERPARAMETERS):
    """The adaptive law's AdaptiveGains tuned on setting `key`'s validation episodes
    (python -m train.tune --setting KEY --learner adaptive); ValueError if never tuned."""
    from calt_env.baselines.tuning import AdaptiveGains

    table = json.loads(path.read_text()) if path.exists() else {}
    entry = table.get(key, {}).get(ADAPTIVE_ENTRY)
    if entry is None:
        raise ValueError(
            f"setting {key!r}: the adaptive law is not tuned in {path.name}; run "
            f"python -m train.tune --setting {key} --learner adaptive"
        )
    return AdaptiveGains(**entry["params"])


def residual_settings(key: str, path: Path = HYPERPARAMETERS) -> dict[str, Any]:
    """train.residual.ResidualSettings fields of setting `key`: the law's gains tuned on this
    setting and the residual's shape chosen on validation ([key][RESIDUAL_ENTRY], which may
    name another setting's with `same_as`; none: ResidualSettings' defaults)."""
    table = json.loads(path.read_text()) if path.exists() else {}
    shape = (
        dict(_resolve(table, key, RESIDUAL_ENTRY)["params"])
        if RESIDUAL_ENTRY in table.get(key, {})
        else {}
    )
    return {**shape, **adaptive_gains(key, path).as_dict()}


def residual_source(key: str, path: Path = HYPERPARAMETERS) -> str:
    """Where residual_settings(key)'s shape comes from, in words, for the tables."""
    table = json.loads(path.read_text()) if path.exists() else {}
    entry = table.get(key, {}).get(RESIDUAL_ENTRY)
    if entry is None:
        return "train.residual.ResidualSettings' defaults (not chosen on validation)"
    if "same_as" in entry:
        return f"chosen on ({entry['same_as'][0]})'s validation episodes, not on this setting"
    return "chosen on this setting's validation episodes"
