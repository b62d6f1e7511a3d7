"""Task sets: the (team size, formation, leader path) cells a policy is trained and scored on.

A :class:`TaskCell` is one task, a :class:`TaskSet` a named, ordered set of
them. A cell becomes a config by :func:`config_for` (``base.replace(...)``:
the base config's every other field, and the episode-budget rule's
``max_steps`` again for the cell's team size where the base has it by the
rule). :func:`mixture_for` makes the SB3 task mixture of a set
(:class:`~cascade_env.mixture.TaskMixtureVecEnv`).

Presets (:data:`PRESETS`, :func:`load_task_set` by name):

=========================  ==========================================================================
``train-grid``             N = 2, 4, 6, 8 x formations grid, wedge, column, line x paths straight,
                           circle (32 cells)
``train-grid-both-turns``  ``train-grid`` and its 16 circle cells mirrored (the circle turning right
                           too: the same path family, so no held-out cell), 48 cells. A policy
                           trained on circles that turn left only does not take a right turn
``train-grid-all-turns``   ``train-grid-both-turns`` and its 32 circle cells at ``scale`` 0.6 (radius
                           7.2 m, turning 0.056 rad/s at 0.4 m/s, both ways), 80 cells: the sharpest
                           turn of the figure-eight is 0.052 rad/s
``train-families``         N = 2, 4, 6, 8, 10 (:data:`FAMILY_SIZES`) x the four named formations and
                           4 procedural templates ``random:<seed>`` of each size x the straight
                           line, the four circles of ``train-grid-all-turns`` and 4 procedural
                           paths ``turns:<seed>`` (360 cells); its episodes re-draw their cell
                           within their team size at every reset (``redraw``)
``train-families-wide``    the same at N = 14 and 18 too (:data:`WIDE_FAMILY_SIZES`), either side
                           of the held-out 12 and 16, a circle only where all of a size's
                           formations hold it (488 cells)
``held-out``               N = 3, 5, 12 x formations echelon, diamond x paths lane_change,
                           figure_eight (12 cells): every factor is one ``train-grid`` never has,
                           so no cell is in both
``held-out-wide``          ``held-out`` and its cells at N = 16 (16 cells)
``held-out-extrapolation`` N = 24: echelon on the lane change, diamond on both held-out paths
                           (3 cells), past every training size
``held-out-factors``       one held-out factor at a time, the others the default task's: N = 3, 5,
                           12 (grid, straight), echelon and diamond (N = 4, straight), lane_change
                           and figure_eight (N = 4, grid) (7 cells, none in ``train-grid``): which
                           factor a policy does not generalize to
``default``                the env's default task, N = 4, grid, straight (1 cell)
``benchmark``              the cells RL from scratch is benchmarked on (``benchmarks/rl_cells.py``):
                           the default task, its path a circle, its team N = 8, and one platoon of
                           8 (column, straight), where every follower queues behind another (4 cells)
``smoke``                  N = 2, 3, two formations, both training paths (2 cells): for tests and
                           quick checks
=========================  ==========================================================================

A task-set file is JSON::

    {"name": "my-set",
     "cells": [{"n_followers": 4, "formation": "grid", "trajectory": "straight"}, ...],
     "product": {"n_followers": [2, 4], "formation": ["wedge"], "trajectory": ["straight", "circle"]}}

``cells`` lists cells one by one, ``product`` gives every combination of its
three lists (team size first, then formation, then path, then the optional
``"mirrored": [false, true]`` and ``"scale": [1, 0.6]``); either or both (the
listed cells first), at least one cell in all, none twice. A cell's optional
``"mirrored": true`` reflects its path (turns right where the path turns left)
and ``"scale": S`` multiplies its lengths (turns 1/S times as sharply).
``name`` is optional (default: the file's stem). A cell's formation is one of
``cascade_env.core.formations.FORMATIONS``, its path one of
``cascade_env.core.trajectories.TRAJECTORIES``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import (
    N_FOLLOWERS_MAX,
    TRAJECTORY_SCALE_MAX,
    TRAJECTORY_SCALE_MIN,
    CascadeFormationConfig,
    cell_name,
    path_name,
    variants_name,
)
from cascade_env.core.formations import FORMATIONS, is_formation_name, random_formation_name
from cascade_env.core.trajectories import TRAJECTORIES, is_trajectory_name, random_path_name

__all__ = ["TaskCell", "TaskSet", "PRESETS", "HELD_OUT_FACTORS", "TRAINING_PRESETS", "FAMILY_SIZES",
           "WIDE_FAMILY_SIZES",
           "family_names", "held_out_factors_in", "fleet_counts", "config_for", "configs_for", "mixture_for",
           "split_count", "variant_groups", "group_config", "group_name",
           "load_task_set", "task_set_from_dict", "overlap", "shared_factors"]

_CELL_KEYS = ("n_followers", "formation", "trajectory")
_PATH_KEYS = ("mirrored", "scale")  # optional: the path's variant within its family


@dataclass(frozen=True, order=True)
class TaskCell:
    """One task: ``n_followers`` followers in the named ``formation`` behind a leader on ``trajectory``.

    ``mirrored`` reflects the path (the config's ``mirror_trajectory``: turns
    left become turns right) and ``scale`` multiplies its lengths (the config's
    ``trajectory_scale``: 0.6 turns 1/0.6 times as sharply); either keeps the
    path family, so a mirrored or tighter circle is a ``circle`` cell for the
    split. Checked when built: ``n_followers`` an integer in ``[1, 4096]``,
    ``formation`` one of ``FORMATIONS``, ``trajectory`` one of
    ``TRAJECTORIES``, ``mirrored`` a bool, ``scale`` a number in ``[0.01,
    100]``; anything else raises ``ValueError`` naming the field, what it
    accepts and what it got.
    Whether the formation can be held on the path at the base config's speeds
    is the config's check (:func:`config_for`).
    """

    n_followers: int
    formation: str
    trajectory: str
    mirrored: bool = False
    scale: float = 1.0

    def __post_init__(self) -> None:
        n = self.n_followers
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= N_FOLLOWERS_MAX:
            raise ValueError(f"n_followers must be an integer in [1, {N_FOLLOWERS_MAX}], got {n!r}")
        if not is_formation_name(self.formation):
            raise ValueError(f"formation must be one of {list(FORMATIONS)} or 'random:<seed>', got "
                             f"{self.formation!r}")
        if not is_trajectory_name(self.trajectory):
            raise ValueError(f"trajectory must be one of {sorted(TRAJECTORIES)} or 'turns:<seed>', got "
                             f"{self.trajectory!r}")
        if not isinstance(self.mirrored, bool):
            raise ValueError(f"mirrored must be true or false, got {self.mirrored!r}")
        real = isinstance(self.scale, (int, float)) and not isinstance(self.scale, bool)
        if not real or not TRAJECTORY_SCALE_MIN <= self.scale <= TRAJECTORY_SCALE_MAX:
            raise ValueError(f"scale must be a number in [{TRAJECTORY_SCALE_MIN:g}, {TRAJECTORY_SCALE_MAX:g}], "
                             f"got {self.scale!r}")
        object.__setattr__(self, "scale", float(self.scale))
        if self.trajectory == "straight" and (self.mirrored or self.scale != 1.0):
            # The straight line is its own mirror image at any scale: such a cell would be the
            # plain straight cell under another name, counted twice in a set.
            raise ValueError(f"cell N{self.n_followers}-{self.formation}-straight: mirrored and scale change "
                             f"nothing on a straight path; leave them out (got mirrored={self.mirrored!r}, "
                             f"scale={self.scale:g})")

    @property
    def name(self) -> str:
        """``N<followers>-<formation>-<trajectory>[-mirrored][-x<scale>]``, as :func:`cascade_env.mixture.task_name`."""
        return cell_name(self.n_followers, self.formation, self.trajectory, self.mirrored, self.scale)

    def to_dict(self) -> dict[str, Any]:
        """The cell as the file format writes it; ``mirrored`` and ``scale`` only where not the default's."""
        out: dict[str, Any] = {"n_followers": self.n_followers, "formation": self.formation,
                               "trajectory": self.trajectory}
        if self.mirrored:
            out["mirrored"] = True
        if self.scale != 1.0:
            out["scale"] = self.scale
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "") -> TaskCell:
        """A cell from ``{"n_followers", "formation", "trajectory"[, "mirrored", "scale"]}``; errors name ``where``."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}a cell must be an object with keys {list(_CELL_KEYS)} (and optionally "
                             f"{list(_PATH_KEYS)}), got {data!r}")
        unknown = sorted(set(data) - set(_CELL_KEYS) - set(_PATH_KEYS))
        missing = [k for k in _CELL_KEYS if k not in data]
        if unknown or missing:
            raise ValueError(f"{where}a cell has the keys {list(_CELL_KEYS)} (and optionally {list(_PATH_KEYS)}); "
                             + ", ".join(p for p in (f"unknown {unknown}" if unknown else "",
                                                     f"missing {missing}" if missing else "") if p)
                             + f" in {dict(data)!r}")
        try:
            return cls(**{k: data[k] for k in _CELL_KEYS}, **{k: data[k] for k in _PATH_KEYS if k in data})
        except ValueError as exc:
            raise ValueError(f"{where}{exc}") from None


@dataclass(frozen=True)
class TaskSet:
    """A named, ordered, non-empty set of distinct :class:`TaskCell`; frozen and checked when built.

    ``redraw``: a task mixture of the set (:func:`mixture_for`) batches the cells of one
    team size together where they are every combination of their formations and paths
    (:func:`variant_groups`), one sub-batch each whose episodes re-draw their formation and
    path at every reset (the config's ``formation_variants`` and ``path_variants``),
    rather than one sub-batch per cell: the same cells, drawn uniformly, in fewer and
    larger arrays. Scores (:mod:`training.task_evaluation`) stay per cell either way.
    """

    name: str
    cells: tuple[TaskCell, ...]
    redraw: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.redraw, (bool, np.bool_)):
            raise ValueError(f"task set {self.name!r}: redraw must be true or false, got {self.redraw!r}")
        object.__setattr__(self, "redraw", bool(self.redraw))
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"a task set's name must be a non-empty string, got {self.name!r}")
        if isinstance(self.cells, (str, bytes, Mapping)) or not isinstance(self.cells, Iterable):
            raise ValueError(f"task set {self.name!r}: cells must be a sequence of TaskCell, got {self.cells!r}")
        cells = tuple(self.cells)
        bad = [i for i, c in enumerate(cells) if not isinstance(c, TaskCell)]
        if bad:
            raise ValueError(f"task set {self.name!r}: cells must be TaskCell; item(s) {bad} are not")
        if not cells:
            raise ValueError(f"task set {self.name!r} has no cells; a task set needs at least one")
        repeated = sorted({c.name for c in cells if cells.count(c) > 1})
        if repeated:
            raise ValueError(f"task set {self.name!r} holds cell(s) {repeated} more than once")
        object.__setattr__(self, "cells", cells)

    def __len__(self) -> int:
        return len(self.cells)

    def __iter__(self):
        return iter(self.cells)

    @property
    def cell_names(self) -> list[str]:
        return [c.name for c in self.cells]

    def to_dict(self) -> dict[str, Any]:
        """``{"name": ..., "cells": [cell, ...]}``, JSON-ready (the file format's), ``"redraw"`` if set."""
        out: dict[str, Any] = {"name": self.name, "cells": [c.to_dict() for c in self.cells]}
        if self.redraw:
            out["redraw"] = True
        return out


def _product(name: str, n_followers: Sequence[int], formations: Sequence[str],
             trajectories: Sequence[str]) -> TaskSet:
    return TaskSet(name, tuple(TaskCell(n, f, t) for n, f, t in itertools.product(n_followers, formations,
                                                                                    trajectories)))


#: The factors the held-out sets hold and no training preset may (tested): team sizes,
#: formations and paths a policy trained on a training preset has never seen.
HELD_OUT_FACTORS: dict[str, tuple] = {"n_followers": (3, 5, 12, 16, 24), "formation": ("echelon", "diamond"),
                                      "trajectory": ("lane_change", "figure_eight")}
#: The team sizes of the procedural training families: every one skips the held-out sizes.
FAMILY_SIZES = (2, 4, 6, 8, 10)
#: ``train-families-wide``'s: also 14 and 18, on either side of the held-out 12 and 16 (24 stays past them all).
WIDE_FAMILY_SIZES = FAMILY_SIZES + (14, 18)
_FAMILY_TEMPLATES = 4  # procedural formations and paths per team size in ``train-families``


def family_names(n_followers: int, count: int = _FAMILY_TEMPLATES) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The procedural formations and paths ``train-families`` draws for a team size: ``count`` of each.

    ``random:<seed>`` and ``turns:<seed>`` with seeds ``100 n_followers + k``: each
    team size has templates and paths of its own.
    """
    seeds = [100 * int(n_followers) + k for k in range(int(count))]
    return tuple(map(random_formation_name, seeds)), tuple(map(random_path_name, seeds))


def config_for(cell: TaskCell, base: CascadeFormationConfig | None = None) -> CascadeFormationConfig:
    """``base`` (default: the env's default config) with the cell's team size, formation and leader path.

    Through ``base.replace``: every other field is the base's (but its formation and
    path variants: the cell is one formation on one path), validated again,
    and a ``max_steps`` the base has by the episode-budget rule is the rule's for
    the cell's team size. A cell the base cannot hold (a formation its speeds
    cannot keep on the path, a spawn region too small for the team) raises the
    config's ``ValueError``, prefixed with the cell's name.
    """
    base = CascadeFormationConfig() if base is None else base
    try:
        return base.replace(n_followers=cell.n_followers, formation=cell.formation, trajectory=cell.trajectory,
                            mirror_trajectory=cell.mirrored, trajectory_scale=cell.scale, formation_variants=(),
                            path_variants=())
    except ValueError as exc:
        raise ValueError(f"cell {cell.name}: {exc}") from None


_NAMED_TRAINING_FORMATIONS = ("grid", "wedge", "column", "line")


def _holdable(cell: TaskCell) -> bool:
    """Whether the default config holds ``cell`` (its own validation: every slot's speed within the limits)."""
    try:
        config_for(cell)
    except ValueError:
        return False
    return True


def _families(name: str, sizes: Sequence[int]) -> TaskSet:
    """Per team size: the named formations and ``family_names``' templates, on the straight line, the four
    training circles and ``family_names``' paths; a named circle only where every formation of the size holds
    it (a column of 18 cannot keep its tail on the circle at 0.6: its last slot would need over 1 m/s)."""
    cells = []
    for n in sizes:
        formations, paths = family_names(n)
        formations = _NAMED_TRAINING_FORMATIONS + formations
        named_paths = [("straight", False, 1.0)] + [
            ("circle", m, s) for s in (1.0, 0.6) for m in (False, True)
            if all(_holdable(TaskCell(n, f, "circle", m, s)) for f in formations)]
        for formation in formations:
            cells += [TaskCell(n, formation, t, m, s) for t, m, s in named_paths]
            cells += [TaskCell(n, formation, p) for p in paths]
    return TaskSet(name, tuple(cells), redraw=True)


_DEFAULT = CascadeFormationConfig()
_TRAIN_GRID = _product("train-grid", (2, 4, 6, 8), ("grid", "wedge", "column", "line"), ("straight", "circle"))
#: The preset task sets by name (see the module's docstring).
PRESETS: dict[str, TaskSet] = {
    "train-grid": _TRAIN_GRID,
    "train-grid-both-turns": TaskSet("train-grid-both-turns", _TRAIN_GRID.cells + tuple(
        dataclasses.replace(c, mirrored=True) for c in _TRAIN_GRID.cells if c.trajectory == "circle")),
    "train-grid-all-turns": TaskSet("train-grid-all-turns", _TRAIN_GRID.cells + tuple(
        dataclasses.replace(c, mirrored=mirrored, scale=scale) for scale in (1.0, 0.6) for mirrored in (False, True)
        for c in _TRAIN_GRID.cells if c.trajectory == "circle" and (mirrored or scale != 1.0))),
    "train-families": _families("train-families", FAMILY_SIZES),
    "train-families-wide": _families("train-families-wide", WIDE_FAMILY_SIZES),
    "held-out": _product("held-out", (3, 5, 12), ("echelon", "diamond"), ("lane_change", "figure_eight")),
    "held-out-wide": _product("held-out-wide", (3, 5, 12, 16), ("echelon", "diamond"), ("lane_change", "figure_eight")),
    # N = 24 echelon on the figure-eight is refused: its outermost slot would need 1.001 m/s.
    "held-out-extrapolation": TaskSet("held-out-extrapolation", (
        TaskCell(24, "echelon", "lane_change"), TaskCell(24, "diamond", "lane_change"),
        TaskCell(24, "diamond", "figure_eight"))),
    "held-out-factors": TaskSet("held-out-factors", tuple(
        [TaskCell(n, "grid", "straight") for n in (3, 5, 12)]
        + [TaskCell(4, f, "straight") for f in ("echelon", "diamond")]
        + [TaskCell(4, "grid", t) for t in ("lane_change", "figure_eight")])),
    "default": TaskSet("default", (TaskCell(_DEFAULT.n_followers, _DEFAULT.formation, _DEFAULT.trajectory),)),
    "benchmark": TaskSet("benchmark", (
        TaskCell(_DEFAULT.n_followers, _DEFAULT.formation, _DEFAULT.trajectory),
        TaskCell(_DEFAULT.n_followers, _DEFAULT.formation, "circle"),
        TaskCell(8, _DEFAULT.formation, _DEFAULT.trajectory), TaskCell(8, "column", _DEFAULT.trajectory))),
    "smoke": TaskSet("smoke", (TaskCell(2, "column", "straight"), TaskCell(3, "wedge", "circle"))),
}


#: The presets a policy is trained on (none holds a factor of :data:`HELD_OUT_FACTORS`).
TRAINING_PRESETS = ("train-grid", "train-grid-both-turns", "train-grid-all-turns", "train-families",
                    "train-families-wide")


def held_out_factors_in(task_set: TaskSet) -> dict[str, list]:
    """The factors of :data:`HELD_OUT_FACTORS` that ``task_set``'s cells hold (empty lists: none)."""
    return {key: sorted({getattr(c, key) for c in task_set.cells} & set(values), key=str)
            for key, values in HELD_OUT_FACTORS.items()}


def task_set_from_dict(data: Any, default_name: str = "tasks", where: str = "") -> TaskSet:
    """A task set from the file format's object (``name``, ``cells`` and/or ``product``).

    A bad object raises ``ValueError`` prefixed with ``where``, naming the key or cell.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}a task set is a JSON object with 'cells' and/or 'product', got "
                         f"{type(data).__name__}")
    unknown = sorted(set(data) - {"name", "cells", "product", "redraw"})
    if unknown:
        raise ValueError(f"{where}unknown key(s) {unknown}; a task set has 'name', 'cells', 'product' and "
                         "'redraw'")
    redraw = data.get("redraw", False)
    if not isinstance(redraw, bool):
        raise ValueError(f"{where}'redraw' must be true or false, got {redraw!r}")
    if "cells" not in data and "product" not in data:
        raise ValueError(f"{where}a task set needs 'cells' (a list of cells) or 'product' (lists of n_followers, "
                         "formation and trajectory)")
    cells: list[TaskCell] = []
    listed = data.get("cells", [])
    if not isinstance(listed, list):
        raise ValueError(f"{where}'cells' must be a list of cells, got {listed!r}")
    cells += [TaskCell.from_dict(c, f"{where}cells[{i}]: ") for i, c in enumerate(listed)]
    if "product" in data:
        product = data["product"]
        keys = _CELL_KEYS + tuple(k for k in _PATH_KEYS if isinstance(product, Mapping) and k in product)
        if not isinstance(product, Mapping) or sorted(product) != sorted(keys) or not all(
                isinstance(v, list) for v in product.values()):
            raise ValueError(f"{where}'product' must be an object of three lists, {list(_CELL_KEYS)} (and optionally "
                             f"'mirrored', a list of true/false, and 'scale', a list of numbers), got {product!r}")
        seen: set[TaskCell] = set()
        for combo in itertools.product(*(product[k] for k in keys)):
            item = dict(zip(keys, combo))
            if item.get("trajectory") == "straight":
                # Mirrored or scaled, the straight line is the straight line: one cell, not several.
                item.pop("mirrored", None)
                item.pop("scale", None)
            cell = TaskCell.from_dict(item, f"{where}product: ")
            if cell not in seen:
                seen.add(cell)
                cells.append(cell)
    name = data.get("name", default_name)
    try:
        return TaskSet(name, tuple(cells), redraw)
    except ValueError as exc:
        raise ValueError(f"{where}{exc}") from None


def _refuse_repeated_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's dict, refusing a key given twice (``json`` would keep the last without a word)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"key {key!r} is given twice in one object ({out[key]!r} and {value!r})")
        out[key] = value
    return out


def load_task_set(spec: str | Path | TaskSet) -> TaskSet:
    """A task set by preset name (:data:`PRESETS`) or from a JSON file (the module's docstring has its format).

    A :class:`TaskSet` is returned as it is. An unknown name (one that is no
    preset and no file) raises ``ValueError`` listing the presets; a file that
    is no JSON, or holds a bad cell or no cell, raises one naming the file and
    what is wrong.
    """
    if isinstance(spec, TaskSet):
        return spec
    if not isinstance(spec, (str, Path)):
        raise ValueError(f"a task set is a preset name or a JSON file's path, got {spec!r}")
    if isinstance(spec, str) and spec in PRESETS:
        return PRESETS[spec]
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"unknown task set {str(spec)!r}: the presets are {sorted(PRESETS)}, or give the path of a "
                         "JSON file of cells")
    try:
        data = json.loads(path.read_text(), object_pairs_hook=_refuse_repeated_keys)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"task set file {str(path)!r} cannot be read as JSON: {exc}") from None
    return task_set_from_dict(data, default_name=path.stem, where=f"task set file {str(path)!r}: ")


def configs_for(task_set: TaskSet, base: CascadeFormationConfig | None = None,
                view: str | None = None) -> list[CascadeFormationConfig]:
    """:func:`config_for` of every cell of ``task_set``, in order.

    With ``view="central"`` (a policy of the whole fleet's observation) the cells
    must share one team size: another set raises ``ValueError`` naming the sizes.
    """
    if view == "central":
        sizes = sorted({c.n_followers for c in task_set.cells})
        if len(sizes) > 1:
            raise ValueError(f"the central view acts on one team size, and task set {task_set.name!r} has "
                             f"n_followers {sizes}: train a shared policy (view shared) on it")
    return [config_for(cell, base) for cell in task_set.cells]


def split_count(total: int, n_cells: int) -> list[int]:
    """``total`` (fleets, episodes) spread over ``n_cells`` cells: as even as can be, the first cells one more.

    Every cell gets at least one, so ``total < n_cells`` gives one each (``n_cells`` in all).
    """
    if isinstance(total, bool) or not isinstance(total, int) or total < 1:
        raise ValueError(f"the count to spread over the cells must be an integer >= 1, got {total!r}")
    if total < n_cells:
        return [1] * n_cells
    return [total // n_cells + (k < total % n_cells) for k in range(n_cells)]


def fleet_counts(task_set: TaskSet, total: int) -> list[int]:
    """Fleets per cell for a task mixture of ``total`` fleets (:func:`mixture_for`).

    Without ``redraw``: :func:`split_count` over the cells (at least one each).
    With it: ``total`` spread evenly over the sub-batches (:func:`variant_groups`, at
    least one each), each group's count on its first cell and 0 on the others, so a
    set of hundreds of cells in a few groups still steps ``total`` fleets, each
    episode drawing its cell within its group.
    """
    if not task_set.redraw:
        return split_count(total, len(task_set))
    groups = variant_groups(task_set)
    counts = [0] * len(task_set)
    for group, count in zip(groups, split_count(total, len(groups))):
        counts[group[0]] = count
    return counts


def variant_groups(task_set: TaskSet) -> list[list[int]]:
    """The cells (indices, in the set's order) that :func:`mixture_for` batches together when ``redraw`` is set.

    The cells of one team size form one group where they are every combination of
    their formations and paths; otherwise those of one team size and formation form
    one (their paths); a group is at least one cell. Groups come in the order of their
    first cells.
    """
    def path(cell: TaskCell) -> tuple[str, bool, float]:
        # The straight line is its own mirror image at any scale: such cells are one path.
        return ("straight", False, 1.0) if cell.trajectory == "straight" else (cell.trajectory, cell.mirrored,
                                                                                cell.scale)

    def every_combination(members: list[int]) -> bool:
        cells = [task_set.cells[i] for i in members]
        pairs = {(c.formation, path(c)) for c in cells}
        formations, paths = {c.formation for c in cells}, {path(c) for c in cells}
        return len(pairs) == len(cells) == len(formations) * len(paths)

    groups: list[list[int]] = []
    by_size: dict[int, list[int]] = {}
    for i, cell in enumerate(task_set.cells):
        by_size.setdefault(cell.n_followers, []).append(i)
    for members in by_size.values():
        if every_combination(members):
            groups.append(members)
            continue
        by_formation: dict[str, list[int]] = {}
        for i in members:
            by_formation.setdefault(task_set.cells[i].formation, []).append(i)
        for part in by_formation.values():
            groups.extend([part] if every_combination(part) else [[i] for i in part])
    return sorted(groups, key=lambda g: g[0])


def group_config(cells: Sequence[TaskCell], base: CascadeFormationConfig | None = None) -> CascadeFormationConfig:
    """One config whose episodes draw every cell of ``cells`` (one team size, all their formation-path pairs).

    The first cell's formation and path are the config's own, the others its
    ``formation_variants`` and ``path_variants`` (in the cells' order). Variant ``v``
    is the cell of formation ``v // P`` and path ``v % P``; a pair that is not among
    ``cells`` raises ``ValueError``, as does a cell the base cannot hold.
    """
    first = cells[0]
    formations = list(dict.fromkeys(c.formation for c in cells))
    paths = list(dict.fromkeys((c.trajectory, c.mirrored, c.scale) for c in cells))
    have = {(c.n_followers, c.formation, c.trajectory, c.mirrored, c.scale) for c in cells}
    missing = [cell_name(first.n_followers, f, *p) for f in formations for p in paths
               if (first.n_followers, f, *p) not in have]
    if missing or len({c.n_followers for c in cells}) != 1:
        raise ValueError(f"cells {[c.name for c in cells]} are not every combination of their formations and paths "
                         f"for one team size" + (f": {missing} missing" if missing else ""))
    config = config_for(first, base)
    try:
        return config.replace(formation_variants=tuple(formations[1:]),
                              path_variants=tuple(path_name(*p) for p in paths[1:]))
    except ValueError as exc:
        raise ValueError(f"cells {[c.name for c in cells]}: {exc}") from None


def mixture_for(task_set: TaskSet, base: CascadeFormationConfig | None, fleets_per_task: int | Sequence[int],
                view: str = "shared", episode_hooks=None):
    """The SB3 task mixture of ``task_set`` on ``base``: one sub-batch of ``fleets_per_task`` fleets per cell.

    Its tasks are named after the cells (:attr:`TaskCell.name`); ``episode_hooks``
    is :class:`~cascade_env.mixture.TaskMixtureVecEnv`'s. With the set's ``redraw``
    the sub-batches are :func:`variant_groups`' instead (configs of
    :func:`group_config`), each with its cells' fleets summed, named by their team
    size, formations and paths; ``episode_hooks(k, config)`` is then asked for group
    ``k``.
    """
    from cascade_env.mixture import TaskMixtureVecEnv

    if not task_set.redraw:
        return TaskMixtureVecEnv(configs_for(task_set, base), fleets_per_task, view=view, names=task_set.cell_names,
                                 episode_hooks=episode_hooks)
    groups = variant_groups(task_set)
    counts = (list(fleets_per_task) if isinstance(fleets_per_task, Sequence)
              else [fleets_per_task] * len(task_set))
    if len(counts) != len(task_set):
        raise ValueError(f"fleets_per_task must hold one count per cell ({len(task_set)}), got {len(counts)}")
    configs = [group_config([task_set.cells[i] for i in g], base) for g in groups]
    names = [group_name([task_set.cells[i] for i in g]) for g in groups]
    return TaskMixtureVecEnv(configs, [sum(counts[i] for i in g) for g in groups], view=view, names=names,
                             episode_hooks=episode_hooks)


def group_name(cells: Sequence[TaskCell]) -> str:
    """``N<n>-<formation>/<formation>...-<path>/<path>...``: a redraw group's name (one cell: the cell's)."""
    return variants_name(cells[0].n_followers, list(dict.fromkeys(c.formation for c in cells)),
                         list(dict.fromkeys((c.trajectory, c.mirrored, c.scale) for c in cells)))


def overlap(train: TaskSet, held_out: TaskSet) -> list[TaskCell]:
    """The cells of ``held_out`` that ``train`` holds too (none, for a clean split), in ``held_out``'s order."""
    inside = set(train.cells)
    return [cell for cell in held_out.cells if cell in inside]


def shared_factors(train: TaskSet, held_out: TaskSet) -> dict[str, list]:
    """The team sizes, formations and paths both sets use: ``{"n_followers": [...], "formation": [...], ...}``.

    Empty lists where every factor of ``held_out`` is held out (``train-grid``
    and ``held-out``); a cell can be new while its factors are not.
    """
    return {key: sorted({getattr(c, key) for c in train.cells} & {getattr(c, key) for c in held_out.cells})
            for key in _CELL_KEYS}
