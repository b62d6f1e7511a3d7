"""A/B of the throughput benchmark: this checkout against another revision, in turn.

    .venv/bin/python benchmarks/speed_ab.py --baseline REV [--rounds 3]

Runs of ``cascade-formation bench`` minutes apart on a shared machine differ by
more than most single changes gain. This checks the baseline
revision out into a temporary ``git worktree`` and runs a subset of the
benchmark (``training.bench`` functions, the command's step counts) in a fresh
interpreter on each tree in turn, ``--rounds`` times, with ``PYTHONPATH`` on the
tree being timed (an editable install would otherwise import this checkout
both times). Prints, per figure, the median over rounds of each side's medians
and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Each figure the median of 7 timed runs, as the command takes them.
# The float32 and plan rows only where the tree has those options (revisions before them: the rows above).
_PROBE = """
import inspect, json
from training.bench import bench_parallel_env, bench_vector_env
figures = {
    "parallel env, N = 4": bench_parallel_env(3000, 7),
    "vector env, random, N = 4, B = 64": bench_vector_env(64, 4, 500, 7, False),
    "vector env, random, N = 4, B = 1024": bench_vector_env(1024, 4, 200, 7, False),
    "vector env, random, N = 4, B = 4096": bench_vector_env(4096, 4, 100, 7, False),
    "vector env + expert, N = 4, B = 4096": bench_vector_env(4096, 4, 50, 7, True),
}
if "dtype" in inspect.signature(bench_vector_env).parameters:
    figures["vector env, random, N = 4, B = 4096, float32"] = bench_vector_env(4096, 4, 100, 7, False, "float32")
    figures["vector env + expert, N = 4, B = 4096, float32"] = bench_vector_env(4096, 4, 50, 7, True, "float32")
if "observe_plan" in inspect.signature(bench_vector_env).parameters:
    figures["vector env, random, N = 4, B = 4096, plan observed"] = bench_vector_env(4096, 4, 100, 7, False,
                                                                                    observe_plan=True)
    figures["vector env + expert, N = 4, B = 4096, plan observed"] = bench_vector_env(4096, 4, 50, 7, True,
                                                                                     observe_plan=True)
print(json.dumps(figures))
"""


def _probe(tree: Path) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=tree, env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, help="git revision to compare against (a commit, tag or branch)")
    parser.add_argument("--rounds", type=int, default=3, help="runs of each side, alternating (default 3)")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), args.baseline],
                       check=True)
        try:
            runs: dict[str, list[dict[str, float]]] = {"baseline": [], "this": []}
            for r in range(args.rounds):
                runs["baseline"].append(_probe(base))
                runs["this"].append(_probe(ROOT))
                print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    width = max(len(name) for name in runs["this"][0])
    print(f"{'figure':<{width}} {args.baseline[:12]:>14} {'this':>14} {'ratio':>7}")
    for name in runs["this"][0]:
        b = statistics.median(run[name] for run in runs["this"])
        this_runs = [round(run[name]) for run in runs["this"]]
        if name not in runs["baseline"][0]:  # a figure the baseline revision does not have
            print(f"{name:<{width}} {'-':>14} {b:>14,.0f} {'-':>7}   (runs: {this_runs})")
            continue
        a = statistics.median(run[name] for run in runs["baseline"])
        print(f"{name:<{width}} {a:>14,.0f} {b:>14,.0f} {b / a:>7.3f}   "
              f"(runs: {[round(run[name]) for run in runs['baseline']]} / {this_runs})")


if __name__ == "__main__":
    main()
