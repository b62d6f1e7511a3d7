"""The ``cascade-formation`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cascade_env.core.config import observation_fields

from . import interrupts
from .cli_checks import UsageError, check_args
from .cli_config import add_config_options, config_changes, config_from_args, merge_config
from .interrupts import _Terminated

__all__ = ["main", "build_parser", "UsageError", "config_from_args", "merge_config", "config_changes"]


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


class _Refuse(argparse.Action):
    """An option another subcommand takes: refused with where it belongs (not silently accepted and ignored)."""

    def __init__(self, option_strings, dest, message: str = "", **kwargs):
        kwargs.setdefault("nargs", "?")
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kwargs)
        self.message = message

    def __call__(self, parser, namespace, values, option_string=None):
        # Refused by training.cli_checks.check_args, as bad input found before any work (status 2, one line).
        if getattr(namespace, "refused", None) is None:
            namespace.refused = f"argument {option_string}: {self.message}"


# Each train subcommand's own options beyond the shared ones; what another one offered is refused by name.
_TRAIN_BUDGET = {"ppo": "--timesteps", "bc": "--episodes (or --dataset)", "dagger": "--iterations",
                 "rllib": "--timesteps"}
_TRAIN_OWN = {"ppo": ("--timesteps", "--init", "--view", "--set", "--no-progress", "--tasks"),
              "bc": ("--episodes", "--dataset", "--root", "--init", "--view", "--set", "--tasks"),
              "dagger": ("--iterations", "--init", "--view", "--set", "--tasks"),
              "rllib": ("--timesteps", "--env-runners", "--learners", "--address")}


# training.tasks.PRESETS' names
def _task_presets() -> tuple[str, ...]:
    from .tasks import PRESETS  # numpy and the core only: cheap beside argparse

    return tuple(PRESETS)


TASK_PRESETS = _task_presets()
_TASKS_HELP = (f"a task set: a preset ({', '.join(TASK_PRESETS)}) or a JSON file of cells "
               "({'name': ..., 'cells': [{'n_followers': 4, 'formation': 'grid', 'trajectory': 'straight'}, ...]})")


_FILTER_HELP = ("a model's actions low-passed, u = ALPHA u_prev + (1 - ALPHA) pi(obs), ALPHA in [0, 1); "
                "0: the policy's own actions. Default: the model's record's (benchmarks/generalist.py "
                "writes its --action-filter there), else 0")


def _filter_alpha(text: str) -> float:
    """``--action-filter``: a number in ``[0, 1)``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1), got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1) (0: no filter), got {text!r}")
    return value


