"""Env-level reliability (issue 19): no silent wrong result, every bad input refused naming it.

Reset masks, stepping before reset, PettingZoo envs freed and copied with their
episode, the registered time limit, seeds, reset options and actions.
"""

import copy
import gc
import pickle
import weakref

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cascade_env
from cascade_env import cascade_formation_v1
from cascade_env.gym_env import CascadeFormationEnv
from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv
from cascade_env.vector import CascadeFormationVectorEnv

ZERO = np.zeros(8)


# -- 3. reset_mask ------------------------------------------------------------------------
def test_reset_mask_resets_exactly_the_masked_envs_with_their_seeds():
    v = CascadeFormationVectorEnv(4)
    v.reset(seed=0)
    for _ in range(3):
        obs, *_ = v.step(np.zeros((4, 8)))
    obs, _ = v.reset(seed=10, options={"reset_mask": np.array([True, False, True, False])})
    assert v.task.fleet.step_count.tolist() == [0, 3, 0, 3]
    # Env i of reset(seed=s) starts as the single env's reset(seed=s + i), masked or not.
    single = CascadeFormationEnv()
    assert np.array_equal(obs[2], single.reset(seed=12)[0])
    assert np.array_equal(obs[0], single.reset(seed=10)[0])
    obs, _ = v.reset(options={"reset_mask": np.zeros(4, dtype=bool)})
    assert v.task.fleet.step_count.tolist() == [0, 3, 0, 3]


@pytest.mark.parametrize("mask", [np.array([0, 2]), np.array([1, 0, 1, 0]), np.array([True, False]),
                                  np.array([True] * 5), np.ones((4, 1), dtype=bool), "all", 3, [0.0, 1.0, 0.0, 1.0]])
def test_a_reset_mask_that_is_not_a_bool_array_of_num_envs_is_refused(mask):
    v = CascadeFormationVectorEnv(4)
    v.reset(seed=0)
    v.step(np.zeros((4, 8)))
    with pytest.raises(ValueError, match=r"reset_mask must be a bool array of shape \(4,\)"):
        v.reset(options={"reset_mask": mask})
    assert v.task.fleet.step_count.tolist() == [1, 1, 1, 1]  # nothing was reset


# -- 4. stepping and rendering before reset ----------------------------------------------
@pytest.mark.parametrize("make, act", [
    (lambda: CascadeFormationVectorEnv(2), lambda e: e.step(np.zeros((2, 8)))),
    (lambda: CascadeFormationVectorEnv(2, render_mode="rgb_array"), lambda e: e.render()),
    (lambda: CascadeFormationEnv(), lambda e: e.step(ZERO)),
    (lambda: CascadeFormationEnv(render_mode="rgb_array"), lambda e: e.render()),
    (lambda: FormationVecEnv(2), lambda e: e.step(np.zeros((2, 8)))),
    (lambda: FollowerVecEnv(2), lambda e: e.step(np.zeros((8, 2)))),
    (lambda: cascade_formation_v1.parallel_env(), lambda e: e.step({a: [0, 0] for a in e.possible_agents})),
    (lambda: cascade_formation_v1.parallel_env(render_mode="rgb_array"), lambda e: e.render()),
])
def test_stepping_or_rendering_before_reset_raises_reset_needed(make, act):
    env = make()
    with pytest.raises(gym.error.ResetNeeded, match=r"before reset\(\)"):
        act(env)
    with pytest.raises(RuntimeError, match="reset"):  # a RuntimeError as well
        act(env)


def test_the_aec_env_refuses_a_step_before_reset():
    env = cascade_formation_v1.env()
    with pytest.raises(AssertionError, match="reset"):  # PettingZoo's OrderEnforcingWrapper
        env.step(np.zeros(2))


def test_a_vector_env_with_an_env_never_reset_refuses_to_step():
    v = CascadeFormationVectorEnv(3)
    v.reset(seed=0, options={"reset_mask": np.array([True, True, False])})
    with pytest.raises(gym.error.ResetNeeded, match=r"env\(s\) \[2\]"):
        v.step(np.zeros((3, 8)))
    v.reset(options={"reset_mask": np.array([False, False, True])})
    v.step(np.zeros((3, 8)))


