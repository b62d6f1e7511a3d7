"""The core's side of issue 19: bounded configs, the leader's table, the P.O.P plan, poses, seeds, float32 headings."""

import math

import numpy as np
import pytest

from cascade_env.core import CascadeFormationConfig, Fleet, Scenario, planning, slot_reference
from cascade_env.core import config as config_module
from cascade_env.core.fleet import RESYNC_HEADING_STEPS
from cascade_env.core.formations import FORMATIONS
from cascade_env.core.kinematics import unicycle_arc
from cascade_env.core.planning import PopPlan
from cascade_env.core.slot_reference import slot_feasibility_error
from cascade_env.core.trajectories import TRAJECTORIES, LeaderPlan, Straight, make_trajectory

FOUR = [[-1.0, 1.0], [-1.0, -1.0], [-2.0, 1.0], [-2.0, -1.0]]


# -- the config's bounds ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    (dict(slot_spacing_m=1e160), r"slot_spacing_m must be > 0.0 and <= 1000000.0, got 1e\+160"),
    (dict(slot_spacing_m=1e300), r"slot_spacing_m must be"),
    (dict(slot_spacing_m=1e-300), r"formation 'grid' at slot_spacing_m=1e-300: .*slot_spacing_m must be > "
                                  r"2 \* clearance_radius_m = 0.6"),
    (dict(formation=[[1e200, 0.0]] + FOUR[1:]), r"formation must be .* in \[-1e\+06, 1e\+06\] m"),
    (dict(formation=[[-1e160, 0.0]] + FOUR[1:]), r"formation must be"),
    (dict(spawn_x_range_m=(-1e300, 0.0)), r"spawn_x_range_m must be a pair .* in \[-1e\+06, 1e\+06\] m"),
    (dict(spawn_y_range_m=(-4.0, 2e6)), r"spawn_y_range_m must be a pair"),
    (dict(v_max_m_s=1e300), r"v_max_m_s must be > 0.0 and <= 1000.0 \(at least 0.001\), got 1e\+300"),
    (dict(v_max_m_s=1e160), r"v_max_m_s must be"),
    (dict(v_max_m_s=1e-300), r"v_max_m_s must be > 0.0 and <= 1000.0 \(at least 0.001\)"),
    (dict(v_max_m_s=0.3), r"leader_speed_m_s must be > 0.0 and <= 0.3 = v_max_m_s \(at least 0.001\), got 0.4"),
    (dict(leader_speed_m_s=1e-300), r"leader_speed_m_s must be .*\(at least 0.001\), got 1e-300"),
    (dict(body_radius_m=1e-300), r"body_radius_m must be > 0.0 and <= 1000000.0 \(at least 1e-06\)"),
    (dict(clearance_radius_m=1e300), r"clearance_radius_m must be"),
    (dict(omega_max_rad_s=1e-300), r"omega_max_rad_s must be > 0.0 and <= 1000.0 \(at least 0.001\)"),
    (dict(omega_max_rad_s=1e300), r"omega_max_rad_s must be"),
    (dict(dt_s=1e-300), r"dt_s must be > 0.0 and <= 1.0 \(at least 0.0001\), got 1e-300"),
    (dict(dt_s=1 + 0j), r"dt_s must be a finite number"),
    (dict(dt_s=np.complex128(0.05)), r"dt_s must be a finite number"),
    (dict(dt_s=True), r"dt_s must be a finite number"),
    (dict(spawn_separation_m=1e300), r"spawn_separation_m must be > 0.2 = 2 \* body_radius_m and <= 1000000.0"),
    (dict(spawn_separation_m=0.1), r"spawn_separation_m must be > 0.2 = 2 \* body_radius_m"),
    (dict(obs_distance_scale_m=1e-300), r"obs_distance_scale_m must be .*\(at least 1e-06\)"),
    (dict(obs_fine_scale_m=1e300), r"obs_fine_scale_m must be"),
    (dict(reward_proximity_scale_m=1e-300), r"reward_proximity_scale_m must be"),
    (dict(render_px_per_m=1e300), r"render_px_per_m must be > 0.0 and <= 10000.0"),
    (dict(formation_tolerance_m=1e300), r"formation_tolerance_m must be"),
    (dict(max_steps=10**6 + 1), r"max_steps must be >= 1 and <= 1000000, got 1000001"),
    (dict(max_steps=10**12), r"max_steps must be >= 1 and <= 1000000"),
    (dict(max_steps=10**400), r"max_steps must be >= 1 and <= 1000000"),
    (dict(dt_s=1e-4, n_followers=16), r"max_steps by the episode-budget rule .* is 1200000, past the most "
                                      r"accepted, 1000000; raise dt_s or give max_steps"),
    (dict(n_followers=4096, formation="line", spawn_x_range_m=(-400.0, 0.0), spawn_y_range_m=(-200.0, 200.0)),
     r"n_followers \* max_steps must be <= 10000000 .* got n_followers=4096 \* max_steps=410400 "
     r"\(by the episode-budget rule\)"),
    (dict(n_followers=20, max_steps=10**6), r"n_followers \* max_steps must be <= 10000000"),
    (dict(n_followers=4097), r"n_followers must be >= 1 and <= 4096"),
    (dict(formation=[[0, 1], [2]]), r"formation must be one of .* or a sequence of n_followers = 4 slots"),
    (dict(formation=[["a", "b"]] * 4), r"formation must be one of"),
    (dict(formation={"a": 1}), r"formation must be one of"),
    (dict(formation=[[1 + 1j, 0]] + FOUR[1:]), r"formation must be one of"),
    (dict(formation=np.array(FOUR) + 0j), r"formation must be one of"),
    (dict(formation=[[True, False]] + FOUR[1:]), r"formation must be one of"),
    (dict(formation=np.ones((4, 2), bool)), r"formation must be one of"),
    (dict(formation=3), r"formation must be one of"),
    (dict(formation=None), r"formation must be one of"),
    (dict(formation=[[math.nan, 0.0]] + FOUR[1:]), r"formation must be"),
    (dict(formation=np.array(FOUR)[None]), r"formation: custom slots must have shape \(n_followers, 2\)"),
    (dict(trajectory=["straight"]), r"trajectory must be one of .*, got \['straight'\]"),
    (dict(trajectory=None), r"trajectory must be one of"),
    (dict(slot_assignment=["index"]), r"slot_assignment must be"),
    (dict(spawn_x_range_m=(True, 2)), r"spawn_x_range_m must be a pair"),
    (dict(spawn_x_range_m=None), r"spawn_x_range_m must be a pair"),
    (dict(spawn_x_range_m=5.0), r"spawn_x_range_m must be a pair"),
    (dict(spawn_y_range_m="ab"), r"spawn_y_range_m must be a pair"),
    (dict(spawn_y_range_m=("-4", "4")), r"spawn_y_range_m must be a pair"),
    (dict(spawn_y_range_m=(1 + 0j, 2.0)), r"spawn_y_range_m must be a pair"),
    (dict(spawn_x_range_m=np.array([[-8.0, 0.0]])), r"spawn_x_range_m must be a pair"),
    (dict(clearance_radius_m=2.0, spawn_x_range_m=(-3.0, 0.0), spawn_y_range_m=(-1.0, 1.0), formation=[
        [-5.0, 0.0], [-10.0, 0.0], [-15.0, 0.0], [-20.0, 0.0]]), r"spawn region .* 2 \* clearance_radius_m"),
] + [(dict(**{name: 1e308}), rf"{name} must be >= 0.0 and <= 1000000.0, got 1e\+308")
     for name in ("reward_progress", "reward_proximity", "reward_formation_per_m", "reward_heading_per_rad",
                  "reward_clearance", "reward_collision", "reward_effort", "reward_smoothness", "reward_in_formation")])
