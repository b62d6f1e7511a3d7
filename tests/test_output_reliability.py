"""Outputs, interrupts, bad model files and usage errors (the reliability of the new features).

Each class of defect is tested where the user meets it, mostly through the
command line: what an atomic write may replace, recordings that fail, output
sets (a model and its record, a dataset) published whole or not at all, full
disks (a real one on a small tmpfs where the machine lets us mount one, else
``ulimit -f``), bad model files, unclear messages, the Gym view after its
episode, and which errors the command line reports as bad input.
"""

import json
import os
import resource
import signal
import stat
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import cascade_env
from cascade_env.io import AtomicSet, atomic_files, check_writable_file, write_json_atomic
from cascade_env.video import RecordingError, VideoWriter, mp4_problem

ROOT = Path(__file__).resolve().parents[1]


def _load_probe():
    import importlib.util

    spec = importlib.util.spec_from_file_location("reliability_probe", ROOT / "benchmarks" / "reliability_probe.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


_PROBE = _load_probe()  # the probe's interrupting scripts, shared with its outputs surface
PRETRAINED = ROOT / "training" / "pretrained" / "generalist.zip"
SHORT = ["--episodes", "1", "--max-steps", "5"]


def _env() -> dict:
    return {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy",
            "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}


def _limit(nbytes: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return apply


def _cli(args, cwd, preexec=None, timeout=300, script=None):
    """The command line in a subprocess: (status, stdout, stderr lines)."""
    code = script or "import sys; from training.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=cwd, env=_env(), capture_output=True,
                          text=True, preexec_fn=preexec, timeout=timeout)
    return proc.returncode, proc.stdout, [line for line in proc.stderr.strip().splitlines() if line.strip()]


def _leftovers(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if ".tmp" in p.name or p.name.startswith(
        "tmp") or p.name.endswith(".old"))


@pytest.fixture
def small_disk(tmp_path):
    """A real full disk: a tmpfs of a few hundred kB mounted on a folder (skipped where mounting is not allowed)."""
    mounts = []

    def mount(size_kb: int) -> Path:
        where = tmp_path / f"disk{len(mounts)}"
        where.mkdir()
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(where)],
                              capture_output=True)
        if proc.returncode != 0:
            pytest.skip("cannot mount a tmpfs here (not root, or no mount namespace)")
        mounts.append(where)
        return where

    yield mount
    for where in mounts:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


