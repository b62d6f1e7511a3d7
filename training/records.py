"""The training record: what travels with a model (its env config, settings, task set), and its file.

A record is a JSON object written into the model's zip (an attribute of the SB3
model, :data:`RECORD_ATTRIBUTE`, saved in SB3's ``data``) and beside it as
``training.json`` (:data:`RECORD_NAME`). Here: the config as JSON and back, the
config fields a model is tied to (:data:`OBSERVATION_FIELDS`), building,
attaching, reading and checking records, and checking a saved model's zip
without loading it (:func:`model_file_problem`).
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Collection, Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

from cascade_env.core.config import CascadeFormationConfig, observation_fields

from .settings import TrainingSettings

__all__ = ["RECORD_NAME", "RECORD_ATTRIBUTE", "config_to_dict", "config_from_dict", "OBSERVATION_FIELDS",
           "observation_options", "recorded_observation", "check_model_config", "training_record", "record_task_set",
           "attach_training_record", "write_training_record", "read_training_record", "read_record_file",
           "MODEL_MEMBERS", "MODEL_DATA_KEYS", "model_file_problem"]

# The training record: a file beside the model in the run's folder, and an attribute of the model
# (so inside its zip, in SB3's data).
RECORD_NAME = "training.json"
RECORD_ATTRIBUTE = "cascade_formation_training"


def config_to_dict(config: CascadeFormationConfig) -> dict[str, Any]:
    """Every field of ``config``, JSON-ready; ``max_steps`` is ``None`` where it is the episode-budget rule's."""
    out = {}
    for f in fields(config):
        if not f.init:
            continue
        value = getattr(config, f.name)
        if isinstance(value, tuple):
            value = json.loads(json.dumps(value))  # nested tuples (custom slots) as lists
        out[f.name] = value
    if config.max_steps == CascadeFormationConfig.default_max_steps(config.n_followers, config.dt_s):
        out["max_steps"] = None  # the rule: a changed team size or time step applies it again
    return out


def config_from_dict(data: Mapping[str, Any], where: str = "") -> CascadeFormationConfig:
    """The config :func:`config_to_dict` wrote; a field this version does not know raises ValueError naming it."""
    names = [f.name for f in fields(CascadeFormationConfig) if f.init]
    unknown = [k for k in data if k not in names]
    if unknown:
        raise ValueError(f"{where}unknown config field(s) {unknown}; fields are {sorted(names)}")
    try:
        return CascadeFormationConfig(**dict(data))
    except ValueError as exc:
        raise ValueError(f"{where}{exc}") from None


# The config fields that make a model's observations and actions what they are: a model acts
# correctly only on the values it was trained with. The rest (the scenario: team size, formation,
# trajectory, episode length, float type, rewards) a model can be evaluated on as it is asked.
OBSERVATION_FIELDS = observation_fields()  # the config fields declared observed=True


def observation_options(config: CascadeFormationConfig) -> dict[str, Any]:
    """The config's fields of :data:`OBSERVATION_FIELDS` (what a model observes and how it acts), JSON-ready."""
    return {name: getattr(config, name) for name in OBSERVATION_FIELDS}