def test_out_of_range_config_is_refused_naming_the_field_and_its_range(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CascadeFormationConfig(**kwargs)


def test_the_default_and_every_named_formation_and_trajectory_up_to_16_followers_are_accepted():
    assert CascadeFormationConfig() == CascadeFormationConfig(max_steps=1200)
    for trajectory in TRAJECTORIES:
        for formation in FORMATIONS:
            for n in ([4] if formation == "paper" else range(1, 17)):
                CascadeFormationConfig(n_followers=n, formation=formation, trajectory=trajectory)


def test_values_at_the_bounds_are_accepted_and_numpy_numbers_are_kept_as_python_numbers():
    cfg = CascadeFormationConfig(
        dt_s=1e-4, max_steps=np.int64(10**6), v_max_m_s=np.float64(1e3), leader_speed_m_s=1e-3,
        omega_max_rad_s=1e3, reward_progress=np.float32(1e6), spawn_x_range_m=(np.float32(-8.0), np.float32(0.0)),
        spawn_y_range_m=(np.int64(-4), 4), observe_plan=np.bool_(True), obs_fine_scale_m=1e-6, render_px_per_m=1e4)
    assert type(CascadeFormationConfig(dt_s=np.float32(0.05)).dt_s) is float
    assert type(cfg.max_steps) is int and type(cfg.v_max_m_s) is float and type(cfg.reward_progress) is float
    assert cfg.spawn_x_range_m == (-8.0, 0.0) and type(cfg.spawn_y_range_m[0]) is float
    assert cfg.observe_plan is True
    custom = CascadeFormationConfig(formation=np.array(FOUR, dtype=np.float32))
    assert custom.formation == tuple(map(tuple, FOUR))
    assert CascadeFormationConfig(formation=[np.array(p) for p in FOUR]).formation == custom.formation
    # The named formations take any spacing above two clearance radii (their slots are one spacing apart).
    CascadeFormationConfig(slot_spacing_m=0.61)
    CascadeFormationConfig(formation=[[-1e6, 0.0], [-1.0, -1.0], [-2.0, 1.0], [-2.0, -1.0]])


# -- the leader's table ---------------------------------------------------------------------------
def _stepped_leader(plan: LeaderPlan, n_steps: int) -> np.ndarray:
    """The poses by stepping the arc once per command (the table's construction before it was vectorized)."""
    x, y, theta = (float(v) for v in plan.pose[0])
    dt = plan.dt_s
    out = np.empty((n_steps + 1, 3))
    out[0] = x, y, theta
    for k, (v, w) in enumerate(plan.command[:n_steps].tolist()):
        half = 0.5 * w * dt
        sinc = math.sin(half) / half if half != 0.0 else 1.0
        chord = v * dt * sinc
        x += chord * math.cos(theta + half)
        y += chord * math.sin(theta + half)
        theta += w * dt
        theta -= 2.0 * math.pi * round(theta / (2.0 * math.pi))
        out[k + 1] = x, y, theta
    return out


@pytest.mark.parametrize("trajectory", sorted(TRAJECTORIES))
def test_the_vectorized_leader_table_is_the_stepped_arc_to_rounding(trajectory):
    n = 100_000
    plan = LeaderPlan(make_trajectory(trajectory, 0.4), 0.05, n)
    stepped = _stepped_leader(plan, n)
    assert np.abs(plan.pose[: n + 1, :2] - stepped[:, :2]).max() < 1e-9
    heading = plan.pose[: n + 1, 2] - stepped[:, 2]
    assert np.abs(np.arctan2(np.sin(heading), np.cos(heading))).max() < 1e-9
    assert np.all(np.abs(plan.pose[:, 2]) <= np.pi)
    np.testing.assert_array_equal(plan.heading_cos, np.cos(plan.pose[:, 2]))


@pytest.mark.parametrize("trajectory", ["circle", "figure_eight"])
def test_the_leader_table_does_not_depend_on_how_it_grew(trajectory):
    whole = LeaderPlan(make_trajectory(trajectory, 0.4), 0.05, 3000)
    pieces = LeaderPlan(make_trajectory(trajectory, 0.4), 0.05, 37)
    for step in (100, 255, 256, 1000, 3001):
        pieces.ensure(step)
    np.testing.assert_array_equal(pieces.pose[: len(whole.pose)], whole.pose)
    np.testing.assert_array_equal(pieces.command[: len(whole.command)], whole.command)
    # Look-ups past the table without growing it: the same poses and commands.
    ahead = LeaderPlan(make_trajectory(trajectory, 0.4), 0.05, 37)
    steps = np.array([[3000, 5], [40, 2999]])
    pose, command = ahead.at(steps, grow=False)
    assert len(ahead.command) == 38
    np.testing.assert_array_equal(pose, whole.pose[steps])
    np.testing.assert_array_equal(command, whole.command[steps])
    np.testing.assert_array_equal(ahead.at(np.array([1500, 3]), grow=False)[0], whole.pose[[1500, 3]])
    np.testing.assert_array_equal(ahead.at(steps)[0], whole.pose[steps])  # grown this time
    assert len(ahead.command) > 3000


def test_leader_tables_of_long_episodes_are_built():
    cfg = CascadeFormationConfig(max_steps=10**6, trajectory="circle")
    scenario = Scenario(cfg)
    assert len(scenario.leader.command) == 10**6 + 1
    assert np.all(np.isfinite(scenario.leader.pose))


def test_leader_plan_and_trajectories_refuse_bad_arguments():
    with pytest.raises(ValueError, match="n_steps must be an integer >= 0"):
        LeaderPlan(Straight(0.4), 0.05, -1)
    with pytest.raises(ValueError, match="n_steps must be an integer >= 0"):
        LeaderPlan(Straight(0.4), 0.05, 2.5)
    with pytest.raises(ValueError, match="dt_s must be a finite number > 0"):
        LeaderPlan(Straight(0.4), math.inf, 10)
    with pytest.raises(TypeError, match="trajectory must be a LeaderTrajectory"):
        LeaderPlan("straight", 0.05, 10)
    for bad in (True, "0.4", None, 1j):
        with pytest.raises(ValueError, match="leader_speed_m_s must be a finite number > 0"):
            Straight(bad)


# -- the P.O.P plan ----------------------------------------------------------------------------------
def test_far_plan_look_ups_leave_the_tables_within_the_bound(monkeypatch):
    cfg = CascadeFormationConfig(trajectory="circle", max_steps=40, spawn_x_range_m=(-800.0, 0.0),
                                 spawn_y_range_m=(-400.0, 400.0))
    poses = Scenario(cfg).sample_initial_poses(np.random.default_rng(0), 3)
    slot_of = np.tile(np.arange(4), (3, 1))
    grown = Scenario(cfg)
    expected = PopPlan(grown)(poses, slot_of)
    assert len(grown.leader.command) > cfg.max_steps + 1  # the plan looked past the episode
    monkeypatch.setattr(planning, "SLOT_STEPS_MAX", 4 * (cfg.max_steps + 1))
    kept = Scenario(cfg)
    np.testing.assert_array_equal(PopPlan(kept)(poses, slot_of), expected)
    assert len(kept.leader.command) == cfg.max_steps + 1


def test_plan_step_index_never_wraps_to_int_min():
    cfg = CascadeFormationConfig(omega_max_rad_s=1e-3, v_max_m_s=1e-3, leader_speed_m_s=1e-3, max_steps=20,
                                 spawn_x_range_m=(-1e6, 0.0), spawn_y_range_m=(-1e6, 1e6))
    scenario = Scenario(cfg)
    poses = scenario.sample_initial_poses(np.random.default_rng(1), 2)
    spots = PopPlan(scenario)(poses, np.tile(np.arange(4), (2, 1)))
    assert np.all(np.isfinite(spots))
    with pytest.raises(ValueError, match="not finite"):
        planning.plan_pops(scenario, np.full_like(poses, np.nan), np.tile(np.arange(4), (2, 1)), 0.7, 1.0, 1.0)


def test_pop_plan_arguments_are_refused_by_name():
    scenario = Scenario(CascadeFormationConfig())
    for kwargs, name in ((dict(speed_m_s=True), "pop_speed_m_s"), (dict(speed_m_s="fast"), "pop_speed_m_s"),
                         (dict(speed_m_s=2.0), "pop_speed_m_s"), (dict(back_off_m=math.nan), "pop_back_off_m"),
                         (dict(back_off_m=1e300), "pop_back_off_m"), (dict(lateral_margin_m="1"), "pop_lateral")):
        with pytest.raises(ValueError, match=name):
            PopPlan(scenario, **kwargs)


# -- the holdability check -----------------------------------------------------------------------------
@pytest.mark.parametrize("trajectory, v_max_m_s, omega_max_rad_s", [
    ("circle", 1.0, 2.0), ("circle", 0.3, 2.0), ("circle", 1.0, 0.02), ("figure_eight", 0.45, 2.0),
    ("lane_change", 1.0, 2.0), ("straight", 1.0, 2.0),
])
def test_the_holdability_check_in_chunks_of_slots_finds_what_the_whole_table_finds(trajectory, v_max_m_s,
                                                                                   omega_max_rad_s, monkeypatch):
    slots = np.array([[-(i // 4 + 1) * 2.0, (i % 4 - 1.5) * 13.0] for i in range(10)])
    t = np.arange(2001) * 0.05
    v, w = (np.broadcast_to(a, t.shape) for a in make_trajectory(trajectory, 0.4).velocity(t))
    whole = slot_feasibility_error(slots, v, w, 0.05, v_max_m_s, omega_max_rad_s)
    assert (whole is not None) == (trajectory in ("circle", "figure_eight"))
    monkeypatch.setattr(slot_reference, "_CHECK_ENTRIES", 3 * len(t))  # three slots at a time
    assert slot_feasibility_error(slots, v, w, 0.05, v_max_m_s, omega_max_rad_s) == whole


def test_n_followers_times_max_steps_is_bounded_before_any_table_is_built(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("the feasibility check ran")

    monkeypatch.setattr(config_module, "slot_feasibility_error", fail)
    with pytest.raises(ValueError, match=r"n_followers \* max_steps"):
        CascadeFormationConfig(n_followers=1000, formation="line", spawn_x_range_m=(-400.0, 0.0),
                               spawn_y_range_m=(-200.0, 200.0))


# -- initial poses and generators -----------------------------------------------------------------------
@pytest.mark.parametrize("poses, match", [
    ([[-1e300, 0.0, 0.0]] + [[-2.0, -1.0, 0.0], [-4.0, 1.0, 0.0], [-4.0, -1.0, 0.0]],
     r"initial_poses: initial positions must be within \[-1e\+06, 1e\+06\] m"),
    ([[-2.0, 2e6, 0.0]] + [[-2.0, -1.0, 0.0], [-4.0, 1.0, 0.0], [-4.0, -1.0, 0.0]], r"initial_poses: .*within"),
    ([["a", "b", "c"]] * 4, r"initial_poses: initial poses must be an array of real numbers"),
    (np.ones((4, 3), bool), r"initial_poses: .*real numbers"),
    (np.ones((4, 3)) + 1j, r"initial_poses: .*real numbers"),
    ([[0, 0, 0], [1, 2]], r"initial_poses: .*real numbers"),
    ([[None, 0, 0]] * 4, r"initial_poses: .*real numbers"),
    (np.zeros(3), r"initial_poses: initial poses must have shape \(batch, 4, 3\)"),
    ([[math.nan, 0, 0]] * 4, r"initial_poses: initial poses must be finite"),
    ([[-2.0, 0.0, 0.0]] * 4, r"initial_poses: initial poses overlap"),
])
def test_initial_poses_are_refused_naming_initial_poses(poses, match):
    with pytest.raises(ValueError, match=match):
        Scenario(CascadeFormationConfig()).check_initial_poses(poses)


def test_initial_poses_within_the_bounds_are_taken_as_float64():
    scenario = Scenario(CascadeFormationConfig())
    poses = [[-1e6, 1e6, 1e300], [-2, -1, 0], [-4, 1, 0], [-4, -1, 0]]
    out = scenario.check_initial_poses(poses)
    assert out.shape == (1, 4, 3) and out.dtype == np.float64


def test_sample_initial_poses_refuses_a_seed_for_a_generator():
    scenario = Scenario(CascadeFormationConfig())
    for rng in (0, -1, "0", [0, 1], None):
        with pytest.raises(TypeError, match="rng must be a numpy Generator or a sequence of them"):
            scenario.sample_initial_poses(rng, 2)
    for batch_size in (-1, 2.5, True):
        with pytest.raises(ValueError, match="batch_size must be None or an integer >= 0"):
            scenario.sample_initial_poses(np.random.default_rng(0), batch_size)
    assert scenario.sample_initial_poses(np.random.default_rng(0), np.int64(2)).shape == (2, 4, 3)


# -- the carried headings ---------------------------------------------------------------------------
def _fleet(dtype: str, batch: int = 3, n_followers: int = 2) -> Fleet:
    cfg = CascadeFormationConfig(n_followers=n_followers, formation="line", dtype=dtype, max_steps=100)
    scenario = Scenario(cfg)
    fleet = Fleet(scenario, batch)
    fleet.reset(scenario.sample_initial_poses(np.random.default_rng(0), batch))
    return fleet


def test_float64_headings_are_carried_by_rotation_alone():
    fleet = _fleet("float64")
    cfg = fleet.scenario.config
    f = slice(1, None)
    x, y, theta = (a[f].copy() for a in fleet.pose_rb)
    c, s = fleet.cos_rb[f].copy(), fleet.sin_rb[f].copy()
    rng = np.random.default_rng(7)
    for _ in range(500):
        command = rng.uniform(-1.5, 1.5, (3, 2, 2)) * np.array([cfg.v_max_m_s, cfg.omega_max_rad_s])
        fleet.step(command)
        v = np.clip(command[..., 0].T, -cfg.v_max_m_s, cfg.v_max_m_s)
        w = np.clip(command[..., 1].T, -cfg.omega_max_rad_s, cfg.omega_max_rad_s)
        x, y, theta, c, s = unicycle_arc(x, y, theta, v, w, cfg.dt_s, c, s)
    for got, want in zip((*fleet.pose_rb[:, f], fleet.cos_rb[f], fleet.sin_rb[f]), (x, y, theta, c, s)):
        np.testing.assert_array_equal(got, want)
    assert not np.array_equal(fleet.cos_rb[f], np.cos(fleet.pose_rb[2, f]))  # carried, not taken again


def test_float32_headings_are_taken_again_from_the_heading_on_each_envs_own_count():
    fleet = _fleet("float32")
    rng = np.random.default_rng(3)
    for k in range(1, RESYNC_HEADING_STEPS + 1):
        if k == 10:
            fleet.step_count[1] += 5  # env 1's count runs ahead of the others'
        fleet.step(rng.uniform(-1, 1, (3, 2, 2)).astype(np.float32))
        due = fleet.step_count % RESYNC_HEADING_STEPS == 0
        theta = fleet.pose_rb[2, 1:]
        for e in np.flatnonzero(due):
            np.testing.assert_array_equal(fleet.cos_rb[1:, e], np.cos(theta[:, e]))
            np.testing.assert_array_equal(fleet.sin_rb[1:, e], np.sin(theta[:, e]))


@pytest.mark.slow
def test_float32_carried_headings_stay_on_the_unit_circle_over_100000_steps():
    fleet = _fleet("float32", batch=1, n_followers=1)
    commands = np.random.default_rng(1).uniform(-1, 1, (997, 1, 1, 2)).astype(np.float32) * np.float32([1, 2])
    worst = 0.0
    for k in range(100_000):
        fleet.step(commands[k % 997])
        if k % 1000 == 999 or k % 64 == 62:
            norm = np.hypot(fleet.cos_rb.astype(np.float64), fleet.sin_rb.astype(np.float64))
            worst = max(worst, float(np.abs(norm - 1.0).max()))
    assert worst < 1e-5
