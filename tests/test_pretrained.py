"""The generalist shipped in the package: it loads by name and drives the default task to formation."""

from __future__ import annotations

import numpy as np

from cascade_env import CascadeFormationConfig
from training.evaluation import make_env, make_policy
from training.models import (
    config_from_dict,
    model_record,
    pretrained_files,
    pretrained_names,
    read_training_record,
    record_task_set,
)
from training.tasks import PRESETS, overlap


def test_the_shipped_generalist_forms_the_default_task_from_a_seeded_start():
    assert "generalist" in pretrained_names()
    record, _ = model_record("pretrained:generalist")
    trained_on = record_task_set(record)
    # A preset's cells (batched per team size or per cell: redraw), none of them held out.
    assert trained_on.cells == PRESETS[trained_on.name].cells and overlap(trained_on, PRESETS["held-out"]) == []
    assert record["observation"]["observe_plan"] and not record["observation"]["observe_last_action"]
    # Its deployment low-pass, in the shipped record and in the zip's own (which ModelPolicy reads), agrees.
    inside, _ = read_training_record(pretrained_files("generalist")[0])
    assert record["action_filter_alpha"] == inside["action_filter_alpha"] == 0.8
    # The default task (N = 4, grid, straight: a training cell) with the observations it was trained on.
    config = config_from_dict(record["config"])
    default = CascadeFormationConfig()
    assert (config.n_followers, config.formation, config.trajectory) == (
        default.n_followers, default.formation, default.trajectory)
    env = make_env(config)
    act = make_policy("pretrained:generalist", env)
    assert act.action_filter_alpha == 0.8
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs))
        assert np.all(np.isfinite(obs))
        done = terminated or truncated
    assert not info["collided"]
    assert info["success"], info
    env.close()
