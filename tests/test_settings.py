"""Typed training settings that travel with the model (issue 18)."""

import dataclasses
import json
import zipfile

import pytest

from training.records import RECORD_NAME, read_training_record
from training.settings import HYPERPARAMETERS, BCSettings, DAggerSettings, PPOSettings, settings_for


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a command gets as far as its work."""
    import training.bc
    import training.dagger
    import training.evaluation
    import training.ppo

    def refuse(*args, **kwargs):
        raise AssertionError("the command started its work before checking its arguments")

    for module, name in ((training.evaluation, "evaluate"), (training.bc, "train_bc"),
                         (training.dagger, "train_dagger"), (training.ppo, "train_ppo")):
        monkeypatch.setattr(module, name, refuse)


def test_every_algorithms_defaults_load_validated_from_hyperparameters_json():
    table = json.loads(HYPERPARAMETERS.read_text())
    for algo, cls in (("ppo", PPOSettings), ("bc", BCSettings), ("dagger", DAggerSettings)):
        settings = settings_for(algo)
        assert isinstance(settings, cls) and settings.to_dict() == table[algo]
        with pytest.raises(dataclasses.FrozenInstanceError):
            settings.view = "central"


def test_a_misspelled_key_in_hyperparameters_json_is_refused_naming_it(tmp_path, monkeypatch):
    import training.settings

    table = json.loads(HYPERPARAMETERS.read_text())
    table["bc"]["learnig_rate"] = table["bc"].pop("learning_rate")
    bad = tmp_path / "hyperparameters.json"
    bad.write_text(json.dumps(table))
    monkeypatch.setattr(training.settings, "HYPERPARAMETERS", bad)
    with pytest.raises(ValueError, match=r"'learnig_rate' \(did you mean 'learning_rate'\?\)"):
        settings_for("bc")
    assert isinstance(settings_for("ppo"), PPOSettings)  # the other sections are fine


def test_keywords_are_settings_checked_by_name_and_range(tmp_path):
    from cascade_env import CascadeFormationConfig
    from training.bc import train_bc
    from training.dagger import train_dagger
    from training.ppo import train_ppo

    cfg = CascadeFormationConfig(max_steps=20, observe_plan=True, observe_last_action=False)
    with pytest.raises(ValueError, match="'epocs' .*did you mean 'epochs'"):
        train_bc(cfg, tmp_path / "bc", episodes=1, epocs=1)
    with pytest.raises(ValueError, match="unknown dagger setting.*'beta'"):
        train_dagger(cfg, tmp_path / "dagger", iterations=1, beta=0.5)
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        train_ppo(cfg, tmp_path / "ppo", 64, gamma=1.5)
    with pytest.raises(ValueError, match="net_arch must be a list of layer widths"):
        train_bc(cfg, tmp_path / "bc", episodes=1, net_arch=[64, 0])
    assert not any(tmp_path.iterdir())  # refused before any output


def test_the_command_line_refuses_unknown_settings_and_other_algorithms_options(run_cli, no_work):
    cases = [
        (["train", "bc", "--set", "epocs=2"], ["--set", "'epocs'", "did you mean 'epochs'"]),
        (["train", "ppo", "--set", "n_fleets=0"], ["--set", "n_fleets must be an integer >= 1"]),
        (["train", "dagger", "--set", "view=diagonal"], ["--set", "view must be one of"]),
        (["train", "ppo", "--env-runners", "4"], ["--env-runners", "train ppo takes no --env-runners"]),
        (["train", "rllib", "--init", "model.zip"], ["--init", "train rllib takes no --init"]),
        (["train", "dagger", "--episodes", "3"], ["--episodes", "train dagger takes --iterations"]),
        (["train", "bc", "--view", "central", "--set", "view=shared"], ["--view", "disagree"]),
    ]
    for argv, words in cases:
        status, _, err = run_cli(argv)
        assert status == 2 and len(err) == 1, (argv, err)
        assert all(w in err[0] for w in words), (argv, err)


def _train_tiny_bc(out, run_cli, *flags):
    argv = ["train", "bc", "--episodes", "1", "--max-steps", "20", "--out", str(out), "--set", "epochs=1",
            "--set", "net_arch=[8]", "--set", "action_noise_std=0.0", *flags]
    status, _, err = run_cli(argv)
    assert status == 0, err
    return out / "model.zip"


@pytest.mark.slow
def test_a_model_carries_its_config_and_is_evaluated_on_it_without_the_flags(tmp_path, run_cli):
    model = _train_tiny_bc(tmp_path / "bc", run_cli, "--observe-plan", "--no-last-action")
    record, where = read_training_record(model)
    assert where.endswith("(its training record)")  # inside the zip: it goes wherever the model goes
    assert record["algo"] == "bc" and record["config"]["observe_plan"] is True
    assert record["config"]["observe_last_action"] is False and record["settings"]["net_arch"] == [8]
    beside = json.loads((tmp_path / "bc" / RECORD_NAME).read_text())
    assert beside == record
    moved = tmp_path / "elsewhere" / "copy.zip"  # a copy on its own still knows its config
    moved.parent.mkdir()
    moved.write_bytes(model.read_bytes())
    assert read_training_record(moved)[0] == record
    with zipfile.ZipFile(model) as archive:
        assert "data" in archive.namelist()  # still SB3's file
    plain, repeated = tmp_path / "plain.json", tmp_path / "repeated.json"
    status, out, err = run_cli(["evaluate", "--policy", str(model), "--episodes", "2", "--json", str(plain)])
    assert status == 0, err
    assert "observe_plan=True, observe_last_action=False" in out and "max_steps=20" in out
    assert "slot_assignment='least_squares'" in out  # the task the model was trained on, said
    status, _, err = run_cli(["evaluate", "--policy", str(model), "--episodes", "2", "--observe-plan",
                              "--no-last-action", "--max-steps", "20", "--json", str(repeated)])
    assert status == 0, err
    assert json.loads(plain.read_text()) == json.loads(repeated.read_text())
    status, _, err = run_cli(["rollout", "--policy", str(model), "--episodes", "1", "--trajectory", "circle"])
    assert status == 0, err  # a scenario option changes the scenario it is evaluated on


@pytest.mark.slow
def test_a_conflicting_observation_flag_is_refused_naming_both_sides(tmp_path, run_cli):
    trained = _train_tiny_bc(tmp_path / "default", run_cli)  # plan not observed, last action observed
    status, _, err = run_cli(["evaluate", "--policy", str(trained), "--observe-plan"])
    assert status == 2 and len(err) == 1
    assert "--observe-plan" in err[0] and "observe_plan=False" in err[0] and "observe_plan=True" in err[0]
    status, _, err = run_cli(["rollout", "--policy", str(trained), "--no-last-action"])
    assert status == 2 and "observe_last_action=True" in err[0] and "observe_last_action=False" in err[0]
    status, _, err = run_cli(["train", "ppo", "--init", str(trained), "--observe-plan"])
    assert status == 2 and "--observe-plan" in err[0] and "observe_plan=False" in err[0]


@pytest.mark.slow
def test_ppo_and_dagger_models_and_checkpoints_carry_their_record(tmp_path):
    from cascade_env import CascadeFormationConfig
    from training.dagger import train_dagger
    from training.ppo import train_ppo

    cfg = CascadeFormationConfig(max_steps=20, observe_plan=True, observe_last_action=False)
    dagger = train_dagger(cfg, tmp_path / "dagger", iterations=1, episodes_per_iteration=1, epochs_per_iteration=1,
                          eval_episodes=0, net_arch=[8])
    for name in ("model.zip", "last.zip"):
        record, _ = read_training_record(tmp_path / "dagger" / name)
        assert record["algo"] == "dagger" and record["settings"]["iterations"] == 1
    ppo = train_ppo(cfg, tmp_path / "ppo", 64, init=dagger["model"], n_fleets=2, n_steps=16, batch_size=32,
                    progress_bar=False, eval_episodes=0, finetune_hard_start_probe_episodes=0,
                    checkpoint_every_steps=32)
    record, _ = read_training_record(ppo["model"])
    assert record["algo"] == "ppo" and record["init"] == dagger["model"] and record["settings"]["n_fleets"] == 2
    checkpoints = sorted((tmp_path / "ppo" / "checkpoints").glob("*.zip"))
    assert checkpoints and all(read_training_record(c)[0] == record for c in checkpoints)
    # A fine-tune of a model trained on other observations is refused, naming the field and both values.
    with pytest.raises(ValueError, match="observe_plan=True there, False here"):
        train_ppo(cfg.replace(observe_plan=False), tmp_path / "bad", 64, init=dagger["model"])
    with pytest.raises(ValueError, match="view='central', but the model to fine-tune .* is a shared policy"):
        train_ppo(cfg, tmp_path / "bad", 64, init=dagger["model"], view="central")


@pytest.mark.parametrize("algo", ["ppo", "bc", "dagger"])
def test_train_help_lists_every_setting_with_its_declared_help_and_rule(algo, capsys):
    from training.cli import build_parser
    from training.settings import SETTINGS, rule_text

    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args(["train", algo, "--help"])
    assert exit_.value.code == 0
    shown = capsys.readouterr().out
    for f in dataclasses.fields(SETTINGS[algo]):
        # One line a setting, its help and rule as declared on the field (argparse keeps the epilog's lines).
        assert f"{f.name}: {f.metadata['help']}" in shown
        assert rule_text(f.metadata["rule"]) in shown.split(f"{f.name}: ", 1)[1].splitlines()[0]