# -- 1. what an atomic write replaces --------------------------------------------------------------
def test_json_to_a_device_writes_to_it_and_leaves_it_a_device(tmp_path):
    device = tmp_path / "null"  # a null device of the test's own: a defect would replace it, not /dev/null
    try:
        os.mknod(device, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except OSError:
        device = Path("/dev/null")
    status, out, err = _cli(["rollout", *SHORT, "--json", device], tmp_path)
    assert status == 0, err
    assert stat.S_ISCHR(os.stat(device).st_mode)
    assert not any(p.name.startswith(".null.") for p in device.parent.iterdir())


def test_a_symlink_is_written_through_and_stays_a_link(tmp_path):
    real = tmp_path / "data" / "r.json"
    real.parent.mkdir()
    real.write_text('{"old": true}')
    link = tmp_path / "r.json"
    link.symlink_to(real)
    write_json_atomic(link, {"new": True})
    assert link.is_symlink() and json.loads(real.read_text()) == {"new": True}
    dangling = tmp_path / "d.json"
    dangling.symlink_to(tmp_path / "data" / "later.json")
    write_json_atomic(dangling, [1])
    assert dangling.is_symlink() and json.loads((tmp_path / "data" / "later.json").read_text()) == [1]
    assert _leftovers(tmp_path) == []


def test_a_fifo_is_written_directly_not_replaced(tmp_path):
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    reader = subprocess.Popen(["cat", str(fifo)], stdout=subprocess.PIPE)
    write_json_atomic(fifo, {"through": "the pipe"})
    assert json.loads(reader.communicate(timeout=10)[0]) == {"through": "the pipe"}
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert check_writable_file(fifo) is None and check_writable_file("/dev/null") is None


# -- 2. output sets: whole or not at all -----------------------------------------------------------
def _previous_set(out: Path) -> dict[str, bytes]:
    out.mkdir(parents=True, exist_ok=True)
    files = {"model.zip": b"previous model", "training.json": b'{"previous": true}', "curve.csv": b"previous\n"}
    for name, data in files.items():
        (out / name).write_bytes(data)
    return files


def _same(out: Path, files: dict[str, bytes]) -> bool:
    return all((out / name).read_bytes() == data for name, data in files.items())


def test_a_set_is_published_whole_or_not_at_all(tmp_path, monkeypatch):
    out = tmp_path / "run"
    previous = _previous_set(out)
    with pytest.raises(RuntimeError, match="half-way"):  # an error while the members are written
        with atomic_files() as files:
            files.write_json(out / "training.json", {"new": True})
            raise RuntimeError("half-way")
    assert _same(out, previous) and _leftovers(out) == []

    real_replace = os.replace
    calls = []

    def failing_replace(src, dst):  # the second rename fails: the first one is undone
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="No space"):
        with atomic_files() as files:
            files.write_json(out / "training.json", {"new": True})
            files.write_text(out / "model.zip", "new model")
    monkeypatch.setattr(os, "replace", real_replace)
    assert _same(out, previous) and _leftovers(out) == []

    files = AtomicSet()
    files.write_json(out / "training.json", {"new": True})
    files.write_text(out / "model.zip", "new model")
    files.remove(out / "curve.csv")
    files.commit()
    assert json.loads((out / "training.json").read_text()) == {"new": True}
    assert (out / "model.zip").read_text() == "new model" and not (out / "curve.csv").exists()
    assert _leftovers(out) == []


def test_an_interrupt_during_the_renames_waits_until_the_set_is_whole(tmp_path, monkeypatch):
    out = tmp_path / "run"
    _previous_set(out)
    real_replace = os.replace

    def replace_then_interrupt(src, dst):
        real_replace(src, dst)
        os.kill(os.getpid(), signal.SIGINT)  # held: lands after the last rename

    monkeypatch.setattr(os, "replace", replace_then_interrupt)
    # Python's own SIGINT handler, whatever the runner left (a shell without job control starts a
    # background job with SIGINT ignored).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with atomic_files() as files:
                files.write_json(out / "training.json", {"new": True})
                files.write_text(out / "curve.csv", "new\n")
                files.write_text(out / "model.zip", "new model")
    finally:
        signal.signal(signal.SIGINT, previous)
    monkeypatch.setattr(os, "replace", real_replace)
    assert (out / "model.zip").read_text() == "new model" and (out / "curve.csv").read_text() == "new\n"
    assert json.loads((out / "training.json").read_text()) == {"new": True}


# SIGINT right after model.zip is renamed into place (the moment between the model and its record): the probe's.
INTERRUPT_AFTER_SAVE = _PROBE.INTERRUPT_AFTER_SAVE


@pytest.mark.slow
@pytest.mark.parametrize("algo, budget", [
    ("bc", ["--episodes", "1", "--set", "epochs=1", "--observe-plan", "--no-last-action"]),
    ("ppo", ["--timesteps", "64", "--set", "n_fleets=1", "--set", "n_steps=16", "--set", "batch_size=64",
             "--no-progress"]),
])
def test_train_interrupted_right_after_the_model_is_written_keeps_the_previous_run_whole(tmp_path, algo, budget):
    out = tmp_path / "run"
    previous = _previous_set(out)
    status, _, err = _cli(["train", algo, *budget, "--max-steps", "20", "--out", out], tmp_path,
                          script=INTERRUPT_AFTER_SAVE)
    assert status == 130 and len(err) == 1 and "interrupted" in err[0], err
    # The interrupt waited until the set was whole: the new model with its own record, no previous curve.
    with zipfile.ZipFile(out / "model.zip") as archive:
        inside = json.loads(archive.read("data"))["cascade_formation_training"]
    assert json.loads((out / "training.json").read_text()) == inside and inside["algo"] == algo
    if algo == "bc":
        assert (out / "curve.csv").read_bytes() != previous["curve.csv"]
    else:
        assert not (out / "curve.csv").exists()  # the previous run's curve went with its model
    assert [p for p in _leftovers(out) if not p.startswith("checkpoints")] == []


