"""Conformance with the libraries' own checkers, pickling, subprocess vector envs."""

import warnings

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, render_test, seed_test
from pettingzoo.utils.conversions import parallel_to_aec

import cascade_env
from cascade_env import cascade_formation_v1


def test_pettingzoo_parallel_api_test():
    parallel_api_test(cascade_formation_v1.parallel_env(), num_cycles=200)
    parallel_api_test(cascade_formation_v1.parallel_env(dtype="float32"), num_cycles=200)


def test_pettingzoo_parallel_seed_test():
    parallel_seed_test(lambda: cascade_formation_v1.parallel_env(n_followers=3, formation="wedge"))


def test_pettingzoo_aec_api_test():
    api_test(parallel_to_aec(cascade_formation_v1.parallel_env()), num_cycles=200)
    api_test(cascade_formation_v1.env(observe_plan=True), num_cycles=100)


def test_the_earlier_version_v0_is_v1_with_its_own_defaults_in_every_api():
    """``CascadeFormation-v0`` / ``cascade_formation_v0``: the same env, each platoon re-ordered by index."""
    from cascade_env import V0_FIELDS, cascade_formation_v0

    assert V0_FIELDS == {"slot_assignment": "optimal"}
    assert cascade_env.CascadeFormationConfig().slot_assignment == "least_squares"  # v1's default
    with pytest.warns(DeprecationWarning, match="v1"):  # gymnasium's own notice of a newer version
        old = gym.make("CascadeFormation-v0")
    assert old.unwrapped.config.slot_assignment == "optimal"
    with pytest.warns(DeprecationWarning):
        assert gym.make("CascadeFormation-v0", slot_assignment="index").unwrapped.config.slot_assignment == "index"
    with pytest.warns(DeprecationWarning):
        vec = gym.make_vec("CascadeFormation-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert vec.unwrapped.config.slot_assignment == "optimal"
    par = cascade_formation_v0.parallel_env(n_followers=3)
    assert par.config.slot_assignment == "optimal" and par.metadata["name"] == "cascade_formation_v0"
    parallel_api_test(par, num_cycles=50)
    api_test(cascade_formation_v0.env(), num_cycles=50)
    again = cloudpickle.loads(cloudpickle.dumps(par))
    assert type(again) is cascade_formation_v0.raw_env and again.config == par.config
    # The same starts: v0 holds the least-squares assignment re-ordered by index, v1 the assignment itself.
    new = cascade_formation_v1.parallel_env(n_followers=3)
    par.reset(seed=3)
    new.reset(seed=3)
    np.testing.assert_array_equal(par.task.fleet.follower_pose, new.task.fleet.follower_pose)
    from cascade_env.core.fleet import front_by_index

    np.testing.assert_array_equal(par.task.fleet.slot_of,
                                  front_by_index(new.task.scenario, new.task.fleet.slot_of, np.zeros(1, dtype=int)))


def test_pettingzoo_aec_seed_render_and_max_cycles_tests():
    seed_test(lambda: cascade_formation_v1.env(n_followers=3, formation="wedge"))
    render_test(lambda render_mode=None: cascade_formation_v1.env(render_mode=render_mode))
    # max_cycles, MPE's keyword, is the episode's length: PettingZoo's own test checks both APIs.
    max_cycles_test(cascade_formation_v1)
    par = cascade_formation_v1.parallel_env(max_cycles=7)
    assert par.config.max_steps == 7
    par = cascade_formation_v1.parallel_env(config=cascade_env.CascadeFormationConfig(max_steps=50), max_cycles=7)
    assert par.config.max_steps == 7  # overrides the config's, as any keyword does


@pytest.mark.parametrize("kwargs, match", [
    (dict(max_cycles=0), r"max_cycles must be an integer >= 1"),
    (dict(max_cycles=2.5), r"max_cycles must be an integer >= 1"),
    (dict(max_cycles=True), r"max_cycles must be an integer >= 1"),
    (dict(max_cycles=10, max_steps=20), r"max_cycles=10 and max_steps=20 disagree"),
])
def test_bad_max_cycles_raises_naming_it(kwargs, match):
    with pytest.raises(ValueError, match=match):
        cascade_formation_v1.parallel_env(**kwargs)
    with pytest.raises(ValueError, match=match):
        cascade_formation_v1.env(**kwargs)


def test_module_layout_and_package_entry_point():
    assert cascade_formation_v1.raw_env.metadata["name"] == "cascade_formation_v1"
    par = cascade_env.parallel_env(n_followers=2, formation="line")
    assert isinstance(par, cascade_formation_v1.raw_env)
    assert par.possible_agents == ["follower_0", "follower_1"]
    assert par.observation_space("follower_0") is par.observation_space("follower_0")  # cached per agent


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures too
        check_env(gym.make("CascadeFormation-v1").unwrapped, skip_render_check=True)
    check_env(gym.make("CascadeFormation-v1", render_mode="rgb_array").unwrapped)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("CascadeFormation-v1", dtype="float32").unwrapped, skip_render_check=True)


def test_stable_baselines3_env_checker():
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make("CascadeFormation-v1"), warn=True)


