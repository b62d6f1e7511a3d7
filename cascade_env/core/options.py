"""Options declared once: each field of a config dataclass carries its group, help and unit.

A field is declared ``name: type = option(default, group, help, unit)``: the
default, and in :func:`dataclasses.field`'s metadata the rest. From
:func:`dataclasses.fields` and that metadata come the command line's flags
(``training.cli``), the fields a trained model records (:func:`observed_fields`),
the class's ``Attributes`` docs (:func:`attributes_doc`) and the table of
``docs/config.md`` (:func:`fields_table_markdown`); the type annotation says how
a value is read from text (:func:`parse_value`). A new field is then one
declaration plus its validation in the class's ``__post_init__``.

``docs/config.md`` is :func:`fields_table_markdown`'s text: after a change to a
field, write it again with ``python -c "from cascade_env.core.options import
fields_table_markdown as t; print(t(), end='')" > docs/config.md``.
"""

from __future__ import annotations

import dataclasses
import json
import re
import textwrap
import types
import typing
from typing import Any

__all__ = ["GROUPS", "option", "declared", "field_type", "parse_value", "value_text", "type_text", "flag_of",
           "observed_fields", "attributes_doc", "fields_table_markdown"]

#: The groups a field belongs to, in the order the command line's help and the tables show them.
GROUPS: dict[str, str] = {
    "cell": "the task: team size, formation and leader path (what a task set's cell sets)",
    "scenario": "slot spacing, leader speed, the start, the episode's length and end, the formation tolerance",
    "robot": "the control period and the robots' bodies and limits",
    "observation": "what each agent observes",
    "reward": "the reward's terms: weights and scales",
    "render": "render()'s frames",
    "simulation": "the simulation's floating-point type",
}


def option(default: Any, group: str, help: str, unit: str | None = None, *, flag: bool | str = False,
           observed: bool | None = None) -> Any:
    """A dataclass field with its ``default`` and, in its metadata, what the rest of the project reads of it.

    ``group`` is one of :data:`GROUPS`; ``help`` says what the field is, its
    accepted range and why, in plain text (the command line shows it as it is);
    ``unit`` is the unit of a number (``"m"``, ``"m/s"``; ``None`` for none).
    ``flag`` gives the field a command-line flag of its own: ``True`` for
    ``--field-name``, or the flag's name (a bool's flag sets the value other
    than the default); without one it is given as ``--config FIELD=VALUE``.
    ``observed``: a model trained on one value acts correctly only on that value
    (what it observes, or the scales and time step it acts with); by default,
    the fields of the ``observation`` group.
    """
    if group not in GROUPS:
        raise ValueError(f"group must be one of {list(GROUPS)}, got {group!r}")
    if not isinstance(help, str) or not help.strip():
        raise ValueError("help must be a non-empty text saying what the field is")
    metadata = {"group": group, "help": " ".join(help.split()), "unit": unit, "flag": flag,
                "observed": group == "observation" if observed is None else bool(observed)}
    return dataclasses.field(default=default, metadata=metadata)


def declared(cls: type) -> tuple[dataclasses.Field, ...]:
    """The fields of the dataclass ``cls`` a caller sets (``init``), each declared by :func:`option`.

    ``ValueError`` naming a field that was declared without :func:`option`'s metadata.
    """
    found = tuple(f for f in dataclasses.fields(cls) if f.init)
    bare = [f.name for f in found if "group" not in f.metadata]
    if bare:
        raise ValueError(f"{cls.__name__}: fields {bare} are declared without option(...): give each its "
                         "group, help and unit")
    return found


def field_type(cls: type, name: str) -> Any:
    """The annotation of ``cls``'s field ``name``, evaluated (``int | None``, ``tuple[str, ...]``)."""
    return typing.get_type_hints(cls)[name]


def _union_parts(hint: Any) -> tuple[Any, ...]:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint)
    return (hint,)


