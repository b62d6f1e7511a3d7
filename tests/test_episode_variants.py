"""Episodes that re-draw their formation and leader path at every reset, inside one batch.

A config's ``formation_variants`` and ``path_variants`` make one batch hold episodes
of several (formation, path) cells of one team size. Each variant must step exactly
as its own config would, the draw must be seeded, the expert must form in every
variant, and every client-facing piece (infos, reset options, the task mixture, task
sets with ``redraw``) must say which cell an episode was.
"""

import numpy as np
import pytest

from baselines.strategies import make_strategy
from cascade_env import CascadeFormationConfig
from cascade_env.core.config import parse_path_name, path_name
from cascade_env.core.metrics import episode_metrics
from cascade_env.core.recording import simulate
from cascade_env.core.task import FormationTask

PATHS = ("circle", "circle-mirrored", "circle-mirrored-x0.6")
VARIED = CascadeFormationConfig(n_followers=4, formation="grid", trajectory="straight",
                                formation_variants=("wedge", "line"), path_variants=PATHS, observe_plan=True)


def _own_config(config: CascadeFormationConfig, variant: int) -> CascadeFormationConfig:
    formation, (trajectory, mirrored, scale) = config.variant(variant)
    return config.replace(formation=formation, trajectory=trajectory, mirror_trajectory=mirrored,
                          trajectory_scale=scale, formation_variants=(), path_variants=())


def _run_expert(task: FormationTask, steps: int):
    expert = make_strategy("cascade", task.config)
    task.enable_plan()
    expert.reset(task.fleet, pop_xy=task.pop_xy)
    obs, poses = [], []
    for _ in range(steps):
        task.step(expert.act(task.fleet) / task._limit)
        obs.append(task.observe())
        poses.append(task.fleet.pose.copy())
    return np.array(obs), np.array(poses)


def test_variants_enumerate_formations_times_paths_and_name_their_cells():
    assert VARIED.n_variants == 3 * 4
    assert VARIED.variant(0) == ("grid", ("straight", False, 1.0))
    assert VARIED.variant(4 + 3) == ("wedge", ("circle", True, 0.6))
    assert VARIED.variant_name(11) == "N4-line-circle-mirrored-x0.6"
    assert VARIED.formation_slots.shape == (3, 4, 2)
    np.testing.assert_array_equal(VARIED.formation_slots[0], VARIED.slots)
    assert CascadeFormationConfig().n_variants == 1
    for name in ("straight", "circle-mirrored", "figure_eight-x2", "lane_change-mirrored-x0.5"):
        assert path_name(*parse_path_name(name)) == name
    with pytest.raises(ValueError, match="variant must be an integer in \\[0, 11\\]"):
        VARIED.variant(12)


@pytest.mark.parametrize("changes, message", [
    (dict(path_variants="circle"), "path_variants must be a sequence of names"),
    (dict(path_variants=("spiral",)), "path_variants: a path is named"),
    (dict(path_variants=("circle-x0",)), "path_variants: a path is named"),
    (dict(path_variants=("circle-x1e3",)), "the scale in \\[0.01, 100\\]"),
    (dict(path_variants=("circle", "circle-x1")), "'circle-x1' repeats one"),
    (dict(path_variants=("straight-mirrored",)), "'straight-mirrored' repeats one"),
    (dict(formation_variants=("hexagon",)), "formation_variants must name formations"),
    (dict(formation_variants=("grid",)), "'grid' repeats one"),
    (dict(formation_variants=("line",), n_followers=16, path_variants=("circle-x0.3",)),
     "formation 'line' .* cannot be held on trajectory 'circle' at trajectory_scale=0.3"),
    (dict(formation_variants=("wedge", "line", "column"), n_followers=1000, max_steps=4000,
          path_variants=("circle",)), "variants \\* n_followers \\* max_steps must be <= 10000000"),
])
def test_bad_variants_are_refused_naming_the_field(changes, message):
    with pytest.raises(ValueError, match=message):
        CascadeFormationConfig(**changes)


