"""The scripts in examples/ run as a user runs them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _run(*args: str, timeout: float = 300) -> str:
    done = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=EXAMPLES.parent)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.slow
def test_quickstart_runs_to_the_formation():
    out = _run(str(EXAMPLES / "quickstart.py"))
    assert "parallel env: success True" in out
    assert "gym env: success True" in out


def test_record_video_writes_a_gif(tmp_path):
    from PIL import Image

    gif = tmp_path / "expert.gif"
    out = _run(str(EXAMPLES / "record_video.py"), "--out", str(gif), "--n-followers", "3", "--max-steps", "40",
               "--frame-skip", "5", "--size", "96")
    assert str(gif) in out
    with Image.open(gif) as image:
        assert image.n_frames == 9  # 41 frames (reset + 40 steps), every 5th kept


@pytest.mark.slow
def test_train_ppo_trains_saves_reloads_and_scores(tmp_path):
    out = _run(str(EXAMPLES / "train_ppo.py"), "--timesteps", "256", "--n-fleets", "2", "--n-steps", "32",
               "--max-steps", "40", "--episodes", "2", "--out", str(tmp_path))
    assert (tmp_path / "model.zip").is_file()
    assert "256 agent-steps; over 2 episodes success rate" in out


@pytest.mark.slow
def test_dagger_with_expert_trains_and_scores_against_the_expert(tmp_path):
    out = _run(str(EXAMPLES / "dagger_with_expert.py"), "--iterations", "2", "--episodes-per-iteration", "1",
               "--epochs-per-iteration", "1", "--net-arch", "16", "--max-steps", "40", "--episodes", "2",
               "--out", str(tmp_path))
    assert (tmp_path / "model.zip").is_file() and "2 iterations" in out
    assert "dagger  success rate" in out and "expert  success rate" in out


def test_torchrl_env_rolls_out_both_wrappers():
    out = _run(str(EXAMPLES / "torchrl_env.py"), "--steps", "20", "--max-steps", "10")
    # 20 steps of 10-step episodes: the centralized rollout ends two and goes on.
    assert "GymWrapper: (20,) steps, observation (160,), episodes ended 2" in out
    assert "PettingZooWrapper: (20,) steps, group 'follower' of 4 agents, observation (40,)" in out
