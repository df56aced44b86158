"""`python -m calt_env.baselines paper [--out DIR] [--video] [--seed S]`: reproduce Sec. 5."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m calt_env.baselines", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    paper = sub.add_parser("paper", help="reproduce Sec. 5.1 and 5.2 (figures and table)")
    paper.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder")
    paper.add_argument("--video", action="store_true", help="also write a 3D GIF per scenario")
    paper.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from calt_env.baselines.paper import format_table, reproduce

    rows = reproduce(args.out, video=args.video, seed=args.seed)
    print(format_table(rows))
    print(f"\nfigures and results.md written to {args.out}/")
    return 0 if all(row.ok for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
