"""The slot as a moving reference robot, exact formation on curves, liveness, the episode budget."""

from __future__ import annotations

import numpy as np
import pytest

from baselines import make_strategy
from baselines.policies import StrategyPolicy
from cascade_env import CascadeFormationConfig
from cascade_env.core.fleet import Scenario
from cascade_env.core.kinematics import compose, wrap_angle
from cascade_env.core.modes import AVOIDANCE_MODES, Mode, is_avoiding
from cascade_env.core.slot_reference import slot_motion
from cascade_env.core.task import FormationTask
from training.evaluation import evaluate_strategy_batched


class _Env:
    def __init__(self, task):
        self.task = task


def _run_expert(config: CascadeFormationConfig, seeds: list[int], **strategy_kwargs) -> FormationTask:
    task = FormationTask(config, len(seeds))
    task.reset(seeds=seeds)
    expert = StrategyPolicy(_Env(task), "cascade", **strategy_kwargs)
    for _ in range(config.max_steps):
        task.step(expert.actions())
    return task


def test_straight_path_reference_heading_is_the_leaders_exactly():
    scenario = Scenario(CascadeFormationConfig(n_followers=6, formation="wedge", trajectory="straight"))
    reference = scenario.slot_reference
    assert not reference.curved
    assert np.all(reference.alpha_rad == 0.0)
    np.testing.assert_array_equal(reference.speed_m_s, 0.4)
    np.testing.assert_array_equal(reference.turn_rate_rad_s, 0.0)
    # So the VR offsets are the paper's: (l, r) = minus the slot offset from the anchor.
    np.testing.assert_array_equal(scenario.leader_vr_offset, -scenario.slots)
    np.testing.assert_array_equal(scenario.platoon_vr_offset, -scenario.anchor_offset)


@pytest.mark.parametrize("trajectory", ["circle", "figure_eight", "lane_change"])
def test_slot_reference_is_the_motion_of_the_slot_point(trajectory):
    """Heading and speed of the reference equal the direction and length of the slot point's velocity."""
    config = CascadeFormationConfig(n_followers=4, formation="wedge", trajectory=trajectory)
    scenario = Scenario(config)
    leader = scenario.leader
    steps = np.arange(0, config.max_steps - 1, 37)
    here = compose(leader.pose[steps][:, None], scenario.slots[None])
    there = compose(leader.pose[steps + 1][:, None], scenario.slots[None])
    chord = (there - here) / config.dt_s  # (steps, S, 2): the slot's mean velocity over the step
    reference = scenario.slot_reference
    heading = leader.pose[steps][:, None, 2] + reference.alpha_rad[:, steps].T
    # Over one step of an arc of turn omega dt the chord is rotated by half the turn.
    half = 0.5 * leader.command[steps][:, None, 1] * config.dt_s
    np.testing.assert_allclose(wrap_angle(np.arctan2(chord[..., 1], chord[..., 0]) - heading - half), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.hypot(chord[..., 0], chord[..., 1]), reference.speed_m_s[:, steps].T, rtol=1e-6)


def test_slot_motion_on_a_circle_turns_at_the_leaders_rate():
    alpha, speed, turn = slot_motion(np.full(5, 0.4), np.full(5, 0.05), np.array([[-1.0, 2.0]]), 0.05)
    np.testing.assert_allclose(turn, 0.05)
    np.testing.assert_allclose(speed, np.hypot(0.4 - 0.05 * 2.0, -0.05))
    np.testing.assert_allclose(alpha, np.arctan2(-0.05, 0.4 - 0.1))


@pytest.mark.parametrize("trajectory", ["circle", "figure_eight"])
def test_expert_holds_the_formation_exactly_on_curves(trajectory):
    config = CascadeFormationConfig(n_followers=4, formation="grid", trajectory=trajectory)
    task = _run_expert(config, [777, 778, 779])
    assert not task.collided.any()
    assert task.pos_err_m.max() < 0.01, task.pos_err_m
    assert task.head_err_rad.max() < np.radians(1.0), np.degrees(task.head_err_rad)


