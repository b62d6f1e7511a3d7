"""PPO's episode hooks over the SB3 views: staggered first episodes, starts from a pool, crowded starts."""

import numpy as np
import pytest

from cascade_env import CascadeFormationConfig
from cascade_env.core import Scenario
from cascade_env.sb3 import EpisodeHooks, FollowerVecEnv
from training.episode_starts import CrowdedStarts, StaggeredFirstEpisodes, StartPool
from training.sb3_models import make_vec_env


def _restarted(config: CascadeFormationConfig, fleets: int, seed: int, **hooks):
    """A shared view with PPO's ``hooks`` (make_vec_env's), seeded, stepped until every fleet has restarted once."""
    venv = make_vec_env(config, "shared", fleets, **hooks)
    venv.seed(seed)
    venv.reset()
    for _ in range(config.max_steps):  # every fleet's episode ends, and restarts
        venv.step_async(np.zeros((venv.num_envs, 2)))
        venv.step_wait()
    return venv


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
        start = _restarted(cfg, 16, seed, start_pool=pool, start_pool_fraction=fraction).task.fleet.follower_pose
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


def _box_area(poses: np.ndarray) -> np.ndarray:
    """Each fleet's bounding-box area of its followers' positions, in the leader's initial frame (m^2)."""
    spread = poses[..., :2].max(axis=1) - poses[..., :2].min(axis=1)
    return spread[:, 0] * spread[:, 1]


def test_a_shrunk_spawn_rectangle_keeps_its_centre_and_the_separation():
    cfg = CascadeFormationConfig(n_followers=10)
    scenario = Scenario(cfg)
    fraction = np.array([1.0, 0.6, 0.4, 0.25] * 8)
    poses = scenario.sample_initial_poses(np.random.default_rng(0), len(fraction), spawn_area_fraction=fraction)
    (x0, x1), (y0, y1) = cfg.spawn_x_range_m, cfg.spawn_y_range_m
    half = 0.5 * np.sqrt(fraction)[:, None] * np.array([x1 - x0, y1 - y0])
    centre = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])
    assert np.all(np.abs(poses[..., :2] - centre) <= half[:, None] + 1e-12)  # the leader starts at the origin
    with_leader = np.concatenate((np.zeros((len(fraction), 1, 2)), poses[..., :2]), axis=1)
    gaps = np.linalg.norm(with_leader[:, :, None] - with_leader[:, None], axis=-1) + np.eye(11) * 1e9
    assert gaps.min() >= cfg.min_spawn_separation_m
    # A fraction of 1 draws what the config's own rectangle draws, from the same stream.
    np.testing.assert_array_equal(scenario.sample_initial_poses(np.random.default_rng(5), 3),
                                  scenario.sample_initial_poses(np.random.default_rng(5), 3, spawn_area_fraction=1.0))
    generators = [np.random.default_rng(s) for s in (1, 2)]
    one_each = scenario.sample_initial_poses(generators, spawn_area_fraction=[0.3, 0.9])
    assert np.all(np.abs(one_each[0, :, :2] - centre) <= half[3] * np.sqrt(0.3 / 0.25) + 1e-12)
    least = scenario.least_spawn_area_fraction()
    assert least == pytest.approx(cfg.min_spawn_area_m2 / ((x1 - x0) * (y1 - y0)))
    for bad in (least * 0.9, 1.5, np.nan, [0.5, 0.5]):
        with pytest.raises(ValueError, match="spawn_area_fraction"):
            scenario.sample_initial_poses(np.random.default_rng(0), 3, spawn_area_fraction=bad)


def test_sb3_view_starts_a_fraction_of_episodes_crowded():
    cfg = CascadeFormationConfig(n_followers=8, max_steps=3)

    def starts_after_one_episode(fraction, area_min=0.3, seed=0):
        venv = _restarted(cfg, 64, seed, crowded_start_fraction=fraction, crowded_start_area_min=area_min)
        assert (venv.task.fleet.step_count == 0).all()
        return venv.task.fleet.follower_pose.copy()

    normal, crowded = _box_area(starts_after_one_episode(0.0)), _box_area(starts_after_one_episode(1.0))
    assert crowded.mean() < 0.8 * normal.mean()
    assert _box_area(starts_after_one_episode(1.0, area_min=1.0)).mean() > 0.8 * normal.mean()
    np.testing.assert_array_equal(starts_after_one_episode(0.5), starts_after_one_episode(0.5))  # seeded
    assert not np.array_equal(starts_after_one_episode(0.5), starts_after_one_episode(0.5, seed=1))
    for kwargs, match in (({"crowded_start_fraction": 1.5}, "crowded_start_fraction"),
                          ({"crowded_start_fraction": True}, "crowded_start_fraction"),
                          ({"crowded_start_fraction": 0.5, "crowded_start_area_min": 0.0}, "crowded_start_area_min"),
                          ({"crowded_start_area_min": "small"}, "crowded_start_area_min")):
        with pytest.raises(ValueError, match=match):
            make_vec_env(cfg, "shared", 2, **kwargs)
    # A team too large to be drawn that crowded is refused by name, with the least fraction it allows.
    with pytest.raises(ValueError, match=r"crowded_start_area_min=0.3 is too crowded for n_followers=24.*0.368"):
        make_vec_env(cfg.replace(n_followers=24), "shared", 2, crowded_start_fraction=0.5, crowded_start_area_min=0.3)


def test_crowded_starts_draw_each_episodes_variant_on_the_mixture():
    from cascade_env.core.kinematics import to_local
    from training.tasks import group_config, load_task_set, variant_groups

    tasks = load_task_set("train-families")
    group = variant_groups(tasks)[-1]  # N = 10: its formations on every path
    config = group_config([tasks.cells[i] for i in group], CascadeFormationConfig(max_steps=2))
    venv = FollowerVecEnv(64, config, episode_hooks=[CrowdedStarts(1.0, 0.25)])
    venv.seed(3)
    venv.reset()
    task, drawn = venv.task, []
    own_reset = task.reset
    task.reset = lambda *a, **k: (drawn.append(k.get("variants")), own_reset(*a, **k))[1]
    for _ in range(2):
        venv.step(np.zeros((venv.num_envs, 2)))
    variants = task.fleet.variant
    assert len(drawn) == 1 and drawn[0] is not None  # the hook draws the variants, with the poses
    np.testing.assert_array_equal(drawn[0], variants)
    assert len(np.unique(variants)) > 10 and variants.max() < config.n_variants
    # Each start lies in its own variant's spawn rectangle: in its path's start frame.
    frame = task.scenario.paths.start_pose[task.scenario.variant_path[variants]]
    local = np.stack([to_local(task.fleet.follower_pose[b, :, :2], frame[b]) for b in range(len(variants))])
    (x0, x1), (y0, y1) = config.spawn_x_range_m, config.spawn_y_range_m
    assert np.all((local[..., 0] >= x0 - 1e-9) & (local[..., 0] <= x1 + 1e-9)
                  & (local[..., 1] >= y0 - 1e-9) & (local[..., 1] <= y1 + 1e-9))
