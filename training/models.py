"""SB3 models of this project: building, loading, and acting with them on any env view.

A model is an SB3 ``PPO`` whose policy is either *shared* (one follower's
observation ``(D,)`` to its action ``(2,)``, applied to every follower:
parameter sharing) or *central* (all followers' observations ``(N D,)`` to all
actions ``(2 N,)``). Behaviour cloning and DAgger train the same ``PPO``
object's policy, so every model here is saved by ``PPO.save`` and opened by
``PPO.load``, and PPO can fine-tune any of them.
"""

from __future__ import annotations

import dataclasses
import difflib
import io
import json
import math
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cascade_env.core.config import CascadeFormationConfig

__all__ = ["HYPERPARAMETERS", "hyperparameters", "TrainingSettings", "PPOSettings", "BCSettings", "DAggerSettings",
           "SETTINGS", "settings_for", "config_to_dict", "config_from_dict", "training_record", "read_training_record",
           "write_training_record", "attach_training_record", "check_model_config", "OBSERVATION_FIELDS",
           "RECORD_NAME", "RECORD_ATTRIBUTE", "make_vec_env", "make_model", "load_model", "save_model",
           "atomic_checkpoint_callback", "model_view", "ModelPolicy", "ACTION_FILTER_KEY", "check_action_filter_alpha",
           "record_action_filter_alpha", "write_action_filter", "VIEWS", "observation_options", "record_task_set",
           "PRETRAINED_DIR", "PRETRAINED_PREFIX", "pretrained_names", "pretrained_files", "model_path", "model_record",
           "load_pretrained", "ENCODERS", "save_run", "model_file_problem"]

HYPERPARAMETERS = Path(__file__).with_name("hyperparameters.json")
VIEWS = ("shared", "central")
# The policy encoders: SB3's flat MLP, or attention over the neighbours (training.encoders).
ENCODERS = ("mlp", "attention")
# The training record: a file beside the model in the run's folder, and an attribute of the model
# (so inside its zip, in SB3's data).
RECORD_NAME = "training.json"
RECORD_ATTRIBUTE = "cascade_formation_training"


# -- typed training settings -------------------------------------------------------------------
def _unknown(kind: str, names: list[str], known: list[str], where: str = "") -> ValueError:
    hints = []
    for name in names:
        close = difflib.get_close_matches(str(name), known, n=1)
        hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return ValueError(f"{where}unknown {kind} setting(s) {', '.join(hints)}; the {kind} settings are {sorted(known)}")


def _check_value(name: str, value: Any, rule: tuple) -> Any:
    """``value`` checked against ``rule`` and normalized (lists of layers to tuples); ValueError naming ``name``."""
    kind = rule[0]
    if kind == "int":
        low = rule[1]
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        return int(value)
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return bool(value)
    if kind == "choice":
        if value not in rule[1]:
            raise ValueError(f"{name} must be one of {list(rule[1])}, got {value!r}")
        return value
    if kind == "layers":
        ok = isinstance(value, (list, tuple)) and all(
            isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) and v >= 1 for v in value)
        if not ok:
            raise ValueError(f"{name} must be a list of layer widths, integers >= 1 (e.g. [256, 256]), got {value!r}")
        return tuple(int(v) for v in value)
    # "float": low, high, low_open, high_open
    _, low, high, low_open, high_open = rule
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not number or not math.isfinite(value) or (value <= low if low_open else value < low) or (
            value >= high if high_open else value > high):
        if high == math.inf:
            span = "a finite number" + ("" if low == -math.inf else f" {'>' if low_open else '>='} {low:g}")
        else:
            span = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be {span}, got {value!r}")
    return float(value)


_POSITIVE = ("float", 0.0, math.inf, True, False)
_NON_NEGATIVE = ("float", 0.0, math.inf, False, False)
_ANY = ("float", -math.inf, math.inf, False, False)
_UNIT = ("float", 0.0, 1.0, False, False)
_VIEW = ("choice", VIEWS)
_ENCODER = ("choice", ENCODERS)


