"""What users of the envs rely on: errors, determinism, expert equivalence, rendering, long runs."""

import os

import gymnasium as gym
import numpy as np
import pytest

import cascade_env  # noqa: F401
from baselines import make_strategy
from baselines.controllers import VirtualRobotTracking
from baselines.policies import StrategyPolicy, expert_policy
from cascade_env import CascadeFormationConfig, FormationTask, cascade_formation_v1
from cascade_env.core import Scenario, simulate
from cascade_env.core.scenarios import paper_config, paper_initial_poses
from cascade_env.core.task import observation_layout


def _actions(env, value):
    return {a: np.array(value, dtype=np.float32) for a in env.agents}


def test_nan_action_names_the_agent():
    env = cascade_formation_v1.parallel_env()
    env.reset(seed=0)
    acts = _actions(env, [0.1, 0.0])
    acts["follower_2"] = np.array([np.nan, 0.0], dtype=np.float32)
    with pytest.raises(ValueError, match="follower_2.*NaN or inf"):
        env.step(acts)
    acts["follower_2"] = np.array([np.inf, 0.0])
    with pytest.raises(ValueError, match="follower_2"):
        env.step(acts)


def test_missing_unknown_and_misshapen_actions_are_clear_errors():
    env = cascade_formation_v1.parallel_env()
    env.reset(seed=0)
    acts = _actions(env, [0.1, 0.0])
    del acts["follower_1"]
    with pytest.raises(ValueError, match=r"missing for agent\(s\) \['follower_1'\]"):
        env.step(acts)
    acts = _actions(env, [0.1, 0.0])
    acts["leader"] = np.zeros(2)
    with pytest.raises(ValueError, match="unknown agent"):
        env.step(acts)
    acts = _actions(env, [0.1, 0.0])
    acts["follower_0"] = np.zeros(3)
    with pytest.raises(ValueError, match=r"follower_0 must have shape \(2,\)"):
        env.step(acts)
    with pytest.raises(ValueError, match="unknown agent"):
        env.observation_space("follower_9")
    genv = gym.make("CascadeFormation-v1")
    genv.reset(seed=0)
    bad = np.zeros(8)
    bad[5] = np.nan
    with pytest.raises(ValueError, match="follower_2"):
        genv.step(bad)
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        genv.step(np.zeros(7))
    with pytest.raises(ValueError, match="render_mode"):
        cascade_formation_v1.parallel_env(render_mode="ascii")


def test_out_of_range_actions_are_clipped():
    env = cascade_formation_v1.parallel_env()
    env.reset(seed=0)
    env.step(_actions(env, [5.0, -7.0]))
    cmd = env.task.fleet.command[0, 1:]
    assert np.allclose(cmd, [1.0, -2.0])


def test_expert_on_the_env_reproduces_the_core_simulation():
    cfg = paper_config()
    pose = paper_initial_poses(Scenario(cfg))
    rec = simulate(cfg, make_strategy("cascade", cfg), pose)
    env = cascade_formation_v1.parallel_env(config=cfg)
    obs, _ = env.reset(options={"initial_poses": pose[0]})
    expert = expert_policy(env)
    poses = [env.task.fleet.pose[0].copy()]
    while env.agents:
        # The core's float64 actions (expert(obs) gives the action space's float32).
        obs, rewards, term, trunc, infos = env.step(dict(zip(env.agents, expert.actions()[0])))
        poses.append(env.task.fleet.pose[0].copy())
    np.testing.assert_allclose(np.array(poses), rec.pose[:, 0], atol=1e-9, rtol=0)
    assert infos["follower_0"]["success"]


def test_expert_predict_is_sb3_style_and_succeeds_on_the_gym_env():
    env = gym.make("CascadeFormation-v1")
    policy = expert_policy(env)
    obs, _ = env.reset(seed=11)
    action, state = policy.predict(obs, state=None, episode_start=None, deterministic=True)
    assert action.shape == env.action_space.shape and state is None
    assert np.all(np.abs(action) <= 1.0)
    again, _ = policy.predict(obs)  # asked twice on one step: same answer, modes advanced once
    np.testing.assert_array_equal(action, again)
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(action)
        action, _ = policy.predict(obs)
        done = term or trunc
    assert info["success"] and not info["collided"]


def _strategy_episode(name: str, seed: int):
    """50 steps of strategy ``name`` on the gym env from ``reset(seed)``: ``(env, start poses, reset info, steps)``."""
    env = gym.make("CascadeFormation-v1", max_steps=50)
    policy = StrategyPolicy(env, name)
    obs, info = env.reset(seed=seed)
    start = env.unwrapped.task.fleet.follower_pose[0].copy()
    steps = []
    for _ in range(50):
        action = policy.predict(obs)[0]
        assert env.action_space.contains(action)
        obs, reward, term, trunc, step_info = env.step(action)
        steps.append((obs, reward, term, trunc, step_info))
    return env, start, info, steps


