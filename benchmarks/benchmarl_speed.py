"""Seconds per BenchMARL MAPPO iteration: the cascade task (the native batched env) against VMAS's simple_spread.

    OMP_NUM_THREADS=1 .venv-benchmarl/bin/python benchmarks/benchmarl_speed.py {cascade|vmas} [--agents 4]
        [--envs 10] [--frames 6000] [--iterations 4] [--minibatch-iters N]

Runs in the venv of the ``benchmarl`` extra (``bash .ci/benchmarl`` makes one; ``pip
install vmas`` there for the VMAS side). One MAPPO experiment on the CPU, BenchMARL's
default algorithm and MLP settings but for the frames per batch, the envs and (with
``--minibatch-iters``) the minibatch passes; prints one JSON line with BenchMARL's own
timers per iteration (collection, training, iteration, in seconds).
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
import time
from pathlib import Path

import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("env", choices=["cascade", "vmas"])
    parser.add_argument("--agents", type=int, default=4, help="followers (cascade) or agents (simple_spread)")
    parser.add_argument("--envs", type=int, default=10, help="envs per worker (the native env's batch)")
    parser.add_argument("--frames", type=int, default=6000, help="frames collected per iteration")
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--minibatch-iters", type=int, default=None, help="minibatch passes per iteration")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.env == "cascade":
        from cascade_env.benchmarl_task import CascadeFormationTask

        task = CascadeFormationTask.FORMATION.get_task({**CascadeFormationTask.FORMATION.get_from_yaml().config,
                                                        "n_followers": args.agents})
    else:
        from benchmarl.environments import VmasTask

        task = VmasTask.SIMPLE_SPREAD.get_from_yaml()
        task.config["n_agents"] = args.agents
    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.max_n_iters, config.max_n_frames = args.iterations, None
    config.on_policy_collected_frames_per_batch = args.frames
    config.on_policy_n_envs_per_worker = args.envs
    if args.minibatch_iters:
        config.on_policy_n_minibatch_iters = args.minibatch_iters
    config.evaluation = config.render = False
    config.loggers, config.create_json = ["csv"], False
    config.checkpoint_interval, config.checkpoint_at_end = 0, False
    with tempfile.TemporaryDirectory() as out:
        config.save_folder = out
        experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                                model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                                seed=0, config=config)
        t0 = time.perf_counter()
        experiment.run()
        wall = time.perf_counter() - t0
        scalars = {}
        for path in Path(out).rglob("scalars/*.csv"):
            with path.open() as f:
                scalars[path.stem] = [float(row[1]) for row in csv.reader(f)]
    group = list(experiment.group_map)[0]
    result = {"env": args.env, "agents": args.agents, "envs": args.envs, "frames": args.frames,
              "iterations": args.iterations,
              "obs_dim": int(experiment.observation_spec[group, "observation"].shape[-1]), "wall_s": round(wall, 2)}
    for key in ("timers_collection_time", "timers_training_time", "timers_iteration_time"):
        result[key.removeprefix("timers_")] = [round(x, 3) for x in scalars.get(key, [])]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
