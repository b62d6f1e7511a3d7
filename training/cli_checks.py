"""The command line's up-front checks: every path, policy, model, setting and config checked before any work.

:func:`check_args` (what :func:`training.cli.main` runs first) sets the config a
command runs on and turns the validation's ValueErrors into one
:class:`UsageError` naming the flag.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .cli_config import _CELL_FIELDS, _option_text, config_changes, config_from_args, merge_config

__all__ = ["UsageError", "BUILTIN_POLICIES", "check_args"]


BUILTIN_POLICIES = ("expert", "hybrid", "vr", "random")  # as training.evaluation's, without importing it


class UsageError(ValueError):
    """Bad input to the command line, found by its checks before any work: one line, exit status 2.

    :func:`training.cli.main` reports only these (and OS errors) on one line; any other
    exception (a bug) shows its traceback. The checks (:func:`check_args`)
    turn the ValueErrors of the config's, the settings' and the files' own
    validation into this, prefixed with the flag that gave the value.
    """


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
    from .registry import PRETRAINED_PREFIX, pretrained_files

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
    from .records import model_file_problem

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


def _model_config(args: argparse.Namespace, spec: str, flag: str):
    """The config to run the model ``spec`` on: its training record's with the options applied, else the options'.

    Returns ``(config, where)``, ``where`` naming the record read (``None`` for a
    built-in policy or a model without one, which the options alone configure).
    """
    from .records import config_from_dict, read_training_record
    from .registry import model_record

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

    from .model_policy import record_action_filter_alpha
    from .sb3_models import load_model, model_view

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
    from .settings import settings_for

    view = args.model_view
    asked = args.settings_changes.get("view")
    flag = "--view" if getattr(args, "view", None) is not None else "--set"
    if args.algo == "ppo":  # a fine-tune keeps its model's view
        if asked is not None and asked != view:
            raise ValueError(f"argument {flag}: view={asked!r}, but the model to fine-tune ({args.init}) is a {view} "
                             "policy: a fine-tune keeps its model's view; leave the view out")
        if "use_sde" in args.settings_changes:  # and its exploration
            from .ppo import kept_exploration
            from .sb3_models import load_model

            try:
                kept_exploration(load_model(args.init), args.settings_changes["use_sde"], args.init)
            except ValueError as exc:
                raise ValueError(f"argument --set: {exc}") from None
        return
    wanted = settings_for(args.algo, **args.settings_changes).view
    if wanted != view:
        how = f"{flag} asks for" if asked is not None else "the settings' view is"
        raise ValueError(f"argument --init: the model {args.init!r} is a {view} policy, and {how} {wanted!r}; "
                         f"give --view {view}")


def _settings_changes(args: argparse.Namespace) -> dict:
    """``--set`` and ``--view`` as settings changes, validated against the algorithm's settings (before any work)."""
    from .settings import settings_for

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


def check_args(args: argparse.Namespace) -> None:
    """Every input and output path, setting and config checked before any work starts: one UsageError naming the flag.

    Sets ``args.config`` (the config the command runs on) and ``args.config_source``.
    The validation's ValueErrors (the config's, the settings', the files') become
    :class:`UsageError`: these alone :func:`training.cli.main` reports as bad input.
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
            from .datasets import dataset_config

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
    if command == "dataset":
        from .datasets import check_dataset_id, dataset_root

        _check_minari("--out")
        try:
            check_dataset_id(args.out)
        except ValueError as exc:
            raise ValueError(f"argument --out: {exc}") from None
        from .datasets import _check_data_format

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
    return [_option_text(name) for name in _CELL_FIELDS if name in config_changes(args)]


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
    from .records import record_task_set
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
            from .settings import settings_for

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
