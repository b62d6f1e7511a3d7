"""Procedural formations and leader paths, the training families and the held-out split."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cascade_env import CascadeFormationConfig
from cascade_env.core.formations import RANDOM_SHAPES, formation_slots, is_formation_name, random_formation
from cascade_env.core.trajectories import RandomTurns, is_trajectory_name, make_trajectory
from training.tasks import (
    FAMILY_SIZES,
    HELD_OUT_FACTORS,
    PRESETS,
    TRAINING_PRESETS,
    WIDE_FAMILY_SIZES,
    TaskCell,
    family_names,
    fleet_counts,
    group_config,
    held_out_factors_in,
    load_task_set,
    split_count,
    variant_groups,
)

SEEDS = st.integers(0, 2**31 - 1)


def _pairwise_min(slots: np.ndarray) -> float:
    points = np.vstack(([0.0, 0.0], slots))
    dist = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))
    np.fill_diagonal(dist, np.inf)
    return float(dist.min())


@settings(max_examples=60, deadline=None)
@given(seed=SEEDS, n=st.sampled_from((1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 24)), spacing=st.floats(0.7, 3.0))
def test_random_formation_is_reproducible_and_valid(seed, n, spacing):
    slots = random_formation(seed, n, spacing)
    assert slots.shape == (n, 2)
    np.testing.assert_array_equal(slots, random_formation(seed, n, spacing))
    np.testing.assert_array_equal(slots, formation_slots(f"random:{seed}", n, spacing))
    assert np.all(slots[:, 0] < 0.0)  # behind the leader
    assert _pairwise_min(slots) >= spacing * (1 - 1e-9)  # a spacing apart, leader included
    assert np.abs(slots[:, 1]).max() <= max(2.5, 0.9 * math.sqrt(n)) * spacing + 1e-9


def test_random_formations_cover_every_shape_and_differ_by_seed():
    shapes = set()
    for seed in range(40):
        rng = np.random.default_rng([0x5F0A, seed, 6])
        shapes.add(RANDOM_SHAPES[int(rng.integers(len(RANDOM_SHAPES)))])
    assert shapes == set(RANDOM_SHAPES)
    assert not np.array_equal(random_formation(1, 6), random_formation(2, 6))


@settings(max_examples=40, deadline=None)
@given(seed=SEEDS, speed=st.floats(0.1, 1.0), scale=st.floats(0.3, 3.0))
def test_random_turns_is_reproducible_and_never_tighter_than_its_radius(seed, speed, scale):
    path = make_trajectory(f"turns:{seed}", speed, scale=scale)
    t = np.arange(0.0, 2000.0, 0.5)
    v, w = path.velocity(t)
    np.testing.assert_array_equal(w, make_trajectory(f"turns:{seed}", speed, scale=scale).velocity(t)[1])
    assert np.all(v == speed)
    assert np.abs(w).max() <= speed / (7.2 * scale) * (1 + 1e-12)
    # Smooth: the turn rate changes by at most its bound times 2 pi / 40 s per second.
    assert np.abs(np.diff(w) / 0.5).max() <= speed / (7.2 * scale) * 2 * np.pi / 40.0 * 1.01


def test_random_turns_change_sign_and_rate():
    changes = 0
    for seed in range(50):
        w = RandomTurns(0.4, seed).velocity(np.arange(0.0, 400.0, 0.05))[1]
        changes += bool(np.any(np.sign(w[1:]) != np.sign(w[:-1])))
        assert np.ptp(np.diff(w)) > 0.0  # the rate of turn itself varies
    assert changes >= 40  # most paths turn both ways within 400 s


@pytest.mark.parametrize("name", ["random:-1", "random:", "random:1.5", "random:01", "random:x", "Random:1",
                                  f"random:{2**31}"])
def test_bad_procedural_formation_names_are_refused(name):
    assert not is_formation_name(name)
    with pytest.raises(ValueError, match="formation must be one of .*random:<seed>"):
        CascadeFormationConfig(formation=name)
    with pytest.raises(ValueError, match="formation_variants must name"):
        CascadeFormationConfig(formation_variants=(name,))


@pytest.mark.parametrize("name", ["turns:-1", "turns:", "turns:a", "turn:3", f"turns:{2**31}"])
def test_bad_procedural_path_names_are_refused(name):
    assert not is_trajectory_name(name)
    with pytest.raises(ValueError, match="trajectory must be one of .*turns:<seed>"):
        CascadeFormationConfig(trajectory=name)
    with pytest.raises(ValueError, match="path_variants"):
        CascadeFormationConfig(path_variants=(name,))


def test_procedural_names_in_configs_variants_and_cells():
    config = CascadeFormationConfig(n_followers=6, formation="random:7", trajectory="turns:3",
                                    formation_variants=("grid", "random:8"), path_variants=("turns:4-mirrored",
                                                                                            "circle-x0.6"))
    assert config.n_variants == 9
    assert config.variant_name(4) == "N6-grid-turns:4-mirrored"
    np.testing.assert_array_equal(config.slots, random_formation(7, 6))
    cell = TaskCell(6, "random:7", "turns:3", mirrored=True)
    assert cell.name == "N6-random:7-turns:3-mirrored"


def test_an_unholdable_procedural_pair_is_refused_by_name():
    with pytest.raises(ValueError, match=r"formation 'random:3'.*cannot be held on trajectory 'turns:5'"):
        CascadeFormationConfig(n_followers=10, formation="random:3", trajectory="turns:5", trajectory_scale=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("name, sizes", [("train-families", FAMILY_SIZES), ("train-families-wide", WIDE_FAMILY_SIZES)])
def test_every_training_family_group_is_holdable(name, sizes):
    families = PRESETS[name]
    groups = variant_groups(families)
    assert [families.cells[g[0]].n_followers for g in groups] == list(sizes)  # one re-draw group a team size
    for group in groups:
        cells = [families.cells[i] for i in group]
        config = group_config(cells)
        assert config.n_variants == len(cells)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), path_seed=st.integers(0, 10**6), n=st.sampled_from(FAMILY_SIZES))
def test_random_formations_hold_on_random_paths_and_training_circles(seed, path_seed, n):
    # The families' sizes: every template on every procedural path and the sharpest training circle.
    config = CascadeFormationConfig(n_followers=n, formation=f"random:{seed}", trajectory=f"turns:{path_seed}",
                                    path_variants=("circle-x0.6", "circle-mirrored-x0.6"))  # raises if unholdable
    assert config.n_variants == 3
    np.testing.assert_array_equal(config.slots, random_formation(seed, n))


def test_no_training_preset_holds_a_held_out_factor():
    for name in TRAINING_PRESETS:
        assert held_out_factors_in(PRESETS[name]) == {k: [] for k in HELD_OUT_FACTORS}, name
    # ... and the held-out presets are made of those factors only, every one used.
    held = [PRESETS[n] for n in ("held-out-wide", "held-out-extrapolation")]
    used = {k: {getattr(c, k) for s in held for c in s.cells} for k in HELD_OUT_FACTORS}
    assert used == {k: set(v) for k, v in HELD_OUT_FACTORS.items()}
    assert set(PRESETS["held-out"].cells) <= set(PRESETS["held-out-wide"].cells)
    assert {c.n_followers for c in PRESETS["held-out-wide"].cells} == {3, 5, 12, 16}


def test_train_families_draws_procedural_templates_per_size():
    families = PRESETS["train-families"]
    assert families.redraw
    assert {c.n_followers for c in families.cells} == set(FAMILY_SIZES)
    formations, paths = family_names(6)
    assert formations == ("random:600", "random:601", "random:602", "random:603")
    names = {c.formation for c in families.cells if c.n_followers == 6}
    assert set(formations) <= names and {"grid", "wedge", "column", "line"} <= names
    assert set(paths) <= {c.trajectory for c in families.cells if c.n_followers == 6}
    assert set(PRESETS["train-grid-all-turns"].cells) <= set(families.cells)


def test_train_families_wide_adds_sizes_either_side_of_the_held_out_ones_and_only_holdable_circles():
    wide, families = PRESETS["train-families-wide"], PRESETS["train-families"]
    assert wide.redraw and {c.n_followers for c in wide.cells} == set(WIDE_FAMILY_SIZES)
    assert set(families.cells) <= set(wide.cells)
    assert {c for c in wide.cells if c.n_followers in FAMILY_SIZES} == set(families.cells)
    held = set(HELD_OUT_FACTORS["n_followers"])
    assert not held & set(WIDE_FAMILY_SIZES)
    assert min(WIDE_FAMILY_SIZES) < 12 < 16 < max(WIDE_FAMILY_SIZES) < 24  # 12 and 16 between, 24 past
    # N = 18 drops the sharp circle, which its column cannot hold (the last slot over v_max); N = 14 keeps it.
    with pytest.raises(ValueError, match=r"formation 'column'.*cannot be held on trajectory 'circle'"):
        CascadeFormationConfig(n_followers=18, formation="column", trajectory="circle", trajectory_scale=0.6)
    scales = {n: {c.scale for c in wide.cells if c.n_followers == n and c.trajectory == "circle"}
              for n in WIDE_FAMILY_SIZES}
    assert scales[14] == {1.0, 0.6} and scales[18] == {1.0}


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), path_seed=st.integers(0, 10**6),
       n=st.sampled_from(sorted(set(WIDE_FAMILY_SIZES) - set(FAMILY_SIZES))))
def test_random_formations_of_the_wide_sizes_hold_on_random_paths_and_the_circle(seed, path_seed, n):
    config = CascadeFormationConfig(n_followers=n, formation=f"random:{seed}", trajectory=f"turns:{path_seed}",
                                    path_variants=("circle", "circle-mirrored"))  # raises if unholdable
    assert config.n_variants == 3


def test_fleet_counts_spread_over_redraw_groups():
    families = PRESETS["train-families"]
    counts = fleet_counts(families, 256)
    assert sum(counts) == 256
    groups = variant_groups(families)
    assert [sum(counts[i] for i in g) for g in groups] == split_count(256, len(groups))
    plain = PRESETS["train-grid"]
    assert fleet_counts(plain, 64) == split_count(64, len(plain))


def test_a_straight_cell_refuses_mirrored_and_scale(tmp_path):
    with pytest.raises(ValueError, match="mirrored and scale change nothing on a straight path"):
        TaskCell(4, "grid", "straight", mirrored=True)
    with pytest.raises(ValueError, match="straight path"):
        TaskCell(4, "grid", "straight", scale=0.6)
    path = tmp_path / "set.json"
    path.write_text(json.dumps({"cells": [{"n_followers": 4, "formation": "grid", "trajectory": "straight"},
                                          {"n_followers": 4, "formation": "grid", "trajectory": "straight",
                                           "mirrored": True}]}))
    with pytest.raises(ValueError, match=r"set.json.*cells\[1\].*straight path"):
        load_task_set(path)
    # A product over mirrored paths holds the straight cell once.
    path.write_text(json.dumps({"product": {"n_followers": [4], "formation": ["grid"],
                                            "trajectory": ["straight", "circle"], "mirrored": [False, True]}}))
    assert load_task_set(path).cell_names == ["N4-grid-straight", "N4-grid-circle", "N4-grid-circle-mirrored"]


def test_a_repeated_key_in_a_task_set_file_is_refused(tmp_path):
    path = tmp_path / "set.json"
    path.write_text('{"cells": [{"n_followers": 4, "formation": "grid", "trajectory": "straight", '
                    '"n_followers": 5}]}')
    with pytest.raises(ValueError, match=r"set.json.*key 'n_followers' is given twice"):
        load_task_set(path)


def test_formation_variants_error_names_the_variant():
    with pytest.raises(ValueError, match=r"formation_variants: 'paper' cannot be drawn.*4 followers"):
        CascadeFormationConfig(n_followers=5, formation_variants=("paper",))


def test_validation_of_a_redraw_set_steps_its_groups_as_one_batch_with_the_same_figures():
    import dataclasses

    from training.task_evaluation import validation_summary
    from training.tasks import TaskSet

    cells = tuple(TaskCell(2, f, t) for f in ("grid", "random:5") for t in ("straight", "turns:9"))
    plain = TaskSet("four", cells)
    base = CascadeFormationConfig(max_steps=150, observe_plan=True)
    one_by_one = validation_summary("expert", plain, base, 8, seed=3)
    grouped = validation_summary("expert", dataclasses.replace(plain, redraw=True), base, 8, seed=3)
    assert list(grouped["cells"]) == [c.name for c in cells]
    for name, summary in one_by_one["cells"].items():
        assert grouped["cells"][name]["success_rate"] == summary["success_rate"]
        assert grouped["cells"][name]["collision_rate"] == summary["collision_rate"]
        assert np.isclose(grouped["cells"][name]["mean_return"], summary["mean_return"], rtol=1e-6)
