"""Outputs are written whole or not at all: a crash mid-write leaves the previous file usable."""

import json
import os
import resource
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from cascade_env.io import atomic_path, check_writable_dir, check_writable_file, write_json_atomic
from cascade_env.video import VideoWriter

ROOT = Path(__file__).resolve().parents[1]


def _child_env() -> dict:
    # No .pyc writes: under a file-size limit they would be the first thing to hit it.
    return {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy",
            "MPLBACKEND": "Agg"}


def _limit_file_size(limit: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


# Python ignores SIGXFSZ, so a write past the limit fails with EFBIG; with the signal's default
# action back, the kernel kills the process in the middle of the write, as `ulimit -f` does to any program.
KILLED_AT_THE_LIMIT = "import signal; signal.signal(signal.SIGXFSZ, signal.SIG_DFL); "
CLI = "import sys; from training.cli import main; sys.exit(main(sys.argv[1:]))"


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def test_atomic_path_replaces_on_success_and_keeps_the_old_file_on_error(tmp_path):
    target = tmp_path / "sub" / "a.json"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".json" and tmp != target
        tmp.write_text('{"v": 1}')
        assert not target.exists()  # nothing at the target until the block ends
    assert json.loads(target.read_text()) == {"v": 1}
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as tmp:
            tmp.write_text('{"v": 2, "half')
            raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"v": 1}
    assert _leftovers(target.parent) == []
    # The new file gets the permissions a plain write would give it.
    mask = os.umask(0)
    os.umask(mask)
    write_json_atomic(target, {"v": 3})
    assert (target.stat().st_mode & 0o777) == (0o666 & ~mask)


def test_json_written_past_a_file_size_limit_leaves_the_previous_json(tmp_path):
    out = tmp_path / "r.json"
    write_json_atomic(out, {"previous": True})
    script = ("import sys; from cascade_env.io import write_json_atomic; "
              "write_json_atomic(sys.argv[1], {'rows': list(range(100000))})")
    for killed in (False, True):  # the write fails with EFBIG, or the kernel kills the child in it
        proc = subprocess.run([sys.executable, "-c", (KILLED_AT_THE_LIMIT if killed else "") + script, str(out)],
                              env=_child_env(), capture_output=True, preexec_fn=_limit_file_size(4096), timeout=60)
        assert json.loads(out.read_text()) == {"previous": True}
        if killed:
            assert proc.returncode == -signal.SIGXFSZ
        else:
            assert proc.returncode == 1 and "File too large" in proc.stderr.decode() and _leftovers(tmp_path) == []


def test_cli_json_past_a_file_size_limit_is_one_line_and_keeps_the_previous_json(tmp_path):
    out = tmp_path / "r.json"
    out.write_text('{"previous": true}')
    proc = subprocess.run([sys.executable, "-m", "training.cli", "rollout", "--episodes", "1", "--max-steps", "5",
                           "--json", str(out)], env=_child_env(), capture_output=True, cwd=ROOT,
                          preexec_fn=_limit_file_size(512), timeout=120)
    err = proc.stderr.decode().strip().splitlines()
    assert proc.returncode == 1 and len(err) == 1 and "File too large" in err[0], proc.stderr.decode()
    assert json.loads(out.read_text()) == {"previous": True} and _leftovers(tmp_path) == []


@pytest.mark.slow
def test_train_killed_mid_save_leaves_the_previous_model_loadable(tmp_path):
    from stable_baselines3 import PPO

    from cascade_env import CascadeFormationConfig
    from training.sb3_models import make_model, make_vec_env, save_model

    cfg = CascadeFormationConfig(max_steps=20, observe_plan=True, observe_last_action=False)
    out = tmp_path / "bc"
    previous = make_model(make_vec_env(cfg, "shared", 1), seed=0, net_arch=[8])
    save_model(previous, out / "model.zip")
    # train bc's model ([256, 256], ~1 MB) is far past 64 kB: the save is where the limit kills it.
    args = ["train", "bc", "--episodes", "1", "--max-steps", "20", "--observe-plan", "--no-last-action", "--out",
            str(out)]
    proc = subprocess.run([sys.executable, "-c", KILLED_AT_THE_LIMIT + CLI, *args], env=_child_env(), cwd=ROOT,
                          capture_output=True, preexec_fn=_limit_file_size(64 * 1024), timeout=300)
    assert proc.returncode == -signal.SIGXFSZ, proc.stderr.decode()[-2000:]
    assert _leftovers(out), "the child died before it started saving"
    loaded = PPO.load(out / "model.zip", device="cpu")
    assert loaded.policy.mlp_extractor.policy_net[0].out_features == 8  # the previous model, whole