@dataclass(frozen=True)
class TrainingSettings:
    """What one training algorithm is told: a frozen, validated dataclass, as the env's config is.

    Every field is required and checked when the settings are built: a value out of
    its range raises ``ValueError`` naming the field and the range, and an unknown
    or misspelled name (in ``hyperparameters.json``, a keyword, or ``--set`` on the
    command line) raises ``ValueError`` naming it and the closest known one, where
    a dict's ``get`` would have used the default instead. :meth:`defaults` reads
    ``training/hyperparameters.json``, the one place the defaults are written.
    """

    ALGO: ClassVar[str] = ""
    RULES: ClassVar[dict[str, tuple]] = {}

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _check_value(f.name, getattr(self, f.name), self.RULES[f.name]))
        encoder, view = getattr(self, "encoder", "mlp"), getattr(self, "view", "shared")
        if encoder != "mlp" and view != "shared":
            raise ValueError(f"encoder={encoder!r} reads one follower's observation: it needs view='shared', "
                             f"got view={view!r} (use encoder='mlp' for a {view} policy)")

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "") -> TrainingSettings:
        """Settings from a mapping holding every field; unknown and missing keys raise ValueError naming them."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}{cls.ALGO} settings must be a JSON object, got {type(data).__name__}")
        names = cls.names()
        unknown = [k for k in data if k not in names]
        if unknown:
            raise _unknown(cls.ALGO, unknown, names, where)
        missing = [k for k in names if k not in data]
        if missing:
            raise ValueError(f"{where}{cls.ALGO} setting(s) {missing} missing")
        return cls(**dict(data))

    @classmethod
    def defaults(cls) -> TrainingSettings:
        """The defaults, from ``training/hyperparameters.json``."""
        table = json.loads(HYPERPARAMETERS.read_text())
        if cls.ALGO not in table:
            raise ValueError(f"{HYPERPARAMETERS}: no {cls.ALGO!r} section; sections are {sorted(table)}")
        return cls.from_dict(table[cls.ALGO], where=f"{HYPERPARAMETERS.name} [{cls.ALGO}]: ")

    def replace(self, **changes: Any) -> TrainingSettings:
        """A copy with ``changes``, validated again; an unknown name raises ValueError naming it."""
        unknown = [k for k in changes if k not in self.names()]
        if unknown:
            raise _unknown(self.ALGO, unknown, self.names())
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Every field, JSON-ready (layer widths as a list)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class PPOSettings(TrainingSettings):
    """PPO's settings: SB3's ``PPO`` arguments, the network, the fine-tune's schedule (:func:`~training.ppo.train_ppo`).

    Attributes:
        view: ``shared`` (one policy for every follower) or ``central``.
        n_fleets: fleets stepped side by side.
        learning_rate, n_steps, batch_size, n_epochs, gamma, gae_lambda, clip_range, ent_coef, vf_coef,
            max_grad_norm: SB3's ``PPO`` arguments.
        net_arch: hidden layer widths of the policy and the value networks.
        encoder, encoder_width: the policy's encoder of the observation, ``mlp`` (the flat vector) or
            ``attention`` (:class:`~training.encoders.NeighbourAttentionExtractor`, shared view only), and
            the attention encoder's embedding width.
        log_std_init: the Gaussian policy's initial log standard deviation.
        checkpoint_every_steps: timesteps between checkpoints.
        finetune_learning_rate: the rate of a fine-tune (``init``) unless ``learning_rate`` is given.
        train_through_collisions: training episodes go on after a collision (scores still end them).
        stagger_first_episodes: the fleets' first episodes end at staggered steps.
        finetune_value_warmup_fraction, finetune_value_warmup_epochs, finetune_value_warmup_learning_rate:
            the critic's warm-up before a fine-tune.
        finetune_hard_start_fraction, finetune_hard_start_probe_episodes: the starts a fine-tune replays.
        finetune_imitation_steps, finetune_imitation_batch_size, finetune_imitation_learning_rate: the
            expert's near-contact actions fitted between a fine-tune's updates.
    """

    ALGO: ClassVar[str] = "ppo"
    RULES: ClassVar[dict[str, tuple]] = {
        "view": _VIEW, "n_fleets": ("int", 1), "learning_rate": _POSITIVE, "n_steps": ("int", 1),
        "batch_size": ("int", 1), "n_epochs": ("int", 1), "gamma": ("float", 0.0, 1.0, True, False),
        "gae_lambda": _UNIT, "clip_range": _POSITIVE, "ent_coef": _NON_NEGATIVE, "vf_coef": _NON_NEGATIVE,
        "max_grad_norm": _POSITIVE, "net_arch": ("layers",), "encoder": _ENCODER, "encoder_width": ("int", 1),
        "log_std_init": _ANY,
        "checkpoint_every_steps": ("int", 1), "finetune_learning_rate": _POSITIVE,
        "train_through_collisions": ("bool",), "stagger_first_episodes": ("bool",),
        "finetune_value_warmup_fraction": ("float", 0.0, 1.0, False, True),
        "finetune_value_warmup_epochs": ("int", 1), "finetune_value_warmup_learning_rate": _POSITIVE,
        "finetune_hard_start_fraction": _UNIT, "finetune_hard_start_probe_episodes": ("int", 0),
        "finetune_imitation_steps": ("int", 0), "finetune_imitation_batch_size": ("int", 1),
        "finetune_imitation_learning_rate": _POSITIVE,
    }

    view: str
    n_fleets: int
    learning_rate: float
    n_steps: int
    batch_size: int
    n_epochs: int
    gamma: float
    gae_lambda: float
    clip_range: float
    ent_coef: float
    vf_coef: float
    max_grad_norm: float
    net_arch: tuple[int, ...]
    encoder: str
    encoder_width: int
    log_std_init: float
    checkpoint_every_steps: int
    finetune_learning_rate: float
    train_through_collisions: bool
    stagger_first_episodes: bool
    finetune_value_warmup_fraction: float
    finetune_value_warmup_epochs: int
    finetune_value_warmup_learning_rate: float
    finetune_hard_start_fraction: float
    finetune_hard_start_probe_episodes: int
    finetune_imitation_steps: int
    finetune_imitation_batch_size: int
    finetune_imitation_learning_rate: float


@dataclass(frozen=True)
class BCSettings(TrainingSettings):
    """Behaviour cloning's settings; see :func:`~training.imitation.train_bc`.

    Attributes:
        view: ``shared`` or ``central``.
        episodes: expert episodes collected (live; a dataset brings its own).
        epochs, batch_size, learning_rate, final_lr_fraction: the fit (a cosine from the rate to
            ``final_lr_fraction`` of it).
        net_arch: hidden layer widths.
        encoder, encoder_width: the policy's encoder, ``mlp`` or ``attention`` (shared view only), and
            the attention encoder's embedding width; see :class:`PPOSettings`.
        action_noise_std: DART noise on the expert's driving actions while collecting (labels stay clean).
        near_contact_weight: sample weight of states near clearance contact.
    """

    ALGO: ClassVar[str] = "bc"
    RULES: ClassVar[dict[str, tuple]] = {
        "view": _VIEW, "episodes": ("int", 1), "epochs": ("int", 1), "batch_size": ("int", 1),
        "learning_rate": _POSITIVE, "net_arch": ("layers",), "encoder": _ENCODER, "encoder_width": ("int", 1),
        "final_lr_fraction": ("float", 0.0, 1.0, True, False), "action_noise_std": _NON_NEGATIVE,
        "near_contact_weight": _POSITIVE,
    }

    view: str
    episodes: int
    epochs: int
    batch_size: int
    learning_rate: float
    net_arch: tuple[int, ...]
    encoder: str
    encoder_width: int
    final_lr_fraction: float
    action_noise_std: float
    near_contact_weight: float


@dataclass(frozen=True)
class DAggerSettings(TrainingSettings):
    """DAgger's settings; see :func:`~training.imitation.train_dagger`.

    Attributes:
        view: ``shared`` or ``central``.
        iterations, episodes_per_iteration, epochs_per_iteration: the schedule.
        beta_decay: the expert drives a fleet with probability ``beta_decay ** iteration``.
        batch_size, learning_rate, final_lr_fraction, lr_decay: the fits (``lr_decay ** iteration``
            scales each iteration's rate).
        net_arch: hidden layer widths.
        encoder, encoder_width: the policy's encoder, ``mlp`` or ``attention`` (shared view only), and
            the attention encoder's embedding width; see :class:`PPOSettings`.
        near_contact_weight: sample weight of states near clearance contact.
        collect_through_collisions: the data fleets go on after a collision.
        action_noise_std: DART noise on the expert's driving actions (normalized units; labels stay clean).
    """

    ALGO: ClassVar[str] = "dagger"
    RULES: ClassVar[dict[str, tuple]] = {
        "view": _VIEW, "iterations": ("int", 1), "episodes_per_iteration": ("int", 1),
        "epochs_per_iteration": ("int", 1), "beta_decay": _UNIT, "batch_size": ("int", 1),
        "learning_rate": _POSITIVE, "net_arch": ("layers",), "encoder": _ENCODER, "encoder_width": ("int", 1),
        "near_contact_weight": _POSITIVE, "lr_decay": ("float", 0.0, 1.0, True, False),
        "final_lr_fraction": ("float", 0.0, 1.0, True, False),
        "collect_through_collisions": ("bool",), "action_noise_std": _NON_NEGATIVE,
    }

    view: str
    iterations: int
    episodes_per_iteration: int
    epochs_per_iteration: int
    beta_decay: float
    batch_size: int
    learning_rate: float
    net_arch: tuple[int, ...]
    encoder: str
    encoder_width: int
    near_contact_weight: float
    lr_decay: float
    final_lr_fraction: float
    collect_through_collisions: bool
    action_noise_std: float


SETTINGS: dict[str, type[TrainingSettings]] = {"ppo": PPOSettings, "bc": BCSettings, "dagger": DAggerSettings}


def settings_for(algo: str, **changes: Any) -> TrainingSettings:
    """``algo``'s defaults (``training/hyperparameters.json``) with ``changes``, validated."""
    if algo not in SETTINGS:
        raise ValueError(f"no settings for {algo!r}; algorithms with settings: {sorted(SETTINGS)}")
    settings = SETTINGS[algo].defaults()
    return settings.replace(**changes) if changes else settings


def hyperparameters(algo: str) -> dict[str, Any]:
    """Defaults of ``algo`` (``ppo``, ``bc``, ``dagger``) from ``training/hyperparameters.json``, validated."""
    return settings_for(algo).to_dict()


# -- the training record: config and settings with the model ---------------------------------------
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
OBSERVATION_FIELDS = ("observe_plan", "observe_last_action", "observe_slot_motion", "n_neighbours",
                      "obs_distance_scale_m", "obs_fine_scale_m", "v_max_m_s", "omega_max_rad_s", "dt_s")


def observation_options(config: CascadeFormationConfig) -> dict[str, Any]:
    """The config's fields of :data:`OBSERVATION_FIELDS` (what a model observes and how it acts), JSON-ready."""
    return {name: getattr(config, name) for name in OBSERVATION_FIELDS}


def check_model_config(record: Mapping[str, Any], config: CascadeFormationConfig, where: str) -> None:
    """Refuse ``config`` where it differs from the model's record in what the model observes or how it acts.

    ``record`` is a :func:`training_record`; its ``observation`` (older records:
    its config's fields of :data:`OBSERVATION_FIELDS`) is compared with
    ``config``'s. The ValueError names each differing field with both values:
    the model's (``where``) and the config's.
    """
    trained = config_from_dict(record.get("config", {}), f"{where}: ")
    options = observation_options(trained)
    recorded = record.get("observation")
    if isinstance(recorded, Mapping):
        options.update({k: v for k, v in recorded.items() if k in OBSERVATION_FIELDS})
    differ = [name for name in OBSERVATION_FIELDS if options[name] != getattr(config, name)]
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
            return _read_record_file(beside), str(beside)
    return None


def _read_record_file(path: Path) -> dict[str, Any]:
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
    """What makes the file at ``path`` no saved SB3 model that :func:`load_model` can open, or ``None``.

    Read from the zip without loading it (no torch): the zip must be readable
    with intact checksums, hold ``data`` (a JSON object with SB3's
    :data:`MODEL_DATA_KEYS`) and ``policy.pth``, and a training record there
    must be a JSON object. Weights that torch cannot read show only in
    :func:`load_model`.
    """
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


# -- models shipped in the package: pretrained:NAME -------------------------------------------------
#: Where the shipped models are: ``NAME.zip`` (the SB3 model) and ``NAME.json`` (its training record,
#: with the scores it was measured with), package data of ``training``.
PRETRAINED_DIR = Path(__file__).with_name("pretrained")
PRETRAINED_PREFIX = "pretrained:"


def pretrained_names() -> list[str]:
    """The names of the models shipped in the package (``pretrained:NAME``), sorted."""
    folder = PRETRAINED_DIR
    return sorted(p.stem for p in folder.glob("*.zip")) if folder.is_dir() else []


def pretrained_files(name: str) -> tuple[Path, Path]:
    """The shipped model ``name``'s ``NAME.zip`` and ``NAME.json``; ValueError listing the names for another."""
    names = pretrained_names()
    if not isinstance(name, str) or name not in names:
        shipped = f"the shipped ones are {names}" if names else "none is shipped in this installation"
        raise ValueError(f"no pretrained model {name!r} ({PRETRAINED_PREFIX}NAME): {shipped}")
    return PRETRAINED_DIR / f"{name}.zip", PRETRAINED_DIR / f"{name}.json"


def model_path(spec: str | Path) -> Path:
    """The file of a model spec: ``pretrained:NAME`` (:func:`pretrained_files`) or a path (``.zip`` optional)."""
    if isinstance(spec, str) and spec.startswith(PRETRAINED_PREFIX):
        return pretrained_files(spec[len(PRETRAINED_PREFIX):])[0]
    path = Path(spec)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    return path


def model_record(spec: str | Path) -> tuple[dict[str, Any], str] | None:
    """The training record of a model spec and where it was read: :func:`read_training_record`'s.

    For ``pretrained:NAME`` the shipped ``NAME.json`` (the record, with the
    scores it was measured with), else the record inside ``NAME.zip``.
    """
    if isinstance(spec, str) and spec.startswith(PRETRAINED_PREFIX):
        archive, record = pretrained_files(spec[len(PRETRAINED_PREFIX):])
        if record.is_file():
            return _read_record_file(record), str(record)
        return read_training_record(archive)
    return read_training_record(spec)


def load_pretrained(name: str, venv=None):
    """The shipped model ``name`` (``pretrained:NAME``) as an SB3 ``PPO``, on the CPU."""
    return load_model(pretrained_files(name)[0], venv)


def make_vec_env(config: CascadeFormationConfig, view: str, n_fleets: int, stagger_first_episodes: bool = False,
                 start_pool: np.ndarray | None = None, start_pool_fraction: float = 0.0):
    """The batched SB3 view: ``FollowerVecEnv`` (shared) or ``FormationVecEnv`` (central).

    ``stagger_first_episodes``, ``start_pool`` and ``start_pool_fraction`` add
    PPO's episode hooks (:func:`~training.episode_starts.training_episode_hooks`).
    """
    from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv

    from .episode_starts import training_episode_hooks

    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    hooks = training_episode_hooks(stagger_first_episodes, start_pool, start_pool_fraction)
    return (FollowerVecEnv if view == "shared" else FormationVecEnv)(n_fleets, config, episode_hooks=hooks)


def make_model(venv, seed: int, net_arch: list[int], log_std_init: float = -1.0, tensorboard_log: str | None = None,
               encoder: str = "mlp", encoder_width: int = 64, config: CascadeFormationConfig | None = None,
               **ppo_kwargs: Any):
    """A fresh SB3 ``PPO`` on ``venv`` with an MLP of ``net_arch`` for policy and value.

    ``encoder`` (:data:`ENCODERS`) is what reads the observation first: ``"mlp"``
    the flat vector (SB3's ``MlpPolicy`` as it is), ``"attention"`` a
    :class:`~training.encoders.NeighbourAttentionExtractor` of embedding width
    ``encoder_width`` shared by policy and value, whose features the MLPs of
    ``net_arch`` then read. The attention encoder needs ``config`` (where its
    neighbour blocks are) and one follower's observations (the shared view);
    ValueError naming ``encoder`` otherwise. ``PPO.load`` rebuilds either from
    the policy's arguments saved in the model.
    """
    from stable_baselines3 import PPO

    policy_kwargs = dict(net_arch=dict(pi=list(net_arch), vf=list(net_arch)), log_std_init=log_std_init)
    if encoder not in ENCODERS:
        raise ValueError(f"encoder must be one of {list(ENCODERS)}, got {encoder!r}")
    if encoder != "mlp":
        from cascade_env.core.task import observation_layout

        from .encoders import encoder_kwargs

        if config is None:
            raise ValueError(f"encoder={encoder!r} needs the config (make_model(..., config=...)) to find the "
                             "neighbours in the observation")
        shape, one = tuple(venv.observation_space.shape), (len(observation_layout(config)),)
        if shape != one:
            raise ValueError(f"encoder={encoder!r} reads one follower's observation {one} of the config (the shared "
                             f"view); these observations are {shape} (the central view, or another config): use "
                             "encoder='mlp'")
        policy_kwargs.update(encoder_kwargs(config, encoder, encoder_width))
    return PPO("MlpPolicy", venv, seed=seed, device="cpu", policy_kwargs=policy_kwargs,
               tensorboard_log=tensorboard_log, verbose=0, **ppo_kwargs)


def load_model(path: str | Path, venv=None, **overrides: Any):
    """``PPO.load`` of a saved model (``.zip`` optional, or ``pretrained:NAME``), on the CPU.

    ``overrides`` replace saved PPO settings.
    """
    from stable_baselines3 import PPO

    path = model_path(path)
    if not path.exists():
        raise ValueError(f"no saved model at {str(path)!r}")
    problem = model_file_problem(path)
    if problem is not None:
        raise ValueError(f"{str(path)!r} is not a usable saved model: {problem}")
    try:
        return PPO.load(path, env=venv, device="cpu", **overrides)
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - what is wrong with the user's file, said with its name
        if venv is not None and "do not match" in str(exc):
            raise  # the file is fine; the env given is another one (the caller's to say)
        said = " ".join(str(exc).split())
        said = said if len(said) <= 200 else said[:200].rsplit(" ", 1)[0] + " ..."
        raise ValueError(f"{str(path)!r} is not a usable saved model: SB3 cannot load it "
                         f"({type(exc).__name__}: {said})") from exc


def save_model(model, path: str | Path) -> Path:
    """``model.save(path)`` to a temporary beside ``path``, renamed onto it: a crash mid-save leaves the old model.

    As SB3's ``save``, a path without a suffix gets ``.zip``. A training record
    attached with :func:`attach_training_record` is saved with the model (in SB3's
    own ``data``), so a model and its config are replaced together. Returns the
    path written.
    """
    from cascade_env.io import atomic_path

    path = Path(path)
    if path.suffix == "":
        path = Path(f"{path}.zip")
    with atomic_path(path) as tmp:
        model.save(tmp)
    return path


def save_run(out: str | Path, model, record: Mapping[str, Any], curve: list[dict] | None = None,
             logs: str | Path | None = None) -> Path:
    """A run's outputs as one set, whole or not at all: ``out/training.json``, ``out/curve.csv``, ``out/model.zip``.

    Every file is written to a temporary first and then all are renamed in one
    step (:class:`cascade_env.io.AtomicSet`): an interrupt, a crash or a full
    disk before that step leaves the previous run's set as it was, never a new
    model beside an old record. ``curve`` (rows of one dict each) is the
    learning curve; without one, a ``curve.csv`` an earlier run left in ``out``
    is removed in the same step (it describes another model). The model is
    renamed last: it carries its own record (:func:`attach_training_record`).
    ``logs``: a folder (on ``out``'s file system) whose files, SB3's ``progress.csv`` and
    TensorBoard events, join the set; an earlier run's events in ``out`` leave in the same step.
    Returns the model's path.
    """
    from cascade_env.io import atomic_files

    out = Path(out)
    with atomic_files() as files:
        files.write_json(out / RECORD_NAME, dict(record))
        if curve:
            files.write_csv(out / "curve.csv", curve)
        else:
            files.remove(out / "curve.csv")
        if logs is not None:
            for old in out.glob("events.out.tfevents*"):
                files.remove(old)
            for log in sorted(Path(logs).iterdir()):
                if log.is_file():
                    os.replace(log, files.path(out / log.name))
        model.save(files.path(out / "model.zip"))
    return out / "model.zip"


def atomic_checkpoint_callback(save_freq: int, save_path: str | Path, name_prefix: str):
    """SB3's ``CheckpointCallback``, each model checkpoint saved through :func:`save_model` (atomically).

    Only the model is saved (PPO has no replay buffer; no ``VecNormalize`` here).
    """
    from stable_baselines3.common.callbacks import CheckpointCallback

    class AtomicCheckpointCallback(CheckpointCallback):
        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                save_model(self.model, self._checkpoint_path(extension="zip"))
            return True

    return AtomicCheckpointCallback(save_freq=save_freq, save_path=str(save_path), name_prefix=name_prefix)


#: The record's key for the deployment low-pass coefficient (:class:`ModelPolicy`); absent means 0 (no filter).
ACTION_FILTER_KEY = "action_filter_alpha"


def check_action_filter_alpha(alpha: Any, name: str = "action_filter_alpha") -> float:
    """``alpha`` as a float in ``[0, 1)``; ValueError naming ``name`` for anything else."""
    number = isinstance(alpha, (int, float, np.integer, np.floating)) and not isinstance(alpha, (bool, np.bool_))
    if not number or not math.isfinite(alpha) or not 0.0 <= alpha < 1.0:
        raise ValueError(f"{name} must be a number in [0, 1) (0: no filter), got {alpha!r}")
    return float(alpha)


def record_action_filter_alpha(model) -> float:
    """The deployment filter coefficient a model's training record gives (:data:`ACTION_FILTER_KEY`), else 0."""
    record = getattr(model, RECORD_ATTRIBUTE, None)
    if not isinstance(record, Mapping) or record.get(ACTION_FILTER_KEY) is None:
        return 0.0
    return check_action_filter_alpha(record[ACTION_FILTER_KEY], f"the model's record's {ACTION_FILTER_KEY}")


def write_action_filter(path: str | Path, alpha: float) -> Path:
    """Record the deployment low-pass ``alpha`` with the saved model at ``path`` (:data:`ACTION_FILTER_KEY`).

    In the training record inside its zip and in the ``training.json`` beside it
    (where there is one), each replaced atomically; :class:`ModelPolicy` (so
    ``evaluate``, ``rollout`` and the per-cell table) then applies it. A model
    without a training record is refused (a record is what says how to act with
    it). Returns the model's path.
    """
    alpha = check_action_filter_alpha(alpha)
    path = model_path(path)
    model = load_model(path)
    record = getattr(model, RECORD_ATTRIBUTE, None)
    if not isinstance(record, Mapping):
        raise ValueError(f"the model at {str(path)!r} has no training record to hold its action filter")
    attach_training_record(model, {**record, ACTION_FILTER_KEY: alpha})
    save_model(model, path)
    beside = path.parent / RECORD_NAME
    if beside.is_file():
        write_training_record(path.parent, {**json.loads(beside.read_text()), ACTION_FILTER_KEY: alpha})
    return path


def model_view(model, config: CascadeFormationConfig, obs_dim: int) -> str:
    """``"shared"`` or ``"central"``: which of ``config``'s observations ``model`` takes; ValueError for neither."""
    shape = model.observation_space.shape
    if shape == (obs_dim,):
        return "shared"
    if shape == (config.n_followers * obs_dim,):
        return "central"
    raise ValueError(f"model observations of shape {shape} fit neither one follower ({obs_dim},) nor the "
                     f"fleet ({config.n_followers * obs_dim},) of this config: train and evaluate with the same config")


class ModelPolicy:
    """A saved or live model acting on the centralized gym env (``(N D,)`` observations).

    A shared model is applied to each follower's slice of the observation; a
    central model to the whole of it.

    The applied action is low-passed, ``u_t = alpha u_(t-1) + (1 - alpha) pi(o_t)``
    per fleet and follower in the normalized action space, with ``u = 0`` before
    an episode's first step: ``alpha = 0`` applies the policy's own actions. A
    first-order filter with time constant ``dt / (1 - alpha)``, so a deployed
    policy commands smoothly (the robot's actuators would see the filtered
    command). ``action_filter_alpha=None`` takes the model's training record's
    (:data:`ACTION_FILTER_KEY`; 0 without one). The filter is not part of the
    SB3 model: ``model.predict`` gives the unfiltered actions, and a model that
    observes its own last action (``observe_last_action``) sees the filtered one
    the env applied. A filter needs
    ``fleet`` (the :class:`~cascade_env.core.fleet.Fleet` acted on) to restart at
    each new episode (its ``episode_id``).

    A residual model (``design: residual`` in its record, :mod:`training.residual`)
    gives corrections to the VR law: the applied action is the VR law's on ``task``
    (given as ``task=``; its ``fleet`` is then the one filtered) plus the bounded
    correction, before the filter.
    """

    def __init__(self, model, config: CascadeFormationConfig, obs_dim: int, fleet=None,
                 action_filter_alpha: float | None = None, task=None) -> None:
        from .residual import record_design

        self.model = model
        self.view = model_view(model, config, obs_dim)
        fleet = task.fleet if fleet is None and task is not None else fleet
        # A residual model's action is a correction to the VR law (training.residual), which reads the task.
        self.design, self.residual_scale = record_design(getattr(model, RECORD_ATTRIBUTE, None))
        self._vr = None
        if self.design == "residual":
            if task is None:
                raise ValueError("the model is a residual design (its action corrects the VR law), which needs the "
                                 "task it acts on: ModelPolicy(..., task=task)")
            from baselines.policies import StrategyPolicy

            self._vr = StrategyPolicy(task, "vr")
        self.n, self.obs_dim = config.n_followers, obs_dim
        self.action_filter_alpha = (record_action_filter_alpha(model) if action_filter_alpha is None
                                    else check_action_filter_alpha(action_filter_alpha))
        if self.action_filter_alpha > 0.0 and fleet is None:
            raise ValueError(f"action_filter_alpha = {self.action_filter_alpha:g} needs the fleet the policy acts "
                             "on (ModelPolicy(..., fleet=task.fleet)) to restart the filter each episode; "
                             "give action_filter_alpha=0 for the unfiltered policy")
        self.fleet = fleet
        self._applied: np.ndarray | None = None
        self._seen_episode: np.ndarray | None = None

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float32)
        if self.view == "shared":
            action, _ = self.model.predict(obs.reshape(-1, self.obs_dim), deterministic=True)
            action = action.reshape(obs.shape[:-1] + (2 * self.n,))
        else:
            action, _ = self.model.predict(obs, deterministic=True)
        if self._vr is not None:
            from .residual import apply_correction

            base = self._vr.actions().reshape(action.shape)
            action = apply_correction(base, action, self.residual_scale).astype(np.float32)
        return action if self.action_filter_alpha == 0.0 else self._filter(action)

    def _filter(self, action: np.ndarray) -> np.ndarray:
        episode = self.fleet.episode_id
        rows = action.reshape(len(episode), -1)
        if self._applied is None or self._applied.shape != rows.shape:
            self._applied = np.zeros(rows.shape, dtype=np.float64)
            self._seen_episode = episode.copy()
        fresh = episode != self._seen_episode
        self._applied[fresh] = 0.0
        self._seen_episode = episode.copy()
        alpha = self.action_filter_alpha
        self._applied *= alpha
        self._applied += (1.0 - alpha) * rows
        return self._applied.astype(action.dtype).reshape(action.shape)
