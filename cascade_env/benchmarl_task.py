"""The formation task for BenchMARL, on the native batched TorchRL env (:mod:`cascade_env.torchrl`).

BenchMARL (Meta's multi-agent benchmarking library on TorchRL) takes a task as
a :class:`~benchmarl.environments.common.TaskClass` made by a
:class:`~benchmarl.environments.common.Task` enum. Here both are this
package's: :class:`CascadeFormationTask` (one member, ``FORMATION``) and
:class:`CascadeFormationClass`, whose env is one
:func:`~cascade_env.torchrl.make_env` of ``batch_size=[num_envs]`` (BenchMARL
then samples it as it is, with no ``SerialEnv`` of single envs), every follower
in one group, ``"follower"``, continuous actions, the global ``"state"`` for
the centralized critics of MAPPO, MASAC, MADDPG, and the infos beside the
observation, logged by BenchMARL as ``collection/follower/info/<key>``.

The task's config is the keywords of :func:`~cascade_env.torchrl.make_env`:
any :class:`~cascade_env.core.config.CascadeFormationConfig` field, and
``info_keys``; and ``render``, for evaluation videos (:class:`CascadeFormationClass`).
Its defaults are ``conf/task/cascade_formation/formation.yaml`` beside this
module. Install with the project's ``benchmarl`` extra (``pip install
torch==2.13.0`` first where the CPU build is wanted, then ``pip install -e
".[benchmarl]"``).

From Python, BenchMARL's ``Experiment`` API::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from cascade_env.benchmarl_task import CascadeFormationTask

    task = CascadeFormationTask.FORMATION.get_from_yaml()      # the YAML defaults
    task = CascadeFormationTask.FORMATION.get_task({"n_followers": 6, "max_steps": 400})  # or a config
    config = ExperimentConfig.get_from_yaml()
    config.loggers = ["csv"]  # BenchMARL's defaults add wandb, which the extra does not install
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
               critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=config).run()

From the command line, through hydra as BenchMARL's ``benchmarl/run.py`` does
(its experiment, algorithm and model configs, this package's task config)::

    python -m cascade_env.benchmarl_task algorithm=mappo experiment.loggers=[csv] \\
        task.n_followers=6 task.max_steps=400 "+task.dtype=float32"

BenchMARL's own ``benchmarl/run.py`` finds tasks in its registry
(``benchmarl.environments.task_config_registry``), filled from its own list
of environments when it is imported; an external package's task is not in it.
:func:`register` puts this one there (as ``cascade_formation/formation``), and
this module's entry point calls it, then runs the same code as ``run.py``
with this package's ``conf`` folder ahead of BenchMARL's on hydra's search
path. A script of one's own that calls BenchMARL's ``load_experiment_from_hydra``
does the same: ``register()`` first, and ``hydra.searchpath`` naming
``pkg://benchmarl.conf`` and this package's ``conf`` folder.
"""

from __future__ import annotations

import copy
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from benchmarl.environments import task_config_registry
from benchmarl.environments.common import Task, TaskClass
from benchmarl.utils import _read_yaml_config
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from .torchrl import GROUP, CascadeFormationTorchRLEnv, make_env

__all__ = ["CascadeFormationClass", "CascadeFormationTask", "ENV_NAME", "CONF_DIR", "TASK_YAML", "register",
           "main"]

ENV_NAME = "cascade_formation"
CONF_DIR = Path(__file__).resolve().parent / "conf"
TASK_YAML = CONF_DIR / "task" / ENV_NAME / "formation.yaml"
PRIMARY_CONFIG = "benchmarl_config"  # CONF_DIR / f"{PRIMARY_CONFIG}.yaml": the hydra entry point's defaults


def _tuples(value: Any) -> Any:
    """YAML's and hydra's lists as the tuples the config's fields take (``formation_variants``, slot tables)."""
    if isinstance(value, (list, tuple)):
        return tuple(_tuples(v) for v in value)
    return value


def _base(env: EnvBase) -> CascadeFormationTorchRLEnv:
    """The native env under BenchMARL's ``TransformedEnv`` (or the env itself)."""
    while not isinstance(env, CascadeFormationTorchRLEnv) and hasattr(env, "base_env"):
        env = env.base_env
    if not isinstance(env, CascadeFormationTorchRLEnv):
        raise TypeError(f"expected a CascadeFormationTorchRLEnv (or a TransformedEnv of one), got {type(env).__name__}")
    return env


