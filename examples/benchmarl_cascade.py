"""MAPPO or IPPO from BenchMARL on the cascade formation task.

BenchMARL (Meta's multi-agent benchmarking library, on TorchRL) takes a task
as a :class:`benchmarl.environments.TaskClass`: the package's own,
:mod:`cascade_env.benchmarl_task`, runs on the native batched TorchRL env
(:func:`cascade_env.torchrl.make_env`: ``--envs-per-worker`` fleets in one env
of ``batch_size=[B]``, stepped as whole arrays), every follower in one group
(``"follower"``), continuous actions, and the global ``"state"`` for MAPPO's
centralized critic. The task's config is any field of
:class:`~cascade_env.core.config.CascadeFormationConfig` (and ``info_keys``).

Install BenchMARL beside this project with its own extra, in an environment of
its own (it pins TorchRL below 0.12, the ``test`` extra takes a newer one):
``pip install torch==2.13.0`` first for the CPU build, then ``pip install -e
".[benchmarl]"`` (``.ci/benchmarl`` does both in ``.venv-benchmarl``).

Run it::

    python examples/benchmarl_cascade.py --algorithm mappo --iterations 100 --frames-per-batch 6000
    python examples/benchmarl_cascade.py --algorithm ippo --n-followers 4 --observe-plan

Outputs (CSV logs, checkpoints if asked) go to BenchMARL's experiment folder
under ``--out`` (default ``runs/benchmarl``). The same task through BenchMARL's
hydra configs: ``python -m cascade_env.benchmarl_task algorithm=mappo experiment.loggers=[csv]``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from cascade_env.benchmarl_task import CascadeFormationClass, CascadeFormationTask

__all__ = ["CascadeFormationClass", "CascadeFormationTask", "build_experiment", "main"]

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}


def build_experiment(algorithm: str = "mappo", config: dict[str, Any] | None = None, iterations: int = 1,
                     frames_per_batch: int = 6000, envs_per_worker: int = 10, minibatch_size: int = 400,
                     minibatch_iters: int = 45, seed: int = 0, out: str | Path = "runs/benchmarl",
                     loggers: Sequence[str] = ("csv",)) -> Experiment:
    """A BenchMARL ``Experiment`` of ``algorithm`` (``mappo`` or ``ippo``) on the task of ``config``.

    BenchMARL's defaults (its YAML files) for the algorithm, the MLP models and the
    experiment, with the budget (``iterations`` of ``frames_per_batch`` frames),
    the sampling (``envs_per_worker`` fleets, one batched env) and the minibatches set here;
    everything on the CPU, no evaluation rollouts and no rendering.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {sorted(ALGORITHMS)}, got {algorithm!r}")
    for name, value, low in (("iterations", iterations, 1), ("frames_per_batch", frames_per_batch, 1),
                             ("envs_per_worker", envs_per_worker, 1), ("minibatch_size", minibatch_size, 1),
                             ("minibatch_iters", minibatch_iters, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    # The task's YAML defaults with ``config`` over them; a bad field is refused here, naming it.
    task = CascadeFormationTask.FORMATION.get_from_yaml()
    task = CascadeFormationTask.FORMATION.get_task(config={**task.config, **(config or {})})
    experiment_config = ExperimentConfig.get_from_yaml()
    experiment_config.sampling_device = experiment_config.train_device = experiment_config.buffer_device = "cpu"
    experiment_config.max_n_iters = iterations
    experiment_config.max_n_frames = None
    experiment_config.on_policy_collected_frames_per_batch = frames_per_batch
    experiment_config.on_policy_n_envs_per_worker = envs_per_worker
    experiment_config.on_policy_minibatch_size = minibatch_size
    experiment_config.on_policy_n_minibatch_iters = minibatch_iters
    experiment_config.evaluation = False
    experiment_config.render = False
    experiment_config.loggers = list(loggers)
    experiment_config.create_json = False
    experiment_config.checkpoint_interval = 0
    experiment_config.checkpoint_at_end = False
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    experiment_config.save_folder = str(out)
    return Experiment(task=task, algorithm_config=ALGORITHMS[algorithm].get_from_yaml(),
                      model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                      seed=seed, config=experiment_config)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="mappo")
    parser.add_argument("--iterations", type=int, default=100, help="collection-and-training iterations")
    parser.add_argument("--frames-per-batch", type=int, default=6000, help="env steps collected per iteration")
    parser.add_argument("--envs-per-worker", type=int, default=10, help="fleets in the one batched env sampled")
    parser.add_argument("--n-followers", type=int, default=None, help="followers N (default: the config's)")
    parser.add_argument("--max-steps", type=int, default=None, help="episode length in steps (default: the config's)")
    parser.add_argument("--observe-plan", action="store_true", help="observe the cascade plan")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/benchmarl", help="BenchMARL's save folder (default: %(default)s)")
    args = parser.parse_args(argv)
    config = {k: v for k, v in (("n_followers", args.n_followers), ("max_steps", args.max_steps),
                                ("observe_plan", args.observe_plan or None)) if v is not None}
    try:
        experiment = build_experiment(args.algorithm, config, args.iterations, args.frames_per_batch,
                                      args.envs_per_worker, seed=args.seed, out=args.out)
    except (ValueError, TypeError) as exc:
        parser.error(str(exc))
    experiment.run()
    print(f"wrote {experiment.folder_name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
