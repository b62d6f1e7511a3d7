"""The generalist shipped in the package: it loads by name, says how it was made, and forms in seeded episodes."""

from __future__ import annotations

import numpy as np
import pytest

from cascade_env import V0_FIELDS, CascadeFormationConfig
from training.evaluation import make_env, make_policy
from training.records import (
    OBSERVATION_FIELDS,
    config_from_dict,
    read_training_record,
    record_task_set,
    recorded_observation,
)
from training.registry import load_pretrained, model_config, model_record, pretrained_files, pretrained_names
from training.residual import DESIGNS
from training.settings import ENCODERS
from training.tasks import HELD_OUT_FACTORS, PRESETS, family_names, held_out_factors_in, overlap

#: A held-out cell (team size, formation and path all held out) it forms in, and the seeded starts tried.
HELD_OUT_CELL = {"n_followers": 3, "formation": "echelon", "trajectory": "lane_change"}
SEEDS = (0, 1, 2)


def test_the_shipped_generalist_records_its_encoder_observations_families_and_design():
    assert "generalist" in pretrained_names()
    record, _ = model_record("pretrained:generalist")
    inside, _ = read_training_record(pretrained_files("generalist")[0])
    for found in (record, inside):  # the record beside the zip and the zip's own (which loading reads) agree
        assert found["settings"]["encoder"] in ENCODERS and found["design"] in DESIGNS
        assert set(found["observation"]) == set(OBSERVATION_FIELDS)
        assert found["observation"]["observe_plan"] and not found["observation"]["observe_last_action"]
        assert 0.0 <= found["action_filter_alpha"] < 1.0
    assert {k: inside[k] for k in ("settings", "design", "observation", "tasks")} == {
        k: record[k] for k in ("settings", "design", "observation", "tasks")}
    # Trained on a preset's cells, the procedural families among them, and on no held-out factor.
    trained_on = record_task_set(record)
    assert trained_on.cells == PRESETS[trained_on.name].cells
    assert overlap(trained_on, PRESETS["held-out-wide"]) == []
    assert not any(held_out_factors_in(trained_on).values())
    if trained_on.name.startswith("train-families"):
        formations = {c.formation for c in trained_on.cells}
        paths = {c.trajectory for c in trained_on.cells}
        for n in {c.n_followers for c in trained_on.cells}:
            templates, turns = family_names(n)
            assert set(templates) <= formations and set(turns) <= paths
    # The model rebuilds the encoder its record names.
    model = load_pretrained("generalist")
    extractor = type(model.policy.features_extractor).__name__
    assert ("Attention" in extractor) == (record["settings"]["encoder"] == "attention"), extractor


def _episodes(name: str, cell: dict) -> list[tuple[bool, bool]]:
    """``(success, collided)`` of the shipped model ``name`` on the seeded starts of ``cell`` (over its base config)."""
    record, _ = model_record(f"pretrained:{name}")
    config = config_from_dict(record["config"])
    default = CascadeFormationConfig()
    assert (config.n_followers, config.formation, config.trajectory) == (
        default.n_followers, default.formation, default.trajectory)
    env = make_env(config.replace(**cell))
    act = make_policy(f"pretrained:{name}", env)
    assert act.action_filter_alpha == record["action_filter_alpha"]  # the deployment filter it was scored with
    found = []
    for seed in SEEDS:
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            assert np.all(np.isfinite(obs))
            done = terminated or truncated
        found.append((bool(info["success"]), bool(info["collided"])))
    env.close()
    return found


#: Each shipped model, and a held-out cell (every factor held out) it forms in every seeded episode: the
#: attention generalists' is the N = 3 echelon on the lane change, the MLP baseline's the N = 3 diamond on it.
HELD_OUT = {"generalist": HELD_OUT_CELL, "generalist-chain": HELD_OUT_CELL, "generalist-v0": HELD_OUT_CELL,
            "generalist-mlp": {"n_followers": 3, "formation": "diamond", "trajectory": "lane_change"}}


@pytest.mark.parametrize("name", sorted(HELD_OUT))
def test_each_shipped_model_forms_its_held_out_cell_in_every_seeded_episode(name):
    cell = HELD_OUT[name]
    assert all(value in HELD_OUT_FACTORS[factor] for factor, value in cell.items())
    assert _episodes(name, cell) == [(True, False)] * len(SEEDS)


@pytest.mark.parametrize("name", sorted(HELD_OUT))
def test_each_shipped_model_forms_the_default_task_without_colliding(name):
    # The default task (N = 4 grid, straight) is a training cell of each; v0's attention generalist
    # holds it in about half of the episodes (docs/results.md).
    episodes = _episodes(name, {})
    assert not any(collided for _, collided in episodes)
    assert any(success for success, _ in episodes)


def _flag(command: str, flag: str) -> str | None:
    words = command.split()
    return words[words.index(flag) + 1] if flag in words else None


