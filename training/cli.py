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
    roll = sub.add_parser("rollout", help="run a policy on the gym env, print a table per episode and a summary")
    roll.add_argument("--policy", default="expert", help="expert | hybrid | vr | random | PATH of a saved model "
                                                         "(default: %(default)s)")
    roll.add_argument("--episodes", type=_positive_int, default=5, help="episodes (default: %(default)s)")
    roll.add_argument("--seed", type=int, default=0, help="episode i starts from reset(seed=SEED + i)")
    roll.add_argument("--n-followers", type=_positive_int, default=None, help="followers N (default: 4)")
    roll.add_argument("--formation", default=None, help="formation name (default: grid, the paper's for N = 4)")
    roll.add_argument("--trajectory", default=None, help="leader trajectory (default: straight)")
    roll.add_argument("--record", default=None, help="write the episodes to FILE.mp4 or FILE.gif")
    roll.add_argument("--json", default=None, help="write {'episodes': [...], 'summary': {...}} to FILE")
    bench = sub.add_parser("bench", help="agent-steps/s of the envs and experts, frames/s of rendering")
    bench.add_argument("--json", default=None, help="write the figures to FILE")
    bench.add_argument("--repeats", type=_positive_int, default=5, help="timed runs per figure (median)")
    bench.add_argument("--quick", action="store_true", help="tiny step counts (a smoke test, not for quoting)")
    return parser


def _bench(args: argparse.Namespace) -> int:
    from .bench import format_results, run_benchmarks, write_json

    results = run_benchmarks(quick=args.quick, repeats=args.repeats)
    print(format_results(results))
    if args.json:
        write_json(results, args.json)
        print(f"wrote {args.json}")
    return 0


def config_from_args(args: argparse.Namespace):
    """The config the command-line options ask for (defaults where absent)."""
    from cascade_env.core.config import CascadeFormationConfig

    kwargs = {k: v for k, v in (("n_followers", getattr(args, "n_followers", None)),
                                ("formation", getattr(args, "formation", None)),
                                ("trajectory", getattr(args, "trajectory", None))) if v is not None}
    return CascadeFormationConfig(**kwargs)


def _rollout(args: argparse.Namespace) -> int:
    from .evaluation import evaluate, format_episodes, write_json

    result = evaluate(config_from_args(args), args.policy, episodes=args.episodes, seed=args.seed,
                      record=args.record, progress=False)
    print(format_episodes(result))
    if args.json:
        print(f"wrote {write_json(result, args.json)}")
    if args.record:
        print(f"wrote {args.record}")
    return 0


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
    handlers = {"reproduce": _reproduce, "rollout": _rollout, "bench": _bench}
    try:
        return handlers[args.command](args)
    except ValueError as exc:  # bad input: one clear line, not a traceback
        print(f"cascade-formation {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
