"""Task sets load and validate, the split holds nothing out twice, and every cell is scored against the expert."""

import json
import re

import numpy as np
import pytest

from cascade_env import CascadeFormationConfig
from cascade_env.core.formations import FORMATIONS
from training.tasks import (
    PRESETS,
    TaskCell,
    TaskSet,
    config_for,
    configs_for,
    load_task_set,
    overlap,
    shared_factors,
)


def test_the_presets_are_the_issues_split_and_no_held_out_cell_is_trained_on():
    train, held = load_task_set("train-grid"), load_task_set("held-out")
    assert len(train) == 32 and len(held) == 12
    assert {c.n_followers for c in train} == {2, 4, 6, 8} and {c.n_followers for c in held} == {3, 5, 12}
    assert {c.formation for c in train} == {"grid", "wedge", "column", "line"}
    assert {c.formation for c in held} == {"echelon", "diamond"}
    assert {c.trajectory for c in train} == {"straight", "circle"}
    assert {c.trajectory for c in held} == {"lane_change", "figure_eight"}
    assert overlap(train, held) == []
    assert shared_factors(train, held) == {"n_followers": [], "formation": [], "trajectory": []}
    assert TaskCell(5, "echelon", "figure_eight") in held.cells  # the issue's example of a held-out cell
    default = CascadeFormationConfig()
    assert load_task_set("default").cells == (TaskCell(default.n_followers, default.formation, default.trajectory),)
    assert len(load_task_set("smoke")) >= 2 and len({c.n_followers for c in load_task_set("smoke")}) >= 2
    # held-out-factors: each cell changes exactly one factor of a training cell to a held-out value.
    factors = load_task_set("held-out-factors")
    assert overlap(train, factors) == [] and len(factors) == 7
    for cell in factors:
        new = [getattr(cell, k) not in {getattr(c, k) for c in train} for k in ("n_followers", "formation",
                                                                                 "trajectory")]
        assert sum(new) == 1, cell
        assert all(getattr(cell, k) in {getattr(c, k) for c in held} for k, is_new in
                   zip(("n_followers", "formation", "trajectory"), new) if is_new), cell
    # Every preset cell is a valid task of the default config.
    for task_set in PRESETS.values():
        assert len(configs_for(task_set)) == len(task_set)


def test_both_turns_adds_the_mirrored_circles_and_still_holds_nothing_out():
    train, both = load_task_set("train-grid"), load_task_set("train-grid-both-turns")
    assert len(both) == 48 and both.cells[:32] == train.cells
    mirrored = both.cells[32:]
    assert all(c.mirrored and c.trajectory == "circle" for c in mirrored)
    assert {(c.n_followers, c.formation) for c in mirrored} == {(c.n_followers, c.formation) for c in train}
    assert mirrored[0].name == "N2-grid-circle-mirrored"
    for held in ("held-out", "held-out-factors"):
        assert overlap(both, load_task_set(held)) == []
    assert [config_for(c).mirror_trajectory for c in both.cells] == [False] * 32 + [True] * 16
    # A mirrored cell of a held-out path is a held-out cell too: overlap compares whole cells.
    assert overlap(TaskSet("t", (TaskCell(4, "grid", "lane_change", True),)),
                   TaskSet("h", (TaskCell(4, "grid", "lane_change", True),))) == [TaskCell(4, "grid", "lane_change",
                                                                                            True)]


def test_all_turns_adds_the_sharper_circles_both_ways():
    both, every = load_task_set("train-grid-both-turns"), load_task_set("train-grid-all-turns")
    assert len(every) == 80 and every.cells[:48] == both.cells
    sharp = every.cells[48:]
    assert all(c.scale == 0.6 and c.trajectory == "circle" for c in sharp)
    assert sum(c.mirrored for c in sharp) == 16 and sharp[-1].name == "N8-line-circle-mirrored-x0.6"
    assert overlap(every, load_task_set("held-out")) == []
    assert {(config_for(c).trajectory_scale, config_for(c).mirror_trajectory) for c in sharp} == {
        (0.6, False), (0.6, True)}


