"""One policy over a task set: the learners train on the mixture, the model records its set, evaluate and
pretrained:NAME use it."""

import fnmatch
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cascade_env import CascadeFormationConfig  # noqa: E402
from cascade_env.core.task import observation_layout  # noqa: E402
from training import registry as models  # noqa: E402
from training.bc import train_bc  # noqa: E402
from training.dagger import train_dagger  # noqa: E402
from training.demonstrations import collect_expert  # noqa: E402
from training.model_policy import ModelPolicy  # noqa: E402
from training.ppo import train_ppo  # noqa: E402
from training.records import read_training_record, record_task_set  # noqa: E402
from training.sb3_models import load_model  # noqa: E402
from training.tasks import PRESETS, TaskCell, TaskSet, config_for, split_count  # noqa: E402

# Imitation's observations; short episodes (explicit max_steps: every cell the same length).
BASE = CascadeFormationConfig(max_steps=40, observe_plan=True, observe_last_action=False)
SMOKE = PRESETS["smoke"]
TINY = dict(epochs_per_iteration=1, net_arch=[16, 16], episodes_per_iteration=4)


def test_split_count_spreads_a_budget_over_the_cells():
    assert split_count(10, 4) == [3, 3, 2, 2] and split_count(3, 5) == [1] * 5 and split_count(8, 2) == [4, 4]
    with pytest.raises(ValueError, match="integer >= 1"):
        split_count(0, 3)


def test_expert_data_over_a_task_set_is_each_cells_own_and_one_episode_per_fleet():
    cell = TaskCell(3, "wedge", "circle")
    alone = collect_expert(config_for(cell, BASE), "shared", 3, seed=5)
    mixed = collect_expert(BASE, "shared", 3, seed=5, tasks=TaskSet("one", (cell,)))
    for a, b in zip(alone, mixed):
        np.testing.assert_array_equal(a, b)  # a one-cell set is that cell's config, sample for sample
    # Cells of different episode lengths (the episode-budget rule: 60 s, and 70 s for N = 6): each fleet
    # contributes one episode of its own cell, the samples step-major.
    base = BASE.replace(max_steps=None, dt_s=1.0)
    tasks = TaskSet("two", (TaskCell(2, "grid", "straight"), TaskCell(6, "line", "circle")))
    obs, act = collect_expert(base, "shared", 5, seed=0, tasks=tasks)
    assert obs.shape == (3 * 2 * 60 + 2 * 6 * 70, len(observation_layout(base))) and act.shape == (len(obs), 2)
    assert np.abs(act).max() <= 1.0


@pytest.mark.slow
def test_a_mixed_team_size_policy_trains_reloads_and_records_its_task_set(tmp_path):
    result = train_dagger(BASE, tmp_path / "dagger", iterations=2, seed=0, eval_episodes=4, tasks=SMOKE, **TINY)
    assert result["tasks"] == "smoke" and set(result["evaluation"]) >= {"success_rate", "collision_rate"}
    # 4 fleets over 2 cells: 2 of N = 2 and 2 of N = 3, 40 steps each, per iteration.
    assert result["curve"][0]["samples"] == (2 * 2 + 2 * 3) * 40
    record, where = read_training_record(result["model"])
    assert record_task_set(record) == SMOKE
    assert record["observation"]["observe_plan"] is True and record["observation"]["observe_last_action"] is False
    assert record["observation"]["n_neighbours"] == BASE.n_neighbours
    assert record["observation_dim"] == len(observation_layout(BASE))
    model = load_model(result["model"])
    d = len(observation_layout(BASE))
    for n in (2, 3, 5):  # its cells' team sizes, and one it never saw
        policy = ModelPolicy(model, BASE.replace(n_followers=n), d)
        action = policy(np.zeros(n * d, dtype=np.float32))
        assert action.shape == (2 * n,) and np.isfinite(action).all()
    # BC over the set, and PPO from scratch and as a fine-tune of the DAgger model over it.
    bc = train_bc(BASE, tmp_path / "bc", episodes=2, seed=0, eval_episodes=2, tasks=SMOKE, epochs=1,
                  net_arch=[16, 16])
    assert bc["episodes"] == 2 and bc["samples"] == (2 + 3) * 40
    assert record_task_set(read_training_record(bc["model"])[0]) == SMOKE
    ppo = train_ppo(BASE, tmp_path / "ppo", 200, n_fleets=2, n_steps=16, batch_size=80, net_arch=[16],
                    progress_bar=False, eval_episodes=2, tasks=SMOKE)
    assert ppo["timesteps"] >= 200 and ppo["tasks"] == "smoke"
    tuned = train_ppo(BASE, tmp_path / "tuned", 200, init=result["model"], n_fleets=2, n_steps=16, batch_size=80,
                      progress_bar=False, eval_episodes=2, finetune_hard_start_probe_episodes=4, tasks=SMOKE)
    assert record_task_set(read_training_record(tuned["model"])[0]) == SMOKE
    assert isinstance(tuned["hard_starts"], int)
    imitating = train_ppo(BASE, tmp_path / "imitating", 200, init=result["model"], n_fleets=2, n_steps=16,
                          batch_size=80, progress_bar=False, eval_episodes=0, finetune_hard_start_probe_episodes=0,
                          tasks=SMOKE, finetune_imitation_steps=2)
    assert imitating["tasks"] == "smoke" and isinstance(imitating["imitation_samples"], int)
    with pytest.raises(ValueError, match=r"central view acts on one team size.*n_followers \[2, 3\]"):
        train_dagger(BASE, tmp_path / "central", iterations=1, tasks=SMOKE, view="central", **TINY)
    with pytest.raises(ValueError, match="a dataset holds one config's episodes"):
        train_bc(None, tmp_path / "y", dataset="cascade-formation/expert-v0", tasks=SMOKE)


