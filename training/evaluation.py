"""Scoring any policy on the same seeded episodes, with optional headless recordings.

Episode ``i`` of a run with seed ``s`` starts from ``reset(seed=s + i)``, so
every policy is scored on the same initial distributions. Both evaluators
measure with :class:`~cascade_env.core.metrics.EpisodeTally` and summarize with
:func:`~cascade_env.core.metrics.summarize`: each row holds ``episode``, ``seed``
and the metrics of :data:`~cascade_env.core.metrics.METRIC_NAMES`, the summary
the figures of :data:`~cascade_env.core.metrics.SUMMARY_NAMES`, as the paper's
reproduction has them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import cascade_env
from baselines.policies import StrategyPolicy
from cascade_env.core.config import CascadeFormationConfig, cell_name
from cascade_env.core.metrics import EpisodeTally, episode_rows, summarize
from cascade_env.video import VideoWriter

__all__ = ["BUILTIN_POLICIES", "make_env", "make_policy", "evaluate", "evaluate_strategy_batched", "evaluate_batched",
           "evaluate_cells_batched",
           "normalize_by_expert", "format_episodes", "write_json"]

BUILTIN_POLICIES = ("expert", "hybrid", "vr", "random")
_STRATEGY_OF = {"expert": "cascade", "hybrid": "hybrid", "vr": "vr"}


def make_env(config: CascadeFormationConfig, render_mode: str | None = None) -> gym.Env:
    """The centralized gym env of ``config``, its TimeLimit at ``config.max_steps``."""
    return gym.make(cascade_env.ENV_ID, config=config, render_mode=render_mode, max_episode_steps=config.max_steps)


def make_policy(spec: str, env: gym.Env, seed: int = 0,
                action_filter_alpha: float | None = None) -> Callable[[np.ndarray], np.ndarray]:
    """A function ``observation -> action`` for the gym env: a built-in name or a saved model's path.

    Built-ins: ``expert`` (cascade), ``hybrid``, ``vr`` (VR-only), ``random``
    (uniform actions from a seeded action space). ``pretrained:NAME`` is the
    model shipped in the package as ``training/pretrained/NAME.zip``. Anything
    else is loaded as a stable-baselines3 model (``PPO.load``), acting
    deterministically. A model's actions are low-passed with
    ``action_filter_alpha`` (:class:`~training.model_policy.ModelPolicy`; ``None``: its
    training record's, 0 without); for a built-in it must be ``None``.
    """
    if action_filter_alpha is not None and (spec in _STRATEGY_OF or spec == "random"):
        raise ValueError(f"action_filter_alpha applies to a learned model's actions, not to the built-in "
                         f"policy {spec!r}; leave it None")
    if spec in _STRATEGY_OF:
        policy = StrategyPolicy(env, _STRATEGY_OF[spec])
        # The strategy's own float64 actions: the same trajectory as the batched evaluator's.
        fn = lambda obs: policy.actions().reshape(-1)  # noqa: E731
        fn.strategy_policy = policy
        return fn
    if spec == "random":
        space = env.action_space
        space.seed(seed)
        return lambda obs: space.sample()
    if spec.startswith("rllib:"):
        from .rllib_ppo import load_rllib_policy

        task = env.unwrapped.task
        if action_filter_alpha is not None:
            raise ValueError("action_filter_alpha applies to an SB3 model's actions, not to an RLlib checkpoint's")
        return load_rllib_policy(spec[len("rllib:"):], task.config, task.obs_dim)
    from .model_policy import ModelPolicy
    from .registry import PRETRAINED_PREFIX
    from .sb3_models import load_model

    path = Path(spec)
    if not (spec.startswith(PRETRAINED_PREFIX) or path.exists() or path.with_suffix(".zip").exists()):
        raise ValueError(f"policy must be one of {BUILTIN_POLICIES}, the path of a saved model or "
                         f"{PRETRAINED_PREFIX}NAME (a model shipped in the package), got {spec!r}")
    task = env.unwrapped.task
    return ModelPolicy(load_model(spec if spec.startswith(PRETRAINED_PREFIX) else path), task.config, task.obs_dim,
                       action_filter_alpha=action_filter_alpha, task=task)


def evaluate(config: CascadeFormationConfig, policy: str, episodes: int = 10, seed: int = 0,
             record: str | Path | None = None, record_episodes: list[int] | None = None,
             progress: bool = False, action_filter_alpha: float | None = None,
             batched: bool | None = None) -> dict[str, Any]:
    """Run ``episodes`` seeded episodes of ``policy``; returns ``{"episodes": [...], "summary": {...}}``.

    ``action_filter_alpha``: a model's deployment low-pass (:func:`make_policy`).
    ``record``: a .mp4/.gif path (all recorded episodes in one file) or a folder
    (one ``episode_<i>.mp4`` each). ``record_episodes`` picks which (default: all
    for a file, the first for a folder).

    ``batched`` (``None``: wherever it can): a strategy or a model plays every
    episode at once on one batched task (:func:`evaluate_batched`: the same episodes
    and figures, tested, in a fraction of the time). ``random``, RLlib checkpoints
    and a recorded run play them one at a time in the gym env, as ``batched=False``
    does for any policy.
    """
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    can_batch = record is None and policy != "random" and not policy.startswith("rllib:")
    if batched and not can_batch:
        raise ValueError(f"batched=True: {'a recorded run' if record is not None else repr(policy)} plays its "
                         "episodes one at a time; leave batched None")
    if can_batch and batched is not False:
        return _evaluate_at_once(config, policy, episodes, seed, action_filter_alpha)
    env = make_env(config, render_mode="rgb_array" if record is not None else None)
    act = make_policy(policy, env, seed, action_filter_alpha)
    task = env.unwrapped.task
    strategy = getattr(act, "strategy_policy", None)
    single_file = record is not None and Path(record).suffix.lower() in (".mp4", ".gif")
    if record_episodes is None:
        record_episodes = list(range(episodes)) if single_file else [0]
    shared_writer = VideoWriter(record, fps=env.metadata["render_fps"]) if single_file else None
    rows = []
    trajectory: list[np.ndarray] = []
    iterator = range(episodes)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"evaluate {policy}", unit="episode", leave=False)
    for i in iterator:
        obs, _ = env.reset(seed=seed + i)
        writer = None
        if record is not None and i in record_episodes:
            writer = shared_writer or VideoWriter(Path(record) / f"episode_{i}.mp4", fps=env.metadata["render_fps"])
            writer.add(env.render())
        tally = EpisodeTally(task, modes=strategy is not None)
        done = False
        if i == 0:
            trajectory.append(task.fleet.pose[0].copy())
            variant0 = int(task.fleet.variant[0])
        while not done:
            action = act(obs)
            mode = None if strategy is None else strategy.mode.copy()  # this step's, decided with the action
            obs, reward, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            tally.step(np.array([reward], dtype=float), np.array([done]), mode)
            if writer is not None:
                writer.add(env.render())
            if i == 0:
                trajectory.append(task.fleet.pose[0].copy())
        if writer is not None and writer is not shared_writer:
            writer.close()
        rows.append({"episode": i, "seed": seed + i, **episode_rows(tally.metrics())[0]})
    if shared_writer is not None:
        shared_writer.close()
    env.close()
    slots = task.scenario.slot_positions(trajectory[-1][0], variant=variant0)
    return {"policy": policy, "episodes": rows, "summary": summarize(rows),
            "trajectory_episode0": np.array(trajectory), "slots_end_episode0": slots}


def _evaluate_at_once(config: CascadeFormationConfig, policy: str, episodes: int, seed: int,
                      action_filter_alpha: float | None) -> dict[str, Any]:
    """:func:`evaluate`'s result through one batched task, episode 0's trajectory traced as it goes."""
    from cascade_env.core.task import FormationTask

    env = make_env(config)  # what make_policy loads a model against (and checks its record with)
    act = make_policy(policy, env, seed, action_filter_alpha)
    env.close()
    model = getattr(act, "model", None)
    if policy in _STRATEGY_OF:
        model = policy
    if model is None:
        raise ValueError(f"cannot evaluate {policy!r} in a batch")
    task = FormationTask(config, episodes)
    task.reset(seeds=[seed + i for i in range(episodes)])
    trajectory = [task.fleet.pose[0].copy()]
    variant0 = int(task.fleet.variant[0])
    alpha = None if isinstance(model, str) else getattr(act, "action_filter_alpha", None)
    _, rows = _run_batched(task, model, seed, policy, alpha, trace=trajectory)
    rows = [{"episode": i, "seed": seed + i, **row} for i, row in enumerate(rows)]
    slots = task.scenario.slot_positions(trajectory[-1][0], variant=variant0)
    return {"policy": policy, "episodes": rows, "summary": summarize(rows),
            "trajectory_episode0": np.array(trajectory), "slots_end_episode0": slots}


def evaluate_strategy_batched(config: CascadeFormationConfig, policy: str, episodes: int = 200,
                              seed: int = 0) -> dict[str, Any]:
    """:func:`evaluate` for ``expert``/``hybrid``/``vr``, all episodes at once on one batched task.

    Episode ``i`` starts from the same draw as ``reset(seed=seed + i)`` of the gym
    env, and every figure is computed as :func:`evaluate` computes it, so the two
    agree (tested); this one is faster by the batch.
    """
    if policy not in _STRATEGY_OF:
        raise ValueError(f"batched evaluation takes one of {sorted(_STRATEGY_OF)}, got {policy!r}")
    return evaluate_batched(config, policy, episodes, seed)


def evaluate_batched(config: CascadeFormationConfig, policy: Any, episodes: int = 200, seed: int = 0,
                     label: str | None = None, action_filter_alpha: float | None = None) -> dict[str, Any]:
    """Score a strategy (``expert``/``hybrid``/``vr``), ``random``, an SB3 model or a function on seeded episodes.

    The same episodes and figures as :func:`evaluate`; a model acts on each
    fleet's centralized observation through :class:`~training.model_policy.ModelPolicy`;
    a function (any callable without SB3's ``predict``) maps the observations
    ``(B, N, D)`` float32 to normalized actions ``(B, N, 2)`` (a TorchRL policy's, say).
    ``random`` draws uniform actions from one generator seeded ``seed`` (not the
    per-env action spaces of :func:`evaluate`, so its actions differ from that one's).
    ``action_filter_alpha``: a model's deployment low-pass
    (:class:`~training.model_policy.ModelPolicy`; ``None``: its training record's);
    refused for a strategy or ``random``.
    """
    from cascade_env.core.task import FormationTask

    if isinstance(policy, str) and action_filter_alpha is not None:
        raise ValueError(f"action_filter_alpha applies to a learned model's actions, not to {policy!r}; leave it None")
    task = FormationTask(config, episodes)
    task.reset(seeds=[seed + i for i in range(episodes)])
    label, rows = _run_batched(task, policy, seed, label, action_filter_alpha)
    rows = [{"episode": i, "seed": seed + i, **row} for i, row in enumerate(rows)]
    return {"policy": label, "episodes": rows, "summary": summarize(rows)}


def evaluate_cells_batched(configs: Sequence[CascadeFormationConfig], batch_config: CascadeFormationConfig,
                           policy: Any, episodes: int | Sequence[int], seed: int = 0, label: str | None = None,
                           action_filter_alpha: float | None = None) -> list[dict[str, Any]]:
    """:func:`evaluate_batched` of each of ``configs``, all of them stepped as one batch of ``batch_config``.

    ``batch_config`` is one config whose variants (formation and path) are
    ``configs``' cells, each config variant ``k``'s own (``training.tasks.group_config``
    makes one). ``episodes``: the episodes of every cell, or one count per cell
    (integers >= 1). Cell ``k``'s episode ``i``
    starts where ``evaluate_batched(configs[k], ...)``'s does (``reset(seed=seed +
    i)`` of its own config) and runs its own variant, so the episodes are those of
    the cells one by one: the same on a curved path, to rounding on a straight one
    (which the batch steps through the curved branch), and to a model's batch-size
    rounding. ``random`` is refused (its actions depend on the batch). Returns one
    :func:`evaluate_batched` result per config.
    """
    from cascade_env.core.task import FormationTask

    if isinstance(policy, str) and policy == "random":
        raise ValueError("random actions depend on the batch; evaluate 'random' cell by cell (evaluate_batched)")
    if isinstance(policy, str) and action_filter_alpha is not None:
        raise ValueError(f"action_filter_alpha applies to a learned model's actions, not to {policy!r}; leave it None")
    names = [batch_config.variant_name(v) for v in range(batch_config.n_variants)]
    variant_of = []
    for config in configs:
        name = cell_name(config.n_followers, config.formation if isinstance(config.formation, str) else "custom",
                         config.trajectory, config.mirror_trajectory, config.trajectory_scale)
        if name not in names or config.replace(formation_variants=batch_config.formation_variants,
                                               path_variants=batch_config.path_variants,
                                               formation=batch_config.formation,
                                               trajectory=batch_config.trajectory,
                                               mirror_trajectory=batch_config.mirror_trajectory,
                                               trajectory_scale=batch_config.trajectory_scale) != batch_config:
            raise ValueError(f"config {name} is not a variant of the batch's config {names}")
        variant_of.append(names.index(name))
    counts = _episode_counts(episodes, len(configs))
    poses = []
    for config, count in zip(configs, counts):  # each cell's own seeded starts, as its own evaluation draws them
        own = FormationTask(config, count)
        own.reset(seeds=[seed + i for i in range(count)])
        poses.append(own.fleet.follower_pose.copy())
    task = FormationTask(batch_config, sum(counts))
    task.reset(initial_poses=np.concatenate(poses), variants=np.repeat(variant_of, counts))
    label, rows = _run_batched(task, policy, seed, label, action_filter_alpha)
    out, first = [], 0
    for count in counts:
        mine = [{"episode": i, "seed": seed + i, **row} for i, row in enumerate(rows[first:first + count])]
        out.append({"policy": label, "episodes": mine, "summary": summarize(mine)})
        first += count
    return out


def _episode_counts(episodes: int | Sequence[int], cells: int) -> list[int]:
    """``episodes`` as one count per cell (an int: the same for each); ValueError naming it if not counts >= 1."""
    counts = [episodes] * cells if isinstance(episodes, (int, np.integer)) else list(episodes)
    if len(counts) != cells or any(isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 1
                                   for c in counts):
        raise ValueError(f"episodes must be an integer >= 1 or one such count per config ({cells}), got {episodes!r}")
    return [int(c) for c in counts]


def _actions_of(policy: Any, observation: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """A policy function's actions for ``observation`` ``(B, N, D)``, checked to be ``shape`` and finite."""
    action = np.asarray(policy(observation), dtype=np.float64)
    if action.shape != shape or not np.isfinite(action).all():
        raise ValueError(f"the policy function must return finite actions of shape {shape} (fleets, followers, "
                         f"(a_v, a_omega)), got shape {action.shape}" + ("" if action.shape != shape else
                                                                          " with NaN or inf"))
    return action


def _run_batched(task, policy: Any, seed: int, label: str | None,
                 action_filter_alpha: float | None, trace: list | None = None) -> tuple[str, list[dict]]:
    """Run ``policy`` on every episode of ``task`` (reset) to its end; ``(label, one row per episode)``.

    ``trace``: a list that episode 0's poses ``(N + 1, 3)`` are appended to after each of its steps.
    """
    config, episodes = task.config, task.batch_size
    strategy = None
    if isinstance(policy, str) and policy == "random":
        rng = np.random.default_rng(seed)
        act_fn = lambda: rng.uniform(-1.0, 1.0, size=(episodes, config.n_followers, 2))  # noqa: E731
        label = label or policy
    elif isinstance(policy, str):
        if policy not in _STRATEGY_OF:
            raise ValueError(f"batched evaluation takes one of {sorted(_STRATEGY_OF) + ['random']} or a model, "
                             f"got {policy!r}")
        strategy = StrategyPolicy(task, _STRATEGY_OF[policy])
        act_fn = lambda: strategy.actions()  # noqa: E731
        label = label or policy
    elif not hasattr(policy, "predict") and callable(policy):  # observations (B, N, D) -> actions (B, N, 2)
        if action_filter_alpha is not None:
            raise ValueError("action_filter_alpha applies to an SB3 model's actions, not to a function; leave it None")
        shape = (episodes, config.n_followers, 2)
        act_fn = lambda: _actions_of(policy, task.observe(), shape)  # noqa: E731
        label = label or getattr(policy, "__name__", type(policy).__name__)
    else:
        from .model_policy import ModelPolicy

        model_policy = ModelPolicy(policy, config, task.obs_dim, action_filter_alpha=action_filter_alpha, task=task)
        act_fn = lambda: model_policy(task.observe().reshape(episodes, -1)).reshape(  # noqa: E731
            episodes, config.n_followers, 2)
        label = label or "model"
    tally = EpisodeTally(task, modes=strategy is not None)
    while tally.live.any():
        first_live = bool(tally.live[0])
        reward, terminated, truncated = task.step(act_fn())
        tally.step(reward.mean(axis=1), terminated | truncated, None if strategy is None else strategy.mode)
        if trace is not None and first_live:
            trace.append(task.fleet.pose[0].copy())
    return label, episode_rows(tally.metrics())


def normalize_by_expert(summary: dict, expert_summary: dict, random_summary: dict) -> dict[str, float | None]:
    """Scores relative to the expert on the same episodes.

    ``success_vs_expert``: the success rates' ratio. ``return_vs_expert``:
    ``(R - R_random) / (R_expert - R_random)`` of the mean returns, 0 for uniform
    random actions and 1 for the expert (Atari's human-normalized score, whatever
    the reward's sign); ``None`` where the expert does no better than random.
    """
    success = summary["success_rate"] / expert_summary["success_rate"] if expert_summary["success_rate"] else None
    span = expert_summary["mean_return"] - random_summary["mean_return"]
    ret = (summary["mean_return"] - random_summary["mean_return"]) / span if span > 0 else None
    return {"success_vs_expert": success, "return_vs_expert": ret}


def format_episodes(result: dict) -> str:
    lines = [f"{'ep':>4} {'seed':>6} {'return':>10} {'steps':>6} {'success':>8} {'collision':>10} "
             f"{'t_form [s]':>10} {'err [m]':>9} {'min d [m]':>9}"]
    for r in result["episodes"]:
        ttf = "-" if r["time_to_formation_s"] is None else f"{r['time_to_formation_s']:.1f}"
        lines.append(f"{r['episode']:>4} {r['seed']:>6} {r['return']:>10.2f} {r['length']:>6} {str(r['success']):>8} "
                     f"{str(r['collision']):>10} {ttf:>10} {r['final_formation_error_m']:>9.4f} "
                     f"{r['min_pair_distance_m']:>9.3f}")
    s = result["summary"]
    ttf = "-" if s["mean_time_to_formation_s"] is None else f"{s['mean_time_to_formation_s']:.1f} s"
    lines.append(f"summary ({result['policy']}, {s['episodes']} episodes): success rate {s['success_rate']:.3f}, "
                 f"collision rate {s['collision_rate']:.3f}, mean return {s['mean_return']:.2f}, "
                 f"mean time to formation {ttf}")
    return "\n".join(lines)


def write_json(result: dict, path: str | Path) -> Path:
    """The episodes, summary (and normalized scores) of ``result`` as JSON, atomically: a crash leaves the old file."""
    from cascade_env.io import write_json_atomic

    data = {"episodes": result["episodes"], "summary": result["summary"]}
    if "normalized" in result:
        data["normalized"] = result["normalized"]
    return write_json_atomic(path, data)
