"""Throughput benchmark: agent-steps per second of the envs and the experts.

An agent-step is one follower's step: an env step of N followers counts N.
Random actions are drawn beforehand from a pool (their generation is not timed);
each figure is the median of ``repeats`` timed runs after a warm-up.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["run_benchmarks", "format_results"]


def _median_rate(run: Callable[[], int], repeats: int) -> float:
    run()  # warm-up
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        count = run()
        rates.append(count / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_parallel_env(steps: int, repeats: int, n_followers: int = 4) -> float:
    from cascade_env import cascade_formation_v1

    env = cascade_formation_v1.parallel_env(n_followers=n_followers, formation="grid" if n_followers == 4 else "wedge",
                                            **_spawn(n_followers))
    env.reset(seed=0)
    pool = np.random.default_rng(0).uniform(-1, 1, size=(256, n_followers, 2)).astype(np.float32)

    def run() -> int:
        for k in range(steps):
            if not env.agents:
                env.reset()
            a = pool[k % 256]
            env.step({agent: a[j] for j, agent in enumerate(env.agents)})
        return steps * n_followers

    return _median_rate(run, repeats)


def bench_vector_env(num_envs: int, n_followers: int, steps: int, repeats: int, expert: bool,
                     dtype: str = "float64", observe_plan: bool = False) -> float:
    from cascade_env.vector import CascadeFormationVectorEnv

    venv = CascadeFormationVectorEnv(num_envs, n_followers=n_followers, dtype=dtype, observe_plan=observe_plan,
                                     formation="grid" if n_followers == 4 else "wedge", **_spawn(n_followers))
    venv.reset(seed=0)
    if expert:
        from baselines.policies import expert_policy

        policy = expert_policy(venv)
        act = lambda k: policy.predict(None)[0]  # noqa: E731
    else:
        pool = np.random.default_rng(0).uniform(-1, 1, size=(8, num_envs, 2 * n_followers)).astype(np.float32)
        act = lambda k: pool[k % 8]  # noqa: E731

    def run() -> int:
        for k in range(steps):
            venv.step(act(k))
        return steps * num_envs * n_followers

    return _median_rate(run, repeats)


def _spawn(n_followers: int) -> dict:
    # Larger fleets need a larger spawn region (the config refuses one too dense to draw).
    side = max(8.0, 4.0 * np.sqrt(n_followers))
    return {"spawn_x_range_m": (-side, 0.0), "spawn_y_range_m": (-side / 2, side / 2)}


def bench_render(frames: int, repeats: int) -> float:
    import gymnasium as gym

    env = gym.make("CascadeFormation-v1", render_mode="rgb_array", render_size_px=512)
    env.reset(seed=0)

    def run() -> int:
        for _ in range(frames):
            env.render()
        return frames

    return _median_rate(run, repeats)


def run_benchmarks(quick: bool = False, repeats: int = 5) -> dict:
    """All figures; ``quick`` shrinks step counts (for tests, not for quoting)."""
    scale = 0.05 if quick else 1.0
    steps = lambda n: max(2, int(n * scale))  # noqa: E731
    results: dict = {"parallel_env_random_n4": bench_parallel_env(steps(4000), repeats)}
    for b in (1, 64, 1024, 4096):
        results[f"vector_env_random_n4_b{b}"] = bench_vector_env(b, 4, steps(max(20, 40000 // b)), repeats, False)
    for n, b in ((16, 256), (64, 64)):
        results[f"vector_env_random_n{n}_b{b}"] = bench_vector_env(b, n, steps(100), repeats, False)
    for b in (1, 64, 1024, 4096):
        results[f"vector_env_expert_n4_b{b}"] = bench_vector_env(b, 4, steps(max(20, 20000 // b)), repeats, True)
    for n, b in ((16, 256), (64, 64)):
        results[f"vector_env_expert_n{n}_b{b}"] = bench_vector_env(b, n, steps(50), repeats, True)
    # With the cascade plan observed (observe_plan, as the imitation learners train), float64;
    # with the expert, that is DAgger's labelling loop.
    results["vector_env_random_n4_b4096_plan"] = bench_vector_env(4096, 4, steps(100), repeats, False,
                                                                  observe_plan=True)
    results["vector_env_expert_n4_b4096_plan"] = bench_vector_env(4096, 4, steps(max(20, 20000 // 4096)), repeats,
                                                                  True, observe_plan=True)
    # The same core in float32 (CascadeFormationConfig.dtype), where the batch is large.
    for b in (1024, 4096):
        results[f"vector_env_random_n4_b{b}_float32"] = bench_vector_env(b, 4, steps(max(20, 40000 // b)), repeats,
                                                                         False, "float32")
    for b in (1024, 4096):
        results[f"vector_env_expert_n4_b{b}_float32"] = bench_vector_env(b, 4, steps(max(20, 20000 // b)), repeats,
                                                                         True, "float32")
    results["render_rgb_array_512_fps"] = bench_render(steps(400), repeats)
    return results


TARGETS = {
    "parallel_env_random_n4": 50_000,
    "vector_env_random_n4_b4096": 5_000_000,
    "vector_env_random_n4_b4096_float32": 5_000_000,
    "vector_env_expert_n4_b4096": 1_500_000,
    "vector_env_expert_n4_b4096_float32": 1_500_000,
    "render_rgb_array_512_fps": 200,
}


def format_results(results: dict) -> str:
    lines = [f"{'benchmark':<32} {'agent-steps/s (frames/s)':>26} {'target':>12}"]
    for key, value in results.items():
        target = TARGETS.get(key)
        mark = "" if target is None else (f"{target:>12,}" + ("  ok" if value >= target else "  short"))
        lines.append(f"{key:<32} {value:>26,.0f} {mark}")
    return "\n".join(lines)


def write_json(results: dict, path: str | Path) -> None:
    """``results`` as JSON to ``path``, atomically (a crash leaves the previous file)."""
    from cascade_env.io import write_json_atomic

    write_json_atomic(path, results)
