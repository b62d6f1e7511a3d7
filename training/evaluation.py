"""Scoring any policy on the same seeded episodes, with optional headless recordings.

Episode ``i`` of a run with seed ``s`` starts from ``reset(seed=s + i)``, so
every policy is scored on the same initial distributions.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import cascade_env
from baselines.policies import StrategyPolicy
from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.modes import is_avoiding
from cascade_env.video import VideoWriter

__all__ = ["BUILTIN_POLICIES", "make_env", "make_policy", "evaluate", "evaluate_strategy_batched", "evaluate_batched",
           "normalize_by_expert",
           "summarize_episodes", "format_episodes", "write_json"]

BUILTIN_POLICIES = ("expert", "hybrid", "vr", "random")
_STRATEGY_OF = {"expert": "cascade", "hybrid": "hybrid", "vr": "vr"}


def make_env(config: CascadeFormationConfig, render_mode: str | None = None) -> gym.Env:
    """The centralized gym env of ``config``, its TimeLimit at ``config.max_steps``."""
    return gym.make(cascade_env.ENV_ID, config=config, render_mode=render_mode, max_episode_steps=config.max_steps)


def make_policy(spec: str, env: gym.Env, seed: int = 0) -> Callable[[np.ndarray], np.ndarray]:
    """A function ``observation -> action`` for the gym env: a built-in name or a saved model's path.

    Built-ins: ``expert`` (cascade), ``hybrid``, ``vr`` (VR-only), ``random``
    (uniform actions from a seeded action space). Anything else is loaded as a
    stable-baselines3 model (``PPO.load``), acting deterministically.
    """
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
        return load_rllib_policy(spec[len("rllib:"):], task.config, task.obs_dim)
    path = Path(spec)
    if not (path.exists() or path.with_suffix(".zip").exists()):
        raise ValueError(f"policy must be one of {BUILTIN_POLICIES} or the path of a saved model, got {spec!r}")
    from .models import ModelPolicy, load_model

    task = env.unwrapped.task
    return ModelPolicy(load_model(path), task.config, task.obs_dim)


def evaluate(config: CascadeFormationConfig, policy: str, episodes: int = 10, seed: int = 0,
             record: str | Path | None = None, record_episodes: list[int] | None = None,
             progress: bool = False) -> dict[str, Any]:
    """Run ``episodes`` seeded episodes of ``policy``; returns ``{"episodes": [...], "summary": {...}}``.

    ``record``: a .mp4/.gif path (all recorded episodes in one file) or a folder
    (one ``episode_<i>.mp4`` each). ``record_episodes`` picks which (default: all
    for a file, the first for a folder).
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    env = make_env(config, render_mode="rgb_array" if record is not None else None)
    act = make_policy(policy, env, seed)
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
        obs, info = env.reset(seed=seed + i)
        writer = None
        if record is not None and i in record_episodes:
            writer = shared_writer or VideoWriter(Path(record) / f"episode_{i}.mp4", fps=env.metadata["render_fps"])
            writer.add(env.render())
        ret, steps, tv, switches = 0.0, 0, 0.0, 0
        min_dist = info["min_pair_distance_m"]
        prev_cmd = np.zeros((config.n_followers, 2))
        prev_mode = np.full(config.n_followers, -1)
        done = False
        if i == 0:
            trajectory.append(task.fleet.pose[0].copy())
        while not done:
            action = act(obs)
            if strategy is not None:  # its mode for this step, decided with the action
                mode = strategy.mode[0].copy()
                switches += int(np.sum(is_avoiding(mode) & (mode != prev_mode)))
                prev_mode = mode
            obs, reward, terminated, truncated, info = env.step(action)
            ret += reward
            steps += 1
            cmd = task.fleet.command[0, 1:]
            tv += float(np.abs(cmd - prev_cmd).sum())
            prev_cmd = cmd.copy()
            min_dist = min(min_dist, info["min_pair_distance_m"])
            if writer is not None:
                writer.add(env.render())
            if i == 0:
                trajectory.append(task.fleet.pose[0].copy())
            done = terminated or truncated
        if writer is not None and writer is not shared_writer:
            writer.close()
        rows.append(_episode_row(i, seed + i, ret, steps, info, min_dist, tv,
                                 switches if strategy is not None else None))
    if shared_writer is not None:
        shared_writer.close()
    env.close()
    slots = task.scenario.slot_positions(trajectory[-1][0])
    return {"policy": policy, "episodes": rows, "summary": summarize_episodes(rows),
            "trajectory_episode0": np.array(trajectory), "slots_end_episode0": slots}


