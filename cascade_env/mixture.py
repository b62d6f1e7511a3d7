"""A task mixture for stable-baselines3: several configs side by side in one ``VecEnv`` (needs the ``train`` extra).

:class:`TaskMixtureVecEnv` holds one batched view of :mod:`cascade_env.sb3` per
task (config): a :class:`~cascade_env.sb3.FollowerVecEnv` (``view="shared"``,
one SB3 slot per (fleet, follower)) or a :class:`~cascade_env.sb3.FormationVecEnv`
(``view="central"``, one slot per fleet). Each task is a sub-batch stepped
whole-array by its own view; the mixture concatenates their slots in task
order, so one policy (parameter sharing) learns from every team size,
formation and leader path at once. The only Python loop per step is the one
over the tasks.

A mixture needs one observation layout for all its tasks (the same
``observe_plan``, ``observe_last_action`` and ``n_neighbours``), and the
central view needs one team size too: a config that differs is refused,
naming both tasks and their layouts. What the entries *mean* (their scales,
``obs_distance_scale_m`` and ``obs_fine_scale_m``, and the action limits) is
each config's own.

Seeding follows SB3's convention, slot ``i`` of ``seed(s)`` gets ``s + i``:
task ``k`` is seeded ``s + o_k``, ``o_k`` the slots of the tasks before it, so
it runs exactly as its own view seeded ``s + o_k`` would (the same
observations, rewards, dones and infos, through every autoreset), and fleet
``b`` of it starts as ``CascadeFormation-v1`` ``reset(seed=s + o_k + b)``. At an
episode's end each of its slots' infos holds, beside the view's own
(``terminal_observation``, ``TimeLimit.truncated``, the episode's figures),
``task_index`` (``k``) and ``task`` (the task's name; for a config with
formation or path variants, the name of the cell the episode drew, and the
view's ``variant``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .core.config import CascadeFormationConfig, cell_name, variants_name
from .core.task import observation_layout
from .sb3 import EpisodeHooks, FollowerVecEnv, FormationVecEnv
from .single import check_seed
from .vector import check_batched_action

__all__ = ["TaskMixtureVecEnv", "task_name", "MIXTURE_VIEWS"]

MIXTURE_VIEWS = ("shared", "central")


def task_name(config: CascadeFormationConfig) -> str:
    """A task's name from its config: ``N<followers>-<formation>-<trajectory>`` (``N4-grid-straight``).

    A mirrored path adds ``-mirrored`` (``N4-grid-circle-mirrored``), a scaled one
    ``-x<scale>`` (``N4-grid-circle-x0.67``). Custom slots
    (a formation given as coordinates) are named ``custom``. Names
    of formations and trajectories use underscores, so ``-`` separates the parts.
    A config with formation or path variants is named by all of them, ``/`` between
    (``N4-grid/wedge-straight/circle-mirrored``).
    """
    if config.n_variants > 1:
        return variants_name(config.n_followers, config.formation_names, config.paths)
    formation = config.formation if isinstance(config.formation, str) else "custom"
    return cell_name(config.n_followers, formation, config.trajectory, config.mirror_trajectory,
                     config.trajectory_scale)


def _layout_difference(a: list[str], b: list[str]) -> str:
    only_a = [name for name in a if name not in b]
    only_b = [name for name in b if name not in a]
    if not only_a and not only_b:
        return "the same entries in another order"
    return f"only the first has {only_a[:6]}{' ...' if len(only_a) > 6 else ''}, " \
           f"only the second {only_b[:6]}{' ...' if len(only_b) > 6 else ''}"


class TaskMixtureVecEnv(VecEnv):
    """Several tasks' batched SB3 views as one ``VecEnv``: slots of task 0, then task 1, ...

    Args:
        tasks: the configs, one per task (at least one).
        fleets_per_task: fleets (parallel episodes) of every task, an int >= 1, or
            one such int per task.
        view: ``"shared"`` (one slot per (fleet, follower), observation ``(D,)``,
            action ``(2,)``) or ``"central"`` (one slot per fleet, ``(N D,)`` and
            ``(2 N,)``, for tasks of one team size).
        names: a name per task (distinct strings); by default :func:`task_name`,
            ``#2``, ``#3``, ... added to repeats.
        episode_hooks: ``episode_hooks(k, config)`` gives task ``k``'s view its
            :class:`~cascade_env.sb3.EpisodeHooks` (fresh instances: one serves one
            view); ``None`` for none.

    Attributes:
        configs: the tasks' configs, in order.
        task_names: their names.
        envs: each task's own view (a ``FollowerVecEnv`` or ``FormationVecEnv``).
        fleets_per_task: fleets of each task.
        slices: slot range of each task, ``slice(o_k, o_k + slots_k)``.
        slot_task: ``(num_envs,)`` the task index of every slot.
        obs_dim: entries of one agent's observation (the same for every task).

    Raises ``ValueError`` for no tasks, a fleet count that is not an int >= 1,
    an unknown view, names that are not distinct strings, or tasks whose
    observations (or, central, team sizes) differ.
    """

    def __init__(self, tasks: Sequence[CascadeFormationConfig], fleets_per_task: int | Sequence[int],
                 view: str = "shared", names: Sequence[str] | None = None,
                 episode_hooks: Callable[[int, CascadeFormationConfig], Sequence[EpisodeHooks]] | None = None
                 ) -> None:
        if isinstance(tasks, CascadeFormationConfig) or not isinstance(tasks, Sequence) or len(tasks) == 0:
            raise ValueError(f"tasks must be a non-empty sequence of CascadeFormationConfig, got {tasks!r}")
        bad = [i for i, c in enumerate(tasks) if not isinstance(c, CascadeFormationConfig)]
        if bad:
            raise ValueError(f"tasks must be CascadeFormationConfig instances; task(s) {bad} are "
                             f"{sorted({type(tasks[i]).__name__ for i in bad})}")
        if view not in MIXTURE_VIEWS:
            raise ValueError(f"view must be one of {list(MIXTURE_VIEWS)}, got {view!r}")
        self.configs: tuple[CascadeFormationConfig, ...] = tuple(tasks)
        self.fleets_per_task: tuple[int, ...] = self._check_fleets(fleets_per_task, len(tasks))
        self.task_names: tuple[str, ...] = self._check_names(names)
        self.view = view
        self._check_layouts()
        cls = FollowerVecEnv if view == "shared" else FormationVecEnv
        if episode_hooks is not None and not callable(episode_hooks):
            raise ValueError(f"episode_hooks must be None or a function (task index, config) -> hooks, "
                             f"got {episode_hooks!r}")
        self.envs: tuple[VecEnv, ...] = tuple(
            cls(b, c, episode_hooks=() if episode_hooks is None else episode_hooks(k, c))
            for k, (b, c) in enumerate(zip(self.fleets_per_task, self.configs)))
        sizes = [env.num_envs for env in self.envs]
        starts = np.concatenate(([0], np.cumsum(sizes)))
        self.slices: tuple[slice, ...] = tuple(slice(int(a), int(b)) for a, b in zip(starts[:-1], starts[1:]))
        self.slot_task = np.repeat(np.arange(len(self.envs)), sizes)
        self.obs_dim = len(observation_layout(self.configs[0]))
        first = self.envs[0]
        super().__init__(int(starts[-1]), first.observation_space, first.action_space)
        self._has_actions = False

    # -- checks ---------------------------------------------------------------------------
    @staticmethod
    def _check_fleets(fleets: int | Sequence[int], n_tasks: int) -> tuple[int, ...]:
        def ok(value: Any) -> bool:
            return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and value >= 1

        if ok(fleets):
            return (int(fleets),) * n_tasks
        if isinstance(fleets, (str, bytes)) or not isinstance(fleets, Sequence):
            raise ValueError(f"fleets_per_task must be an integer >= 1 or one per task, got {fleets!r}")
        if len(fleets) != n_tasks:
            raise ValueError(f"fleets_per_task must hold one count per task ({n_tasks}), got {len(fleets)}: "
                             f"{list(fleets)!r}")
        bad = [i for i, value in enumerate(fleets) if not ok(value)]
        if bad:
            raise ValueError(f"fleets_per_task must be integers >= 1; task(s) {bad} have "
                             f"{[fleets[i] for i in bad]!r}")
        return tuple(int(value) for value in fleets)

    def _check_names(self, names: Sequence[str] | None) -> tuple[str, ...]:
        if names is None:
            out, seen = [], {}
            for config in self.configs:
                base = task_name(config)
                seen[base] = seen.get(base, 0) + 1
                out.append(base if seen[base] == 1 else f"{base}#{seen[base]}")
            return tuple(out)
        if isinstance(names, str) or not isinstance(names, Sequence) or len(names) != len(self.configs):
            raise ValueError(f"names must be one string per task ({len(self.configs)}), got {names!r}")
        if not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"names must be non-empty strings, got {list(names)!r}")
        repeated = sorted({n for n in names if list(names).count(n) > 1})
        if repeated:
            raise ValueError(f"names must be distinct; repeated: {repeated}")
        return tuple(names)

    def _check_layouts(self) -> None:
        first = observation_layout(self.configs[0])
        for k, config in enumerate(self.configs[1:], start=1):
            layout = observation_layout(config)
            if layout != first:
                raise ValueError(
                    f"the tasks of a mixture must observe one layout: task 0 {self.task_names[0]!r} observes "
                    f"{len(first)} entries (observe_plan={self.configs[0].observe_plan}, observe_last_action="
                    f"{self.configs[0].observe_last_action}, n_neighbours={self.configs[0].n_neighbours}), task {k} "
                    f"{self.task_names[k]!r} {len(layout)} (observe_plan={config.observe_plan}, "
                    f"observe_last_action={config.observe_last_action}, n_neighbours={config.n_neighbours}); "
                    f"{_layout_difference(first, layout)}")
            if self.view == "central" and config.n_followers != self.configs[0].n_followers:
                raise ValueError(
                    f"the central view acts on the whole fleet, so its tasks need one team size: task 0 "
                    f"{self.task_names[0]!r} has n_followers={self.configs[0].n_followers} (observation "
                    f"({self.configs[0].n_followers * len(first)},)), task {k} {self.task_names[k]!r} "
                    f"n_followers={config.n_followers} (observation ({config.n_followers * len(layout)},)); "
                    "use view='shared' to mix team sizes")

    # -- VecEnv API --------------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """SB3's ``seed``: slot ``i`` gets ``seed + i`` (task ``k`` its view's ``seed(seed + o_k)``), at the next reset.

        ``seed`` is ``None`` (one random seed is drawn) or an int >= 0.
        """
        seeds = super().seed(check_seed(seed))
        for env, part in zip(self.envs, self.slices):
            env.seed(seeds[part.start])
        self._reset_seeds()
        return seeds

    def reset(self) -> np.ndarray:
        obs = np.concatenate([env.reset() for env in self.envs])
        self.reset_infos = [info for env in self.envs for info in env.reset_infos]
        self._has_actions = False
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        # The whole batch is checked here, so that an error names the index in the mixture. As
        # float64: exact for every input a view takes (float32 and back is the identity), so each
        # view, casting its slots to its own dtype, steps as it would on the input itself.
        actions = check_batched_action(actions, (self.num_envs,) + self.action_space.shape, dtype=np.float64)
        for env, part in zip(self.envs, self.slices):
            env.step_async(actions[part])
        self._has_actions = True

    def step_wait(self):
        if not self._has_actions:
            raise RuntimeError("step_wait() without step_async()")
        self._has_actions = False
        results = [env.step_wait() for env in self.envs]
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos: list[dict] = []
        for k, (_, _, done, task_infos) in enumerate(results):
            config = self.configs[k]
            for i in np.flatnonzero(done):  # only the slots whose episode ended this step
                task_infos[i]["task_index"] = k
                variant = task_infos[i].get("variant")
                task_infos[i]["task"] = self.task_names[k] if variant is None else config.variant_name(int(variant))
            infos.extend(task_infos)
        return obs, rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    # Per-slot access: slot i's answer is its task's view's (a config, a method's result).
    def _indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(len(self.slot_task))  # also before VecEnv.__init__ (which asks for render_mode)
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return list(indices)

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """``attr_name`` of each slot's task view (``get_attr("config")``: each slot's config)."""
        return [getattr(self.envs[self.slot_task[i]], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set ``attr_name`` on the task views holding the slots ``indices``."""
        for k in sorted({int(self.slot_task[i]) for i in self._indices(indices)}):
            setattr(self.envs[k], attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list:
        """Call ``method_name`` of each slot's task view, once per slot (as the views do)."""
        return [getattr(self.envs[self.slot_task[i]], method_name)(*method_args, **method_kwargs)
                for i in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def task_of(self, slot: int) -> int:
        """The index of the task slot ``slot`` belongs to."""
        return int(self.slot_task[slot])
