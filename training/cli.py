"""The ``cascade-formation`` command line."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

__all__ = ["main", "build_parser"]


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cascade-formation", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser("reproduce", help="compare VR-only, hybrid and cascade on the paper's scenario "
                                           "and on random initial distributions")
    rep.add_argument("--out", default="runs/reproduce", help="output folder (default: %(default)s)")
    rep.add_argument("--episodes", type=_positive_int, default=200,
                     help="random initial distributions (default: %(default)s)")
    rep.add_argument("--seed", type=int, default=0, help="seed of the random distributions (default: %(default)s)")
    rep.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def _reproduce(args: argparse.Namespace) -> int:
    from .reproduce import format_table, reproduce

    result = reproduce(args.out, episodes=args.episodes, seed=args.seed, progress=not args.no_progress)
    print(format_table("Paper scenario (Fig. 1 initial distribution, 1 episode)", result["paper_scenario"]))
    print()
    print(format_table(f"Random initial distributions ({args.episodes} episodes, seed {args.seed})",
                       result["monte_carlo"]))
    print(f"\nwrote {args.out}/comparison.json and {args.out}/fig5.png")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {"reproduce": _reproduce}
    return handlers[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