def test_overlap_finds_shared_cells():
    train = TaskSet("a", (TaskCell(2, "grid", "straight"), TaskCell(3, "line", "circle")))
    held = TaskSet("b", (TaskCell(3, "line", "circle"), TaskCell(4, "line", "circle")))
    assert overlap(train, held) == [TaskCell(3, "line", "circle")]
    assert shared_factors(train, held) == {"n_followers": [3], "formation": ["line"], "trajectory": ["circle"]}


def test_config_for_keeps_the_base_and_applies_the_episode_budget_rule_again():
    base = CascadeFormationConfig(observe_plan=True, observe_last_action=False, dt_s=0.1)
    config = config_for(TaskCell(8, "wedge", "circle"), base)
    assert (config.n_followers, config.formation, config.trajectory) == (8, "wedge", "circle")
    assert config.observe_plan and not config.observe_last_action and config.dt_s == 0.1
    assert config.max_steps == CascadeFormationConfig.default_max_steps(8, 0.1) == 800  # 80 s by the rule
    fixed = config_for(TaskCell(8, "wedge", "circle"), base.replace(max_steps=50))
    assert fixed.max_steps == 50  # a given max_steps is kept
    small = base.replace(n_followers=2, spawn_x_range_m=(-2.0, 0.0), spawn_y_range_m=(-1.0, 1.0))
    with pytest.raises(ValueError, match=r"cell N12-grid-straight: spawn region .* too small for n_followers=12"):
        config_for(TaskCell(12, "grid", "straight"), small)


def test_cells_and_sets_refuse_bad_values():
    for args, why in (((0, "grid", "straight"), r"n_followers must be an integer in \[1, 4096\], got 0"),
                      ((True, "grid", "straight"), "n_followers must be an integer"),
                      ((4, "square", "straight"), re.escape(f"formation must be one of {list(FORMATIONS)!r}")),
                      ((4, "grid", "spiral"), r"trajectory must be one of \['circle'")):
        with pytest.raises(ValueError, match=why):
            TaskCell(*args)
    with pytest.raises(ValueError, match="mirrored must be true or false, got 'yes'"):
        TaskCell(4, "grid", "circle", "yes")
    for bad in (0, 101.0, True, "0.6"):
        with pytest.raises(ValueError, match=r"scale must be a number in \[0.01, 100\]"):
            TaskCell(4, "grid", "circle", scale=bad)
    with pytest.raises(ValueError, match="has no cells"):
        TaskSet("empty", ())
    with pytest.raises(ValueError, match=r"cell\(s\) \['N2-grid-straight'\] more than once"):
        TaskSet("twice", (TaskCell(2, "grid", "straight"),) * 2)
    with pytest.raises(ValueError, match="non-empty string"):
        TaskSet("", (TaskCell(2, "grid", "straight"),))