def test_the_parallel_env_after_its_episode_says_so():
    env = cascade_formation_v1.parallel_env(max_cycles=2)
    env.reset(seed=0)
    for _ in range(2):
        env.step({a: [0, 0] for a in env.agents})
    with pytest.raises(RuntimeError, match="finished episode"):
        env.step({})


# -- 5. PettingZoo envs are freed --------------------------------------------------------
def test_a_closed_parallel_env_is_freed():
    refs = []
    for _ in range(20):
        env = cascade_formation_v1.parallel_env()
        env.reset(seed=0)
        env.step({a: env.action_space(a).sample() for a in env.agents})
        env.observation_space("follower_1")
        env.close()
        refs.append(weakref.ref(env))
    del env
    gc.collect()
    assert [r() for r in refs] == [None] * 20


def test_spaces_are_one_per_agent_and_unknown_agents_are_named():
    env = cascade_formation_v1.parallel_env(n_followers=3, formation="wedge")
    assert env.observation_space("follower_2") is env.observation_spaces["follower_2"]
    assert env.action_space("follower_0") is env.action_space("follower_0")
    assert set(env.action_spaces) == set(env.possible_agents)
    for bad in ("follower_3", 0, None):
        with pytest.raises(ValueError, match="unknown agent"):
            env.observation_space(bad)
        with pytest.raises(ValueError, match="unknown agent"):
            env.action_space(bad)


# -- 6. time limits --------------------------------------------------------------------
def _steps_to_truncation(venv, limit: int) -> int:
    n = venv.single_action_space.shape[0]
    for t in range(1, limit + 1):
        _, _, terminated, truncated, _ = venv.step(np.zeros((venv.num_envs, n)))
        assert not terminated.any()
        if truncated.any():
            assert truncated.all()
            return t
    return limit + 1


def test_make_vec_runs_to_the_configs_max_steps_beyond_the_default():
    venv = gym.make_vec(cascade_env.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", max_steps=1500,
                        terminate_on_collision=False)
    venv.reset(seed=0)
    assert _steps_to_truncation(venv, 1500) == 1500
    assert gym.spec(cascade_env.ENV_ID).max_episode_steps is None


def test_the_vector_envs_max_episode_steps_cuts_episodes_and_is_validated():
    venv = CascadeFormationVectorEnv(2, max_episode_steps=5, terminate_on_collision=False)
    venv.reset(seed=0)
    assert _steps_to_truncation(venv, 10) == 5
    for bad in (0, -3, 2.7, "x", True, np.float64(3.0)):
        with pytest.raises(ValueError, match="max_episode_steps must be None or an integer >= 1"):
            CascadeFormationVectorEnv(2, max_episode_steps=bad)


# -- 7. copies keep their episode ------------------------------------------------------
@pytest.mark.parametrize("clone", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy,
                                   lambda e: cloudpickle.loads(cloudpickle.dumps(e))])
def test_a_copied_parallel_env_keeps_its_episode(clone):
    env = cascade_formation_v1.parallel_env(render_mode="rgb_array")
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(100):
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    env.render()  # a renderer (pygame surfaces) does not stop the copy
    twin = clone(env)
    assert int(twin.task.fleet.step_count[0]) == 100 and twin.agents == env.agents != []
    actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
    a, b = env.step(actions), twin.step(actions)
    assert all(np.array_equal(a[0][k], b[0][k]) for k in a[0]) and a[1] == b[1]
    assert twin.render().shape == (512, 512, 3)


# -- seeds, options, actions (env level) -----------------------------------------------
def _resets():
    """(name, reset(seed, options)) of every env API."""
    gym_env = CascadeFormationEnv()
    par = cascade_formation_v1.parallel_env()
    vec = CascadeFormationVectorEnv(2)
    return [("gym", lambda seed=None, options=None: gym_env.reset(seed=seed, options=options)),
            ("parallel", lambda seed=None, options=None: par.reset(seed=seed, options=options)),
            ("vector", lambda seed=None, options=None: vec.reset(seed=seed, options=options))]


@pytest.mark.parametrize("seed, error", [(-1, ValueError), (True, TypeError), (1.5, TypeError), ("3", TypeError),
                                         (np.float64(2.0), TypeError), (np.bool_(True), TypeError)])
