"""cascade_env.benchmarl_task: the BenchMARL task on the native batched env, where BenchMARL is installed.

BenchMARL pins TorchRL below 0.12, so these run in a venv of their own (``.ci/benchmarl``, the
``benchmarl`` extra) and skip in the main test venv.
"""

import csv
import importlib.metadata
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl")

import torch  # noqa: E402
import yaml  # noqa: E402
from benchmarl.algorithms import MappoConfig  # noqa: E402
from benchmarl.environments import task_config_registry  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402
from packaging.requirements import Requirement  # noqa: E402
from torchrl.envs import SerialEnv  # noqa: E402

from cascade_env.benchmarl_task import TASK_YAML, CascadeFormationClass, CascadeFormationTask, main, register  # noqa: E402
from cascade_env.core.config import CascadeFormationConfig  # noqa: E402
from cascade_env.torchrl import CascadeFormationTorchRLEnv, make_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = {"n_followers": 2, "max_steps": 10, "dtype": "float32"}


def _task(**config):
    return CascadeFormationTask.FORMATION.get_task(config=config)


def test_the_yaml_defaults_are_make_env_keywords():
    defaults = yaml.safe_load(TASK_YAML.read_text())
    task = CascadeFormationTask.FORMATION.get_from_yaml()
    assert isinstance(task, CascadeFormationClass) and task.config == defaults
    assert {"n_followers", "formation", "trajectory", "max_steps", "observe_plan", "info_keys"} <= set(defaults)
    assert defaults["render"] is False and not task.has_render(None)  # see test_render_callback_draws_env_0
    fields = {k: v for k, v in defaults.items() if k not in ("info_keys", "render")}
    env = make_env(**task._env_kwargs())
    assert CascadeFormationConfig(**fields) == env.config and list(env.info_keys) == defaults["info_keys"]


@pytest.mark.parametrize(("config", "info"), [
    ({**TINY, "observe_plan": True, "info_keys": ["formation_error_m", "success"]}, ["formation_error_m", "success"]),
    ({"n_followers": 3, "formation_variants": ["line"], "info_keys": "all"}, None),
    ({"n_followers": 2, "info_keys": []}, []),
])
def test_the_task_specs_are_the_envs(config, info):
    task = _task(**config)
    b, seed = 3, 7
    env_fun = task.get_env_fun(num_envs=b, continuous_actions=True, seed=seed, device="cpu")
    env = env_fun()
    # one batched native env, not BenchMARL's SerialEnv of single ones
    assert isinstance(env, CascadeFormationTorchRLEnv) and not isinstance(env, SerialEnv)
    assert env.batch_size == (b,)
    n, d, s = env.n_agents, env.task.obs_dim, env.task.state_dim
    assert n == config["n_followers"]
    assert task.group_map(env) == {"follower": [f"follower_{j}" for j in range(n)]}
    assert task.max_steps(env) == CascadeFormationConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in config.items() if k != "info_keys"}).max_steps

    obs = task.observation_spec(env)
    assert set(obs.keys(True, True)) == {("follower", "observation")}
    assert obs["follower", "observation"] == env.full_observation_spec_unbatched["follower", "observation"]
    assert obs["follower", "observation"].shape == (n, d)
    state = task.state_spec(env)
    assert list(state.keys()) == ["state"] and state["state"].shape == (s,)
    assert state["state"] == env.full_observation_spec_unbatched["state"]
    action = task.action_spec(env)
    assert set(action.keys(True, True)) == {("follower", "action")}
    assert action["follower", "action"].shape == (n, 2)
    assert action == env.full_action_spec_unbatched
    infos = task.info_spec(env)
    expected = list(env.info_keys) if info is None else info
    if not expected:
        assert infos is None
    else:
        assert set(infos.keys(True, True)) == {("follower", "info", k) for k in expected}
        for key in expected:
            assert infos["follower", "info", key] == env.full_observation_spec_unbatched["follower", "info", key]
            assert infos["follower", "info", key].shape == (n, 1)
    assert task.action_mask_spec(env) is None
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()

    # seeded as make_env(seed=...): env i's first episode from seed + i, again for a second env of the same fun
    expected_obs = make_env(num_envs=b, seed=seed, **task._env_kwargs()).reset()["follower", "observation"]
    for built in (env, env_fun()):
        torch.testing.assert_close(built.reset()["follower", "observation"], expected_obs, rtol=0, atol=0)


