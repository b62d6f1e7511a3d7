"""The env under TorchRL: natively (``cascade_env.torchrl``), and through TorchRL's Gymnasium and PettingZoo wrappers.

    .venv/bin/python examples/torchrl_env.py [--steps 100] [--n-followers 4] [--max-steps 60] [--num-envs 64]

* :func:`cascade_env.torchrl.make_env`: ``num_envs`` fleets as one batched TorchRL
  env (as ``VmasEnv`` is for VMAS), the followers as the group ``"follower"``, the
  global state at ``"state"``, the infos asked for under ``("follower", "info")``.
  The fast route for multi-agent training (BenchMARL, TorchRL's MAPPO).
* ``GymWrapper``: the centralized Gymnasium env, one observation for the team.
* ``PettingZooWrapper``: the PettingZoo parallel env, one fleet; it converts every
  info of every agent each step, so it is slow (see benchmarks/torchrl_speed.py).

Each is rolled out with TorchRL's own ``rollout`` (random actions from the
env's action spec) into a TensorDict; TorchRL resets an env whose episode ended.
"""

from __future__ import annotations

import argparse
import warnings

import gymnasium as gym
from torchrl.envs import GymWrapper, PettingZooWrapper

import cascade_env
from cascade_env.torchrl import make_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100, help="steps of each rollout")
    parser.add_argument("--n-followers", type=int, default=4)
    parser.add_argument("--max-steps", type=int, default=60, help="episode length in steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=64, help="fleets of the native batched env")
    args = parser.parse_args()
    options = {"n_followers": args.n_followers, "max_steps": args.max_steps}

    # Native: num_envs fleets stepped together, batch_size [num_envs], the followers as one group.
    env = make_env(num_envs=args.num_envs, seed=args.seed, info_keys=("formation_error_m", "success"), **options)
    data = env.rollout(args.steps, break_when_any_done=False)
    group = data["next", "follower"]
    print(f"native: {tuple(data.batch_size)} (envs, steps), group 'follower' of {env.n_agents} agents, "
          f"observation {tuple(group['observation'].shape[3:])}, state {tuple(data['state'].shape[2:])}, "
          f"infos {sorted(group['info'].keys())}, episodes ended {int(data['next', 'done'].sum())}, "
          f"mean reward {group['reward'].mean():.3f}")
    env.close()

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
