"""The task mixture: every sub-batch steps as its own view would, SB3 trains on it, bad input is refused."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cascade_env import CascadeFormationConfig  # noqa: E402
from cascade_env.mixture import TaskMixtureVecEnv, task_name  # noqa: E402
from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv  # noqa: E402

# Three tasks of different team sizes, formations, paths, episode lengths and float types; the
# crowded one collides under random actions, so its fleets end (and reset) at different steps.
TASKS = [
    CascadeFormationConfig(n_followers=2, max_steps=17),
    CascadeFormationConfig(n_followers=3, formation="wedge", trajectory="circle", max_steps=23,
                           spawn_x_range_m=(-1.0, 0.0), spawn_y_range_m=(-0.5, 0.5), spawn_separation_m=0.21,
                           dtype="float32"),
    CascadeFormationConfig(n_followers=5, formation="column", trajectory="lane_change", max_steps=29),
]
FLEETS = [2, 8, 3]


def _same_info(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("view", ["shared", "central"])
def test_every_sub_batch_steps_as_its_own_view_through_autoresets(view):
    tasks = TASKS if view == "shared" else [c.replace(n_followers=3) for c in TASKS]
    cls = FollowerVecEnv if view == "shared" else FormationVecEnv
    mixture = TaskMixtureVecEnv(tasks, FLEETS, view=view)
    alone = [cls(b, c) for b, c in zip(FLEETS, tasks)]
    seeds = mixture.seed(11)
    assert list(seeds) == list(range(11, 11 + mixture.num_envs))  # SB3's convention: slot i gets s + i
    for env, part in zip(alone, mixture.slices):
        env.seed(11 + part.start)  # the slots before it
    obs = mixture.reset()
    for env, part in zip(alone, mixture.slices):
        np.testing.assert_array_equal(obs[part], env.reset())
    rng = np.random.default_rng(0)
    ends = np.zeros(len(tasks), dtype=int)
    mid_episode_ends = 0
    for _ in range(70):  # past every task's max_steps twice
        actions = rng.uniform(-1.0, 1.0, size=(mixture.num_envs,) + mixture.action_space.shape).astype(np.float32)
        obs, rewards, dones, infos = mixture.step(actions)
        assert obs.dtype == np.float32 and rewards.dtype == np.float32
        for k, (env, part) in enumerate(zip(alone, mixture.slices)):
            o, r, d, i = env.step(actions[part])
            np.testing.assert_array_equal(obs[part], o)
            np.testing.assert_array_equal(rewards[part], r)
            np.testing.assert_array_equal(dones[part], d)
            for mine, theirs in zip(infos[part], i):
                if theirs.get("episode_end"):
                    assert mine.pop("task_index") == k and mine.pop("task") == mixture.task_names[k]
                assert _same_info(mine, theirs)
            ends[k] += int(d.any())
            mid_episode_ends += int(any(x.get("episode_end") and not x["TimeLimit.truncated"] for x in i))
    assert (ends >= 2).all()  # every task reset at least twice
    assert mid_episode_ends > 0  # and some episodes ended before their time limit (a collision)


def test_slots_tasks_and_attributes():
    mixture = TaskMixtureVecEnv(TASKS, FLEETS)
    assert mixture.task_names == ("N2-grid-straight", "N3-wedge-circle", "N5-column-lane_change")
    assert mixture.configs == tuple(TASKS) and mixture.fleets_per_task == (2, 8, 3)
    assert mixture.slices == (slice(0, 4), slice(4, 28), slice(28, 43)) and mixture.num_envs == 43
    assert [mixture.task_of(i) for i in (0, 3, 4, 27, 28, 42)] == [0, 0, 1, 1, 2, 2]
    assert mixture.get_attr("config", [0, 5, 42]) == [TASKS[0], TASKS[1], TASKS[2]]
    assert mixture.observation_space.shape == (mixture.obs_dim,) and mixture.action_space.shape == (2,)
    # One int of fleets for every task; repeated configs get distinct default names.
    twice = TaskMixtureVecEnv([TASKS[0], TASKS[0]], 1)
    assert twice.task_names == ("N2-grid-straight", "N2-grid-straight#2") and twice.num_envs == 4
    assert task_name(CascadeFormationConfig(formation=((-1.0, 0.0), (-2.0, 0.0), (-3.0, 0.0), (-4.0, 0.0)))) == \
        "N4-custom-straight"


@pytest.mark.slow
def test_sb3_ppo_with_vec_monitor_and_vec_normalize_trains_on_a_mixture():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    mixture = TaskMixtureVecEnv(TASKS[:2], [1, 2])  # 2 + 6 slots
    venv = VecNormalize(VecMonitor(mixture))
    model = PPO("MlpPolicy", venv, n_steps=20, batch_size=40, n_epochs=1, device="cpu", seed=0,
                policy_kwargs=dict(net_arch=[16]))
    model.learn(total_timesteps=400)
    assert model.num_timesteps >= 400
    assert len(model.ep_info_buffer) > 0  # VecMonitor saw the tasks' episodes end
    assert venv.obs_rms.mean.shape == (mixture.obs_dim,)


def test_mismatched_observations_and_bad_input_are_refused():
    plan = TASKS[1].replace(observe_plan=True)
    with pytest.raises(ValueError, match=r"task 0 'N2-grid-straight' observes 40 entries.*task 1 "
                                         r"'N3-wedge-circle' 53 .*observe_plan=True.*pop_dx"):
        TaskMixtureVecEnv([TASKS[0], plan], 1)
    with pytest.raises(ValueError, match=r"n_neighbours=5"):
        TaskMixtureVecEnv([TASKS[0], TASKS[1].replace(n_neighbours=5)], 1)
    with pytest.raises(ValueError, match=r"one team size.*n_followers=2.*n_followers=3.*view='shared'"):
        TaskMixtureVecEnv(TASKS[:2], 1, view="central")
    with pytest.raises(ValueError, match="non-empty sequence"):
        TaskMixtureVecEnv([], 1)
    with pytest.raises(ValueError, match="non-empty sequence"):
        TaskMixtureVecEnv(TASKS[0], 1)
    with pytest.raises(ValueError, match=r"task\(s\) \[1\] are"):
        TaskMixtureVecEnv([TASKS[0], "grid"], 1)
    for fleets, why in ((0, "integer >= 1"), (True, "integer >= 1"), ([1, 2], r"one count per task \(3\)"),
                        ([1, 0, 2], r"task\(s\) \[1\] have \[0\]"), ("2", "integer >= 1")):
        with pytest.raises(ValueError, match=why):
            TaskMixtureVecEnv(TASKS, fleets)
    with pytest.raises(ValueError, match="view must be one of"):
        TaskMixtureVecEnv(TASKS, 1, view="centralized")
    with pytest.raises(ValueError, match=r"distinct; repeated: \['a'\]"):
        TaskMixtureVecEnv(TASKS, 1, names=["a", "b", "a"])
    with pytest.raises(ValueError, match="one string per task"):
        TaskMixtureVecEnv(TASKS, 1, names=["a"])
    mixture = TaskMixtureVecEnv(TASKS, 1)
    with pytest.raises(ValueError, match="integer >= 0"):
        mixture.seed(-1)
    mixture.reset()
    with pytest.raises(ValueError, match=r"shape \(10, 2\)"):
        mixture.step(np.zeros((9, 2)))
    bad = np.zeros((10, 2))
    bad[6, 1] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf, first at index \(6, 1\)"):
        mixture.step(bad)


def test_each_task_gets_its_own_episode_hooks():
    from training.episode_starts import StaggeredFirstEpisodes

    seen = []

    def hooks(k, config):
        seen.append((k, config))
        return [StaggeredFirstEpisodes()]

    mixture = TaskMixtureVecEnv(TASKS, FLEETS, episode_hooks=hooks)
    assert seen == list(enumerate(TASKS))
    alone = [FollowerVecEnv(b, c, episode_hooks=[StaggeredFirstEpisodes()]) for b, c in zip(FLEETS, TASKS)]
    mixture.seed(3)
    mixture.reset()
    for env, part in zip(alone, mixture.slices):
        env.seed(3 + part.start)
        env.reset()
    zeros = np.zeros((mixture.num_envs, 2), dtype=np.float32)
    first_ends = np.full(mixture.num_envs, -1)
    for t in range(30):
        _, _, dones, _ = mixture.step(zeros)
        for env, part in zip(alone, mixture.slices):
            np.testing.assert_array_equal(dones[part], env.step(zeros[part])[2])
        first_ends[(first_ends < 0) & dones] = t + 1
    # Task k's fleet b of B ends its first episode after round(max_steps (b + 1) / B) steps.
    for k, part in enumerate(mixture.slices):
        n, b = TASKS[k].n_followers, FLEETS[k]
        expected = np.repeat(np.round(TASKS[k].max_steps * np.arange(1, b + 1) / b), n)
        assert (first_ends[part] > 0).all()
        collided = first_ends[part] < expected  # the crowded task's collisions end some sooner
        assert (first_ends[part][~collided] == expected[~collided]).all() and (~collided).sum() >= n
    with pytest.raises(ValueError, match="episode_hooks must be None or a function"):
        TaskMixtureVecEnv(TASKS, 1, episode_hooks=[StaggeredFirstEpisodes()])
