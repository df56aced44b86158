"""Where a training run came from: the commit, the library versions, and two fingerprints
that decide whether a stored run may stand for one trained at HEAD.

* `env_fingerprint(scenario, overrides)`: a hash of the setting's resolved config (every
  field, defaults included: the horizon, the termination penalty, the cost cap, which no
  short rollout reaches) and of the observations and rewards of a few seeded episodes of
  the env under a fixed open-loop action sequence. Any change of the env's behaviour
  (physics, reward, observation layout, a setting's definition or a default) changes it; a
  refactor that changes no number does not.
* `training_code_hash()`: a hash of the training code (TRAINING_CODE) as Python syntax trees
  without docstrings, so comments, formatting and docstrings do not count and a change of
  what the code does does.

The RL benchmark (benchmarks/rl.py) reuses a stored run only when both equal HEAD's.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import json
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# The code a trained policy depends on beside the env: the trainer, the policy adapters, the
# residual's composition and the adaptive law under it (with its gains).
TRAINING_CODE = (
    "train/ppo.py",
    "train/ppo_settings.py",
    "train/ppo_runs.py",
    "train/phase_timer.py",
    "train/curve.py",
    "train/policies.py",
    "train/residual.py",
    "baselines/adaptive.py",
    "baselines/gains.py",
    "baselines/known_mass.py",
    "baselines/tuning.py",
    "calt_env/policy.py",
)
# BenchMARL's learners (train/marl*.py): their trainer, the selection rule, the task, the
# preprocessing they train behind and the Policy protocol they are scored through. The
# batched TorchRL env under them is not here: its tests hold it equal, step for step, to the
# ParallelEnv the env fingerprint covers.
MARL_TRAINING_CODE = (
    "train/marl.py",
    "train/marl_settings.py",
    "train/marl_policy.py",
    "train/curve.py",
    "calt_env/benchmarl.py",
    "calt_env/normalization.py",
    "calt_env/policy.py",
)
PACKAGES = (
    "calt_env", "torch", "stable-baselines3", "sb3-contrib", "numba", "numpy", "ray",
    "benchmarl", "torchrl", "tensordict",
)  # fmt: skip
FINGERPRINT_SEED = 31_337
FINGERPRINT_ENVS = 4
FINGERPRINT_STEPS = 60


def env_fingerprint(scenario: str, overrides: dict[str, Any]) -> str:
    """sha256 (hex, 16 characters) of the resolved TransportConfig's fields (as sorted JSON)
    and of FINGERPRINT_ENVS seeded episodes of FINGERPRINT_STEPS steps: observations (rounded
    to 1e-6) and rewards (to 1e-7) under the actions 0.4 sin(0.37 k + phase) (k the step, one
    phase per agent and component)."""
    from calt_env import scenarios
    from calt_env.batch import TransportBatch

    config = scenarios.make(scenario, **overrides)
    batch = TransportBatch(config, n_envs=FINGERPRINT_ENVS)
    digest = hashlib.sha256()
    fields = json.dumps(dataclasses.asdict(config), sort_keys=True, default=repr)
    digest.update(fields.encode())
    obs = batch.reset(FINGERPRINT_SEED)
    digest.update(np.round(np.asarray(obs, dtype=float), 6).tobytes())
    phase = np.arange(config.n_agents * 3, dtype=float).reshape(1, config.n_agents, 3)
    for k in range(FINGERPRINT_STEPS):
        action = 0.4 * np.sin(0.37 * k + phase) * np.ones((FINGERPRINT_ENVS, 1, 1))
        out = batch.step(action)
        digest.update(np.round(np.asarray(out.obs, dtype=float), 6).tobytes())
        digest.update(np.round(np.asarray(out.reward, dtype=float), 7).tobytes())
        digest.update(np.asarray(out.terminated, dtype=bool).tobytes())
    return digest.hexdigest()[:16]


def training_code_hash(files: tuple[str, ...] = TRAINING_CODE) -> str:
    """sha256 (hex, 16 characters) of the files' syntax trees, docstrings removed."""
    digest = hashlib.sha256()
    for name in files:
        tree = ast.parse((ROOT / name).read_text())
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if (
                isinstance(body, list)
                and body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                node.body = body[1:] or [ast.Pass()]
        digest.update(name.encode())
        digest.update(ast.dump(tree, include_attributes=False).encode())
    return digest.hexdigest()[:16]


def commit() -> str:
    """The checkout's commit, with "+dirty" when tracked files differ from it; "unknown"
    outside a git checkout."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def versions() -> dict[str, str | None]:
    """Installed versions of PACKAGES (None where absent)."""
    out: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def provenance(
    scenario: str, overrides: dict[str, Any], code: tuple[str, ...] = TRAINING_CODE
) -> dict[str, Any]:
    """What run.json records of where a run came from; `code`: the files that trained it
    (TRAINING_CODE for SB3, MARL_TRAINING_CODE for BenchMARL)."""
    return {
        "commit": commit(),
        "versions": versions(),
        "env_fingerprint": env_fingerprint(scenario, overrides),
        "training_code": training_code_hash(code),
    }
