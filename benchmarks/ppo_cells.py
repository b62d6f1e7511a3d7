"""Benchmark: PPO from scratch (SB3, one policy shared by the followers) on the benchmark cells, against the expert.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ppo_cells.py [--out runs/ppo_cells] [--tasks benchmark]
        [--cells N4-grid-straight,...] [--seeds 0,1,2] [--timesteps 3000000] [--eval-episodes 200]
        [--figure docs/ppo_cells.png]

Each cell of the task set (default ``benchmark``: the default task, its path a
circle, its team N = 8, and one platoon of 8) is trained from scratch with the
shipped PPO settings for ``--timesteps`` SB3 timesteps (agent-steps: one a
follower a step) per seed, each run in ``OUT/<cell>/seed<S>`` as ``train ppo``
writes it. A run whose ``score.json`` is there is not run again, and one whose
``model.zip`` is there (a ``train ppo --out`` of the same cell and seed, say) is
scored, not trained: run disjoint ``--cells`` or ``--seeds`` in two processes,
then once more without them for the whole table. Every model and the expert
are scored on the same ``--eval-episodes`` seeded episodes (seeds 50000+).

Prints, per cell, each seed's success, collisions, time to formation, control
TV, mean return and train wall time, the median over the seeds and its ratio to
the expert's success; writes ``OUT/results.json`` and the learning curves
(mean training-episode return against agent-steps, the median over the seeds,
one line per cell) to ``--figure``. Target (the default task): PPO's median
success >= 0.90 of the expert's within 10 M agent-steps.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import time
from pathlib import Path

from cascade_env import CascadeFormationConfig
from cascade_env.io import write_json_atomic
from training.evaluation import evaluate_batched
from training.figures import plot_learning_curves
from training.ppo import train_ppo
from training.sb3_models import load_model
from training.tasks import config_for, load_task_set

EVAL_SEED = 50_000  # held-out episodes, the same for every policy
FIGURES = ("success_rate", "collision_rate", "mean_time_to_formation_s", "mean_control_total_variation",
           "mean_return")


def _figures(summary: dict) -> dict:
    return {key: summary[key] for key in FIGURES}


def run_seed(config: CascadeFormationConfig, folder: Path, seed: int, timesteps: int, episodes: int) -> dict:
    """One seed's scores (trained, or an existing ``model.zip`` scored), kept in ``folder/score.json``."""
    done = folder / "score.json"
    if done.exists():
        return json.loads(done.read_text())
    wall = None
    if not (folder / "model.zip").exists():
        t0 = time.perf_counter()
        train_ppo(config, folder, timesteps, seed=seed, progress_bar=False, eval_episodes=0)
        wall = time.perf_counter() - t0
    summary = evaluate_batched(config, load_model(folder / "model.zip"), episodes, seed=EVAL_SEED)["summary"]
    row = {"seed": seed, **_figures(summary), "train_wall_s": wall}
    write_json_atomic(done, row)
    return row


def curve(folder: Path) -> tuple[list[int], list[float]]:
    """``(agent-steps, mean training-episode return)`` of a run's ``progress.csv``."""
    with (folder / "progress.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("rollout/ep_rew_mean")]
    return [int(r["time/total_timesteps"]) for r in rows], [float(r["rollout/ep_rew_mean"]) for r in rows]


def median_curve(curves: list[tuple[list[int], list[float]]]) -> tuple[list[int], list[float]]:
    """The seeds' median return at each logged step that every seed has."""
    length = min(len(x) for x, _ in curves)
    return curves[0][0][:length], [statistics.median(y[i] for _, y in curves) for i in range(length)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/ppo_cells")
    parser.add_argument("--tasks", default="benchmark", help="a task-set preset or file (default: benchmark)")
    parser.add_argument("--cells", default=None, help="comma-separated cell names of the set (default: all)")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--timesteps", type=int, default=3_000_000, help="SB3 timesteps (agent-steps) per run")
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--figure", default=None, help="learning curves (.png); default OUT/curves.png")
    args = parser.parse_args()
    task_set = load_task_set(args.tasks)
    cells = task_set.cells
    if args.cells:
        wanted = args.cells.split(",")
        unknown = sorted(set(wanted) - set(task_set.cell_names))
        if unknown:
            parser.error(f"argument --cells: {unknown} not in {task_set.name!r}, whose cells are {task_set.cell_names}")
        cells = tuple(c for c in cells if c.name in wanted)
    seeds = [int(s) for s in args.seeds.split(",")]
    out = Path(args.out)
    results: dict = {"tasks": task_set.name, "timesteps": args.timesteps, "eval_episodes": args.eval_episodes,
                     "eval_seed": EVAL_SEED, "cells": {}}
    curves = {}
    for cell in cells:
        config = config_for(cell, CascadeFormationConfig())
        folder = out / cell.name
        expert_file = folder / "expert.json"
        if expert_file.exists():
            expert = json.loads(expert_file.read_text())
        else:
            expert = _figures(evaluate_batched(config, "expert", args.eval_episodes, seed=EVAL_SEED)["summary"])
            write_json_atomic(expert_file, expert)
        runs = [run_seed(config, folder / f"seed{seed}", seed, args.timesteps, args.eval_episodes) for seed in seeds]
        median = {key: statistics.median(r[key] for r in runs if r[key] is not None)
                  if any(r[key] is not None for r in runs) else None for key in FIGURES}
        ratio = median["success_rate"] / expert["success_rate"] if expert["success_rate"] else None
        results["cells"][cell.name] = {"expert": expert, "seeds": runs, "median": median,
                                       "success_vs_expert": ratio}
        write_json_atomic(out / "results.json", results)
        curves[cell.name] = median_curve([curve(folder / f"seed{seed}") for seed in seeds])
        print(f"\n{cell.name}  (expert: success {expert['success_rate']:.3f}, collisions "
              f"{expert['collision_rate']:.3f}, {expert['mean_time_to_formation_s']:.1f} s, "
              f"TV {expert['mean_control_total_variation']:.0f})")
        print("seed  success  collisions  t_form [s]  TV    return   train wall [s]")
        for r in runs + [{"seed": "med", **median, "train_wall_s": None}]:
            t, wall = r["mean_time_to_formation_s"], r["train_wall_s"]
            print(f"{r['seed']!s:<5} {r['success_rate']:>7.3f} {r['collision_rate']:>11.3f} "
                  f"{'-' if t is None else f'{t:.1f}':>11} {r['mean_control_total_variation']:>5.0f} "
                  f"{r['mean_return']:>8.1f} {'-' if wall is None else f'{wall:.0f}':>15}")
        print(f"median success vs the expert's: {ratio:.3f}" if ratio is not None else "the expert never succeeds")
    figure = Path(args.figure) if args.figure else out / "curves.png"
    plot_learning_curves(curves, figure, "SB3 timesteps (agent-steps)", "mean training-episode return",
                         f"PPO from scratch, median of seeds {args.seeds}")
    print(f"\nwrote {out / 'results.json'} and {figure}")


if __name__ == "__main__":
    main()
