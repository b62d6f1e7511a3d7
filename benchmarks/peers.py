"""This project's envs against its peers (VMAS, PettingZoo MPE), on the same machine in the same minutes.

    python3 -m venv .venv-peers
    .venv-peers/bin/pip install torch==2.13.0 vmas mpe2 && .venv-peers/bin/pip install -e .
    .venv-peers/bin/python benchmarks/peers.py [--rounds 3]

The peers are optional and live in their own venv (VMAS pulls in the old
``gym`` package): VMAS ``simple_spread`` (torch on the CPU, continuous actions)
at 4096 envs and at one, and PettingZoo MPE's ``simple_spread_v3`` (the ``mpe2``
package) as a parallel env, both with 5 agents; this project's parallel env and
vector env at N = 4 (the default, the throughput targets') and N = 5 (the peers' agent count).
Random actions drawn beforehand, not timed; an agent-step is one agent's step.
Each figure is the median of 5 timed runs after a warm-up, in rounds that
alternate the envs, then the median over rounds. A peer that is not installed
is skipped with a note.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from training.bench import _median_rate, bench_parallel_env, bench_vector_env


def vmas_simple_spread(num_envs: int, steps: int, repeats: int, n_agents: int = 5) -> float:
    import torch
    import vmas

    env = vmas.make_env("simple_spread", num_envs=num_envs, device="cpu", continuous_actions=True, seed=0,
                        n_agents=n_agents)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    pool = [[2 * torch.rand((num_envs, 2), generator=gen) - 1 for _ in range(n_agents)] for _ in range(8)]

    def run() -> int:
        with torch.no_grad():
            for k in range(steps):
                env.step(pool[k % 8])
        return steps * num_envs * n_agents

    return _median_rate(run, repeats)


def mpe_simple_spread(steps: int, repeats: int, n_agents: int = 5) -> float:
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=n_agents, continuous_actions=True, max_cycles=10**9)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = [{a: rng.uniform(0, 1, size=env.action_space(a).shape).astype(np.float32) for a in env.possible_agents}
            for _ in range(256)]

    def run() -> int:
        for k in range(steps):
            if not env.agents:
                env.reset()
            env.step(pool[k % 256])
        return steps * n_agents

    return _median_rate(run, repeats)


def figures() -> dict[str, Callable[[], float]]:
    return {
        "this: parallel env, N = 4": lambda: bench_parallel_env(3000, 5),
        "this: parallel env, N = 5": lambda: bench_parallel_env(3000, 5, n_followers=5),
        "this: vector env, N = 4, B = 4096": lambda: bench_vector_env(4096, 4, 100, 5, False),
        "this: vector env, N = 4, B = 4096, float32": lambda: bench_vector_env(4096, 4, 100, 5, False, "float32"),
        "this: vector env, N = 5, B = 4096, float32": lambda: bench_vector_env(4096, 5, 100, 5, False, "float32"),
        "this: vector env, N = 4, B = 1": lambda: bench_vector_env(1, 4, 3000, 5, False),
        "VMAS simple_spread, 5 agents, 4096 envs": lambda: vmas_simple_spread(4096, 50, 5),
        "VMAS simple_spread, 5 agents, 1 env": lambda: vmas_simple_spread(1, 1000, 5),
        "MPE simple_spread_v3, 5 agents (parallel env)": lambda: mpe_simple_spread(3000, 5),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="rounds over all envs, in turn (default 3)")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    runs: dict[str, list[float]] = {}
    skipped: dict[str, str] = {}
    for r in range(args.rounds):
        for name, measure in figures().items():
            if name in skipped:
                continue
            try:
                runs.setdefault(name, []).append(measure())
            except ImportError as exc:
                skipped[name] = f"not installed ({exc.name})"
                runs.pop(name, None)
        print(f"round {r + 1}/{args.rounds} done at {time.strftime('%H:%M:%S')}", flush=True)
    print(f"{'env':<48} {'agent-steps/s':>14}   runs")
    for name, rates in runs.items():
        print(f"{name:<48} {statistics.median(rates):>14,.0f}   {[round(x) for x in rates]}")
    for name, why in skipped.items():
        print(f"{name:<48} {'-':>14}   {why}")


if __name__ == "__main__":
    main()
