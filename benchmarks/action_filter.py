"""Benchmark: a first-order low-pass on a learned policy's actions, against the expert's control TV.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/action_filter.py [--policy pretrained:generalist]
        [--tasks train-grid] [--alphas 0,0.5,0.8] [--episodes 10] [--seed 50000] [--json FILE]

Each follower applies ``u_t = alpha u_(t-1) + (1 - alpha) pi(o_t)`` (``u_(-1) = 0``,
normalized actions; :class:`training.model_policy.ModelPolicy`), so ``alpha = 0`` is the
policy as trained, whatever filter its record holds. The policy never sees the
filter (it does not observe its own last action), so this measures what the
filter costs and saves at deployment, without retraining. For every cell of
the task set and every ``alpha``: success, collision, time to formation and the
control total variation of the applied actions, with the TV's ratio to the
expert's on the same seeded episodes (the target: <= 2x).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cascade_env.io import write_json_atomic
from training.evaluation import evaluate_batched, evaluate_strategy_batched
from training.registry import model_config
from training.sb3_models import load_model
from training.tasks import config_for, load_task_set


def filtered_summary(model, config, alpha: float, episodes: int, seed: int) -> dict:
    """The summary of ``episodes`` seeded episodes of ``config`` under the policy low-passed at ``alpha``."""
    return evaluate_batched(config, model, episodes, seed, action_filter_alpha=alpha)["summary"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="pretrained:generalist")
    parser.add_argument("--tasks", default="train-grid", help="a task set (preset or file)")
    parser.add_argument("--alphas", default="0,0.5,0.8", help="filter coefficients in [0, 1), comma-separated")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=50_000)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    alphas = [float(a) for a in args.alphas.split(",")]
    if not all(0.0 <= a < 1.0 for a in alphas):
        raise SystemExit(f"--alphas: each must be in [0, 1), got {args.alphas!r}")
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {args.episodes}")
    try:
        base = model_config(args.policy)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    model = load_model(args.policy)  # a path or pretrained:NAME
    rows = []
    print(f"{'cell':<24} {'alpha':>5} {'success':>7} {'coll':>5} {'t_form':>6} {'TV':>7} {'TV/expert':>9}")
    for cell in load_task_set(args.tasks):
        config = config_for(cell, base)
        expert = evaluate_strategy_batched(config, "expert", episodes=args.episodes, seed=args.seed)["summary"]
        expert_tv = expert["mean_control_total_variation"]
        for alpha in alphas:
            s = filtered_summary(model, config, alpha, args.episodes, args.seed)
            ratio = s["mean_control_total_variation"] / expert_tv
            ttf = s["mean_time_to_formation_s"]
            rows.append({"cell": cell.name, "alpha": alpha, "summary": s, "expert_summary": expert,
                         "control_tv_vs_expert": ratio})
            print(f"{cell.name:<24} {alpha:>5.2f} {s['success_rate']:>7.2f} {s['collision_rate']:>5.2f} "
                  f"{(ttf if ttf is not None else float('nan')):>6.1f} {s['mean_control_total_variation']:>7.0f} "
                  f"{ratio:>9.2f}", flush=True)
    print(f"\nover {len(rows) // len(alphas)} cells ({args.episodes} episodes each):")
    for alpha in alphas:
        mine = [r for r in rows if r["alpha"] == alpha]
        success = np.mean([r["summary"]["success_rate"] for r in mine])
        expert_success = np.mean([r["expert_summary"]["success_rate"] for r in mine])
        collision = np.mean([r["summary"]["collision_rate"] for r in mine])
        tv = np.mean([r["control_tv_vs_expert"] for r in mine])
        print(f"alpha {alpha:.2f}: success {success:.3f} ({success / expert_success:.2f} of the expert's), "
              f"collisions {collision:.4f}, control TV {tv:.2f}x the expert's (mean of the cells' ratios)")
    if args.json:
        write_json_atomic(Path(args.json), {"policy": args.policy, "tasks": args.tasks, "episodes": args.episodes,
                                            "seed": args.seed, "rows": rows})
        print(json.dumps({"wrote": args.json}))


if __name__ == "__main__":
    main()
