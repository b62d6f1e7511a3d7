"""What a training algorithm is told: typed, validated settings, their defaults in ``hyperparameters.json``.

Each field of :class:`PPOSettings`, :class:`BCSettings` and :class:`DAggerSettings`
declares once, in its metadata (:func:`setting`), the rule its value must meet and
its help (and unit where it has one); the validation and :func:`settings_help`
read them from there. The values are only in
``training/hyperparameters.json``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .precision import PRECISIONS

__all__ = ["HYPERPARAMETERS", "VIEWS", "ENCODERS", "setting", "rule_text", "TrainingSettings", "PPOSettings",
           "ImitationSettings", "BCSettings", "DAggerSettings", "SETTINGS", "settings_for", "hyperparameters",
           "settings_help"]

HYPERPARAMETERS = Path(__file__).with_name("hyperparameters.json")
VIEWS = ("shared", "central")
# The policy encoders: SB3's flat MLP, or attention over the neighbours (training.encoders).
ENCODERS = ("mlp", "attention")


# -- the value rules -----------------------------------------------------------------------------
# A rule is a tuple: ("int", low), ("bool",), ("choice", options), ("layers",) or
# ("float", low, high, low_open, high_open).
_POSITIVE = ("float", 0.0, math.inf, True, False)
_NON_NEGATIVE = ("float", 0.0, math.inf, False, False)
_ANY = ("float", -math.inf, math.inf, False, False)
_UNIT = ("float", 0.0, 1.0, False, False)
_FRACTION = ("float", 0.0, 1.0, True, False)  # (0, 1]
_COUNT = ("int", 1)


def rule_text(rule: tuple) -> str:
    """What ``rule`` accepts, in words: ``an integer >= 1``, ``in (0, 1]``, ``one of ['shared', 'central']``."""
    kind = rule[0]
    if kind == "int":
        return f"an integer >= {rule[1]}"
    if kind == "bool":
        return "true or false"
    if kind == "choice":
        return f"one of {list(rule[1])}"
    if kind == "layers":
        return "a list of layer widths, integers >= 1 (e.g. [256, 256])"
    _, low, high, low_open, high_open = rule
    if high == math.inf:
        return "a finite number" + ("" if low == -math.inf else f" {'>' if low_open else '>='} {low:g}")
    return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def _accepts(value: Any, rule: tuple) -> bool:
    kind = rule[0]
    if kind == "bool":
        return isinstance(value, (bool, np.bool_))
    if kind == "choice":
        return value in rule[1]
    if isinstance(value, (bool, np.bool_)):
        return False
    if kind == "int":
        return isinstance(value, (int, np.integer)) and value >= rule[1]
    if kind == "layers":
        return isinstance(value, (list, tuple)) and all(
            isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) and v >= 1 for v in value)
    _, low, high, low_open, high_open = rule
    return isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value) and not (
        (value <= low if low_open else value < low) or (value >= high if high_open else value > high))


def _check_value(name: str, value: Any, rule: tuple) -> Any:
    """``value`` checked against ``rule`` and normalized (lists of layers to tuples); ValueError naming ``name``."""
    if not _accepts(value, rule):
        raise ValueError(f"{name} must be {rule_text(rule)}, got {value!r}")
    kind = rule[0]
    if kind == "int":
        return int(value)
    if kind == "bool":
        return bool(value)
    if kind == "layers":
        return tuple(int(v) for v in value)
    return value if kind == "choice" else float(value)


def setting(rule: tuple, help: str, unit: str = "") -> Any:
    """A required field of a :class:`TrainingSettings`: its value ``rule`` and its ``help`` (and ``unit``), once.

    In the field's metadata (``rule``, ``help``, ``unit``), where the validation
    and :func:`settings_help` read them.
    """
    return field(metadata={"rule": rule, "help": help, "unit": unit})


def _unknown(kind: str, names: list[str], known: list[str], where: str = "") -> ValueError:
    hints = []
    for name in names:
        close = difflib.get_close_matches(str(name), known, n=1)
        hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return ValueError(f"{where}unknown {kind} setting(s) {', '.join(hints)}; the {kind} settings are {sorted(known)}")


# -- typed training settings -------------------------------------------------------------------
@dataclass(frozen=True)
class TrainingSettings:
    """What one training algorithm is told: a frozen, validated dataclass, as the env's config is.

    Every field is required and checked when the settings are built against the
    rule its metadata declares (:func:`setting`): a value out of its range raises
    ``ValueError`` naming the field and the range, and an unknown or misspelled
    name (in ``hyperparameters.json``, a keyword, or ``--set`` on the command
    line) raises ``ValueError`` naming it and the closest known one, where a
    dict's ``get`` would have used the default instead. :meth:`defaults` reads
    ``training/hyperparameters.json``, the one place the defaults are written.
    """

    ALGO: ClassVar[str] = ""

    # What every learner is told: the view, the network, the fit.
    view: str = setting(("choice", VIEWS), "one policy shared by every follower (shared) or one for the fleet "
                                           "(central)")
    learning_rate: float = setting(_POSITIVE, "Adam's learning rate")
    batch_size: int = setting(_COUNT, "minibatch size", "samples")
    net_arch: tuple[int, ...] = setting(("layers",), "hidden layer widths of the policy (and of PPO's value "
                                                     "network)")
    encoder: str = setting(("choice", ENCODERS), "the observation's encoder: mlp (the flat vector) or attention "
                                                 "over the neighbours (training.encoders; shared view only)")
    encoder_width: int = setting(_COUNT, "the attention encoder's embedding width", "features")
    train_precision: str = setting(("choice", PRECISIONS), "the arithmetic of the policy's encoder and hidden "
                                                           "layers while training: float32, or bfloat16 (CPU "
                                                           "autocast; heads, parameters and saved models stay "
                                                           "float32; training.precision)")

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _check_value(f.name, getattr(self, f.name), f.metadata["rule"]))
        if self.encoder != "mlp" and self.view != "shared":
            raise ValueError(f"encoder={self.encoder!r} reads one follower's observation: it needs view='shared', "
                             f"got view={self.view!r} (use encoder='mlp' for a {self.view} policy)")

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

    Each field's rule and help are in its metadata (:func:`settings_help` lists them).
    """

    ALGO: ClassVar[str] = "ppo"

    n_fleets: int = setting(_COUNT, "fleets stepped side by side", "fleets")
    n_steps: int = setting(_COUNT, "steps of each fleet between updates (SB3's n_steps)", "steps")
    n_epochs: int = setting(_COUNT, "passes over each rollout (SB3's n_epochs)")
    gamma: float = setting(_FRACTION, "discount factor")
    gae_lambda: float = setting(_UNIT, "GAE's lambda")
    clip_range: float = setting(_POSITIVE, "PPO's clipping range of the probability ratio")
    ent_coef: float = setting(_NON_NEGATIVE, "entropy coefficient of the loss")
    vf_coef: float = setting(_NON_NEGATIVE, "value function coefficient of the loss")
    max_grad_norm: float = setting(_POSITIVE, "gradients clipped to this norm")
    log_std_init: float = setting(_ANY, "the Gaussian policy's initial log standard deviation (with use_sde, of "
                                        "gSDE's exploration weights)")
    use_sde: bool = setting(("bool",), "generalized state-dependent exploration (SB3's gSDE): the exploration "
                                       "noise is a function of the state, held for sde_sample_freq steps, rather "
                                       "than drawn afresh every step; a fine-tune keeps its model's")
    sde_sample_freq: int = setting(("int", -1), "steps between draws of gSDE's exploration weights (-1 or 0: once a "
                                                "rollout)", "steps")
    checkpoint_every_steps: int = setting(_COUNT, "timesteps between checkpoints", "timesteps")
    finetune_learning_rate: float = setting(_POSITIVE, "a fine-tune's (init) learning rate unless learning_rate "
                                                       "is given")
    train_through_collisions: bool = setting(("bool",), "training episodes go on after a collision (scores still "
                                                        "end them)")
    stagger_first_episodes: bool = setting(("bool",), "the fleets' first episodes end at staggered steps")
    crowded_start_fraction: float = setting(_UNIT, "fraction of the training episodes (of those the hard starts "
                                                   "leave) drawn in a shrunk spawn rectangle, as crowded as a larger "
                                                   "team's start (training.episode_starts.CrowdedStarts)")
    crowded_start_area_min: float = setting(_FRACTION, "a crowded start's spawn area is a uniform fraction in "
                                                       "[crowded_start_area_min, 1] of the config's rectangle")
    finetune_value_warmup_fraction: float = setting(("float", 0.0, 1.0, False, True),
                                                    "fraction of a fine-tune's timesteps spent on the value "
                                                    "function alone first")
    finetune_value_warmup_epochs: int = setting(_COUNT, "n_epochs of the critic's warm-up updates")
    finetune_value_warmup_learning_rate: float = setting(_POSITIVE, "the critic's warm-up learning rate")
    finetune_hard_start_fraction: float = setting(_UNIT, "fraction of a fine-tune's episodes started from those "
                                                         "the starting model failed")
    finetune_hard_start_probe_episodes: int = setting(("int", 0), "episodes of the starting model probed for "
                                                                  "hard starts", "episodes")
    finetune_imitation_steps: int = setting(("int", 0), "Adam steps fitting the actor to the expert's near-contact "
                                                        "actions after each PPO update (0: none)")
    finetune_imitation_batch_size: int = setting(_COUNT, "minibatch size of the expert imitation", "samples")
    finetune_imitation_learning_rate: float = setting(_POSITIVE, "learning rate of the expert imitation")


