"""A train.ppo run folder: the model it keeps, and how a later process loads it to act.

The folder holds model.zip and vecnormalize.pkl (the observation statistics the model needs:
PPO.load alone would act on unnormalized observations) and run.json, whose overrides come
back from JSON as lists (`as_tuples` turns them into the tuples a config range wants).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from train.curve import Selection, policy_of
from train.ppo_settings import env_overrides


def keep_selected(model, venv, out: Path, selection: Selection) -> None:
    """Write the kept model as out/model.zip and out/vecnormalize.pkl: the final one
    ("last"), or the best evaluated one ("best"), the final one then beside it as
    last_model.zip and last_vecnormalize.pkl."""
    if selection.rule == "last" or selection.timesteps < 0:  # no finite validation return
        selection.rule = "last"
        model.save(out / "model.zip")
        venv.save(str(out / "vecnormalize.pkl"))
        return
    model.save(out / "last_model.zip")
    venv.save(str(out / "last_vecnormalize.pkl"))
    for name in ("model.zip", "vecnormalize.pkl"):
        shutil.move(selection.folder / name, out / name)
    selection.folder.rmdir()


def load(run_dir: Path):
    """(model, normalizer, run) of a run folder; the normalizer is frozen for evaluation."""
    from stable_baselines3.common.vec_env import VecNormalize

    import calt_env

    run_dir = Path(run_dir)
    if not (run_dir / "run.json").is_file() or not (run_dir / "model.zip").is_file():
        raise ValueError(f"run: {run_dir} is not a train.ppo run folder (no run.json/model.zip)")
    run = json.loads((run_dir / "run.json").read_text())
    env_kw = env_overrides(as_tuples(run["overrides"]), run["memory"])
    if run["memory"] == "recurrent":
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO.load(run_dir / "model.zip", device="cpu")
    else:
        from stable_baselines3 import PPO

        model = PPO.load(run_dir / "model.zip", device="cpu")
    venv = calt_env.make_vec_env(run["scenario"], n_envs=1, **env_kw)
    if run.get("residual") is not None:
        from train.residual import ResidualSettings, make_residual_vec_env

        venv = make_residual_vec_env(venv, ResidualSettings.from_dict(run["residual"]))
    normalizer = VecNormalize.load(str(run_dir / "vecnormalize.pkl"), venv)
    normalizer.training, normalizer.norm_reward = False, False
    return model, normalizer, run


def load_policy(run_dir: Path):
    """A trained run ready to act: a calt_env Policy (train.policies.ModelPolicy) with the
    model and its frozen observation statistics. `policy.run` holds run.json, and
    `policy.env_overrides` the config overrides its observations need.

        policy = load_policy("runs/a")
        record = rollout(policy, policy.run["scenario"], seed=0, n_envs=10,
                         **policy.env_overrides)
    """
    model, normalizer, run = load(run_dir)
    residual = run.get("residual")
    if residual is not None:
        from train.residual import ResidualSettings

        residual = ResidualSettings.from_dict(residual)
    policy = policy_of(model, normalizer, residual)
    policy.run = run
    policy.env_overrides = env_overrides(as_tuples(run["overrides"]), run["memory"])
    return policy


def as_tuples(value):
    """JSON turns tuples into lists; config ranges want tuples back."""
    if isinstance(value, dict):
        return {k: as_tuples(v) for k, v in value.items()}
    if isinstance(value, list):
        return tuple(as_tuples(v) for v in value)
    return value


def jsonable(value):
    """json.dumps's default= for numpy scalars."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {value!r}")