def parse_value(hint: Any, text: str) -> Any:
    """``text`` read as a value of the type ``hint``; what does not read as that type is returned as it is.

    ``true``/``false`` for a bool, a number for an int or a float (``3.5`` for an
    int stays a float), ``none`` where ``None`` is allowed, comma-separated
    items for a tuple (``-8,0``; ``""`` for the empty tuple), and a JSON list
    where a text or a tuple is allowed (custom slots ``[[-1, 0.5], [-1, -0.5]]``).
    A text that is not of the type is passed on unchanged, so that the config's
    own validation refuses it, naming the field and the accepted range.
    ``ValueError`` only for a list with an empty item (``circle,``).
    """
    parts = _union_parts(hint)
    stripped = text.strip()
    if type(None) in parts and stripped.lower() == "none":
        return None
    parts = tuple(p for p in parts if p is not type(None))
    if len(parts) > 1 and any(typing.get_origin(p) is tuple or p is tuple for p in parts) \
            and stripped.startswith("["):
        try:
            return json.loads(stripped)
        except ValueError:
            return text
    kind = parts[0]
    if kind is bool:
        return {"true": True, "false": False}.get(stripped.lower(), text)
    if kind in (int, float):
        for read in ((int, float) if kind is int else (float,)):
            try:
                return read(stripped)
            except ValueError:
                pass
        return text
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if not stripped:
            return ()
        items = [item.strip() for item in stripped.strip("()[]").split(",")]
        if not all(items):
            what = "names" if args[0] is str else "values"
            raise ValueError(f"expected {what} separated by commas, got {text!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            hints = [args[0]] * len(items)
        else:
            hints = list(args) if len(args) == len(items) else [args[0]] * len(items)
        return tuple(parse_value(h, item) for h, item in zip(hints, items))
    return text


def value_text(value: Any) -> str:
    """``value`` as the command line writes it (what :func:`parse_value` reads back): ``true``, ``-8,0``, ``none``."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(value_text(v) for v in value) if all(not isinstance(v, tuple) for v in value) \
            else json.dumps(value)
    return repr(value) if isinstance(value, float) else str(value)


def type_text(hint: Any) -> str:
    """The annotation as a reader writes it: ``int | None``, ``tuple[float, float]``."""
    if isinstance(hint, type) and not typing.get_args(hint):
        return "None" if hint is type(None) else hint.__name__
    parts = _union_parts(hint)
    if len(parts) > 1:
        return " | ".join(type_text(p) for p in parts)
    args = ", ".join("..." if a is Ellipsis else type_text(a) for a in typing.get_args(hint))
    return f"{typing.get_origin(hint).__name__}[{args}]"


def flag_of(f: dataclasses.Field) -> str | None:
    """The command-line flag of its own the field ``f`` has (``--n-followers``), ``None`` if it has none."""
    flag = f.metadata.get("flag", False)
    if flag is True:
        return "--" + f.name.replace("_", "-")
    return flag or None


def observed_fields(cls: type) -> tuple[str, ...]:
    """The fields of ``cls`` a trained model must be run with as it was trained (metadata ``observed``)."""
    return tuple(f.name for f in declared(cls) if f.metadata["observed"])


def _described(f: dataclasses.Field) -> str:
    unit = f.metadata["unit"]
    return f"{f.metadata['group']}{f'; {unit}' if unit else ''}"


def attributes_doc(cls: type, indent: str = "    ") -> str:
    """An ``Attributes:`` section for ``cls``'s docstring, one entry a field, from the metadata (``indent`` deep)."""
    lines = [f"{indent}Attributes:"]
    for f in declared(cls):
        entry = f"{f.name} ({_described(f)}; default {f.default!r}): {f.metadata['help']}"
        lines += textwrap.wrap(entry, 100, initial_indent=indent * 2, subsequent_indent=indent * 3,
                               break_on_hyphens=False)
    return "\n".join(lines)


def _cell(text: str) -> str:
    # One line; a | would end the cell, and <seed> would read as an HTML tag.
    return re.sub(r"\s+", " ", text).replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")


def fields_table_markdown(cls: type | None = None) -> str:
    """The Markdown table of ``cls``'s fields (the config by default): what ``docs/config.md`` holds.

    One row a field, in declaration order: its name, group, type, default,
    unit, how the command line sets it and its help.
    """
    if cls is None:
        from .config import CascadeFormationConfig as cls
    rows = [f"# `{cls.__name__}`: every option",
            "",
            f"Generated from the fields' declarations in `{cls.__module__}` by "
            "`cascade_env.core.options.fields_table_markdown()`; a test checks it is up to date. Every field is "
            "a keyword of `parallel_env(...)`, `gym.make(...)` and the config, and a command-line option of "
            "`cascade-formation rollout`, `evaluate`, `train` and `dataset`: its own flag, or `--config "
            "FIELD=VALUE`. Invalid values raise `ValueError` naming the field and the accepted range.",
            "",
            "Groups: " + "; ".join(f"**{name}**, {text}" for name, text in GROUPS.items()) + ".",
            "",
            "| field | group | type | default | unit | command line | help |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for f in declared(cls):
        flag = flag_of(f) or f"--config {f.name}=..."
        unit = f.metadata["unit"] or "-"
        rows.append(f"| `{f.name}` | {f.metadata['group']} | `{_cell(type_text(field_type(cls, f.name)))}` | "
                    f"`{_cell(repr(f.default))}` | {unit} | `{flag}` | {_cell(f.metadata['help'])} |")
    return "\n".join(rows) + "\n"
