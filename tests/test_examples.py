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
