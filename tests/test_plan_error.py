"""``plan_error``: what the plan's last two observed entries hold, and a fine-tune that changes it on purpose."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.policies import expert_policy
from cascade_env import CascadeFormationConfig
from cascade_env.core.config import PLAN_ERRORS
from cascade_env.core.task import PLAN_ERROR_FEATURES, FormationTask, observation_layout, plan_features

CURVED = dict(observe_plan=True, n_followers=4, formation="grid", trajectory="circle")


def _columns(config: CascadeFormationConfig, names) -> list[int]:
    layout = observation_layout(config)
    return [layout.index(name) for name in names]


def _expert_steady_state(config: CascadeFormationConfig, episodes: int = 2) -> FormationTask:
    """The expert's fleets at the end of seeded episodes: every follower holds its slot."""
    task = FormationTask(config, episodes)
    task.reset(seeds=list(range(7, 7 + episodes)))
    expert = expert_policy(task)
    for _ in range(config.max_steps):
        task.step(expert.actions())
    assert task.in_formation.all()
    return task


def test_every_plan_error_names_its_entries_and_keeps_the_observation_size():
    assert PLAN_ERROR_FEATURES.keys() == PLAN_ERRORS.keys()
    sizes = set()
    for name, entries in PLAN_ERROR_FEATURES.items():
        config = CascadeFormationConfig(observe_plan=True, plan_error=name)
        assert plan_features(config)[-2:] == entries
        assert observation_layout(config)[-2:] == list(entries)
        sizes.add(FormationTask(config).obs_dim)
    assert len(sizes) == 1


@pytest.mark.parametrize("bad", ["slots", "", None, 1])
def test_an_unknown_plan_error_is_refused_naming_the_field_and_its_choices(bad):
    with pytest.raises(ValueError, match=r"plan_error must be one of \['vr', 'slot'\]"):
        CascadeFormationConfig(plan_error=bad)


def test_the_slot_plan_error_is_zero_where_the_fleet_holds_its_slots_on_a_curve_and_the_vr_error_is_not():
    config = CascadeFormationConfig(**CURVED, plan_error="slot")
    task = _expert_steady_state(config)
    obs = task.observe()
    held = obs[..., _columns(config, PLAN_ERROR_FEATURES["slot"])]
    # The expert holds its slots to a fraction of a millimetre; tanh(e / 0.25 m) of that.
    np.testing.assert_allclose(held, 0.0, atol=2e-3)
    # The same episodes observed as the VR law's error (plan_error does not change the dynamics): off by
    # the slot offset turned by the slot's heading offset from the leader's.
    vr = config.replace(plan_error="vr")
    vr_task = _expert_steady_state(vr)
    np.testing.assert_array_equal(vr_task.fleet.pose, task.fleet.pose)
    vr_obs = vr_task.observe()
    assert np.abs(vr_obs[..., _columns(vr, PLAN_ERROR_FEATURES["vr"])]).max() > 0.1  # tanh(0.1): 2.5 cm at 0.25 m
    # Everything else the two observe is the same.
    others = [i for i, name in enumerate(observation_layout(config)) if name not in PLAN_ERROR_FEATURES["slot"]]
    np.testing.assert_array_equal(obs[..., others], vr_obs[..., others])


@pytest.mark.parametrize("trajectory", ["straight", "circle"])
def test_the_slot_plan_error_is_ones_slot_error_minus_the_predecessors_in_ones_frame(trajectory):
    config = CascadeFormationConfig(**{**CURVED, "trajectory": trajectory}, plan_error="slot")
    task = FormationTask(config, 3)
    task.reset(seeds=[1, 2, 3])
    expert = expert_policy(task)
    for _ in range(150):  # mid-approach: the errors are large and differ from one follower to the next
        task.step(expert.actions())
    fleet = task.fleet
    heading = fleet.pose[:, 1:, 2]
    c, s = np.cos(heading), np.sin(heading)
    local = task.slot_error  # (B, N, 2), each in its robot's frame
    world = np.stack((c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]), axis=-1)
    world_of_robot = np.concatenate((np.zeros((3, 1, 2)), world), axis=1)  # the leader has no slot error
    pred = np.take_along_axis(world_of_robot, fleet.pred_robot[..., None], axis=1)
    d = world - pred
    expected = np.stack((c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0]), axis=-1)
    assert np.abs(expected).max() > 0.05  # not a fleet at rest
    got = task.observe()[..., _columns(config, PLAN_ERROR_FEATURES["slot"])]
    np.testing.assert_allclose(got, np.tanh(expected / config.obs_fine_scale_m), atol=1e-6)


@pytest.mark.slow
def test_a_fine_tune_changes_plan_error_only_when_asked_and_records_what_it_changed(tmp_path):
    import json

    from training.dagger import train_dagger
    from training.ppo import train_ppo

    config = CascadeFormationConfig(max_steps=20, observe_plan=True, observe_last_action=False)
    dagger = train_dagger(config, tmp_path / "dagger", iterations=1, episodes_per_iteration=1,
                          epochs_per_iteration=1, eval_episodes=0, net_arch=[8])
    slot = config.replace(plan_error="slot")
    tiny = dict(n_fleets=2, n_steps=16, batch_size=32, progress_bar=False, eval_episodes=0,
                finetune_hard_start_probe_episodes=0)
    with pytest.raises(ValueError, match="plan_error='vr' there, 'slot' here"):
        train_ppo(slot, tmp_path / "refused", 32, init=dagger["model"], **tiny)
    with pytest.raises(ValueError, match="init_observation_change must be a sequence of observation field names"):
        train_ppo(slot, tmp_path / "refused", 32, init=dagger["model"], init_observation_change="plan_error", **tiny)
    with pytest.raises(ValueError, match="give init"):
        train_ppo(slot, tmp_path / "refused", 32, init_observation_change=("plan_error",), **tiny)
    with pytest.raises(ValueError, match=r"init_observation_change: \['plan_errors'\] are not observation fields"):
        train_ppo(slot, tmp_path / "refused", 32, init=dagger["model"], init_observation_change=("plan_errors",),
                  **tiny)
    with pytest.raises(ValueError, match="observe_plan=True there, False here"):  # the others are still checked
        train_ppo(slot.replace(observe_plan=False), tmp_path / "refused", 32, init=dagger["model"],
                  init_observation_change=("plan_error",), **tiny)
    tuned = train_ppo(slot, tmp_path / "tuned", 32, init=dagger["model"], init_observation_change=("plan_error",),
                      **tiny)
    record = json.loads((tmp_path / "tuned" / "training.json").read_text())
    assert record["observation"]["plan_error"] == "slot" and record["config"]["plan_error"] == "slot"
    assert record["init_observation_change"] == {"plan_error": "vr"} and record["init"] == dagger["model"]
    assert not (tmp_path / "refused").exists()
    assert tuned["model"] == str(tmp_path / "tuned" / "model.zip")
