"""Whether two folders of RL-benchmark runs hold the same training results: for every run
folder in both, its learning curve (eval.csv, the wall-clock column left out) and its test
scores (result.json's episodes and long_episodes) compared value for value.

    python -m tools.same_runs benchmarks/models runs/benchmark

A refactor of the training code changes its hash (train/provenance.py) and so retrains the
table; this tells whether the retrained runs came out as the stored ones did. Prints one
line per run that differs, a summary, and exits 1 when any differs.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

UNTIMED = ("wall_clock_s",)  # a curve's columns that measure the machine, not the run


def curve(folder: Path) -> list[dict[str, str]]:
    """eval.csv's rows without the UNTIMED columns."""
    with (folder / "eval.csv").open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in UNTIMED} for row in csv.DictReader(f)]


def scores(folder: Path) -> dict:
    """result.json's per-episode test scores, at the training horizon and at twice it."""
    result = json.loads((folder / "result.json").read_text())
    return {key: result[key] for key in ("episodes", "long_episodes")}


def differences(first: Path, second: Path) -> tuple[list[str], list[str]]:
    """(the run names both folders hold, a line for each of them that differs)."""
    names = sorted(
        p.parent.name
        for p in first.glob("*/result.json")
        if (second / p.parent.name / "result.json").is_file()
    )
    lines = []
    for name in names:
        a, b = first / name, second / name
        if curve(a) != curve(b):
            lines.append(f"{name}: learning curves differ")
        if scores(a) != scores(b):
            lines.append(f"{name}: test scores differ")
    return names, lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tools.same_runs",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("first", type=Path)
    parser.add_argument("second", type=Path)
    args = parser.parse_args(argv)
    names, lines = differences(args.first, args.second)
    for line in lines:
        print(line)
    differing = {line.split(":")[0] for line in lines}
    print(f"{len(names)} runs in both; {len(differing)} differ")
    return 1 if lines else 0


if __name__ == "__main__":
    raise SystemExit(main())
