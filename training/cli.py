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


def _add_config_options(parser: argparse.ArgumentParser) -> None:
    """The scenario options every env-driving command takes (see :func:`config_from_args`)."""
    parser.add_argument("--n-followers", type=_positive_int, default=None, help="followers N (default: 4)")
    parser.add_argument("--formation", default=None, help="formation name (default: grid, the paper's for N = 4)")
    parser.add_argument("--trajectory", default=None, help="leader trajectory (default: straight)")
    parser.add_argument("--max-steps", type=_positive_int, default=None, help="episode length (default 1200)")
    parser.add_argument("--observe-plan", action="store_true",
                        help="add the cascade plan (P.O.P, role, predecessor) to observations")
    parser.add_argument("--no-last-action", action="store_true",
                        help="leave the agent's own last action out of its observation (better for imitation)")
    parser.add_argument("--dtype", choices=["float64", "float32"], default=None,
                        help="floating-point type of the simulation (default: float64; float32 is faster at large "
                             "batches)")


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
    _add_config_options(roll)
    roll.add_argument("--record", default=None, help="write the episodes to FILE.mp4 or FILE.gif")
    roll.add_argument("--json", default=None, help="write {'episodes': [...], 'summary': {...}} to FILE")
    train = sub.add_parser("train", help="train a policy: PPO, behaviour cloning or DAgger against the expert")
    train.add_argument("algo", choices=["ppo", "bc", "dagger", "rllib"])
    budget = train.add_mutually_exclusive_group()
    budget.add_argument("--timesteps", type=_positive_int, default=None,
                        help="PPO: SB3 timesteps (default 1e6); rllib: env steps sampled (default 1e6)")
    budget.add_argument("--episodes", type=_positive_int, default=None, help="BC: expert episodes (default 200)")
    budget.add_argument("--iterations", type=_positive_int, default=None, help="DAgger: iterations (default 10)")
    train.add_argument("--init", default=None, help="saved model to start from (fine-tuning)")
    train.add_argument("--out", default=None, help="output folder (default: runs/<algo>)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--view", choices=["shared", "central"], default=None,
                       help="one policy shared by all followers, or one centralized policy (default: shared)")
    _add_config_options(train)
    train.add_argument("--no-progress", action="store_true", help="hide SB3's progress bar")
    train.add_argument("--env-runners", type=int, default=2, help="rllib: env runner processes (default 2)")
    train.add_argument("--learners", type=int, default=0, help="rllib: remote learners (0: one local learner)")
    train.add_argument("--address", default=None, help="rllib: Ray cluster to join ('auto', 'ray://host:10001'); "
                                                       "none starts a local instance")

    ev = sub.add_parser("evaluate", help="score a policy on seeded episodes, against the expert on the same ones")
    ev.add_argument("--policy", default="expert",
                    help="expert | hybrid | vr | random | PATH of a saved SB3 model | "
                         "rllib:PATH of an RLlib checkpoint")
    ev.add_argument("--episodes", type=_positive_int, default=20)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--record", default=None, help="folder for episode_<i>.mp4 of the first episode and "
                                                   "trajectories.png")
    ev.add_argument("--json", default=None, help="write {'episodes', 'summary', 'normalized'} to FILE")
    _add_config_options(ev)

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
                                ("trajectory", getattr(args, "trajectory", None)),
                                ("max_steps", getattr(args, "max_steps", None)),
                                ("observe_plan", getattr(args, "observe_plan", None) or None),
                                ("observe_last_action", False if getattr(args, "no_last_action", False) else None),
                                ("dtype", getattr(args, "dtype", None)))
              if v is not None}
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


def _train(args: argparse.Namespace) -> int:
    import json

    config = config_from_args(args)
    out = args.out or f"runs/{args.algo}"
    view = {} if args.view is None else {"view": args.view}
    if args.algo == "rllib":
        if args.episodes or args.iterations:
            raise ValueError("train rllib takes --timesteps, not --episodes or --iterations")
        from .rllib_ppo import train_rllib

        result = train_rllib(config, out, args.timesteps or 1_000_000, env_runners=args.env_runners,
                             learners=args.learners, address=args.address, seed=args.seed)
        result.pop("history", None)
    elif args.algo == "ppo":
        if args.episodes or args.iterations:
            raise ValueError("train ppo takes --timesteps, not --episodes or --iterations")
        from .ppo import train_ppo

        result = train_ppo(config, out, args.timesteps or 1_000_000, seed=args.seed, init=args.init,
                           progress_bar=not args.no_progress, **view)
    elif args.algo == "bc":
        if args.timesteps or args.iterations:
            raise ValueError("train bc takes --episodes, not --timesteps or --iterations")
        from .imitation import train_bc

        result = train_bc(config, out, episodes=args.episodes, seed=args.seed, init=args.init, **view)
    else:
        if args.timesteps or args.episodes:
            raise ValueError("train dagger takes --iterations, not --timesteps or --episodes")
        from .imitation import train_dagger

        result = train_dagger(config, out, iterations=args.iterations, seed=args.seed, init=args.init, **view)
    print(json.dumps(result, indent=2, default=str))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .evaluation import evaluate, evaluate_batched, format_episodes, normalize_by_expert, write_json

    config = config_from_args(args)
    record = None if args.record is None else Path(args.record)
    result = evaluate(config, args.policy, episodes=args.episodes, seed=args.seed, record=record)
    expert = evaluate_batched(config, "expert", args.episodes, args.seed)["summary"]
    random = evaluate_batched(config, "random", args.episodes, args.seed)["summary"]
    result["normalized"] = normalize_by_expert(result["summary"], expert, random)
    print(format_episodes(result))
    n = result["normalized"]
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    print(f"against the expert on the same episodes: success {fmt(n['success_vs_expert'])}, "
          f"return {fmt(n['return_vs_expert'])} (0 = random actions', 1 = the expert's)")
    if record is not None:
        from .figures import plot_trajectories

        png = plot_trajectories(result["trajectory_episode0"], result["slots_end_episode0"],
                                record / "trajectories.png", title=f"{args.policy}, seed {args.seed}")
        print(f"wrote {record}/episode_0.mp4 and {png}")
    if args.json:
        print(f"wrote {write_json(result, args.json)}")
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
    handlers = {"reproduce": _reproduce, "rollout": _rollout, "bench": _bench, "train": _train,
                "evaluate": _evaluate}
    try:
        return handlers[args.command](args)
    except ValueError as exc:  # bad input: one clear line, not a traceback
        print(f"cascade-formation {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
