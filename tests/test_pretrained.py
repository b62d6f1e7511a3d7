"""The generalist shipped in the package: it loads by name and drives the default task to formation."""

from __future__ import annotations

import numpy as np

from cascade_env import CascadeFormationConfig
from training.evaluation import make_env, make_policy
from training.models import config_from_dict, model_record, pretrained_names


def test_the_shipped_generalist_forms_the_default_task_from_a_seeded_start():
    assert "generalist" in pretrained_names()
    record, _ = model_record("pretrained:generalist")
    assert record["tasks"]["name"] == "train-grid" and len(record["tasks"]["cells"]) == 32
    assert record["observation"]["observe_plan"] and not record["observation"]["observe_last_action"]
    # The default task (N = 4, grid, straight: a training cell) with the observations it was trained on.
    config = config_from_dict(record["config"])
    default = CascadeFormationConfig()
    assert (config.n_followers, config.formation, config.trajectory) == (
        default.n_followers, default.formation, default.trajectory)
    env = make_env(config)
    act = make_policy("pretrained:generalist", env)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs))
        assert np.all(np.isfinite(obs))
        done = terminated or truncated
    assert not info["collided"]
    assert info["success"], info
    env.close()