def test_task_set_files_load_and_bad_ones_say_what_is_wrong(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"cells": [{"n_followers": 4, "formation": "grid", "trajectory": "straight"}],
                                "product": {"n_followers": [2, 3], "formation": ["wedge"],
                                            "trajectory": ["straight", "circle"]}}))
    mine = load_task_set(str(path))
    assert mine.name == "mine"  # the file's stem
    assert mine.cell_names == ["N4-grid-straight", "N2-wedge-straight", "N2-wedge-circle", "N3-wedge-straight",
                               "N3-wedge-circle"]
    # to_dict is the file format: it loads back as the same set.
    again = tmp_path / "again.json"
    again.write_text(json.dumps(mine.to_dict()))
    assert load_task_set(again) == mine
    assert "mirrored" not in json.dumps(mine.to_dict())  # written as before where nothing is mirrored
    # Mirrored cells: one by one, or a fourth list of the product; they load back the same.
    path.write_text(json.dumps({"cells": [{"n_followers": 4, "formation": "grid", "trajectory": "circle",
                                           "mirrored": True}],
                                "product": {"n_followers": [2], "formation": ["wedge"], "trajectory": ["circle"],
                                            "mirrored": [False, True], "scale": [1, 0.6]}}))
    turns = load_task_set(str(path))
    assert turns.cell_names == ["N4-grid-circle-mirrored", "N2-wedge-circle", "N2-wedge-circle-x0.6",
                                "N2-wedge-circle-mirrored", "N2-wedge-circle-mirrored-x0.6"]
    again.write_text(json.dumps(turns.to_dict()))
    assert load_task_set(again) == turns
    with pytest.raises(ValueError, match=r"unknown task set 'trian-grid': the presets are \['benchmark', 'default', "
                                         r"'held-out'"):
        load_task_set("trian-grid")
    cases = [
        ("not json", "cannot be read as JSON"),
        ({"cells": []}, "has no cells"),
        ({"name": "x"}, "needs 'cells'"),
        ({"cells": [{"n_followers": 4, "formation": "hexagon", "trajectory": "straight"}]},
         r"cells\[0\]: formation must be one of"),
        ({"cells": [{"n_followers": 4, "formation": "grid"}]}, r"cells\[0\]: .*missing \['trajectory'\]"),
        ({"cells": [{"n_followers": 4, "formation": "grid", "trajectory": "straight", "speed": 1}]},
         r"unknown \['speed'\]"),
        ({"product": {"n_followers": [2], "formation": ["grid"]}}, "'product' must be an object of three lists"),
        ({"cells": [{"n_followers": 4, "formation": "grid", "trajectory": "circle", "mirrored": "no"}]},
         r"cells\[0\]: mirrored must be true or false, got 'no'"),
        ({"product": {"n_followers": [2], "formation": ["grid"], "trajectory": ["circle"], "mirrored": [1]}},
         "product: mirrored must be true or false, got 1"),
        ({"cells": [], "tasks": []}, r"unknown key\(s\) \['tasks'\]"),
        ([1, 2], "a task set is a JSON object"),
    ]
    for content, why in cases:
        bad = tmp_path / "bad.json"
        bad.write_text(content if isinstance(content, str) else json.dumps(content))
        with pytest.raises(ValueError, match=f"task set file '{bad}'.*{why}"):
            load_task_set(bad)


