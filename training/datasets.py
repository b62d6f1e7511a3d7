"""Expert datasets in Minari's format: writing them whole, finding them, reading them back as BC's samples.

:func:`write_expert_dataset` records episodes of the expert (or another
strategy of :mod:`baselines.policies`) on ``CascadeFormation-v1`` with
Minari's ``DataCollector``, the env config in the dataset's metadata, and
publishes the dataset only once complete (in a forked writer process, as HDF5
can crash the process that meets a full disk). :func:`load_dataset_samples`
turns one back into the samples :func:`~training.bc.train_bc` fits, in the
order :func:`~training.demonstrations.collect_expert` gives the same episodes,
so a dataset and live rollouts of its episodes train the same model.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import observation_layout

from .records import config_from_dict, config_to_dict

__all__ = ["DATASET_METADATA_KEY", "DATASET_POLICIES", "check_dataset_id", "dataset_root", "datasets_root",
           "write_expert_dataset", "dataset_config", "load_dataset_samples"]


DATASET_METADATA_KEY = "cascade_formation"
DATASET_POLICIES = {"expert": "cascade", "hybrid": "hybrid", "vr": "vr"}


def datasets_root() -> Path:
    """Where Minari keeps datasets: ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets`` (Minari's own rule)."""
    import os

    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def dataset_root(root: str | Path | None) -> Path:
    """``root`` where given, else :func:`datasets_root`."""
    return datasets_root() if root is None else Path(root)


@contextmanager
def _minari_root(root: str | Path | None) -> Iterator[Path]:
    """``MINARI_DATASETS_PATH`` set to ``root`` for the block (Minari reads it at each call), then restored."""
    import os

    where = dataset_root(root)
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(where)
    try:
        yield where
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def check_dataset_id(name: str) -> None:
    """Refuse a name that is no Minari dataset ID, ``[namespace/]name-vN`` (``cascade-formation/expert-v0``).

    The namespace, where there is one, must be one Minari accepts: two or more
    letters, digits, ``-`` or ``_`` (its levels separated by ``/``).
    """
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        namespace = parse_dataset_id(name)[0]
        ok = True
    except (TypeError, ValueError):
        ok = False
    from minari.namespace import NAMESPACE_REGEX

    if not ok:
        namespace = name.rpartition("/")[0] if isinstance(name, str) and "/" in name else None
        if namespace is None or NAMESPACE_REGEX.fullmatch(namespace):
            raise ValueError(f"a Minari dataset ID is [namespace/]name-v<version> (e.g. cascade-formation/expert-v0), "
                             f"got {name!r}")
    if namespace is not None:
        if not NAMESPACE_REGEX.fullmatch(namespace):
            raise ValueError(f"the namespace {namespace!r} of {name!r} is not one Minari accepts: a namespace is two "
                             "or more letters, digits, '-' or '_' (its levels separated by '/'), e.g. "
                             "cascade-formation/expert-v0")


def _check_data_format(data_format: str) -> None:
    """Refuse a Minari data format other than ``hdf5`` or ``arrow``, or one whose library is not installed."""
    import importlib.util

    if data_format not in ("hdf5", "arrow"):
        raise ValueError(f"data_format must be 'hdf5' or 'arrow', got {data_format!r}")
    needs = {"hdf5": ("h5py", "minari[hdf5]"), "arrow": ("pyarrow", "minari[arrow]")}[data_format]
    try:
        found = importlib.util.find_spec(needs[0]) is not None
    except (ImportError, ValueError):  # ValueError: a module set to None in sys.modules
        found = False
    if not found:
        raise ValueError(f"data_format={data_format!r} needs {needs[0]}, which is not installed "
                         f"(pip install '{needs[1]}')")


def write_expert_dataset(config: CascadeFormationConfig, name: str, episodes: int, seed: int = 0,
                         policy: str = "expert", root: str | Path | None = None, data_format: str = "hdf5") -> dict:
    """Write ``episodes`` episodes of ``policy`` on ``CascadeFormation-v1`` as the Minari dataset ``name``.

    Episode ``i`` starts from ``reset(seed=seed + i)`` (as the evaluation's and
    :func:`~training.demonstrations.collect_expert`'s episode ``i``), and is recorded whole by Minari's
    ``DataCollector``: observations, the policy's actions (float32, in the action
    space), rewards, terminations, truncations and every info. The dataset goes
    to ``root/name`` (``root``: :func:`dataset_root`); its metadata holds, under
    ``"cascade_formation"``, the config (as :func:`~training.records.config_to_dict`
    writes it), the policy, the seed and the episode count, and its env spec
    (``dataset.recover_environment()``) builds the same env. ``data_format`` is
    Minari's (``hdf5`` or ``arrow``; each needs its library, named where it is
    missing). A name that exists is refused.

    Whole or not at all: the dataset, with its metadata, is written into a
    hidden folder in ``root`` and renamed into place once complete
    (:func:`cascade_env.io.publish_dir`), so an interrupt, a full disk or a
    crash leaves no dataset (and no name taken), never a partial one. Where the
    system can fork, the writing runs in a child process: HDF5's failures on a
    full disk can crash the process that meets them (a segfault in h5py's
    clean-up), and then only the child dies; the error is an ``OSError`` saying
    what failed.
    """
    import shutil
    import tempfile

    from cascade_env.io import held_interrupts, publish_dir

    if policy not in DATASET_POLICIES:
        raise ValueError(f"policy must be one of {sorted(DATASET_POLICIES)}, got {policy!r}")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    check_dataset_id(name)
    _check_data_format(data_format)
    where = dataset_root(root)
    if (where / name).exists():
        raise ValueError(f"a dataset {name!r} exists already in {str(where)!r}; give another name or version")
    where.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{name.replace('/', '+')}.", suffix=".tmp", dir=where)).resolve()
    try:
        made = _run_apart(_write_dataset_into, (staging, config, name, episodes, seed, policy, data_format),
                          f"writing the dataset {name!r} into {str(where)!r}")
        # Minari's namespace metadata (namespace_metadata.json of each level), where the root lacks it.
        parts = name.split("/")[:-1]
        for level in range(1, len(parts) + 1):
            sub = Path(*parts[:level])
            meta_file = staging / sub / "namespace_metadata.json"
            if meta_file.is_file() and not (where / sub / "namespace_metadata.json").exists():
                (where / sub).mkdir(parents=True, exist_ok=True)
                os.replace(meta_file, where / sub / "namespace_metadata.json")
        try:
            publish_dir(staging / name, where / name)
        except FileExistsError:
            raise ValueError(f"a dataset {name!r} exists already in {str(where)!r} (written meanwhile); give "
                             "another name or version") from None
    finally:
        with held_interrupts():
            shutil.rmtree(staging, ignore_errors=True)
    return {"dataset": name, "path": str(where / name), "episodes": made["episodes"], "steps": made["steps"],
            "policy": policy, "seed": seed}


def _write_dataset_into(staging: Path, config: CascadeFormationConfig, name: str, episodes: int, seed: int,
                        policy: str, data_format: str) -> dict:
    """The dataset ``name`` with its metadata, written whole under ``staging`` (Minari's root for the call)."""
    import warnings

    import gymnasium as gym
    import minari

    import cascade_env
    from baselines.policies import StrategyPolicy

    with _minari_root(staging):
        env = minari.DataCollector(gym.make(cascade_env.ENV_ID, **config_to_dict(config)), record_infos=True,
                                   data_format=data_format)
        try:
            actor = StrategyPolicy(env, DATASET_POLICIES[policy])
            for i in range(episodes):
                env.reset(seed=seed + i)
                done = False
                while not done:
                    _, _, terminated, truncated, _ = env.step(actor.predict(None)[0])
                    done = terminated or truncated
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r".*is set to None", category=UserWarning)
                data = env.create_dataset(
                    dataset_id=name, algorithm_name=f"cascade-formation {policy} ({DATASET_POLICIES[policy]})",
                    author="cascade-formation", description=f"{episodes} episodes of the {policy} policy on "
                    f"{cascade_env.ENV_ID}, episode i from reset(seed={seed} + i)")
        finally:
            env.close()
        meta = {"config": config_to_dict(config), "policy": policy, "seed": seed, "episodes": episodes,
                "action_noise_std": 0.0, "cascade_formation_version": cascade_env.__version__}
        data.storage.update_metadata({DATASET_METADATA_KEY: meta})
        return {"episodes": int(data.total_episodes), "steps": int(data.total_steps)}