def test_heading_error_is_measured_against_the_slot_reference():
    config = CascadeFormationConfig(n_followers=2, formation="line", trajectory="circle")
    task = FormationTask(config, 1)
    task.reset(seeds=[0])
    fleet = task.fleet
    # Put every follower on its slot, at the slot reference's heading.
    reference = task.scenario.slot_reference
    leader = fleet.leader_pose[0]
    slot = fleet.slot_of[0]
    pose = np.empty((2, 3))
    pose[:, :2] = compose(leader[None], task.scenario.slots[slot])
    pose[:, 2] = leader[2] + reference.alpha_rad[slot, 0]
    task.reset(initial_poses=pose[None])
    np.testing.assert_allclose(task.head_err_rad, 0.0, atol=1e-12)
    assert task.in_formation.all()
    # The leader's heading is off by alpha there, which is not zero on the circle.
    assert np.all(np.abs(reference.alpha_rad[slot, 0]) > 1e-3)


def test_unholdable_slot_is_refused_naming_formation_trajectory_and_limit():
    with pytest.raises(ValueError, match=r"formation 'echelon'.*trajectory 'circle'.*above v_max_m_s = 1 m/s"):
        CascadeFormationConfig(n_followers=16, formation="echelon", trajectory="circle", slot_spacing_m=2.0)
    with pytest.raises(ValueError, match=r"custom slots.*trajectory 'circle'.*above omega_max_rad_s"):
        CascadeFormationConfig(n_followers=1, formation=[(-1.0, 0.0)], trajectory="circle", omega_max_rad_s=0.03)
    # The same slots on a straight path are fine.
    CascadeFormationConfig(n_followers=16, formation="echelon", trajectory="straight", slot_spacing_m=2.0)


@pytest.mark.parametrize("seed", [778, 781, 782])
def test_deadlock_seeds_reach_the_formation(seed):
    """Column N = 8: three followers used to sit in l-phi while the members behind them waited."""
    config = CascadeFormationConfig(n_followers=8, formation="column")
    task = _run_expert(config, [seed])
    assert not task.collided.any()
    assert task.formed_since[0] >= 0, task.pos_err_m


@pytest.mark.slow
def test_a_follower_boxed_in_among_held_slots_squeezes_through_to_its_own():
    """Diamond N = 16: a late follower sits between rows of robots that hold their slots, every
    gap narrower than twice the avoidance separation. Without the squeeze it stays there to the
    end; with it, it slips through a gap (holding the squeezed separation, no collision). On v0's
    assignment, whose platoon order boxes this follower in (v1's least-squares order does not)."""
    config = CascadeFormationConfig(n_followers=16, formation="diamond", slot_assignment="optimal")
    seeds = [790]
    boxed = _run_expert(config, seeds, squeeze_after_s=None)
    assert (boxed.formed_since < 0).all()
    assert (boxed.pos_err_m > 1.0).any(axis=1).all()
    squeezed = _run_expert(config, seeds)
    assert not squeezed.collided.any()
    assert (squeezed.formed_since >= 0).all(), squeezed.pos_err_m


@pytest.mark.slow
def test_a_follower_far_behind_a_wide_slot_approaches_it_with_a_short_lever():
    """Line N = 16 on the circle: a follower behind the line, its slot's VR lever 3-7.5 m to the
    side, was driven backwards by the VR law whenever it faced away, then back into its
    neighbour's clearance, until the episode ended. With the short-lever approach it arrives."""
    config = CascadeFormationConfig(n_followers=16, formation="line", trajectory="circle")
    seeds = [799, 807, 817]
    paper_lever = _run_expert(config, seeds, approach_radius_m=None)
    assert (paper_lever.formed_since < 0).all()
    approached = _run_expert(config, seeds)
    assert not approached.collided.any()
    assert (approached.formed_since >= 0).all(), approached.pos_err_m


def test_approach_settings_are_checked():
    config = CascadeFormationConfig(n_followers=4)
    with pytest.raises(ValueError, match="approach_radius_m must be > 0 or None"):
        make_strategy("cascade", config, approach_radius_m=0.0)
    with pytest.raises(ValueError, match="approach_lever_m must be > 0"):
        make_strategy("cascade", config, approach_lever_m=-0.1)
    assert make_strategy("hybrid", config).approach_radius_m is None  # the paper's hybrid keeps its lever


@pytest.mark.slow
@pytest.mark.parametrize(("formation", "trajectory", "seed"), [("column", "lane_change", 784),
                                                               ("diamond", "straight", 812)])
