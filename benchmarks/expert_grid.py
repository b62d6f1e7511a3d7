"""Benchmark: the strategies on every cell of the env's task grid.

    .venv/bin/python benchmarks/expert_grid.py [--episodes 50] [--seed 777] [--policies expert,hybrid,vr]
        [--paths ...] [--formations ...] [--sizes 2,4,6,8,12,16] [--mirror] [--scale 1]
        [--slot-assignment least_squares|optimal|index]
        [--json FILE] [--figure docs/expert_grid.png]

Cells: leader paths x formations (the paper's at N = 4) x team sizes. Each cell runs
``--episodes`` seeded episodes (episode i from ``reset(seed=seed + i)``) of each
policy through ``training.evaluation.evaluate_strategy_batched`` and reports
success, collision rate, mean time to formation and mean final error. A cell whose
slots no unicycle can hold within the limits is refused by the config; it is listed
as refused, with the limit it breaks. ``--mirror`` and ``--scale`` run every
cell on the mirrored path (turning right) or the path's lengths times the scale
(the config's ``mirror_trajectory`` and ``trajectory_scale``). Target: the expert's
success >= 0.98 with no collision in every cell that is not refused.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from cascade_env import CascadeFormationConfig
from cascade_env.core.config import SLOT_ASSIGNMENTS
from cascade_env.core.formations import FORMATIONS
from cascade_env.core.trajectories import TRAJECTORIES
from cascade_env.io import atomic_path
from training.evaluation import evaluate_strategy_batched

_DEFAULT_ASSIGNMENT = CascadeFormationConfig().slot_assignment  # the env's own default

SIZES = (2, 4, 6, 8, 12, 16)


def cells(paths, formations, sizes):
    """``(path, formation, n)`` of the grid; ``paper`` only at its own N = 4."""
    for path, formation, n in itertools.product(paths, formations, sizes):
        if formation == "paper" and n != 4:
            continue
        yield path, formation, n


def run_cell(path: str, formation: str, n: int, policies, episodes: int, seed: int, mirrored: bool = False,
             scale: float = 1.0, slot_assignment: str | None = None) -> dict:
    slot_assignment = _DEFAULT_ASSIGNMENT if slot_assignment is None else slot_assignment
    row = {"trajectory": path, "formation": formation, "n_followers": n, "mirror_trajectory": mirrored,
           "trajectory_scale": scale, "slot_assignment": slot_assignment}
    try:
        config = CascadeFormationConfig(n_followers=n, formation=formation, trajectory=path,
                                        mirror_trajectory=mirrored, trajectory_scale=scale,
                                        slot_assignment=slot_assignment)
    except ValueError as error:
        row["refused"] = str(error)
        return row
    row["max_steps"] = config.max_steps
    for policy in policies:
        t0 = time.perf_counter()
        result = evaluate_strategy_batched(config, policy, episodes=episodes, seed=seed)
        s = result["summary"]
        row[policy] = {
            "success_rate": s["success_rate"], "collision_rate": s["collision_rate"],
            "mean_time_to_formation_s": s["mean_time_to_formation_s"],
            "mean_final_formation_error_m": s["mean_final_formation_error_m"],
            "failed_seeds": [r["seed"] for r in result["episodes"] if not r["success"]],
            "wall_s": time.perf_counter() - t0,
        }
    return row


def draw(rows: list[dict], policy: str, path: Path) -> None:
    """A heat map of ``policy``'s success by cell: one panel per leader path, refused cells hatched."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = list(dict.fromkeys(r["trajectory"] for r in rows))
    forms = list(dict.fromkeys(r["formation"] for r in rows))
    sizes = sorted({r["n_followers"] for r in rows})
    fig, axes = plt.subplots(1, len(paths), figsize=(3.2 * len(paths) + 1, 0.45 * len(forms) + 1.6), squeeze=False)
    for ax, trajectory in zip(axes[0], paths):
        grid = np.full((len(forms), len(sizes)), np.nan)
        for r in rows:
            if r["trajectory"] != trajectory or policy not in r:
                continue
            grid[forms.index(r["formation"]), sizes.index(r["n_followers"])] = r[policy]["success_rate"]
        image = ax.imshow(grid, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
        for i, j in itertools.product(range(len(forms)), range(len(sizes))):
            row = next((r for r in rows if r["trajectory"] == trajectory and r["formation"] == forms[i]
                        and r["n_followers"] == sizes[j]), None)
            if row is None:
                continue
            text = "refused" if "refused" in row else f"{row[policy]['success_rate']:.2f}"
            ax.text(j, i, text, ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(sizes)), [str(n) for n in sizes])
        # Formation names on the first panel only: the panels share rows, and a name
        # on every panel would be written over its left neighbour's last column.
        ax.set_yticks(range(len(forms)), forms if ax is axes[0][0] else [])
        ax.set_title(trajectory)
        ax.set_xlabel("N followers")
    fig.colorbar(image, ax=axes[0].tolist(), label=f"{policy} success rate")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)