@pytest.mark.parametrize("name", ["hybrid", "vr"])
def test_hybrid_and_vr_policies_drive_the_env(name):
    env, start, first, steps = _strategy_episode(name, seed=1)
    cfg = env.unwrapped.config
    for t, (obs, reward, term, trunc, info) in enumerate(steps, start=1):
        assert env.observation_space.contains(obs) and np.all(np.isfinite(obs))
        assert isinstance(reward, float) and np.isfinite(reward)
        assert term is False and trunc is (t == 50)  # no collision; truncated at max_steps, not before
        assert info.keys() == first.keys() and all(np.all(np.isfinite(v)) for v in info.values())
        assert np.all(info["formation_error_m"] >= 0)
        assert np.all((info["heading_error_rad"] >= 0) & (info["heading_error_rad"] <= np.pi))
        assert np.isclose(info["time_s"], t * cfg.dt_s)
        assert info["min_pair_distance_m"] > 2 * cfg.body_radius_m and not info["collided"]
    # Every follower drove, within its speed limit, and the fleet closed on its slots.
    travelled = np.hypot(*(env.unwrapped.task.fleet.follower_pose[0, :, :2] - start[:, :2]).T)
    assert np.all(travelled > 0.3) and np.all(travelled <= 50 * cfg.dt_s * cfg.v_max_m_s + 1e-9)
    assert info["mean_formation_error_m"] < first["mean_formation_error_m"] - 0.5
    # The same seed, the same episode.
    _, start_again, first_again, again = _strategy_episode(name, seed=1)
    np.testing.assert_array_equal(start_again, start)
    np.testing.assert_equal(first_again, first)
    np.testing.assert_equal(again, steps)


def test_same_seed_same_trajectory_and_frames():
    runs = []
    for _ in range(2):
        env = gym.make("CascadeFormation-v1", render_mode="rgb_array")
        obs, _ = env.reset(seed=42)
        env.action_space.seed(42)
        traj, frames = [obs], []
        for _ in range(30):
            obs, *_ = env.step(env.action_space.sample())
            traj.append(obs)
        frames.append(env.render())
        runs.append((np.array(traj), frames))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1][0], runs[1][1][0])
    other = gym.make("CascadeFormation-v1")
    assert not np.array_equal(other.reset(seed=43)[0], runs[0][0][0])


def test_render_rgb_array_headless():
    assert os.environ.get("SDL_VIDEODRIVER") == "dummy" or os.environ.get("DISPLAY")
    env = cascade_formation_v1.parallel_env(render_mode="rgb_array", render_size_px=320)
    env.reset(seed=0)
    expert = expert_policy(env)
    for _ in range(40):
        env.step(expert())
    frame = env.render()
    assert frame.shape == (320, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 1.0  # something is drawn
    # Followers are coloured by their mode once the expert drives.
    assert np.any(np.all(frame == (31, 119, 180), axis=-1)) or np.any(np.all(frame == (148, 103, 189), axis=-1))
    assert cascade_formation_v1.parallel_env().render() is None


def test_record_video_wrapper(tmp_path):
    env = gym.make("CascadeFormation-v1", render_mode="rgb_array", max_steps=30, max_episode_steps=30)
    env = gym.wrappers.RecordVideo(env, str(tmp_path), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        done = term or trunc
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_random_actions_stay_finite_and_wrapped_for_100k_steps():
    # 100,000 env steps on the task every env is a view of: 50 fleets x 2,000 steps, with resets.
    cfg = CascadeFormationConfig(max_steps=400)
    task = FormationTask(cfg, 50)
    task.reset(seeds=list(range(50)))
    rng = np.random.default_rng(0)
    for _ in range(2000):
        reward, term, trunc = task.step(rng.uniform(-1.5, 1.5, size=(50, 4, 2)))
        obs, state = task.observe(), task.state()
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward)) and np.all(np.isfinite(state))
        theta = task.fleet.pose[..., 2]
        assert np.all((theta > -np.pi) & (theta <= np.pi))
        done = np.flatnonzero(term | trunc)
        task.reset(done)
    # And through the PettingZoo env itself for a while.
    env = cascade_formation_v1.parallel_env(max_steps=500)
    env.reset(seed=1)
    for _ in range(2000):
        if not env.agents:
            env.reset()
        obs, rew, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())


