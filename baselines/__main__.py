"""`python -m calt_env.baselines paper [--out DIR] [--video] [--seed S]`: reproduce Sec. 5."""

from __future__ import annotations

import sys
from pathlib import Path

from calt_env.cli import CliParser, output_dir, run_cli
from calt_env.extras import require


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m calt_env.baselines", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    paper = sub.add_parser(
        "paper",
        help="reproduce Sec. 5.1 and 5.2 (figures and table)",
        formatter_class=parser.formatter_class,
    )
    paper.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder")
    paper.add_argument(
        "--video", action="store_true", help="also write a 3D GIF per scenario (about 70 s)"
    )
    paper.add_argument("--seed", type=int, default=0, help="Generator seed, >= 0")
    args = parser.parse_args(argv)
    return run_cli(lambda: _paper(args), parser.prog)


def _paper(args) -> int:
    from calt_env.baselines.paper import format_table, reproduce

    require("plot", "the paper's figures")
    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")

    def progress(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    with output_dir(args.out) as out:
        rows = reproduce(out, video=args.video, seed=args.seed, progress=progress)
    print(format_table(rows))
    written = ["figures", "results.md"] + (["GIFs"] if args.video else [])
    print(f"\n{', '.join(written[:-1])} and {written[-1]} written to {args.out}/")
    if args.video:
        for gif in sorted(args.out.glob("*.gif")):
            print(f"  {gif}")
    return 0 if all(row.ok for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