def _run_apart(fn: Callable, args: tuple, what: str) -> Any:
    """``fn(*args)`` in a forked child (its JSON-able result back through a pipe); in this process without fork.

    The child's death (a segfault, a signal) or an OS error in it raise OSError
    (``what`` failed, and why: the errno message HDF5 or Python gave); another
    exception in it raises RuntimeError with its traceback. An interrupt here
    kills the child. SIGINT and SIGTERM kill the child outright (this process
    removes what it wrote).
    """
    import json
    import re
    import signal

    if not hasattr(os, "fork"):
        return fn(*args)
    r_err, w_err = os.pipe()
    r_out, w_out = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 1
        try:
            os.close(r_err)
            os.close(r_out)
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_DFL)
            if hasattr(signal, "SIGALRM"):
                signal.signal(signal.SIGALRM, signal.SIG_IGN)
            if hasattr(signal, "pthread_sigmask"):
                signal.pthread_sigmask(signal.SIG_SETMASK, set())
            os.dup2(w_err, 2)
            result = json.dumps(fn(*args)).encode()
            os.write(w_out, result)
            code = 0
        except BaseException:  # noqa: BLE001 - reported to the parent
            import traceback

            try:
                os.write(w_err, ("\n" + traceback.format_exc()).encode(errors="replace"))
            except BaseException:  # noqa: BLE001
                pass
        finally:
            os._exit(code)  # no clean-up of h5py's objects: what crashes on a full disk
    os.close(w_err)
    os.close(w_out)
    try:
        err = _read_to_end(r_err, keep=32_000)
        out = _read_to_end(r_out, keep=10_000_000)
        status = os.waitpid(pid, 0)[1]
        pid = 0
    finally:
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except OSError:
                pass
        os.close(r_err)
        os.close(r_out)
    code = os.waitstatus_to_exitcode(status)
    if code == 0:
        return json.loads(out)
    text = err.decode(errors="replace")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    errno_said = re.findall(r"error message = '([^']+)'", text)
    last = lines[-1] if lines else ""
    os_error = last.startswith(("OSError", "IOError", "PermissionError", "FileNotFoundError", "FileExistsError",
                                "IsADirectoryError", "NotADirectoryError", "BlockingIOError"))
    if code < 0:
        try:
            died = signal.Signals(-code).name
        except ValueError:
            died = f"signal {-code}"
        why = f"the writer process died of {died}"
    elif os_error or errno_said:
        why = "the writer process failed"
    else:
        raise RuntimeError(f"{what} failed in the writer process:\n{text.strip()}")
    if errno_said:
        why += f" ({errno_said[-1]}, HDF5 said)"
    elif os_error:
        why += f" ({last})"
    raise OSError(f"{what} failed: {why}; no dataset was left there")


