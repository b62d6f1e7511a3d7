"""Where a vector-env step's time goes, section by section.

Wraps the core's methods of one env with timers and runs its real loop (the
bench's: random actions from a pool, or the cascade expert, autoreset on), so
every section is timed where it runs, with the caches as the step leaves them.
Sections nest: ``Fleet.step`` is inside ``FormationTask.step``, and so on; a
section counts all its calls (an autoreset's formation status and pair geometry
too).
Prints each section's median milliseconds per env step over ``--rounds``
rounds, and its share of the whole step.

    .venv/bin/python benchmarks/step_sections.py                       # B = 4096, N = 4, float64
    .venv/bin/python benchmarks/step_sections.py --dtype float32 --expert
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections import defaultdict
from collections.abc import Callable

import numpy as np

from cascade_env.vector import CascadeFormationVectorEnv
from training.bench import _spawn

# (owner attribute path on the vector env, method name, label); indented labels are nested sections.
SECTIONS = (
    ("", "step", "vector env step"),
    ("task", "step", "  task step (actions in, reward out)"),
    ("task.fleet", "step", "    fleet step (arc, leader, pair geometry)"),
    ("task.fleet", "_pair_geometry", "      pair geometry"),
    ("task", "_update_status", "    formation status (errors, contacts)"),
    ("task", "observe", "  observation"),
    ("task", "_nearest", "    K nearest"),
    ("task", "reset", "  autoresets"),
)
EXPERT = "expert's actions (outside the env step)"


def _owner(venv: CascadeFormationVectorEnv, path: str):
    obj = venv
    for name in filter(None, path.split(".")):
        obj = getattr(obj, name)
    return obj


def _timed(method: Callable, label: str, totals: dict) -> Callable:
    @functools.wraps(method)
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return method(*args, **kwargs)
        finally:
            totals[label] += time.perf_counter() - t0
    return wrapper


def measure(num_envs: int, n_followers: int, dtype: str, expert: bool, steps: int, rounds: int) -> dict[str, float]:
    """Median milliseconds per env step of each section (and of the expert's actions with ``expert``)."""
    venv = CascadeFormationVectorEnv(num_envs, n_followers=n_followers, dtype=dtype,
                                     formation="grid" if n_followers == 4 else "wedge", **_spawn(n_followers))
    venv.reset(seed=0)
    totals: dict[str, float] = defaultdict(float)
    for path, name, label in SECTIONS:
        owner = _owner(venv, path)
        # An instance attribute shadows the class's method: the env's own calls go through the timer.
        setattr(owner, name, _timed(getattr(owner, name), label, totals))
    if expert:
        from baselines.policies import expert_policy

        policy = expert_policy(venv)
        policy.strategy.act = _timed(policy.strategy.act, EXPERT, totals)
        act = lambda k: policy.predict(None)[0]  # noqa: E731
    else:
        pool = np.random.default_rng(0).uniform(-1, 1, size=(8, num_envs, 2 * n_followers)).astype(np.float32)
        act = lambda k: pool[k % 8]  # noqa: E731
    for k in range(steps):  # warm-up
        venv.step(act(k))
    per_round: list[dict[str, float]] = []
    for _ in range(rounds):
        totals.clear()
        for k in range(steps):
            venv.step(act(k))
        per_round.append({label: 1e3 * seconds / steps for label, seconds in totals.items()})
    # A section that ran in some rounds only (autoresets) counts 0 in the others.
    seen = {label for figures in per_round for label in figures}
    return {label: statistics.median(figures.get(label, 0.0) for figures in per_round) for label in seen}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=4096)
    parser.add_argument("--n-followers", type=int, default=4)
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    parser.add_argument("--expert", action="store_true", help="the cascade expert chooses the actions")
    parser.add_argument("--steps", type=int, default=50, help="env steps per round")
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    figures = measure(args.num_envs, args.n_followers, args.dtype, args.expert, args.steps, args.rounds)
    env_ms = figures["vector env step"]
    loop_ms = env_ms + figures.get(EXPERT, 0.0)
    print(f"B = {args.num_envs}, N = {args.n_followers}, {args.dtype}, "
          f"{'expert' if args.expert else 'random'} actions: ms per env step (median of {args.rounds} rounds), "
          "share of the loop")
    for label in [label for _, _, label in SECTIONS] + [EXPERT]:
        if label in figures:
            print(f"{label:<48} {figures[label]:8.3f}  {figures[label] / loop_ms:6.1%}")
    rate = args.num_envs * args.n_followers * 1e3
    print(f"{'agent-steps/s of the env step alone':<48} {rate / env_ms:,.0f}")
    if args.expert:
        print(f"{'agent-steps/s of the loop (expert + env step)':<48} {rate / loop_ms:,.0f}")


if __name__ == "__main__":
    main()
