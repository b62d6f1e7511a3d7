"""The config's command-line options, generated from its fields, and the config they ask for.

:func:`add_config_options` gives a parser a flag for each field that has one and
``--config FIELD=VALUE`` for the others; :func:`config_changes`,
:func:`config_from_args` and :func:`merge_config` read them back from the parsed
arguments.
"""

from __future__ import annotations

import argparse
import typing

from cascade_env.core.config import CascadeFormationConfig, observation_fields
from cascade_env.core.options import GROUPS, declared, field_type, flag_of, parse_value, value_text

__all__ = ["add_config_options", "config_changes", "config_from_args", "merge_config"]


_FIELDS = declared(CascadeFormationConfig)
#: The config fields with a flag of their own, each with it (``n_followers``: ``--n-followers``); the rest
#: are given as ``--config FIELD=VALUE``.
_FLAGS = {f.name: flag_of(f) for f in _FIELDS if flag_of(f)}
_CONFIG_ITEM_FIELDS = tuple(f.name for f in _FIELDS if f.name not in _FLAGS)


def _option_text(name: str) -> str:
    """How the command line gives the config field ``name``: its flag, else ``--config name=...``."""
    return _FLAGS.get(name) or f"--config {name}=..."


def _flag_name(name: str) -> str:
    """The option that gave the field ``name``, as argparse names one in its errors: its flag, else ``--config``."""
    return _FLAGS.get(name, "--config")


