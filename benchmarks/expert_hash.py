"""A sha256 of the expert's actions over a grid of cells: the check that a refactoring leaves them bitwise as they were.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/expert_hash.py [--steps 400] [--seeds 3] [--verbose] [--v0]

Every formation (the named ones and a procedural ``random:<seed>``) meets every
leader path (the named ones, the circle mirrored and at scale 0.6, a procedural
``turns:<seed>``), the team size cycling over N = 2 ... 16; a cell the config
refuses (a formation its speeds cannot hold on that path) is hashed as refused.
Each cell is one batched :class:`~cascade_env.core.task.FormationTask` of
``--seeds`` seeded episodes, stepped ``--steps`` times by the cascade expert
(:class:`~baselines.policies.StrategyPolicy`, its float64 actions), with one env
reset to a new seed halfway (a partial reset: the expert plans for that env alone).
Extra cells cover the rest of the expert's inputs: a float32 core, the observed
plan (its observations are hashed too), P.O.P settings of the expert's own, the
expert labelling states another policy drives to (DAgger: the env is stepped with
a mix of the expert's actions and noise), and the hybrid and VR-only strategies.

Printed: the sha256 of every action (``actions``) and of every recorded mode
(``modes``: the strategy's ``mode``), over all cells in order, and for information
that of the shown modes (``display``: ``display_mode``, with the sub-states; where
the code has none, the hash of nothing); ``--verbose`` adds one line per cell.
``--v0`` runs every cell with the earlier env version's fields (``cascade_env.V0_FIELDS``).
Imports only ``cascade_env`` and ``baselines``.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from baselines.policies import StrategyPolicy
from cascade_env import V0_FIELDS
from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import FormationTask

FORMATIONS = ("grid", "wedge", "column", "line", "echelon", "diamond", "paper", "random:7")
#: (trajectory, mirrored, scale)
PATHS = (("straight", False, 1.0), ("circle", False, 1.0), ("circle", True, 1.0), ("circle", True, 0.6),
         ("lane_change", False, 1.0), ("figure_eight", False, 1.0), ("turns:5", False, 1.0))
TEAM_SIZES = (2, 3, 4, 5, 6, 8, 10, 12, 16)


@dataclass(frozen=True)
class Cell:
    """One hashed run: a config's fields, the strategy and how it is driven."""

    fields: dict = field(hash=False)
    strategy: str = "cascade"
    strategy_kwargs: dict = field(default_factory=dict, hash=False)
    dagger: bool = False  # step with a mix of the expert's action and noise
    policy_first: bool = False  # build the policy before the first reset
    observe: bool = False  # hash the observations too

    @property
    def name(self) -> str:
        f = self.fields
        path = f["trajectory"] + ("-mirrored" if f.get("mirror_trajectory") else "") + (
            f"-x{f['trajectory_scale']:g}" if f.get("trajectory_scale", 1.0) != 1.0 else "")
        extra = "".join(f" {k}={v}" for k, v in f.items()
                        if k not in ("n_followers", "formation", "trajectory", "mirror_trajectory", "trajectory_scale"))
        extra += "".join(f" {k}={v}" for k, v in self.strategy_kwargs.items())
        flags = "".join(f" {k}" for k in ("dagger", "policy_first", "observe") if getattr(self, k))
        return f"{self.strategy} N={f['n_followers']} {f['formation']} {path}{extra}{flags}"


def cells() -> list[Cell]:
    """The hashed cells, in order."""
    out = []
    sizes = itertools.cycle(TEAM_SIZES)
    for formation, (trajectory, mirrored, scale) in itertools.product(FORMATIONS, PATHS):
        n = next(sizes)
        if formation == "paper":
            n = 4  # the paper's formation has four slots
        out.append(Cell(dict(n_followers=n, formation=formation, trajectory=trajectory, mirror_trajectory=mirrored,
                             trajectory_scale=scale)))
    base = dict(n_followers=6, formation="grid", trajectory="circle")
    out += [
        Cell({**base, "dtype": "float32"}, policy_first=True),
        Cell({**base, "n_followers": 8, "formation": "wedge", "dtype": "float32"}),
        Cell({**base, "observe_plan": True}, observe=True),
        Cell({**base, "n_followers": 8, "formation": "diamond"}, strategy_kwargs=dict(pop_back_off_m=2.5)),
        Cell({**base, "n_followers": 5, "formation": "wedge", "trajectory": "straight"},
             strategy_kwargs=dict(pop_speed_m_s=0.5)),
        Cell({**base, "n_followers": 8}, dagger=True),
        Cell({**base, "n_followers": 16, "formation": "line", "trajectory": "straight"}, dagger=True),
        Cell({**base, "n_followers": 4, "formation": "wedge", "trajectory": "straight"}, policy_first=True),
        Cell({**base, "n_followers": 12, "formation": "diamond", "trajectory": "straight"}),
        Cell({**base, "n_followers": 16, "formation": "grid", "trajectory": "straight"}),
        Cell({**base, "n_followers": 16, "formation": "diamond", "trajectory": "straight"}),  # seed 2 squeezes
    ]
    for strategy in ("hybrid", "vr"):
        out += [Cell({**base, "n_followers": 8}, strategy=strategy),
                Cell({**base, "n_followers": 5, "formation": "wedge", "trajectory": "straight"}, strategy=strategy)]
    return out


