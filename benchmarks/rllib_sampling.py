"""Benchmark: env steps/s of RLlib sampling with 1 and 2 env runners (needs the distributed extra).

    .venv/bin/python benchmarks/rllib_sampling.py [--timesteps 20000]

Each run starts a local Ray instance, trains PPO (one shared module) until
``timesteps`` env steps were sampled and reports sampled env steps per second of
wall time (sampling and learning together).
"""

from __future__ import annotations

import argparse
import tempfile

from cascade_env import CascadeFormationConfig
from training.rllib_ppo import train_rllib


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=20_000)
    args = parser.parse_args()
    config = CascadeFormationConfig()
    print(f"{'env runners':>11} {'env steps':>10} {'wall [s]':>9} {'env steps/s (wall)':>19}")
    for runners in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            r = train_rllib(config, tmp, args.timesteps, env_runners=runners, train_batch_size=4000,
                            minibatch_size=500, num_epochs=1)
        print(f"{runners:>11} {r['env_steps']:>10} {r['train_wall_s']:>9.1f} {r['env_steps_per_s']:>19.0f}", flush=True)


if __name__ == "__main__":
    main()