def recorded_observation(record: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """Every field of :data:`OBSERVATION_FIELDS` as a :func:`training_record` says its model was trained on.

    Its ``observation``, and for a field it lacks (a record older than the field,
    or one from before ``observation`` was kept) its config's value, which for a
    field the record's version did not have is the field's default.
    """
    options = observation_options(config_from_dict(record.get("config", {}), f"{where}: " if where else ""))
    recorded = record.get("observation")
    if isinstance(recorded, Mapping):
        options.update({k: v for k, v in recorded.items() if k in OBSERVATION_FIELDS})
    return options


def check_model_config(record: Mapping[str, Any], config: CascadeFormationConfig, where: str,
                       allowed: Collection[str] = ()) -> None:
    """Refuse ``config`` where it differs from the model's record in what the model observes or how it acts.

    ``record`` is a :func:`training_record`; its ``observation`` (older records:
    its config's fields of :data:`OBSERVATION_FIELDS`) is compared with
    ``config``'s, but for the fields in ``allowed`` (a fine-tune that changes
    them on purpose). The ValueError names each differing field with both
    values: the model's (``where``) and the config's.
    """
    options = recorded_observation(record, where)
    differ = [name for name in OBSERVATION_FIELDS if options[name] != getattr(config, name) and name not in allowed]
    if differ:
        both = ", ".join(f"{n}={options[n]!r} there, {getattr(config, n)!r} here" for n in differ)
        raise ValueError(f"{where} was trained on other observations: {both}")


def training_record(algo: str, config: CascadeFormationConfig, settings: TrainingSettings | Mapping[str, Any],
                    tasks: Any = None, **extra: Any) -> dict[str, Any]:
    """What travels with a model: the algorithm, the env config and the settings it was trained with, and ``extra``.

    ``config`` is the config the model acts on (what ``evaluate`` and ``rollout``
    then use; with a task set, the base of its cells); ``observation`` holds
    its :func:`observation_options` and ``observation_dim`` the entries of one
    agent's observation. ``tasks`` (a :class:`~training.tasks.TaskSet`), where
    the model was trained on a task set, is recorded as ``{"name", "cells"}``.
    ``extra`` holds the run's other facts (seed, budget, the model it started
    from, the dataset it learnt from).
    """
    from cascade_env import __version__
    from cascade_env.core.task import observation_layout

    settings = settings.to_dict() if isinstance(settings, TrainingSettings) else dict(settings)
    record = {"algo": algo, "config": config_to_dict(config), "observation": observation_options(config),
              "observation_dim": len(observation_layout(config)), "settings": settings}
    if tasks is not None:
        record["tasks"] = tasks.to_dict()
    return {**record, **extra, "cascade_formation_version": __version__}


def record_task_set(record: Mapping[str, Any], where: str = ""):
    """The :class:`~training.tasks.TaskSet` a record says its model was trained on, or ``None`` (one config)."""
    from .tasks import task_set_from_dict

    data = record.get("tasks")
    if data is None:
        return None
    return task_set_from_dict(data, where=f"{where}: the record's task set: " if where else "")


def attach_training_record(model, record: Mapping[str, Any]) -> None:
    """Make ``record`` part of ``model``: every later ``save`` (the model, its checkpoints) writes it.

    An attribute of the SB3 model (:data:`RECORD_ATTRIBUTE`), which SB3 saves as
    JSON in the zip's ``data`` and ``PPO.load`` restores; :func:`read_training_record`
    reads it from the zip without loading the model.
    """
    setattr(model, RECORD_ATTRIBUTE, json.loads(json.dumps(dict(record))))


def write_training_record(folder: str | Path, record: Mapping[str, Any]) -> Path:
    """``folder/training.json``, atomically (beside the model, for people and for checkpoints' folders)."""
    from cascade_env.io import write_json_atomic

    return write_json_atomic(Path(folder) / RECORD_NAME, dict(record))


def read_training_record(path: str | Path) -> tuple[dict[str, Any], str] | None:
    """The training record of the model at ``path``, and where it was read; ``None`` where it has none.

    Looked for inside the model's zip (:func:`attach_training_record`: it goes
    wherever the file goes), then as ``training.json`` beside the model, then in
    the folder above (a checkpoint's run folder). For a folder (an RLlib
    checkpoint) the folder itself, then the one above.

    A record that is there but cannot be used raises ValueError naming the file
    and what is wrong: a model file that is no readable zip or whose ``data``
    is not a JSON object (:func:`model_file_problem`), a record that is not a
    JSON object, or whose ``config`` (or ``tasks``) is not one.
    """
    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if path.is_file():
        data, problem = _model_data(path)
        if problem is not None:
            raise ValueError(f"{str(path)!r} is not a usable saved model: {problem}")
        if RECORD_ATTRIBUTE in data and data[RECORD_ATTRIBUTE] is not None:
            where = f"{path} (its training record)"
            return _check_record(data[RECORD_ATTRIBUTE], where, f"its training record ('data' -> "
                                 f"{RECORD_ATTRIBUTE!r})"), where
        folders = [path.parent, path.parent.parent]
    else:
        folders = [path, path.parent]
    for folder in folders:
        beside = folder / RECORD_NAME
        if beside.is_file():
            return read_record_file(beside), str(beside)
    return None


def read_record_file(path: Path) -> dict[str, Any]:
    """A ``training.json`` (or a shipped model's ``NAME.json``), checked (:func:`_check_record`)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read the training record {str(path)!r}: {exc}") from None
    return _check_record(record, str(path), "it")


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, (list, dict)):
        return f"a {'list' if isinstance(value, list) else 'dict'}"
    return f"{value!r} ({type(value).__name__})"


def _check_record(record: Any, where: str, what: str) -> dict[str, Any]:
    """``record`` if it is a training record's shape (a JSON object, its ``config`` and ``tasks`` objects)."""
    if not isinstance(record, dict):
        raise ValueError(f"{where}: {what} must be a JSON object (a training record), got {_kind(record)}")
    for key in ("config", "tasks"):
        if key in record and not isinstance(record[key], dict) and not (key == "tasks" and record[key] is None):
            raise ValueError(f"{where}: the record's {key!r} must be a JSON object of "
                             f"{'config fields' if key == 'config' else 'a task set'}, got {_kind(record[key])}")
    return record


#: What SB3's ``save`` writes into a model's zip that ``PPO.load`` cannot do without.
MODEL_MEMBERS = ("data", "policy.pth")
MODEL_DATA_KEYS = ("policy_class", "observation_space", "action_space")


def _model_data(path: Path) -> tuple[dict[str, Any], str | None]:
    """The zip's ``data`` as a dict, and what makes the file no saved model (``None``: nothing found)."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            missing = [m for m in MODEL_MEMBERS if m not in names]
            if missing:
                return {}, (f"the zip holds no {' and no '.join(repr(m) for m in missing)} (SB3's save writes "
                            f"{' and '.join(MODEL_MEMBERS)}); it holds {names[:6]}")
            damaged = archive.testzip()
            if damaged is not None:
                return {}, f"its member {damaged!r} is damaged (its checksum disagrees): the file is corrupt"
            raw = archive.read("data")
            weights = archive.read("policy.pth")
        try:  # torch saves an archive of its own (a zip) since 1.6: random or cut bytes are none
            with zipfile.ZipFile(io.BytesIO(weights)) as inner:
                bad = inner.testzip()
        except zipfile.BadZipFile:
            bad = "policy.pth"
        if bad is not None:
            return {}, ("its 'policy.pth' (the policy's weights, a torch archive) is damaged or truncated: torch "
                        "cannot read it")
    except zipfile.BadZipFile as exc:
        return {}, f"it is not a readable zip archive ({exc})"
    except (OSError, EOFError, zipfile.LargeZipFile, NotImplementedError, RuntimeError) as exc:
        return {}, f"its zip cannot be read ({type(exc).__name__}: {exc})"
    try:
        data = json.loads(raw)
    except ValueError as exc:
        return {}, f"its 'data' (the model's settings, JSON) is not JSON ({exc})"
    if not isinstance(data, dict):
        return {}, f"its 'data' must be a JSON object (the model's settings), got {_kind(data)}"
    missing = [k for k in MODEL_DATA_KEYS if k not in data]
    if missing:
        return data, f"its 'data' lacks {missing} (SB3's save writes them)"
    return data, None


def model_file_problem(path: str | Path) -> str | None:
    """What makes the file at ``path`` (or ``pretrained:NAME``) no model that ``load_model`` can open, or ``None``.

    Read from the zip without loading it (no torch): the zip must be readable
    with intact checksums, hold ``data`` (a JSON object with SB3's
    :data:`MODEL_DATA_KEYS`) and ``policy.pth``, and a training record there
    must be a JSON object. Weights that torch cannot read show only in
    :func:`~training.sb3_models.load_model`.
    """
    from .registry import model_path

    path = model_path(path)
    if not path.is_file():
        return f"there is no file {str(path)!r}"
    data, problem = _model_data(path)
    if problem is None and data.get(RECORD_ATTRIBUTE) is not None:
        try:
            _check_record(data[RECORD_ATTRIBUTE], str(path), "its training record")
        except ValueError as exc:
            problem = str(exc)[len(str(path)) + 2:]
    return problem