def test_collision_terminates_when_configured():
    pose = np.array([[-1.0, 0.0, 0.0], [-1.0, 0.6, -np.pi / 2], [-4.0, 2.0, 0.0], [-4.0, -2.0, 0.0]])
    for terminate in (True, False):
        env = cascade_formation_v1.parallel_env(terminate_on_collision=terminate)
        env.reset(options={"initial_poses": pose})
        acts = _actions(env, [0.0, 0.0])
        acts["follower_1"] = np.array([1.0, 0.0])
        obs, rew, term, trunc, infos = env.step(acts)
        for _ in range(10):
            if any(term.values()):
                break
            obs, rew, term, trunc, infos = env.step(acts)
        assert infos["follower_0"]["collided"]
        assert term["follower_0"] is terminate
        assert rew["follower_1"] < -5


def test_team_reward_and_observe_plan():
    env = cascade_formation_v1.parallel_env(team_reward=True, observe_plan=True)
    obs, _ = env.reset(seed=0)
    names = observation_layout(env.config)
    assert env.observation_space("follower_0").shape == (len(names),)
    expert = expert_policy(env)
    _, rew, *_ = env.step(expert())
    assert len(set(rew.values())) == 1
    obs, *_ = env.step(expert())
    role = names.index("is_sub_leader")
    heads = env.task.scenario.platoons.parent[env.task.fleet.slot_of[0]] < 0
    assert [bool(obs[f"follower_{j}"][role]) for j in range(4)] == heads.tolist()
    assert sum(heads) == 2


def test_state_has_its_space():
    env = cascade_formation_v1.parallel_env()
    env.reset(seed=0)
    assert env.state_space.contains(env.state())


def test_human_mode_opens_a_window_on_the_dummy_driver():
    env = gym.make("CascadeFormation-v1", render_mode="human", max_steps=3, max_episode_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())  # each step renders into the window at render_fps
    import pygame

    assert pygame.display.get_surface() is not None
    assert pygame.display.get_surface().get_size() == (512, 512)
    env.close()
    assert pygame.display.get_surface() is None


def test_observe_last_action_off_drops_exactly_those_two_entries():
    full = cascade_formation_v1.parallel_env(observe_plan=True)
    lean = cascade_formation_v1.parallel_env(observe_plan=True, observe_last_action=False)
    names_full, names_lean = observation_layout(full.config), observation_layout(lean.config)
    assert [n for n in names_full if not n.startswith("last_action")] == names_lean
    assert lean.observation_space("follower_0").shape == (len(names_lean),)
    full.reset(seed=3)
    lean.reset(seed=3)
    actions = {a: np.array([0.5, -0.3], dtype=np.float32) for a in full.agents}
    for _ in range(5):
        obs_full, *_ = full.step(actions)
        obs_lean, *_ = lean.step(actions)
    keep = [i for i, n in enumerate(names_full) if not n.startswith("last_action")]
    for a in full.agents:
        np.testing.assert_array_equal(obs_full[a][keep], obs_lean[a])
        assert obs_full[a][names_full.index("last_action_v")] == np.float32(0.5)


def _expert_driven(seed: int, steps: int):
    """A parallel env observing the plan, after ``steps`` expert steps: ``(env, expert, last observations)``."""
    env = cascade_formation_v1.parallel_env(observe_plan=True)
    env.reset(seed=seed)
    expert = expert_policy(env)
    for _ in range(steps):
        obs, *_ = env.step(expert())
    return env, expert, obs


def test_predecessor_velocity_in_the_plan_features():
    env, _, obs = _expert_driven(seed=0, steps=30)
    names = observation_layout(env.config)
    task, cfg = env.task, env.config
    slot_of = task.fleet.slot_of[0]
    parent = task.scenario.platoons.parent[slot_of]
    for j in range(cfg.n_followers):
        pred = 0 if parent[j] < 0 else int(np.flatnonzero(slot_of == parent[j])[0]) + 1
        v_p, theta_p = task.fleet.command[0, pred, 0], task.fleet.pose[0, pred, 2]
        theta_j = task.fleet.pose[0, j + 1, 2]
        expected = (v_p * np.cos(theta_p - theta_j), v_p * np.sin(theta_p - theta_j))
        got = obs[f"follower_{j}"][[names.index("pred_vx"), names.index("pred_vy")]]
        np.testing.assert_allclose(got, np.array(expected) / cfg.v_max_m_s, atol=1e-6)


