"""Optional dependencies: fail before any work, naming the extra that installs them.

`pip install calt-env` installs the environments (numpy, numba, Gymnasium, PettingZoo).
Figures, GIFs and rendering need the `plot` extra (matplotlib); the SB3 VecEnv
`make_vec_env` and training need the `train` extra (stable-baselines3, torch, ...); the
batched TorchRL env `torchrl_env` needs the `torchrl` extra (torchrl, tensordict); the BenchMARL
tasks `calt_env.benchmarl` need the `benchmarl` extra (benchmarl, torchrl < 0.12, Hydra).
"""

from __future__ import annotations

import importlib.util

# extra name -> the import names it provides that calt_env checks for
EXTRAS = {
    "plot": ("matplotlib",),
    "train": ("stable_baselines3",),
    "torchrl": ("torchrl", "tensordict"),
    "benchmarl": ("benchmarl",),
}


class MissingExtraError(ModuleNotFoundError):
    """An optional dependency is not installed; the message names the extra to install."""


def require(extra: str, purpose: str) -> None:
    """Raise MissingExtraError unless every module of `extra` is importable.

    purpose: what needs it, for the message ("figures", "make_vec_env", ...).
    """
    if extra not in EXTRAS:
        raise ValueError(f"extra: unknown extra {extra!r}; known: {sorted(EXTRAS)}")
    missing = [name for name in EXTRAS[extra] if importlib.util.find_spec(name) is None]
    if missing:
        raise MissingExtraError(
            f"{purpose} needs {', '.join(missing)}, which is not installed: "
            f'pip install "calt-env[{extra}]"',
            name=missing[0],
        )
