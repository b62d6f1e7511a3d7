import numpy as np
import pytest

from cascade_env.core import CascadeFormationConfig, decompose_platoons, formation_slots
from cascade_env.core.formations import FORMATIONS


@pytest.mark.parametrize("name", [f for f in FORMATIONS if f != "paper"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 12, 16])
def test_named_formations_are_valid_for_any_n(name, n):
    cfg = CascadeFormationConfig(n_followers=n, formation=name)
    slots = cfg.slots
    assert slots.shape == (n, 2)
    assert np.all(slots[:, 0] < 0)
    pts = np.concatenate((np.zeros((1, 2)), slots))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)[np.triu_indices(n + 1, 1)]
    assert d.min() > 2 * cfg.clearance_radius_m
    platoons = decompose_platoons(slots)
    # Every member's predecessor is strictly ahead of it: VR-following it has l > 0.
    member = platoons.parent >= 0
    assert np.all(slots[member, 0] < slots[platoons.parent[member], 0])
    assert set(platoons.head[platoons.heads]) == set(platoons.heads)


def test_paper_formation_gives_the_papers_two_platoons():
    slots = formation_slots("paper", 4)
    assert np.allclose(slots, [[-1, -0.5], [-1, 0.5], [-2, -0.5], [-2, 0.5]])
    p = decompose_platoons(slots)
    assert p.n_platoons == 2
    assert list(p.parent) == [-1, -1, 0, 1]
    assert list(p.members(0)) == [0, 2] and list(p.members(1)) == [1, 3]


def test_wedge_splits_into_its_two_arms_and_column_is_one_platoon():
    p = decompose_platoons(formation_slots("wedge", 8))
    assert p.n_platoons == 2
    assert sorted(len(p.members(h)) for h in p.heads) == [4, 4]
    assert decompose_platoons(formation_slots("column", 5)).n_platoons == 1
    assert decompose_platoons(formation_slots("line", 5)).n_platoons == 5


def test_custom_slots_are_accepted_and_frozen():
    cfg = CascadeFormationConfig(n_followers=2, formation=[(-1.0, 0.7), (-1.5, -0.8)])
    assert cfg.formation == ((-1.0, 0.7), (-1.5, -0.8))
    with pytest.raises(ValueError):
        cfg.slots[0, 0] = 3.0