def test_bad_seeds_are_refused_naming_seed_and_its_range(seed, error):
    for _name, reset in _resets():
        with pytest.raises(error, match=r"seed must be None or an integer >= 0"):
            reset(seed=seed)


def test_good_seeds_are_accepted_and_reproducible():
    for name, reset in _resets():
        a = reset(seed=np.int64(7))[0]
        b = reset(seed=7)[0]
        if isinstance(a, dict):
            assert all(np.array_equal(a[k], b[k]) for k in a)
        else:
            assert np.array_equal(a, b), name
        reset(seed=2**70)  # numpy takes any integer >= 0


def test_vector_and_sb3_seeds_are_checked_one_by_one():
    vec = CascadeFormationVectorEnv(2)
    with pytest.raises(ValueError, match=r"seed\[1\] must be None or an integer >= 0, got -2"):
        vec.reset(seed=[1, -2])
    with pytest.raises(TypeError, match=r"seed\[0\] must be None or an integer >= 0"):
        vec.reset(seed=[1.5, 2])
    with pytest.raises(ValueError, match="seed: expected an integer >= 0 or 2 seeds, got 3"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(TypeError, match="seed must be None or an integer >= 0, or a sequence of 2 of them"):
        vec.reset(seed=1.5)
    vec.reset(seed=[None, 3])
    sb3 = FormationVecEnv(2)
    with pytest.raises(ValueError, match="seed must be None or an integer >= 0"):
        sb3.seed(-1)
    with pytest.raises(TypeError, match="seed must be None or an integer >= 0"):
        sb3.seed(True)


@pytest.mark.parametrize("options", [[1, 2], "initial_poses", 3, (("initial_poses", None),)])
def test_reset_options_that_are_not_a_dict_are_refused_naming_options(options):
    for _name, reset in _resets():
        with pytest.raises(TypeError, match="options must be None or a dict"):
            reset(options=options)


def _steps():
    gym_env = CascadeFormationEnv()
    gym_env.reset(seed=0)
    par = cascade_formation_v1.parallel_env()
    par.reset(seed=0)
    vec = CascadeFormationVectorEnv(2)
    vec.reset(seed=0)
    return [("action", lambda a: gym_env.step(np.broadcast_to(np.asarray(a, dtype=object), (8,)))),
            ("action of follower_0", lambda a: par.step({x: np.broadcast_to(np.asarray(a, dtype=object), (2,))
                                                          for x in par.agents})),
            ("actions", lambda a: vec.step(np.broadcast_to(np.asarray(a, dtype=object), (2, 8))))]


@pytest.mark.parametrize("bad, said", [(None, r"None \(not a number\)"), ("0.5", "real numbers"),
                                       (1 + 2j, "real numbers"), (True, "real numbers"), ({}, "real numbers")])
def test_actions_that_are_not_real_numbers_are_refused_naming_them(bad, said):
    for name, step in _steps():
        with pytest.raises(ValueError, match=said) as info:
            step(bad)
        assert str(info.value).startswith(name) and "NaN" not in str(info.value)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.one_of(st.none(), st.integers(-5, 2**64), st.booleans(), st.floats(allow_nan=True), st.text(max_size=3)),
       poses=st.one_of(st.none(), st.lists(st.lists(st.floats(-50, 50), min_size=3, max_size=3), min_size=4,
                                           max_size=4)),
       action=st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.integers(-10**6, 10**6),
                        st.none(), st.booleans(), st.text(max_size=2)))
def test_every_accepted_input_gives_finite_results_in_the_spaces_and_every_refused_one_names_itself(seed, poses,
                                                                                                   action):
    env = CascadeFormationEnv()
    options = None if poses is None else {"initial_poses": poses}
    try:
        obs, _ = env.reset(seed=seed, options=options)
    except (ValueError, TypeError) as exc:
        assert "seed" in str(exc) or "initial_poses" in str(exc), exc
        return
    assert env.observation_space.contains(obs)
    try:
        obs, reward, *_ = env.step(np.full(8, action, dtype=object))
    except ValueError as exc:
        assert str(exc).startswith("action"), exc
        return
    assert env.observation_space.contains(obs) and np.isfinite(reward)
