"""The observation table of the env's docstring against the layout the task writes (observation_layout)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from cascade_env import CascadeFormationConfig
from cascade_env.cascade_formation_v1 import raw_env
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
                                    dict(n_neighbours=0), dict(observe_slot_motion=True),
                                    dict(observe_plan=True, observe_slot_motion=True, observe_last_action=False)])
def test_the_stated_observation_size_is_the_tasks(kwargs):
    """``D = 10 + 10 n_neighbours (+ 13 with observe_plan, + 2 with observe_slot_motion)``, 2 fewer without
    ``observe_last_action``."""
    doc = " ".join(raw_env.__doc__.split())
    assert "``D = 10 + 10 n_neighbours (+ 13 with observe_plan, + 2 with observe_slot_motion)``, 2 fewer without" in doc
    config = CascadeFormationConfig(**kwargs)
    stated = (10 + 10 * config.n_neighbours + 13 * config.observe_plan + 2 * config.observe_slot_motion
              - 2 * (not config.observe_last_action))
    assert FormationTask(config).obs_dim == stated == len(observation_layout(config))


def test_the_slot_motion_block_is_last_and_holds_the_slot_references_command():
    from cascade_env.core.slot_reference import slot_motion
    from cascade_env.core.task import SLOT_MOTION_FEATURES

    table = _table()
    row = next(k for k in table if k.startswith("+") and "observe_slot_motion" in table[k])
    assert int(row.lstrip("+")) == len(SLOT_MOTION_FEATURES)
    config = CascadeFormationConfig(n_followers=6, formation="wedge", trajectory="circle", observe_plan=True,
                                    observe_slot_motion=True)
    names = observation_layout(config)
    assert names[-2:] == list(SLOT_MOTION_FEATURES)
    task = FormationTask(config, 3)
    task.reset(seeds=[0, 1, 2])
    for _ in range(40):
        task.step(np.zeros((3, 6, 2)))
    obs = task.observe()
    leader = task.scenario.leader.command[40]
    _, speed, turn = slot_motion(leader[:1], leader[1:], config.slots[task.fleet.slot_of].reshape(-1, 2), config.dt_s)
    np.testing.assert_allclose(obs[..., -2].reshape(-1), speed[:, 0] / config.v_max_m_s, rtol=1e-6)
    # The turn rate's table takes the step-to-step change of alpha; on the circle it is the leader's.
    np.testing.assert_allclose(obs[..., -1], leader[1] / config.omega_max_rad_s, rtol=1e-5)
    plain = FormationTask(config.replace(observe_slot_motion=False), 3)
    plain.reset(seeds=[0, 1, 2])
    for _ in range(40):
        plain.step(np.zeros((3, 6, 2)))
    np.testing.assert_array_equal(plain.observe(), obs[..., :-2])  # nothing else changes
