"""Every CLI error is one line naming the flag, exit status 2, found before any work starts."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from training import cli

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a command gets as far as its work."""
    import training.bc
    import training.evaluation
    import training.reproduce

    def refuse(*args, **kwargs):
        raise AssertionError("the command started its work before checking its arguments")

    for module, name in ((training.evaluation, "evaluate"), (training.bc, "train_bc"),
                         (training.reproduce, "reproduce")):
        monkeypatch.setattr(module, name, refuse)


def _blocked(tmp_path: Path) -> Path:
    """A path no one can write: its parent is a regular file (root passes permission checks)."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    return blocker / "sub"


def _cases(tmp_path: Path) -> list[tuple[list[str], str]]:
    blocked = _blocked(tmp_path)
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "model.zip").write_bytes(b"PK")  # a folder holding a model: its path is not the model's
    not_a_model = tmp_path / "notes.zip"
    with zipfile.ZipFile(not_a_model, "w") as archive:
        archive.writestr("readme.txt", "hello")
    return [
        (["rollout", "--json", str(blocked / "r.json")], "--json"),
        (["rollout", "--json", str(tmp_path)], "--json"),
        (["rollout", "--record", str(blocked / "r.mp4")], "--record"),
        (["rollout", "--record", str(tmp_path / "out.avi")], "--record"),
        (["rollout", "--policy", str(folder)], "--policy"),
        (["rollout", "--policy", str(not_a_model)], "--policy"),
        (["rollout", "--policy", str(tmp_path / "missing")], "--policy"),
        (["evaluate", "--policy", str(folder)], "--policy"),
        (["evaluate", "--record", str(tmp_path / "x.mp4")], "--record"),
        (["evaluate", "--record", str(blocked)], "--record"),
        (["train", "bc", "--out", str(blocked)], "--out"),
        (["train", "bc", "--init", str(folder)], "--init"),
        (["reproduce", "--out", str(tmp_path / "a_file")], "--out"),
        (["bench", "--json", str(blocked / "b.json")], "--json"),
        (["rollout", "--episodes", "0"], "--episodes"),
        (["rollout", "--episodes", "two"], "--episodes"),
        (["rollout", "--seed", "-1"], "--seed"),
        (["rollout", "--seed", "1.5"], "--seed"),
        (["rollout", "--n-followers", "5000"], "--n-followers"),
        (["rollout", "--formation", "blob"], "--formation"),
        (["rollout", "--trajectory", "spiral"], "--trajectory"),
        (["rollout", "--dtype", "float16"], "--dtype"),
        (["train", "dqn"], "algo"),
        (["train", "bc", "--timesteps", "5"], "--timesteps"),
        (["train", "rllib", "--env-runners", "0"], "--env-runners"),
    ]


def test_every_bad_argument_is_one_line_naming_its_flag_with_status_2_before_work(tmp_path, run_cli, no_work):
    for argv, flag in _cases(tmp_path):
        status, _, err = run_cli(argv)
        assert status == 2, (argv, status, err)
        assert len(err) == 1 and flag in err[0] and "Traceback" not in err[0], (argv, err)
    assert not (tmp_path / "out.avi").exists()  # refused, not made a folder


def test_rllib_without_ray_is_one_line_naming_the_policy(tmp_path, run_cli, monkeypatch, no_work):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    status, _, err = run_cli(["evaluate", "--policy", f"rllib:{tmp_path}"])
    assert status == 2 and len(err) == 1 and "--policy" in err[0] and "needs Ray RLlib" in err[0]
    status, _, err = run_cli(["train", "rllib", "--out", str(tmp_path)])
    assert status == 2 and len(err) == 1 and "needs Ray RLlib" in err[0]


def test_a_good_command_still_runs(tmp_path, capsys):
    out = tmp_path / "deeper" / "r.json"  # folders that do not exist yet are fine
    assert cli.main(["rollout", "--episodes", "1", "--max-steps", "5", "--json", str(out)]) == 0
    assert out.exists()


def test_the_console_command_exits_2_with_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "training.cli", "rollout", "--record", str(tmp_path / "x.avi")],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1
    assert "--record" in lines[0] and ".mp4 or .gif" in lines[0] and "folder without a suffix" in lines[0]


def test_a_fine_tune_asking_for_the_other_exploration_is_refused_before_work(tmp_path, run_cli, monkeypatch):
    import training.ppo
    from cascade_env import CascadeFormationConfig

    plain = training.ppo.train_ppo(CascadeFormationConfig(max_steps=20), tmp_path / "plain", 64, n_fleets=2,
                                   n_steps=16, batch_size=32, net_arch=[8], progress_bar=False, eval_episodes=0)

    def refuse(*args, **kwargs):
        raise AssertionError("the command started its work before checking its arguments")

    monkeypatch.setattr(training.ppo, "train_ppo", refuse)
    status, _, err = run_cli(["train", "ppo", "--init", plain["model"], "--set", "use_sde=true",
                              "--out", str(tmp_path / "tuned")])
    assert status == 2 and len(err) == 1 and "--set" in err[0], err
    assert "use_sde=True" in err[0] and "trained with use_sde=False" in err[0]
