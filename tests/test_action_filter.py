"""The deployment low-pass on a model's actions: recorded with the model, applied per episode, checked."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cascade_env import CascadeFormationConfig  # noqa: E402
from cascade_env.core.metrics import EpisodeTally, episode_rows, summarize  # noqa: E402
from cascade_env.core.task import FormationTask  # noqa: E402
from training.evaluation import evaluate_batched, make_env, make_policy  # noqa: E402
from training.model_policy import ModelPolicy, write_action_filter
from training.records import attach_training_record, read_training_record, training_record, write_training_record
from training.sb3_models import load_model, make_model, make_vec_env, save_model
from training.task_evaluation import evaluate_tasks  # noqa: E402

CONFIG = CascadeFormationConfig(n_followers=3, max_steps=30)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """An untrained shared model with a training record, saved with the filter 0.5 recorded."""
    folder = tmp_path_factory.mktemp("filtered")
    model = make_model(make_vec_env(CONFIG, "shared", 2), seed=0, net_arch=[8], log_std_init=0.0)
    record = training_record("ppo", CONFIG, {})
    attach_training_record(model, record)
    path = save_model(model, folder / "model.zip")
    write_training_record(folder, record)
    assert write_action_filter(path, 0.5) == path
    return path


def test_the_filter_is_recorded_inside_the_model_and_beside_it(tiny_model, tmp_path):
    assert read_training_record(tiny_model)[0]["action_filter_alpha"] == 0.5
    assert json.loads((tiny_model.parent / "training.json").read_text())["action_filter_alpha"] == 0.5
    assert load_model(tiny_model).cascade_formation_training["action_filter_alpha"] == 0.5
    bare = make_model(make_vec_env(CONFIG, "shared", 1), seed=0, net_arch=[8])
    with pytest.raises(ValueError, match="has no training record to hold its action filter"):
        write_action_filter(save_model(bare, tmp_path / "bare.zip"), 0.5)
    with pytest.raises(ValueError, match=r"action_filter_alpha must be a number in \[0, 1\) \(0: no filter\), got 1"):
        write_action_filter(tiny_model, 1)


def test_each_episode_restarts_the_filter_and_every_step_low_passes_the_policy(tiny_model):
    env = make_env(CONFIG)
    act = make_policy(str(tiny_model), env)
    assert act.action_filter_alpha == 0.5  # the record's
    raw_policy = make_policy(str(tiny_model), env, action_filter_alpha=0.0)
    model, d = act.model, env.unwrapped.task.obs_dim
    for seed in (0, 1):  # the second episode starts from u = 0 again
        obs, _ = env.reset(seed=seed)
        applied = np.zeros(2 * CONFIG.n_followers)
        for _ in range(12):
            raw = model.predict(obs.reshape(-1, d), deterministic=True)[0].reshape(-1)
            np.testing.assert_array_equal(raw_policy(obs), raw)
            applied = 0.5 * applied + 0.5 * raw
            action = act(obs)
            np.testing.assert_allclose(action, applied, rtol=0, atol=1e-6)
            obs, *_ = env.step(action)
    env.close()


def test_the_batched_evaluator_filters_each_episode_as_a_loop_by_hand_would(tiny_model):
    model = load_model(tiny_model)
    episodes, seed = 4, 7
    filtered = evaluate_batched(CONFIG, model, episodes, seed)["summary"]  # the record's 0.5
    task = FormationTask(CONFIG, episodes)
    task.reset(seeds=[seed + i for i in range(episodes)])
    d, n = task.obs_dim, CONFIG.n_followers
    applied = np.zeros((episodes, n, 2))
    tally = EpisodeTally(task, modes=False)
    while tally.live.any():
        raw = model.predict(task.observe().reshape(-1, d), deterministic=True)[0].reshape(episodes, n, 2)
        applied = 0.5 * applied + 0.5 * raw
        reward, terminated, truncated = task.step(applied.astype(np.float32))
        tally.step(reward.mean(axis=1), terminated | truncated, None)
    assert summarize(episode_rows(tally.metrics())) == filtered
    unfiltered = evaluate_batched(CONFIG, model, episodes, seed, action_filter_alpha=0.0)["summary"]
    assert unfiltered != filtered


def test_the_filter_is_checked_and_reported(tiny_model, run_cli):
    model = load_model(tiny_model)
    with pytest.raises(ValueError, match=r"needs the fleet the policy acts on"):
        ModelPolicy(model, CONFIG, FormationTask(CONFIG, 1).obs_dim)
    with pytest.raises(ValueError, match=r"action_filter_alpha must be a number in \[0, 1\)"):
        evaluate_batched(CONFIG, model, 1, action_filter_alpha=-0.1)
    with pytest.raises(ValueError, match="applies to a learned model's actions, not to 'expert'"):
        evaluate_batched(CONFIG, "expert", 1, action_filter_alpha=0.5)
    env = make_env(CONFIG)
    with pytest.raises(ValueError, match="not to the built-in policy 'random'"):
        make_policy("random", env, action_filter_alpha=0.5)
    env.close()
    table = evaluate_tasks(model, "default", CONFIG, episodes=1)
    assert table["action_filter_alpha"] == 0.5
    assert evaluate_tasks(model, "default", CONFIG, episodes=1, action_filter_alpha=0)["action_filter_alpha"] == 0.0
    assert evaluate_tasks("expert", "default", CONFIG, episodes=1)["action_filter_alpha"] is None
    # The command line: --action-filter for a model, in [0, 1), refused for a built-in policy.
    status, _, err = run_cli(["rollout", "--policy", str(tiny_model), "--episodes", "1", "--action-filter", "0"])
    assert status == 0, err
    status, _, err = run_cli(["evaluate", "--policy", str(tiny_model), "--action-filter", "1.5"])
    assert status == 2 and "--action-filter: must be a number in [0, 1) (0: no filter), got '1.5'" in err[-1]
    status, _, err = run_cli(["evaluate", "--policy", "expert", "--action-filter", "0.5"])
    assert status == 2 and "argument --action-filter: filters a saved SB3 model's actions" in err[-1], err