def test_plan_features_are_the_pop_and_the_predecessor_in_the_followers_frame():
    # Against world-frame geometry with fresh trigonometry: the observation takes the
    # headings' carried cos/sin (rotated step by step), which must agree to rounding.
    env, _, obs = _expert_driven(seed=4, steps=120)
    names = observation_layout(env.config)
    task, cfg = env.task, env.config
    pose, s = task.fleet.pose[0], cfg.obs_distance_scale_m
    for j in range(cfg.n_followers):
        x, y, theta = pose[j + 1]
        frame = lambda dx, dy: (np.cos(theta) * dx + np.sin(theta) * dy, -np.sin(theta) * dx + np.cos(theta) * dy)  # noqa: E731
        pred = int(task.fleet.pred_robot[0, j])
        pop_dx, pop_dy = frame(*(task.pop_xy[0, j] - (x, y)))
        pred_dx, pred_dy = frame(*(pose[pred, :2] - (x, y)))
        expected = np.clip([pop_dx / s, pop_dy / s, pred_dx / s, pred_dy / s, np.sin(pose[pred, 2] - theta),
                            np.cos(pose[pred, 2] - theta)], -10, 10)
        got = obs[f"follower_{j}"][[names.index(f) for f in ("pop_dx", "pop_dy", "pred_dx", "pred_dy",
                                                              "pred_sin_dtheta", "pred_cos_dtheta")]]
        np.testing.assert_allclose(got, expected, atol=1e-6)


def test_neighbour_features_hold_the_nearest_robots_velocity_turn_rate_and_contact():
    env = cascade_formation_v1.parallel_env(observe_plan=True)
    # Followers 0 and 1 start 0.45 m apart: their clearance circles overlap.
    start = np.array([[-2.0, 0.0, 0.3], [-2.0, 0.45, -0.2], [-4.0, 1.5, 1.0], [-4.0, -1.5, 2.0]])
    env.reset(seed=2, options={"initial_poses": start})
    expert = expert_policy(env)
    cfg, fleet = env.config, env.task.fleet
    for _ in range(3):
        obs, *_ = env.step(expert())
    assert (env.task.min_dist_m < 2 * cfg.clearance_radius_m).sum() >= 2
    names = observation_layout(env.config)
    pos, theta = fleet.pose[0, :, :2], fleet.pose[0, :, 2]
    for j in range(cfg.n_followers):
        dist = np.hypot(*(pos - pos[j + 1]).T)
        dist[j + 1] = np.inf
        k = int(np.argmin(dist))
        v_k, w_k = fleet.command[0, k]
        contact = np.clip((2 * cfg.clearance_radius_m - dist[k]) / (2 * (cfg.clearance_radius_m - cfg.body_radius_m)),
                          0, 1)
        expected = np.array([v_k * np.cos(theta[k] - theta[j + 1]) / cfg.v_max_m_s,
                             v_k * np.sin(theta[k] - theta[j + 1]) / cfg.v_max_m_s, w_k / cfg.omega_max_rad_s,
                             contact])
        got = obs[f"follower_{j}"][[names.index(f"neighbour0_{f}") for f in ("vx", "vy", "omega", "contact")]]
        np.testing.assert_allclose(got, expected, atol=1e-6)


def test_fine_slot_error_and_vr_error_match_the_expert_plan():
    env, expert, obs = _expert_driven(seed=1, steps=40)
    names = observation_layout(env.config)
    task, fine, scale = env.task, env.config.obs_fine_scale_m, env.config.obs_distance_scale_m
    strategy = expert.strategy
    for j in range(env.config.n_followers):
        o = obs[f"follower_{j}"]
        np.testing.assert_allclose(o[[names.index("slot_x_fine"), names.index("slot_y_fine")]],
                                   np.tanh(task.slot_error[0, j] / fine), atol=1e-6)
        # The expert's own VR target for this follower: its predecessor (robot index) and offset.
        pred = strategy.state.pred_robot[0, j] + 1 if not strategy.state.is_head[0, j] else 0
        offset = strategy.state.pred_offset[0, j] if not strategy.state.is_head[0, j] else task.scenario.slots[
            task.fleet.slot_of[0, j]]
        np.testing.assert_allclose(o[[names.index("pred_slot_dx"), names.index("pred_slot_dy")]], offset / scale,
                                   atol=1e-6)
        p, me = task.fleet.pose[0, pred], task.fleet.pose[0, j + 1]
        d = p[:2] - VirtualRobotTracking.virtual_point(me, -offset[0], -offset[1])
        local = np.array([np.cos(me[2]) * d[0] + np.sin(me[2]) * d[1], -np.sin(me[2]) * d[0] + np.cos(me[2]) * d[1]])
        np.testing.assert_allclose(o[[names.index("vr_x_fine"), names.index("vr_y_fine")]], np.tanh(local / fine),
                                   atol=1e-6)