class CascadeFormationClass(TaskClass):
    """The formation task: ``config`` holds :func:`~cascade_env.torchrl.make_env`'s keywords.

    Those are :class:`~cascade_env.core.config.CascadeFormationConfig` fields and
    ``info_keys`` (default :data:`~cascade_env.torchrl.DEFAULT_INFO_KEYS`); besides
    them, ``render`` (default ``False``) makes :meth:`has_render` true, for
    evaluation videos of env 0 (:meth:`render_callback`) with a logger that can
    write them (wandb: BenchMARL's CSV logger needs ``torchvision.io.write_video``,
    which torchvision 0.28 has no more). A bad
    field or value is refused when the task is made (``ValueError``/``TypeError``
    naming it), before BenchMARL builds any env.
    """

    def __init__(self, name: str, config: dict[str, Any] | None) -> None:
        super().__init__(name, config)
        self.config = dict(self.config)
        make_env(num_envs=1, **self._env_kwargs()).close()  # refuse a bad config now, naming the field

    def _env_kwargs(self) -> dict[str, Any]:
        """The config as :func:`make_env`'s keywords (less ``render``), its lists (YAML's, hydra's) as tuples."""
        kwargs = {k: _tuples(v) for k, v in copy.deepcopy(self.config).items() if k != "render"}
        if kwargs.get("info_keys", ()) is None:
            kwargs["info_keys"] = ()
        return kwargs

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        # One batched env of num_envs fleets: BenchMARL samples it as it is (batch_size [num_envs]).
        config = self._env_kwargs()
        return lambda: make_env(num_envs=num_envs, seed=seed, device=device, **config)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        # The config's ``render`` (default False): BenchMARL's CSV logger writes a video as mp4 through
        # torchvision.io.write_video, which torchvision 0.28 (the release of torch 2.13) no longer has, so an
        # evaluation with videos fails there; wandb's logger takes them (render_callback draws env 0).
        return bool(self.config.get("render", False))

    def max_steps(self, env: EnvBase) -> int:
        # The config's, resolved (max_steps None is the episode-budget rule).
        return int(_base(env).config.max_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return copy.deepcopy(_base(env).group_map)

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            if "info" in spec[group].keys():
                del spec[(group, "info")]
        del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        del spec["state"]
        groups = self.group_map(env)
        for group in groups:
            del spec[(group, "observation")]
        if not any("info" in spec[group].keys() for group in groups):
            return None
        return spec

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return ENV_NAME

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """The fleet-wide infos at the ends of the episodes that ended in ``batch``: ``collection/episode/<key>``.

        BenchMARL logs every info's mean over all steps; for ``success``,
        ``collided``, ``formation_reached`` (flags that hold at an episode's end)
        and the other fleet-wide ones, the value at the end is the one to read.
        """
        info = batch.get(("next", GROUP, "info"), None)
        if info is None:
            return {}
        done = batch.get(("next", "done"))[..., 0]  # (..., 1) per fleet, without the agent dim
        if not done.any():
            return {}
        out = {}
        for key in ("success", "collided", "formation_reached", "mean_formation_error_m", "time_to_formation_s",
                    "min_pair_distance_m"):
            if key in info.keys():
                value = info.get(key)[..., 0, 0][done].to(torch.float32)  # follower 0: the same for every one
                value = value[torch.isfinite(value)]
                if value.numel():
                    out[f"collection/episode/{key}"] = value.mean().item()
        return out

    @staticmethod
    def render_callback(experiment: Any, env: EnvBase, data: TensorDictBase) -> torch.Tensor:
        """Env 0's frame, ``(H, W, 3)`` uint8, ``H = W = render_size_px`` of the config.

        BenchMARL keeps one frame per step of an evaluation rollout (up to
        ``max_steps``): set the config's ``render_size_px`` small, or
        ``experiment.render=False``, for long episodes.
        """
        base = _base(env)
        renderer = getattr(base, "_benchmarl_renderer", None)
        if renderer is None:
            from .rendering import FleetRenderer
            renderer = FleetRenderer(base.config)
            base._benchmarl_renderer = renderer
        return torch.from_numpy(renderer.draw(base.task, b=0))


class CascadeFormationTask(Task):
    """BenchMARL's enum of this environment's tasks: one, ``FORMATION``, configured by its config.

    ``get_from_yaml()`` reads :data:`TASK_YAML` (this package's defaults, not a
    file in BenchMARL's own ``conf`` folder); ``get_task(config)`` takes a dict.
    """

    FORMATION = None

    @staticmethod
    def associated_class():
        return CascadeFormationClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        return self.get_task(config=_read_yaml_config(str(TASK_YAML if path is None else path)))


def register() -> None:
    """Put the task in BenchMARL's registry as ``cascade_formation/formation``, for ``load_experiment_from_hydra``."""
    for task in CascadeFormationTask:
        task_config_registry[f"{ENV_NAME}/{task.name.lower()}"] = task


def main(argv: Sequence[str] | None = None) -> None:
    """BenchMARL's ``run.py`` with this task registered and this package's ``conf`` first on hydra's search path.

    ``argv``: hydra's overrides (default ``sys.argv[1:]``), e.g. ``algorithm=ippo task.n_followers=6``.
    """
    import warnings

    import hydra
    from benchmarl.hydra_config import load_experiment_from_hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import DictConfig, OmegaConf

    register()
    # BenchMARL looks for a TaskConfig dataclass in its own package and warns that there is none: the task
    # checks its config itself (CascadeFormationClass refuses a bad field, naming it).
    warnings.filterwarnings("ignore", message="TaskConfig python dataclass not found")

    @hydra.main(version_base=None, config_path=str(CONF_DIR), config_name=PRIMARY_CONFIG)
    def run(cfg: DictConfig) -> None:
        choices = HydraConfig.get().runtime.choices
        print(f"\nAlgorithm: {choices.algorithm}, Task: {choices.task}")
        print("\nLoaded config:\n")
        print(OmegaConf.to_yaml(cfg))
        experiment = load_experiment_from_hydra(cfg, task_name=choices.task)
        experiment.run()

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    run()


if __name__ == "__main__":
    main()
