"""The strategies on the paper's scenario and on random initial distributions."""

import numpy as np
import pytest

from baselines import AVOIDANCE_MODES, Mode, make_strategy
from cascade_env.core import CascadeFormationConfig, Scenario, episode_metrics, simulate, summarize
from cascade_env.core.metrics import formation_errors
from cascade_env.core.scenarios import paper_config, paper_initial_poses
from training.reproduce import run_method


@pytest.fixture(scope="module")
def paper_runs():
    cfg = paper_config()
    pose = paper_initial_poses(Scenario(cfg))
    return {m: run_method(m, cfg, pose) for m in ("vr", "hybrid", "cascade")}


def test_paper_scenario_cascade_is_collision_free_and_reaches_the_formation(paper_runs):
    rec = paper_runs["cascade"]
    m = episode_metrics(rec)
    assert not m["collision"][0]
    pos_err, head_err = formation_errors(rec)
    assert np.all(pos_err[-1] < 0.05) and np.all(head_err[-1] < np.radians(5))
    assert np.isfinite(m["time_to_formation_s"][0])


def test_paper_scenario_cascade_switches_less_than_hybrid_and_vr_collides(paper_runs):
    cascade = episode_metrics(paper_runs["cascade"])
    hybrid = episode_metrics(paper_runs["hybrid"])
    vr = episode_metrics(paper_runs["vr"])
    assert hybrid["avoidance_switches"][0] >= 3  # the paper's Fig. 1: several conflicts
    assert cascade["avoidance_switches"][0] < hybrid["avoidance_switches"][0]
    assert vr["collision"][0]
    assert cascade["control_total_variation"][0] < hybrid["control_total_variation"][0]


def test_paper_scenario_cascade_goes_through_the_papers_phases(paper_runs):
    rec = paper_runs["cascade"]
    seen = set(np.unique(rec.mode[:, 0]).tolist())
    assert {Mode.TURN_TO_POP, Mode.GO_TO_POP, Mode.FOLLOW_PREDECESSOR, Mode.FOLLOW_LEADER} <= seen
    # Platoons as in the paper's Fig. 5: F1 & F3 and F2 & F4, F1 and F2 their sub-leaders.
    slot_of = rec.slot_of[0]
    platoons = rec.config.slots[slot_of][:, 1]
    assert platoons[0] == platoons[2] and platoons[1] == platoons[3] and platoons[0] != platoons[1]
    assert rec.config.slots[slot_of[0], 0] > rec.config.slots[slot_of[2], 0]  # F1 in front of F3
    first_mode = rec.mode[0, 0]
    assert np.all(first_mode == Mode.TURN_TO_POP)
    # Sub-leaders end following the leader, members their sub-leader.
    assert rec.mode[-1, 0, 0] == Mode.FOLLOW_LEADER and rec.mode[-1, 0, 2] == Mode.FOLLOW_PREDECESSOR


def test_random_distributions_n4_cascade_safer_and_smoother_than_hybrid():
    cfg = paper_config()
    pose = Scenario(cfg).sample_initial_poses(np.random.default_rng(123), 48)
    cascade = summarize(episode_metrics(run_method("cascade", cfg, pose)))
    hybrid = summarize(episode_metrics(run_method("hybrid", cfg, pose)))
    assert cascade["collision_rate"] <= hybrid["collision_rate"]
    assert cascade["mean_avoidance_switches"] < hybrid["mean_avoidance_switches"]
    assert cascade["formation_rate"] >= 0.95


@pytest.mark.parametrize("n", [8, 12])
def test_wedge_of_8_and_12_is_collision_free(n):
    cfg = CascadeFormationConfig(n_followers=n, formation="wedge", max_steps=1000)
    pose = Scenario(cfg).sample_initial_poses(np.random.default_rng(n), 12)
    m = episode_metrics(simulate(cfg, make_strategy("cascade", cfg), pose))
    assert not m["collision"].any()


def test_batched_run_equals_runs_one_by_one():
    cfg = paper_config(max_steps=300)
    pose = Scenario(cfg).sample_initial_poses(np.random.default_rng(5), 4)
    batched = simulate(cfg, make_strategy("cascade", cfg), pose)
    for b in range(4):
        alone = simulate(cfg, make_strategy("cascade", cfg), pose[b:b + 1])
        np.testing.assert_allclose(alone.pose[:, 0], batched.pose[:, b], atol=1e-12)
        np.testing.assert_array_equal(alone.mode[:, 0], batched.mode[:, b])


