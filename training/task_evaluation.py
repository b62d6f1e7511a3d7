"""A policy against the expert on every cell of a task set: the per-cell table, as JSON and as a heat map.

:func:`evaluate_tasks` runs, for every cell, the policy and the expert on the
same seeded episodes (episode ``i`` of every cell from ``reset(seed=seed + i)``)
with :func:`~training.evaluation.evaluate_batched`, and reports per cell four
figures, each also as the ratio of the policy's to the expert's:

====================  ======================================================================
``success``           success rate (in formation at the end, no collision)
``collision``         collision rate
``time_to_formation`` mean time to formation, s, over the episodes that formed
``control_tv``        mean control total variation (summed ``|u_t - u_{t-1}|`` of the commands)
====================  ======================================================================

A ratio is ``None`` where the expert's figure is 0 or missing (no collisions;
never formed). Each figure is the evaluator's summary entry of
:data:`cascade_env.core.metrics.SUMMARY_NAMES` that :data:`METRICS` names, and the
table records which keys it read.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cascade_env.core.config import CascadeFormationConfig

from .tasks import TaskSet, config_for, load_task_set

__all__ = ["METRICS", "evaluate_tasks", "resolve_policy", "validation_summary", "write_task_table",
           "draw_task_heatmap", "format_task_table", "AXES", "axis_table", "format_axis_table"]

#: The table's figures: name -> (the evaluator's summary key, whether higher is better).
METRICS: dict[str, tuple[str, bool]] = {
    "success": ("success_rate", True),
    "collision": ("collision_rate", False),
    "time_to_formation": ("mean_time_to_formation_s", False),
    "control_tv": ("mean_control_total_variation", False),
}


def _ratio(value: float | None, expert: float | None) -> float | None:
    if value is None or expert is None or expert == 0 or not math.isfinite(expert):
        return None
    return float(value) / float(expert)


def _number(value: Any) -> float | None:
    return None if value is None else float(value)


def resolve_policy(policy: Any) -> tuple[Any, str, tuple[dict, str] | None]:
    """``(policy for evaluate_batched, label, (record, where) or None)`` of a policy spec or model.

    A built-in name stays a name; a path or ``pretrained:NAME`` is loaded, with
    its training record; a live SB3 model brings the record attached to it.
    """
    from .evaluation import BUILTIN_POLICIES
    from .records import RECORD_ATTRIBUTE
    from .registry import model_record
    from .sb3_models import load_model

    if isinstance(policy, str) and policy in BUILTIN_POLICIES:
        return policy, policy, None
    if isinstance(policy, (str, Path)):
        found = model_record(str(policy))
        return load_model(str(policy)), str(policy), found
    record = getattr(policy, RECORD_ATTRIBUTE, None)
    return policy, "model", (record, "the model's training record") if isinstance(record, dict) else None


def evaluate_tasks(policy: Any, task_set: TaskSet | str | None = None,
                   base_config: CascadeFormationConfig | None = None, episodes: int = 50, seed: int = 0,
                   label: str | None = None, progress: bool = False,
                   expert_from: Mapping[str, Any] | None = None,
                   action_filter_alpha: float | None = None, batch_cells: bool = True) -> dict[str, Any]:
    """Score ``policy`` and the expert on ``episodes`` seeded episodes of every cell of ``task_set``.

    Args:
        policy: a strategy name (``expert``, ``hybrid``, ``vr``), ``random``, an
            SB3 model, a saved one's path or ``pretrained:NAME`` (a shared model
            acts on any team size; a central one on its own only).
        task_set: a :class:`~training.tasks.TaskSet`, a preset's name or a
            task-set file; default: the one the model's training record names,
            else the one cell of the base config.
        base_config: every field but the cell's; default: the model's recorded
            config, else the env's default. A model's record is checked against
            it: other observation options (``observe_plan``, ``n_neighbours``,
            ...) are refused with a ``ValueError`` naming both values.
        episodes: episodes per cell, an integer >= 1.
        seed: episode ``i`` of every cell starts from ``reset(seed=seed + i)``, an integer >= 0.
        label: the policy's name in the table (default: the strategy's name, the
            model's path, or ``model``).
        progress: print one line per cell as it is scored.
        expert_from: a table of an earlier call on the same task set, base config,
            episodes and seed, whose expert figures are taken instead of running the
            expert again (they would be the same: every episode is seeded); another
            table is refused, naming what differs.
        action_filter_alpha: a model's deployment low-pass on its actions
            (:class:`~training.model_policy.ModelPolicy`); ``None``: the model's
            training record's (0 without one). Refused for a built-in policy.
        batch_cells: step the cells of one team size that are every combination of
            their formations and paths (:func:`~training.tasks.variant_groups`) as one
            batch (:func:`~training.evaluation.evaluate_cells_batched`): the same
            episodes, to rounding on straight paths and in a model's batched arithmetic,
            in a fraction of the time. ``False``: one batch per cell. ``random`` is
            always scored cell by cell.

    Returns ``{"task_set", "policy", "action_filter_alpha" (the model's low-pass as
    applied; ``None`` for a built-in), "episodes", "seed", "base_config",
    "trained_on", "metrics", "summary_keys", "cells": [...], "overall"}``:
    each cell ``{"cell", "n_followers", "formation", "trajectory", "policy":
    {metric: value}, "expert": {...}, "vs_expert": {metric: ratio},
    "policy_summary", "expert_summary"}`` (the last two the evaluator's
    summaries whole); ``overall`` the cells' mean of each figure and ratio, the
    least success ratio, the largest collision rate and the fraction of cells
    the policy is faster to formation in; ``trained_on`` the task set the
    model's record names (``None``: one config, or no record).
    """
    from .evaluation import evaluate_batched
    from .model_policy import check_action_filter_alpha, record_action_filter_alpha
    from .records import check_model_config, config_from_dict, config_to_dict, record_task_set
    from .sb3_models import model_view
    from .tasks import TaskCell

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    policy, default_label, found = resolve_policy(policy)
    label = default_label if label is None else label
    if isinstance(policy, str):
        if action_filter_alpha is not None:
            raise ValueError(f"action_filter_alpha applies to a learned model's actions, not to {policy!r}; "
                             "leave it None")
        applied_alpha = None
    else:
        applied_alpha = (record_action_filter_alpha(policy) if action_filter_alpha is None
                         else check_action_filter_alpha(action_filter_alpha))
    trained_on = None
    if found is not None:
        record, where = found
        trained_on = record_task_set(record, where)
        if base_config is None:
            base_config = config_from_dict(record.get("config", {}), f"{where}: ")
        check_model_config(record, base_config, f"the model ({where})")
    base = CascadeFormationConfig() if base_config is None else base_config
    if task_set is None:
        if trained_on is not None:
            task_set = trained_on
        elif isinstance(base.formation, str):
            task_set = TaskSet("config", (TaskCell(base.n_followers, base.formation, base.trajectory,
                                                  base.mirror_trajectory, base.trajectory_scale),))
        else:
            raise ValueError("the base config has custom formation slots, which no task cell names: give a task set")
    task_set = load_task_set(task_set)
    configs = [config_for(cell, base) for cell in task_set.cells]  # every cell checked before any episode runs
    if not isinstance(policy, str):
        from cascade_env.core.task import observation_layout

        for cell, config in zip(task_set.cells, configs):
            try:
                model_view(policy, config, len(observation_layout(config)))
            except ValueError as exc:
                raise ValueError(f"cell {cell.name}: {exc}") from None
    keys = {m: key for m, (key, _) in METRICS.items()}
    experts = None if expert_from is None else _reused_experts(expert_from, task_set, base, episodes, seed)
    if batch_cells and not (isinstance(policy, str) and policy == "random"):
        mine_all = _grouped(task_set, configs, base, policy, episodes, seed, label, applied_alpha)
        expert_all = _grouped(task_set, configs, base, "expert", episodes, seed) if experts is None else experts
    else:
        mine_all = {cell.name: evaluate_batched(config, policy, episodes, seed, label=label,
                                                action_filter_alpha=applied_alpha)["summary"]
                    for cell, config in zip(task_set.cells, configs)}
        expert_all = experts if experts is not None else {
            cell.name: evaluate_batched(config, "expert", episodes, seed)["summary"]
            for cell, config in zip(task_set.cells, configs)}
    cells = []
    for cell in task_set.cells:
        mine, expert = mine_all[cell.name], expert_all[cell.name]
        row_policy = {m: _number(mine[k]) for m, k in keys.items()}
        row_expert = {m: _number(expert[k]) for m, k in keys.items()}
        cells.append({**{"cell": cell.name}, **cell.to_dict(), "policy": row_policy, "expert": row_expert,
                      "vs_expert": {m: _ratio(row_policy[m], row_expert[m]) for m in METRICS},
                      "policy_summary": mine, "expert_summary": expert})
        if progress:
            r = cells[-1]["vs_expert"]
            fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
            print(f"{cell.name}: success {fmt(row_policy['success'])} (expert {fmt(row_expert['success'])}), "
                  f"ratios " + ", ".join(f"{m} {fmt(r[m])}" for m in METRICS), flush=True)
    return {"task_set": task_set.to_dict(), "policy": label, "action_filter_alpha": applied_alpha,
            "episodes": episodes, "seed": seed, "base_config": config_to_dict(base),
            "trained_on": None if trained_on is None else trained_on.to_dict(),
            "metrics": list(METRICS), "summary_keys": keys,
            "cells": cells, "overall": _overall(cells)}


def _reused_experts(table: Mapping[str, Any], task_set: TaskSet, base: CascadeFormationConfig, episodes: int,
                    seed: int) -> dict[str, dict]:
    """The expert summaries of ``table`` by cell, where it scored the same episodes; ValueError otherwise."""
    from .records import config_to_dict

    wanted = {"task_set": task_set.to_dict(), "base_config": config_to_dict(base), "episodes": episodes, "seed": seed}
    differ = [k for k, v in wanted.items() if table.get(k) != v]
    if differ:
        raise ValueError(f"expert_from: that table scored other episodes (its {', '.join(differ)} differ); "
                         "the expert's figures can be reused only for the same task set, base config, episodes "
                         "and seed")
    return {c["cell"]: c["expert_summary"] for c in table["cells"]}


def _grouped(task_set: TaskSet, configs: list[CascadeFormationConfig], base: CascadeFormationConfig, policy: Any,
             episodes: int, seed: int, label: str | None = None, alpha: float | None = None) -> dict[str, dict]:
    """Each cell's :func:`~training.evaluation.evaluate_batched` summary, its redraw group stepped as one batch."""
    from .evaluation import evaluate_batched, evaluate_cells_batched
    from .tasks import group_config, variant_groups

    out: dict[str, dict] = {}
    for group in variant_groups(task_set):
        if len(group) == 1:
            k = group[0]
            out[task_set.cells[k].name] = evaluate_batched(configs[k], policy, episodes, seed, label=label,
                                                           action_filter_alpha=alpha)["summary"]
            continue
        batch = group_config([task_set.cells[k] for k in group], base)
        results = evaluate_cells_batched([configs[k] for k in group], batch, policy, episodes, seed, label=label,
                                         action_filter_alpha=alpha)
        for k, result in zip(group, results):
            out[task_set.cells[k].name] = result["summary"]
    return out


