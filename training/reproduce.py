"""Reproduce the paper's claim in numbers: cascade vs. hybrid vs. VR-only.

Runs every method on the paper's scenario and on random initial distributions
(all episodes of a method in one batch), prints a table, and writes
``comparison.json`` and ``fig5.png``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.strategies import make_strategy
from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Scenario
from cascade_env.core.metrics import episode_metrics, summarize
from cascade_env.core.recording import Recording, simulate
from cascade_env.core.scenarios import paper_config, paper_initial_poses
from cascade_env.io import write_json_atomic

__all__ = ["METHODS", "TABLE_COLUMNS", "run_method", "reproduce", "format_table"]

#: method -> (strategy, slot assignment, strategy options). The earlier work fixes
#: F_i -> slot i; ``hybrid_assigned`` gives the hybrid the cascade's assignment, to
#: separate the gain of the platoons from the gain of assigning slots. The cascade
#: runs on v0's assignment (each platoon ordered by index); ``cascade_least_squares``
#: on the env's default since v1. The ``*_no_brake`` rows drop our closing-speed brake
#: from the safety layer, leaving the papers' detection and avoidance alone.
METHODS = {
    "vr": ("vr", "index", {}),
    "hybrid": ("hybrid", "index", {}),
    "hybrid_assigned": ("hybrid", "optimal", {}),
    "cascade": ("cascade", "optimal", {}),
    "cascade_least_squares": ("cascade", "least_squares", {}),
    "hybrid_no_brake": ("hybrid", "index", {"brake_gain_per_s": None}),
    "cascade_no_brake": ("cascade", "optimal", {"brake_gain_per_s": None}),
}

TABLE_COLUMNS = (
    ("collision_rate", "collision rate", "{:.3f}"),
    ("mean_avoidance_switches", "avoid. switches", "{:.2f}"),
    ("mean_clearance_detections", "detections", "{:.2f}"),
    ("min_pair_distance_m", "min dist [m]", "{:.3f}"),
    ("formation_rate", "in formation", "{:.3f}"),
    ("mean_time_to_formation_s", "t formation [s]", "{:.1f}"),
    ("mean_final_formation_error_m", "final err [m]", "{:.4f}"),
    ("mean_control_total_variation", "control TV", "{:.1f}"),
)


def run_method(method: str, config: CascadeFormationConfig, follower_pose: np.ndarray, progress=None) -> Recording:
    """Simulate ``method`` of :data:`METHODS` from ``follower_pose`` ``(B, N, 3)``."""
    strategy, assignment, options = METHODS[method]
    cfg = config.replace(slot_assignment=assignment)
    return simulate(cfg, make_strategy(strategy, cfg, **options), follower_pose, progress=progress)


def format_table(title: str, rows: dict[str, dict]) -> str:
    width = max([16] + [len(method) + 1 for method in rows])
    head = f"{'method':<{width}}" + "".join(f"{label:>17}" for _, label, _ in TABLE_COLUMNS)
    lines = [title, head, "-" * len(head)]
    for method, summary in rows.items():
        cells = []
        for key, _, fmt in TABLE_COLUMNS:
            value = summary.get(key)
            cells.append(f"{'-' if value is None else fmt.format(value):>17}")
        lines.append(f"{method:<{width}}" + "".join(cells))
    return "\n".join(lines)


def reproduce(out_dir: str | Path = "runs/reproduce", episodes: int = 200, seed: int = 0,
              progress: bool = True, config: CascadeFormationConfig | None = None) -> dict:
    """Run the comparison; returns the dict written to ``comparison.json``."""
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    config = config or paper_config()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenario = Scenario(config)
    paper_pose = paper_initial_poses(scenario)
    random_pose = scenario.sample_initial_poses(np.random.default_rng(seed), episodes)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=2 * len(METHODS) * config.max_steps, desc="reproduce", unit="step", leave=False)
    tick = (lambda _t: bar.update(1)) if bar is not None else None
    result: dict = {"paper_scenario": {}, "monte_carlo": {}}
    paper_runs = {}
    for method in METHODS:
        rec = run_method(method, config, paper_pose, tick)
        paper_runs[method] = rec
        result["paper_scenario"][method] = summarize(episode_metrics(rec))
        result["monte_carlo"][method] = summarize(episode_metrics(run_method(method, config, random_pose, tick)))
    if bar is not None:
        bar.close()
    result["settings"] = {"episodes": episodes, "seed": seed, "n_followers": config.n_followers,
                          "formation": config.formation, "trajectory": config.trajectory,
                          "dt_s": config.dt_s, "max_steps": config.max_steps}
    write_json_atomic(out / "comparison.json", result)
    from .figures import plot_snapshots

    plot_snapshots({"cascade": paper_runs["cascade"], "hybrid": paper_runs["hybrid"]}, out / "fig5.png",
                   times_s=[0.0, 2.0, 5.0, 9.0, 30.0])
    return result