def test_a_knot_unwinds_from_the_inside_out(formation, trajectory, seed):
    """N = 16: a yielder wedged among four robots at the brake's floor cannot back out, and the
    sub-leader it blocks waited 40 s (lane change) or for ever (diamond). A wedged yielder asks
    the robot that holds its way out to yield in turn, and the knot comes apart in time."""
    config = CascadeFormationConfig(n_followers=16, formation=formation, trajectory=trajectory)
    task = _run_expert(config, [seed])
    assert not task.collided.any()
    assert task.formed_since[0] >= 0, task.pos_err_m


def test_squeeze_settings_are_checked():
    config = CascadeFormationConfig(n_followers=4)
    with pytest.raises(ValueError, match="squeeze_after_s"):
        make_strategy("cascade", config, squeeze_after_s=-1.0)
    with pytest.raises(ValueError, match="squeeze_ramp_s"):
        make_strategy("cascade", config, squeeze_ramp_s=0.0)
    with pytest.raises(ValueError, match=r"squeeze_separation_m must be in \(2 body_radius_m"):
        make_strategy("cascade", config, squeeze_separation_m=0.2)
    with pytest.raises(ValueError, match="squeeze_separation_m"):
        make_strategy("cascade", config, squeeze_separation_m=0.6)
    assert make_strategy("hybrid", config).squeeze_after_steps is None  # the paper's hybrid never squeezes


def test_yielding_is_an_avoidance_mode_in_the_core():
    assert Mode.YIELD in AVOIDANCE_MODES
    assert is_avoiding(np.array([Mode.L_PHI, Mode.L_L, Mode.YIELD])).all()
    assert not is_avoiding(np.array([-1, Mode.TURN_TO_POP, Mode.FOLLOW_LEADER])).any()


def test_episode_budget_rule():
    assert CascadeFormationConfig().max_steps == 1200  # the default task keeps its 60 s
    assert CascadeFormationConfig(n_followers=12).max_steps == 2000
    assert CascadeFormationConfig(n_followers=16, dt_s=0.1).max_steps == 1200
    # replace() applies the rule again; an explicit max_steps stays as given.
    assert CascadeFormationConfig().replace(n_followers=8).max_steps == 1600
    assert CascadeFormationConfig(max_steps=300).replace(n_followers=8).max_steps == 300


def test_task_owns_the_plan_and_the_expert_follows_it():
    config = CascadeFormationConfig(n_followers=5, formation="wedge")
    task = FormationTask(config, 3)
    task.reset(seeds=[1, 2, 3])
    assert not task.plans_pops  # nobody reads the plan: no planning at reset
    expert = StrategyPolicy(_Env(task), "cascade")
    assert not task.plans_pops  # the plan is handed to the expert (task.plan()), not planned into the task
    plan = task.plan()
    assert np.all(plan != 0.0)
    expert.actions()
    np.testing.assert_array_equal(expert.strategy.pop_xy, plan)
    np.testing.assert_array_equal(task.pop_xy, 0.0)  # the expert does not write into the task
    # Later episodes: the task hands the new plan over, the expert follows.
    task.reset(seeds=[4, 5, 6])
    assert not np.array_equal(task.plan(), plan)
    expert.actions()
    np.testing.assert_array_equal(expert.strategy.pop_xy, task.plan())
    # The observed plan is the same plan.
    observed = FormationTask(config.replace(observe_plan=True), 3)
    observed.reset(seeds=[4, 5, 6])
    np.testing.assert_array_equal(observed.pop_xy, task.plan())
    # A strategy with its own P.O.P settings plans its own.
    own = StrategyPolicy(_Env(task), "cascade", pop_back_off_m=2.5)
    own.actions()
    assert not np.array_equal(own.strategy.pop_xy, task.pop_xy)


def test_cascade_phases_dispatch_one_method_each():
    strategy = make_strategy("cascade", CascadeFormationConfig())
    assert set(strategy._laws) == {Mode.TURN_TO_POP, Mode.GO_TO_POP, Mode.FOLLOW_PREDECESSOR, Mode.FOLLOW_LEADER}