@dataclass(frozen=True)
class ImitationSettings(TrainingSettings):
    """What behaviour cloning and DAgger are both told (the fit's schedule, its weights, the expert's noise)."""

    final_lr_fraction: float = setting(_FRACTION, "a fit's learning rate falls along a cosine to this fraction "
                                                  "of it")
    near_contact_weight: float = setting(_POSITIVE, "sample weight of the states near clearance contact")
    action_noise_std: float = setting(_NON_NEGATIVE, "standard deviation of the DART noise on the expert's "
                                                     "driving actions while collecting, its labels clean",
                                      "normalized action units")


@dataclass(frozen=True)
class BCSettings(ImitationSettings):
    """Behaviour cloning's settings; see :func:`~training.bc.train_bc`.

    Each field's rule and help are in its metadata (:func:`settings_help` lists them).
    """

    ALGO: ClassVar[str] = "bc"

    episodes: int = setting(_COUNT, "expert episodes collected (live; a dataset brings its own)", "episodes")
    epochs: int = setting(_COUNT, "passes over the data")


@dataclass(frozen=True)
class DAggerSettings(ImitationSettings):
    """DAgger's settings; see :func:`~training.dagger.train_dagger`.

    Each field's rule and help are in its metadata (:func:`settings_help` lists them).
    """

    ALGO: ClassVar[str] = "dagger"

    iterations: int = setting(_COUNT, "rounds of collect, label, refit")
    episodes_per_iteration: int = setting(_COUNT, "episodes collected each iteration", "episodes")
    epochs_per_iteration: int = setting(_COUNT, "passes over the aggregate data each iteration")
    beta_decay: float = setting(_UNIT, "the expert drives a fleet with probability beta_decay ** iteration")
    lr_decay: float = setting(_FRACTION, "each iteration's learning rate is scaled by lr_decay ** iteration")
    collect_through_collisions: bool = setting(("bool",), "the data fleets go on after a collision")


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


def settings_help(algo: str, defaults: bool = True) -> list[str]:
    """One line a setting of ``algo``, from the fields' metadata: ``NAME: help [unit]; rule (default: VALUE)``.

    What ``train ALGO --set NAME=VALUE`` accepts; ``defaults`` adds each value of
    ``training/hyperparameters.json``.
    """
    if algo not in SETTINGS:
        raise ValueError(f"no settings for {algo!r}; algorithms with settings: {sorted(SETTINGS)}")
    values = settings_for(algo).to_dict() if defaults else {}
    lines = []
    for f in fields(SETTINGS[algo]):
        unit = f" [{f.metadata['unit']}]" if f.metadata["unit"] else ""
        default = f" (default: {json.dumps(values[f.name])})" if f.name in values else ""
        lines.append(f"{f.name}: {f.metadata['help']}{unit}; {rule_text(f.metadata['rule'])}{default}")
    return lines
