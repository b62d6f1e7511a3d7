"""The ``cascade-formation`` command line."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main", "build_parser", "UsageError"]

BUILTIN_POLICIES = ("expert", "hybrid", "vr", "random")  # as training.evaluation's, without importing it


class UsageError(ValueError):
    """Bad input to the command line, found by its checks before any work: one line, exit status 2.

    :func:`main` reports only these (and OS errors) on one line; any other
    exception (a bug) shows its traceback. The checks (:func:`_check_args`)
    turn the ValueErrors of the config's, the settings' and the files' own
    validation into this, prefixed with the flag that gave the value.
    """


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


def _names(text: str) -> tuple[str, ...]:
    """A comma-separated list of names (``wedge,line``); empty items are refused."""
    names = tuple(item.strip() for item in text.split(","))
    if not all(names):
        raise argparse.ArgumentTypeError(f"expected names separated by commas, got {text!r}")
    return names


def _add_config_options(parser: argparse.ArgumentParser) -> None:
    """The scenario options every env-driving command takes (see :func:`config_from_args`)."""
    parser.add_argument("--n-followers", type=_positive_int, default=None, help="followers N (default: 4)")
    parser.add_argument("--formation", default=None, help="formation name (default: grid, the paper's for N = 4)")
    parser.add_argument("--trajectory", default=None, help="leader trajectory (default: straight)")
    parser.add_argument("--mirror-trajectory", action="store_const", const=True, default=None,
                        help="reflect the leader's path: it turns right where it would turn left")
    parser.add_argument("--trajectory-scale", type=float, default=None, metavar="S",
                        help="the leader path's lengths times S, turning 1/S times as sharply (default: 1)")
    parser.add_argument("--formation-variants", type=_names, default=None, metavar="NAME,...",
                        help="further formations each episode may draw (with the --formation; default: none)")
    parser.add_argument("--path-variants", type=_names, default=None, metavar="PATH,...",
                        help="further leader paths each episode may draw, named TRAJECTORY[-mirrored][-xSCALE] "
                             "(circle-mirrored-x0.6; default: none)")
    parser.add_argument("--max-steps", type=_positive_int, default=None,
                        help="episode length in steps (default: the config's max_steps)")
    parser.add_argument("--observe-plan", action="store_true",
                        help="add the cascade plan (P.O.P, role, predecessor) to observations")
    parser.add_argument("--observe-slot-motion", action="store_true",
                        help="add the own slot's reference speed and turn rate to observations")
    parser.add_argument("--no-last-action", action="store_true",
                        help="leave the agent's own last action out of its observation (better for imitation)")
    parser.add_argument("--dtype", choices=["float64", "float32"], default=None,
                        help="floating-point type of the simulation (default: float64; float32 is faster at large "
                             "batches)")


class _Refuse(argparse.Action):
    """An option another subcommand takes: refused with where it belongs (not silently accepted and ignored)."""

    def __init__(self, option_strings, dest, message: str = "", **kwargs):
        kwargs.setdefault("nargs", "?")
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kwargs)
        self.message = message

    def __call__(self, parser, namespace, values, option_string=None):
        # Refused by _check_args, as bad input found before any work (status 2, one line).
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
# The options a task set's cells set themselves, refused beside --tasks.
_CELL_FLAGS = (("--n-followers", "n_followers"), ("--formation", "formation"), ("--trajectory", "trajectory"),
               ("--mirror-trajectory", "mirror_trajectory"), ("--trajectory-scale", "trajectory_scale"),
               ("--formation-variants", "formation_variants"), ("--path-variants", "path_variants"))


_FILTER_HELP = ("a model's actions low-passed, u = ALPHA u_prev + (1 - ALPHA) pi(obs), ALPHA in [0, 1); "
                "0: the policy's own actions. Default: the model's record's (the shipped generalist's is 0.8), "
                "else 0")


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


def _add_train_parser(algos, algo: str, help_text: str) -> argparse.ArgumentParser:
    p = algos.add_parser(algo, help=help_text)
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
    _add_config_options(p)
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
                    "options change only where they say so: --observe-plan and --no-last-action must agree with it")
    roll = sub.add_parser("rollout", help="run a policy on the gym env, print a table per episode and a summary")
    roll.add_argument("--policy", default="expert", help="expert | hybrid | vr | random | PATH of a saved model | "
                                                         "pretrained:NAME of a model shipped in the package "
                                                         "(default: %(default)s)" + model_config)
    roll.add_argument("--episodes", type=_positive_int, default=5, help="episodes (default: %(default)s)")
    roll.add_argument("--seed", type=_non_negative_int, default=0, help="episode i starts from reset(seed=SEED + i)")
    _add_config_options(roll)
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
    _add_config_options(ev)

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
    _add_config_options(data)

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
                                ("mirror_trajectory", getattr(args, "mirror_trajectory", None)),
                                ("trajectory_scale", getattr(args, "trajectory_scale", None)),
                                ("formation_variants", getattr(args, "formation_variants", None)),
                                ("path_variants", getattr(args, "path_variants", None)),
                                ("max_steps", getattr(args, "max_steps", None)),
                                ("observe_plan", getattr(args, "observe_plan", None) or None),
                                ("observe_last_action", False if getattr(args, "no_last_action", False) else None),
                                ("observe_slot_motion", getattr(args, "observe_slot_motion", None) or None),
                                ("dtype", getattr(args, "dtype", None)))
              if v is not None}
    try:
        return CascadeFormationConfig(**kwargs)
    except ValueError as exc:
        text = str(exc)
        named = [k for k in ("n_followers", "formation_variants", "path_variants", "formation", "trajectory_scale",
                             "trajectory", "max_steps", "dtype")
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
    from .models import PRETRAINED_PREFIX, pretrained_files

    if spec.startswith(PRETRAINED_PREFIX):
        try:
            pretrained_files(spec[len(PRETRAINED_PREFIX):])
        except ValueError as exc:
            raise ValueError(f"argument {flag}: {exc}") from None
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
        accepted = (f"the policy must be one of {', '.join(BUILTIN_POLICIES)}, the path of a saved model (.zip), "
                    "pretrained:NAME or rllib:PATH" if rllib
                    else "must be the path of a saved model (.zip) or pretrained:NAME")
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
    from .models import model_file_problem

    problem = model_file_problem(path)
    if problem is not None:
        raise ValueError(f"argument {flag}: {spec!r} is not a usable saved model: {problem}")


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


_OBSERVATION_FLAGS = (("--observe-plan", "observe_plan", "observe_plan", True),
                      ("--no-last-action", "no_last_action", "observe_last_action", False),
                      ("--observe-slot-motion", "observe_slot_motion", "observe_slot_motion", True))
_SCENARIO_FLAGS = (("--n-followers", "n_followers"), ("--formation", "formation"), ("--trajectory", "trajectory"),
                   ("--mirror-trajectory", "mirror_trajectory"), ("--trajectory-scale", "trajectory_scale"),
                   ("--formation-variants", "formation_variants"), ("--path-variants", "path_variants"),
                   ("--max-steps", "max_steps"), ("--dtype", "dtype"))


def merge_config(base, args: argparse.Namespace, where: str, what: str = "the model", strict: bool = False):
    """``base`` (a model's or a dataset's config, read from ``where``) with the command line's options applied.

    The observation options must agree with ``base``: a model acts correctly only
    on the observations it was trained on, so ``--observe-plan`` for a model
    trained without the plan (or ``--no-last-action`` for one trained with it) is
    refused, naming both sides; left out, they are ``base``'s. The scenario
    options (``--n-followers``, ``--formation``, ``--trajectory``,
    ``--mirror-trajectory``, ``--trajectory-scale``, ``--max-steps``, ``--dtype``)
    change ``base`` where given (evaluating a model on another scenario), unless ``strict`` (a dataset: its episodes are
    what they are), where a value other than ``base``'s is refused too.
    """
    for flag, attr, field_name, flag_means in _OBSERVATION_FLAGS:
        given = bool(getattr(args, attr, False))
        if given and getattr(base, field_name) != flag_means:
            raise ValueError(f"argument {flag}: {what} was trained with {field_name}={getattr(base, field_name)} "
                             f"({where}), and {flag} asks for {field_name}={flag_means}; leave {flag} out: "
                             f"{what}'s config is used")
    changes = {}
    for flag, attr in _SCENARIO_FLAGS:
        value = getattr(args, attr, None)
        if value is None or value == getattr(base, attr):
            continue
        if strict:
            raise ValueError(f"argument {flag}: {value!r} here, but {what} holds {attr}={getattr(base, attr)!r} "
                             f"({where}); leave {flag} out: {what}'s config is used")
        changes[attr] = value
    if not changes:
        return base
    try:
        return base.replace(**changes)
    except ValueError as exc:
        text = str(exc)
        named = [flag for flag, attr in _SCENARIO_FLAGS if attr in changes and attr in text]
        prefix = f"argument {named[0]}: " if named else ""
        raise ValueError(f"{prefix}{text}") from None


def _model_config(args: argparse.Namespace, spec: str, flag: str):
    """The config to run the model ``spec`` on: its training record's with the options applied, else the options'.

    Returns ``(config, where)``, ``where`` naming the record read (``None`` for a
    built-in policy or a model without one, which the options alone configure).
    """
    from .models import config_from_dict, model_record, read_training_record

    args.model_record = None
    args.model_view = None
    if spec in BUILTIN_POLICIES:
        return config_from_args(args), None
    try:
        found = read_training_record(spec[len("rllib:"):]) if spec.startswith("rllib:") else model_record(spec)
    except ValueError as exc:
        raise ValueError(f"argument {flag}: {exc}") from None
    if found is None:
        config, where = config_from_args(args), None
    else:
        record, where = found
        args.model_record = found
        base = config_from_dict(record.get("config", {}), f"argument {flag}: {where}: ")
        config = merge_config(base, args, where)
    if not spec.startswith("rllib:"):
        args.model_view = _check_model_observations(spec, flag, config, where)
    return config, where


def _check_model_observations(spec: str, flag: str, config, where: str | None) -> str:
    """Load the model ``spec`` (a bad file: one line naming it) and check it takes ``config``'s observations.

    Returns its view (``"shared"`` or ``"central"``).
    """
    from cascade_env.core.task import observation_layout

    from .models import load_model, model_view, record_action_filter_alpha

    try:
        model = load_model(spec)
    except ValueError as exc:
        raise ValueError(f"argument {flag}: {exc}") from None
    obs_dim = len(observation_layout(config))
    try:
        record_action_filter_alpha(model)
    except ValueError as exc:
        raise ValueError(f"argument {flag}: {spec!r}: {exc}") from None
    try:
        return model_view(model, config, obs_dim)
    except ValueError:
        size = model.observation_space.shape
        if where is None:
            source = (f"it has no training record, so the options given configure it (observe_plan="
                      f"{config.observe_plan}, observe_last_action={config.observe_last_action}, observe_slot_motion="
                      f"{config.observe_slot_motion}, n_followers={config.n_followers}): give the options it was "
                      "trained with (--observe-plan, --no-last-action, --observe-slot-motion, --n-followers)")
        else:
            source = f"its record ({where}) disagrees with the model itself"
        raise ValueError(f"argument {flag}: the model {spec!r} takes observations of shape {size}, and this "
                         f"config's are ({obs_dim},) per follower ({config.n_followers * obs_dim},) for the fleet: "
                         f"{source}") from None


def _check_init_view(args: argparse.Namespace) -> None:
    """``--init``'s model's view (shared or central) against the one the settings ask for."""
    from .models import settings_for

    view = args.model_view
    asked = args.settings_changes.get("view")
    flag = "--view" if getattr(args, "view", None) is not None else "--set"
    if args.algo == "ppo":  # a fine-tune keeps its model's view
        if asked is not None and asked != view:
            raise ValueError(f"argument {flag}: view={asked!r}, but the model to fine-tune ({args.init}) is a {view} "
                             "policy: a fine-tune keeps its model's view; leave the view out")
        return
    wanted = settings_for(args.algo, **args.settings_changes).view
    if wanted != view:
        how = f"{flag} asks for" if asked is not None else "the settings' view is"
        raise ValueError(f"argument --init: the model {args.init!r} is a {view} policy, and {how} {wanted!r}; "
                         f"give --view {view}")


def _settings_changes(args: argparse.Namespace) -> dict:
    """``--set`` and ``--view`` as settings changes, validated against the algorithm's settings (before any work)."""
    from .models import settings_for

    changes = dict(getattr(args, "settings", None) or [])
    if getattr(args, "view", None) is not None:
        if "view" in changes and changes["view"] != args.view:
            raise ValueError(f"argument --view: {args.view!r} and --set view={changes['view']!r} disagree")
        changes["view"] = args.view
    try:
        settings_for(args.algo, **changes)
    except ValueError as exc:
        raise ValueError(f"argument --set: {exc}") from None
    return changes