def small_cells() -> list[Cell]:
    """A few cells for a quick check (tests/test_expert_state.py): the sub-states, the plan, DAgger, the hybrid."""
    return [Cell(dict(n_followers=12, formation="diamond", trajectory="straight")),
            Cell(dict(n_followers=6, formation="grid", trajectory="circle", observe_plan=True), observe=True),
            Cell(dict(n_followers=5, formation="wedge", trajectory="lane_change"), dagger=True),
            Cell(dict(n_followers=8, formation="wedge", trajectory="figure_eight", dtype="float32")),
            Cell(dict(n_followers=8, formation="grid", trajectory="circle"), strategy="hybrid")]


def digest(some: list[Cell], steps: int, seeds: int, shown: Any = None, verbose: bool = False,
           defaults: dict | None = None) -> tuple[str, str, int]:
    """``(actions sha256, modes sha256, cells refused)`` of cells ``some`` in order (``shown``, ``defaults``: as
    :func:`run_cell`)."""
    every_action, every_mode = hashlib.sha256(), hashlib.sha256()
    refused = 0
    for cell in some:
        action_digest, mode_digest = run_cell(cell, steps, seeds, shown, defaults)
        refused += action_digest == b"refused"
        every_action.update(action_digest)
        every_mode.update(mode_digest)
        if verbose:
            line = "refused" if action_digest == b"refused" else f"{action_digest.hex()[:16]} {mode_digest.hex()[:16]}"
            print(f"{line}  {cell.name}", flush=True)
    return every_action.hexdigest(), every_mode.hexdigest(), refused


def run_cell(cell: Cell, steps: int, seeds: int, shown: Any = None, defaults: dict | None = None
             ) -> tuple[bytes, bytes]:
    """The cell's ``(actions digest, modes digest)``; ``b"refused"`` twice where the config is refused.

    ``shown``: a hash the policy's ``display_mode`` (where it has one) is fed into, step by step.
    ``defaults``: config fields in place of the config's defaults (the cell's own fields win).
    """
    try:
        config = CascadeFormationConfig(**{**(defaults or {}), **cell.fields})
    except ValueError:
        return b"refused", b"refused"
    task = FormationTask(config, seeds)
    policy = StrategyPolicy(task, cell.strategy, **cell.strategy_kwargs) if cell.policy_first else None
    task.reset(seeds=list(range(seeds)))
    if policy is None:
        policy = StrategyPolicy(task, cell.strategy, **cell.strategy_kwargs)
    actions, modes = hashlib.sha256(), hashlib.sha256()
    noise = np.random.default_rng(11)
    for t in range(steps):
        if t == steps // 2:
            task.reset([0], seeds=[100 + seeds])  # a partial reset: env 0 starts a new episode
        action = policy.actions()
        actions.update(action.tobytes())
        modes.update(np.ascontiguousarray(policy.mode).tobytes())
        if shown is not None and hasattr(policy, "display_mode"):
            shown.update(np.ascontiguousarray(policy.display_mode).tobytes())
        if cell.dagger:
            action = 0.5 * action + 0.5 * noise.uniform(-1.0, 1.0, action.shape)
        task.step(action)
        if cell.observe:
            actions.update(task.observe().tobytes())
    return actions.digest(), modes.digest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=400, help="steps per cell (default 400: 20 s)")
    parser.add_argument("--seeds", type=int, default=3, help="episodes per cell, one batch (default 3)")
    parser.add_argument("--verbose", action="store_true", help="one line per cell")
    parser.add_argument("--small", action="store_true", help="only the quick check's cells (small_cells)")
    parser.add_argument("--v0", action="store_true", help="the earlier env version's fields (cascade_env.V0_FIELDS)")
    args = parser.parse_args()
    start = time.perf_counter()
    shown = hashlib.sha256()
    some = small_cells() if args.small else cells()
    actions, modes, refused = digest(some, args.steps, args.seeds, shown, args.verbose, V0_FIELDS if args.v0 else None)
    print(f"cells {len(some)} ({refused} refused), steps {args.steps}, seeds {args.seeds}, "
          f"{time.perf_counter() - start:.1f} s")
    print(f"actions {actions}")
    print(f"modes   {modes}")
    print(f"display {shown.hexdigest()}  (display_mode, sub-states included; not compared)")


if __name__ == "__main__":
    main()