# SIGINT as soon as SB3 has written the model's temporary (before anything is renamed).
INTERRUPT_IN_SAVE = """
import os, signal, sys
from stable_baselines3.common.base_class import BaseAlgorithm
real = BaseAlgorithm.save
def save(self, path, *args, **kwargs):
    real(self, path, *args, **kwargs)
    os.kill(os.getpid(), signal.SIGINT)
BaseAlgorithm.save = save
from training.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_train_interrupted_while_the_model_is_written_keeps_the_previous_run(tmp_path):
    out = tmp_path / "run"
    previous = _previous_set(out)
    status, _, err = _cli(["train", "bc", "--episodes", "1", "--set", "epochs=1", "--observe-plan", "--no-last-action",
                           "--max-steps", "20", "--out", out], tmp_path, script=INTERRUPT_IN_SAVE)
    assert status == 130 and len(err) == 1 and "interrupted" in err[0], err
    assert _same(out, previous) and _leftovers(out) == []


@pytest.mark.slow
def test_train_bc_on_a_full_disk_leaves_no_model_without_its_record(tmp_path, small_disk):
    disk = small_disk(256)  # the [256, 256] model with its optimizer is ~1 MB
    out = disk / "bc"
    status, _, err = _cli(["train", "bc", "--episodes", "1", "--max-steps", "20", "--set", "epochs=1",
                           "--observe-plan", "--no-last-action", "--out", out], tmp_path)
    assert status == 1 and len(err) == 1 and "No space left on device" in err[0], err
    assert not (out / "model.zip").exists() and not (out / "training.json").exists()
    assert _leftovers(disk) == []


@pytest.mark.slow
def test_train_bc_past_a_file_size_limit_keeps_the_previous_set(tmp_path):
    out = tmp_path / "bc"
    previous = _previous_set(out)
    status, _, err = _cli(["train", "bc", "--episodes", "1", "--max-steps", "20", "--set", "epochs=1",
                           "--observe-plan", "--no-last-action", "--out", out], tmp_path, preexec=_limit(256 * 1024))
    assert status == 1 and len(err) == 1 and "File too large" in err[0], err
    assert _same(out, previous) and _leftovers(out) == []


# -- 3. datasets: whole or not at all, and a full disk -------------------------------------------
needs_minari = pytest.mark.skipif(not all(__import__("importlib").util.find_spec(m) for m in ("minari", "h5py")),
                                  reason="needs minari[create,hdf5]")

DATASET = ["dataset", "--episodes", "2", "--max-steps", "30", "--observe-plan", "--no-last-action"]

# Minari has made the dataset's folder (in the child that writes it): then SIGINT to the command (the probe's).
INTERRUPT_AFTER_MINARI = _PROBE.INTERRUPT_AFTER_MINARI


@needs_minari
def test_dataset_interrupted_after_minari_made_its_folder_leaves_nothing_and_the_name_free(tmp_path):
    root = tmp_path / "datasets"
    status, _, err = _cli([*DATASET, "--out", "cf/x-v0", "--root", root], tmp_path, script=INTERRUPT_AFTER_MINARI)
    assert status == 130 and len(err) == 1 and "interrupted" in err[0], err
    assert not (root / "cf" / "x-v0").exists() and _leftovers(root) == [] if root.exists() else True
    assert not root.exists() or not any(p.name.startswith(".") for p in root.iterdir())
    status, out, err = _cli([*DATASET, "--out", "cf/x-v0", "--root", root], tmp_path)
    assert status == 0, err  # the name is free
    from training.datasets import dataset_config

    config, _ = dataset_config("cf/x-v0", root)  # with the project's metadata
    assert config.max_steps == 30


@needs_minari
@pytest.mark.parametrize("where", ["ulimit", "tmpfs"])
def test_dataset_on_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, small_disk, where):
    root = (small_disk(96) if where == "tmpfs" else tmp_path) / "datasets"
    preexec = _limit(64 * 1024) if where == "ulimit" else None
    status, _, err = _cli([*DATASET, "--episodes", "6", "--max-steps", "200", "--out", "cf/x-v0", "--root", root],
                          tmp_path, preexec=preexec)
    assert status == 1 and len(err) == 1, err
    assert "writing the dataset 'cf/x-v0'" in err[0] and ("File too large" in err[0] or "No space" in err[0]), err
    assert not (root / "cf" / "x-v0").exists()
    assert not root.exists() or [p.name for p in root.iterdir() if p.name != "cf"] == []


# -- 4. recordings that fail ------------------------------------------------------------------------
def _good_mp4(path: Path) -> bytes:
    with VideoWriter(path, fps=20) as writer:
        for i in range(4):
            writer.add(np.full((64, 64, 3), 40 * i, np.uint8))
    assert mp4_problem(path) is None
    return path.read_bytes()


@pytest.mark.parametrize("command", ["rollout", "evaluate"])
def test_a_recording_past_a_file_size_limit_fails_and_keeps_the_previous_video(tmp_path, command):
    target = tmp_path / ("x.mp4" if command == "rollout" else "ev/episode_0.mp4")
    target.parent.mkdir(exist_ok=True)
    good = _good_mp4(target)
    record = target if command == "rollout" else target.parent
    status, out, err = _cli([command, "--episodes", "1", "--max-steps", "300", "--record", record], tmp_path,
                            preexec=_limit(16 * 1024))
    assert status == 1 and len(err) == 1, err
    assert "recording" in err[0] and "ffmpeg was killed by SIGXFSZ" in err[0] and "wrote" not in out, err
    assert target.read_bytes() == good and _leftovers(tmp_path) == []


@pytest.mark.parametrize("command", ["rollout", "evaluate"])
def test_a_recording_on_a_full_disk_fails_and_keeps_the_previous_video(tmp_path, small_disk, command):
    disk = small_disk(48)
    target = disk / ("x.mp4" if command == "rollout" else "ev/episode_0.mp4")
    target.parent.mkdir(exist_ok=True)
    good = _good_mp4(target)
    record = target if command == "rollout" else target.parent
    status, out, err = _cli([command, "--episodes", "1", "--max-steps", "300", "--record", record], tmp_path)
    assert status == 1 and len(err) == 1, err
    assert "recording" in err[0] and "No space left on device" in err[0], err
    assert target.read_bytes() == good and _leftovers(disk) == []


def test_an_incomplete_mp4_is_named_and_never_renamed_into_place(tmp_path):
    good = _good_mp4(tmp_path / "x.mp4")
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(good[: len(good) // 2])
    assert "cut short" in mp4_problem(cut) or "moov" in mp4_problem(cut)
    writer = VideoWriter(tmp_path / "x.mp4", fps=20)
    writer.add(np.zeros((64, 64, 3), np.uint8))
    writer._ffmpeg.proc.kill()  # ffmpeg dies: the next frame or the close says so
    with pytest.raises(RecordingError, match="ffmpeg was killed by SIGKILL"):
        for _ in range(50):
            writer.add(np.zeros((64, 64, 3), np.uint8))
        writer.close()
    assert (tmp_path / "x.mp4").read_bytes() == good and _leftovers(tmp_path) == []


@pytest.mark.parametrize("delay", [0.01, 0.04, 0.1])
def test_a_second_ctrl_c_while_recording_is_quiet_and_leaves_nothing(tmp_path, delay):
    target = tmp_path / "x.mp4"
    target.write_bytes(b"the previous video")
    status, lines = _PROBE.record_and_interrupt_twice(target, delay, cwd=ROOT)
    assert status == 130 and len(lines) == 1 and "interrupted" in lines[0], lines
    assert target.read_bytes() == b"the previous video" and _leftovers(tmp_path) == []


# -- 5. bad model files -----------------------------------------------------------------------------
def _bad_models(folder: Path) -> list[tuple[Path, str]]:
    """(model file, words its refusal must hold), made from the shipped model."""
    with zipfile.ZipFile(PRETRAINED) as archive:
        base = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(base["data"])

    def make(name: str, members: dict) -> Path:
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(path, "w") as out:
            for key, value in members.items():
                out.writestr(key, value)
        return path

    def with_record(record) -> bytes:
        return json.dumps({**data, "cascade_formation_training": record}).encode()

    record = data["cascade_formation_training"]
    no_record = {k: v for k, v in data.items() if k != "cascade_formation_training"}
    listed = make("listed/model.zip", {**base, "data": json.dumps(no_record)})
    (listed.parent / "training.json").write_text("[1, 2]")
    half = folder / "half.zip"
    half.write_bytes(PRETRAINED.read_bytes()[: PRETRAINED.stat().st_size // 2])
    return [
        (make("empty_data.zip", {**base, "data": "{}"}), "lacks"),
        (make("random_weights.zip", {**base, "policy.pth": os.urandom(4000)}), "policy.pth"),
        (make("cut_weights.zip", {**base, "policy.pth": base["policy.pth"][:1000]}), "policy.pth"),
        (make("only_data.zip", {"data": base["data"]}), "policy.pth"),
        (make("config_number.zip", {**base, "data": with_record({**record, "config": 5})}), "'config'"),
        (make("config_null.zip", {**base, "data": with_record({**record, "config": None})}), "'config'"),
        (make("record_string.zip", {**base, "data": with_record("a string")}), "training record"),
        (make("data_not_json.zip", {**base, "data": "not json"}), "'data'"),
        (listed, "training.json"),
        (half, "not a saved model"),
        (make("no_record/model.zip", {**base, "data": json.dumps(no_record)}), "trained with"),
    ]


def test_every_bad_model_file_is_one_line_naming_it(tmp_path, run_cli):
    for path, words in _bad_models(tmp_path):
        for argv, flag in ((["evaluate", *SHORT, "--policy", str(path)], "--policy"),
                           (["rollout", *SHORT, "--policy", str(path)], "--policy"),
                           (["train", "bc", "--episodes", "1", "--init", str(path), "--out", str(tmp_path / "o")],
                            "--init")):
            status, _, err = run_cli(argv)
            assert status == 2 and len(err) == 1, (argv, err)
            named = "training.json" if words == "training.json" else path.name  # the file that is wrong
            assert flag in err[0] and named in err[0] and words in err[0], err


def test_a_model_without_a_record_on_other_observations_is_refused_naming_its_size(tmp_path, run_cli):
    path = dict((p.name if p.parent == tmp_path else p.parent.name, p) for p, _ in _bad_models(tmp_path))["no_record"]
    status, _, err = run_cli(["evaluate", *SHORT, "--policy", str(path)])
    with zipfile.ZipFile(PRETRAINED) as archive:  # the shipped model's own observation size and options
        record = json.loads(archive.read("data"))["cascade_formation_training"]
    assert status == 2 and f"takes observations of shape ({record['observation_dim']},)" in err[0]
    assert "no training record" in err[0]
    trained_with = ["--observe-plan", "--no-last-action",
                    "--config", f"n_neighbours={record['observation']['n_neighbours']}"]
    status, _, err = run_cli(["rollout", *SHORT, "--policy", str(path), *trained_with])
    assert status == 0, err  # the options it was trained with


# -- 6. messages that name the flag and what to do -------------------------------------------------
@needs_minari
def test_dataset_and_bc_messages_name_the_flag(tmp_path, run_cli, monkeypatch):
    status, _, err = run_cli(["dataset", "--out", "t/x-v0", "--root", str(tmp_path)])
    assert status == 2 and "--out" in err[0] and "two or more" in err[0], err
    afile = tmp_path / "afile"
    afile.write_text("x")
    status, _, err = run_cli(["train", "bc", "--dataset", "cf/x-v0", "--root", str(afile)])
    assert status == 2 and len(err) == 1 and "--root" in err[0] and "Errno" not in err[0], err
    status, _, err = run_cli(["train", "bc", "--dataset", "cf/none-v0", "--root", str(tmp_path)])
    assert status == 2 and "--dataset" in err[0] and "no Minari dataset" in err[0], err
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if pyarrow were not installed
    status, _, err = run_cli(["dataset", "--out", "cf/x-v0", "--root", str(tmp_path), "--format", "arrow"])
    assert status == 2 and len(err) == 1 and "--format" in err[0] and "minari[arrow]" in err[0], err


# -- 7. the Gym view after its episode -----------------------------------------------------------
def test_the_gym_view_refuses_a_step_after_its_episode_as_the_pettingzoo_view():
    env = gym.make(cascade_env.ENV_ID, max_steps=3)  # PassiveEnvChecker and OrderEnforcing on
    env.reset(seed=0)
    for _ in range(3):
        *_, terminated, truncated, _ = env.step(np.zeros(8))
    assert truncated
    before = env.unwrapped.task.fleet.step_count.copy()
    with pytest.raises(RuntimeError, match="finished episode"):
        env.step(np.zeros(8))
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(8))
    assert np.array_equal(env.unwrapped.task.fleet.step_count, before)  # time did not advance
    env.reset(seed=1)
    env.step(np.zeros(8))  # a new episode steps again


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_gymnasiums_autoreset_vector_envs_run_past_episode_ends(mode):
    vec = gym.make_vec(cascade_env.ENV_ID, num_envs=2, vectorization_mode="sync", max_steps=3,
                       vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode(mode)})
    vec.reset(seed=0)
    ends = 0
    for _ in range(10):
        *_, terminated, truncated, _ = vec.step(np.zeros((2, 8)))
        ends += int(np.sum(terminated | truncated))
    assert ends >= 4


def test_the_native_vector_and_sb3_views_still_autoreset():
    from cascade_env.sb3 import FormationVecEnv
    from cascade_env.vector import CascadeFormationVectorEnv

    vec = CascadeFormationVectorEnv(2, max_steps=3)
    vec.reset(seed=0)
    for _ in range(8):
        vec.step(np.zeros((2, 8)))
    sb3 = FormationVecEnv(2, max_steps=3)
    sb3.reset()
    dones = 0
    for _ in range(8):
        dones += int(sb3.step(np.zeros((2, 8)))[2].sum())
    assert dones >= 4


# -- 8. the command line shows a bug's traceback, and a usage error on one line ----------------------
def test_an_internal_error_is_not_reported_as_bad_input(monkeypatch, run_cli):
    import training.evaluation
    from training import cli

    def bug(*args, **kwargs):
        raise ValueError("an internal bug")

    monkeypatch.setattr(training.evaluation, "evaluate", bug)
    with pytest.raises(ValueError, match="an internal bug"):
        cli.main(["rollout", *SHORT])


def test_config_and_settings_errors_are_still_one_line_with_status_2(run_cli, tmp_path):
    for argv, flag in ((["rollout", *SHORT, "--n-followers", "5000"], "--n-followers"),
                       (["rollout", *SHORT, "--formation", "blob"], "--formation"),
                       (["train", "bc", "--set", "epochs=-1", "--out", str(tmp_path)], "--set"),
                       (["train", "ppo", "--set", "no_such=1", "--out", str(tmp_path)], "--set"),
                       (["train", "bc", "--init", str(PRETRAINED), "--view", "central", "--out", str(tmp_path)],
                        "--init")):
        status, _, err = run_cli(argv)
        assert status == 2 and len(err) == 1 and flag in err[0], (argv, err)
