"""Train PPO with parameter sharing on the SB3 view, save it, reload it and score it.

    .venv/bin/python examples/train_ppo.py [--timesteps 20000] [--n-fleets 8] [--out runs/example_ppo]
        [--max-steps 300] [--episodes 20] [--seed 0]

``FollowerVecEnv`` makes every (fleet, follower) pair one SB3 slot: one policy
drives every follower from its own observation (PPO's timesteps are
agent-steps). The budget here is a demonstration's; the project's recipe is
``python -m training.cli train --algo ppo`` (``training.ppo.train_ppo``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

from cascade_env import CascadeFormationConfig
from cascade_env.sb3 import FollowerVecEnv
from training.evaluation import evaluate_batched


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=20_000, help="PPO agent-steps")
    parser.add_argument("--n-fleets", type=int, default=8, help="fleets stepped side by side")
    parser.add_argument("--n-steps", type=int, default=128, help="PPO rollout length per slot")
    parser.add_argument("--max-steps", type=int, default=300, help="episode length in steps")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/example_ppo")
    args = parser.parse_args()
    config = CascadeFormationConfig(max_steps=args.max_steps)
    venv = VecMonitor(FollowerVecEnv(args.n_fleets, config))
    model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=min(256, args.n_steps * venv.num_envs),
                seed=args.seed, device="cpu", verbose=0)
    model.learn(total_timesteps=args.timesteps)
    path = Path(args.out) / "model.zip"
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)

    reloaded = PPO.load(path, device="cpu")
    # The batched evaluator reads the view (shared) off the model's observation shape.
    summary = evaluate_batched(config, reloaded, episodes=args.episodes, seed=10_000 + args.seed)["summary"]
    print(f"{path}: {model.num_timesteps} agent-steps; over {summary['episodes']} episodes success rate "
          f"{summary['success_rate']:.3f}, collision rate {summary['collision_rate']:.3f}, "
          f"mean return {summary['mean_return']:.2f}")


if __name__ == "__main__":
    main()