def _check_args(args: argparse.Namespace) -> None:
    """Every input and output path, setting and config checked before any work starts: one UsageError naming the flag.

    Sets ``args.config`` (the config the command runs on) and ``args.config_source``.
    The validation's ValueErrors (the config's, the settings', the files') become
    :class:`UsageError`: these alone :func:`main` reports as bad input.
    """
    try:
        _check_args_of(args)
    except UsageError:
        raise
    except ValueError as exc:
        raise UsageError(str(exc)) from exc


def _check_args_of(args: argparse.Namespace) -> None:
    from cascade_env.video import VIDEO_SUFFIXES

    if getattr(args, "refused", None) is not None:
        raise ValueError(args.refused)
    command = args.command
    args.config_source = None
    args.task_set, args.task_set_source = None, None
    if command in ("rollout", "evaluate"):
        _check_model_path(args.policy, "--policy")
        if args.action_filter is not None and (args.policy in BUILTIN_POLICIES or args.policy.startswith("rllib:")):
            raise ValueError(f"argument --action-filter: filters a saved SB3 model's actions, and --policy is "
                             f"{args.policy!r}; leave --action-filter out")
        args.config, args.config_source = _model_config(args, args.policy, "--policy")
    if command == "evaluate":
        _check_evaluate_tasks(args)
    if command == "train":
        if args.algo == "rllib" and not _have_module("ray"):
            raise ValueError(f"argument algo: train rllib {_NEEDS_RAY}")
        _check_folder("--out", args.out or f"runs/{args.algo}")
        if args.algo != "rllib":
            args.settings_changes = _settings_changes(args)
        if getattr(args, "dataset", None) is not None:
            from .imitation import dataset_config

            _check_minari("--dataset")
            if args.root is not None and Path(args.root).exists() and not Path(args.root).is_dir():
                raise ValueError(f"argument --root: {args.root!r} is a file, not a folder of Minari datasets")
            try:
                data_config, where = dataset_config(args.dataset, args.root)
            except ValueError as exc:
                raise ValueError(f"argument --dataset: {exc}") from None
            args.config, args.config_source = merge_config(data_config, args, where, "the dataset", strict=True), where
        elif getattr(args, "init", None) is not None:
            _check_model_path(args.init, "--init", rllib=False)
            args.config, args.config_source = _model_config(args, args.init, "--init")
            _check_init_view(args)
        else:
            args.config = config_from_args(args)
        if args.algo != "rllib":
            _check_train_tasks(args)
            if args.algo == "ppo" and getattr(args, "init", None) is not None and args.task_set is not None:
                from .models import settings_for

                steps = settings_for("ppo", **args.settings_changes).finetune_imitation_steps
                if steps:
                    raise ValueError(f"argument --tasks: the fine-tune's expert imitation (finetune_imitation_steps="
                                     f"{steps}) takes one config, not a task set; add --set finetune_imitation_steps=0")
    if command == "dataset":
        from .imitation import check_dataset_id, dataset_root

        _check_minari("--out")
        try:
            check_dataset_id(args.out)
        except ValueError as exc:
            raise ValueError(f"argument --out: {exc}") from None
        from .imitation import _check_data_format

        try:
            _check_data_format(args.format)
        except ValueError as exc:
            raise ValueError(f"argument --format: {exc}") from None
        root = dataset_root(args.root)
        _check_folder("--root", str(root))
        if (root / args.out).exists():
            raise ValueError(f"argument --out: a dataset {args.out!r} exists already in {str(root)!r}; give another "
                             "name or version")
        args.config = config_from_args(args)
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


