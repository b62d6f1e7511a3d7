"""Quick start: the PettingZoo parallel env driven by the cascade expert, then the Gymnasium view.

    .venv/bin/python examples/quickstart.py
"""

import gymnasium as gym

import cascade_env  # registers CascadeFormation-v1
from baselines.policies import expert_policy

# PettingZoo: one agent per follower.
env = cascade_env.parallel_env(n_followers=4, formation="wedge", trajectory="circle")
observations, infos = env.reset(seed=0)
expert = expert_policy(env)
while env.agents:
    observations, rewards, terminations, truncations, infos = env.step(expert(observations))
info = infos["follower_0"]
print(f"parallel env: success {info['success']}, time to formation {info['time_to_formation_s']} s")
env.close()

# Gymnasium: the centralized view, one action for the whole team.
env = gym.make("CascadeFormation-v1", n_followers=6, formation="column")
observation, info = env.reset(seed=0)
expert = expert_policy(env)
terminated = truncated = False
while not (terminated or truncated):
    action, _ = expert.predict(observation)
    observation, reward, terminated, truncated, info = env.step(action)
print(f"gym env: success {info['success']}, collided {info['collided']}")
env.close()