def test_the_generalist_is_one_run_of_the_benchmark_within_the_hour_that_meets_its_targets():
    record, _ = model_record("pretrained:generalist")
    scores = record["scores"]
    (command,) = scores["command"]  # one command from scratch: no chain of runs, no --init
    assert command.split()[:3] == ["OMP_NUM_THREADS=2", ".venv/bin/python", "benchmarks/generalist.py"]
    assert _flag(command, "--init") is None and {"dagger", "finetune"} <= set(scores["stages"])  # both ran
    assert _flag(command, "--train") == record_task_set(record).name
    assert record["action_filter_alpha"] == float(_flag(command, "--action-filter"))
    assert record["config"]["slot_assignment"] == CascadeFormationConfig().slot_assignment
    # Its stages' walls, as the run timed them, and the issue's targets on the tables it was scored with.
    assert sum(stage["wall_s"] for stage in scores["stages"].values()) <= scores["total_wall_s"] <= 3600
    for split in ("finetune_train", "finetune_held_out"):
        met = scores["targets"][split]
        assert met["success_met"] and met["collision_met"] and met["tv_met"], (split, met)
    assert scores["targets"]["finetune_held_out"]["faster_share"] >= 0.8
    assert set(scores["cells_held_out"]) == {c.name for c in PRESETS["held-out-wide"].cells}


def test_the_chain_generalist_is_v1s_and_its_v0_predecessor_stays_as_generalist_v0():
    # Each model's record holds the slot assignment it was trained on, so each is scored on its own env version.
    record, _ = model_record("pretrained:generalist-chain")
    earlier, _ = model_record("pretrained:generalist-v0")
    assert record["config"]["slot_assignment"] == CascadeFormationConfig().slot_assignment == "least_squares"
    assert earlier["config"]["slot_assignment"] == V0_FIELDS["slot_assignment"]
    # Its commands are one chain, each run fine-tuning the one before; v0's runs come first, then v1's.
    commands, v0_commands = record["scores"]["command"], earlier["scores"]["command"]
    assert _flag(commands[0], "--init") is None and len(commands) > len(v0_commands)
    for before, after in zip(commands, commands[1:]):
        assert _flag(after, "--init") == f"{_flag(before, '--out')}/finetune/model.zip"
    assert [_flag(c, "--out") for c in commands[:len(v0_commands)]] == [_flag(c, "--out") for c in v0_commands]
    assert all(_flag(c, "--slot-assignment") == "optimal" for c in commands[:len(v0_commands)])
    assert all(_flag(c, "--slot-assignment") is None for c in commands[len(v0_commands):])  # v1's default
    assert record["init"] == _flag(commands[-1], "--init")
    # It observes as v0's did but for the P.O.P, released once a follower nears its slot: the run of the chain
    # that changed it says so, and every run after it observes the same.
    observed, before = recorded_observation(record), recorded_observation(earlier)
    assert observed["pop_observed"] == "until_slot" and before["pop_observed"] == "always"
    assert {k: v for k, v in observed.items() if k != "pop_observed"} == {
        k: v for k, v in before.items() if k != "pop_observed"}
    changed = [i for i, c in enumerate(commands) if _flag(c, "--init-observation-change") == "pop_observed"]
    assert len(changed) == 1 and all(_flag(c, "--pop-observed") == "until_slot" for c in commands[changed[0]:])
    assert all(_flag(c, "--pop-observed") is None for c in commands[:changed[0]])
    assert {k: record[k] for k in ("tasks", "design")} == {k: earlier[k] for k in ("tasks", "design")}
    # The same settings (the later record also names the settings added since, at their defaults).
    assert {k: record["settings"][k] for k in earlier["settings"]} == earlier["settings"]


def test_the_mlp_baseline_is_the_previous_generalist():
    record, _ = model_record("pretrained:generalist-mlp")
    assert record["settings"].get("encoder", "mlp") == "mlp" and record["observation"]["n_neighbours"] == 3
    assert record_task_set(record).name == "train-grid-all-turns"


def test_model_config_is_the_records_config_and_names_the_flag_where_there_is_none(tmp_path):
    for name in pretrained_names():
        assert model_config(f"pretrained:{name}") == config_from_dict(model_record(f"pretrained:{name}")[0]["config"])
    with pytest.raises(ValueError, match=r"--init '.*missing.zip': no model there"):
        model_config(tmp_path / "missing.zip", "--init")
    with pytest.raises(ValueError, match="no pretrained model 'nope'"):
        model_config("pretrained:nope")
    bare = tmp_path / "bare.zip"
    import zipfile
    with zipfile.ZipFile(bare, "w") as archive:
        archive.writestr("data", "{}")
    with pytest.raises(ValueError, match=r"bare.zip' is not a usable saved model: the zip holds no 'policy.pth'"):
        model_config(bare)
