"""The env under TorchRL: the Gymnasium view through ``GymWrapper``, the PettingZoo one through ``PettingZooWrapper``.

    .venv/bin/python examples/torchrl_env.py [--steps 100] [--n-followers 4] [--max-steps 60]

Each is rolled out with TorchRL's own ``rollout`` (random actions from the
env's action spec) into a TensorDict; TorchRL resets an env whose episode ended.
"""

from __future__ import annotations

import argparse
import warnings

import gymnasium as gym
from torchrl.envs import GymWrapper, PettingZooWrapper

import cascade_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100, help="steps of each rollout")
    parser.add_argument("--n-followers", type=int, default=4)
    parser.add_argument("--max-steps", type=int, default=60, help="episode length in steps")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    options = {"n_followers": args.n_followers, "max_steps": args.max_steps}

    # Centralized: one observation and one action for the whole team.
    env = GymWrapper(gym.make(cascade_env.ENV_ID, **options))
    env.set_seed(args.seed)
    data = env.rollout(args.steps, break_when_any_done=False)
    print(f"GymWrapper: {tuple(data.batch_size)} steps, observation {tuple(data['observation'].shape[1:])}, "
          f"episodes ended {int(data['next', 'done'].sum())}, mean reward {data['next', 'reward'].mean():.3f}")
    env.close()

    # Multi-agent: the followers as one TorchRL group, each with its own observation and reward.
    warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")  # its pinned-version notice
    env = PettingZooWrapper(env=cascade_env.parallel_env(**options), use_mask=False, group_map=None)
    env.set_seed(args.seed)
    data = env.rollout(args.steps, break_when_any_done=False)
    group = data["next", "follower"]
    print(f"PettingZooWrapper: {tuple(data.batch_size)} steps, group 'follower' of "
          f"{group['reward'].shape[1]} agents, observation {tuple(group['observation'].shape[2:])}, "
          f"mean reward {group['reward'].mean():.3f}")
    env.close()


if __name__ == "__main__":
    main()