def _given_cell_flags(args: argparse.Namespace) -> list[str]:
    return [flag for flag, attr in _CELL_FLAGS if getattr(args, attr, None) is not None]


def _load_tasks_arg(args: argparse.Namespace, view: str | None = None):
    """``--tasks`` as a TaskSet, its cells checked on ``args.config`` (and ``view``); ValueError naming the flag."""
    from .tasks import configs_for, load_task_set

    given = _given_cell_flags(args)
    if given:
        raise ValueError(f"argument {given[0]}: --tasks {args.tasks} sets each cell's team size, formation and "
                         f"path; leave {given[0]} out")
    try:
        task_set = load_task_set(args.tasks)
        configs_for(task_set, args.config, view)
    except ValueError as exc:
        raise ValueError(f"argument --tasks: {exc}") from None
    return task_set


def _recorded_tasks(args: argparse.Namespace, flag: str):
    """The task set the model's training record names (``None``: none), checked on ``args.config``."""
    from .models import record_task_set
    from .tasks import configs_for

    found = getattr(args, "model_record", None)
    if found is None:
        return None, None
    record, where = found
    try:
        task_set = record_task_set(record, where)
        if task_set is not None:
            configs_for(task_set, args.config, getattr(args, "model_view", None))
    except ValueError as exc:
        raise ValueError(f"argument {flag}: {exc}") from None
    return task_set, where


