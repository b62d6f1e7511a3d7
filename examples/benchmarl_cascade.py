"""MAPPO or IPPO from BenchMARL on the cascade formation task.

BenchMARL (Meta's multi-agent benchmarking library, on TorchRL) takes a task
as a :class:`benchmarl.environments.TaskClass`: this file defines one over the
PettingZoo parallel env through TorchRL's own ``PettingZooWrapper``, every
follower in one group (``"follower"``), continuous actions, and the global
state (:meth:`cascade_env.cascade_formation_v0.raw_env.state`) for MAPPO's
centralized critic. The task's config is any field of
:class:`~cascade_env.core.config.CascadeFormationConfig`.

Install BenchMARL beside this project with its own extra, ``pip install -e
".[benchmarl]"``: it pins TorchRL below 0.12, so it lives in an environment of
its own where the ``test`` extra's newer TorchRL is not needed.

Run it::

    python examples/benchmarl_cascade.py --algorithm mappo --iterations 100 --frames-per-batch 6000
    python examples/benchmarl_cascade.py --algorithm ippo --n-followers 4 --observe-plan

Outputs (CSV logs, checkpoints if asked) go to BenchMARL's experiment folder
under ``--out`` (default ``runs/benchmarl``).
"""

from __future__ import annotations

import argparse
import copy
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.environments.common import Task, TaskClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from torchrl.data import Composite
from torchrl.envs import EnvBase, PettingZooWrapper

import cascade_env
from cascade_env.core.config import CascadeFormationConfig

__all__ = ["CascadeFormationTaskClass", "CascadeFormationTask", "build_experiment", "main"]

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}


class CascadeFormationTaskClass(TaskClass):
    """The formation task for BenchMARL: ``config`` holds :class:`CascadeFormationConfig` fields."""

    def _env_config(self) -> dict[str, Any]:
        return copy.deepcopy(dict(self.config))

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        # One fleet per env: BenchMARL batches num_envs of them in a SerialEnv.
        config = self._env_config()
        return lambda: PettingZooWrapper(env=cascade_env.parallel_env(**config), use_mask=False, group_map=None,
                                         categorical_actions=False, return_state=True, seed=seed, device=device)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return CascadeFormationConfig(**self._env_config()).max_steps

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def _group_entries(self, env: EnvBase, keep: str) -> Composite:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != keep:
                    del spec[group][key]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._group_entries(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        # Every info value is a finite number under the same keys at every step (the env's info table).
        return self._group_entries(env, "info")

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.observation_spec["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "cascade_formation"


class CascadeFormationTask(Task):
    """BenchMARL's enum of this environment's tasks: one, the formation task (configured by its config)."""

    FORMATION = None

    @staticmethod
    def associated_class():
        return CascadeFormationTaskClass


def build_experiment(algorithm: str = "mappo", config: dict[str, Any] | None = None, iterations: int = 1,
                     frames_per_batch: int = 6000, envs_per_worker: int = 10, minibatch_size: int = 400,
                     minibatch_iters: int = 45, seed: int = 0, out: str | Path = "runs/benchmarl",
                     loggers: Sequence[str] = ("csv",)) -> Experiment:
    """A BenchMARL ``Experiment`` of ``algorithm`` (``mappo`` or ``ippo``) on the task of ``config``.

    BenchMARL's defaults (its YAML files) for the algorithm, the MLP models and the
    experiment, with the budget (``iterations`` of ``frames_per_batch`` frames),
    the sampling (``envs_per_worker`` fleets) and the minibatches set here;
    everything on the CPU, no evaluation rollouts and no rendering.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {sorted(ALGORITHMS)}, got {algorithm!r}")
    for name, value, low in (("iterations", iterations, 1), ("frames_per_batch", frames_per_batch, 1),
                             ("envs_per_worker", envs_per_worker, 1), ("minibatch_size", minibatch_size, 1),
                             ("minibatch_iters", minibatch_iters, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    config = dict(config or {})
    CascadeFormationConfig(**config)  # a bad field is refused here, naming it, before any worker starts
    task = CascadeFormationTask.FORMATION.get_task(config=config)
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
    parser.add_argument("--envs-per-worker", type=int, default=10, help="fleets sampled side by side")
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
