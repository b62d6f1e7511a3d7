"""The residual design (the VR law plus a bounded learned correction), the tolerance-margin reward, DART in
DAgger and the per-axis table."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.policies import StrategyPolicy
from cascade_env import CascadeFormationConfig
from cascade_env.core.task import FormationTask
from cascade_env.sb3 import FollowerVecEnv
from training.model_policy import ModelPolicy
from training.records import attach_training_record
from training.residual import (
    ResidualVecEnv,
    apply_correction,
    check_residual_scale,
    record_design,
    residual_labels,
    zero_correction,
)
from training.sb3_models import make_model

CONFIG = CascadeFormationConfig(n_followers=3, formation="wedge", trajectory="circle", observe_plan=True,
                                observe_last_action=False, max_steps=120)


def _zero_model(config=CONFIG, encoder="mlp"):
    venv = FollowerVecEnv(2, config)
    model = make_model(venv, 0, [32, 32], encoder=encoder, config=config)
    zero_correction(model)
    return model


def test_labels_invert_the_correction_within_its_bound():
    rng = np.random.default_rng(0)
    base = rng.uniform(-1, 1, (500, 2))
    expert = np.clip(base + rng.uniform(-0.5, 0.5, base.shape), -1, 1)
    labels = residual_labels(expert, base, 0.5)
    np.testing.assert_allclose(apply_correction(base, labels, 0.5), expert, atol=1e-6)
    assert np.all(np.abs(residual_labels(np.ones(2), -np.ones(2), 0.5)) <= 1.0)  # past the bound: clipped


@pytest.mark.parametrize("scale", [0.0, -1.0, 2.5, float("nan"), True, "1"])
def test_bad_residual_scale_is_refused(scale):
    with pytest.raises(ValueError, match=r"residual_scale must be a number in \(0, 2\]"):
        check_residual_scale(scale)


@pytest.mark.parametrize("encoder", ["mlp", "attention"])
def test_a_zero_correction_acts_exactly_as_the_vr_law(encoder):
    model = _zero_model(encoder=encoder)
    attach_training_record(model, {"design": "residual", "residual_scale": 0.7})
    task, twin = FormationTask(CONFIG, 4), FormationTask(CONFIG, 4)
    seeds = [3, 4, 5, 6]
    task.reset(seeds=seeds)
    twin.reset(seeds=seeds)
    learned = ModelPolicy(model, CONFIG, task.obs_dim, task=task)
    law = StrategyPolicy(twin, "vr")
    for _ in range(60):
        mine = learned(task.observe().reshape(4, -1)).reshape(4, CONFIG.n_followers, 2)
        vr = law.actions()
        np.testing.assert_array_equal(mine, vr.astype(np.float32))
        task.step(mine.astype(np.float64))
        twin.step(vr.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(task.fleet.pose_rb, twin.fleet.pose_rb)


def test_residual_vec_env_with_zero_actions_steps_the_vr_law():
    venv, twin = ResidualVecEnv(FollowerVecEnv(2, CONFIG), 1.0), FollowerVecEnv(2, CONFIG)
    venv.seed(7)
    twin.seed(7)
    venv.reset()
    twin.reset()
    law = StrategyPolicy(twin, "vr")
    for _ in range(40):
        venv.step(np.zeros((venv.num_envs, 2), dtype=np.float32))
        twin.step(law.actions().reshape(twin.num_envs, -1).astype(np.float32))
    np.testing.assert_array_equal(venv.venv.task.fleet.pose_rb, twin.task.fleet.pose_rb)


def test_a_residual_model_needs_its_task_and_records_its_design():
    model = _zero_model()
    attach_training_record(model, {"design": "residual", "residual_scale": 1.0})
    with pytest.raises(ValueError, match="residual design.*needs the task"):
        ModelPolicy(model, CONFIG, FormationTask(CONFIG, 1).obs_dim)
    assert record_design({"design": "residual", "residual_scale": 0.5}) == ("residual", 0.5)
    assert record_design(None) == ("pure", 0.0)
    with pytest.raises(ValueError, match="design must be one of"):
        record_design({"design": "other"})


@pytest.mark.slow
def test_dagger_residual_with_dart_trains_and_evaluates(tmp_path):
    from training.dagger import train_dagger
    from training.evaluation import evaluate_batched
    from training.records import read_training_record
    from training.sb3_models import load_model

    config = CONFIG.replace(max_steps=60)
    result = train_dagger(config, tmp_path / "d", iterations=2, eval_episodes=2, design="residual",
                          residual_scale=0.8, episodes_per_iteration=4, epochs_per_iteration=1, net_arch=[32, 32],
                          action_noise_std=0.3, encoder="attention")
    record, _ = read_training_record(tmp_path / "d" / "model.zip")
    assert record["design"] == "residual" and record["residual_scale"] == 0.8
    assert record["settings"]["action_noise_std"] == 0.3 and record["settings"]["encoder"] == "attention"
    assert result["samples"] > 0
    summary = evaluate_batched(config, load_model(tmp_path / "d" / "model.zip"), 2, seed=0)["summary"]
    assert 0.0 <= summary["success_rate"] <= 1.0
    with pytest.raises(ValueError, match="design must be one of"):
        train_dagger(config, tmp_path / "e", iterations=1, design="hybrid")


@pytest.mark.slow
def test_dart_noise_changes_the_expert_fleets_states_not_the_labels(tmp_path, monkeypatch):
    from training import dagger

    fits = []
    monkeypatch.setattr(dagger, "bc_fit", lambda model, obs, act, *a, **k: fits.append((obs, act)) or [0.0])
    config = CONFIG.replace(max_steps=30)
    for noise in (0.0, 0.5):
        dagger.train_dagger(config, tmp_path / str(noise), iterations=1, eval_episodes=0, episodes_per_iteration=2,
                            beta_decay=1.0, action_noise_std=noise, net_arch=[8])
    (obs_clean, act_clean), (obs_noisy, act_noisy) = fits
    assert not np.array_equal(obs_clean, obs_noisy)  # the noisy expert went elsewhere
    assert np.abs(act_noisy).max() <= 1.0  # ... and was labelled with its own clean, bounded actions


def test_tolerance_margin_reward_pays_for_room_inside_the_tolerance():
    base = CONFIG.replace(reward_progress=0.0, reward_proximity=0.0, reward_in_formation=0.0, reward_clearance=0.0,
                          reward_collision=0.0, reward_effort=0.0, reward_smoothness=0.0, reward_heading_per_rad=0.0)
    task = FormationTask(base.replace(reward_tolerance_margin=2.0), 3)
    task.reset(seeds=[0, 1, 2])
    reward, _, _ = task.step(np.zeros((3, 3, 2)))
    expected = 2.0 * (np.maximum(1 - task.pos_err_m / base.formation_tolerance_m, 0)
                      * np.maximum(1 - task.head_err_rad / base.formation_tolerance_rad, 0))
    np.testing.assert_allclose(reward, expected)
    # At the slot exactly it pays the full weight; outside the tolerance nothing.
    slots = FormationTask(base, 1)
    slots.reset(seeds=[0])
    assert np.all(expected[~task.in_formation] == 0.0)
    with pytest.raises(ValueError, match="reward_tolerance_margin"):
        base.replace(reward_tolerance_margin=-1.0)


def test_axis_table_groups_cells_by_factor():
    from training.task_evaluation import axis_table, evaluate_tasks, format_axis_table

    table = evaluate_tasks("vr", "smoke", CONFIG.replace(max_steps=40), episodes=2, seed=0)
    axes = axis_table(table)
    assert set(axes["axes"]) == {"n_followers", "formation", "trajectory"}
    assert set(axes["axes"]["n_followers"]) == {"2", "3"}
    assert axes["axes"]["trajectory"]["circle"]["cells"] == 1
    assert axes["combined"] == table["overall"]
    text = format_axis_table(axes)
    assert "n_followers=2" in text and "trajectory=circle" in text and "combined" in text