def _check_train_tasks(args: argparse.Namespace) -> None:
    """Sets ``args.task_set``: ``--tasks``, else the task set of ``--init``'s model (unless cell options are given)."""
    if args.tasks is not None:
        if getattr(args, "dataset", None) is not None:
            raise ValueError(f"argument --tasks: train bc --dataset learns the dataset's episodes (one config); "
                             f"give --tasks {args.tasks} or --dataset {args.dataset}, not both")
        view = (getattr(args, "model_view", None) if getattr(args, "init", None) is not None
                else args.settings_changes.get("view"))
        if view is None and getattr(args, "init", None) is None:
            from .models import settings_for

            view = settings_for(args.algo).view
        args.task_set, args.task_set_source = _load_tasks_arg(args, view), "--tasks"
    elif getattr(args, "init", None) is not None and not _given_cell_flags(args):
        args.task_set, args.task_set_source = _recorded_tasks(args, "--init")
    if getattr(args, "redraw", False):
        if getattr(args, "task_set", None) is None:
            raise ValueError("argument --redraw: it batches a task set's cells; give --tasks (or an --init model "
                             "trained on a task set)")
        import dataclasses

        args.task_set = dataclasses.replace(args.task_set, redraw=True)


def _check_evaluate_tasks(args: argparse.Namespace) -> None:
    """Sets ``args.task_set`` (``--tasks``, else the model's, unless one config is asked for); checks ``--figure``."""
    if args.tasks is not None:
        args.task_set, args.task_set_source = _load_tasks_arg(args, getattr(args, "model_view", None)), "--tasks"
    elif not _given_cell_flags(args) and args.record is None:
        args.task_set, args.task_set_source = _recorded_tasks(args, "--policy")
    if args.task_set is not None:
        if args.record is not None:
            raise ValueError(f"argument --record: records one config's episodes, and evaluate runs the task set "
                             f"{args.task_set.name!r} ({args.task_set_source}); leave --tasks out, or --record")
        if args.policy.startswith("rllib:"):
            raise ValueError(f"argument --policy: a task set is scored with SB3 models and the built-in policies, "
                             f"not an RLlib checkpoint ({args.policy!r})")
    if args.figure is not None:
        if args.task_set is None:
            raise ValueError("argument --figure: the heat map is of the per-cell table of a task set: give --tasks "
                             "SET (or a model trained on one)")
        if Path(args.figure).suffix.lower() not in (".png", ".pdf", ".svg"):
            raise ValueError(f"argument --figure: must end in .png, .pdf or .svg, got {args.figure!r}")
        _check_file("--figure", args.figure)


