"""The expert's state in the open: its state object, its modes and sub-states, the plan handed to it.

The refactoring that made them visible keeps the expert's actions bitwise: the
pinned digest below is ``benchmarks/expert_hash.py --small --steps 150 --seeds 2 --v0``
on the code before it (the full grid's digest: the same script without ``--small``).
The env's v1 (each platoon in the least-squares order, the expert's priority from it)
has its own digests, pinned when it came.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from baselines import CascadeStrategy, make_strategy
from baselines.policies import StrategyPolicy
from baselines.state import CascadeState, FollowerState
from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.fleet import Scenario
from cascade_env.core.modes import (
    AVOIDANCE_MODES,
    HELD_OFF,
    HOLDING_SLOT,
    ON_THE_WAY,
    PHASES,
    RECORDED_MODES,
    REFINES,
    SUB_MODES,
    TRANSITIONS,
    Mode,
    ModeSet,
    is_avoiding,
    mode_name,
)
from cascade_env.core.planning import PopPlan
from cascade_env.core.task import FormationTask, state_layout
from cascade_env.rendering import MODE_RGB, FleetRenderer

ROOT = Path(__file__).resolve().parents[1]
#: ``expert_hash.py --small --steps 150 --seeds 2 [--v0]``: ``{v0: (actions, modes)}``, v0's from the
#: committed code before the refactoring, v1's from the commit that made v1 the default.
SMALL_DIGESTS = {
    True: ("5a17be67bc498a106f636bba59a6a59d5a6964106421f5e079b139dec52fec56",
           "9812dae92a0875fde89100b6d48ca8716dce4bf4f6dcda61012030caf2b59632"),
    False: ("7526787155ff7f6973355c603378de9d64a2d753feb7dc46cc0d0d19648b84a5",
            "1442e35adc607af4b10ec44f31584e70a278f90b9b4f65865dd9887b6053cbc1"),
}


def _expert_hash():
    spec = importlib.util.spec_from_file_location("expert_hash", ROOT / "benchmarks" / "expert_hash.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("v0", [True, False], ids=["v0", "v1"])
def test_the_experts_actions_and_modes_are_bitwise_as_before(v0):
    from cascade_env import V0_FIELDS

    eh = _expert_hash()
    actions, modes, refused = eh.digest(eh.small_cells(), steps=150, seeds=2, defaults=V0_FIELDS if v0 else None)
    assert refused == 0
    assert (actions, modes) == SMALL_DIGESTS[v0]


def test_the_state_is_allocated_and_reset_together():
    n = 3
    state = CascadeState(n, np.float64)
    assert state.batch_size == 0
    state.allocate(4)
    for name, spec in CascadeState.FIELDS.items():
        array = getattr(state, name)
        assert array.shape == (4, n) + spec.shape, name
        assert np.all(array == spec.fill), name
    assert state.pop_xy.dtype == np.float64 and state.phase.dtype == np.int8 and state.is_head.dtype == bool
    assert set(FollowerState.FIELDS) < set(CascadeState.FIELDS)
    for name in CascadeState.FIELDS:  # every field away from its start value
        array = getattr(state, name)
        array[...] = 1 if array.dtype != bool else True
    state.reset(np.array([1, 3]))
    for name, spec in CascadeState.FIELDS.items():
        array = getattr(state, name)
        assert np.all(array[[0, 2]] == (1 if array.dtype != bool else True)), name  # other envs untouched
        if spec.start is None:  # the plan's fields: set by the strategy's plan, not by reset
            assert np.all(array[[1, 3]] == (1 if array.dtype != bool else True)), name
        else:
            assert np.all(array[[1, 3]] == spec.start), name
    assert np.all(state.phase[[1, 3]] == Mode.TURN_TO_POP) and np.all(state.asked_by[[1, 3]] == -1)
    state.reset(np.array([True, False, False, False]))  # a mask, as the policy passes
    assert np.all(state.phase[0] == Mode.TURN_TO_POP) and np.all(state.phase[2] == 1)
    # The base's state starts every follower holding its slot from the leader.
    base = FollowerState(n, np.float32)
    base.allocate(2)
    base.reset(slice(None))
    assert np.all(base.phase == Mode.FOLLOW_LEADER) and np.all(base.display_mode == Mode.FOLLOW_LEADER)


def test_a_strategy_keeps_its_state_in_one_object():
    config = CascadeFormationConfig(n_followers=4)
    task = FormationTask(config, 3)
    task.reset(seeds=[0, 1, 2])
    strategy = make_strategy("cascade", config)
    assert isinstance(strategy.state, CascadeState)
    strategy.reset(task.fleet)
    assert strategy.state.batch_size == 3
    assert strategy.mode is strategy.state.mode and strategy.phase is strategy.state.phase
    assert strategy.pop_xy is strategy.state.pop_xy
    assert type(make_strategy("hybrid", config).state) is FollowerState


def test_the_named_mode_sets_are_consistent():
    everything = set(Mode)
    assert set(RECORDED_MODES) | set(SUB_MODES) == everything
    assert not set(RECORDED_MODES) & set(SUB_MODES)
    assert set(PHASES) == set(ON_THE_WAY) | set(HOLDING_SLOT) and not set(ON_THE_WAY) & set(HOLDING_SLOT)
    assert set(RECORDED_MODES) - set(PHASES) == {Mode.L_PHI, Mode.L_L, Mode.YIELD}
    assert set(HELD_OFF) < set(AVOIDANCE_MODES) and not set(AVOIDANCE_MODES) & set(PHASES)
    assert set(REFINES) == set(SUB_MODES)
    for sub, parents in REFINES.items():
        assert set(parents) <= set(RECORDED_MODES)
        # A sub-state is avoidance exactly where the modes it refines are.
        assert (sub in AVOIDANCE_MODES) == all(p in AVOIDANCE_MODES for p in parents), sub
    assert Mode.YIELD in AVOIDANCE_MODES  # the deadlock breaker counts as avoidance
    values = np.array([-1] + [int(m) for m in Mode], dtype=np.int8)
    for named in (ON_THE_WAY, HOLDING_SLOT, PHASES, HELD_OFF, AVOIDANCE_MODES, RECORDED_MODES, SUB_MODES):
        assert isinstance(named, ModeSet)
        np.testing.assert_array_equal(named.of(values), np.isin(values, named))  # -1: in none
    np.testing.assert_array_equal(is_avoiding(values), np.isin(values, AVOIDANCE_MODES))
    assert not is_avoiding(np.array([-1, Mode.TURN_TO_POP, Mode.FOLLOW_LEADER])).any()


def test_the_transition_table_reaches_every_mode_and_docs_show_it():
    targets = set()
    for t in TRANSITIONS:
        targets |= set(t.target) if isinstance(t.target, ModeSet) else {t.target}
        assert set(t.source) <= set(Mode) and t.kept in ("phase", "step", "sub-state")
        assert (t.kept == "sub-state") == (t.target in SUB_MODES if isinstance(t.target, Mode) else False)
    assert targets == set(Mode)
    assert any(not t.source for t in TRANSITIONS)  # the episode's start
    for t in TRANSITIONS:  # each names the method that makes it
        module, cls, method = t.by.rsplit(".", 2)
        assert callable(getattr(getattr(importlib.import_module(module), cls), method)), t.by
    docs = (ROOT / "docs" / "control.md").read_text()
    table = docs[docs.index("| from | to | when | kept as |"):]
    for mode in Mode:
        assert f"`{mode.name}`" in table, mode


def test_every_mode_has_a_colour_and_a_name():
    assert set(MODE_RGB) == set(Mode) | {-1}
    assert len(set(MODE_RGB.values())) == len(MODE_RGB)  # one colour each
    for mode in Mode:
        assert mode_name(mode) == mode.name.lower()
    assert mode_name(-1) == "none"


def test_the_renderer_colours_every_sub_state():
    config = CascadeFormationConfig(n_followers=4)
    task = FormationTask(config, 1)
    task.reset(seeds=[3])
    renderer = FleetRenderer(config)
    for mode in SUB_MODES:
        task.show(np.full((1, 4), mode, dtype=np.int8))
        frame = renderer.draw(task)
        assert (frame == np.array(MODE_RGB[mode], dtype=np.uint8)).all(axis=-1).any(), mode


def _run(policy: StrategyPolicy, task: FormationTask, steps: int) -> tuple[set, np.ndarray, np.ndarray]:
    seen, modes, shown = set(), [], []
    for _ in range(steps):
        task.step(policy.actions())
        modes.append(policy.mode.copy())
        shown.append(policy.display_mode.copy())
        seen |= set(np.unique(policy.display_mode).tolist())
    return seen, np.array(modes), np.array(shown)


def test_display_mode_shows_the_sub_states_over_the_modes_they_refine():
    # v0's assignment, whose platoon order makes followers cross: seed 7 detours at step 96,
    # seed 5 squeezes at 232 (v1's least-squares order leaves neither in 40 such episodes).
    config = CascadeFormationConfig(n_followers=12, formation="diamond", slot_assignment="optimal")
    task = FormationTask(config, 2)
    task.reset(seeds=[7, 5])
    expert = StrategyPolicy(task)
    seen, modes, shown = _run(expert, task, 240)
    assert set(SUB_MODES) <= seen
    assert set(np.unique(modes).tolist()) <= set(RECORDED_MODES)  # recordings keep the laws
    same = shown == modes
    assert np.all(np.isin(shown[~same], SUB_MODES))
    for sub, parents in REFINES.items():
        assert np.all(np.isin(modes[shown == sub], parents)), sub
    # What info shows: the shown mode and its name.
    info = expert.info(0)
    np.testing.assert_array_equal(info["mode"], expert.display_mode[0])
    assert info["mode_name"] == tuple(Mode(m).name.lower() for m in expert.display_mode[0])
    np.testing.assert_array_equal(task.display_mode, expert.display_mode)  # the renderer's, through show()


def test_the_squeeze_is_shown():
    """A follower held off for long between two robots squeezes through (a line: no predecessor exempt)."""
    config = CascadeFormationConfig(n_followers=3, formation="line", terminate_on_collision=False)
    task = FormationTask(config, 1)
    # Follower 2 (lowest priority) just behind the gap between followers 0 and 1, 0.47 m from
    # each: inside detection (2 clearance radii, 0.6 m) of both, two conflicts.
    task.reset(initial_poses=np.array([[[-4.0, 0.25, 0.0], [-4.0, -0.25, 0.0], [-4.4, 0.0, 0.0]]]))
    strategy = make_strategy("cascade", config)
    strategy.reset(task.fleet)
    strategy.state.avoiding_steps[:] = strategy.squeeze_after_steps + strategy.squeeze_ramp_steps
    strategy.state.mode[:] = Mode.L_L  # avoiding since long
    strategy.act(task.fleet)
    assert strategy.mode[0, 2] == Mode.L_PHI and strategy.display_mode[0, 2] == Mode.SQUEEZE


def _arrays(obj) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in vars(obj).items() if isinstance(v, np.ndarray)}


@pytest.mark.parametrize("observe_plan", [False, True])
def test_the_expert_writes_nothing_into_the_task_but_what_the_renderer_shows(observe_plan):
    config = CascadeFormationConfig(n_followers=5, formation="wedge", observe_plan=observe_plan)
    task = FormationTask(config, 3)
    task.reset(seeds=[1, 2, 3])
    before, fleet_before, plans = _arrays(task), _arrays(task.fleet), task.plans_pops
    expert = StrategyPolicy(task)
    expert.actions()
    assert task.plans_pops == plans == observe_plan  # no planning enabled on the env's behalf
    after, fleet_after = _arrays(task), _arrays(task.fleet)
    display = {"display_mode", "display_pop_xy"}
    assert set(after) == set(before)
    for name in set(before) - display:
        np.testing.assert_array_equal(after[name], before[name], err_msg=name)
    for name in fleet_before:
        np.testing.assert_array_equal(fleet_after[name], fleet_before[name], err_msg=name)
    # The plan was handed over: the task's (what a learner observes), kept by the strategy.
    np.testing.assert_array_equal(expert.strategy.pop_xy, task.plan())
    np.testing.assert_array_equal(task.display_pop_xy, expert.strategy.pop_xy)
    np.testing.assert_array_equal(task.display_mode, expert.display_mode)
    if observe_plan:
        np.testing.assert_array_equal(task.pop_xy, task.plan())
    else:
        assert np.all(task.pop_xy == 0.0)
    # A new episode resets what is shown; the plan of that episode comes from its start.
    task.reset([1], seeds=[9])
    assert np.all(task.display_mode[1] == -1) and np.all(np.isnan(task.display_pop_xy[1]))
    observed = FormationTask(config.replace(observe_plan=True), 3)
    observed.reset(seeds=[1, 9, 3])
    np.testing.assert_array_equal(task.plan([1]), observed.pop_xy[[1]])


def test_the_hybrid_shows_its_modes_and_no_plan():
    config = CascadeFormationConfig(n_followers=4)
    task = FormationTask(config, 1)
    task.reset(seeds=[0])
    policy = StrategyPolicy(task, "hybrid")
    policy.actions()
    assert np.all(task.display_mode >= 0) and np.all(np.isnan(task.display_pop_xy))


def test_the_pop_speed_default_is_the_plans():
    config = CascadeFormationConfig(v_max_m_s=0.8)
    strategy = CascadeStrategy(config)
    assert strategy.pop_speed_m_s == PopPlan(Scenario(config)).speed_m_s == 0.7 * 0.8
    assert CascadeStrategy(config, pop_speed_m_s=0.5).pop_speed_m_s == 0.5


def test_the_state_dimension_is_its_layout():
    config = CascadeFormationConfig(n_followers=5)
    task = FormationTask(config, 2)
    task.reset(seeds=[0, 1])
    names = state_layout(config)
    assert len(names) == len(set(names)) == task.state_dim == 6 * config.n_robots + 3
    assert task.state().shape == (2, task.state_dim)
    assert names[:6] == ["robot0_x", "robot0_y", "robot0_sin_dtheta", "robot0_cos_dtheta", "robot0_v",
                         "robot0_omega"]
    assert names[-3:] == ["leader_v", "leader_omega", "time_fraction"]


@pytest.mark.parametrize(("dtype", "b"), [("float64", 3), ("float32", 1)])
def test_the_state_holds_each_named_quantity_of_every_robot(dtype, b):
    # Read by name from the layout, against each robot's pose and command taken in the leader's frame
    # one robot at a time; the state is built feature-major, so this also checks its transposition.
    config = CascadeFormationConfig(n_followers=5, trajectory="circle", dtype=dtype, max_steps=300)
    task = FormationTask(config, b)
    task.reset(seeds=list(range(b)))
    rng = np.random.default_rng(0)
    for _ in range(40):
        task.step(rng.uniform(-1.0, 1.0, size=(b, 5, 2)))
    state = task.state()
    assert state.dtype == np.float32 and state.flags.owndata
    column = {name: k for k, name in enumerate(state_layout(config))}
    pose, command = task.fleet.pose.astype(np.float64), task.fleet.command.astype(np.float64)
    for e in range(b):
        lx, ly, lth = pose[e, 0]
        for r in range(config.n_robots):
            dx, dy = pose[e, r, 0] - lx, pose[e, r, 1] - ly
            expect = {"x": (np.cos(lth) * dx + np.sin(lth) * dy) / config.obs_distance_scale_m,
                      "y": (-np.sin(lth) * dx + np.cos(lth) * dy) / config.obs_distance_scale_m,
                      "sin_dtheta": np.sin(pose[e, r, 2] - lth), "cos_dtheta": np.cos(pose[e, r, 2] - lth),
                      "v": command[e, r, 0] / config.v_max_m_s, "omega": command[e, r, 1] / config.omega_max_rad_s}
            got = {f: state[e, column[f"robot{r}_{f}"]] for f in expect}
            np.testing.assert_allclose(list(got.values()), list(expect.values()), atol=1e-5, err_msg=f"{e} {r}")
        assert state[e, column["time_fraction"]] == np.float32(40 / 300)
    leader_cmd = task.scenario.paths.command_at(task.fleet.path_of, task.fleet.step_count)
    np.testing.assert_allclose(state[:, column["leader_v"]], leader_cmd[:, 0] / config.v_max_m_s, atol=1e-6)
    np.testing.assert_allclose(state[:, column["leader_omega"]], leader_cmd[:, 1] / config.omega_max_rad_s,
                               atol=1e-6)
    assert not np.shares_memory(state, task.state())  # a fresh array each call: a client may keep it