def test_gym_make_accepts_config_keywords_and_config():
    env = gym.make("CascadeFormation-v1", n_followers=8, formation="wedge")
    assert env.spec.max_episode_steps is None  # no TimeLimit: the env truncates at its max_steps
    assert env.action_space.shape == (16,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8 * env.unwrapped.task.obs_dim,)
    cfg = cascade_env.CascadeFormationConfig(n_followers=2, formation="column")
    env2 = gym.make("CascadeFormation-v1", config=cfg)
    assert env2.unwrapped.config == cfg
    with pytest.raises(ValueError, match="n_followers"):
        gym.make("CascadeFormation-v1", n_followers=0)


def _episode_length(env, action) -> tuple[int, bool]:
    env.reset(seed=0)
    steps = 0
    while True:
        *_, terminated, truncated, _ = env.step(action)
        steps += 1
        if terminated or truncated:
            return steps, bool(truncated)


def test_gym_make_truncates_at_the_configs_max_steps_whatever_it_is():
    # Neither a registered limit nor a warning: a max_steps above the default runs to its end.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("CascadeFormation-v1", max_steps=1500, terminate_on_collision=False)
    assert _episode_length(env, np.zeros(8)) == (1500, True)
    short = gym.make("CascadeFormation-v1", max_steps=30, terminate_on_collision=False)
    assert _episode_length(short, np.zeros(8)) == (30, True)
    # A TimeLimit asked of gym.make still applies (it can only cut an episode shorter).
    cut = gym.make("CascadeFormation-v1", max_steps=30, max_episode_steps=10, terminate_on_collision=False)
    assert cut.spec.max_episode_steps == 10
    assert _episode_length(cut, np.zeros(8)) == (10, True)


def _pickled_five_steps_in(env):
    """``env`` five random steps into a seeded episode, its cloudpickle clone, and a draw of actions for both."""
    rng = np.random.default_rng(0)
    if isinstance(env, gym.Env):
        def draw():
            return rng.uniform(-1, 1, env.action_space.shape)
    else:
        def draw():
            return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
    env.reset(seed=3)
    for _ in range(5):
        env.step(draw())
    return env, cloudpickle.loads(cloudpickle.dumps(env)), draw


PICKLED = [lambda: gym.make("CascadeFormation-v1", observe_plan=True),
           lambda: cascade_formation_v1.parallel_env(observe_plan=True)]


@pytest.mark.parametrize("make", PICKLED, ids=["gym", "parallel"])
def test_envs_pickle_with_cloudpickle_and_keep_running(make):
    env, clone, draw = _pickled_five_steps_in(make())
    base, twin = env.unwrapped, clone.unwrapped
    assert twin is not base and twin.config == base.config and twin.task is not base.task
    if isinstance(env, gym.Env):
        assert clone.observation_space == env.observation_space and clone.action_space == env.action_space
    else:
        assert clone.agents == env.agents and clone.possible_agents == env.possible_agents
        for a in env.possible_agents:
            assert clone.observation_space(a) == env.observation_space(a)
            assert clone.action_space(a) == env.action_space(a)
        assert clone.state_space == env.state_space
    # The clone goes on with the episode where the env was: the same actions, the same steps.
    for _ in range(20):
        action = draw()
        np.testing.assert_equal(clone.step(action)[:4], env.step(action)[:4])
        np.testing.assert_array_equal(twin.state(), base.state())
        np.testing.assert_array_equal(twin.task.fleet.pose, base.task.fleet.pose)
    # Its state is its own: stepping it leaves the env where it was, and the env catches up on the same actions.
    before, pose = base.state().copy(), base.task.fleet.pose.copy()
    actions = [draw() for _ in range(3)]
    for action in actions:
        clone.step(action)
    np.testing.assert_array_equal(base.state(), before)
    np.testing.assert_array_equal(base.task.fleet.pose, pose)
    for action in actions:
        env.step(action)
    np.testing.assert_array_equal(twin.state(), base.state())
    # The same seeded reset and actions give the same episode.
    np.testing.assert_equal(clone.reset(seed=11)[0], env.reset(seed=11)[0])
    for _ in range(10):
        action = draw()
        np.testing.assert_equal(clone.step(action)[:4], env.step(action)[:4])


@pytest.mark.parametrize("make", PICKLED, ids=["gym", "parallel"])
def test_a_pickled_env_reports_the_infos_the_env_reports(make):
    env, clone, draw = _pickled_five_steps_in(make())
    for _ in range(5):
        action = draw()
        np.testing.assert_equal(clone.step(action)[4], env.step(action)[4])
    np.testing.assert_equal(clone.reset(seed=11)[1], env.reset(seed=11)[1])


def test_runs_in_sb3_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # "module:id" imports cascade_env in each fresh worker process, which registers the id there.
    venv = SubprocVecEnv([lambda: gym.make("cascade_env:CascadeFormation-v1") for _ in range(2)], start_method="spawn")
    try:
        venv.seed(0)
        obs = venv.reset()
        assert obs.shape == (2, venv.observation_space.shape[0])
        for _ in range(5):
            obs, rew, done, info = venv.step(np.stack([venv.action_space.sample() for _ in range(2)]))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    finally:
        venv.close()