def _check_minari(flag: str) -> None:
    if not (_have_module("minari") and _have_module("jax")):
        raise ValueError(f"argument {flag}: Minari datasets need Minari with its collector "
                         "(pip install 'minari[create,hdf5]', or the test extra), which is not installed")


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
              f"{f' x {c.trajectory_scale:g}' if c.trajectory_scale != 1.0 else ''}, max_steps={c.max_steps}")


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

    from . import imitation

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
            result = imitation.train_bc(config, out, seed=args.seed, init=args.init, dataset=args.dataset,
                                        root=args.root, **args.settings_changes)
        else:
            result = imitation.train_bc(config, out, episodes=args.episodes, seed=args.seed, init=args.init,
                                        tasks=args.task_set, **args.settings_changes)
        result.pop("curve", None)
    else:
        result = imitation.train_dagger(config, out, iterations=args.iterations, seed=args.seed, init=args.init,
                                        tasks=args.task_set, **args.settings_changes)
    print(json.dumps(result, indent=2, default=str))
    return 0


def _dataset(args: argparse.Namespace) -> int:
    import json

    from .imitation import write_expert_dataset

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


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that partly written outputs are removed on the way out."""


# The interrupt asked for (KeyboardInterrupt or _Terminated) until main has handled it. C code can
# clear an exception raised in a Python callback it runs (numpy's probing of an operand's attributes
# does), and a signal's handler runs in whatever Python code is next; so the interrupt is raised
# again every _RETRY_S (SIGALRM) while no interrupt is being handled (sys.exc_info(): the clean-up
# on the way out, in except and finally blocks, is never cut short).
_pending: list[type[BaseException]] = []
_RETRY_S = 0.5
# Set once main has caught the interrupt: from then on further SIGINTs, SIGTERMs and retries raise
# nothing, so the clean-up on the way out (finalizers removing temporaries) is never cut short.
_caught: list[bool] = []


def _interrupt(kind: type[BaseException]) -> None:
    if _caught:
        return
    if not _pending:
        _pending.append(kind)
        if _CAN_RETRY:
            signal.setitimer(signal.ITIMER_REAL, _RETRY_S, _RETRY_S)
    elif isinstance(sys.exc_info()[1], (KeyboardInterrupt, _Terminated)):
        return  # a second Ctrl-C while the first is being handled: the clean-up on the way out goes on
    raise kind()


def _on_sigterm(signum, frame):
    _interrupt(_Terminated)


def _on_sigint(signum, frame):
    _interrupt(KeyboardInterrupt)


def _on_retry(signum, frame):
    if _pending and not _caught and not isinstance(sys.exc_info()[1], (KeyboardInterrupt, _Terminated)):
        raise _pending[0]()


_CAN_RETRY = hasattr(signal, "setitimer") and hasattr(signal, "SIGALRM")  # POSIX
_HANDLERS = {signal.SIGTERM: _on_sigterm, signal.SIGINT: _on_sigint,
             **({signal.SIGALRM: _on_retry} if _CAN_RETRY else {})}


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
    try:
        previous = {sig: signal.signal(sig, handler) for sig, handler in _HANDLERS.items()}
    except ValueError:  # not the main thread: signals stay as they are
        previous = None
    try:
        _check_args(args)
        return handlers[args.command](args)
    except UsageError as exc:  # bad input: one clear line, not a traceback
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        _caught.append(True)
        print(f"{prog}: interrupted; no output was left half-written", file=sys.stderr)
        return 130
    except _Terminated:
        _caught.append(True)
        print(f"{prog}: terminated; no output was left half-written", file=sys.stderr)
        return 143
    finally:
        # On the way out nothing more is raised: a signal now (even a first one, the command done)
        # would only escape as a traceback.
        _caught.append(True)
        if previous is not None:
            if _CAN_RETRY:
                signal.setitimer(signal.ITIMER_REAL, 0.0)
            interrupted = bool(_pending)
            for sig, handler in previous.items():
                if interrupted and argv is None and sig in (signal.SIGINT, signal.SIGTERM):
                    # The program (not a caller's main(argv)) is on its way out after an interrupt:
                    # another Ctrl-C there would only turn the one-line exit into a traceback.
                    handler = signal.SIG_IGN
                signal.signal(sig, handler)
        _pending.clear()
        _caught.clear()


if __name__ == "__main__":
    sys.exit(main())