@pytest.fixture(scope="module")
def smoke_model(tmp_path_factory):
    """A tiny DAgger model trained on the smoke set through the command line."""
    from training.cli import main

    out = tmp_path_factory.mktemp("smoke") / "dagger"
    status = main(["train", "dagger", "--tasks", "smoke", "--iterations", "1", "--set", "episodes_per_iteration=2",
                   "--set", "epochs_per_iteration=1", "--set", "net_arch=[16]", "--observe-plan", "--no-last-action",
                   "--max-steps", "30", "--out", str(out)])
    assert status == 0
    return out / "model.zip"


@pytest.mark.slow
def test_evaluate_uses_the_recorded_task_set_unless_told_otherwise(run_cli, smoke_model, tmp_path):
    status, out, err = run_cli(["evaluate", "--policy", str(smoke_model), "--episodes", "1",
                                "--json", str(tmp_path / "t.json"), "--figure", str(tmp_path / "t.png")])
    assert status == 0, err
    assert "task set 'smoke' (2 cells) from" in out
    table = json.loads((tmp_path / "t.json").read_text())
    assert [c["cell"] for c in table["cells"]] == SMOKE.cell_names and table["trained_on"] == SMOKE.to_dict()
    assert table["base_config"]["observe_plan"] is True and table["base_config"]["max_steps"] == 30
    assert (tmp_path / "t.png").stat().st_size > 0
    # Told otherwise: another set, or one config.
    status, out, err = run_cli(["evaluate", "--policy", str(smoke_model), "--episodes", "1", "--tasks", "default"])
    assert status == 0, err
    assert "N4-grid-straight" in out and "N2-column-straight" not in out
    status, out, err = run_cli(["evaluate", "--policy", str(smoke_model), "--episodes", "1", "--n-followers", "2"])
    assert status == 0, err
    assert "task set" not in out and "summary (" in out and "against the expert on the same episodes" in out


@pytest.mark.slow
def test_evaluate_refuses_observations_other_than_the_models(run_cli, smoke_model, tmp_path):
    from training.cli import main
    from training.task_evaluation import evaluate_tasks

    # The API: a base config with other observation options, both values named.
    with pytest.raises(ValueError, match=r"observe_plan=True there, False here"):
        evaluate_tasks(str(smoke_model), "smoke", CascadeFormationConfig(observe_last_action=False), episodes=1)
    # The command line: a model that observes its last action, asked to evaluate without it.
    out = tmp_path / "bc"
    assert main(["train", "bc", "--tasks", "smoke", "--episodes", "1", "--set", "epochs=1", "--set", "net_arch=[8]",
                 "--observe-plan", "--max-steps", "20", "--out", str(out)]) == 0
    status, _, err = run_cli(["evaluate", "--policy", str(out / "model.zip"), "--no-last-action", "--tasks",
                              "smoke"])
    assert status == 2
    assert "observe_last_action=True" in err[-1] and "observe_last_action=False" in err[-1]


