"""Options from one declaration: the command line, a model's observation fields and docs/config.md come from
the config's fields and their metadata, and every field is settable from the command line."""

import argparse
import dataclasses
import typing
from pathlib import Path

import pytest

from cascade_env.core import options
from cascade_env.core.config import CascadeFormationConfig, observation_fields
from training import cli

ROOT = Path(__file__).resolve().parents[1]
FIELDS = options.declared(CascadeFormationConfig)
# The text fields take names no rule derives from their type: one valid name each, other than the default.
NAMES = {"formation": "wedge", "trajectory": "circle", "slot_assignment": "index", "dtype": "float32",
         "formation_variants": "wedge", "path_variants": "circle", "plan_error": "slot",
         "pop_observed": "until_slot"}
UNIT_OF_SUFFIX = (("_m_s", "m/s"), ("_rad_s", "rad/s"), ("_px_per_m", "px/m"), ("_per_m", "1/m"),
                  ("_per_rad", "1/rad"), ("_px", "px"), ("_m", "m"), ("_rad", "rad"), ("_s", "s"))


def _hint(name: str):
    return options.field_type(CascadeFormationConfig, name)


def _base(hint):
    """``int`` of ``int | None``: the type a value is read as."""
    parts = [p for p in typing.get_args(hint) if p is not type(None)] or [hint]
    return hint if typing.get_origin(hint) is tuple else parts[0]


def _valid_text(f: dataclasses.Field) -> str:
    """A value the config accepts for ``f`` alone, other than its default, as the command line writes it."""
    kind, default = _base(_hint(f.name)), f.default
    if f.name in NAMES:
        return NAMES[f.name]
    if kind is bool:
        return options.value_text(not default)
    if kind is int:
        return "100" if default is None else str(default + 1)
    if kind is float:
        return repr(0.7 if default is None else 1.5 * default or 0.5)
    if typing.get_origin(kind) is tuple:  # a (low, high) range
        return options.value_text(tuple(1.5 * v for v in default))
    raise AssertionError(f"no valid value for {f.name} of type {kind}: add it to NAMES")


def _invalid_text(f: dataclasses.Field) -> str:
    """A value the config refuses for ``f``: negative numbers, a name of nothing, a range the wrong way round."""
    kind = _base(_hint(f.name))
    if kind is bool:
        return "maybe"
    if kind is int:
        return "-1"
    if kind is float:
        return "-1.5"
    if typing.get_origin(kind) is tuple and typing.get_args(kind)[-1] is not Ellipsis:
        return "1,0"
    return "no-such-name"


def _argv(f: dataclasses.Field, text: str) -> list[str]:
    flag = options.flag_of(f)
    if flag is None:
        return ["--config", f"{f.name}={text}"]
    return [flag] if _hint(f.name) is bool else [flag, text]


def _own_message(name: str, text: str) -> str:
    """The config's own ValueError for ``name`` given as ``text``, built in Python."""
    with pytest.raises(ValueError) as caught:
        CascadeFormationConfig(**{name: options.parse_value(_hint(name), text)})
    return str(caught.value)


def test_every_field_is_declared_with_its_group_help_and_unit():
    names = [f.name for f in dataclasses.fields(CascadeFormationConfig) if f.init]
    assert [f.name for f in FIELDS] == names and len(names) > 40
    for f in FIELDS:
        assert f.metadata["group"] in options.GROUPS and len(f.metadata["help"]) > 20, f.name
        assert f.metadata["unit"] is None or isinstance(f.metadata["unit"], str), f.name
    # The unit a field's name ends in is its unit.
    for f in FIELDS:
        unit = next((u for suffix, u in UNIT_OF_SUFFIX if f.name.endswith(suffix)), None)
        assert unit is None or f.metadata["unit"] == unit, (f.name, f.metadata["unit"])
    assert {"observation", "reward", "cell", "scenario"} <= {f.metadata["group"] for f in FIELDS}
    with pytest.raises(ValueError, match="group must be one of"):
        options.option(1, "no-such-group", "a field of no group")


def test_the_command_line_is_generated_from_the_fields():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for command in ("rollout", "evaluate", "dataset"):
        actions = {a.dest: a for a in sub.choices[command]._actions}
        for f in FIELDS:
            flag = options.flag_of(f)
            if flag is not None:
                assert actions[f.name].option_strings == [flag], (command, f.name)
                assert f.metadata["help"][:40] in actions[f.name].help.replace("%%", "%")
            else:
                assert f.name in actions["config_fields"].help, (command, f.name)
    # The flags the command line had before, spelt as they were.
    rollout = sub.choices["rollout"]._option_string_actions
    for flag in ("--n-followers", "--formation", "--trajectory", "--mirror-trajectory", "--trajectory-scale",
                 "--formation-variants", "--path-variants", "--max-steps", "--observe-plan", "--no-last-action",
                 "--observe-slot-motion", "--dtype", "--config"):
        assert flag in rollout, flag
    # The cells of a task set set the "cell" group, each by its own flag.
    assert all(options.flag_of(f) for f in FIELDS if f.metadata["group"] == "cell")


