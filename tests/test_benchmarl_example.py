"""examples/benchmarl_cascade.py: one iteration of MAPPO and of IPPO through BenchMARL, where it is installed.

The task itself (cascade_env.benchmarl_task) is tested in test_benchmarl_task.py.
"""

import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("benchmarl")

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "benchmarl_cascade.py"


def _example():
    spec = importlib.util.spec_from_file_location("benchmarl_cascade", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # importable by name: BenchMARL pickles the task with the experiment
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["mappo", "ippo"])
def test_one_iteration_of_the_benchmarl_example(tmp_path, algorithm):
    example = _example()
    experiment = example.build_experiment(algorithm, {"max_steps": 20}, iterations=1, frames_per_batch=40,
                                          envs_per_worker=2, minibatch_size=20, minibatch_iters=2, out=tmp_path)
    # on the native batched env: the evaluation env is one env of evaluation_episodes fleets
    from cascade_env.torchrl import CascadeFormationTorchRLEnv

    assert isinstance(experiment.test_env.base_env, CascadeFormationTorchRLEnv)
    assert experiment.test_env.batch_size == (experiment.config.evaluation_episodes,)
    assert experiment.state_spec is not None and experiment.group_map == {"follower": [f"follower_{j}" for j in
                                                                                     range(4)]}
    experiment.run()
    assert experiment.n_iters_performed == 1 and experiment.total_frames == 40
    assert any(Path(experiment.folder_name).iterdir())  # its CSV logs


def test_the_command_line_runs_one_iteration(tmp_path, capsys):
    example = _example()
    assert example.main(["--algorithm", "ippo", "--iterations", "1", "--frames-per-batch", "20",
                         "--envs-per-worker", "2", "--n-followers", "2", "--max-steps", "10",
                         "--out", str(tmp_path)]) == 0
    assert "wrote" in capsys.readouterr().out


def test_the_example_refuses_a_bad_task_config_naming_the_field(tmp_path):
    example = _example()
    with pytest.raises(ValueError, match="n_followers"):
        example.build_experiment("mappo", {"n_followers": 0}, out=tmp_path)
    with pytest.raises(ValueError, match="algorithm must be one of"):
        example.build_experiment("qmix", out=tmp_path)
