"""The expert and saved models scored on both cores: float64 (the default) and float32.

    .venv/bin/python benchmarks/float32_models.py [MODEL.zip ...] [--episodes 200] [--seed 50000]

Without models it scores the learning benchmark's (``benchmarks/learning.py
--out runs/learning_v4``: its DAgger model and its fine-tune) where they exist.
Each policy runs the same seeded episodes (``evaluate_batched``, the learning
benchmark's held-out seeds by default) on a config that observes the plan and
not the last action, as those models were trained, once per dtype. Prints
success, collision rate and mean time to formation side by side.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cascade_env import CascadeFormationConfig
from training.evaluation import evaluate_batched
from training.sb3_models import load_model

DEFAULT_MODELS = ("runs/learning_v4/dagger/model.zip", "runs/learning_v4/ppo_finetune/model.zip")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="*", help="saved SB3 models (default: the learning benchmark's)")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=50000, help="episode i starts from seed SEED + i")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    models = args.models or [m for m in DEFAULT_MODELS if Path(m).exists()]
    config = CascadeFormationConfig(observe_plan=True, observe_last_action=False)
    print(f"{'policy':<44} {'dtype':>8} {'success':>8} {'collided':>9} {'time to formation [s]':>22}")
    for name in ["expert", *models]:
        for dtype in ("float64", "float32"):
            policy = name if name == "expert" else load_model(name)
            s = evaluate_batched(config.replace(dtype=dtype), policy, episodes=args.episodes, seed=args.seed)["summary"]
            t = s["mean_time_to_formation_s"]
            print(f"{name:<44} {dtype:>8} {s['success_rate']:>8.3f} {s['collision_rate']:>9.3f} "
                  f"{'-' if t is None else f'{t:.3f}':>22}")


if __name__ == "__main__":
    main()
