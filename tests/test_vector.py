"""The batched views: equal to the single env, gymnasium/SB3 conventions, experts vectorized."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import cascade_env  # noqa: F401
from baselines.policies import StrategyPolicy, expert_policy
from cascade_env.vector import CascadeFormationVectorEnv

B = 8


def _make_vec(**kwargs):
    return gym.make_vec("CascadeFormation-v1", num_envs=B, vectorization_mode="vector_entry_point", **kwargs)


def test_make_vec_builds_the_native_vector_env():
    venv = _make_vec(n_followers=3, formation="wedge")
    assert isinstance(venv, CascadeFormationVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.observation_space.shape == (B, venv.single_observation_space.shape[0])
    assert venv.action_space.shape == (B, 6)
    obs, info = venv.reset(seed=0)
    assert obs.dtype == np.float32 and venv.observation_space.contains(obs)
    assert set(info) >= {"success", "collided", "mean_formation_error_m"}


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_vector_env_equals_single_envs_seeded_alike(dtype):
    venv = _make_vec(max_steps=40, dtype=dtype)
    singles = [gym.make("CascadeFormation-v1", max_steps=40, dtype=dtype) for _ in range(B)]
    obs, _ = venv.reset(seed=7)
    s_obs = np.stack([e.reset(seed=7 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs, s_obs)
    rng = np.random.default_rng(1)
    pending = [False] * B
    for _ in range(100):  # crosses two episode ends: NEXT_STEP autoreset
        act = rng.uniform(-1.2, 1.2, size=(B, 8))
        obs, rew, term, trunc, _ = venv.step(act)
        for i, e in enumerate(singles):
            if pending[i]:
                o, r, te, tr = e.reset()[0], 0.0, False, False
            else:
                o, r, te, tr, _ = e.step(act[i])
            pending[i] = te or tr
            np.testing.assert_array_equal(obs[i], o)
            assert abs(rew[i] - r) < 1e-9 and term[i] == te and trunc[i] == tr
            np.testing.assert_allclose(venv.unwrapped.task.fleet.pose[i], e.unwrapped.task.fleet.pose[0],
                                       atol=1e-9, rtol=0)


def test_float32_core_holds_float32_state_and_checks_actions_as_float64_does():
    venv = CascadeFormationVectorEnv(4, dtype="float32")
    obs, _ = venv.reset(seed=0)
    fleet, task = venv.task.fleet, venv.task
    for arr in (fleet.pose, fleet.command, fleet.dist_rnb, task.slot_error, task.pos_err_m, task.pair_contact_rnb):
        assert arr.dtype == np.float32
    # Actions of any float type; a finite value past float32's range is clipped, not refused.
    act = np.zeros((4, 8))
    act[0, 0] = 1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning on the way to float32
        obs, rew, *_ = venv.step(act)
        gym_env = gym.make("CascadeFormation-v1", dtype="float32")
        gym_env.reset(seed=0)
        gym_env.step(act[0])
    assert gym_env.unwrapped.task.fleet.command[0, 1, 0] == venv.config.v_max_m_s
    assert obs.dtype == np.float32 and rew.dtype == np.float32 and venv.observation_space.contains(obs)
    assert fleet.command[0, 1, 0] == venv.config.v_max_m_s
    act[2, 5] = np.inf
    with pytest.raises(ValueError, match=r"NaN or inf, first at index \(2, 5\)"):
        venv.step(act)


def test_same_step_autoreset_reports_final_observation():
    venv = CascadeFormationVectorEnv(3, autoreset_mode="SameStep", max_steps=5)
    venv.reset(seed=0)
    for _ in range(5):
        obs, rew, term, trunc, info = venv.step(np.zeros((3, 8)))
    assert trunc.all() and info["_final_obs"].all()
    assert info["final_obs"].shape == obs.shape and not np.array_equal(info["final_obs"], obs)
    assert np.all(venv.task.fleet.step_count == 0)  # already reset within the step


def test_seeding_is_reproducible_and_distinct_per_sub_env():
    a, _ = _make_vec().reset(seed=3)
    b, _ = _make_vec().reset(seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], a[1])
    c, _ = _make_vec().reset(seed=[3 + i for i in range(B)])
    np.testing.assert_array_equal(a, c)


@pytest.mark.slow
def test_vectorized_experts_take_the_per_env_experts_decisions():
    for name in ("cascade", "hybrid", "vr"):
        # No termination on collision (VR-only collides): every env runs the whole 300 steps.
        venv = CascadeFormationVectorEnv(4, max_steps=300, terminate_on_collision=False)
        venv.reset(seed=20)
        batched = StrategyPolicy(venv, name)
        singles = [gym.make("CascadeFormation-v1", max_steps=300, terminate_on_collision=False) for _ in range(4)]
        for i, e in enumerate(singles):
            e.reset(seed=20 + i)
        per_env = [StrategyPolicy(e, name) for e in singles]
        for _ in range(300):
            act, _ = batched.predict(None)
            for i, (e, p) in enumerate(zip(singles, per_env)):
                a_i, _ = p.predict(None)
                np.testing.assert_array_equal(act[i], a_i)
                np.testing.assert_array_equal(batched.mode[i], p.mode[0])
                e.step(a_i)
            venv.step(act)


def test_bad_input_to_the_vector_env():
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        CascadeFormationVectorEnv(0)
    venv = CascadeFormationVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 8\)"):
        venv.step(np.zeros((2, 7)))
    bad = np.zeros((2, 8))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf, first at index \(1, 3\)"):
        venv.step(bad)
    with pytest.raises(ValueError, match="autoreset_mode"):
        CascadeFormationVectorEnv(2, autoreset_mode="Disabled")


@pytest.mark.slow
def test_sb3_vec_envs_and_ppo_on_them():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv

    central = FormationVecEnv(4, max_steps=50)
    shared = FollowerVecEnv(4, max_steps=50)
    assert central.num_envs == 4 and shared.num_envs == 16
    assert shared.observation_space.shape == (central.task.obs_dim,)
    for venv in (central, shared):
        model = PPO("MlpPolicy", VecMonitor(venv), n_steps=16, batch_size=32, n_epochs=1, device="cpu", seed=0)
        model.learn(total_timesteps=300)
        assert model.num_timesteps >= 300
    # Episode ends: every slot of a fleet is done together, with its terminal observation.
    shared.seed(0)
    shared.reset()
    for _ in range(50):
        obs, rew, done, infos = shared.step(np.zeros((16, 2), dtype=np.float32))
    assert done.all() and all("terminal_observation" in i and i["TimeLimit.truncated"] for i in infos)
    with pytest.raises(ValueError, match="NaN"):
        shared.step(np.full((16, 2), np.nan))


def test_parameter_sharing_view_matches_the_parallel_env():
    from cascade_env import cascade_formation_v1
    from cascade_env.sb3 import FollowerVecEnv

    shared = FollowerVecEnv(2, max_steps=30)
    shared.seed(4)
    obs = shared.reset()
    par = cascade_formation_v1.parallel_env(max_steps=30)
    p_obs, _ = par.reset(seed=5)  # fleet 1 of a run seeded 4
    np.testing.assert_array_equal(obs[4:8], np.stack([p_obs[a] for a in par.agents]))
    act = np.random.default_rng(0).uniform(-1, 1, size=(8, 2)).astype(np.float32)
    obs, rew, done, _ = shared.step(act)
    p_obs, p_rew, *_ = par.step({a: act[4 + j] for j, a in enumerate(par.agents)})
    np.testing.assert_array_equal(obs[4:8], np.stack([p_obs[a] for a in par.possible_agents]))
    np.testing.assert_allclose(rew[4:8], [p_rew[a] for a in par.possible_agents], rtol=1e-6)


def test_expert_drives_the_vector_env_to_success():
    venv = CascadeFormationVectorEnv(16, autoreset_mode="SameStep")
    venv.reset(seed=100)
    expert = expert_policy(venv)
    for _ in range(venv.max_steps):
        obs, rew, term, trunc, info = venv.step(expert.predict(None)[0])
    assert trunc.all() and not term.any()
    assert info["final_info"]["success"].mean() >= 0.9


@pytest.mark.parametrize("batch", [16, 160])
@pytest.mark.parametrize("n_followers, n_neighbours", [(4, 3), (6, 6), (30, 3)])
def test_nearest_neighbours_are_argsorts_order(n_followers, n_neighbours, batch):
    # 16 envs take np.sort; of 160, (4, 3) and (6, 6) the sorting network, (30, 3)
    # np.partition (past 64 comparators).
    from cascade_env import CascadeFormationConfig
    from cascade_env.core.task import FormationTask

    side = max(8.0, 4.0 * np.sqrt(n_followers))
    cfg = CascadeFormationConfig(n_followers=n_followers, n_neighbours=n_neighbours, formation="wedge",
                                 spawn_x_range_m=(-side, 0.0), spawn_y_range_m=(-side / 2, side / 2))
    task = FormationTask(cfg, batch)
    task.reset(seeds=list(range(batch)))
    rng = np.random.default_rng(0)
    for _ in range(3):
        task.step(rng.uniform(-1, 1, size=(batch, n_followers, 2)))
    near = task._nearest()  # (K, N, B)
    k = min(n_neighbours, n_followers)
    expected = np.argsort(task.fleet.dist_rnb, axis=0, kind="stable")[:k]
    np.testing.assert_array_equal(near, expected)


@pytest.mark.parametrize("n_followers", [2, 4, 5, 6])
def test_batched_resets_draw_what_each_envs_generator_draws_alone(n_followers):
    from cascade_env import CascadeFormationConfig
    from cascade_env.core import Scenario, assign_slots

    # A crowded spawn area: most fleets are redrawn at least once.
    scenario = Scenario(CascadeFormationConfig(n_followers=n_followers, spawn_x_range_m=(-3.0, 0.0),
                                               spawn_y_range_m=(-2.0, 2.0)))
    together = scenario.sample_initial_poses([np.random.default_rng(s) for s in range(40)])
    alone = np.concatenate([scenario.sample_initial_poses(np.random.default_rng(s), 1) for s in range(40)])
    np.testing.assert_array_equal(together, alone)
    # The whole-batch assignment (all n! at once up to 5 followers) takes the solver's.
    slot_of = assign_slots(scenario, together, "optimal")
    scenario.slot_permutations = None  # the per-env linear_sum_assignment path
    np.testing.assert_array_equal(slot_of, assign_slots(scenario, together, "optimal"))
    assert all(sorted(row) == list(range(n_followers)) for row in slot_of.tolist())
    with pytest.raises(ValueError, match="batch_size"):
        scenario.sample_initial_poses(np.random.default_rng(0))


@pytest.mark.parametrize("formation", ["grid", "column", "wedge"])
def test_least_squares_assignment_is_the_least_total_squared_distance_and_optimal_reorders_its_platoons(formation):
    import itertools

    from cascade_env import CascadeFormationConfig
    from cascade_env.core import Scenario, assign_slots

    n = 4
    scenario = Scenario(CascadeFormationConfig(formation=formation, n_followers=n))
    pose = scenario.sample_initial_poses([np.random.default_rng(s) for s in range(200)])
    least = assign_slots(scenario, pose, "least_squares")
    optimal = assign_slots(scenario, pose, "optimal")
    slot_xy = scenario.start_slot_xy[0]

    def cost(slot_of):  # (B,) total squared distance of an assignment
        return ((pose[:, :, :2] - slot_xy[slot_of]) ** 2).sum(axis=(1, 2))

    best = np.min([cost(np.broadcast_to(np.array(p), (len(pose), n))) for p in itertools.permutations(range(n))],
                  axis=0)
    np.testing.assert_allclose(cost(least), best, rtol=1e-12)
    # "optimal" keeps each platoon's slots and followers, and orders them by priority, the lower index in front.
    head = scenario.platoons.head
    np.testing.assert_array_equal(head[optimal], head[least])
    for _, members in scenario.platoon_members[0]:
        rank = {slot: i for i, slot in enumerate(members)}
        for row in optimal:
            ranks = [rank[s] for s in row if s in rank]  # in follower (index) order
            assert ranks == sorted(ranks)
    if scenario.platoon_members[0]:
        assert (least != optimal).any()  # the re-order is not a no-op on these starts


@pytest.mark.parametrize("formation", ["grid", "column", "wedge", "random:3"])
@pytest.mark.parametrize("rule", ["optimal", "least_squares", "index"])
def test_priority_puts_each_platoons_front_first_and_is_the_index_under_optimal(formation, rule):
    """``Fleet.priority``: the leader first; in each platoon the members' own indices, the lowest to the front."""
    from cascade_env import CascadeFormationConfig
    from cascade_env.core import Fleet, Scenario

    n = 6
    scenario = Scenario(CascadeFormationConfig(formation=formation, n_followers=n, slot_assignment=rule))
    fleet = Fleet(scenario, 64)
    fleet.reset(scenario.sample_initial_poses([np.random.default_rng(s) for s in range(64)]))
    priority = fleet.priority
    assert (priority[:, 0] == 0).all()
    assert all(sorted(row) == list(range(n + 1)) for row in priority.tolist())
    if rule != "least_squares":  # the assignments that put the lower index in front: the index itself
        np.testing.assert_array_equal(priority, np.broadcast_to(np.arange(n + 1), priority.shape))
    for slot_of, rank in zip(fleet.slot_of, priority[:, 1:] - 1):  # robot j + 1 is follower j
        for _, members in scenario.platoon_members[0]:  # each platoon's slots, front to back
            holders = [int(np.flatnonzero(slot_of == s)[0]) for s in members]
            assert list(rank[holders]) == sorted(holders)  # its own indices, the lowest in front
    if rule == "least_squares" and scenario.platoon_members[0]:
        assert (priority[:, 1:] != np.arange(n)).any()  # not the index on these starts
