"""The envs under the client libraries multi-agent RL users run, each through the client's own API (issue 18).

TorchRL, Minari (with its collector's jax) and SuperSuit are in the ``test``
extra; Tianshou has an extra of its own (it pins pandas below 3), and its test
runs where it is installed.
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest

import cascade_env
from baselines.policies import expert_policy


def test_torchrl_gym_env_by_id_builds_and_rolls_out():
    # TorchRL passes frameskip first and drops it only on Python's own wording for the refusal.
    from torchrl.envs import GymEnv

    env = GymEnv("CascadeFormation-v1", max_steps=12)
    data = env.rollout(15, break_when_any_done=False)
    assert data.batch_size == (15,) and data["next", "observation"].shape == (15, 160)  # 4 followers of 40
    assert data["next", "truncated"].sum() >= 1  # the episode ended at max_steps and was reset


def test_torchrl_gym_wrapper_reads_every_info_key():
    import torch
    from torchrl.envs import GymWrapper, default_info_dict_reader

    env = GymWrapper(gym.make("CascadeFormation-v1", max_steps=30))
    env.set_info_dict_reader(default_info_dict_reader())
    data = env.rollout(10)
    _, info = gym.make("CascadeFormation-v1").reset(seed=0)
    for key, value in info.items():
        assert data["next", key].shape == (10,) + np.shape(value), key
    assert data["next", "time_to_formation_s"].dtype == torch.float64
    assert (data["next", "time_to_formation_s"] == -1.0).all() and not data["next", "formation_reached"].any()


def test_torchrl_gym_wrapper_on_the_native_vector_env():
    from gymnasium.vector import AutoresetMode
    from torchrl.envs import GymWrapper

    venv = gym.make_vec("CascadeFormation-v1", num_envs=3, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, max_steps=5)
    assert venv.autoreset_mode == venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    env = GymWrapper(venv)
    data = env.rollout(8, break_when_any_done=False)
    assert data.batch_size == (3, 8)
    assert data["next", "truncated"][:, 4].all() and not data["next", "truncated"][:, 5:].any()


def test_torchrl_pettingzoo_wrapper_builds_and_rolls_out():
    from torchrl.envs import PettingZooWrapper

    env = PettingZooWrapper(env=cascade_env.parallel_env(max_steps=6), use_mask=False, group_map=None)
    data = env.rollout(8, break_when_any_done=False)
    assert data["next", "follower", "reward"].shape == (8, 4, 1)
    assert data["next", "follower", "info", "time_to_formation_s"].shape == (8, 4)
    assert data["next", "follower", "info", "formation_error_m"].shape == (8, 4)


def test_supersuit_frame_skip_on_the_parallel_env():
    from supersuit import frame_skip_v0

    env = frame_skip_v0(cascade_env.parallel_env(max_steps=20), 3)
    env.reset(seed=1)
    _, rewards, _, _, infos = env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
    assert infos["follower_0"]["time_s"] == pytest.approx(3 * 0.05)  # three env steps for one
    assert set(rewards) == set(env.possible_agents)


def test_pettingzoo_max_cycles_test_takes_the_package():
    from pettingzoo.test import max_cycles_test

    assert cascade_env.raw_env is cascade_env.cascade_formation_v1.raw_env
    max_cycles_test(cascade_env)


@pytest.mark.parametrize("data_format", ["hdf5", "arrow"])
def test_minari_data_collector_records_the_expert(tmp_path, monkeypatch, data_format):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    import minari

    env = minari.DataCollector(gym.make("CascadeFormation-v1", max_steps=15), record_infos=True,
                               data_format=data_format)
    expert = expert_policy(env)
    with warnings.catch_warnings():
        # An expert action outside the space would warn on every step.
        warnings.filterwarnings("error", message="(Action|Observation) is not in", category=UserWarning)
        for episode in range(2):
            env.reset(seed=episode)
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(expert.predict(None)[0])
                done = term or trunc
    env.create_dataset(dataset_id=f"cascade/test-{data_format}-v0", algorithm_name="cascade expert",
                       author="test", author_email="test@example.org", code_permalink="https://example.org",
                       description="test")
    env.close()
    dataset = minari.load_dataset(f"cascade/test-{data_format}-v0")
    assert dataset.total_episodes == 2 and dataset.total_steps == 30
    episode = next(dataset.iterate_episodes())
    assert episode.actions.dtype == np.float32 and episode.actions.shape == (15, 8)
    assert set(episode.infos) >= {"time_to_formation_s", "formation_reached", "formation_error_m", "success"}
    assert episode.infos["time_to_formation_s"].shape == (16,)  # the reset's info and every step's
    assert episode.infos["formation_error_m"].shape == (16, 4)


def test_tianshou_ppo_trains_a_few_steps():
    pytest.importorskip("tianshou")
    from tianshou.algorithm.modelfree.ppo import PPO
    from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv
    from tianshou.trainer import OnPolicyTrainerParams
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic
    from torch.distributions import Independent, Normal

    def make():
        return gym.make("CascadeFormation-v1", max_steps=16)

    space = make()
    obs_shape, act_shape = space.observation_space.shape, space.action_space.shape
    actor = ContinuousActorProbabilistic(preprocess_net=Net(state_shape=obs_shape, hidden_sizes=[16]),
                                         action_shape=act_shape, unbounded=True)
    critic = ContinuousCritic(preprocess_net=Net(state_shape=obs_shape, hidden_sizes=[16]))
    policy = ProbabilisticActorPolicy(actor=actor, dist_fn=lambda loc_scale: Independent(Normal(*loc_scale), 1),
                                      action_space=space.action_space)
    algorithm = PPO(policy=policy, critic=critic, optim=AdamOptimizerFactory(lr=1e-3))
    # The buffer refuses NaN and None in infos (MalformedBufferError): these are finite.
    collector = Collector(algorithm, DummyVectorEnv([make, make]), VectorReplayBuffer(64, 2))
    collector.reset()
    stats = algorithm.run_training(OnPolicyTrainerParams(
        training_collector=collector, max_epochs=1, epoch_num_steps=32, collection_step_num_env_steps=32,
        batch_size=16, update_step_num_repetitions=1, test_in_training=False, show_progress=False))
    assert stats.train_step >= 32 and stats.update_step >= 1
    assert (collector.buffer.info["time_to_formation_s"] == -1.0).any()