@pytest.mark.parametrize("policy", ["hybrid", "vr"])
def test_other_strategies_hold_slots_exactly_on_a_circle_once_formed(policy):
    """The slot-reference law is the base's: VR-only from a formed start stays formed on a curve."""
    config = CascadeFormationConfig(n_followers=3, formation="wedge", trajectory="circle")
    scenario = Scenario(config)
    leader = scenario.leader.pose[0]
    pose = np.empty((3, 3))
    pose[:, :2] = compose(leader[None], scenario.slots)
    pose[:, 2] = leader[2] + scenario.slot_reference.alpha_rad[:, 0]
    task = FormationTask(config, 1)
    task.reset(initial_poses=pose[None])
    strategy = StrategyPolicy(_Env(task), policy)
    for _ in range(config.max_steps):
        task.step(strategy.actions())
    assert task.pos_err_m.max() < 1e-3 and task.head_err_rad.max() < np.radians(0.1)


def test_expert_on_a_held_out_curved_cell_never_collides():
    config = CascadeFormationConfig(n_followers=6, formation="diamond", trajectory="figure_eight")
    result = evaluate_strategy_batched(config, "expert", episodes=8, seed=777)
    assert result["summary"]["collision_rate"] == 0.0
    assert result["summary"]["success_rate"] >= 0.75


@pytest.mark.parametrize(("formation", "n_followers", "trajectory", "episodes", "seed"), [
    ("grid", 4, "straight", 16, 50000), ("column", 4, "straight", 16, 50000),
    # Where a follower ranked by index alone waited for ever behind a predecessor that gave way
    # to it (6 of these 20 episodes): the expert ranks each platoon's front first (Fleet.priority).
    ("column", 16, "circle", 20, 777),
])
def test_expert_forms_under_the_least_squares_assignment_without_colliding(formation, n_followers, trajectory,
                                                                           episodes, seed):
    """Each platoon in the order the least-squares assignment gives, not by index: the expert still forms."""
    config = CascadeFormationConfig(formation=formation, n_followers=n_followers, trajectory=trajectory,
                                    slot_assignment="least_squares")
    result = evaluate_strategy_batched(config, "expert", episodes=episodes, seed=seed)
    assert result["summary"]["collision_rate"] == 0.0
    assert result["summary"]["success_rate"] == 1.0


def test_platoons_on_the_leaders_track_organize_off_it():
    """A column's P.O.P spots lie to the leader's right, not on its track, where the leader would drive through."""
    config = CascadeFormationConfig(n_followers=8, formation="column")
    task = FormationTask(config.replace(observe_plan=True), 16)
    task.reset(seeds=list(range(16)))
    start = task.scenario.leader.pose[0]
    lateral = -np.sin(start[2]) * (task.pop_xy[..., 0] - start[0]) + np.cos(start[2]) * (task.pop_xy[..., 1] - start[1])
    assert np.all(lateral < -0.5 * config.slot_spacing_m)


def test_a_follower_the_leader_drives_at_gets_out_of_its_way():
    config = CascadeFormationConfig(n_followers=1, formation="column", terminate_on_collision=False)
    task = FormationTask(config, 1)
    task.reset(initial_poses=np.array([[[0.45, 0.05, np.pi / 2]]]))  # just ahead of the leader, across its path
    expert = StrategyPolicy(_Env(task), "cascade")
    modes = []
    for _ in range(60):
        task.step(expert.actions())
        modes.append(int(expert.mode[0, 0]))
    assert Mode.YIELD in modes
    assert not task.collided.any()


def test_a_follower_facing_away_from_its_slot_reference_turns_round_first():
    config = CascadeFormationConfig(n_followers=1, formation="column")
    task = FormationTask(config, 1)
    # Ahead of its VR target (the leader, for the first slot of a column), facing back:
    # VR tracking's reversed equilibrium.
    task.reset(initial_poses=np.array([[[0.8, 0.8, np.pi - 0.3]]]))
    strategy = make_strategy("cascade", config)
    strategy.reset(task.fleet)
    strategy.phase[:] = Mode.FOLLOW_LEADER
    v, w = strategy.act(task.fleet)[0, 0]
    assert v == 0.0 and w == -config.omega_max_rad_s  # the short way round to heading 0
    hybrid = make_strategy("hybrid", config)  # the paper's hybrid keeps plain VR tracking
    hybrid.reset(task.fleet)
    assert hybrid.act(task.fleet)[0, 0, 0] != 0.0
    # Behind its target (as from its P.O.P), facing back: left to the VR law.
    task.reset(initial_poses=np.array([[[-1.5, 0.3, np.pi - 0.3]]]))
    strategy.reset(task.fleet)
    strategy.phase[:] = Mode.FOLLOW_LEADER
    assert strategy.act(task.fleet)[0, 0, 0] != 0.0