def test_the_task_refuses_a_bad_config_naming_the_field():
    with pytest.raises(ValueError, match="n_followers"):
        _task(n_followers=0)
    with pytest.raises(TypeError, match="n_follower"):
        _task(n_follower=3)
    with pytest.raises(ValueError, match="info_keys"):
        _task(info_keys=["no_such_info"])


@pytest.mark.slow
def test_render_callback_draws_env_0(tmp_path):
    task = _task(**TINY, render=True, render_size_px=64)
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    env.reset()
    assert task.has_render(env)
    frame = task.render_callback(None, env, None)
    assert frame.shape == (64, 64, 3) and frame.dtype == torch.uint8 and frame.float().std() > 0
    # in an evaluation: BenchMARL collects the frames, and with no logger (the CSV one needs
    # torchvision.io.write_video, gone from torchvision 0.28) writes only the JSON of the evaluation
    config = _experiment_config(tmp_path, frames=20, envs=2, iterations=1, evaluation=True)
    config.loggers, config.create_json = [], True
    frames = []
    drawn = CascadeFormationClass.render_callback
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=0, config=config)
    try:
        CascadeFormationClass.render_callback = staticmethod(lambda *a: frames.append(drawn(*a)) or frames[-1])
        experiment.run()
    finally:
        CascadeFormationClass.render_callback = staticmethod(drawn)
    assert len(frames) >= TINY["max_steps"] - 1 and frames[0].shape == (64, 64, 3)  # a frame a step


def _experiment_config(tmp_path, frames=40, envs=4, iterations=2, evaluation=False):
    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.max_n_iters, config.max_n_frames = iterations, None
    config.on_policy_collected_frames_per_batch = frames
    config.on_policy_n_envs_per_worker = envs
    config.on_policy_minibatch_size = frames // 2
    config.on_policy_n_minibatch_iters = 2
    config.evaluation, config.render = evaluation, True  # videos only where the task's config has render
    config.evaluation_interval, config.evaluation_episodes = frames, 2
    config.loggers, config.create_json = ["csv"], False
    config.checkpoint_interval, config.checkpoint_at_end = 0, False
    config.save_folder = str(tmp_path)
    return config


def _scalars(folder: Path) -> dict[str, list[float]]:
    """BenchMARL's CSV logger's scalars: ``<folder>/.../scalars/<key with _ for />.csv``, rows ``step,value``."""
    out = {}
    for path in folder.rglob("scalars/*.csv"):
        with path.open() as f:
            out[path.stem] = [float(row[1]) for row in csv.reader(f)]
    return out


@pytest.mark.slow
def test_a_mappo_experiment_runs_two_iterations_with_evaluation_and_logs_the_infos(tmp_path):
    task = _task(**TINY, render_size_px=32)
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=0, config=_experiment_config(tmp_path, evaluation=True))
    # sampled from one batched native env of on_policy_n_envs_per_worker fleets
    assert experiment.test_env.batch_size == (2,)
    assert isinstance(experiment.test_env.base_env, CascadeFormationTorchRLEnv)
    assert experiment.state_spec["state"].shape == (6 * (TINY["n_followers"] + 1) + 3,)
    experiment.run()
    assert experiment.n_iters_performed == 2 and experiment.total_frames == 80
    scalars = _scalars(Path(experiment.folder_name))
    for key in ("collection_follower_info_formation_error_m", "collection_follower_info_success",
                "collection_episode_success", "collection_episode_collided", "eval_reward_episode_reward_mean"):
        assert key in scalars and np.isfinite(scalars[key]).all(), (key, sorted(scalars))
    assert len(scalars["collection_follower_info_formation_error_m"]) == 2  # one per iteration
    assert len(scalars["eval_reward_episode_reward_mean"]) == 2  # an evaluation after each