class _TaskEnv:
    """Just enough of an env for a :class:`StrategyPolicy` to drive a bare task."""

    def __init__(self, task):
        self.task = task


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
                     label: str | None = None) -> dict[str, Any]:
    """Score a strategy (``expert``/``hybrid``/``vr``), ``random`` or an SB3 model on a batch of seeded episodes.

    The same episodes and figures as :func:`evaluate`; a model acts on each
    fleet's centralized observation through :class:`~training.models.ModelPolicy`.
    ``random`` draws uniform actions from one generator seeded ``seed`` (not the
    per-env action spaces of :func:`evaluate`, so its actions differ from that one's).
    """
    from cascade_env.core.task import FormationTask

    task = FormationTask(config, episodes)
    task.reset(seeds=[seed + i for i in range(episodes)])
    strategy = None
    if isinstance(policy, str) and policy == "random":
        rng = np.random.default_rng(seed)
        act_fn = lambda: rng.uniform(-1.0, 1.0, size=(episodes, config.n_followers, 2))  # noqa: E731
        label = label or policy
    elif isinstance(policy, str):
        if policy not in _STRATEGY_OF:
            raise ValueError(f"batched evaluation takes one of {sorted(_STRATEGY_OF) + ['random']} or a model, "
                             f"got {policy!r}")
        strategy = StrategyPolicy(_TaskEnv(task), _STRATEGY_OF[policy])
        act_fn = lambda: strategy.actions()  # noqa: E731
        label = label or policy
    else:
        from .models import ModelPolicy

        model_policy = ModelPolicy(policy, config, task.obs_dim)
        act_fn = lambda: model_policy(task.observe().reshape(episodes, -1)).reshape(  # noqa: E731
            episodes, config.n_followers, 2)
        label = label or "model"
    b, n = episodes, config.n_followers
    ret = np.zeros(b)
    length = np.zeros(b, dtype=int)
    tv = np.zeros(b)
    switches = np.zeros(b, dtype=int)
    min_dist = task.min_dist_m.min(axis=1)
    prev_cmd = np.zeros((b, n, 2))
    prev_mode = np.full((b, n), -1)
    live = np.ones(b, dtype=bool)
    final = {}
    while live.any():
        action = act_fn()
        reward, terminated, truncated = task.step(action)
        cmd = task.fleet.command[:, 1:]
        ret += np.where(live, reward.mean(axis=1), 0.0)
        length += live
        tv += np.where(live, np.abs(cmd - prev_cmd).sum(axis=(1, 2)), 0.0)
        if strategy is not None:
            mode = strategy.mode.copy()
            switches += np.where(live, (is_avoiding(mode) & (mode != prev_mode)).sum(axis=1), 0)
            prev_mode = mode
        min_dist = np.where(live, np.minimum(min_dist, task.min_dist_m.min(axis=1)), min_dist)
        prev_cmd = cmd.copy()
        for e in np.flatnonzero(live & (terminated | truncated)):  # once per episode end
            final[e] = task.episode_info(e)
        live &= ~(terminated | truncated)
    rows = []
    for i in range(b):
        info = final[i]
        rows.append(_episode_row(i, seed + i, ret[i], length[i], info, min_dist[i], tv[i],
                                 switches[i] if strategy is not None else None))
    return {"policy": label, "episodes": rows, "summary": summarize_episodes(rows)}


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


def _episode_row(episode: int, seed: int, ret: float, length: int, info: dict, min_dist: float, tv: float,
                 switches: int | None) -> dict[str, Any]:
    """One episode's figures, as both evaluation paths report them.

    ``time_to_formation_s`` is ``None`` where the formation was not reached by the
    episode's end (the env's info holds a finite sentinel and ``formation_reached``;
    the rows, read as JSON, say "not formed" with ``null``).
    """
    formed = bool(info["formation_reached"])
    return {
        "episode": episode, "seed": seed, "return": float(ret), "length": int(length),
        "success": bool(info["success"]), "collision": bool(info["collided"]),
        "time_to_formation_s": float(info["time_to_formation_s"]) if formed else None,
        "final_formation_error_m": float(info["mean_formation_error_m"]), "min_pair_distance_m": float(min_dist),
        "control_total_variation": float(tv), "avoidance_switches": None if switches is None else int(switches),
    }


def summarize_episodes(rows: list[dict]) -> dict[str, Any]:
    """Success rate, collision rate, mean return, mean time to formation (over episodes that formed), ..."""
    ttf = [r["time_to_formation_s"] for r in rows if r["time_to_formation_s"] is not None]
    return {
        "episodes": len(rows),
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "collision_rate": float(np.mean([r["collision"] for r in rows])),
        "mean_return": float(np.mean([r["return"] for r in rows])),
        "mean_time_to_formation_s": float(np.mean(ttf)) if ttf else None,
        "mean_final_formation_error_m": float(np.mean([r["final_formation_error_m"] for r in rows])),
        "mean_control_total_variation": float(np.mean([r["control_total_variation"] for r in rows])),
        "min_pair_distance_m": float(np.min([r["min_pair_distance_m"] for r in rows])),
    }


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
