"""Benchmark: TorchRL collection frames/s of the native env, beside VMAS and the PettingZooWrapper route.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/torchrl_speed.py [--num-envs 256 4096] [--n-agents 4]
        [--steps-per-batch 20] [--repeats 5] [--max-steps 200] [--pettingzoo-num-envs 4] [--dtype float64]

Each route is collected by TorchRL's single-process collector (``SyncDataCollector``,
``Collector`` from TorchRL 0.15) with a random policy (``policy=None``: uniform
actions from the env's action spec), ``steps-per-batch`` steps of all ``B`` envs a
batch. A *frame* is one env step (TorchRL's count: ``B`` frames per batched step,
each of ``N`` agents). One warm-up batch, then the median over ``repeats`` timed
batches (min and max beside it); at each ``B`` the native and VMAS batches alternate,
so that the load of shared cores weighs on both alike. Routes:

* ``native``: :func:`cascade_env.torchrl.make_env` (``batch_size=[B]``, the
  followers as one group, the global state and the default infos).
* ``vmas``: TorchRL's ``VmasEnv`` of VMAS's ``simple_spread`` with ``n_agents=N``
  and the same ``B``, continuous actions, on the CPU (skipped with a message
  where VMAS is not installed: ``pip install vmas``).
* ``pettingzoo``: ``PettingZooWrapper(cascade_env.parallel_env(...))`` in a
  ``SerialEnv`` of ``pettingzoo-num-envs`` envs (BenchMARL's route for a
  PettingZoo task), with the global state. It converts every info key of every
  agent to tensors each step, so it runs at a small ``B`` only (0 skips it).

Episodes last ``max-steps`` steps in every route (VMAS's ``max_steps``); the
native env's and the PettingZoo env's collisions end theirs earlier. Timings are
wall clock on whatever else runs on the machine: run it on idle cores for figures
to quote.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import time
import warnings
from collections.abc import Callable

import torch
from torchrl.envs import EnvBase, PettingZooWrapper, SerialEnv

import cascade_env
from cascade_env.torchrl import make_env

try:  # TorchRL 0.15 renamed SyncDataCollector to Collector
    from torchrl.collectors import SyncDataCollector as Collector
except ImportError:
    from torchrl.collectors import Collector


def measure(makers: dict[str, Callable[[], EnvBase]], num_envs: int, steps_per_batch: int,
            repeats: int) -> dict[str, list[float]]:
    """Frames/s of ``repeats`` timed batches (after one warm-up) of a collector over each route's env.

    The routes' batches alternate (one of each, ``repeats`` times), so that a change of
    load on shared cores falls on all of them alike.
    """
    frames = num_envs * steps_per_batch
    envs, collectors, batches = {}, {}, {}
    rates: dict[str, list[float]] = {route: [] for route in makers}
    try:
        for route, make in makers.items():
            envs[route] = make()
            collectors[route] = Collector(envs[route], None, frames_per_batch=frames,
                                          total_frames=frames * (repeats + 1))
            batches[route] = iter(collectors[route])
            next(batches[route])  # warm-up: the first reset, the buffers' allocation
        for _ in range(repeats):
            for route in makers:
                start = time.perf_counter()
                batch = next(batches[route])
                rates[route].append(batch.numel() / (time.perf_counter() - start))
    finally:
        for route, collector in collectors.items():
            collector.shutdown()
            if not envs[route].is_closed:
                envs[route].close()
    return rates


def native_env(num_envs: int, n_agents: int, max_steps: int, dtype: str) -> Callable[[], EnvBase]:
    return lambda: make_env(num_envs=num_envs, n_followers=n_agents, max_steps=max_steps, dtype=dtype, seed=0)


def vmas_env(num_envs: int, n_agents: int, max_steps: int) -> Callable[[], EnvBase]:
    from torchrl.envs import VmasEnv

    return lambda: VmasEnv("simple_spread", num_envs=num_envs, n_agents=n_agents, max_steps=max_steps,
                           continuous_actions=True, device="cpu", seed=0)


def pettingzoo_env(num_envs: int, n_agents: int, max_steps: int, dtype: str) -> Callable[[], EnvBase]:
    def one() -> EnvBase:
        return PettingZooWrapper(env=cascade_env.parallel_env(n_followers=n_agents, max_steps=max_steps, dtype=dtype),
                                 use_mask=False, group_map=None, categorical_actions=False, return_state=True)

    return lambda: SerialEnv(num_envs, one)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, nargs="+", default=[256, 4096], help="batch sizes B to measure")
    parser.add_argument("--n-agents", type=int, default=4, help="followers (VMAS: agents) per env")
    parser.add_argument("--steps-per-batch", type=int, default=20, help="batched steps per collected batch")
    parser.add_argument("--repeats", type=int, default=5, help="timed batches per route and B (median reported)")
    parser.add_argument("--max-steps", type=int, default=200, help="episode length in steps")
    parser.add_argument("--pettingzoo-num-envs", type=int, default=4,
                        help="B of the PettingZooWrapper route (0: skip it)")
    parser.add_argument("--dtype", choices=("float64", "float32"), default="float64", help="the native env's dtype")
    args = parser.parse_args()
    for name in ("n_agents", "steps_per_batch", "repeats", "max_steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if any(b < 1 for b in args.num_envs) or args.pettingzoo_num_envs < 0:
        parser.error("--num-envs must be >= 1 and --pettingzoo-num-envs >= 0")
    warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")  # its pinned-version notice
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    has_vmas = importlib.util.find_spec("vmas") is not None
    print(f"torch {torch.__version__} ({torch.get_num_threads()} intra-op thread(s)), N = {args.n_agents} agents, "
          f"{args.steps_per_batch} steps a batch, median of {args.repeats} batches, native dtype {args.dtype}")
    if not has_vmas:
        print("VMAS is not installed (pip install vmas): its rows are skipped")

    rows: list[tuple[str, int, list[float]]] = []

    def run(b: int, makers: dict[str, Callable[[], EnvBase]]) -> None:
        for route, rates in measure(makers, b, args.steps_per_batch, args.repeats).items():
            rows.append((route, b, rates))
            print(f"  measured {route:<10} B = {b:>5}: {statistics.median(rates):>12,.0f} frames/s", flush=True)

    for b in args.num_envs:
        makers = {"native": native_env(b, args.n_agents, args.max_steps, args.dtype)}
        if has_vmas:
            makers["vmas"] = vmas_env(b, args.n_agents, args.max_steps)
        run(b, makers)
    if args.pettingzoo_num_envs:
        b = args.pettingzoo_num_envs
        run(b, {"pettingzoo": pettingzoo_env(b, args.n_agents, args.max_steps, args.dtype)})

    print()
    print(f"{'route':<11} {'B':>6} {'frames/s':>12} {'min':>12} {'max':>12} {'agent-steps/s':>14}")
    for route, b, rates in rows:
        median = statistics.median(rates)
        print(f"{route:<11} {b:>6} {median:>12,.0f} {min(rates):>12,.0f} {max(rates):>12,.0f} "
              f"{median * args.n_agents:>14,.0f}")
    medians = {(route, b): statistics.median(rates) for route, b, rates in rows}
    for b in args.num_envs:
        if ("vmas", b) in medians:
            print(f"native / VMAS at B = {b}: {medians['native', b] / medians['vmas', b]:.2f}x")
    if args.pettingzoo_num_envs:
        pz = medians["pettingzoo", args.pettingzoo_num_envs]
        for b in args.num_envs:
            print(f"native at B = {b} / PettingZooWrapper at B = {args.pettingzoo_num_envs}: "
                  f"{medians['native', b] / pz:.0f}x")


if __name__ == "__main__":
    main()
