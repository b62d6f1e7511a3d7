"""Benchmark: RL from scratch on the benchmark cells, against the expert: PPO (SB3), MAPPO and IPPO (BenchMARL).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/rl_cells.py --algorithms ppo [--out runs/rl_cells]
        [--tasks benchmark] [--cells N4-grid-straight,...] [--seeds 0,1,2] [--agent-steps 3000000]
        [--eval-episodes 200] [--figure OUT/curves.png]
    OMP_NUM_THREADS=1 .venv-benchmarl/bin/python benchmarks/rl_cells.py --algorithms mappo,ippo [...]
        [--frames-per-batch 6000] [--envs-per-worker 10] [--minibatch-size 400] [--minibatch-iters 45]

Each cell of the task set (default ``benchmark``: the default task, its path a
circle, its team N = 8, and one platoon of 8) is learned from scratch per seed
with a fixed budget of ``--agent-steps`` (one a follower a step):

* ``ppo``: ``train ppo`` with the shipped settings (SB3, one policy shared by the
  followers; ``--agent-steps`` SB3 timesteps), in the main venv;
* ``mappo``, ``ippo``: BenchMARL's algorithms with their YAML defaults, on the
  native batched TorchRL env (``cascade_env.benchmarl_task``; ``--agent-steps / N``
  frames, in iterations of ``--frames-per-batch``), in the ``benchmarl`` extra's venv
  (``bash .ci/benchmarl`` makes one). The deterministic policy is scored.

A run goes to ``OUT/<cell>/<algorithm>/seed<S>``; one whose ``score.json`` is
there is not run again, and a PPO run whose ``model.zip`` is there (a ``train ppo
--out`` of the same cell and seed) is scored, not trained. So the algorithms run
in their own venvs, and disjoint ``--cells`` or ``--seeds`` in parallel processes,
into one ``OUT``; a last run prints the whole table. Every policy and the expert
are scored on the same ``--eval-episodes`` seeded episodes (seeds 50000+).

Prints, per cell, every run found in ``OUT`` (success, collisions, time to
formation, control TV, mean return, train wall time), each algorithm's median
over its seeds and its ratio to the expert's success; writes ``OUT/results.json``
and the learning curves (mean reward per agent-step against agent-steps, each
algorithm's median over the seeds, a line per cell and algorithm) to
``--figure``. Target (the default task): PPO's median success >= 0.90 of the
expert's within 10 M agent-steps.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env import CascadeFormationConfig
from cascade_env.io import write_json_atomic
from training.evaluation import evaluate_batched
from training.tasks import TaskCell, config_for, load_task_set

ALGORITHMS = ("ppo", "mappo", "ippo")
EVAL_SEED = 50_000  # held-out episodes, the same for every policy
FIGURES = ("success_rate", "collision_rate", "mean_time_to_formation_s", "mean_control_total_variation",
           "mean_return")
ROOT = Path(__file__).resolve().parents[1]


def _figures(summary: dict) -> dict:
    return {key: summary[key] for key in FIGURES}


def ppo_curve(folder: Path) -> dict:
    """Mean reward per agent-step against agent-steps, from a PPO run's ``progress.csv``."""
    with (folder / "progress.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("rollout/ep_rew_mean") and r.get("rollout/ep_len_mean")]
    return {"agent_steps": [int(r["time/total_timesteps"]) for r in rows],
            "reward_per_step": [float(r["rollout/ep_rew_mean"]) / float(r["rollout/ep_len_mean"]) for r in rows]}


def run_ppo(config: CascadeFormationConfig, folder: Path, seed: int, agent_steps: int, episodes: int) -> dict:
    """PPO (SB3) trained from scratch in ``folder`` (or its ``model.zip`` there scored), its scores."""
    from training.ppo import train_ppo
    from training.sb3_models import load_model

    wall = None
    if not (folder / "model.zip").exists():
        t0 = time.perf_counter()
        train_ppo(config, folder, agent_steps, seed=seed, progress_bar=False, eval_episodes=0)
        wall = time.perf_counter() - t0
    summary = evaluate_batched(config, load_model(folder / "model.zip"), episodes, seed=EVAL_SEED)["summary"]
    return {"seed": seed, **_figures(summary), "train_wall_s": wall, "curve": ppo_curve(folder)}


class TorchRLPolicy:
    """A TorchRL policy over the group ``"follower"`` as a function of the observations ``(B, N, D)``, deterministic."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.__name__ = type(policy).__name__

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32))
        td = TensorDict({"follower": TensorDict({"observation": obs}, batch_size=obs.shape[:2])},
                        batch_size=obs.shape[:1])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.policy(td).get(("follower", "action")).numpy()


def run_benchmarl(algorithm: str, cell: TaskCell, config: CascadeFormationConfig, folder: Path, seed: int,
                  agent_steps: int, episodes: int, args: argparse.Namespace) -> dict:
    """BenchMARL's ``algorithm`` trained from scratch on the cell, its deterministic policy's scores."""
    spec = importlib.util.spec_from_file_location("benchmarl_cascade", ROOT / "examples" / "benchmarl_cascade.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    fields = {"n_followers": cell.n_followers, "formation": cell.formation, "trajectory": cell.trajectory,
              "mirror_trajectory": cell.mirrored, "trajectory_scale": cell.scale}
    frames = math.ceil(agent_steps / cell.n_followers)
    iterations = max(1, math.ceil(frames / args.frames_per_batch))
    experiment = example.build_experiment(algorithm, fields, iterations, args.frames_per_batch,
                                          args.envs_per_worker, args.minibatch_size, args.minibatch_iters,
                                          seed=seed, out=folder)
    t0 = time.perf_counter()
    experiment.run()
    wall = time.perf_counter() - t0
    scalars = next(Path(experiment.folder_name).rglob("scalars"))
    with (scalars / "collection_reward_reward_mean.csv").open() as f:
        reward = [float(row[1]) for row in csv.reader(f)]
    per_iteration = args.frames_per_batch * cell.n_followers
    summary = evaluate_batched(config, TorchRLPolicy(experiment.policy), episodes, seed=EVAL_SEED)["summary"]
    return {"seed": seed, **_figures(summary), "train_wall_s": wall, "agent_steps": iterations * per_iteration,
            "curve": {"agent_steps": [(i + 1) * per_iteration for i in range(len(reward))],
                      "reward_per_step": reward}}


def median_curve(curves: list[dict]) -> tuple[list[int], list[float]]:
    """The seeds' median reward per agent-step at each logged point that every seed has."""
    length = min(len(c["agent_steps"]) for c in curves)
    return (curves[0]["agent_steps"][:length],
            [statistics.median(c["reward_per_step"][i] for c in curves) for i in range(length)])


def _median(runs: list[dict]) -> dict:
    return {key: statistics.median(r[key] for r in runs if r[key] is not None)
            if any(r[key] is not None for r in runs) else None for key in FIGURES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithms", default="ppo", help=f"comma-separated, of {', '.join(ALGORITHMS)}")
    parser.add_argument("--out", default="runs/rl_cells")
    parser.add_argument("--tasks", default="benchmark", help="a task-set preset or file (default: benchmark)")
    parser.add_argument("--cells", default=None, help="comma-separated cell names of the set (default: all)")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--agent-steps", type=int, default=3_000_000, help="budget per run (default 3 M)")
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--frames-per-batch", type=int, default=6000, help="BenchMARL: frames an iteration")
    parser.add_argument("--envs-per-worker", type=int, default=10, help="BenchMARL: fleets in the batched env")
    parser.add_argument("--minibatch-size", type=int, default=400, help="BenchMARL: frames a minibatch")
    parser.add_argument("--minibatch-iters", type=int, default=45, help="BenchMARL: minibatch passes an iteration")
    parser.add_argument("--figure", default=None, help="learning curves (.png); default OUT/curves.png")
    args = parser.parse_args()
    algorithms = args.algorithms.split(",")
    if not algorithms or set(algorithms) - set(ALGORITHMS):
        parser.error(f"argument --algorithms: expected some of {list(ALGORITHMS)}, got {args.algorithms!r}")
    for name in ("agent_steps", "eval_episodes", "frames_per_batch", "envs_per_worker", "minibatch_size",
                 "minibatch_iters"):
        if getattr(args, name) < 1:
            parser.error(f"argument --{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}")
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
    for cell in cells:  # train and score what is asked and not there yet
        config = config_for(cell, CascadeFormationConfig())
        expert_file = out / cell.name / "expert.json"
        if not expert_file.exists():
            expert = evaluate_batched(config, "expert", args.eval_episodes, seed=EVAL_SEED)["summary"]
            write_json_atomic(expert_file, _figures(expert))
        for algorithm in algorithms:
            for seed in seeds:
                folder = out / cell.name / algorithm / f"seed{seed}"
                if (folder / "score.json").exists():
                    continue
                row = (run_ppo(config, folder, seed, args.agent_steps, args.eval_episodes) if algorithm == "ppo"
                       else run_benchmarl(algorithm, cell, config, folder, seed, args.agent_steps,
                                          args.eval_episodes, args))
                write_json_atomic(folder / "score.json", row)
    table(out, task_set, args)


def table(out: Path, task_set: Any, args: argparse.Namespace) -> None:
    """The table of every run in ``out`` for the set's cells; ``results.json`` and the curves."""
    from training.figures import plot_learning_curves

    results: dict = {"tasks": task_set.name, "eval_episodes": args.eval_episodes, "eval_seed": EVAL_SEED, "cells": {}}
    curves = {}
    for cell in task_set.cells:
        expert_file = out / cell.name / "expert.json"
        if not expert_file.exists():
            continue
        expert = json.loads(expert_file.read_text())
        entry: dict = {"expert": expert, "algorithms": {}}
        print(f"\n{cell.name}  (expert: success {expert['success_rate']:.3f}, collisions "
              f"{expert['collision_rate']:.3f}, {expert['mean_time_to_formation_s']:.1f} s, "
              f"TV {expert['mean_control_total_variation']:.0f})")
        print("algorithm seed  success  collisions  t_form [s]  TV    return   train wall [s]")
        for algorithm in ALGORITHMS:
            runs = [json.loads(p.read_text()) for p in sorted((out / cell.name / algorithm).glob("seed*/score.json"))]
            if not runs:
                continue
            median = _median(runs)
            ratio = median["success_rate"] / expert["success_rate"] if expert["success_rate"] else None
            entry["algorithms"][algorithm] = {"seeds": runs, "median": median, "success_vs_expert": ratio}
            for r in runs + [{"seed": "med", **median, "train_wall_s": None}]:
                t, wall = r["mean_time_to_formation_s"], r["train_wall_s"]
                print(f"{algorithm:<9} {r['seed']!s:<5} {r['success_rate']:>7.3f} {r['collision_rate']:>11.3f} "
                      f"{'-' if t is None else f'{t:.1f}':>11} {r['mean_control_total_variation']:>5.0f} "
                      f"{r['mean_return']:>8.1f} {'-' if wall is None else f'{wall:.0f}':>15}")
            print(f"{algorithm}: median success vs the expert's "
                  + ("-" if ratio is None else f"{ratio:.3f}") + f" ({len(runs)} seeds)")
            curves[f"{cell.name} {algorithm}"] = median_curve([r["curve"] for r in runs])
        results["cells"][cell.name] = entry
    write_json_atomic(out / "results.json", results)
    figure = Path(args.figure) if args.figure else out / "curves.png"
    if curves:
        plot_learning_curves(curves, figure, "agent-steps", "mean reward per agent-step",
                             "RL from scratch, median over seeds")
    print(f"\nwrote {out / 'results.json'}" + (f" and {figure}" if curves else ""))


if __name__ == "__main__":
    main()
