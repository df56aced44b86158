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

LEARNERS = {  # SB3 learners, named by train.ppo's --memory option
    "none": "PPO, memoryless",
    "integral": "PPO + error integral",
    "recurrent": "RecurrentPPO (LSTM)",
}
# RLlib learners (train.rllib, the `rllib` extra), named by its --algo option; they run on
# the settings of RLLIB_SHARE only, with that share of the setting's budget and
# RLLIB_HYPERPARAMETERS.
RLLIB_LEARNERS = {
    "ippo": "RLlib IPPO (local critic)",
    "mappo": "RLlib MAPPO (critic: local obs + env.state())",
}
ALL_LEARNERS = {**LEARNERS, **RLLIB_LEARNERS}
# RecurrentPPO trains at about a third of PPO's agent-steps/s here (docs/benchmarks.md); in
# the benchmark it gets this share of each setting's budget, so that the whole protocol runs
# in the time stated there. The table says so.
RECURRENT_SHARE = 0.5
# RLlib's PPO trains at a fraction of SB3's agent-steps/s on one machine (its per-step env
# runner overhead; docs/benchmarks.md, "RLlib beside SB3"); it gets this share of the budget
# of each setting it runs on: 100k agent-steps on (b), 200k on (d). On (d) a tenth (60k)
# left IPPO at 80 % success and MAPPO at 24 %; one IPPO seed trained for 200k with the
# attitude observed reached 98 % on the test episodes.
RLLIB_SHARE = {"b": 0.1, "d": 1 / 3}
RLLIB_SETTINGS = tuple(RLLIB_SHARE)
# train.rllib.train_rllib's PPO settings for the benchmark: sampling in the learner's own
# process (0 env runners, one core per run, as the SB3 runs have), 8 envs stepped together;
# rewards x 0.01, since RLlib has no reward normalization and a termination costs thousands
# (on (b), 50k agent-steps: IPPO's validation return -81 with it, about -340 without it and
# with RLlib's log std starting at 0).
RLLIB_HYPERPARAMETERS = {
    "reward_scale": 0.01,
    "env_runners": 0,
    "envs_per_runner": 8,
    "train_batch": 2048,
    "minibatch": 256,
    "epochs": 10,
    "lr": 3e-4,
}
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


# The settings on the paper's (x, y, roll) inverse let each agent observe its own angles
# (observe_attitude: psi, theta, phi and the two joints, what an IMU and joint encoders
# measure). There a steady vertical end-effector velocity turns the roll without bound, and
# the episode ends at max_roll: without the roll in the observation that end cannot be seen
# coming. On (d) with the local observation alone, PPO + integral seed 1 and RecurrentPPO
# seed 4 lifted the payload until every test episode ended at the roll limit, between steps
# 372 and 501 of 500 (success 0 % and 20 %); with the angles observed, the same seeds ended
# training at 100 % on the validation episodes (returns -41 and -118).
# (b) uses the quadrotor-altitude inverse, which moves positions only, so its angles stay at
# their initial values and observing them would add nothing. It does so because with the
# paper's (x, y, roll) the arm cannot reach far enough down for heavy payloads, for any
# controller (docs/paper.md, "A limit of the kinematic level").
ATTITUDE = {"observe_attitude": True}
SETTINGS = {
    s.key: s
    for s in (
        Setting("a", "paper-5.1, fixed mass 0.5 kg", "paper-5.1", {**VARIETY, **ATTITUDE}, 300_000),
        Setting(
            "b",
            "unknown mass 0.2-2 kg (paper-5.1, altitude inverse)",
            "paper-5.1",
            {"payload_mass": (0.2, 2.0), "inverse_coordinates": (0, 1, 2), **VARIETY},
            1_000_000,
        ),
        Setting("c", "the 5.2 turn", "paper-5.2", {**VARIETY, **ATTITUDE}, 600_000),
        Setting("d", "N = 4 ring", "ring", {"n_agents": 4, **VARIETY, **ATTITUDE}, 600_000),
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
    of the search space is the same), else {} (train.ppo.PPOSettings' defaults). An RLlib
    learner gets RLLIB_HYPERPARAMETERS (train.tune tunes SB3 only)."""
    if learner in RLLIB_LEARNERS:
        return dict(RLLIB_HYPERPARAMETERS)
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
    if learner in RLLIB_LEARNERS:
        return "train.protocol.RLLIB_HYPERPARAMETERS (untuned)"
    found = _sb3_entry(key, learner, path)
    if found is None:
        return "train.ppo.PPOSettings' defaults (untuned)"
    table, name = found
    same_as = table[key][name].get("same_as")
    if same_as is None:
        return f"tuned on this setting for {LEARNERS[name]}"
    _resolve(table, key, name)  # a broken link is named here too
    other_key, other_learner = same_as
    return f"tuned on ({other_key}) for {LEARNERS[other_learner]}, not on this setting"
