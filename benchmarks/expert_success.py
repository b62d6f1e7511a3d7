"""Benchmark: the expert (and the other strategies) over seeded episodes of the default config.

    .venv/bin/python benchmarks/expert_success.py [--episodes 200] [--seed 0] [--json FILE]

Target: expert success rate >= 98 % and no collision over 200 episodes.
Episode i starts as ``reset(seed=seed + i)`` of ``CascadeFormation-v1``.
"""

from __future__ import annotations

import argparse
import time

from cascade_env import CascadeFormationConfig
from cascade_env.io import write_json_atomic
from training.evaluation import evaluate_strategy_batched


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    config = CascadeFormationConfig()
    out = {}
    print(f"{'policy':<8} {'success':>8} {'collision':>10} {'t_form [s]':>11} {'switches':>9} {'return':>9} "
          f"{'wall [s]':>9}")
    for policy in ("expert", "hybrid", "vr"):
        t0 = time.perf_counter()
        result = evaluate_strategy_batched(config, policy, episodes=args.episodes, seed=args.seed)
        wall = time.perf_counter() - t0
        s = result["summary"]
        switches = s["mean_avoidance_switches"]
        ttf = s["mean_time_to_formation_s"]
        print(f"{policy:<8} {s['success_rate']:>8.3f} {s['collision_rate']:>10.3f} "
              f"{(ttf if ttf is not None else float('nan')):>11.1f} {switches:>9.2f} {s['mean_return']:>9.1f} "
              f"{wall:>9.1f}")
        out[policy] = s
    target_ok = out["expert"]["success_rate"] >= 0.98 and out["expert"]["collision_rate"] == 0.0
    print(f"\nexpert target (success >= 0.98, no collision): {'met' if target_ok else 'NOT met'}")
    if args.json:
        write_json_atomic(args.json, out)


if __name__ == "__main__":
    main()
