"""Multi-agent PPO on Ray RLlib: trains, checkpoints, reloads and evaluates (needs the distributed extra)."""

import json

import pytest

ray = pytest.importorskip("ray", reason="Ray RLlib is not installed: pip install -e '.[distributed]'")

from cascade_env import CascadeFormationConfig  # noqa: E402
from cascade_env.core.task import observation_layout  # noqa: E402
from training.cli import main  # noqa: E402
from training.evaluation import evaluate  # noqa: E402
from training.rllib_ppo import load_rllib_policy, train_rllib  # noqa: E402


@pytest.mark.slow
def test_rllib_trains_two_env_runners_checkpoints_reloads_and_evaluates(tmp_path, capsys):
    cfg = CascadeFormationConfig(max_steps=100)
    result = train_rllib(cfg, tmp_path / "rllib", 600, env_runners=2, train_batch_size=300, minibatch_size=100,
                         num_epochs=1)
    assert result["env_steps"] >= 600 and result["iterations"] >= 2
    obs_dim = len(observation_layout(cfg))
    policy = load_rllib_policy(result["checkpoint"], cfg, obs_dim)
    action = policy(__import__("numpy").zeros(4 * obs_dim, dtype="float32"))
    assert action.shape == (8,) and (abs(action) <= 1).all()
    scored = evaluate(cfg, f"rllib:{result['checkpoint']}", episodes=2, seed=0)
    assert scored["summary"]["episodes"] == 2
    out = tmp_path / "ev.json"
    assert main(["evaluate", "--policy", f"rllib:{result['checkpoint']}", "--episodes", "1", "--max-steps", "100",
                 "--json", str(out)]) == 0
    assert json.loads(out.read_text())["summary"]["episodes"] == 1
    assert "against the expert" in capsys.readouterr().out
    with pytest.raises(ValueError, match="no RLlib checkpoint"):
        load_rllib_policy(tmp_path, cfg, len(observation_layout(cfg)))