def test_every_variant_of_a_batch_steps_as_its_own_config():
    v = VARIED.n_variants
    task = FormationTask(VARIED, v)
    task.reset(seeds=list(range(v)), variants=np.arange(v))
    np.testing.assert_array_equal(task.fleet.variant, np.arange(v))
    start = task.fleet.follower_pose.copy()
    obs, poses = _run_expert(task, 300)
    for k in range(v):
        own = FormationTask(_own_config(VARIED, k), 1)
        own.reset(initial_poses=start[k:k + 1])
        own_obs, own_poses = _run_expert(own, 300)
        if VARIED.variant(k)[1][0] == "straight":
            # The batch takes the curved branch for its straight fleets too (alpha = 0): rounding only.
            np.testing.assert_allclose(poses[:, k], own_poses[:, 0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(obs[:, k], own_obs[:, 0], rtol=0, atol=1e-5)
        else:
            np.testing.assert_array_equal(poses[:, k], own_poses[:, 0])
            np.testing.assert_array_equal(obs[:, k], own_obs[:, 0])


def test_the_draw_is_seeded_covers_every_variant_and_starts_in_the_drawn_paths_frame():
    a, b = FormationTask(VARIED, 64), FormationTask(VARIED, 64)
    a.reset(seeds=list(range(64)))
    b.reset(seeds=list(range(64)))
    np.testing.assert_array_equal(a.fleet.variant, b.fleet.variant)
    np.testing.assert_array_equal(a.fleet.follower_pose, b.fleet.follower_pose)
    seen = set(a.fleet.variant.tolist())
    for _ in range(4):
        a.reset()
        seen |= set(a.fleet.variant.tolist())
    assert seen == set(range(VARIED.n_variants))
    # The slots each follower holds are its variant's formation's, at its path's start.
    slots = a.scenario.slot_table[a.fleet.slot_key]
    np.testing.assert_array_equal(slots, VARIED.formation_slots[a.scenario.variant_formation[a.fleet.variant]]
                                  [np.arange(64)[:, None], a.fleet.slot_of])
    assert np.allclose(a.pos_err_m, np.linalg.norm(a.slot_error, axis=-1))


def test_the_expert_forms_in_every_variant_without_collision():
    config = VARIED.replace(observe_plan=False)
    v = config.n_variants
    task = FormationTask(config, 2 * v)
    task.reset(seeds=list(range(100, 100 + 2 * v)), variants=np.tile(np.arange(v), 2))
    expert = make_strategy("cascade", config)
    expert.reset(task.fleet)
    for _ in range(config.max_steps):
        task.step(expert.act(task.fleet) / task._limit)
    info = task.episode_info(np.arange(2 * v))
    assert info["success"].all() and not info["collided"].any()
    np.testing.assert_array_equal(info["variant"], np.tile(np.arange(v), 2))


def test_simulate_and_the_metrics_score_each_episode_against_its_variants_slots():
    config = VARIED.replace(observe_plan=False)
    scenario_poses = FormationTask(config, 4)
    variants = np.array([1, 5, 10, 11])
    scenario_poses.reset(seeds=[0, 1, 2, 3], variants=variants)
    rec = simulate(config, make_strategy("cascade", config), scenario_poses.fleet.follower_pose, variant=variants)
    np.testing.assert_array_equal(rec.variant, variants)
    metrics = episode_metrics(rec)
    assert metrics["success"].all()
    with pytest.raises(ValueError, match="variant: expected 4 integer"):
        simulate(config, make_strategy("cascade", config), scenario_poses.fleet.follower_pose, variant=[0, 1, 2, 12])


def test_bad_variants_at_reset_are_refused():
    task = FormationTask(VARIED, 2)
    for bad in ([0], [0, 12], [0.5, 1.0], [-1, 0]):
        with pytest.raises(ValueError, match="variants: expected 2 integer"):
            task.reset(variants=bad)


def test_gymnasium_and_pettingzoo_checkers_pass_and_the_reset_option_picks_the_variant():
    import gymnasium
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test

    import cascade_env
    from cascade_env.vector import CascadeFormationVectorEnv

    env = gymnasium.make(cascade_env.ENV_ID, config=VARIED).unwrapped
    check_env(env, skip_render_check=True)
    env.reset(seed=3, options={"variant": 7})
    assert env.task.fleet.variant[0] == 7
    with pytest.raises(ValueError, match="variant: the reset option 'variant' must be an integer in \\[0, 11\\]"):
        env.reset(options={"variant": 12})
    parallel_api_test(cascade_env.parallel_env(config=VARIED), num_cycles=50)
    vec = CascadeFormationVectorEnv(3, config=VARIED)
    vec.reset(seed=0, options={"variant": [0, 5, 11]})
    np.testing.assert_array_equal(vec.task.fleet.variant, [0, 5, 11])
    with pytest.raises(ValueError, match="variants: expected 3 integer"):
        vec.reset(options={"variant": [0, 5]})


def test_the_mixture_names_the_cell_each_ended_episode_drew():
    pytest.importorskip("stable_baselines3")
    from cascade_env.mixture import TaskMixtureVecEnv

    config = VARIED.replace(max_steps=5)
    mixture = TaskMixtureVecEnv([config, CascadeFormationConfig(n_followers=2, max_steps=5, observe_plan=True)], [6, 1])
    assert mixture.task_names[0] == "N4-grid/wedge/line-straight/circle/circle-mirrored/circle-mirrored-x0.6"
    mixture.seed(0)
    mixture.reset()
    drawn = mixture.envs[0].task.fleet.variant.copy()
    for _ in range(5):
        _, _, dones, infos = mixture.step(np.zeros((mixture.num_envs, 2), dtype=np.float32))
    assert dones.all()
    names = [info["task"] for info in infos[:24:4]]
    assert names == [config.variant_name(int(v)) for v in drawn]
    assert infos[-1]["task"] == "N2-grid-straight" and "variant" not in infos[-1]


def test_the_paths_tables_grow_together_and_each_path_is_its_own_plans():
    from cascade_env.core.fleet import Scenario
    from cascade_env.core.trajectories import LeaderPlan, make_trajectory

    scenario = Scenario(VARIED)
    paths = scenario.paths
    pose, command = paths.at(np.array([[1], [3]]), np.array([[5000, 10], [7, 9000]]))  # grows the tables
    assert len({len(p.command) for p in paths.plans}) == 1 and paths.n_steps > 9000
    for p, (trajectory, mirrored, scale) in enumerate(VARIED.paths):
        alone = LeaderPlan(make_trajectory(trajectory, 0.4, mirrored, scale), VARIED.dt_s, 10_000)
        rows = paths.rows(np.dtype(np.float64))
        at = paths.flat_index(np.array([p]), np.array([0, 123, 9000]))
        np.testing.assert_array_equal(rows[0][:, at].T, alone.pose[[0, 123, 9000]])
        np.testing.assert_array_equal(rows[1][:, at].T, alone.command[[0, 123, 9000]])
    np.testing.assert_array_equal(pose[0, 0], LeaderPlan(make_trajectory("circle", 0.4), 0.05, 6000).pose[5000])


def test_a_cell_on_a_base_with_variants_is_the_cell_alone_and_the_fleet_refuses_bad_variants():
    from cascade_env.core.fleet import Fleet, Scenario
    from training.tasks import TaskCell, config_for

    config = config_for(TaskCell(4, "column", "circle", mirrored=True), VARIED)
    assert config.n_variants == 1 and config.formation == "column" and config.mirror_trajectory
    fleet = Fleet(Scenario(VARIED), 2)
    poses = FormationTask(VARIED, 2)
    poses.reset(seeds=[0, 1])
    with pytest.raises(ValueError, match="variant: expected 2 integer"):
        fleet.reset(poses.fleet.follower_pose, variant=np.array([0, 12]))


def test_the_command_line_takes_variants_and_the_slot_motion_observation(run_cli, tmp_path):
    import json

    out = tmp_path / "ev.json"
    status, _, err = run_cli(["evaluate", "--policy", "expert", "--n-followers", "3", "--formation-variants",
                              "wedge,line", "--path-variants", "circle,circle-mirrored", "--episodes", "3",
                              "--observe-slot-motion", "--json", str(out)])
    assert status == 0, err
    assert json.loads(out.read_text())["summary"]["success_rate"] == 1.0
    for argv, why in (
            (["--path-variants", "spiral"], "argument --path-variants: path_variants: a path is named"),
            (["--formation-variants", "grid"], "argument --formation-variants: formation_variants must be distinct"),
            (["--path-variants", "circle,"], "argument --path-variants: expected names separated by commas"),
            (["--tasks", "smoke", "--path-variants", "circle"], "argument --path-variants: --tasks smoke sets each")):
        status, _, err = run_cli(["evaluate", "--policy", "expert", "--episodes", "1", *argv])
        assert status == 2 and why in err[-1], err
