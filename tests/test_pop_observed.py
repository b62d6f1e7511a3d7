"""``pop_observed``: the plan's P.O.P entries observed until a follower first nears its slot, then 0."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest

import cascade_env  # noqa: F401  (registers the env ids)
from baselines.policies import expert_policy
from cascade_env import CascadeFormationConfig
from cascade_env.core.config import POP_OBSERVATIONS
from cascade_env.core.task import FormationTask, observation_layout

CURVED = dict(observe_plan=True, n_followers=4, formation="grid", trajectory="circle")
POP = ("pop_dx", "pop_dy")


def _columns(config: CascadeFormationConfig, names) -> list[int]:
    layout = observation_layout(config)
    return [layout.index(name) for name in names]


def _pair(episodes: int = 2, steps: int | None = None, seeds=(7, 8)):
    """The same seeded episodes under both settings, the expert (which reads no observation) driving both."""
    always = FormationTask(CascadeFormationConfig(**CURVED), episodes)
    until = FormationTask(CascadeFormationConfig(**CURVED, pop_observed="until_slot"), episodes)
    for task in (always, until):
        task.reset(seeds=list(seeds[:episodes]))
    expert = expert_policy(always)
    for _ in range(always.config.max_steps if steps is None else steps):
        action = expert.actions()
        always.step(action)
        until.step(action)
    np.testing.assert_array_equal(always.fleet.pose, until.fleet.pose)
    return always, until


def test_the_setting_keeps_the_observation_layout_and_is_refused_by_name_when_unknown():
    layouts = {tuple(observation_layout(CascadeFormationConfig(observe_plan=True, pop_observed=name)))
               for name in POP_OBSERVATIONS}
    assert len(layouts) == 1
    for bad in ("until", "", None, 0):
        with pytest.raises(ValueError, match=r"pop_observed must be one of \['always', 'until_slot'\]"):
            CascadeFormationConfig(pop_observed=bad)


def test_until_slot_zeroes_the_pop_entries_of_followers_that_reached_their_slots_and_changes_nothing_else():
    always, until = _pair()
    assert until.in_formation.all() and until.pop_released.all()
    config = until.config
    a, u = always.observe(), until.observe()
    pop = _columns(config, POP)
    np.testing.assert_array_equal(u[..., pop], 0.0)
    # On the circle the fixed P.O.P is far from where the fleet now holds its slots: "always" still reads it.
    assert np.abs(a[..., pop]).min() > 0.1
    others = [i for i in range(until.obs_dim) if i not in pop]
    np.testing.assert_array_equal(a[..., others], u[..., others])
    # The latch is the task's under either setting; only "until_slot" observes it.
    np.testing.assert_array_equal(always.pop_released, until.pop_released)


def test_the_pop_is_observed_until_a_follower_first_comes_within_the_fine_scale_of_its_slot():
    until = FormationTask(CascadeFormationConfig(**CURVED, pop_observed="until_slot"), 3)
    until.reset(seeds=[1, 2, 3])
    expert = expert_policy(until)
    pop = _columns(until.config, POP)
    reference = FormationTask(CascadeFormationConfig(**CURVED), 3)
    reference.reset(seeds=[1, 2, 3])
    ever_near = np.zeros((3, until.config.n_followers), dtype=bool)
    mixed = False  # some followers released and some not at one step: both branches seen
    for _ in range(400):  # the approach: followers release one by one
        ever_near |= until.pos_err_m < until.config.obs_fine_scale_m
        np.testing.assert_array_equal(until.pop_released, ever_near)
        obs, ref = until.observe()[..., pop], reference.observe()[..., pop]
        np.testing.assert_array_equal(obs[ever_near], 0.0)
        np.testing.assert_array_equal(obs[~ever_near], ref[~ever_near])
        mixed |= bool(ever_near.any() and not ever_near.all())
        action = expert.actions()
        until.step(action)
        reference.step(action)
    assert mixed and ever_near.all()


def test_a_released_follower_stays_released_when_it_leaves_its_slot_until_its_episode_is_reset():
    _, until = _pair(episodes=2)
    pop = _columns(until.config, POP)
    for _ in range(60):  # every follower stopped: the leader drives on and the slots leave them behind
        until.step(np.zeros((2, until.config.n_followers, 2)))
    assert (until.pos_err_m > until.config.obs_fine_scale_m).all()
    assert until.pop_released.all()
    np.testing.assert_array_equal(until.observe()[..., pop], 0.0)
    until.reset(env_ids=[0], seeds=[11])  # the new episode observes its P.O.P again; the other keeps its latch
    assert not until.pop_released[0].any() and until.pop_released[1].all()
    assert np.abs(until.observe()[0][..., pop]).max() > 0.0


def test_a_copied_task_keeps_its_latch_as_a_view_of_its_own_buffer():
    _, until = _pair(episodes=1, steps=5, seeds=(3,))
    twin = copy.deepcopy(until)
    twin.reset(seeds=[4])
    twin.pop_released_nb[:] = True
    assert twin.pop_released.all()
    assert not until.pop_released.all()


def test_the_gymnasium_env_takes_the_setting_as_a_config_field():
    env = gym.make("CascadeFormation-v1", observe_plan=True, pop_observed="until_slot")
    assert env.unwrapped.config.pop_observed == "until_slot"
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    env.close()