def _settings_item(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--set``, VALUE read as JSON where it is JSON (numbers, true/false, lists), else a string."""
    import json

    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"must be KEY=VALUE (e.g. learning_rate=1e-4 or net_arch=[64,64]), "
                                         f"got {text!r}")
    try:
        value = json.loads(raw)
    except ValueError:
        value = raw
    return key.strip(), value


def _settings_epilog(algo: str) -> str | None:
    """The settings ``train ALGO --set`` takes, one line each, from the settings' own fields."""
    from .settings import SETTINGS, settings_help

    if algo not in SETTINGS:
        return None
    # Without the defaults: a broken hyperparameters.json must not break --help.
    lines = settings_help(algo, defaults=False)
    return "settings (--set NAME=VALUE; defaults in training/hyperparameters.json):\n  " + "\n  ".join(
        line.replace("%", "%%") for line in lines)


def _add_train_parser(algos, algo: str, help_text: str) -> argparse.ArgumentParser:
    p = algos.add_parser(algo, help=help_text, epilog=_settings_epilog(algo),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    own = _TRAIN_OWN[algo]
    if algo in ("ppo", "rllib"):
        p.add_argument("--timesteps", type=_positive_int, default=None,
                       help="SB3 timesteps (default 1e6)" if algo == "ppo" else "env steps sampled (default 1e6)")
    if algo == "bc":
        data = p.add_mutually_exclusive_group()
        data.add_argument("--episodes", type=_positive_int, default=None,
                          help="live expert episodes (default: the settings' episodes, 200)")
        data.add_argument("--dataset", default=None, metavar="NAME",
                          help="train on the Minari dataset NAME ('cascade-formation dataset' writes one); its "
                               "config is the model's")
        p.add_argument("--root", default=None, metavar="DIR",
                       help="folder of Minari datasets (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets)")
    if algo == "dagger":
        p.add_argument("--iterations", type=_positive_int, default=None, help="iterations (default 10)")
    if "--init" in own:
        p.add_argument("--init", default=None, help="saved model to start from (fine-tuning); its config is used")
        p.add_argument("--view", choices=["shared", "central"], default=None,
                       help="one policy shared by all followers, or one centralized policy (default: shared)")
        p.add_argument("--set", dest="settings", action="append", type=_settings_item, default=[],
                       metavar="KEY=VALUE",
                       help=f"a setting of training/hyperparameters.json's [{algo}] section, VALUE as JSON "
                            "(--set learning_rate=1e-4 --set net_arch=[64,64]); an unknown KEY is refused")
    if "--tasks" in own:
        p.add_argument("--tasks", default=None, metavar="SET", help=_TASKS_HELP + "; train one policy on all its "
                       "cells (the budget's episodes or fleets spread over them; the config options are the cells' "
                       "base). Default: the task set of --init's model where it has one")
        p.add_argument("--redraw", action="store_true",
                       help="batch the task set's cells of one team size together, each episode re-drawing its "
                            "formation and path (the task set's 'redraw'), rather than one sub-batch per cell")
    p.add_argument("--out", default=None, help=f"output folder (default: runs/{algo})")
    p.add_argument("--seed", type=_non_negative_int, default=0)
    add_config_options(p)
    if algo == "ppo":
        p.add_argument("--no-progress", action="store_true", help="hide SB3's progress bar")
    if algo == "rllib":
        p.add_argument("--env-runners", type=_positive_int, default=2, help="env runner processes (default 2)")
        p.add_argument("--learners", type=_non_negative_int, default=0,
                       help="remote learners (0: one local learner)")
        p.add_argument("--address", default=None, help="Ray cluster to join ('auto', 'ray://host:10001'); "
                                                       "none starts a local instance")
    for other, options in _TRAIN_OWN.items():
        for option in options:
            if option in own or option in p._option_string_actions:
                continue
            if option in ("--timesteps", "--episodes", "--iterations", "--dataset"):
                message = f"train {algo} takes {_TRAIN_BUDGET[algo]}, not {option}"
            else:
                message = f"train {algo} takes no {option} (an option of train {other})"
            p.add_argument(option, action=_Refuse, message=message)
    return p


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
    model_config = ("; a saved model brings the config it was trained with (its training.json), which these "
                    "options change only where they say so: the fields it observes and acts with ("
                    + ", ".join(observation_fields()) + ") must agree with it")
    roll = sub.add_parser("rollout", help="run a policy on the gym env, print a table per episode and a summary")
    roll.add_argument("--policy", default="expert", help="expert | hybrid | vr | random | PATH of a saved model | "
                                                         "pretrained:NAME of a model shipped in the package "
                                                         "(default: %(default)s)" + model_config)
    roll.add_argument("--episodes", type=_positive_int, default=5, help="episodes (default: %(default)s)")
    roll.add_argument("--seed", type=_non_negative_int, default=0, help="episode i starts from reset(seed=SEED + i)")
    add_config_options(roll)
    roll.add_argument("--record", default=None, help="write the episodes to FILE.mp4 or FILE.gif, or to a FOLDER "
                                                     "(no suffix) as episode_0.mp4")
    roll.add_argument("--json", default=None, help="write {'episodes': [...], 'summary': {...}} to FILE")
    roll.add_argument("--action-filter", type=_filter_alpha, default=None, metavar="ALPHA", help=_FILTER_HELP)

    train = sub.add_parser("train", help="train a policy: PPO, behaviour cloning or DAgger against the expert, or "
                                         "RLlib's PPO; each writes the config and its settings with the model")
    algos = train.add_subparsers(dest="algo", required=True, metavar="algo",
                                 help="ppo | bc | dagger | rllib (each with its own options: train ALGO --help)")
    _add_train_parser(algos, "ppo", "PPO (stable-baselines3), from scratch or fine-tuning --init")
    _add_train_parser(algos, "bc", "behaviour cloning of the expert, on live episodes or a Minari --dataset")
    _add_train_parser(algos, "dagger", "DAgger against the expert")
    _add_train_parser(algos, "rllib", "multi-agent PPO on Ray RLlib (the distributed extra)")

    ev = sub.add_parser("evaluate", help="score a policy on seeded episodes, against the expert on the same ones")
    ev.add_argument("--policy", default="expert",
                    help="expert | hybrid | vr | random | PATH of a saved SB3 model | pretrained:NAME of a model "
                         "shipped in the package | rllib:PATH of an RLlib checkpoint" + model_config)
    ev.add_argument("--episodes", type=_positive_int, default=20)
    ev.add_argument("--seed", type=_non_negative_int, default=0)
    ev.add_argument("--record", default=None, help="folder for episode_<i>.mp4 of the first episode and "
                                                   "trajectories.png")
    ev.add_argument("--json", default=None, help="write {'episodes', 'summary', 'normalized'} to FILE; with a task "
                                                 "set, the per-cell table")
    ev.add_argument("--tasks", default=None, metavar="SET",
                    help=_TASKS_HELP + "; score the policy and the expert on --episodes seeded episodes of every "
                         "cell. Default: the task set a model was trained on, unless --n-followers, --formation, "
                         "--trajectory or --record ask for one config")
    ev.add_argument("--figure", default=None, metavar="FILE",
                    help="with a task set: draw the per-cell table, ratios to the expert, as a heat map "
                         "(.png, .pdf or .svg)")
    ev.add_argument("--action-filter", type=_filter_alpha, default=None, metavar="ALPHA", help=_FILTER_HELP)
    add_config_options(ev)

    data = sub.add_parser("dataset", help="write a Minari dataset of expert (or hybrid, VR-only) episodes, for "
                                          "'train bc --dataset' and any Minari user")
    data.add_argument("--policy", choices=["expert", "hybrid", "vr"], default="expert",
                      help="the controller recorded (default: %(default)s)")
    data.add_argument("--episodes", type=_positive_int, default=200, help="episodes (default: %(default)s)")
    data.add_argument("--seed", type=_non_negative_int, default=0, help="episode i starts from reset(seed=SEED + i)")
    data.add_argument("--out", required=True, metavar="NAME",
                      help="the dataset's Minari ID, [namespace/]name-v<version> (cascade-formation/expert-v0)")
    data.add_argument("--root", default=None, metavar="DIR",
                      help="folder of Minari datasets the dataset goes into, as DIR/NAME (default: "
                           "$MINARI_DATASETS_PATH, else ~/.minari/datasets, as Minari has it)")
    data.add_argument("--format", choices=["hdf5", "arrow"], default="hdf5", help="Minari's storage format "
                                                                                   "(default: %(default)s)")
    add_config_options(data)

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


def _say_config(args: argparse.Namespace) -> None:
    task_set = getattr(args, "task_set", None)
    if task_set is not None:
        print(f"task set {task_set.name!r} ({len(task_set)} cells) from {args.task_set_source}: "
              + ", ".join(task_set.cell_names[:8]) + (", ..." if len(task_set) > 8 else ""))
    if args.config_source is not None:
        c = args.config
        what = "base config" if task_set is not None else "config"
        print(f"{what} from {args.config_source}: observe_plan={c.observe_plan}, observe_last_action="
              f"{c.observe_last_action}, n_followers={c.n_followers}, formation={c.formation!r}, "
              f"trajectory={c.trajectory!r}{' (mirrored)' if c.mirror_trajectory else ''}"
              f"{f' x {c.trajectory_scale:g}' if c.trajectory_scale != 1.0 else ''}, max_steps={c.max_steps}, "
              f"slot_assignment={c.slot_assignment!r}")


def _rollout(args: argparse.Namespace) -> int:
    from .evaluation import evaluate, format_episodes, write_json

    _say_config(args)
    result = evaluate(args.config, args.policy, episodes=args.episodes, seed=args.seed,
                      record=args.record, progress=False, action_filter_alpha=args.action_filter)
    print(format_episodes(result))
    if args.json:
        print(f"wrote {write_json(result, args.json)}")
    if args.record:
        print(f"wrote {args.record}")
    return 0


def _train(args: argparse.Namespace) -> int:
    import json

    from .bc import train_bc
    from .dagger import train_dagger

    config = args.config
    _say_config(args)
    out = args.out or f"runs/{args.algo}"
    if args.algo == "rllib":
        from .rllib_ppo import train_rllib

        result = train_rllib(config, out, args.timesteps or 1_000_000, env_runners=args.env_runners,
                             learners=args.learners, address=args.address, seed=args.seed)
        result.pop("history", None)
    elif args.algo == "ppo":
        from .ppo import train_ppo

        result = train_ppo(config, out, args.timesteps or 1_000_000, seed=args.seed, init=args.init,
                           progress_bar=not args.no_progress, tasks=args.task_set, **args.settings_changes)
    elif args.algo == "bc":
        if args.dataset is not None:
            result = train_bc(config, out, seed=args.seed, init=args.init, dataset=args.dataset, root=args.root,
                              **args.settings_changes)
        else:
            result = train_bc(config, out, episodes=args.episodes, seed=args.seed, init=args.init,
                              tasks=args.task_set, **args.settings_changes)
        result.pop("curve", None)
    else:
        result = train_dagger(config, out, iterations=args.iterations, seed=args.seed, init=args.init,
                              tasks=args.task_set, **args.settings_changes)
    print(json.dumps(result, indent=2, default=str))
    return 0


def _dataset(args: argparse.Namespace) -> int:
    import json

    from .datasets import write_expert_dataset

    result = write_expert_dataset(args.config, args.out, args.episodes, seed=args.seed, policy=args.policy,
                                  root=args.root, data_format=args.format)
    print(json.dumps(result, indent=2))
    root = "" if args.root is None else f" --root {args.root}"
    print(f"wrote {result['path']}; train on it: cascade-formation train bc --dataset {args.out}{root}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .evaluation import evaluate, evaluate_batched, format_episodes, normalize_by_expert, write_json

    config = args.config
    _say_config(args)
    if args.task_set is not None:
        return _evaluate_tasks(args)
    record = None if args.record is None else Path(args.record)
    result = evaluate(config, args.policy, episodes=args.episodes, seed=args.seed, record=record,
                      action_filter_alpha=args.action_filter)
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


def _evaluate_tasks(args: argparse.Namespace) -> int:
    from .task_evaluation import draw_task_heatmap, evaluate_tasks, format_task_table, write_task_table

    result = evaluate_tasks(args.policy, args.task_set, args.config, episodes=args.episodes, seed=args.seed,
                            action_filter_alpha=args.action_filter)
    print(format_task_table(result))
    if args.json:
        print(f"wrote {write_task_table(result, args.json)}")
    if args.figure:
        print(f"wrote {draw_task_heatmap(result, args.figure)}")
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
    """Run one command; every error is one line on stderr.

    Exit status 2: bad input (argparse's convention), found before any work
    (paths, policies, model files, config, settings: :class:`UsageError`); 1:
    an OS error during the work (disk full, a failed recording, ...); 130 / 143:
    interrupted by SIGINT / SIGTERM. Outputs are written atomically, so none of
    these leaves a half-written file. Any other exception is a bug and shows its
    traceback.
    """
    args = build_parser().parse_args(argv)
    handlers = {"reproduce": _reproduce, "rollout": _rollout, "bench": _bench, "train": _train,
                "evaluate": _evaluate, "dataset": _dataset}
    prog = " ".join(["cascade-formation", args.command] + ([args.algo] if getattr(args, "algo", None) else []))
    previous = interrupts.install_handlers()
    try:
        check_args(args)
        return handlers[args.command](args)
    except UsageError as exc:  # bad input: one clear line, not a traceback
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        interrupts.mark_caught()
        print(f"{prog}: interrupted; no output was left half-written", file=sys.stderr)
        return 130
    except _Terminated:
        interrupts.mark_caught()
        print(f"{prog}: terminated; no output was left half-written", file=sys.stderr)
        return 143
    finally:
        interrupts.restore_handlers(previous, leaving=argv is None)


if __name__ == "__main__":
    sys.exit(main())