def _read_to_end(fd: int, keep: int) -> bytes:
    """Everything read from ``fd`` until its end, the last ``keep`` bytes kept."""
    chunks = b""
    while True:
        part = os.read(fd, 65536)
        if not part:
            return chunks
        chunks = (chunks + part)[-keep:]


def _open_dataset(name: str, root: str | Path | None):
    """The Minari dataset ``name`` under ``root``, its ``"cascade_formation"`` metadata and config, and its path."""
    import minari

    with _minari_root(root) as where:
        if where.exists() and not where.is_dir():
            raise ValueError(f"the folder of datasets {str(where)!r} is a file, not a folder")
        try:
            data = minari.load_dataset(name)
        except (FileNotFoundError, NotADirectoryError):
            raise ValueError(f"no Minari dataset {name!r} in {str(where)!r} (set --root or MINARI_DATASETS_PATH)"
                             ) from None
    meta = data.storage.metadata.get(DATASET_METADATA_KEY)
    if not isinstance(meta, dict) or "config" not in meta:
        raise ValueError(f"dataset {name!r} in {str(where)!r} was not written by 'cascade-formation dataset' "
                         f"(no {DATASET_METADATA_KEY!r} metadata with its config)")
    return data, meta, config_from_dict(meta["config"], f"dataset {name!r}: "), where / name


def dataset_config(name: str, root: str | Path | None = None) -> tuple[CascadeFormationConfig, str]:
    """The config the dataset ``name`` was recorded with, and where the dataset is (for messages)."""
    _, _, config, path = _open_dataset(name, root)
    return config, f"dataset {name!r} at {str(path)!r}"


def load_dataset_samples(name: str, view: str, root: str | Path | None = None
                         ) -> tuple[np.ndarray, np.ndarray, CascadeFormationConfig, dict]:
    """Observations and actions of a dataset :func:`write_expert_dataset` wrote, as BC's samples for ``view``.

    Returns ``(obs, act, config, meta)``: the samples ordered as
    :func:`~training.demonstrations.collect_expert` orders its own (step by step, episodes in order within
    a step, followers in order within an episode for the shared view), the
    dataset's config and its ``"cascade_formation"`` metadata.
    """
    from .settings import VIEWS

    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    data, meta, config, _ = _open_dataset(name, root)
    episodes = list(data.iterate_episodes())
    obs = np.concatenate([np.asarray(ep.observations[:-1], dtype=np.float32) for ep in episodes])
    act = np.concatenate([np.asarray(ep.actions, dtype=np.float32) for ep in episodes])
    step = np.concatenate([np.arange(len(ep.actions)) for ep in episodes])
    order = np.argsort(step, kind="stable")  # step-major, episodes in order within a step
    obs, act = obs[order], act[order]
    if view == "shared":
        obs, act = obs.reshape(-1, len(observation_layout(config))), act.reshape(-1, 2)
    return obs, act, config, meta
