"""Command-line arguments the training scripts share: config overrides (--set KEY=VALUE,
also read by train/rllib.py) and one flag per PPO hyperparameter."""

from __future__ import annotations

import argparse
import ast
from dataclasses import fields
from typing import Any

from train.ppo_settings import PPOSettings


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """KEY=VALUE pairs; VALUE is a Python literal (numbers, tuples, strings)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value  # a bare string such as a contact model name
    return out


def add_overrides_argument(parser: argparse.ArgumentParser) -> None:
    """--set KEY=VALUE (repeatable) into args.overrides, for parse_overrides."""
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a TransportConfig override, a Python literal (repeatable)",
    )


def add_ppo_arguments(parser: argparse.ArgumentParser) -> None:
    """One --flag per PPOSettings field (default: the tuned value for --setting, else the
    field's default)."""
    group = parser.add_argument_group("PPO hyperparameters (defaults: PPOSettings)")
    for f in fields(PPOSettings):
        kind = {"int": int, "float": float, "str": str}[str(f.type)]
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            type=kind,
            default=None,
            help=f"{f.metadata['help']} (default {f.default})",
        )


def ppo_settings_from_args(args: argparse.Namespace, base: dict[str, Any]) -> PPOSettings:
    """PPOSettings from `base` (e.g. tuned values) with every flag given on the command line."""
    values = dict(base)
    for f in fields(PPOSettings):
        if getattr(args, f.name) is not None:
            values[f.name] = getattr(args, f.name)
    return PPOSettings.from_dict(values)