@pytest.mark.parametrize("f", FIELDS, ids=[f.name for f in FIELDS])
def test_every_field_is_settable_from_the_command_line(f, run_cli):
    text = _valid_text(f)
    args = cli.build_parser().parse_args(["rollout", *_argv(f, text)])
    config = cli.config_from_args(args)
    expected = CascadeFormationConfig(**{f.name: options.parse_value(_hint(f.name), text)})
    assert getattr(config, f.name) == getattr(expected, f.name) != f.default, (f.name, text)
    assert config == expected  # that field alone changed
    if options.flag_of(f) is not None and _hint(f.name) is bool:
        return  # a bool's flag sets only the value other than its default: nothing to refuse
    bad = _invalid_text(f)
    message = _own_message(f.name, bad)
    status, _, err = run_cli(["rollout", "--episodes", "1", *_argv(f, bad)])
    flag = options.flag_of(f) or "--config"
    assert status == 2 and len(err) == 1, (f.name, err)
    assert err[0] == f"cascade-formation rollout: error: argument {flag}: {' '.join(message.split())}", err
    assert f.name in message


def test_config_refuses_an_unknown_field_or_one_with_its_own_flag_naming_the_accepted_fields(run_cli):
    status, _, err = run_cli(["rollout", "--config", "reward_progres=2"])
    assert status == 2 and len(err) == 1
    assert "argument --config: unknown config field 'reward_progres' (did you mean 'reward_progress'?)" in err[0]
    assert all(f.name in err[0] for f in FIELDS if options.flag_of(f) is None)
    status, _, err = run_cli(["rollout", "--config", "n_followers=3"])
    assert status == 2 and "n_followers has a flag of its own: give --n-followers" in err[0]
    status, _, err = run_cli(["rollout", "--config", "dt_s"])
    assert status == 2 and "must be FIELD=VALUE" in err[0]
    # train keeps its --set for the training settings beside --config for the env's.
    args = cli.build_parser().parse_args(["train", "bc", "--set", "epochs=2", "--config", "reward_effort=0.1"])
    assert args.settings == [("epochs", 2)] and cli.config_from_args(args).reward_effort == 0.1


def test_values_are_read_by_the_fields_types():
    parse = options.parse_value
    assert parse(_hint("spawn_x_range_m"), "-9,0.5") == (-9.0, 0.5)
    assert parse(_hint("spawn_separation_m"), "none") is None and parse(_hint("max_steps"), "None") is None
    assert parse(_hint("max_steps"), "2.5") == 2.5  # not an integer: the config refuses it, naming max_steps
    assert parse(_hint("path_variants"), "circle, lane_change") == ("circle", "lane_change")
    assert parse(_hint("path_variants"), "") == ()
    assert parse(_hint("formation"), "[[-1, 0.5], [-1, -0.5]]") == [[-1, 0.5], [-1, -0.5]]
    assert parse(_hint("team_reward"), "TRUE") is True and parse(_hint("team_reward"), "yes") == "yes"
    with pytest.raises(ValueError, match="expected names separated by commas"):
        parse(_hint("path_variants"), "circle,")
    for f in FIELDS:  # what the help shows as the default reads back as the default
        assert parse(_hint(f.name), options.value_text(f.default)) == f.default, f.name
    config = cli.config_from_args(cli.build_parser().parse_args(
        ["rollout", "--n-followers", "2", "--formation", "[[-1, 0.5], [-1, -0.5]]"]))
    assert config.formation == ((-1.0, 0.5), (-1.0, -0.5))


def test_a_model_keeps_the_fields_it_observes_and_takes_the_others():
    parser = cli.build_parser()
    base = CascadeFormationConfig(max_steps=40, observe_plan=True)
    with pytest.raises(ValueError, match=r"argument --config: the model was trained with n_neighbours=3 \(here\), "
                                         r"and --config n_neighbours=\.\.\. asks for n_neighbours=5"):
        cli.merge_config(base, parser.parse_args(["rollout", "--config", "n_neighbours=5"]), "here")
    with pytest.raises(ValueError, match="argument --config: the model was trained with dt_s=0.05"):
        cli.merge_config(base, parser.parse_args(["rollout", "--config", "dt_s=0.1"]), "here")
    merged = cli.merge_config(base, parser.parse_args(["rollout", "--config", "reward_progress=2", "--config",
                                                       "n_neighbours=3", "--observe-plan"]), "here")
    assert merged == base.replace(reward_progress=2.0)
    with pytest.raises(ValueError, match=r"argument --config: 2.0 here, but the dataset holds reward_progress=1.0"):
        cli.merge_config(base, parser.parse_args(["rollout", "--config", "reward_progress=2.0"]), "its file",
                         "the dataset", strict=True)
    with pytest.raises(ValueError, match="argument --config: reward_collision must be >= 0"):
        cli.merge_config(base, parser.parse_args(["rollout", "--config", "reward_collision=-1"]), "here")


def test_observation_fields_are_the_observation_group_and_what_scales_it():
    from training.records import OBSERVATION_FIELDS

    names = observation_fields()
    assert OBSERVATION_FIELDS == names
    group = {f.name for f in FIELDS if f.metadata["group"] == "observation"}
    assert group <= set(names) and set(names) - group == {"dt_s", "v_max_m_s", "omega_max_rad_s"}


def test_the_docs_table_and_the_docstring_are_the_fields():
    table = (ROOT / "docs" / "config.md").read_text()
    assert table == options.fields_table_markdown(), (
        "docs/config.md is stale: python -c \"from cascade_env.core.options import fields_table_markdown as t; "
        "print(t(), end='')\" > docs/config.md")
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    assert [row.split("`")[1] for row in rows] == [f.name for f in FIELDS]
    for f, row in zip(FIELDS, rows):
        assert f"| {f.metadata['group']} |" in row and f"`{f.default!r}`" in row
        assert (options.flag_of(f) or f"--config {f.name}=") in row
    doc = CascadeFormationConfig.__doc__
    assert all(f"    {f.name} ({f.metadata['group']}" in doc for f in FIELDS)