def _read_field(name: str, text: str):
    """``text`` read by the type of the config field ``name`` (what it cannot read, the config's checks refuse)."""
    try:
        return parse_value(field_type(CascadeFormationConfig, name), text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _field_parser(name: str):
    def parse(text: str):
        return _read_field(name, text)

    parse.__name__ = name
    return parse


def _config_item(text: str) -> tuple[str, object]:
    """``FIELD=VALUE`` of ``--config``: a config field without a flag of its own, VALUE read by its type."""
    import difflib

    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"must be FIELD=VALUE (e.g. reward_progress=2 or spawn_x_range_m=-8,0), "
                                         f"got {text!r}")
    if name in _FLAGS:
        raise argparse.ArgumentTypeError(f"{name} has a flag of its own: give {_FLAGS[name]}")
    if name not in _CONFIG_ITEM_FIELDS:
        close = difflib.get_close_matches(name, _CONFIG_ITEM_FIELDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise argparse.ArgumentTypeError(f"unknown config field {name!r}{hint}; the fields --config takes are "
                                         f"{', '.join(_CONFIG_ITEM_FIELDS)}")
    return name, _read_field(name, raw)


def _flag_help(f) -> str:
    """A flag's help from its field's metadata: what it sets, the help, the unit and the default (generated)."""
    unit = f" [{f.metadata['unit']}]" if f.metadata["unit"] else ""
    text = f"{f.metadata['help']}{unit} (default: {value_text(f.default) or 'none'})"
    if field_type(CascadeFormationConfig, f.name) is bool:
        text = f"sets {f.name}={value_text(not f.default)}: {text}"
    return text.replace("%", "%%")  # argparse %-formats help


def _metavar(name: str) -> str | None:
    kind = field_type(CascadeFormationConfig, name)
    if typing.get_origin(kind) is tuple:
        return "NAME,..." if typing.get_args(kind)[-1] is Ellipsis else "LOW,HIGH"
    return None


def _config_help() -> str:
    by_group = {group: [f.name for f in _FIELDS if f.name not in _FLAGS and f.metadata["group"] == group]
                for group in GROUPS}
    listed = "; ".join(f"{group}: {', '.join(names)}" for group, names in by_group.items() if names)
    return ("a config field without a flag of its own, VALUE read by the field's type: true or false, a number, "
            "none where none is allowed, comma-separated items for a pair or a list (--config reward_progress=2 "
            "--config spawn_x_range_m=-8,0); repeat it for more fields. An unknown FIELD, or a value the config "
            f"refuses, is an error naming it (not train's --set, which sets training settings). Fields: {listed}. "
            "docs/config.md tables every field with its default, unit and range").replace("%", "%%")


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """The config's options every env-driving command takes, generated from its fields (:func:`config_changes`).

    A field with a flag of its own gets it, in the argument group of its field's
    group, its help, unit and default from the field's metadata; a bool's flag
    sets the value other than the default. Every other field is given by
    ``--config FIELD=VALUE``. A flag left out leaves no attribute (the default
    is the config's, or a model's where one brings its config).
    """
    groups = {}
    for f in _FIELDS:
        if f.name not in _FLAGS:
            continue
        group = f.metadata["group"]
        if group not in groups:
            groups[group] = parser.add_argument_group(f"config: {group}", GROUPS[group])
        if field_type(CascadeFormationConfig, f.name) is bool:
            groups[group].add_argument(_FLAGS[f.name], dest=f.name, action="store_const", const=not f.default,
                                       default=argparse.SUPPRESS, help=_flag_help(f))
        else:
            groups[group].add_argument(_FLAGS[f.name], dest=f.name, type=_field_parser(f.name),
                                       default=argparse.SUPPRESS, metavar=_metavar(f.name), help=_flag_help(f))
    parser.add_argument_group("config: the other fields").add_argument(
        "--config", dest="config_fields", action="append", type=_config_item, default=[], metavar="FIELD=VALUE",
        help=_config_help())


# The options a task set's cells set themselves (the config's "cell" group), refused beside --tasks.
_CELL_FIELDS = tuple(f.name for f in _FIELDS if f.metadata["group"] == "cell")


def config_changes(args: argparse.Namespace) -> dict:
    """The config fields the command line gives, by name: the fields' own flags, then ``--config``'s items."""
    changes = {f.name: getattr(args, f.name) for f in _FIELDS if f.name in _FLAGS and hasattr(args, f.name)}
    changes.update(getattr(args, "config_fields", None) or [])
    return changes


def _flagged(exc: ValueError, changes: dict) -> ValueError:
    """The config's ValueError prefixed with the option that gave the field it names first (``argument --dtype: ...``).

    Unchanged where it names none of ``changes``.
    """
    import re

    text = str(exc)
    named = [(m.start(), name) for name in changes if (m := re.search(rf"(?<!\w){re.escape(name)}(?!\w)", text))]
    if not named:
        return exc
    return ValueError(f"argument {_flag_name(min(named)[1])}: {text}")


def config_from_args(args: argparse.Namespace):
    """The config the command-line options ask for (defaults where absent).

    A value the config refuses raises its ValueError, prefixed with the option
    that gave it (``argument --n-followers: n_followers must be ...``,
    ``argument --config: reward_progress must be ...``).
    """
    changes = config_changes(args)
    try:
        return CascadeFormationConfig(**changes)
    except ValueError as exc:
        raise _flagged(exc, changes) from None


def merge_config(base, args: argparse.Namespace, where: str, what: str = "the model", strict: bool = False):
    """``base`` (a model's or a dataset's config, read from ``where``) with the command line's options applied.

    The fields a model must run with as it was trained (the observation options,
    ``dt_s``, ``v_max_m_s``, ``omega_max_rad_s``:
    :func:`~cascade_env.core.config.observation_fields`) must agree with ``base``:
    ``--observe-plan`` for a model trained without the plan (or
    ``--no-last-action`` for one trained with it, ``--config n_neighbours=5`` for
    one trained on 3) is refused, naming both sides; left out, they are
    ``base``'s. The other options (``--n-followers``, ``--formation``,
    ``--trajectory``, ``--max-steps``, ``--dtype``, ``--config
    reward_progress=2``, ...) change ``base`` where given (evaluating a model on
    another scenario), unless ``strict`` (a dataset: its episodes are what they
    are), where a value other than ``base``'s is refused too.
    """
    changes = config_changes(args)
    observed = observation_fields()
    for name, value in changes.items():
        if name in observed and value != getattr(base, name):
            flag = _option_text(name)
            raise ValueError(f"argument {_flag_name(name)}: {what} was trained with {name}={getattr(base, name)} "
                             f"({where}), and {flag} asks for {name}={value}; leave {flag} out: {what}'s config "
                             "is used")
    changes = {name: value for name, value in changes.items() if value != getattr(base, name)}
    if strict and changes:
        name, value = next(iter(changes.items()))
        raise ValueError(f"argument {_flag_name(name)}: {value!r} here, but {what} holds {name}="
                         f"{getattr(base, name)!r} ({where}); leave {_option_text(name)} out: {what}'s config is used")
    if not changes:
        return base
    try:
        return base.replace(**changes)
    except ValueError as exc:
        raise _flagged(exc, changes) from None