def test_evaluate_tasks_reports_every_cell_and_writes_the_table_and_heat_map(tmp_path):
    pytest.importorskip("stable_baselines3")
    from training.sb3_models import make_model, make_vec_env
    from training.task_evaluation import (
        METRICS,
        draw_task_heatmap,
        evaluate_tasks,
        format_task_table,
        write_task_table,
    )

    base = CascadeFormationConfig(max_steps=40, observe_plan=True, observe_last_action=False)
    smoke = load_task_set("smoke")
    # The expert against itself: every defined ratio is 1.
    expert = evaluate_tasks("expert", "smoke", base, episodes=2, seed=3)
    assert [c["cell"] for c in expert["cells"]] == smoke.cell_names
    for cell in expert["cells"]:
        assert cell["policy"] == cell["expert"]
        assert set(cell["vs_expert"]) == set(METRICS)
        assert all(r is None or r == 1.0 for r in cell["vs_expert"].values())
        assert cell["policy_summary"]["episodes"] == 2
    # An untrained shared model drives every team size of the set.
    model = make_model(make_vec_env(config_for(smoke.cells[0], base), "shared", 1), seed=0, net_arch=[8])
    result = evaluate_tasks(model, smoke, base, episodes=2, seed=3, label="untrained")
    assert result["policy"] == "untrained" and result["overall"]["cells"] == len(smoke)
    for cell, expert_cell in zip(result["cells"], expert["cells"]):
        assert cell["expert"] == expert_cell["expert"]  # the same seeded episodes
        tv, expert_tv = cell["policy"]["control_tv"], cell["expert"]["control_tv"]
        assert cell["vs_expert"]["control_tv"] == pytest.approx(tv / expert_tv)
    # The expert's figures taken from an earlier table of the same episodes: the same table.
    assert evaluate_tasks(model, smoke, base, episodes=2, seed=3, label="untrained", expert_from=expert) == result
    with pytest.raises(ValueError, match=r"expert_from: .*seed differ"):
        evaluate_tasks(model, smoke, base, episodes=2, seed=4, expert_from=expert)
    table = write_task_table(result, tmp_path / "out" / "table.json")
    data = json.loads(table.read_text())
    assert [c["cell"] for c in data["cells"]] == smoke.cell_names and data["task_set"] == smoke.to_dict()
    png = draw_task_heatmap(result, tmp_path / "out" / "table.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["table.json", "table.png"]  # no temporaries
    text = format_task_table(result)
    assert all(name in text for name in smoke.cell_names)
    with pytest.raises(ValueError, match="episodes must be an integer >= 1"):
        evaluate_tasks("expert", "smoke", base, episodes=0)
    with pytest.raises(ValueError, match="unknown task set"):
        evaluate_tasks("expert", "nope", base, episodes=1)
    assert np.isfinite(result["overall"]["mean_control_tv"])


def test_the_command_line_help_names_every_preset():
    from training.cli import TASK_PRESETS

    assert set(TASK_PRESETS) == set(PRESETS)



def test_redraw_groups_every_formation_path_combination_of_one_team_size():
    from training.tasks import group_config, variant_groups

    all_turns = load_task_set("train-grid-all-turns")
    groups = variant_groups(all_turns)
    assert [len(g) for g in groups] == [20, 20, 20, 20]  # one per team size: 4 formations x 5 paths
    assert sorted(i for g in groups for i in g) == list(range(len(all_turns)))
    for group in groups:
        cells = [all_turns.cells[i] for i in group]
        config = group_config(cells, CascadeFormationConfig())
        assert config.n_variants == len(cells)
        # Every variant is one of the group's cells, and every cell one variant.
        assert sorted(config.variant_name(v) for v in range(config.n_variants)) == sorted(c.name for c in cells)
    # Not a full product: one group per formation where its paths are, else one per cell.
    uneven = TaskSet("uneven", (TaskCell(4, "grid", "straight"), TaskCell(4, "grid", "circle"),
                                TaskCell(4, "wedge", "straight"), TaskCell(2, "line", "circle"),
                                TaskCell(4, "column", "straight")))
    assert variant_groups(uneven) == [[0, 1], [2], [3], [4]]
    with pytest.raises(ValueError, match=r"not every combination .*: \['N4-wedge-circle'\] missing"):
        group_config([uneven.cells[i] for i in (0, 1, 2)])


def test_a_redraw_task_set_round_trips_and_its_mixture_batches_each_team_size_once():
    pytest.importorskip("stable_baselines3")
    import dataclasses

    from training.tasks import mixture_for, task_set_from_dict

    redraw = dataclasses.replace(load_task_set("train-grid-all-turns"), redraw=True)
    assert task_set_from_dict(json.loads(json.dumps(redraw.to_dict()))) == redraw
    assert "redraw" not in load_task_set("train-grid-all-turns").to_dict()  # older files read the same
    base = CascadeFormationConfig(observe_plan=True, observe_last_action=False)
    mixture = mixture_for(redraw, base, [2] * len(redraw))
    assert len(mixture.envs) == 4 and mixture.fleets_per_task == (40, 40, 40, 40)
    assert [c.n_followers for c in mixture.configs] == [2, 4, 6, 8]
    assert mixture.task_names[0].startswith("N2-grid/wedge/column/line-straight/circle/")
    with pytest.raises(ValueError, match="'redraw' must be true or false"):
        task_set_from_dict({"cells": [{"n_followers": 2, "formation": "grid", "trajectory": "straight"}],
                            "redraw": "yes"})
    with pytest.raises(ValueError, match="redraw must be true or false"):
        TaskSet("x", redraw.cells, redraw=1)


def test_cells_batched_as_one_group_score_as_they_do_one_by_one():
    pytest.importorskip("stable_baselines3")
    from training.evaluation import evaluate_batched, evaluate_cells_batched
    from training.sb3_models import make_model, make_vec_env
    from training.task_evaluation import evaluate_tasks
    from training.tasks import group_config

    base = CascadeFormationConfig(max_steps=120, observe_plan=True, observe_last_action=False)
    cells = tuple(TaskCell(3, f, t, m) for f in ("wedge", "column") for t, m in (("straight", False),
                                                                                   ("circle", True)))
    task_set = TaskSet("two-by-two", cells + (TaskCell(2, "line", "lane_change"),))
    model = make_model(make_vec_env(config_for(cells[0], base), "shared", 1), seed=0, net_arch=[8])
    for policy in ("expert", model):
        grouped = evaluate_tasks(policy, task_set, base, episodes=3, seed=7)
        alone = evaluate_tasks(policy, task_set, base, episodes=3, seed=7, batch_cells=False)
        for a, b in zip(grouped["cells"], alone["cells"]):
            assert a["cell"] == b["cell"]
            for key in ("success", "collision"):
                assert a["policy"][key] == b["policy"][key]
            for key, value in a["policy"].items():  # rounding: the straight line in the curved branch
                if value is None or b["policy"][key] is None:  # no time to formation: none either way
                    assert value is b["policy"][key], (a["cell"], key)
                else:
                    assert value == pytest.approx(b["policy"][key], rel=1e-6, abs=1e-9), (a["cell"], key)
    batch = group_config(cells, base)
    one = evaluate_cells_batched([config_for(c, base) for c in cells], batch, "expert", 2, seed=1)
    assert [r["episodes"][1]["seed"] for r in one] == [2, 2, 2, 2]
    assert one[3]["summary"] == evaluate_batched(config_for(cells[3], base), "expert", 2, seed=1)["summary"]
    counted = evaluate_cells_batched([config_for(c, base) for c in cells], batch, "expert", [1, 2, 3, 2], seed=1)
    assert [len(r["episodes"]) for r in counted] == [1, 2, 3, 2]
    assert [r["seed"] for r in counted[2]["episodes"]] == [1, 2, 3]
    assert counted[2]["summary"] == evaluate_batched(config_for(cells[2], base), "expert", 3, seed=1)["summary"]
    for bad in ([1, 2, 3], [1, 0, 1, 1], [1, 2.0, 1, 1], 0, True):
        with pytest.raises(ValueError, match=r"episodes must be an integer >= 1 or one such count per config \(4\)"):
            evaluate_cells_batched([config_for(c, base) for c in cells], batch, "expert", bad)
    with pytest.raises(ValueError, match="not a variant of the batch's config"):
        evaluate_cells_batched([config_for(TaskCell(3, "line", "straight"), base)], batch, "expert", 1)
    with pytest.raises(ValueError, match="random actions depend on the batch"):
        evaluate_cells_batched([config_for(cells[0], base)], batch, "random", 1)


def test_a_groups_hard_starts_are_its_cells_own():
    pytest.importorskip("stable_baselines3")
    from training.ppo import hard_starts, hard_starts_of_cells
    from training.sb3_models import make_model, make_vec_env
    from training.tasks import group_config

    base = CascadeFormationConfig(max_steps=30, observe_plan=True, observe_last_action=False)
    cells = (TaskCell(2, "wedge", "straight"), TaskCell(2, "wedge", "circle"), TaskCell(2, "line", "straight"),
             TaskCell(2, "line", "circle"))
    configs = [config_for(c, base) for c in cells]
    model = make_model(make_vec_env(configs[0], "shared", 1), seed=0, net_arch=[8])
    together = hard_starts_of_cells(model, configs, group_config(cells, base), [3, 3, 3, 3])
    for mine, config in zip(together, configs):
        np.testing.assert_array_equal(mine, hard_starts(model, config, 3))
        assert len(mine) == 3  # 30 steps: no episode forms
    # Uneven counts (a probe's episodes spread over more cells than they divide) run as one batch too.
    uneven = hard_starts_of_cells(model, configs, group_config(cells, base), [2, 3, 0, 1])
    assert [len(p) for p in uneven] == [2, 3, 0, 1]
    for mine, config, n in zip(uneven, configs, [2, 3, 0, 1]):
        if n:
            np.testing.assert_array_equal(mine, hard_starts(model, config, n))
        assert mine.shape[1:] == (config.n_followers, 3)
