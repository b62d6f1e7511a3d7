"""Behaviour cloning and DAgger against the cascade expert, on SB3's own policy classes.

The ``imitation`` package pins gymnasium 0.29 and cannot be installed beside
this stack, so both are written here on ``stable_baselines3``'s
``ActorCriticPolicy``: the learner *is* a ``PPO`` model, trained by maximum
likelihood of the expert's actions, saved with ``PPO.save``; ``PPO.load``
opens it and PPO can fine-tune it.

Expert data comes from the vectorized expert driving a batched SB3 view.

DAgger and the expert's internal mode: the cascade expert is a switching
controller whose phase (turning, going to the P.O.P, following, avoiding) and
plan (platoons, P.O.P's) are not in the observation. During DAgger the expert
is asked for its action at *every* step of every learner trajectory, whoever
acts, so its phase advances from the states the learner actually visits
(phase changes depend on positions: arrival at the spot, entering the
predecessor's circle, clearance contact, leaving the spot it turns on), and it
re-plans when it sees a new episode. Each fleet is driven, for a whole
iteration, either by the expert (probability ``beta_decay ** iteration``) or by
the learner; with ``collect_through_collisions`` the data fleets do not end at
a collision, so the expert labels the way out of the learner's failures.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from baselines.policies import expert_policy
from cascade_env.core.config import CascadeFormationConfig
from cascade_env.core.task import observation_layout
from cascade_env.io import atomic_files

from .models import (
    RECORD_NAME,
    BCSettings,
    DAggerSettings,
    attach_training_record,
    check_model_config,
    config_from_dict,
    config_to_dict,
    load_model,
    make_model,
    make_vec_env,
    model_record,
    save_run,
    training_record,
)
from .tasks import TaskSet, configs_for, fleet_counts, mixture_for, split_count

__all__ = ["collect_expert", "near_contact", "bc_fit", "action_error", "train_bc", "train_dagger",
           "DATASET_METADATA_KEY", "DATASET_POLICIES", "check_dataset_id", "dataset_root", "datasets_root",
           "write_expert_dataset", "dataset_config", "load_dataset_samples"]


def _env_actions(venv, expert_actions: np.ndarray) -> np.ndarray:
    """Expert actions ``(B, N, 2)`` in the layout of ``venv``'s actions."""
    return expert_actions.reshape(venv.num_envs, -1).astype(np.float32)