@pytest.mark.parametrize("argv, why", [
    (["evaluate", "--tasks", "nope"], "argument --tasks: unknown task set 'nope': the presets are"),
    (["evaluate", "--tasks", "smoke", "--n-followers", "3"], "argument --n-followers: --tasks smoke sets each cell"),
    (["evaluate", "--figure", "x.png"], "argument --figure: the heat map is of the per-cell table"),
    (["evaluate", "--tasks", "smoke", "--figure", "x.gif"], "argument --figure: must end in .png, .pdf or .svg"),
    (["evaluate", "--tasks", "smoke", "--record", "vids"], "argument --record: records one config's episodes"),
    (["evaluate", "--policy", "pretrained:nope"], "argument --policy: no pretrained model 'nope'"),
    (["train", "dagger", "--tasks", "smoke", "--view", "central"], "argument --tasks: the central view acts on one"),
    (["train", "rllib", "--tasks", "smoke"], "argument --tasks: train rllib takes no --tasks"),
])
def test_task_set_options_are_checked_before_any_work(run_cli, argv, why):
    status, _, err = run_cli(argv)
    assert status == 2 and why in err[-1], err


@pytest.mark.slow
def test_pretrained_models_load_by_name(run_cli, smoke_model, tmp_path, monkeypatch):
    from training.evaluation import make_env, make_policy

    shipped = tmp_path / "pretrained"
    shipped.mkdir()
    shutil.copy(smoke_model, shipped / "tiny.zip")
    record = json.loads((smoke_model.parent / "training.json").read_text())
    record["scores"] = {"note": "the shipped record is read, not only the zip's"}
    (shipped / "tiny.json").write_text(json.dumps(record))
    monkeypatch.setattr(models, "PRETRAINED_DIR", shipped)
    assert models.pretrained_names() == ["tiny"]
    found, where = models.model_record("pretrained:tiny")
    assert found["scores"] and where == str(shipped / "tiny.json")
    assert isinstance(models.load_pretrained("tiny"), type(load_model(smoke_model)))
    with pytest.raises(ValueError, match=r"no pretrained model 'big' \(pretrained:NAME\): the shipped ones are "
                                         r"\['tiny'\]"):
        models.load_pretrained("big")
    # make_policy and the command line take pretrained:NAME; evaluate uses its record's config and task set.
    config = config_for(SMOKE.cells[1], BASE)
    env = make_env(config)
    obs, _ = env.reset(seed=0)
    assert make_policy("pretrained:tiny", env)(obs).shape == (2 * config.n_followers,)
    status, out, err = run_cli(["evaluate", "--policy", "pretrained:tiny", "--episodes", "1"])
    assert status == 0, err
    assert f"task set 'smoke' (2 cells) from {shipped / 'tiny.json'}" in out
    status, _, err = run_cli(["evaluate", "--policy", "pretrained:big"])
    assert status == 2 and "the shipped ones are ['tiny']" in err[-1]
    monkeypatch.setattr(models, "PRETRAINED_DIR", tmp_path / "none")
    with pytest.raises(ValueError, match="none is shipped in this installation"):
        models.load_pretrained("tiny")


def test_shipped_models_are_package_data():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    root = Path(__file__).resolve().parents[1]
    patterns = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["training"]
    shipped = [p.relative_to(root / "training").as_posix() for p in (root / "training" / "pretrained").iterdir()]
    assert "hyperparameters.json" in patterns
    assert all(any(fnmatch.fnmatch(name, pattern) for pattern in patterns) for name in shipped), shipped
    assert any(fnmatch.fnmatch("pretrained/generalist.zip", p) for p in patterns)
    assert any(fnmatch.fnmatch("pretrained/generalist.json", p) for p in patterns)


@pytest.mark.slow
def test_learners_train_on_a_redraw_task_set_and_record_it(tmp_path):
    import dataclasses

    # Two team sizes, each every combination of two formations and two paths: two sub-batches.
    cells = tuple(TaskCell(n, f, t) for n in (2, 3) for f in ("column", "wedge") for t in ("straight", "circle"))
    redraw = TaskSet("redraw-small", cells, redraw=True)
    result = train_dagger(BASE, tmp_path / "dagger", iterations=1, seed=0, eval_episodes=8, tasks=redraw,
                          epochs_per_iteration=1, net_arch=[16], episodes_per_iteration=8)
    # 8 fleets over 8 cells: 4 in each team size's sub-batch, 40 steps each.
    assert result["curve"][0]["samples"] == (4 * 2 + 4 * 3) * 40
    assert record_task_set(read_training_record(result["model"])[0]) == redraw
    tuned = train_ppo(BASE, tmp_path / "tuned", 200, init=result["model"], n_fleets=8, n_steps=16, batch_size=80,
                      progress_bar=False, eval_episodes=0, finetune_hard_start_probe_episodes=8, tasks=redraw)
    assert record_task_set(read_training_record(tuned["model"])[0]) == redraw
    # The same learner on the same cells without redraw: one sub-batch per cell.
    plain = dataclasses.replace(redraw, redraw=False)
    again = train_dagger(BASE, tmp_path / "plain", iterations=1, seed=0, eval_episodes=0, tasks=plain,
                         epochs_per_iteration=1, net_arch=[16], episodes_per_iteration=8)
    assert again["curve"][0]["samples"] == result["curve"][0]["samples"]


