"""Benchmark: the exact O(N^2) pairwise geometry against the controllers, at ~4096 followers per batch.

    .venv/bin/python benchmarks/pairwise_vs_controllers.py

For N followers per fleet and B = 4096 // N fleets: the time of one pairwise
geometry computation (R, N, B) and of one cascade-expert decision without it.
"""

from __future__ import annotations

import time

import numpy as np

from baselines.policies import StrategyPolicy
from cascade_env import CascadeFormationConfig, FormationTask


def _time(fn, reps: int = 10) -> float:
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def main() -> None:
    print(f"{'N':>5} {'B':>5} {'pair geometry [ms]':>19} {'controllers [ms]':>17} {'ratio':>6}")
    for n in (4, 16, 64, 128, 256):
        b = max(1, 4096 // n)
        side = max(8.0, 4.0 * np.sqrt(n))
        cfg = CascadeFormationConfig(n_followers=n, formation="wedge" if n > 4 else "grid",
                                     spawn_x_range_m=(-side, 0.0), spawn_y_range_m=(-side / 2, side / 2))
        task = FormationTask(cfg, b)
        task.reset(seeds=list(range(b)))
        policy = StrategyPolicy(task)
        for _ in range(20):  # past the first phase changes
            task.step(policy.actions())
        fleet = task.fleet

        def geometry() -> None:
            fleet._pair_geometry(fleet.pose_rb[0], fleet.pose_rb[1],
                                 out=(fleet.rel_x_rnb, fleet.rel_y_rnb, fleet.dist_rnb))

        def decide() -> None:
            policy.strategy.act(fleet)

        geo = _time(geometry)
        controllers = _time(decide)  # reads the geometry the fleet keeps
        print(f"{n:>5} {b:>5} {geo * 1e3:>19.2f} {controllers * 1e3:>17.2f} {geo / controllers:>6.2f}", flush=True)


if __name__ == "__main__":
    main()