class _Experts:
    """The cascade expert of every task of a batched view: one for a view, one per sub-batch of a task mixture.

    Each is the vectorized expert of its own :class:`~cascade_env.core.task.FormationTask`,
    asked whole-array; :meth:`actions` concatenates them in the mixture's slot order.
    """

    def __init__(self, venv) -> None:
        from cascade_env.mixture import TaskMixtureVecEnv

        self.envs = list(venv.envs) if isinstance(venv, TaskMixtureVecEnv) else [venv]
        self.experts = [expert_policy(env) for env in self.envs]

    def actions(self) -> np.ndarray:
        """The experts' actions on the current state, ``(num_envs, action size)`` float32, in the env's layout."""
        parts = [_env_actions(env, expert.actions()) for env, expert in zip(self.envs, self.experts)]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _batched_view(config: CascadeFormationConfig, view: str, fleets: int, tasks: TaskSet | None):
    """The view the data is collected on, each slot's episode length in steps, and each fleet's slots.

    Without ``tasks``: ``make_vec_env``'s view of ``config`` with ``fleets`` fleets.
    With them: the task mixture of their cells on ``config``, ``fleets`` spread over
    the cells, or over a redraw set's sub-batches (:func:`~training.tasks.fleet_counts`).
    """
    if tasks is None:
        venv = make_vec_env(config, view, fleets)
        return venv, np.full(venv.num_envs, config.max_steps), np.full(fleets, venv.num_envs // fleets)
    venv = mixture_for(tasks, config, fleet_counts(tasks, fleets), view)
    sizes = [env.num_envs for env in venv.envs]
    steps = np.repeat([c.max_steps for c in venv.configs], sizes)
    per_fleet = np.repeat([n // b for n, b in zip(sizes, venv.fleets_per_task)], venv.fleets_per_task)
    return venv, steps, per_fleet


def _live_rows(rows: np.ndarray, live: np.ndarray) -> np.ndarray:
    return rows if live.all() else rows[live]


def _validate(model, config: CascadeFormationConfig, tasks: TaskSet | None, episodes: int, seed: int) -> dict:
    """The validation summary of an iterate: ``config``'s episodes, or over the task set's cells."""
    from .evaluation import evaluate_batched

    if tasks is None:
        return evaluate_batched(config, model, episodes, seed=seed)["summary"]
    from .task_evaluation import validation_summary

    return validation_summary(model, tasks, config, episodes, seed)


def collect_expert(config: CascadeFormationConfig, view: str, episodes: int, seed: int,
                   every: int = 1, action_noise_std: float = 0.0,
                   tasks: TaskSet | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Observations and expert actions of ``episodes`` expert episodes (one batch), every ``every``-th step.

    ``action_noise_std`` > 0 drives the fleets with the expert's action plus
    Gaussian noise of that standard deviation (normalized units, clipped to
    [-1, 1]) while the labels stay the expert's clean actions: DART (Laskey et
    al., 2017). The data then holds the expert's corrections from states a
    little off its own path, which plain behaviour cloning never sees and an
    imperfect learner drifts into. The expert is asked at every step, so its
    phase follows the states actually visited, as in DAgger.

    With ``tasks`` the episodes are spread over the task set's cells (one
    sub-batch per cell, each with its own expert, on ``config`` as the base:
    :func:`~training.tasks.split_count`, at least one per cell), stepped as one
    task mixture seeded ``seed``; each fleet gives the steps of one episode of
    its cell (its ``max_steps``). The samples are step-major, the cells in
    order within a step.
    """
    if not (np.isfinite(action_noise_std) and action_noise_std >= 0.0):
        raise ValueError(f"action_noise_std must be a finite number >= 0, got {action_noise_std!r}")
    venv, slot_steps, _ = _batched_view(config, view, episodes, tasks)
    venv.seed(seed)
    obs = venv.reset()
    expert = _Experts(venv)
    rng = np.random.default_rng(seed)
    all_obs, all_act = [], []
    for t in range(int(slot_steps.max())):
        act = expert.actions()
        if t % every == 0:
            live = slot_steps > t  # the slots still in their cell's first episode
            all_obs.append(_live_rows(obs, live))
            all_act.append(_live_rows(act, live))
        if action_noise_std > 0.0:
            noisy = act + rng.normal(0.0, action_noise_std, act.shape).astype(np.float32)
            obs, _, _, _ = venv.step(np.clip(noisy, -1.0, 1.0))
        else:
            obs, _, _, _ = venv.step(act)
    return np.concatenate(all_obs), np.concatenate(all_act)


def near_contact(config: CascadeFormationConfig, obs: np.ndarray) -> np.ndarray | None:
    """Mask ``(M,)``: which per-follower rows ``(M, D)`` have their nearest robot within clearance contact + 0.2 m.

    The learner's collisions happen there (a follower on its way to its P.O.P
    braking for one that joins its platoon), and such states are a few per cent
    of the data. ``None`` where the observation holds no neighbour.
    """
    if config.n_neighbours == 0:
        return None
    i = observation_layout(config).index("neighbour0_dx")
    dist_m = np.hypot(obs[:, i], obs[:, i + 1]) * config.obs_distance_scale_m
    return dist_m < 2.0 * config.clearance_radius_m + 0.2


def _sample_weights(config: CascadeFormationConfig, obs: np.ndarray, near_contact_weight: float) -> np.ndarray | None:
    """Sample weights: ``near_contact_weight`` where :func:`near_contact`, else 1.

    ``None`` (all ones) when the weight is 1, without neighbours, or for the
    central view (one row per fleet, no per-follower weight).
    """
    if near_contact_weight == 1.0 or obs.shape[-1] != len(observation_layout(config)):
        return None
    near = near_contact(config, obs)
    return None if near is None else np.where(near, near_contact_weight, 1.0)


def bc_fit(model, obs: np.ndarray, act: np.ndarray, epochs: int, batch_size: int, learning_rate: float,
           seed: int = 0, on_epoch: Callable[[int, float], None] | None = None,
           weights: np.ndarray | None = None, final_lr_fraction: float = 1.0) -> list[float]:
    """Fit ``model.policy`` to ``(obs, act)`` by maximum likelihood; returns the mean loss of each epoch.

    ``weights`` (one per sample, > 0) weight each sample's log-likelihood.
    ``final_lr_fraction`` < 1 anneals the learning rate along a cosine from
    ``learning_rate`` to ``final_lr_fraction * learning_rate`` over the fit: at
    a constant rate Adam leaves the weights jittering by about the rate, which
    moves the actions by a few hundredths, centimetres at the formation.
    """
    import torch

    policy = model.policy
    policy.set_training_mode(True)
    optimizer = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    rng = np.random.default_rng(seed)
    obs_t = torch.as_tensor(obs, dtype=torch.float32)
    act_t = torch.as_tensor(act, dtype=torch.float32)
    w_t = None if weights is None else torch.as_tensor(weights, dtype=torch.float32)
    if not 0.0 < final_lr_fraction <= 1.0:
        raise ValueError(f"final_lr_fraction must be > 0 and <= 1, got {final_lr_fraction!r}")
    steps_per_epoch = -(-len(obs) // batch_size)
    total_steps = max(epochs * steps_per_epoch - 1, 1)
    losses = []
    for epoch in range(epochs):
        perm = torch.as_tensor(rng.permutation(len(obs)))
        total, count = 0.0, 0
        for step, start in enumerate(range(0, len(obs), batch_size)):
            progress = (epoch * steps_per_epoch + step) / total_steps
            lr = learning_rate * (final_lr_fraction + (1 - final_lr_fraction) * 0.5 * (1 + np.cos(np.pi * progress)))
            for group in optimizer.param_groups:
                group["lr"] = lr
            idx = perm[start:start + batch_size]
            dist = policy.get_distribution(obs_t[idx])
            log_prob = dist.log_prob(act_t[idx])
            loss = -log_prob.mean() if w_t is None else -(w_t[idx] * log_prob).sum() / w_t[idx].sum()
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optimizer.step()
            total += loss.item() * len(idx)
            count += len(idx)
        losses.append(total / count)
        if on_epoch is not None:
            on_epoch(epoch, losses[-1])
    policy.set_training_mode(False)
    return losses


def action_error(model, obs: np.ndarray, act: np.ndarray) -> float:
    """Mean squared error of the model's deterministic actions (clipped to [-1, 1]) to ``act``."""
    pred, _ = model.predict(obs, deterministic=True)
    return float(np.mean((np.clip(pred, -1, 1) - act) ** 2))


def _check_imitable(config: CascadeFormationConfig) -> None:
    if not config.observe_plan:
        warnings.warn("the cascade expert acts on its plan (P.O.P's, platoon roles), which these observations "
                      "leave out, so no policy of them can match it: pass observe_plan=True (--observe-plan)",
                      stacklevel=3)


def _new_model(config, view, seed, net_arch, init: str | None, encoder: str = "mlp", encoder_width: int = 64):
    venv = make_vec_env(config, view, 1)
    if init is not None:
        found = model_record(init)
        if found is not None:
            check_model_config(found[0], config, f"the model to start from ({found[1]})")
        return load_model(init, venv)
    return make_model(venv, seed, list(net_arch), encoder=encoder, encoder_width=encoder_width, config=config)


def train_bc(config: CascadeFormationConfig | None, out: str | Path, episodes: int | None = None, seed: int = 0,
             init: str | None = None, eval_episodes: int = 50, settings: BCSettings | None = None,
             dataset: str | None = None, root: str | Path | None = None, tasks: TaskSet | None = None,
             **overrides: Any) -> dict:
    """Behaviour cloning on expert episodes; saves ``out/model.zip``, ``out/curve.csv`` and ``out/training.json``.

    The episodes are collected live (:func:`collect_expert`: ``episodes`` fleets
    seeded ``seed + i``, DART noise ``action_noise_std``), or read from the Minari
    dataset ``dataset`` (under ``root``, see :func:`dataset_root`) that
    :func:`write_expert_dataset` wrote: then ``config`` is the dataset's
    (``None`` takes it; another is refused, naming the fields that differ) and the
    settings' ``episodes`` and ``action_noise_std`` say what the dataset holds. The
    same episodes give the same samples in the same order either way, so the same
    model. ``settings`` (default: ``hyperparameters.json``'s) with ``overrides``,
    any field of :class:`~training.models.BCSettings`; an unknown name or a value
    out of range raises ``ValueError`` naming it.

    ``tasks`` (a :class:`~training.tasks.TaskSet`) trains one policy on all its
    cells, ``config`` their base: the settings' ``episodes`` (and
    ``eval_episodes``) are spread over the cells (:func:`collect_expert`), and
    the record holds the set. Not with a dataset (one config's episodes).
    """
    hp = (settings or BCSettings.defaults()).replace(**overrides)
    if dataset is not None and tasks is not None:
        raise ValueError(f"dataset={dataset!r} and tasks={tasks.name!r}: a dataset holds one config's episodes; "
                         "give one of them")
    if dataset is not None:
        if episodes is not None:
            raise ValueError(f"episodes={episodes!r} and dataset={dataset!r}: the dataset holds its own episodes; "
                             "give one of them")
        obs, act, data_config, meta = load_dataset_samples(dataset, hp.view, root)
        if config is not None and config != data_config:
            raise ValueError(f"dataset {dataset!r} was recorded with another config: "
                             f"{_config_difference(data_config, config)}; train on the dataset's (config=None)")
        config = data_config
        hp = hp.replace(episodes=int(meta["episodes"]), action_noise_std=float(meta.get("action_noise_std", 0.0)))
        data = {"dataset": dataset, "root": str(dataset_root(root)), "policy": meta.get("policy"),
                "seed": meta.get("seed")}
    else:
        if config is None:
            raise ValueError("config is needed to collect live expert episodes (or give a dataset)")
        hp = hp if episodes is None else hp.replace(episodes=episodes)
        data = {"seed": seed}
    _check_imitable(config)
    configs = [config] if tasks is None else configs_for(tasks, config, hp.view)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if dataset is None:
        obs, act = collect_expert(config, hp.view, hp.episodes, seed, action_noise_std=hp.action_noise_std,
                                  tasks=tasks)
    model = _new_model(configs[0], hp.view, seed, hp.net_arch, init, hp.encoder, hp.encoder_width)
    curve = []
    bc_fit(model, obs, act, hp.epochs, hp.batch_size, hp.learning_rate, seed,
           weights=_sample_weights(config, obs, hp.near_contact_weight),
           final_lr_fraction=hp.final_lr_fraction,
           on_epoch=lambda e, loss: curve.append({"epoch": e + 1, "nll": loss,
                                                  "wall_s": time.perf_counter() - t0}))
    record = training_record("bc", config, hp, tasks=tasks, seed=seed, init=None if init is None else str(init),
                             data=data)
    attach_training_record(model, record)
    save_run(out, model, record, curve)  # the model, its record and its curve: whole or not at all
    episodes_run = hp.episodes if tasks is None else sum(split_count(hp.episodes, len(tasks)))
    result = {"samples": len(obs), "episodes": episodes_run, "train_wall_s": time.perf_counter() - t0,
              "model": str(out / "model.zip"), "curve": curve}
    if dataset is not None:
        result["dataset"] = dataset
    if tasks is not None:
        result["tasks"] = tasks.name
    if eval_episodes:
        result["evaluation"] = _validate(model, config, tasks, eval_episodes, 10_000 + seed)
    return result


def _config_difference(a: CascadeFormationConfig, b: CascadeFormationConfig) -> str:
    left, right = config_to_dict(a), config_to_dict(b)
    return ", ".join(f"{k}={left[k]!r} there, {right[k]!r} here" for k in left if left[k] != right[k])


# -- expert datasets in Minari's format ------------------------------------------------------------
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
    """Write ``episodes`` episodes of ``policy`` on ``CascadeFormation-v0`` as the Minari dataset ``name``.

    Episode ``i`` starts from ``reset(seed=seed + i)`` (as the evaluation's and
    :func:`collect_expert`'s episode ``i``), and is recorded whole by Minari's
    ``DataCollector``: observations, the policy's actions (float32, in the action
    space), rewards, terminations, truncations and every info. The dataset goes
    to ``root/name`` (``root``: :func:`dataset_root`); its metadata holds, under
    ``"cascade_formation"``, the config (as :func:`~training.models.config_to_dict`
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
    :func:`collect_expert` orders its own (step by step, episodes in order within
    a step, followers in order within an episode for the shared view), the
    dataset's config and its ``"cascade_formation"`` metadata.
    """
    from .models import VIEWS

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


def train_dagger(config: CascadeFormationConfig, out: str | Path, iterations: int | None = None, seed: int = 0,
                 init: str | None = None, eval_episodes: int = 50, settings: DAggerSettings | None = None,
                 tasks: TaskSet | None = None, design: str = "pure", residual_scale: float = 1.0,
                 **overrides: Any) -> dict:
    """DAgger: ``iterations`` rounds of (drive with expert or learner, label with the expert, refit).

    ``settings`` (default: ``hyperparameters.json``'s) with ``overrides``, any
    field of :class:`~training.models.DAggerSettings`; ``iterations`` overrides
    its own. The models and ``out/training.json`` carry ``config`` and the settings.

    With ``eval_episodes`` every iterate is scored on validation episodes (seeds
    ``10000 + seed + i``, apart from any test seeds) and ``out/model.zip`` is the
    best of them (highest success, then lowest collision rate), as DAgger's
    guarantee is for the best policy of the sequence, not the last; the last is
    ``out/last.zip``. Without it ``model.zip`` is the last iterate.

    ``tasks`` (a :class:`~training.tasks.TaskSet`) trains one policy on all its
    cells, ``config`` their base: each iteration drives one task mixture of
    ``episodes_per_iteration`` fleets spread over the cells
    (:func:`~training.tasks.split_count`), each cell's sub-batch labelled by its
    own expert and kept for one episode of its own length; the validation's
    ``eval_episodes`` are spread over the cells too, and the record holds the set.

    ``action_noise_std`` (a setting; DART) drives the expert's fleets with its action
    plus Gaussian noise of that standard deviation (normalized units), clipped, while
    the labels stay its clean actions: the data then covers how the expert recovers
    from the small errors a learner makes near its slot, beside the learner's own
    states that DAgger's relabelling covers.

    ``design="residual"`` (:mod:`training.residual`) learns a correction to the VR
    law, bounded by ``residual_scale``, from a model whose correction starts at
    exactly zero: the labels are the corrections that give the expert's actions,
    and the learner's fleets drive with the VR law plus its correction. The record
    holds ``design`` and ``residual_scale``.
    """
    from .residual import (
        DESIGN_KEY,
        DESIGNS,
        SCALE_KEY,
        VRBase,
        apply_correction,
        check_residual_scale,
        residual_labels,
        zero_correction,
    )

    if design not in DESIGNS:
        raise ValueError(f"design must be one of {list(DESIGNS)}, got {design!r}")
    residual = design == "residual"
    scale = check_residual_scale(residual_scale) if residual else None
    _check_imitable(config)
    hp = (settings or DAggerSettings.defaults()).replace(**overrides)
    if iterations is not None:
        hp = hp.replace(iterations=iterations)
    iterations = hp.iterations
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    view, fleets = hp.view, hp.episodes_per_iteration
    configs = [config] if tasks is None else configs_for(tasks, config, view)
    model = _new_model(configs[0], view, seed, hp.net_arch, init, hp.encoder, hp.encoder_width)
    if residual and init is None:
        zero_correction(model)
    record = training_record("dagger", config, hp, tasks=tasks, seed=seed, init=None if init is None else str(init),
                             **({DESIGN_KEY: design, SCALE_KEY: scale} if residual else {}))
    attach_training_record(model, record)
    rng = np.random.default_rng(seed)
    data_obs: list[np.ndarray] = []
    data_act: list[np.ndarray] = []
    curve = []
    best: tuple[float, float] | None = None
    selected = iterations
    t0 = time.perf_counter()
    # Through collisions, the learner's fleets go on and the expert labels how to get out:
    # ending them there would leave a few steps of data from exactly where it fails.
    data_config = config.replace(terminate_on_collision=False) if hp.collect_through_collisions else config
    for it in range(iterations):
        beta = hp.beta_decay ** it if init is None else 0.0
        venv, slot_steps, slots = _batched_view(data_config, view, fleets, tasks)
        venv.seed(seed + 1000 * it)
        obs = venv.reset()
        expert = _Experts(venv)
        vr = VRBase(venv) if residual else None
        expert_drives = np.repeat(rng.random(len(slots)) < beta, slots)[:, None]
        noise_rng = np.random.default_rng([seed, it, 0xDA27])
        for t in range(int(slot_steps.max())):
            labels = expert.actions()  # asked every step: its phase follows the visited states
            learner, _ = model.predict(obs, deterministic=True)
            live = slot_steps > t  # the slots still in their cell's first episode
            data_obs.append(_live_rows(obs, live))
            if residual:
                base = vr.actions()
                data_act.append(_live_rows(residual_labels(labels, base, scale), live))
                learner = apply_correction(base, learner, scale)
            else:
                data_act.append(_live_rows(labels, live))
                learner = np.clip(learner, -1, 1)
            driving = labels
            if hp.action_noise_std > 0.0:  # DART: the expert's fleets drive noisily, its labels stay clean
                driving = np.clip(labels + noise_rng.normal(0.0, hp.action_noise_std, labels.shape), -1, 1)
            obs, _, _, _ = venv.step(np.where(expert_drives, driving, learner))
        obs_all, act_all = np.concatenate(data_obs), np.concatenate(data_act)
        # A learning rate decaying across iterations (lr_decay < 1) settles the iterates down.
        learning_rate = hp.learning_rate * hp.lr_decay ** it
        losses = bc_fit(model, obs_all, act_all, hp.epochs_per_iteration, hp.batch_size, learning_rate,
                        seed + it, weights=_sample_weights(config, obs_all, hp.near_contact_weight),
                        final_lr_fraction=hp.final_lr_fraction)
        summary = _validate(model, config, tasks, eval_episodes, 10_000 + seed) if eval_episodes else {}
        curve.append({"iteration": it + 1, "beta": beta, "samples": len(obs_all), "nll": losses[-1],
                      "success_rate": summary.get("success_rate"), "collision_rate": summary.get("collision_rate"),
                      "wall_s": time.perf_counter() - t0})
        score = (summary["success_rate"], -summary["collision_rate"]) if summary else None
        improved = score is None or best is None or score > best
        if improved:
            best, selected = score, it + 1
        # The iteration's outputs as one set (cascade_env.io.AtomicSet): the last iterate, the best so far
        # where this one is, the curve and the record, whole or not at all, never a new model beside an
        # earlier run's record or curve.
        with atomic_files() as files:
            model.save(files.path(out / "last.zip"))
            if improved:
                model.save(files.path(out / "model.zip"))
            files.write_json(out / RECORD_NAME, json.loads(json.dumps(record)))
            files.write_csv(out / "curve.csv", curve)
    result = {"iterations": iterations, "samples": int(sum(len(o) for o in data_obs)), "curve": curve,
              "train_wall_s": time.perf_counter() - t0, "model": str(out / "model.zip"),
              "last_model": str(out / "last.zip"), "selected_iteration": selected,
              "evaluation": curve[selected - 1] if curve else None}
    if tasks is not None:
        result["tasks"] = tasks.name
    return result