@pytest.mark.parametrize("method", ["cascade", "hybrid", "vr"])
def test_float32_core_follows_the_float64_run_on_the_paper_scenario(method, paper_runs):
    cfg = paper_config()
    rec = run_method(method, cfg.replace(dtype="float32"), paper_initial_poses(Scenario(cfg)))
    reference = paper_runs[method]
    # Here the same decision at every step and positions within 1e-5 m of float64's over the
    # whole run (README); asserted with room for another machine's float32 rounding to move
    # a decision by a step: nearly every decision the same, the paths within 5 cm.
    assert (rec.mode == reference.mode).mean() > 0.99
    np.testing.assert_allclose(rec.pose[..., :2], reference.pose[..., :2], atol=0.05, rtol=0)
    assert episode_metrics(rec)["collision"][0] == episode_metrics(reference)["collision"][0]
    np.testing.assert_allclose(formation_errors(rec)[0][-1], formation_errors(reference)[0][-1], atol=1e-3)


def test_same_seed_same_run():
    cfg = paper_config(max_steps=200)
    runs = []
    for _ in range(2):
        pose = Scenario(cfg).sample_initial_poses(np.random.default_rng(9), 3)
        runs.append(simulate(cfg, make_strategy("hybrid", cfg), pose))
    np.testing.assert_array_equal(runs[0].pose, runs[1].pose)


@pytest.mark.parametrize("trajectory", ["circle", "lane_change", "figure_eight"])
def test_cascade_follows_every_trajectory_without_collision(trajectory):
    cfg = paper_config(trajectory=trajectory, max_steps=1200)
    pose = Scenario(cfg).sample_initial_poses(np.random.default_rng(2), 8)
    rec = simulate(cfg, make_strategy("cascade", cfg), pose)
    m = episode_metrics(rec)
    assert not m["collision"].any()
    # On curves VR tracking keeps a steady offset (sin e = omega l / v); it stays small.
    assert np.all(m["final_formation_error_m"] < 0.5)


def test_vr_only_never_avoids_and_commands_respect_limits():
    cfg = paper_config(max_steps=200)
    pose = Scenario(cfg).sample_initial_poses(np.random.default_rng(3), 8)
    for name in ("vr", "hybrid", "cascade"):
        rec = simulate(cfg, make_strategy(name, cfg), pose)
        assert np.all(np.abs(rec.command[..., 0]) <= cfg.v_max_m_s + 1e-12)
        assert np.all(np.abs(rec.command[..., 1]) <= cfg.omega_max_rad_s + 1e-12)
        if name == "vr":
            assert not np.isin(rec.mode, AVOIDANCE_MODES).any()


def test_expert_asked_along_another_policys_path_does_not_stay_turning():
    # DAgger asks the expert at states a learner drove to; a learner that drives on
    # instead of turning in place must not leave the expert's phase turning for ever.
    from cascade_env import FormationTask

    cfg = CascadeFormationConfig(max_steps=100)
    task = FormationTask(cfg, 8)
    task.reset(seeds=list(range(8)))
    strategy = make_strategy("cascade", cfg)
    strategy.reset(task.fleet)
    assert (strategy.phase == Mode.TURN_TO_POP).all()
    forward = np.zeros((8, cfg.n_followers, 2))
    forward[..., 0] = 0.5
    for _ in range(10):  # 0.25 m straight ahead, more than turn_drift_m
        strategy.act(task.fleet)
        task.step(forward)
    strategy.act(task.fleet)
    avoiding = np.isin(strategy.mode, AVOIDANCE_MODES)
    assert not ((strategy.phase == Mode.TURN_TO_POP) & ~avoiding).any()
    with pytest.raises(ValueError, match="turn_drift_m"):
        make_strategy("cascade", cfg, turn_drift_m=0.0)


def test_brake_backs_off_inside_its_margin_and_margins_are_validated():
    from cascade_env import FormationTask

    cfg = CascadeFormationConfig()
    task = FormationTask(cfg, 1)
    # Follower 1 stands 0.22 m straight ahead of follower 0, which has the priority
    # (it avoids nobody but the leader) and whose slot lies ahead: only the brake acts.
    start = np.array([[[-4.0, 0.0, 0.0], [-3.78, 0.0, 0.0], [-6.0, 3.0, 0.0], [-6.0, -3.0, 0.0]]])
    task.reset(initial_poses=start)
    strategy = make_strategy("hybrid", cfg)  # brake_margin_m = 0.05: D_min = 0.25 m
    strategy.reset(task.fleet)
    v = strategy.act(task.fleet)[0, 0, 0]
    # Closing speed limited to gain (D - D_min) = 2 (0.22 - 0.25) < 0: it backs off.
    np.testing.assert_allclose(v, 2.0 * (0.22 - 0.25), atol=1e-9)
    assert make_strategy("cascade", cfg).brake_margin_m == 0.15
    with pytest.raises(ValueError, match="brake_margin_m"):
        make_strategy("cascade", cfg, brake_margin_m=0.4)
