"""The native TorchRL env (``cascade_env.torchrl``): specs, equality with the core, batching, collectors."""

from __future__ import annotations

import multiprocessing
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from torchrl.envs import ParallelEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from cascade_env.core.config import CascadeFormationConfig  # noqa: E402
from cascade_env.core.task import FormationTask  # noqa: E402
from cascade_env.torchrl import DEFAULT_INFO_KEYS, CascadeFormationTorchRLEnv, make_env  # noqa: E402

try:  # TorchRL 0.15 renamed SyncDataCollector to Collector
    from torchrl.collectors import SyncDataCollector as Collector
except ImportError:
    from torchrl.collectors import Collector

# A crowded spawn area driven forward at full speed: some fleets collide (terminated) at different
# steps while others reach max_steps (truncated), so the rollout resets some envs and not others.
CROWDED = {"n_followers": 6, "spawn_x_range_m": (-3.0, 0.0), "spawn_y_range_m": (-1.2, 1.2), "max_steps": 15}


def _fixed_actions(steps: int, b: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (steps, b, n, 2)).astype(np.float32)
    actions[..., 0] = 1.0
    return actions


class _Replay:
    """A policy that plays ``actions[t]`` at its t-th call."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = torch.from_numpy(actions)
        self.t = 0

    def __call__(self, td):
        td.set(("follower", "action"), self.actions[self.t].clone())
        self.t += 1
        return td


@pytest.mark.parametrize("num_envs", [1, 8])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_check_env_specs(num_envs, dtype):
    env = make_env(num_envs=num_envs, dtype=dtype, max_steps=5, seed=0, info_keys="all")
    check_env_specs(env)
    assert env.batch_size == torch.Size([num_envs])
    n, d = env.n_agents, env.task.obs_dim
    assert env.full_observation_spec["follower", "observation"].shape == (num_envs, n, d)
    assert env.full_action_spec["follower", "action"].shape == (num_envs, n, 2)
    assert env.full_reward_spec["follower", "reward"].shape == (num_envs, n, 1)
    for flag in ("done", "terminated", "truncated"):
        assert env.full_done_spec[flag].shape == (num_envs, 1)
        assert env.full_done_spec["follower", flag].shape == (num_envs, n, 1)
    assert env.full_observation_spec["state"].shape == (num_envs, env.task.state_dim)
    assert env.group_map == {"follower": [f"follower_{j}" for j in range(n)]}


@pytest.mark.parametrize(("fields", "b"), [
    (CROWDED, 8),
    ({"n_followers": 1, "max_steps": 6, "team_reward": True, "observe_plan": True, "dtype": "float32"}, 1),
])
def test_rollout_equals_the_core_across_autoresets(fields, b):
    steps, seed = 40, 3
    env = make_env(num_envs=b, seed=seed, **fields)
    actions = _fixed_actions(steps, b, fields["n_followers"])
    data = env.rollout(steps, policy=_Replay(actions), break_when_any_done=False)
    assert data.batch_size == (b, steps)

    task = FormationTask(CascadeFormationConfig(**fields), b)
    task.reset(seeds=[seed + i for i in range(b)])
    partial = False
    for t in range(steps):
        np.testing.assert_array_equal(data["follower", "observation"][:, t].numpy(), task.observe())
        np.testing.assert_array_equal(data["state"][:, t].numpy(), task.state())
        np.testing.assert_array_equal(data["follower", "action"][:, t].numpy(), actions[t])
        reward, terminated, truncated = task.step(actions[t])
        nxt = data["next"][:, t]
        np.testing.assert_array_equal(nxt["follower", "observation"].numpy(), task.observe())
        np.testing.assert_array_equal(nxt["follower", "reward"].numpy()[..., 0], reward.astype(np.float32))
        np.testing.assert_array_equal(nxt["terminated"].numpy()[:, 0], terminated)
        np.testing.assert_array_equal(nxt["truncated"].numpy()[:, 0], truncated)
        np.testing.assert_array_equal(nxt["done"].numpy()[:, 0], terminated | truncated)
        for flag, value in (("terminated", terminated), ("truncated", truncated)):
            np.testing.assert_array_equal(nxt["follower", flag].numpy()[..., 0],
                                          np.repeat(value[:, None], task.config.n_followers, axis=1))
        info = nxt["follower", "info"]
        np.testing.assert_array_equal(info["formation_error_m"].numpy()[..., 0], task.pos_err_m.astype(np.float32))
        np.testing.assert_array_equal(info["success"].numpy()[:, 0, 0], task.episode_info(slice(None))["success"])
        done = np.flatnonzero(terminated | truncated)
        partial |= 0 < len(done) < b
        task.reset(done)  # TorchRL's autoreset: the generators run on
    assert data["next", "truncated"].any()
    if b > 1:
        assert data["next", "terminated"].any()
        assert partial, "the rollout should reset some envs and not others"


def test_partial_reset_through_the_reset_mask():
    env = make_env(num_envs=4, seed=5, max_steps=50)
    td = env.reset()
    task = FormationTask(CascadeFormationConfig(max_steps=50), 4)
    task.reset(seeds=[5, 6, 7, 8])
    action = torch.full((4, 4, 2), 0.5)
    for _ in range(3):
        td.set(("follower", "action"), action)
        td = env.step(td)["next"]
        task.step(action.numpy())
    mask = torch.tensor([True, False, True, False])
    out = env.reset(td.set("_reset", mask[:, None]))
    task.reset([0, 2])
    np.testing.assert_array_equal(out["follower", "observation"].numpy(), task.observe())
    np.testing.assert_array_equal(env.task.fleet.step_count, [0, 3, 0, 3])


def test_identical_seeds_give_identical_rollouts_and_others_differ():
    def run(seed):
        env = make_env(num_envs=3, seed=seed, max_steps=6)
        torch.manual_seed(0)  # the random actions of rollout() come from torch's generator
        return env.rollout(10, break_when_any_done=False)

    first, again, other = run(11), run(11), run(12)
    assert (first == again).all()
    assert not torch.equal(first["follower", "observation"], other["follower", "observation"])
    # set_seed on a built env: env i's next episode starts from seed + i, as the core's reset(seeds=...)
    env = make_env(num_envs=3)
    env.set_seed(11)
    task = FormationTask(CascadeFormationConfig(), 3)
    task.reset(seeds=[11, 12, 13])
    np.testing.assert_array_equal(env.reset()["follower", "observation"].numpy(), task.observe())


@pytest.mark.filterwarnings("ignore:A lambda function was passed to ParallelEnv")
def test_parallel_env_runs():
    # fork where there is one: a spawned worker re-imports torch, tens of seconds on a busy machine.
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else None
    env = ParallelEnv(2, lambda: make_env(num_envs=2, max_steps=4), mp_start_method=method)
    try:
        env.set_seed(0)
        data = env.rollout(6, break_when_any_done=False)
        assert data.batch_size == (2, 2, 6)
        assert data["next", "follower", "observation"].shape == (2, 2, 6, 4, 40)
        assert data["next", "truncated"][:, :, 3].all()
    finally:
        env.close()


def test_collector_collects_frames():
    env = make_env(num_envs=4, max_steps=10, seed=0)
    collector = Collector(env, None, frames_per_batch=40, total_frames=80)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    assert batches[0].numel() == 40
    assert batches[0]["next", "follower", "reward"].shape[-2:] == (4, 1)


def test_infos_asked_for_are_beside_the_observation():
    env = make_env(num_envs=2, info_keys=("body_collision", "time_s", "clearance_contacts"), max_steps=5)
    data = env.rollout(3)
    info = data["next", "follower", "info"]
    assert set(info.keys()) == {"body_collision", "time_s", "clearance_contacts"}
    assert info["body_collision"].dtype == torch.bool and info["clearance_contacts"].dtype == torch.int64
    assert info["time_s"].shape == (2, 3, 4, 1) and info["time_s"].dtype == torch.float32
    np.testing.assert_allclose(info["time_s"][0, :, 0, 0].numpy(), [0.05, 0.10, 0.15], rtol=1e-6)
    assert data["next", "follower", "observation"].shape == (2, 3, 4, 40)  # no info inside it
    assert set(env.full_observation_spec["follower"].keys()) == {"observation", "info"}
    assert set(make_env(info_keys=()).full_observation_spec["follower"].keys()) == {"observation"}
    assert make_env().info_keys == DEFAULT_INFO_KEYS
    assert "variant" in make_env(info_keys="all", formation_variants=("wedge",)).info_keys


def test_bad_arguments_are_refused_clearly():
    with pytest.raises(ValueError, match=r"num_envs must be an integer >= 1.*got 0"):
        make_env(num_envs=0)
    with pytest.raises(ValueError, match="num_envs"):
        make_env(num_envs=2.5)
    with pytest.raises(ValueError, match=r"unknown info key 'sucess'.*'success'"):
        make_env(info_keys=("sucess",))
    with pytest.raises(ValueError, match=r"unknown info key 'variant'"):  # only with variants
        make_env(info_keys=("variant",))
    with pytest.raises(TypeError, match=r"make_env\(\) got an unexpected keyword argument 'n_follower'"):
        make_env(n_follower=3)
    with pytest.raises(ValueError, match="n_followers"):
        make_env(n_followers=0)
    with pytest.raises(ValueError, match="seed"):
        make_env(seed=-1)
    env = make_env(num_envs=2)
    td = env.reset()
    td.set(("follower", "action"), torch.full((2, 4, 2), float("nan")))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(td)


def test_a_config_object_and_its_fields():
    env = CascadeFormationTorchRLEnv(2, CascadeFormationConfig(n_followers=3), max_steps=7)
    assert env.n_agents == 3 and env.config.max_steps == 7


def test_import_cascade_env_does_not_import_torch():
    code = "import sys, cascade_env; assert 'torch' not in sys.modules and 'torchrl' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
