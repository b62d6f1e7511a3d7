"""Record the cascade expert at work: a GIF (or an .mp4) of one seeded episode.

    .venv/bin/python examples/record_video.py [--out docs/expert.gif] [--n-followers 8] [--formation wedge]
        [--trajectory circle] [--seed 3] [--size 320] [--frame-skip 4]

The README's picture is this script's default output.
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import cascade_env
from baselines.policies import expert_policy
from cascade_env.video import VideoWriter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="docs/expert.gif")
    parser.add_argument("--n-followers", type=int, default=8)
    parser.add_argument("--formation", default="wedge")
    parser.add_argument("--trajectory", default="circle")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--size", type=int, default=320, help="frame size in pixels")
    parser.add_argument("--frame-skip", type=int, default=4, help="keep every k-th frame")
    parser.add_argument("--max-steps", type=int, default=None, help="episode length (default: the config's)")
    args = parser.parse_args()
    length = {} if args.max_steps is None else {"max_steps": args.max_steps}
    env = gym.make(cascade_env.ENV_ID, n_followers=args.n_followers, formation=args.formation,
                   trajectory=args.trajectory, render_mode="rgb_array", render_size_px=args.size,
                   render_px_per_m=args.size / 14.0, **length)
    expert = expert_policy(env)
    observation, info = env.reset(seed=args.seed)
    with VideoWriter(args.out, fps=env.metadata["render_fps"], frame_skip=args.frame_skip) as video:
        video.add(env.render())
        done = False
        while not done:
            action, _ = expert.predict(observation)
            observation, reward, terminated, truncated, info = env.step(action)
            video.add(env.render())
            done = terminated or truncated
    env.close()
    print(f"{args.out}: success {info['success']}, time to formation {info['time_to_formation_s']} s")


if __name__ == "__main__":
    main()
