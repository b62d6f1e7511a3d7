"""PPO's episode hooks over the SB3 views: staggered first episodes, starts from a pool."""

import numpy as np
import pytest

from cascade_env import CascadeFormationConfig
from cascade_env.core import Scenario
from cascade_env.sb3 import EpisodeHooks, FollowerVecEnv
from training.episode_starts import StaggeredFirstEpisodes, StartPool
from training.sb3_models import make_vec_env


def test_sb3_view_staggers_the_first_episodes_then_runs_full_ones():
    venv = make_vec_env(CascadeFormationConfig(max_steps=40, terminate_on_collision=False), "shared", 4,
                        stagger_first_episodes=True)
    venv.seed(0)
    venv.reset()
    ends: dict[int, list[tuple[int, bool]]] = {b: [] for b in range(4)}
    for t in range(1, 121):
        venv.step_async(np.zeros((16, 2), dtype=np.float32))
        _, _, dones, infos = venv.step_wait()
        for b in range(4):
            assert dones[4 * b:4 * b + 4].all() or not dones[4 * b:4 * b + 4].any()  # a fleet ends as one
            if dones[4 * b]:
                ends[b].append((t, infos[4 * b]["TimeLimit.truncated"]))
    # First episodes end after 10, 20, 30, 40 steps, each a truncation; then every 40 steps.
    assert [e[0][0] for e in ends.values()] == [10, 20, 30, 40]
    assert all(trunc for e in ends.values() for _, trunc in e)
    assert ends[0][1:] == [(50, True), (90, True)] and ends[3][1:] == [(80, True), (120, True)]
    with pytest.raises(ValueError, match="stagger_first_episodes"):
        make_vec_env(CascadeFormationConfig(), "shared", 2, stagger_first_episodes="yes")


def test_sb3_view_starts_a_fraction_of_episodes_from_the_start_pool():
    cfg = CascadeFormationConfig(max_steps=5)
    pool = Scenario(cfg).sample_initial_poses(np.random.default_rng(3), 2)

    def starts_after_one_episode(fraction, seed=0):
        venv = make_vec_env(cfg, "shared", 16, start_pool=pool, start_pool_fraction=fraction)
        venv.seed(seed)
        venv.reset()
        for _ in range(cfg.max_steps):  # every fleet's episode ends, and restarts
            venv.step_async(np.zeros((venv.num_envs, 2)))
            venv.step_wait()
        start = venv.task.fleet.follower_pose
        return (start[:, None] == pool[None]).all(axis=(2, 3)).any(axis=1)  # fleet b started from the pool

    assert starts_after_one_episode(1.0).all() and not starts_after_one_episode(0.0).any()
    half = starts_after_one_episode(0.5)
    assert 0 < half.sum() < 16
    np.testing.assert_array_equal(half, starts_after_one_episode(0.5))  # seeded: the same draws
    for kwargs, match in (({"start_pool": pool, "start_pool_fraction": 1.5}, "start_pool_fraction"),
                          ({"start_pool": pool, "start_pool_fraction": True}, "start_pool_fraction"),
                          ({"start_pool": pool[:, :2], "start_pool_fraction": 0.5}, "start_pool"),
                          ({"start_pool": pool[:0], "start_pool_fraction": 0.5}, "needs a non-empty start_pool"),
                          ({"start_pool_fraction": 0.5}, "needs a non-empty start_pool")):
        with pytest.raises(ValueError, match=match):
            make_vec_env(cfg, "shared", 2, **kwargs)


def test_both_hooks_together_on_the_central_view():
    # The fine-tune's combination: staggered first episodes, then pool starts.
    cfg = CascadeFormationConfig(max_steps=8, terminate_on_collision=False)
    pool = Scenario(cfg).sample_initial_poses(np.random.default_rng(1), 1)
    venv = make_vec_env(cfg, "central", 2, stagger_first_episodes=True, start_pool=pool, start_pool_fraction=1.0)
    venv.seed(0)
    venv.reset()
    ended = []
    for _ in range(4):  # fleet 0's first episode is cut after 4 steps
        _, _, dones, _ = venv.step(np.zeros((2, 2 * cfg.n_followers)))
        ended.append(dones.copy())
    assert [d.tolist() for d in ended] == [[False, False]] * 3 + [[True, False]]
    np.testing.assert_array_equal(venv.task.fleet.follower_pose[0], pool[0])


def test_a_view_takes_only_hooks_each_serving_one_view():
    with pytest.raises(ValueError, match="episode_hooks"):
        FollowerVecEnv(2, episode_hooks=["stagger"])
    with pytest.raises(TypeError, match="stagger_first_episodes"):  # a training option, not the env's
        FollowerVecEnv(2, stagger_first_episodes=True)
    hook = StaggeredFirstEpisodes()
    FollowerVecEnv(2, episode_hooks=[hook])
    with pytest.raises(ValueError, match="already serves another view"):
        FollowerVecEnv(2, episode_hooks=[hook])
    plain, hooked = FollowerVecEnv(2, max_steps=6), FollowerVecEnv(2, max_steps=6, episode_hooks=[EpisodeHooks()])
    for venv in (plain, hooked):
        venv.seed(3)
    np.testing.assert_array_equal(plain.reset(), hooked.reset())
    for _ in range(7):  # through an autoreset: the base hook changes nothing
        a = plain.step(np.zeros((8, 2)))
        b = hooked.step(np.zeros((8, 2)))
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[2], b[2])
    with pytest.raises(ValueError, match="start_pool_fraction"):
        StartPool(None, -0.1)