@pytest.mark.slow
def test_train_redraw_on_the_command_line(run_cli, tmp_path):
    cells = {"name": "two-by-two", "product": {"n_followers": [2], "formation": ["column", "wedge"],
                                               "trajectory": ["straight", "circle"]}}
    path = tmp_path / "cells.json"
    path.write_text(json.dumps(cells))
    status, _, err = run_cli(["train", "dagger", "--tasks", str(path), "--redraw", "--iterations", "1",
                              "--set", "episodes_per_iteration=4", "--set", "epochs_per_iteration=1",
                              "--set", "net_arch=[8]", "--observe-plan", "--no-last-action", "--max-steps", "20",
                              "--out", str(tmp_path / "d")])
    assert status == 0, err
    assert record_task_set(read_training_record(tmp_path / "d" / "model.zip")[0]).redraw is True
    status, _, err = run_cli(["train", "dagger", "--redraw", "--iterations", "1", "--out", str(tmp_path / "e")])
    assert status == 2 and "argument --redraw: it batches a task set's cells; give --tasks" in err[-1]


@pytest.mark.slow
def test_expert_imitation_over_a_task_mixture_labels_each_cells_states_with_its_own_expert():
    """A fine-tune's imitation on a mixture keeps the near-contact states with the labels of each cell's expert."""
    from stable_baselines3.common.vec_env import VecMonitor

    from baselines.policies import expert_policy
    from training.demonstrations import near_contact
    from training.expert_imitation import ExpertImitation
    from training.sb3_models import make_model
    from training.tasks import mixture_for

    # Crowded starts, so that near-contact states come in the first steps; two team sizes.
    cfg = BASE.replace(spawn_x_range_m=(-2.5, 0.0), spawn_y_range_m=(-1.25, 1.25), terminate_on_collision=False)
    tasks = TaskSet("two", (TaskCell(2, "grid", "straight"), TaskCell(3, "wedge", "circle")))
    venv = VecMonitor(mixture_for(tasks, cfg, [2, 2]))
    model = make_model(venv, seed=0, net_arch=[16], n_steps=32, batch_size=64, n_epochs=1)
    imitation = ExpertImitation(cfg, steps=2, batch_size=32, learning_rate=1e-3, seed=0)
    model.learn(32, callback=imitation)  # one rollout
    buffer = model.rollout_buffer
    seen_obs = buffer.observations.reshape(venv.num_envs, 32, -1).swapaxes(0, 1)
    taken = buffer.actions.reshape(venv.num_envs, 32, -1).swapaxes(0, 1)
    replay = mixture_for(tasks, cfg, [2, 2])
    replay.seed(0)
    obs = replay.reset()
    experts = [expert_policy(env) for env in replay.envs]  # one per cell, each on its own sub-batch
    kept_obs, kept_act = [], []
    for t in range(32):
        np.testing.assert_array_equal(obs, seen_obs[t])
        labels = np.concatenate([e.actions().reshape(env.num_envs, -1) for e, env in zip(experts, replay.envs)])
        near = near_contact(cfg, obs)
        kept_obs.append(obs[near])
        kept_act.append(labels[near].astype(np.float32))
        obs, *_ = replay.step(np.clip(taken[t], -1.0, 1.0))
    kept_obs, kept_act = np.concatenate(kept_obs), np.concatenate(kept_act)
    assert imitation.samples == len(kept_obs) > 0
    assert [e.task.config.n_followers for e in experts] == [2, 3]  # each cell's own expert, its own team size
    np.testing.assert_array_equal(imitation._obs[:imitation.samples], kept_obs)
    np.testing.assert_array_equal(imitation._act[:imitation.samples], kept_act)
