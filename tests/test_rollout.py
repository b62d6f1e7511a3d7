import json

import numpy as np
import pytest

from cascade_env import CascadeFormationConfig
from training.cli import main
from training.evaluation import evaluate, evaluate_strategy_batched


def test_rollout_prints_a_table_and_writes_json_and_a_video(tmp_path, capsys):
    out_json, video = tmp_path / "r.json", tmp_path / "r.gif"
    assert main(["rollout", "--policy", "expert", "--episodes", "2", "--seed", "3", "--n-followers", "3",
                 "--formation", "wedge", "--max-steps", "150", "--record", str(video), "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert "summary (expert, 2 episodes): success rate" in text
    data = json.loads(out_json.read_text())
    assert len(data["episodes"]) == 2 and data["episodes"][0]["seed"] == 3
    assert {"success_rate", "collision_rate", "mean_return", "mean_time_to_formation_s"} <= set(data["summary"])
    assert data["summary"]["collision_rate"] == 0.0 and data["episodes"][0]["length"] == 150
    assert video.read_bytes()[:3] == b"GIF"


def test_rollout_random_and_bad_input(capsys):
    assert main(["rollout", "--policy", "random", "--episodes", "1"]) == 0
    assert main(["rollout", "--policy", "no-such-policy"]) == 2
    assert "policy must be one of" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["rollout", "--episodes", "0"])


def test_batched_evaluation_equals_the_gym_env_rollout():
    cfg = CascadeFormationConfig(max_steps=600)
    single = evaluate(cfg, "hybrid", episodes=2, seed=10, batched=False)
    batched = evaluate_strategy_batched(cfg, "hybrid", episodes=2, seed=10)
    for a, b in zip(single["episodes"], batched["episodes"]):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], float):
                assert np.isclose(a[k], b[k], rtol=1e-9, atol=1e-9), k
            else:
                assert a[k] == b[k], k


def test_recording_to_a_folder_writes_mp4(tmp_path):
    cfg = CascadeFormationConfig(max_steps=40)
    evaluate(cfg, "vr", episodes=2, seed=0, record=tmp_path, record_episodes=[1])
    assert [p.name for p in tmp_path.glob("*.mp4")] == ["episode_1.mp4"]