def test_default_reward_pays_for_closing_on_the_slot_and_for_being_near_it():
    config = CascadeFormationConfig()
    task = FormationTask(config, 1)
    start = np.array([[[-3.0, 1.0, 0.0], [-3.0, -1.0, 0.0], [-6.0, 1.0, 0.0], [-6.0, -1.0, 0.0]]])
    task.reset(initial_poses=start)
    rng = np.random.default_rng(3)
    total_progress, err0 = np.zeros(4), task.pos_err_m[0].copy()
    for _ in range(60):
        err_before = task.pos_err_m[0].copy()
        action = rng.uniform(-1, 1, size=(1, 4, 2))
        previous = task.last_action.copy()
        reward, _, _ = task.step(action)
        err, head = task.pos_err_m[0], task.head_err_rad[0]
        progress = (err_before - err) / (config.v_max_m_s * config.dt_s)
        expected = (progress + np.exp(-err / 0.2 - head / 0.2) - 0.2 * head + 0.5 * task.in_formation[0]
                    - 2.0 * task.intrusion[0] - 10.0 * task.body_contact[0]
                    - 0.01 * (action[0] ** 2).sum(-1) - 0.05 * ((action[0] - previous[0]) ** 2).sum(-1))
        np.testing.assert_allclose(reward[0], expected, atol=1e-12)
        total_progress += progress
    # The progress term telescopes: over an episode it is the distance closed, in v_max dt units.
    np.testing.assert_allclose(total_progress * config.v_max_m_s * config.dt_s, err0 - task.pos_err_m[0], atol=1e-12)
    # Bounded: a step's reward stays within [-(progress + penalties), progress + proximity + bonus].
    assert np.all(np.abs(reward) < 20.0)


def test_distance_penalty_terms_still_available():
    config = CascadeFormationConfig(reward_progress=0.0, reward_proximity=0.0, reward_formation_per_m=1.0,
                                    reward_heading_per_rad=0.2, reward_effort=0.0, reward_smoothness=0.0,
                                    reward_in_formation=0.0, reward_clearance=0.0, reward_collision=0.0)
    task = FormationTask(config, 2)
    task.reset(seeds=[0, 1])
    reward, _, _ = task.step(np.zeros((2, 4, 2)))
    np.testing.assert_allclose(reward, -task.pos_err_m - 0.2 * task.head_err_rad, atol=1e-12)


@pytest.mark.parametrize("start", [
    # Followers 0 and 1 head-on 0.46 m apart (each ahead of the other), 2 and 3 side by side, far from both.
    [[-2.0, 0.0, 0.0], [-1.55, 0.1, np.pi], [-4.0, 1.5, 0.0], [-4.0, 2.1, 0.0]],
    # 1 is 0.5 m ahead of 0 at a 40 degree bearing and faces away; 3 sits behind 2.
    [[-2.0, 0.0, 0.0], [-2.0 + 0.5 * np.cos(0.7), 0.5 * np.sin(0.7), 0.0], [-4.0, 1.5, 0.0], [-4.55, 1.5, 0.0]],
])
def test_gap_ahead_is_the_body_gap_along_ones_heading_to_a_neighbour_inside_clearance_contact(start):
    env = cascade_formation_v1.parallel_env()
    obs, _ = env.reset(seed=0, options={"initial_poses": np.array(start)})
    cfg, pose = env.config, env.task.fleet.pose[0]
    names = observation_layout(cfg)
    band = 2 * (cfg.clearance_radius_m - cfg.body_radius_m)
    for j in range(cfg.n_followers):
        me = pose[j + 1]
        offset = pose[:, :2] - me[:2]
        dist = np.hypot(*offset.T)
        dist[j + 1] = np.inf
        for rank, k in enumerate(np.argsort(dist)[:cfg.n_neighbours]):
            ahead_m = offset[k, 0] * np.cos(me[2]) + offset[k, 1] * np.sin(me[2])
            if ahead_m > 0 and dist[k] < 2 * cfg.clearance_radius_m:
                expected = np.clip((dist[k] - 2 * cfg.body_radius_m) / (ahead_m / dist[k] * band), -1, 1)
            else:
                expected = 1.0
            got = obs[f"follower_{j}"][names.index(f"neighbour{rank}_gap_ahead")]
            np.testing.assert_allclose(got, expected, atol=1e-6, err_msg=f"follower {j}, neighbour {rank}")
    gaps = [obs[f"follower_{j}"][names.index("neighbour0_gap_ahead")] for j in range(cfg.n_followers)]
    assert min(gaps) < 0.9  # the case inside the band is exercised
