"""``evaluate`` one episode at a time in the gym env against all at once on one batched task.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/evaluate_speed.py [--policy pretrained:generalist]
        [--episodes 16] [--seed 0] [--rounds 2]

The policy's own recorded config (its training record), ``--episodes`` seeded episodes
each way, the batched way first and last in each round (its first call loads torch and
the model). Prints each call's wall time and the figures, which must agree.
"""

from __future__ import annotations

import argparse
import time

from cascade_env import CascadeFormationConfig
from training.evaluation import evaluate
from training.records import config_from_dict
from training.registry import model_record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="pretrained:generalist")
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    found = None if args.policy in ("expert", "hybrid", "vr") else model_record(args.policy)
    config = config_from_dict(found[0]["config"]) if found else CascadeFormationConfig()
    walls: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(args.rounds):
        for batched in (True, False, True):
            t0 = time.perf_counter()
            result = evaluate(config, args.policy, episodes=args.episodes, seed=args.seed, batched=batched)
            walls[batched].append(time.perf_counter() - t0)
            s = result["summary"]
            print(f"batched={batched!s:5} {walls[batched][-1]:7.1f} s  success {s['success_rate']:.3f}  "
                  f"mean return {s['mean_return']:.4f}", flush=True)
    print(f"one at a time / batched (the batched calls after the first): "
          f"{min(walls[False]) / min(walls[True][1:]):.1f}x")


if __name__ == "__main__":
    main()
