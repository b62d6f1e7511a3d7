"""DAgger with the cascade expert as the teacher, through the project's training API.

    .venv/bin/python examples/dagger_with_expert.py [--iterations 4] [--episodes-per-iteration 8]
        [--epochs-per-iteration 10] [--max-steps 300] [--episodes 20] [--out runs/example_dagger]

Each iteration drives fleets with the expert (with probability ``beta``, decaying)
or the learner, labels every visited state with the expert's action, and refits
the policy on all the data so far (:func:`training.dagger.train_dagger`).
The learner is then scored against the expert on the same seeded episodes.
"""

from __future__ import annotations

import argparse

from cascade_env import CascadeFormationConfig
from training.dagger import train_dagger
from training.evaluation import evaluate_batched
from training.sb3_models import load_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--episodes-per-iteration", type=int, default=8)
    parser.add_argument("--epochs-per-iteration", type=int, default=10)
    parser.add_argument("--net-arch", type=int, nargs="+", default=[128, 128], help="hidden layer widths")
    parser.add_argument("--max-steps", type=int, default=300, help="episode length in steps")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/example_dagger")
    args = parser.parse_args()
    config = CascadeFormationConfig(max_steps=args.max_steps)
    result = train_dagger(config, args.out, iterations=args.iterations, seed=args.seed, eval_episodes=0,
                          episodes_per_iteration=args.episodes_per_iteration,
                          epochs_per_iteration=args.epochs_per_iteration, net_arch=args.net_arch)
    print(f"{result['model']}: {result['iterations']} iterations, {result['samples']} expert-labelled samples")
    model = load_model(result["model"])
    for name, policy in (("dagger", model), ("expert", "expert")):
        s = evaluate_batched(config, policy, episodes=args.episodes, seed=50_000 + args.seed)["summary"]
        print(f"{name:<7} success rate {s['success_rate']:.3f}, collision rate {s['collision_rate']:.3f}, "
              f"mean return {s['mean_return']:.2f}")


if __name__ == "__main__":
    main()