@pytest.mark.slow
def test_dagger_publishes_each_iteration_as_one_set(tmp_path, monkeypatch):
    # Each iteration's last and best models, curve and record: temporaries renamed in one step (AtomicSet).
    from cascade_env import io
    from training import dagger

    sets = []
    real = io.AtomicSet.commit

    def spy(self):
        sets.append(sorted(Path(target).name for target in self._files))
        return real(self)

    monkeypatch.setattr(io.AtomicSet, "commit", spy)
    from cascade_env import CascadeFormationConfig

    cfg = CascadeFormationConfig(max_steps=20, observe_plan=True, observe_last_action=False)
    dagger.train_dagger(cfg, tmp_path, iterations=2, episodes_per_iteration=1, epochs_per_iteration=1,
                        eval_episodes=1, net_arch=[8])
    assert len(sets) == 2 and all({"last.zip", "curve.csv", "training.json"} <= set(s) for s in sets)
    assert "model.zip" in sets[0]
    assert _leftovers(tmp_path) == [] and (tmp_path / "curve.csv").read_text().count("\n") == 3


def _frames(n: int, size: int = 96):
    """Frames of a square moving on a plain background (a few colours: the GIF keeps them exactly)."""
    for i in range(n):
        frame = np.full((size, size, 3), 250, dtype=np.uint8)
        x = i % (size - 12)
        frame[20:32, x:x + 12] = (214, 39, 40)
        frame[60:64, :] = (31, 119, 180) if (i // 7) % 2 else (44, 160, 44)
        yield frame


def test_gif_recording_streams_frames_to_disk(tmp_path):
    from PIL import Image

    def traced_after(n: int) -> int:
        writer = VideoWriter(tmp_path / f"v{n}.gif", fps=20, frame_skip=1)
        tracemalloc.start()
        held = 0
        for frame in _frames(n):
            writer.add(frame)
            held = max(held, writer.frames_held)
        current = tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        writer.close()
        return current, held

    short, held_short = traced_after(20)
    long, held_long = traced_after(400)
    frame_bytes = 96 * 96 * 3
    # 380 more frames held in memory would be 10 MB more; streamed, memory stays a frame or two.
    assert held_short <= 2 and held_long <= 2
    assert long - short < 4 * frame_bytes, (short, long)
    expected = list(_frames(400))
    with Image.open(tmp_path / "v400.gif") as gif:
        assert gif.n_frames == 400 and gif.info["loop"] == 0 and gif.info["duration"] == 50
        for k in (0, 1, 57, 399):
            gif.seek(k)
            assert np.array_equal(np.asarray(gif.convert("RGB")), expected[k]), k


def test_gif_of_rendered_frames_is_valid_and_merges_repeated_frames(tmp_path):
    from PIL import Image

    from cascade_env.gym_env import CascadeFormationEnv

    env = CascadeFormationEnv(render_mode="rgb_array", max_steps=30)
    env.reset(seed=0)
    frames = [env.render()]
    with VideoWriter(tmp_path / "e.gif", fps=20, frame_skip=1) as writer:
        writer.add(frames[0])
        writer.add(frames[0])  # unchanged: lengthens the frame before
        for _ in range(5):
            env.step(env.action_space.sample())
            frames.append(env.render())
            writer.add(frames[-1])
    with Image.open(tmp_path / "e.gif") as gif:
        assert gif.n_frames == 6 and gif.size == (512, 512)
        assert gif.info["duration"] == 100  # the first frame, shown twice as long
        for k in range(6):
            gif.seek(k)
            err = np.abs(np.asarray(gif.convert("RGB"), dtype=int) - frames[k]).mean()
            assert err < 2.0, (k, err)


def _wait_for(predicate, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise TimeoutError
        time.sleep(0.05)


def test_recording_killed_while_writing_keeps_the_previous_video(tmp_path):
    target = tmp_path / "x.gif"
    with VideoWriter(target, fps=20, frame_skip=1) as writer:
        for frame in _frames(5):
            writer.add(frame)
    good = target.read_bytes()
    script = ("import sys, numpy as np; from cascade_env.video import VideoWriter\n"
              "w = VideoWriter(sys.argv[1], fps=20, frame_skip=1)\n"
              "i = 0\n"
              "while True:\n"
              "    w.add(np.full((96, 96, 3), i % 251, np.uint8)); i += 1\n")
    proc = subprocess.Popen([sys.executable, "-c", script, str(target)], env=_child_env())
    try:
        _wait_for(lambda: any(p.stat().st_size > 10_000 for p in tmp_path.glob(".x.gif.*")))
    finally:
        proc.kill()
        proc.wait()
    assert target.read_bytes() == good


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_rollout_interrupted_while_recording_mp4_keeps_the_previous_video(tmp_path, sig, status):
    target = tmp_path / "x.mp4"
    target.write_bytes(b"the previous video")
    proc = subprocess.Popen([sys.executable, "-m", "training.cli", "rollout", "--episodes", "40", "--record",
                             str(target)], env=_child_env(), cwd=ROOT, stderr=subprocess.PIPE)
    try:
        _wait_for(lambda: any(p.stat().st_size > 0 for p in tmp_path.glob(".x.mp4.*")), timeout=120)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    lines = err.decode().strip().splitlines()
    assert proc.returncode == status and len(lines) == 1 and "no output was left half-written" in lines[0]
    assert target.read_bytes() == b"the previous video"
    assert _leftovers(tmp_path) == []


def test_output_checks_name_what_is_wrong(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert check_writable_file(tmp_path / "new" / "deeper" / "r.json") is None
    assert check_writable_dir(tmp_path / "new" / "deeper") is None
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert "is not a folder" in check_writable_file(afile / "r.json")
    assert "is a folder" in check_writable_file(tmp_path)
    assert "is a file" in check_writable_dir(afile)


@pytest.mark.slow
def test_ppo_checkpoints_are_saved_whole(tmp_path):
    from stable_baselines3 import PPO

    from cascade_env import CascadeFormationConfig
    from training.sb3_models import atomic_checkpoint_callback, make_model, make_vec_env

    model = make_model(make_vec_env(CascadeFormationConfig(max_steps=20), "shared", 1), seed=0, net_arch=[8],
                       n_steps=16, batch_size=16, n_epochs=1)
    callback = atomic_checkpoint_callback(save_freq=8, save_path=tmp_path / "checkpoints", name_prefix="ppo")
    model.learn(total_timesteps=16 * 4, callback=callback)
    saved = sorted((tmp_path / "checkpoints").iterdir())
    assert saved and all(p.name.startswith("ppo_") and p.suffix == ".zip" for p in saved)  # no temporaries left
    assert isinstance(PPO.load(saved[-1], device="cpu"), PPO)


def test_an_interrupt_that_c_code_swallowed_is_raised_again_but_never_during_the_clean_up():
    from training import interrupts as cli

    cli._pending[:] = [cli._Terminated]
    try:
        with pytest.raises(cli._Terminated):  # no interrupt being handled: it was lost, raise it again
            cli._on_retry(signal.SIGALRM, None)
        try:
            raise cli._Terminated()
        except cli._Terminated:
            cli._on_retry(signal.SIGALRM, None)  # on the way out: nothing raised
    finally:
        cli._pending.clear()
    cli._on_retry(signal.SIGALRM, None)  # none asked for: nothing raised
