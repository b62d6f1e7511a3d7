"""The observation table of the env's docstring against the layout the task writes (observation_layout)."""

from __future__ import annotations

import re

import pytest

from cascade_env import CascadeFormationConfig
from cascade_env.cascade_formation_v0 import raw_env
from cascade_env.core.task import NEIGHBOUR_FEATURES, PLAN_FEATURES, FormationTask, observation_layout

#: What each explicit row of the docstring table names, by the layout's names.
ROWS = {
    "0, 1": ("slot_x_e", "slot_y_e"),
    "2, 3": ("slot_x_fine", "slot_y_fine"),
    "4, 5": ("slot_sin_theta_e", "slot_cos_theta_e"),
    "6, 7": ("leader_v", "leader_omega"),
    "8, 9": ("last_action_v", "last_action_omega"),
}


def _table() -> dict[str, str]:
    doc = raw_env.__doc__
    section = doc[doc.index("## Observation Space"):doc.index("## Rewards")]
    rows: dict[str, str] = {}
    key = None
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 2 or set(cells[0]) <= set("-") and cells[0]:
            continue
        if cells[0]:
            key = cells[0]
            rows[key] = cells[1]
        elif key is not None:
            rows[key] += " " + cells[1]
    return rows


def test_every_explicit_row_is_where_the_layout_puts_it():
    table = _table()
    names = observation_layout(CascadeFormationConfig())
    for indices, expected in ROWS.items():
        assert indices in table, f"docstring row {indices!r} missing"
        assert tuple(names[int(i)] for i in indices.split(", ")) == expected


def test_neighbour_and_plan_blocks_match_the_layout():
    table = _table()
    names = observation_layout(CascadeFormationConfig(observe_plan=True))
    block = next(k for k in table if "k" in k and "+" in k)  # e.g. "10 + 10k ... +9"
    first, width = (int(x) for x in re.match(r"(\d+) \+ (\d+)k", block).groups())
    assert names.index("neighbour0_present") == first
    assert width == len(NEIGHBOUR_FEATURES)
    assert block.endswith(f"+{width - 1}")
    plan = next(k for k in table if k.startswith("+") and "observe_plan" in table[k])
    assert int(plan.lstrip("+")) == len(PLAN_FEATURES)
    assert names[-len(PLAN_FEATURES):] == list(PLAN_FEATURES)


@pytest.mark.parametrize("kwargs", [dict(), dict(observe_plan=True), dict(observe_last_action=False),
                                    dict(n_neighbours=5, observe_plan=True, observe_last_action=False),
                                    dict(n_neighbours=0)])
def test_the_stated_observation_size_is_the_tasks(kwargs):
    """``D = 10 + 10 n_neighbours (+ 13 with observe_plan)``, 2 fewer without ``observe_last_action``."""
    doc = raw_env.__doc__
    assert "``D = 10 + 10 n_neighbours (+ 13 with observe_plan)``, 2 fewer without" in doc
    config = CascadeFormationConfig(**kwargs)
    stated = 10 + 10 * config.n_neighbours + 13 * config.observe_plan - 2 * (not config.observe_last_action)
    assert FormationTask(config).obs_dim == stated == len(observation_layout(config))
