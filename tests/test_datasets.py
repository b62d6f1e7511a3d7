"""Expert datasets in Minari's format: cascade-formation dataset -> Minari -> train bc --dataset (issue 18)."""

import json

import numpy as np
import pytest

from training import cli

pytest.importorskip("minari")

NAME = "cascade-formation/expert-v0"
SCENARIO = ["--max-steps", "60", "--observe-plan", "--no-last-action"]
TINY = ["--set", "epochs=2", "--set", "net_arch=[16]", "--set", "batch_size=128", "--set", "action_noise_std=0.0"]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    """A dataset of three expert episodes (seeds 5, 6, 7), written by the command."""
    root = tmp_path_factory.mktemp("minari")
    status = cli.main(["dataset", "--policy", "expert", "--episodes", "3", "--seed", "5", "--out", NAME,
                       "--root", str(root), *SCENARIO])
    assert status == 0
    return root


def test_the_dataset_is_minaris_with_the_config_in_its_metadata(dataset_root, monkeypatch):
    import minari

    from cascade_env import CascadeFormationConfig
    from training.records import config_from_dict

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(dataset_root))
    data = minari.load_dataset(NAME)
    assert data.total_episodes == 3 and data.total_steps == 3 * 60
    meta = data.storage.metadata["cascade_formation"]
    assert meta["policy"] == "expert" and meta["seed"] == 5 and meta["episodes"] == 3
    config = config_from_dict(meta["config"])
    assert config == CascadeFormationConfig(max_steps=60, observe_plan=True, observe_last_action=False)
    env = data.recover_environment()  # the same env, from Minari's own record of it
    assert env.unwrapped.config == config
    episode = next(data.iterate_episodes())
    assert episode.actions.dtype == np.float32 and episode.infos["time_to_formation_s"].dtype == np.float64


@pytest.mark.slow
def test_bc_from_the_dataset_is_bc_from_live_rollouts_of_the_same_episodes(dataset_root, tmp_path, run_cli):
    import torch
    from stable_baselines3 import PPO

    from cascade_env import CascadeFormationConfig
    from training.bc import train_bc

    status, _, err = run_cli(["train", "bc", "--dataset", NAME, "--root", str(dataset_root), "--seed", "5",
                              "--out", str(tmp_path / "from_data"), *TINY])
    assert status == 0, err
    cfg = CascadeFormationConfig(max_steps=60, observe_plan=True, observe_last_action=False)
    live = train_bc(cfg, tmp_path / "live", episodes=3, seed=5, eval_episodes=0, epochs=2, net_arch=[16],
                    batch_size=128, action_noise_std=0.0)
    curve = [row.split(",")[1] for row in (tmp_path / "from_data" / "curve.csv").read_text().splitlines()[1:]]
    assert [float(x) for x in curve] == [row["nll"] for row in live["curve"]]  # the same samples, in the same order
    a = PPO.load(tmp_path / "from_data" / "model.zip", device="cpu").policy.state_dict()
    b = PPO.load(tmp_path / "live" / "model.zip", device="cpu").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    record = json.loads((tmp_path / "from_data" / "training.json").read_text())
    assert record["data"]["dataset"] == NAME and record["settings"]["episodes"] == 3
    assert record["config"]["observe_plan"] is True
    # The model evaluates on the dataset's config, no flags repeated.
    status, out, err = run_cli(["evaluate", "--policy", str(tmp_path / "from_data" / "model.zip"), "--episodes", "1"])
    assert status == 0, err


def test_dataset_and_train_bc_refuse_bad_input_before_any_work(dataset_root, tmp_path, run_cli):
    cases = [
        (["dataset", "--out", "expert", "--root", str(tmp_path)], ["--out", "name-v<version>"]),
        (["dataset", "--out", NAME, "--root", str(dataset_root)], ["--out", "exists already"]),
        (["train", "bc", "--dataset", "cascade-formation/none-v0", "--root", str(dataset_root)],
         ["no Minari dataset"]),
        (["train", "bc", "--dataset", NAME, "--root", str(dataset_root), "--trajectory", "circle"],
         ["--trajectory", "'circle' here", "trajectory='straight'"]),
    ]
    for argv, words in cases:
        status, _, err = run_cli(argv)
        assert status == 2 and len(err) == 1, (argv, err)
        assert all(w in err[0] for w in words), (argv, err)
    status, _, err = run_cli(["train", "bc", "--dataset", NAME, "--episodes", "3"])
    assert status == 2 and "--episodes" in err[0] and "--dataset" in err[0]  # one or the other
