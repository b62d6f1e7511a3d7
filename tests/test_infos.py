"""Infos every client can store, and expert actions in the action space's dtype (issue 18)."""

import gymnasium as gym
import numpy as np
import pytest

import cascade_env
from baselines.policies import expert_policy
from cascade_env.core.fleet import Scenario
from cascade_env.vector import CascadeFormationVectorEnv

FLEET_KEYS = {"time_s", "mean_formation_error_m", "min_pair_distance_m", "collided", "success", "formation_reached",
              "time_to_formation_s"}
FOLLOWER_KEYS = {"formation_error_m", "heading_error_rad", "in_formation", "clearance_contacts", "body_collision"}


def _layout(info: dict) -> dict:
    """Key -> (dtype, shape), after checking that every value is a finite numpy scalar or array."""
    out = {}
    for key, value in info.items():
        assert isinstance(value, (np.ndarray, np.generic)), (key, type(value))
        assert value.dtype.kind in "biuf", (key, value.dtype)
        assert np.isfinite(np.asarray(value, dtype=np.float64)).all(), (key, value)
        out[key] = (value.dtype, np.shape(value))
    return out


def _in_slot_poses(config) -> np.ndarray:
    """Followers on their slots with the leader's heading (straight path, leader at the origin heading 0)."""
    slots = Scenario(config).slot_positions(np.zeros(3))[:, :2]
    return np.concatenate([slots, np.zeros((len(slots), 1))], axis=1)


def test_gym_env_infos_are_finite_numpy_values_under_the_same_keys_at_every_step():
    env = gym.make("CascadeFormation-v1", max_steps=40)
    _, info = env.reset(seed=3)
    layout = _layout(info)
    assert set(layout) == FLEET_KEYS | FOLLOWER_KEYS
    assert info["formation_reached"] == np.False_ and info["time_to_formation_s"] == -1.0  # the sentinel, not None
    expert = expert_policy(env)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(expert.predict(None)[0])
        assert _layout(info) == layout
        done = term or trunc


def test_formation_reached_and_its_time_are_set_once_formed():
    env = gym.make("CascadeFormation-v1", max_steps=20)
    poses = _in_slot_poses(env.unwrapped.config)
    _, info = env.reset(options={"initial_poses": poses})
    assert info["in_formation"].all() and info["formation_reached"] and info["time_to_formation_s"] == 0.0
    cfg = env.unwrapped.config
    along = np.tile([cfg.leader_speed_m_s / cfg.v_max_m_s, 0.0], cfg.n_followers)  # the leader's own motion
    for _ in range(3):
        _, _, _, _, info = env.step(along)
    assert info["formation_reached"] and info["time_to_formation_s"] == 0.0  # since the start, without a break
    _, _, _, _, info = env.step(np.zeros_like(along))  # stopped: the slots move on, out of tolerance
    _, _, _, _, info = env.step(np.zeros_like(along))
    _, _, _, _, info = env.step(np.zeros_like(along))
    assert not info["formation_reached"] and info["time_to_formation_s"] == -1.0


def test_vector_env_infos_are_the_single_envs_batched_in_both_autoreset_modes():
    single = gym.make("CascadeFormation-v1", max_steps=6)
    _, one = single.reset(seed=5)
    for mode in ("NextStep", "SameStep"):
        venv = gym.make_vec("CascadeFormation-v1", num_envs=3, vectorization_mode="vector_entry_point",
                            autoreset_mode=mode, max_steps=6)
        _, infos = venv.reset(seed=5)
        layout = _layout(infos)
        assert set(layout) == set(one)
        for key, value in one.items():
            assert layout[key] == (value.dtype, (3,) + np.shape(value)), key
            np.testing.assert_array_equal(infos[key][0], value)  # sub-env 0 of seed 5 is the single env of seed 5
        expert = expert_policy(venv)
        for _ in range(9):  # past an episode's end: the autoreset keeps the keys
            _, _, _, _, infos = venv.step(expert.predict(None)[0])
            plain = {k: v for k, v in infos.items() if not k.startswith(("final_", "_final_"))}
            assert _layout(plain) == layout
            if "final_info" in infos:
                assert _layout(infos["final_info"]) == layout


def test_pettingzoo_infos_are_numpy_scalars_under_the_same_keys():
    env = cascade_env.parallel_env(max_steps=10)
    _, infos = env.reset(seed=2)
    layouts = {agent: _layout(info) for agent, info in infos.items()}
    first = layouts["follower_0"]
    assert set(first) == FLEET_KEYS | FOLLOWER_KEYS and all(shape == () for _, shape in first.values())
    assert all(layout == first for layout in layouts.values())
    expert = expert_policy(env)
    while env.agents:
        _, _, _, _, infos = env.step(expert())
        assert all(_layout(info) == first for info in infos.values())


def test_the_experts_actions_are_in_the_action_space():
    env = gym.make("CascadeFormation-v1", max_steps=5)
    env.reset(seed=0)
    action, _ = expert_policy(env).predict(None)
    assert action.dtype == np.float32 and env.action_space.contains(action)
    venv = CascadeFormationVectorEnv(2, max_steps=5)
    venv.reset(seed=0)
    batch, _ = expert_policy(venv).predict(None)
    assert batch.dtype == np.float32 and venv.action_space.contains(batch)
    par = cascade_env.parallel_env(max_steps=5)
    par.reset(seed=0)
    for agent, act in expert_policy(par)().items():
        assert act.dtype == np.float32 and par.action_space(agent).contains(act), agent


def test_float32_expert_actions_follow_the_cores_float64_trajectory_to_rounding():
    # predict casts at the API surface; actions() is the core's own, float64.
    env = gym.make("CascadeFormation-v1", max_steps=200)
    twin = gym.make("CascadeFormation-v1", max_steps=200)
    env.reset(seed=7)
    twin.reset(seed=7)
    a, b = expert_policy(env), expert_policy(twin)
    for _ in range(200):
        assert a.actions().dtype == np.float64
        env.step(a.predict(None)[0])
        twin.step(b.actions().reshape(-1))
    np.testing.assert_allclose(env.unwrapped.task.fleet.pose, twin.unwrapped.task.fleet.pose, atol=1e-5)


def test_unknown_keywords_are_refused_in_pythons_wording_naming_the_accepted_ones():
    from cascade_env.sb3 import FollowerVecEnv

    for make in (lambda: gym.make("CascadeFormation-v1", frameskip=4),
                 lambda: cascade_env.parallel_env(frameskip=4),
                 lambda: CascadeFormationVectorEnv(2, frameskip=4),
                 lambda: FollowerVecEnv(2, frameskip=4)):
        with pytest.raises(TypeError, match=r"__init__\(\) got an unexpected keyword argument 'frameskip'") as err:
            make()
        assert "n_followers" in str(err.value) and "max_steps" in str(err.value)
