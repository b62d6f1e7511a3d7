"""The ``cascade-formation`` command line."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import Sequence

__all__ = ["main", "build_parser"]

BUILTIN_POLICIES = ("expert", "hybrid", "vr", "random")  # as training.evaluation's, without importing it


class _Parser(argparse.ArgumentParser):
    """argparse's parser, its errors on one line (no usage block): ``prog: error: argument --flag: why``."""

    def error(self, message: str):
        text = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {text} (see {self.prog} --help)\n")


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


_positive_int = _int_at_least(1)
_non_negative_int = _int_at_least(0)


def _add_config_options(parser: argparse.ArgumentParser) -> None:
    """The scenario options every env-driving command takes (see :func:`config_from_args`)."""
    parser.add_argument("--n-followers", type=_positive_int, default=None, help="followers N (default: 4)")
    parser.add_argument("--formation", default=None, help="formation name (default: grid, the paper's for N = 4)")
    parser.add_argument("--trajectory", default=None, help="leader trajectory (default: straight)")
    parser.add_argument("--max-steps", type=_positive_int, default=None,
                        help="episode length in steps (default: the config's max_steps)")
    parser.add_argument("--observe-plan", action="store_true",
                        help="add the cascade plan (P.O.P, role, predecessor) to observations")
    parser.add_argument("--no-last-action", action="store_true",
                        help="leave the agent's own last action out of its observation (better for imitation)")
    parser.add_argument("--dtype", choices=["float64", "float32"], default=None,
                        help="floating-point type of the simulation (default: float64; float32 is faster at large "
                             "batches)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cascade-formation", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser("reproduce", help="compare VR-only, hybrid and cascade on the paper's scenario "
                                           "and on random initial distributions")
    rep.add_argument("--out", default="runs/reproduce", help="output folder (default: %(default)s)")
    rep.add_argument("--episodes", type=_positive_int, default=200,
                     help="random initial distributions (default: %(default)s)")
    rep.add_argument("--seed", type=_non_negative_int, default=0,
                     help="seed of the random distributions (default: %(default)s)")
    rep.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    roll = sub.add_parser("rollout", help="run a policy on the gym env, print a table per episode and a summary")
    roll.add_argument("--policy", default="expert", help="expert | hybrid | vr | random | PATH of a saved model "
                                                         "(default: %(default)s)")
    roll.add_argument("--episodes", type=_positive_int, default=5, help="episodes (default: %(default)s)")
    roll.add_argument("--seed", type=_non_negative_int, default=0, help="episode i starts from reset(seed=SEED + i)")
    _add_config_options(roll)
    roll.add_argument("--record", default=None, help="write the episodes to FILE.mp4 or FILE.gif, or to a FOLDER "
                                                     "(no suffix) as episode_0.mp4")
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
    train.add_argument("--seed", type=_non_negative_int, default=0)
    train.add_argument("--view", choices=["shared", "central"], default=None,
                       help="one policy shared by all followers, or one centralized policy (default: shared)")
    _add_config_options(train)
    train.add_argument("--no-progress", action="store_true", help="hide SB3's progress bar")
    train.add_argument("--env-runners", type=_positive_int, default=2, help="rllib: env runner processes (default 2)")
    train.add_argument("--learners", type=_non_negative_int, default=0,
                       help="rllib: remote learners (0: one local learner)")
    train.add_argument("--address", default=None, help="rllib: Ray cluster to join ('auto', 'ray://host:10001'); "
                                                       "none starts a local instance")

    ev = sub.add_parser("evaluate", help="score a policy on seeded episodes, against the expert on the same ones")
    ev.add_argument("--policy", default="expert",
                    help="expert | hybrid | vr | random | PATH of a saved SB3 model | "
                         "rllib:PATH of an RLlib checkpoint")
    ev.add_argument("--episodes", type=_positive_int, default=20)
    ev.add_argument("--seed", type=_non_negative_int, default=0)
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
    """The config the command-line options ask for (defaults where absent).

    A value the config refuses raises its ValueError, prefixed with the flag
    that gave it (``argument --n-followers: n_followers must be ...``).
    """
    from cascade_env.core.config import CascadeFormationConfig

    kwargs = {k: v for k, v in (("n_followers", getattr(args, "n_followers", None)),
                                ("formation", getattr(args, "formation", None)),
                                ("trajectory", getattr(args, "trajectory", None)),
                                ("max_steps", getattr(args, "max_steps", None)),
                                ("observe_plan", getattr(args, "observe_plan", None) or None),
                                ("observe_last_action", False if getattr(args, "no_last_action", False) else None),
                                ("dtype", getattr(args, "dtype", None)))
              if v is not None}
    try:
        return CascadeFormationConfig(**kwargs)
    except ValueError as exc:
        text = str(exc)
        named = [k for k in ("n_followers", "formation", "trajectory", "max_steps", "dtype")
                 if k in kwargs and k in text]
        if named:  # the field the message names first
            first = min(named, key=text.index)
            raise ValueError(f"argument --{first.replace('_', '-')}: {text}") from None
        raise


def _have_module(name: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # ValueError: a module set to None in sys.modules
        return False


_NEEDS_RAY = "needs Ray RLlib, which is not installed (pip install 'cascade-formation[distributed]')"


def _check_model_path(spec: str, flag: str, rllib: bool = True) -> None:
    """Refuse, naming ``flag``, a ``--policy``/``--init`` that names no saved model, before any work."""
    import zipfile

    if rllib and spec in BUILTIN_POLICIES:
        return
    if rllib and spec.startswith("rllib:"):
        if not _have_module("ray"):
            raise ValueError(f"argument {flag}: {spec!r} {_NEEDS_RAY}")
        folder = Path(spec[len("rllib:"):])
        if not folder.is_dir():
            raise ValueError(f"argument {flag}: no RLlib checkpoint folder at {str(folder)!r}")
        return
    path = Path(spec)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.exists():
        accepted = (f"the policy must be one of {', '.join(BUILTIN_POLICIES)}, the path of a saved model (.zip) "
                    "or rllib:PATH" if rllib else "must be the path of a saved model (.zip)")
        raise ValueError(f"argument {flag}: {accepted}; there is no file {spec!r}")
    if path.is_dir():
        inside = " (it holds model.zip: give that)" if (path / "model.zip").is_file() else ""
        raise ValueError(f"argument {flag}: {spec!r} is a folder, not a saved model (.zip){inside}")
    try:
        with zipfile.ZipFile(path) as archive:
            ok = "data" in archive.namelist()  # what SB3's save writes first: the model's settings
    except (OSError, zipfile.BadZipFile):
        ok = False
    if not ok:
        raise ValueError(f"argument {flag}: {spec!r} is not a saved model (a .zip written by "
                         "'cascade-formation train' or SB3's save)")


def _check_file(flag: str, path: str | None) -> None:
    from cascade_env.io import check_writable_file

    if path is not None:
        why = check_writable_file(path)
        if why:
            raise ValueError(f"argument {flag}: cannot write {path!r}: {why}")


def _check_folder(flag: str, path: str | None) -> None:
    from cascade_env.io import check_writable_dir

    if path is not None:
        why = check_writable_dir(path)
        if why:
            raise ValueError(f"argument {flag}: cannot write into {path!r}: {why}")


def _check_args(args: argparse.Namespace) -> None:
    """Every input and output path checked before any work starts: one ValueError naming the flag."""
    from cascade_env.video import VIDEO_SUFFIXES

    command = args.command
    if command in ("rollout", "evaluate"):
        _check_model_path(args.policy, "--policy")
    if command == "train":
        if args.algo == "rllib" and not _have_module("ray"):
            raise ValueError(f"argument algo: train rllib {_NEEDS_RAY}")
        if args.init is not None:
            _check_model_path(args.init, "--init", rllib=False)
        _check_folder("--out", args.out or f"runs/{args.algo}")
    if command == "reproduce":
        _check_folder("--out", args.out)
    if getattr(args, "json", None) is not None:
        _check_file("--json", args.json)
    record = getattr(args, "record", None)
    if record is not None:
        suffix = Path(record).suffix.lower()
        is_folder = Path(record).is_dir()
        if command == "rollout":
            if suffix in VIDEO_SUFFIXES and not is_folder:
                _check_file("--record", record)
            elif suffix == "" or is_folder:
                _check_folder("--record", record)
            else:
                raise ValueError(f"argument --record: must end in {' or '.join(VIDEO_SUFFIXES)} (one file) or be a "
                                 f"folder without a suffix (episode_<i>.mp4 in it), got {record!r}")
        else:  # evaluate: a folder for episode_0.mp4 and trajectories.png
            if suffix in VIDEO_SUFFIXES and not is_folder:
                raise ValueError(f"argument --record: evaluate writes episode_0.mp4 and trajectories.png into a "
                                 f"folder; give a folder, got {record!r}")
            _check_folder("--record", record)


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


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that partly written outputs are removed on the way out."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; every error is one line on stderr.

    Exit status 2: bad input (argparse's convention), found before any work
    where it can be (paths, policies, config); 1: an OS error during the work
    (disk full, ...); 130 / 143: interrupted by SIGINT / SIGTERM. Outputs are
    written atomically, so none of these leaves a half-written file.
    """
    args = build_parser().parse_args(argv)
    handlers = {"reproduce": _reproduce, "rollout": _rollout, "bench": _bench, "train": _train,
                "evaluate": _evaluate}
    prog = f"cascade-formation {args.command}"
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread: signals stay as they are
        previous = None
    try:
        _check_args(args)
        return handlers[args.command](args)
    except ValueError as exc:  # bad input: one clear line, not a traceback
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; no output was left half-written", file=sys.stderr)
        return 130
    except _Terminated:
        print(f"{prog}: terminated; no output was left half-written", file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