def validation_summary(policy: Any, task_set: TaskSet, base_config: CascadeFormationConfig, episodes: int,
                       seed: int) -> dict[str, Any]:
    """The evaluator's summary of ``policy`` over a task set: ``episodes`` in all, spread over the cells.

    The cells' summaries (:func:`~training.evaluation.evaluate_batched`, cell
    ``k``'s episode ``i`` seeded ``seed + i``) combined by their episodes:
    ``episodes`` summed, ``min_*`` figures the least, the others the
    episode-weighted mean of the cells that have them (``None`` where none
    has); ``cells`` holds each cell's summary by name. What training scores
    its iterates with on a task set (no expert runs).
    """
    from .evaluation import evaluate_batched, evaluate_cells_batched
    from .tasks import group_config, split_count, variant_groups

    counts = split_count(episodes, len(task_set))
    summaries: dict[str, dict] = {}
    # A redraw group whose cells have as many episodes each is stepped as one batch (the same episodes).
    for group in variant_groups(task_set):
        cells = [task_set.cells[k] for k in group]
        if len(group) > 1 and len({counts[k] for k in group}) == 1:
            results = evaluate_cells_batched([config_for(c, base_config) for c in cells],
                                             group_config(cells, base_config), policy, counts[group[0]], seed)
            summaries.update({c.name: r["summary"] for c, r in zip(cells, results)})
        else:
            summaries.update({c.name: evaluate_batched(config_for(c, base_config), policy, counts[k], seed)["summary"]
                              for c, k in zip(cells, group)})
    summaries = {c.name: summaries[c.name] for c in task_set.cells}  # in the set's order
    out: dict[str, Any] = {}
    first = next(iter(summaries.values()))
    for key in first:
        values = [(s.get(key), n) for s, n in zip(summaries.values(), counts)]
        known = [(v, n) for v, n in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if key == "episodes":
            out[key] = int(sum(counts))
        elif not known:
            out[key] = None
        elif key.startswith("min_"):
            out[key] = float(min(v for v, _ in known))
        else:
            out[key] = float(sum(v * n for v, n in known) / sum(n for _, n in known))
    out["cells"] = summaries
    return out


def _mean(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(sum(known) / len(known)) if known else None


def _overall(cells: list[dict]) -> dict[str, Any]:
    out: dict[str, Any] = {"cells": len(cells)}
    for m in METRICS:
        out[f"mean_{m}"] = _mean([c["policy"][m] for c in cells])
        out[f"mean_{m}_expert"] = _mean([c["expert"][m] for c in cells])
        out[f"mean_{m}_vs_expert"] = _mean([c["vs_expert"][m] for c in cells])
    success = [c["vs_expert"]["success"] for c in cells if c["vs_expert"]["success"] is not None]
    out["min_success_vs_expert"] = min(success) if success else None
    out["max_collision"] = max(c["policy"]["collision"] for c in cells)
    faster = [c["vs_expert"]["time_to_formation"] < 1.0 for c in cells if c["vs_expert"]["time_to_formation"]
              is not None]
    out["fraction_faster_to_formation"] = float(sum(faster) / len(faster)) if faster else None
    return out


#: The factors of a cell a per-axis table groups by (:func:`axis_table`).
AXES = ("n_followers", "formation", "trajectory")


def axis_table(result: Mapping[str, Any]) -> dict[str, Any]:
    """Per held-out factor: success, collisions and time to formation of the cells that hold it.

    ``result`` is an :func:`evaluate_tasks` table. For each axis of :data:`AXES` and
    each of its values, the cells with that value are summarized as the table's
    ``overall`` summarizes all of them (:func:`_overall`: the policy's and the
    expert's means and the mean ratios); ``"combined"`` is the table's own overall.
    So a reader sees which axis fails: a team size, a formation or a path.
    Returns ``{"policy", "task_set", "axes": {axis: {value: summary}}, "combined"}``.
    """
    cells = list(result["cells"])
    axes: dict[str, dict[str, Any]] = {}
    for axis in AXES:
        values = list(dict.fromkeys(c[axis] for c in cells))
        axes[axis] = {str(v): _overall([c for c in cells if c[axis] == v]) for v in values}
    return {"policy": result["policy"], "task_set": result["task_set"]["name"], "axes": axes,
            "combined": result["overall"]}


def format_axis_table(axes: Mapping[str, Any]) -> str:
    """:func:`axis_table` as text: one line per factor value, the policy's figures against the expert's."""
    fmt = lambda x, spec: "-" if x is None else format(x, spec)  # noqa: E731
    rows = [(f"{axis}={value}", summary) for axis, by_value in axes["axes"].items()
            for value, summary in by_value.items()] + [("combined", axes["combined"])]
    width = max(len(name) for name, _ in rows)
    lines = [f"{'factor':<{width}} {'cells':>5} {'success':>8} {'(expert)':>8} {'x expert':>8} {'collision':>9} "
             f"{'t_form [s]':>10} {'(expert)':>8}"]
    for name, o in rows:
        lines.append(f"{name:<{width}} {o['cells']:>5} {fmt(o['mean_success'], '.3f'):>8} "
                     f"{fmt(o['mean_success_expert'], '.3f'):>8} {fmt(o['mean_success_vs_expert'], '.3f'):>8} "
                     f"{fmt(o['mean_collision'], '.3f'):>9} {fmt(o['mean_time_to_formation'], '.1f'):>10} "
                     f"{fmt(o['mean_time_to_formation_expert'], '.1f'):>8}")
    lines.append(f"{axes['policy']} on {axes['task_set']!r}, by factor")
    return "\n".join(lines)


def write_task_table(result: Mapping[str, Any], path: str | Path) -> Path:
    """The table of :func:`evaluate_tasks` as JSON at ``path``, atomically (a crash leaves the old file)."""
    from cascade_env.io import write_json_atomic

    return write_json_atomic(path, dict(result))


def format_task_table(result: Mapping[str, Any]) -> str:
    """The table as text: one line per cell, the policy's figures and their ratios to the expert's."""
    fmt = lambda x, spec: "-" if x is None else format(x, spec)  # noqa: E731
    width = max([len("cell")] + [len(c["cell"]) for c in result["cells"]])
    head = (f"{'cell':<{width}} {'success':>8} {'(expert)':>8} {'collision':>9} {'(expert)':>8} "
            f"{'t_form [s]':>10} {'x expert':>8} {'control TV':>10} {'x expert':>8}")
    lines = [head]
    for c in result["cells"]:
        p, e, r = c["policy"], c["expert"], c["vs_expert"]
        lines.append(f"{c['cell']:<{width}} {fmt(p['success'], '.3f'):>8} {fmt(e['success'], '.3f'):>8} "
                     f"{fmt(p['collision'], '.3f'):>9} {fmt(e['collision'], '.3f'):>8} "
                     f"{fmt(p['time_to_formation'], '.1f'):>10} {fmt(r['time_to_formation'], '.2f'):>8} "
                     f"{fmt(p['control_tv'], '.1f'):>10} {fmt(r['control_tv'], '.2f'):>8}")
    o = result["overall"]
    faster = o["fraction_faster_to_formation"]
    lines.append(f"{result['policy']} on {o['cells']} cells of {result['task_set']['name']!r} "
                 f"({result['episodes']} episodes each, seed {result['seed']}): success vs expert mean "
                 f"{fmt(o['mean_success_vs_expert'], '.3f')}, least {fmt(o['min_success_vs_expert'], '.3f')}; "
                 f"collisions at most {fmt(o['max_collision'], '.3f')}; faster to formation in "
                 f"{fmt(None if faster is None else 100 * faster, '.0f')} % of cells")
    return "\n".join(lines)


def draw_task_heatmap(result: Mapping[str, Any], path: str | Path) -> Path:
    """A heat map of the table at ``path`` (any format matplotlib writes by suffix), atomically.

    Rows are cells, columns the figures; each square shows the policy's ratio to
    the expert's, coloured by how much better (green) or worse (red) it is, on a
    log scale from half to twice as good (for success higher is better, for the
    others lower). Where the expert's figure is 0 (no collisions) the square
    says ``= 0`` (the policy's is 0 too, neutral) or the policy's figure (worse);
    grey with ``-``: no figure (neither formed).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from cascade_env.io import atomic_path

    cells = result["cells"]
    metrics = list(result.get("metrics", METRICS))
    higher_better = [METRICS.get(m, ((), True))[1] for m in metrics]
    # log2 of "how many times better" (+1 twice as good, -1 half as good), and the text of each square.
    goodness = np.full((len(cells), len(metrics)), np.nan)
    texts = [["-"] * len(metrics) for _ in cells]
    for i, c in enumerate(cells):
        for j, m in enumerate(metrics):
            r, mine, expert = c["vs_expert"].get(m), c["policy"].get(m), c["expert"].get(m)
            if r is not None:
                with np.errstate(divide="ignore"):
                    goodness[i, j] = np.log2(r) if higher_better[j] else -np.log2(r)
                texts[i][j] = f"{r:.2f}"
            elif mine is not None and expert == 0:  # no ratio to 0: equal, or worse (better) by any amount
                better = 0.0 if mine == 0 else (1.0 if higher_better[j] else -1.0)
                goodness[i, j] = better
                texts[i][j] = "= 0" if mine == 0 else f"{mine:.3g} vs 0"
    colours = plt.get_cmap("RdYlGn").with_extremes(bad="0.85")
    fig, ax = plt.subplots(figsize=(1.6 * len(metrics) + 2.6, 0.32 * len(cells) + 1.4))
    image = ax.imshow(np.ma.masked_invalid(np.clip(goodness, -1, 1)), cmap=colours, vmin=-1, vmax=1, aspect="auto")
    for i in range(len(cells)):
        for j in range(len(metrics)):
            ax.text(j, i, texts[i][j], ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(metrics)), [m.replace("_", " ") for m in metrics], fontsize=8)
    ax.set_yticks(range(len(cells)), [c["cell"] for c in cells], fontsize=7)
    ax.set_title(f"{result.get('policy', 'policy')} / expert on {result['task_set']['name']!r} "
                 f"({result.get('episodes', '?')} episodes per cell)", fontsize=9)
    bar = fig.colorbar(image, ax=ax, ticks=[-1, 0, 1])
    bar.ax.set_yticklabels(["half as good", "as the expert", "twice as good"], fontsize=7)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path