@pytest.mark.slow
def test_the_hydra_route_runs_one_iteration(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    register()
    assert task_config_registry["cascade_formation/formation"] is CascadeFormationTask.FORMATION
    main(["algorithm=ippo", "task.n_followers=2", "task.max_steps=10", "+task.dtype=float32",
          "experiment.loggers=[csv]", "experiment.create_json=false", "experiment.evaluation=false",
          "experiment.render=false", "experiment.max_n_iters=1", "experiment.max_n_frames=null",
          "experiment.on_policy_collected_frames_per_batch=20", "experiment.on_policy_n_envs_per_worker=2",
          "experiment.on_policy_minibatch_size=10", "experiment.on_policy_n_minibatch_iters=1",
          "experiment.sampling_device=cpu", "experiment.train_device=cpu", "experiment.buffer_device=cpu",
          f"experiment.save_folder={tmp_path}", f"hydra.run.dir={tmp_path / 'hydra'}"])
    scalars = _scalars(tmp_path)
    assert "collection_follower_info_success" in scalars
    assert (tmp_path / "hydra" / ".hydra" / "config.yaml").exists()
    config = yaml.safe_load((tmp_path / "hydra" / ".hydra" / "config.yaml").read_text())
    assert config["task"]["n_followers"] == 2 and config["task"]["dtype"] == "float32"
    assert config["algorithm"]["share_param_critic"] is not None  # BenchMARL's ippo.yaml, through the search path


def test_the_rl_cells_benchmark_scores_mappo_and_ippo_against_the_expert_as_it_scores_ppo(tmp_path):
    """benchmarks/rl_cells.py in this venv: BenchMARL's runs, each deterministic policy on the expert's episodes."""
    import json

    done = subprocess.run(
        [sys.executable, "benchmarks/rl_cells.py", "--algorithms", "mappo,ippo", "--out", str(tmp_path), "--tasks",
         "smoke", "--cells", "N2-column-straight", "--seeds", "0", "--agent-steps", "160", "--frames-per-batch", "40",
         "--envs-per-worker", "2", "--minibatch-size", "20", "--minibatch-iters", "1", "--eval-episodes", "2"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy"})
    assert done.returncode == 0, done.stderr[-2000:]
    cell = json.loads((tmp_path / "results.json").read_text())["cells"]["N2-column-straight"]
    assert cell["expert"]["success_rate"] == 1.0
    for algorithm in ("mappo", "ippo"):
        run = cell["algorithms"][algorithm]["seeds"][0]
        assert run["seed"] == 0 and run["agent_steps"] == 2 * 40 * 2  # 160 agent-steps: 80 frames, 2 iterations
        assert 0.0 <= run["success_rate"] <= 1.0 and np.isfinite(run["mean_return"])
        assert len(run["curve"]["agent_steps"]) == len(run["curve"]["reward_per_step"]) == 2


def _extra() -> list[Requirement]:
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return [Requirement(r) for r in pyproject["project"]["optional-dependencies"]["benchmarl"]]


def test_the_installed_versions_satisfy_the_benchmarl_extra():
    for req in _extra():
        version = importlib.metadata.version(req.name)
        assert req.specifier.contains(version, prereleases=True), (req, version)


@pytest.mark.skipif(os.environ.get("CASCADE_EXPECT_CPU_TORCH") != "1",
                    reason="set CASCADE_EXPECT_CPU_TORCH=1 where the extra went in beside a CPU torch (.ci/benchmarl)")
def test_the_cpu_install_keeps_the_cpu_torch_and_no_nvidia_packages():
    assert torch.version.cuda is None and torch.__version__.endswith("+cpu"), (torch.__version__, torch.version.cuda)
    names = sorted({(d.metadata["Name"] or "").lower() for d in importlib.metadata.distributions()})
    assert not [n for n in names if n.startswith("nvidia") or "cuda" in n or n == "triton"], names
    # torchvision is installed (BenchMARL declares it) but need never be imported: PyPI's build of it does not
    # load beside the CPU torch; nothing the task, the example or BenchMARL's run imports takes it.
    code = ("import sys, cascade_env.benchmarl_task, benchmarl.experiment, benchmarl.hydra_config, "
            "benchmarl.algorithms, benchmarl.models; print('torchvision' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.stdout.strip() == "False", out.stderr
