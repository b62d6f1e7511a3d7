"""The generalist and action-filter benchmarks run end to end at toy sizes and record what they promise."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]


def _run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={"OMP_NUM_THREADS": "1", "PATH": "", "SDL_VIDEODRIVER": "dummy"})


@pytest.mark.slow
def test_the_pipeline_records_its_stages_and_ships_the_filter_with_the_fine_tune(tmp_path):
    out = tmp_path / "gen"
    done = _run("benchmarks/generalist.py", "--out", str(out), "--train", "smoke", "--held-out", "default",
                "--iterations", "1", "--episodes-per-iteration", "2", "--finetune-timesteps", "4096",
                "--finetune-fleets", "2", "--eval-episodes", "1", "--net-arch", "8", "--action-filter", "0.3",
                "--extrapolation", "none", "--factors", "none")
    assert done.returncode == 0, done.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert {"dagger", "finetune", "evaluate finetune_train", "evaluate finetune_held_out"} <= set(results["stages"])
    assert results["total_wall_s"] > 0 and "total wall" in done.stdout
    assert json.loads((out / "finetune" / "training.json").read_text())["action_filter_alpha"] == 0.3
    assert json.loads((out / "finetune_train.json").read_text())["action_filter_alpha"] == 0.3
    assert json.loads((out / "dagger_train.json").read_text())["action_filter_alpha"] == 0.0
    # Shipping it: the model and its record, the record carrying the run's command, walls and tables.
    shipped = tmp_path / "pretrained"
    done = _run("benchmarks/ship_model.py", str(out), "--name", "toy", "--command", "the toy run", "--into",
                str(shipped))
    assert done.returncode == 0, done.stderr[-2000:]
    record = json.loads((shipped / "toy.json").read_text())
    assert sorted(p.name for p in shipped.iterdir()) == ["toy.json", "toy.zip"]
    assert record["action_filter_alpha"] == 0.3 and record["design"] == "pure"
    assert record["scores"]["command"] == ["the toy run"]
    assert record["scores"]["total_wall_s"] == results["total_wall_s"]
    assert record["scores"]["stages"] == results["stages"] and record["scores"]["targets"] == results["tables"]
    assert set(record["scores"]["cells_train"]) == {"N2-column-straight", "N3-wedge-circle"}
    # The filter benchmark on that model: every cell at every alpha, against the expert's TV.
    table = tmp_path / "filter.json"
    done = _run("benchmarks/action_filter.py", "--policy", str(out / "finetune" / "model.zip"), "--tasks", "smoke",
                "--alphas", "0,0.5", "--episodes", "1", "--json", str(table))
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads(table.read_text())["rows"]
    assert [(r["cell"], r["alpha"]) for r in rows] == [(c, a) for c in ("N2-column-straight", "N3-wedge-circle")
                                                        for a in (0.0, 0.5)]
    assert all(r["control_tv_vs_expert"] > 0 for r in rows)


@pytest.mark.slow
def test_the_pipeline_trains_the_set_encoder_residual_design_with_dart(tmp_path):
    out = tmp_path / "gen"
    done = _run("benchmarks/generalist.py", "--out", str(out), "--train", "smoke", "--held-out", "default",
                "--extrapolation", "none", "--factors", "held-out-factors", "--iterations", "1",
                "--episodes-per-iteration", "2", "--finetune-timesteps", "4096", "4096", "--finetune-fleets", "2",
                "--eval-episodes", "1", "--net-arch", "8", "--encoder", "attention", "--encoder-width", "8",
                "--n-neighbours", "4", "--design", "residual", "--residual-scale", "0.5", "--dart", "0.2",
                "--tolerance-margin", "1.0", "--pop-observed", "until_slot", "--finetune-env", "team_reward=true",
                "--train-precision", "bfloat16", "--crowded-start-fraction", "0.5", "--crowded-start-area-min", "0.6",
                "--skip", "dagger-tables")
    assert done.returncode == 0, done.stderr[-2000:]
    # Two fine-tune stages: the second from the first's model, without the critic's warm-up.
    first = json.loads((out / "finetune_1" / "training.json").read_text())
    record = json.loads((out / "finetune" / "training.json").read_text())
    assert first["init"] == str(out / "dagger" / "last.zip") and record["init"] == str(out / "finetune_1" / "model.zip")
    assert first["settings"]["finetune_value_warmup_fraction"] > 0
    assert record["settings"]["finetune_value_warmup_fraction"] == 0
    assert {"finetune_1", "finetune"} <= set(json.loads((out / "results.json").read_text())["stages"])
    assert first["settings"]["train_precision"] == record["settings"]["train_precision"] == "bfloat16"
    assert record["settings"]["crowded_start_fraction"] == 0.5 and record["settings"]["crowded_start_area_min"] == 0.6
    assert not (out / "dagger_train.json").exists() and (out / "finetune_train.json").exists()
    assert record["config"]["pop_observed"] == "until_slot" and record["config"]["team_reward"] is True
    assert record["design"] == "residual" and record["residual_scale"] == 0.5
    assert record["settings"]["encoder"] == "attention" and record["config"]["n_neighbours"] == 4
    assert record["config"]["reward_tolerance_margin"] == 1.0
    dagger = json.loads((out / "dagger" / "training.json").read_text())
    assert dagger["settings"]["action_noise_std"] == 0.2 and dagger["design"] == "residual"
    assert dagger["settings"]["train_precision"] == "bfloat16"
    axes = json.loads((out / "finetune_factors_axes.json").read_text())
    assert set(axes["axes"]) == {"n_followers", "formation", "trajectory"}
    assert "finetune (residual, attention)" in done.stdout and "by factor" in done.stdout


def test_a_bad_filter_is_refused_before_any_work(tmp_path):
    done = _run("benchmarks/generalist.py", "--out", str(tmp_path / "g"), "--action-filter", "1")
    assert done.returncode != 0 and "--action-filter must be a number in [0, 1)" in done.stderr
    assert not (tmp_path / "g").exists()


@pytest.mark.parametrize("argv, message", [
    (["--finetune-timesteps", "4096", "0"], "--finetune-timesteps: each stage's agent-steps must be an integer >= 1"),
    (["--train-precision", "float16"], "argument --train-precision: invalid choice: 'float16'"),
    (["--crowded-start-fraction", "2"], "crowded_start_fraction must be in [0, 1], got 2.0"),
    (["--crowded-start-area-min", "0"], "crowded_start_area_min must be in (0, 1], got 0.0"),
])
def test_a_bad_stage_precision_or_crowding_is_refused_before_any_work(tmp_path, argv, message):
    done = _run("benchmarks/generalist.py", "--out", str(tmp_path / "g"), *argv)
    assert done.returncode != 0 and message in done.stderr
    assert not (tmp_path / "g").exists()


@pytest.mark.parametrize("item, message", [
    ("reward_in_formation", "expected FIELD=VALUE with FIELD one of the config's reward group"),
    ("n_followers=3", "expected FIELD=VALUE with FIELD one of the config's reward group"),
    ("team_reward=maybe", "team_reward must be True or False, got 'maybe'"),
    ("reward_collision=-1", "reward_collision must be"),
])
def test_a_bad_fine_tune_env_field_is_refused_by_name_before_any_work(tmp_path, item, message):
    done = _run("benchmarks/generalist.py", "--out", str(tmp_path / "g"), "--finetune-env", item)
    assert done.returncode != 0 and f"--finetune-env: {message}" in done.stderr
    assert not (tmp_path / "g").exists()


@pytest.mark.slow
def test_the_rl_cells_benchmark_trains_each_cell_and_seed_once_and_scores_it_against_the_expert(tmp_path):
    out = tmp_path / "cells"
    argv = ("benchmarks/rl_cells.py", "--algorithms", "ppo", "--out", str(out), "--tasks", "smoke", "--seeds", "0,1",
            "--agent-steps", "512", "--eval-episodes", "2")
    done = _run(*argv, "--cells", "N2-column-straight")
    assert done.returncode == 0, done.stderr[-2000:]
    first = json.loads((out / "results.json").read_text())
    assert list(first["cells"]) == ["N2-column-straight"]
    cell = first["cells"]["N2-column-straight"]
    ppo = cell["algorithms"]["ppo"]
    assert [r["seed"] for r in ppo["seeds"]] == [0, 1] and all(r["train_wall_s"] > 0 for r in ppo["seeds"])
    assert all(len(r["curve"]["agent_steps"]) == len(r["curve"]["reward_per_step"]) > 0 for r in ppo["seeds"])
    assert cell["expert"]["success_rate"] == 1.0
    assert ppo["success_vs_expert"] == ppo["median"]["success_rate"]
    model = out / "N2-column-straight" / "ppo" / "seed0" / "model.zip"
    stamp = model.stat().st_mtime_ns
    done = _run(*argv)  # the whole set: the cell already run is read back, not trained again
    assert done.returncode == 0, done.stderr[-2000:]
    assert model.stat().st_mtime_ns == stamp
    whole = json.loads((out / "results.json").read_text())
    assert list(whole["cells"]) == ["N2-column-straight", "N3-wedge-circle"]
    assert whole["cells"]["N2-column-straight"] == cell
    assert (out / "curves.png").stat().st_size > 0
    done = _run(*argv, "--cells", "N9-grid-straight")
    assert done.returncode == 2 and "argument --cells" in done.stderr and "N3-wedge-circle" in done.stderr
    done = _run(*argv, "--algorithms", "ppo,sac")
    assert done.returncode == 2 and "argument --algorithms" in done.stderr and "mappo" in done.stderr


def test_the_feedforward_probe_adds_the_slots_feedforward_only_where_it_differs_from_the_leaders():
    # On the straight line every slot moves as the leader does, so the oracle adds nothing; on the circle
    # the outer and inner slots move faster and slower, and the same seeded episodes end elsewhere.
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from feedforward_probe import final_errors_m
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    from training.records import config_from_dict
    from training.registry import model_record
    from training.sb3_models import load_model

    model = load_model("pretrained:generalist")
    base = config_from_dict(model_record("pretrained:generalist")[0]["config"])
    straight = base.replace(n_followers=2, formation="line", trajectory="straight", max_steps=200)
    circle = straight.replace(trajectory="circle", trajectory_scale=0.6)
    for config, same in ((straight, True), (circle, False)):
        own, oracle = (final_errors_m(model, config, 2, flag) for flag in (False, True))
        assert own.shape == oracle.shape == (2, 2) and np.isfinite(own).all() and np.isfinite(oracle).all()
        assert np.array_equal(own, oracle) == same