def markdown(rows: list[dict], policy: str) -> str:
    """``policy``'s success rate by cell as markdown tables (formations by N), one per leader path.

    A cell reads ``success``, with ``/ collision rate`` where that is not zero, or why it was refused.
    """
    out = []
    sizes = sorted({r["n_followers"] for r in rows})
    for trajectory in dict.fromkeys(r["trajectory"] for r in rows):
        out += [f"\n**{trajectory}** ({policy} success)\n", "| formation | " + " | ".join(f"N = {n}" for n in sizes)
                + " |", "|---|" + "---|" * len(sizes)]
        for formation in dict.fromkeys(r["formation"] for r in rows):
            cells = []
            for n in sizes:
                row = next((r for r in rows if r["trajectory"] == trajectory and r["formation"] == formation
                            and r["n_followers"] == n), None)
                if row is None:
                    cells.append("")
                elif "refused" in row:
                    cells.append("refused")
                elif policy in row:
                    s = row[policy]
                    cell = f"{s['success_rate']:.2f}"
                    cell += f" / {s['collision_rate']:.2f}" if s["collision_rate"] else ""
                    cells.append(f"**{cell}**" if s["success_rate"] < 0.98 or s["collision_rate"] else cell)
                else:
                    cells.append("")
            out.append(f"| {formation} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=777)
    parser.add_argument("--policies", default="expert,hybrid,vr")
    parser.add_argument("--paths", default=",".join(TRAJECTORIES))
    parser.add_argument("--formations", default=",".join(FORMATIONS))
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)))
    parser.add_argument("--mirror", action="store_true", help="every cell's path mirrored (turning right)")
    parser.add_argument("--scale", type=float, default=1.0, help="every cell's path lengths times this")
    parser.add_argument("--slot-assignment", default=_DEFAULT_ASSIGNMENT, choices=list(SLOT_ASSIGNMENTS),
                        help="the config's slot_assignment in every cell")
    parser.add_argument("--json", default=None)
    parser.add_argument("--figure", default=None, help="heat map of the first policy's success (.png)")
    parser.add_argument("--markdown", action="store_true",
                        help="also print each policy's success as markdown tables, one per leader path")
    parser.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                        help="print and draw the cells of earlier runs' --json files instead of running")
    args = parser.parse_args()
    policies = args.policies.split(",")
    rows = []
    if args.merge:
        for name in args.merge:
            rows += json.loads(Path(name).read_text())["cells"]
    header = f"{'path':<13} {'formation':<9} {'N':>3}" + "".join(
        f" | {p + ' succ':>12} {'coll':>5} {'t_form':>7} {'err m':>7}" for p in policies)
    print(header)
    todo = [] if args.merge else cells(args.paths.split(","), args.formations.split(","),
                                       [int(x) for x in args.sizes.split(",")])
    for path, formation, n in todo:
        rows.append(run_cell(path, formation, n, policies, args.episodes, args.seed, args.mirror, args.scale,
                             args.slot_assignment))
    for row in rows:
        path, formation, n = row["trajectory"], row["formation"], row["n_followers"]
        line = f"{path:<13} {formation:<9} {n:>3}"
        if "refused" in row:
            line += f" | refused: {row['refused']}"
        else:
            for p in policies:
                s = row[p]
                ttf = s["mean_time_to_formation_s"]
                line += (f" | {s['success_rate']:>12.3f} {s['collision_rate']:>5.3f} "
                         f"{(ttf if ttf is not None else float('nan')):>7.1f} "
                         f"{s['mean_final_formation_error_m']:>7.3f}")
        print(line, flush=True)
    held = [r for r in rows if "refused" not in r]
    lead = policies[0]
    met = [r for r in held if r[lead]["success_rate"] >= 0.98 and r[lead]["collision_rate"] == 0.0]
    print(f"\n{lead}: {len(met)} of {len(held)} cells at success >= 0.98 with no collision; "
          f"{len(rows) - len(held)} refused; collisions in "
          f"{sum(r[lead]['collision_rate'] > 0 for r in held)} cells")
    for p in policies[1:]:
        ok = sum(r[p]["success_rate"] >= 0.98 and r[p]["collision_rate"] == 0.0 for r in held)
        print(f"{p}: {ok} of {len(held)} cells")
    if args.markdown:
        for p in policies:
            print(markdown(rows, p))
    if args.json:
        with atomic_path(Path(args.json)) as tmp:
            Path(tmp).write_text(json.dumps({"episodes": args.episodes, "seed": args.seed, "cells": rows}, indent=2))
    if args.figure:
        draw(rows, lead, Path(args.figure))


if __name__ == "__main__":
    main()
