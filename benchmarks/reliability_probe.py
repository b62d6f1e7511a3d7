"""Reliability probe: bad and edge inputs on every surface a user touches, each one classified.

    .venv/bin/python benchmarks/reliability_probe.py [--surface config options ...] [--no-cli]
        [--timeout 10] [--json FILE]

Surfaces: ``config`` (every field of CascadeFormationConfig: wrong types, NaN,
inf, huge, negative, bool for int, complex, numpy scalars, ...), ``options``
(reset options of the gym, PettingZoo and vector envs), ``actions`` (wrong
shapes and dtypes, NaN, None, object arrays, ... in every env API), ``seeds``,
``render`` (render modes, rendering and stepping before reset) and ``cli``
(the ``cascade-formation`` command, in a subprocess per case, cheap commands only:
bad arguments, bad model files, unclear messages) and ``outputs`` (what the
command leaves behind when an output cannot be written or the command is
interrupted: devices and symlinks as targets, recordings past a file size
limit or on a full disk (a small tmpfs where one can be mounted), a second
Ctrl-C while recording, SIGINT right after a model is saved or a dataset's
folder is made, datasets on a full disk, and whether a bug inside a command
is shown as one).

Each case ends in one of:

* ``ok``: accepted and correct (observations finite and inside their spaces,
  rewards and info figures finite, no numpy overflow warnings; for the CLI,
  exit status 0; for an output case, the outputs as they should be);
* ``clear``: refused with ValueError / TypeError / ResetNeeded (RuntimeError)
  whose message names the parameter (for the CLI: exit status 2, one line on
  stderr naming the flag and, for a file, the file; for an output case: the
  failure's exit status (1, or 130 for SIGINT), one line saying what failed,
  and the previous outputs as they were, nothing half-written left);
* ``unclear``: refused, but the message does not name the parameter (or a
  valid input refused, or a CLI traceback / several lines / another status);
* ``silent``: accepted, though invalid or with a wrong result (NaN, inf,
  outside the spaces, numpy overflow warnings; for an output case, exit status
  0 for a failure, a previous output replaced or mixed, a leftover that blocks
  or litters);
* ``crash``: any other exception (IndexError, AttributeError, MemoryError,
  numpy's errors, ...) or the process dying;
* ``hang``: past the time limit.

Cases run one at a time in a worker process (address space capped, so a huge
allocation fails instead of swapping); a hang or a crash kills the worker and a
fresh one takes the next case. Prints the tally per surface and overall, then
every case that is neither ``ok`` nor ``clear``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
import zipfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CATEGORIES = ("ok", "clear", "unclear", "silent", "crash", "hang")
SURFACES = ("config", "options", "actions", "seeds", "render", "cli", "outputs")
ADDRESS_SPACE_BYTES = 6 * 2**30


class Wrong(Exception):
    """An accepted input whose result is wrong (non-finite, outside its space, numpy overflow)."""


@dataclass
class Case:
    """One input: what to run, the name its refusal must give, and whether it should be accepted.

    ``expect``: ``"accept"`` (valid input), ``"refuse"`` (invalid) or ``"either"``
    (an edge: accepted with a correct result, or refused naming ``names``).
    """

    surface: str
    label: str
    names: tuple[str, ...]
    expect: str
    run: Callable[[], Any] | None = None  # in-process cases
    argv: Sequence[str] | None = None  # CLI cases
    timeout_s: float | None = None
    direct: Callable[[Path], tuple[str, str]] | None = None  # output cases: run by the driver, classify themselves


# -- checking accepted results ---------------------------------------------------------------
def _check_box(space, value, what: str) -> None:
    arr = np.asarray(value)
    if arr.shape != space.shape:
        raise Wrong(f"{what} has shape {arr.shape}, its space {space.shape}")
    if arr.dtype.kind not in "fiu" or not np.all(np.isfinite(arr)):
        raise Wrong(f"{what} not finite: {arr.ravel()[:4]}...")
    if not space.contains(arr.astype(space.dtype)):
        raise Wrong(f"{what} outside its space [{space.low.min()}, {space.high.max()}]")


def _check_finite(value: Any, what: str) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{what}[{k!r}]")
        return
    if value is None or isinstance(value, (str, bool, np.bool_)):
        return
    arr = np.asarray(value)
    if arr.dtype.kind in "fiuc" and not np.all(np.isfinite(arr)):
        raise Wrong(f"{what} not finite: {arr.ravel()[:4]}")


def _rng() -> np.random.Generator:
    return np.random.default_rng(12345)


RANDOM = object()  # the drivers' default action: uniform random (None is a case of its own)


def drive_gym(config: Any = None, *, seed: Any = 0, options: Any = None, action: Any = RANDOM, steps: int = 4,
              render_mode: str | None = None, kwargs: dict | None = None) -> None:
    """The centralized gym env of ``config`` (or ``kwargs``): reset, ``steps`` steps, every output checked."""
    from cascade_env.gym_env import CascadeFormationEnv

    env = CascadeFormationEnv(config=config, render_mode=render_mode, **(kwargs or {}))
    obs, info = env.reset(seed=seed, options=options)
    _check_box(env.observation_space, obs, "observation")
    _check_finite(info, "info")
    rng = _rng()
    for _ in range(steps):
        act = rng.uniform(-1, 1, env.action_space.shape) if action is RANDOM else action
        obs, reward, terminated, truncated, info = env.step(act)
        _check_box(env.observation_space, obs, "observation")
        _check_finite(reward, "reward")
        _check_finite(info, "info")
        _check_box(env.state_space if hasattr(env, "state_space") else _state_space(env), env.state(), "state")
        if render_mode == "rgb_array":
            frame = env.render()
            if frame.shape != (env.config.render_size_px,) * 2 + (3,) or frame.dtype != np.uint8:
                raise Wrong(f"frame of shape {frame.shape} {frame.dtype}")
        if terminated or truncated:
            break
    env.close()


def _state_space(env):
    from gymnasium import spaces

    from cascade_env.core.task import OBS_CLIP

    return spaces.Box(-OBS_CLIP, OBS_CLIP, (env.task.state_dim,), np.float32)


def drive_parallel(*, seed: Any = 0, options: Any = None, actions: Any = None, steps: int = 3,
                   kwargs: dict | None = None) -> None:
    from cascade_env import cascade_formation_v1

    env = cascade_formation_v1.parallel_env(**(kwargs or {}))
    obs, infos = env.reset(seed=seed, options=options)
    for a in env.agents:
        _check_box(env.observation_space(a), obs[a], f"observation of {a}")
    rng = _rng()
    for _ in range(steps):
        act = {a: rng.uniform(-1, 1, 2) for a in env.agents} if actions is None else actions(env)
        obs, rewards, terms, truncs, infos = env.step(act)
        for a in obs:
            _check_box(env.observation_space(a), obs[a], f"observation of {a}")
            _check_finite(rewards[a], f"reward of {a}")
        _check_finite(infos, "infos")
        if not env.agents:
            break


def drive_vector(*, num_envs: int = 3, seed: Any = 0, options: Any = None, action: Any = RANDOM, steps: int = 3,
                 kwargs: dict | None = None) -> None:
    from cascade_env.vector import CascadeFormationVectorEnv

    env = CascadeFormationVectorEnv(num_envs, **(kwargs or {}))
    obs, infos = env.reset(seed=seed, options=options)
    _check_box(env.observation_space, obs, "observations")
    rng = _rng()
    for _ in range(steps):
        act = rng.uniform(-1, 1, env.action_space.shape) if action is RANDOM else action
        obs, reward, terminated, truncated, infos = env.step(act)
        _check_box(env.observation_space, obs, "observations")
        _check_finite(reward, "rewards")
        _check_finite(infos, "infos")


def drive_sb3(view: str = "central", *, seed: Any = 0, action: Any = RANDOM, steps: int = 3) -> None:
    from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv

    env = (FormationVecEnv if view == "central" else FollowerVecEnv)(2)
    env.seed(seed)
    obs = env.reset()
    rng = _rng()
    for _ in range(steps):
        act = rng.uniform(-1, 1, (env.num_envs,) + env.action_space.shape) if action is RANDOM else action
        obs, reward, done, infos = env.step(act)
        _check_box(_batched(env.observation_space, env.num_envs), obs, "observations")
        _check_finite(reward, "rewards")


def _batched(space, n: int):
    from gymnasium.vector.utils import batch_space

    return batch_space(space, n)


# -- the cases ---------------------------------------------------------------------------
def _config_case(field: str, value: Any, expect: str, label: str | None = None, timeout_s: float | None = None,
                 extra: dict | None = None) -> Case:
    def run() -> None:
        from cascade_env.core.config import CascadeFormationConfig

        config = CascadeFormationConfig(**{field: value}, **(extra or {}))
        drive_gym(config)

    return Case("config", label or f"{field}={value!r}", (field,), expect, run, timeout_s=timeout_s)


# Positive float fields with a valid value and, where one exists, a bound.
POSITIVE_FLOATS = {
    "slot_spacing_m": 1.0, "leader_speed_m_s": 0.4, "dt_s": 0.05, "body_radius_m": 0.1, "clearance_radius_m": 0.3,
    "v_max_m_s": 1.0, "omega_max_rad_s": 2.0, "formation_tolerance_m": 0.05, "formation_tolerance_rad": 0.1,
    "obs_distance_scale_m": 5.0, "obs_fine_scale_m": 0.25, "reward_proximity_scale_m": 0.2,
    "reward_proximity_scale_rad": 0.2, "render_px_per_m": 40.0, "spawn_separation_m": 0.7,
}
REWARD_WEIGHTS = ("reward_progress", "reward_proximity", "reward_formation_per_m", "reward_heading_per_rad",
                  "reward_clearance", "reward_collision", "reward_effort", "reward_smoothness", "reward_in_formation")
BOOL_FIELDS = ("observe_plan", "observe_last_action", "terminate_on_collision", "team_reward")


def config_cases() -> list[Case]:
    cases = []
    for field, good in POSITIVE_FLOATS.items():
        for value in (0.0, -1.0, -good, math.nan, math.inf, -math.inf, "1.0", True, False, 1 + 0j, [good],
                      np.array([good, good])):
            cases.append(_config_case(field, value, "refuse"))
        if field != "spawn_separation_m":
            cases.append(_config_case(field, None, "refuse"))
        cases.append(_config_case(field, np.float32(good), "accept", f"{field}=np.float32({good})"))
        cases.append(_config_case(field, np.float64(good), "accept", f"{field}=np.float64({good})"))
        for value in (1e300, 1e-300, 1e160):
            cases.append(_config_case(field, value, "either"))
    for field in REWARD_WEIGHTS:
        for value in (-1.0, math.nan, math.inf, "1", True, None, 2j):
            cases.append(_config_case(field, value, "refuse"))
        cases.append(_config_case(field, 0.0, "accept"))
        cases.append(_config_case(field, np.float32(0.5), "accept", f"{field}=np.float32(0.5)"))
        cases.append(_config_case(field, 1e308, "either"))
    for field, good, bad_low in (("n_followers", 3, 0), ("n_neighbours", 2, -1), ("render_size_px", 64, 8),
                                 ("max_steps", 50, 0)):
        for value in (bad_low, -1, 2.5, float(good), True, str(good), math.nan, np.float64(good), 1 + 0j):
            cases.append(_config_case(field, value, "refuse"))
        if field != "max_steps":
            cases.append(_config_case(field, None, "refuse"))
        cases.append(_config_case(field, np.int64(good), "accept", f"{field}=np.int64({good})"))
        cases.append(_config_case(field, np.int32(good), "accept", f"{field}=np.int32({good})"))
    cases += [
        _config_case("max_steps", None, "accept"),
        _config_case("max_steps", 10**6, "either", timeout_s=20),
        _config_case("max_steps", 10**7, "either", timeout_s=20),
        _config_case("max_steps", 10**12, "either", timeout_s=20),
        _config_case("n_followers", 4096, "either", timeout_s=20,
                     extra={"formation": "line", "spawn_x_range_m": (-400.0, 0.0), "spawn_y_range_m": (-200.0, 200.0)}),
        _config_case("n_followers", 10**9, "refuse"),
        _config_case("n_neighbours", 64, "accept"),
        _config_case("n_neighbours", 10**6, "refuse"),
        _config_case("render_size_px", 10**6, "refuse"),
    ]
    for field in BOOL_FIELDS:
        for value in (1, 0, "True", None, 1.0, np.int64(1)):
            cases.append(_config_case(field, value, "refuse"))
        cases.append(_config_case(field, np.bool_(True), "accept", f"{field}=np.bool_(True)"))
        cases.append(_config_case(field, False, "accept"))
    four = [[-1.0, 1.0], [-1.0, -1.0], [-2.0, 1.0], [-2.0, -1.0]]
    for value, expect in (("blob", "refuse"), ("", "refuse"), (3, "refuse"), (None, "refuse"),
                          ([[0, 1], [2]], "refuse"), ([["a", "b"]] * 4, "refuse"), ({"a": 1}, "refuse"),
                          (four[:3], "refuse"), ([[math.nan, 0.0]] + four[1:], "refuse"), ([[0.0, 0.0]] * 4, "refuse"),
                          ([[1e200, 0.0]] + four[1:], "either"), ([[-1e160, 0.0]] + four[1:], "either"),
                          (np.array(four)[None], "refuse"), ([[1 + 1j, 0]] + four[1:], "refuse"),
                          ([[True, False]] + four[1:], "refuse"), ("wedge", "accept"), (four, "accept"),
                          (np.array(four), "accept"), (tuple(map(tuple, four)), "accept"),
                          (np.array(four, dtype=np.float32), "accept")):
        cases.append(_config_case("formation", value, expect, f"formation={_short(value)}"))
    for value in ("spiral", "", ["straight"], None, 3, "STRAIGHT"):
        cases.append(_config_case("trajectory", value, "refuse"))
    for value in ("circle", "figure_eight", "lane_change"):
        cases.append(_config_case("trajectory", value, "accept"))
    for value in ("random", None, 1, ["index"]):
        cases.append(_config_case("slot_assignment", value, "refuse"))
    cases.append(_config_case("slot_assignment", "index", "accept"))
    for value in ("float16", "int32", None, 64, np.float16, "f8x", complex):
        cases.append(_config_case("dtype", value, "refuse", f"dtype={_short(value)}"))
    for value in (np.float32, "float32", np.dtype("float64")):
        cases.append(_config_case("dtype", value, "accept", f"dtype={_short(value)}"))
    for field in ("spawn_x_range_m", "spawn_y_range_m"):
        for value in ((1.0, 0.0), (0.0, 0.0), (math.nan, 1.0), (0.0, math.inf), (True, 2), "ab", (1.0, 2.0, 3.0),
                      None, 5.0, (1 + 0j, 2.0), ("-8", "0"), (-1e300, 0.0)):
            cases.append(_config_case(field, value, "refuse" if value != (-1e300, 0.0) else "either",
                                      f"{field}={_short(value)}"))
        lo, hi = (-8, 0) if field == "spawn_x_range_m" else (-4, 4)
        for value in ((np.float32(lo), np.float32(hi)), (np.int64(lo), hi), [float(lo), float(hi)]):
            cases.append(_config_case(field, value, "accept", f"{field}={_short(value)}"))

    def unknown() -> None:
        drive_gym(kwargs={"colour": "red"})

    def unknown_parallel() -> None:
        drive_parallel(kwargs={"n_folowers": 3})

    def bad_config_object() -> None:
        drive_gym(config={"n_followers": 3})

    cases += [Case("config", "unknown field colour='red'", ("colour",), "refuse", unknown),
              Case("config", "misspelt field n_folowers=3 (parallel env)", ("n_folowers",), "refuse", unknown_parallel),
              Case("config", "config={'n_followers': 3} (a dict)", ("config",), "refuse", bad_config_object)]
    return cases


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def options_cases() -> list[Case]:
    n = 4
    good = [[-2.0, 1.0, 0.0], [-2.0, -1.0, 0.0], [-4.0, 1.0, 0.0], [-4.0, -1.0, 0.0]]
    bad_options = [
        ("options=[1, 2]", [1, 2], ("options",), "refuse"),
        ("options='initial_poses'", "initial_poses", ("options",), "refuse"),
        ("options=3", 3, ("options",), "refuse"),
        ("options=None", None, ("options",), "accept"),
        ("options={}", {}, ("options",), "accept"),
        ("unknown key (warns)", {"colour": 1}, ("options",), "accept"),
        ("initial_poses valid", {"initial_poses": good}, ("initial_poses",), "accept"),
        ("initial_poses np.float32", {"initial_poses": np.array(good, np.float32)}, ("initial_poses",), "accept"),
        ("initial_poses None", {"initial_poses": None}, ("initial_poses",), "accept"),
        ("initial_poses ragged", {"initial_poses": [[0, 0, 0], [1, 2]]}, ("initial_poses",), "refuse"),
        ("initial_poses (3, 3)", {"initial_poses": good[:3]}, ("initial_poses",), "refuse"),
        ("initial_poses (4, 2)", {"initial_poses": [p[:2] for p in good]}, ("initial_poses",), "refuse"),
        ("initial_poses NaN", {"initial_poses": [[math.nan, 0, 0]] + good[1:]}, ("initial_poses",), "refuse"),
        ("initial_poses inf", {"initial_poses": [[-math.inf, 0, 0]] + good[1:]}, ("initial_poses",), "refuse"),
        ("initial_poses strings", {"initial_poses": [["a", "b", "c"]] * n}, ("initial_poses",), "refuse"),
        ("initial_poses None inside", {"initial_poses": [[None, 0, 0]] + good[1:]}, ("initial_poses",), "refuse"),
        ("initial_poses complex", {"initial_poses": np.array(good) + 1j}, ("initial_poses",), "refuse"),
        ("initial_poses bool", {"initial_poses": np.ones((n, 3), bool)}, ("initial_poses",), "refuse"),
        ("initial_poses overlapping", {"initial_poses": [[-2.0, 0.0, 0.0]] * n}, ("initial_poses",), "refuse"),
        ("initial_poses on the leader", {"initial_poses": [[0.0, 0.0, 0.0]] + good[1:]}, ("initial_poses",),
         "refuse"),
        ("initial_poses 1e300 away", {"initial_poses": [[-1e300, 0, 0]] + good[1:]}, ("initial_poses",), "either"),
        ("initial_poses heading 1e300", {"initial_poses": [[-2.0, 1.0, 1e300]] + good[1:]}, ("initial_poses",),
         "either"),
        ("initial_poses a string", {"initial_poses": "poses"}, ("initial_poses",), "refuse"),
        ("initial_poses a dict", {"initial_poses": {"a": 1}}, ("initial_poses",), "refuse"),
    ]
    cases = []
    for label, options, names, expect in bad_options:
        cases.append(Case("options", f"gym: {label}", names, expect,
                          lambda options=options: drive_gym(options=options)))
        cases.append(Case("options", f"parallel: {label}", names, expect,
                          lambda options=options: drive_parallel(options=options)))
        if isinstance(options, dict) and options.get("initial_poses") is not None:
            poses = options["initial_poses"]
            batched = options if isinstance(poses, (str, dict)) else {"initial_poses": [poses] * 3}
        else:
            batched = options
        cases.append(Case("options", f"vector: {label}", names, expect,
                          lambda options=batched: drive_vector(options=options)))
    mask_cases = [
        ("reset_mask int indices [0, 2]", np.array([0, 2]), "refuse"),
        ("reset_mask 0/1 ints", np.array([1, 0, 1]), "refuse"),
        ("reset_mask too short", np.array([True, False]), "refuse"),
        ("reset_mask too long", np.array([True, False, True, True]), "refuse"),
        ("reset_mask 2-D", np.ones((3, 1), bool), "refuse"),
        ("reset_mask a string", "all", "refuse"),
        ("reset_mask an int", 1, "refuse"),
        ("reset_mask floats", np.array([1.0, 0.0, 1.0]), "refuse"),
        ("reset_mask bool array", np.array([True, False, True]), "accept"),
        ("reset_mask list of bools", [True, True, False], "accept"),
        ("reset_mask None", None, "accept"),
    ]
    for label, mask, expect in mask_cases:
        def run(mask=mask) -> None:
            from cascade_env.vector import CascadeFormationVectorEnv

            env = CascadeFormationVectorEnv(3)
            env.reset(seed=0)
            env.step(np.zeros((3, 8)))
            before = env.task.fleet.step_count.copy()
            obs, _ = env.reset(options={"reset_mask": mask})
            _check_box(env.observation_space, obs, "observations")
            reset = np.ones(3, bool) if mask is None else np.asarray(mask, bool)
            expected = np.where(reset, 0, before)
            if not np.array_equal(env.task.fleet.step_count, expected):
                raise Wrong(f"step counts {env.task.fleet.step_count.tolist()}, expected {expected.tolist()}")

        cases.append(Case("options", f"vector: {label}", ("reset_mask",), expect, run))

    def mask_with_poses(count: int) -> None:
        from cascade_env.vector import CascadeFormationVectorEnv

        env = CascadeFormationVectorEnv(3)
        env.reset(seed=0)
        obs, _ = env.reset(options={"reset_mask": np.array([True, False, True]), "initial_poses": [good] * count})
        _check_box(env.observation_space, obs, "observations")
        if not np.allclose(env.task.fleet.follower_pose[[0, 2]], good):
            raise Wrong("the masked envs did not start from the poses given")
        obs, reward, *_ = env.step(np.zeros((3, 8)))
        _check_box(env.observation_space, obs, "observations")
        _check_finite(reward, "rewards")

    cases += [Case("options", "vector: reset_mask with poses for the 2 masked envs", ("initial_poses",), "accept",
                   lambda: mask_with_poses(2)),
              Case("options", "vector: reset_mask with poses for 3 envs", ("initial_poses",), "refuse",
                   lambda: mask_with_poses(3))]
    return cases


def _dict_actions(value: Any) -> Callable:
    return lambda env: {a: value for a in env.agents}


def actions_cases() -> list[Case]:
    bad = [
        ("NaN", lambda shape: np.full(shape, math.nan), "refuse"),
        ("inf", lambda shape: np.full(shape, math.inf), "refuse"),
        ("-inf", lambda shape: np.full(shape, -math.inf), "refuse"),
        ("None", lambda shape: None, "refuse"),
        ("object array holding None", lambda shape: np.full(shape, None, dtype=object), "refuse"),
        ("object array of floats", lambda shape: np.full(shape, 0.5, dtype=object), "accept"),
        ("strings '0.5'", lambda shape: np.full(shape, "0.5"), "refuse"),
        ("complex", lambda shape: np.full(shape, 0.5 + 1j), "refuse"),
        ("bools", lambda shape: np.ones(shape, bool), "refuse"),
        ("a dict", lambda shape: {"a": 1}, "refuse"),
        ("ragged lists", lambda shape: [[0.0, 0.1], [0.2]], "refuse"),
        ("too few", lambda shape: np.zeros(shape[:-1] + (shape[-1] - 1,)), "refuse"),
        ("too many", lambda shape: np.zeros(shape[:-1] + (shape[-1] + 1,)), "refuse"),
        ("an extra axis", lambda shape: np.zeros((1,) + shape), "refuse"),
        ("a scalar", lambda shape: 0.5, "refuse"),
        ("empty", lambda shape: np.zeros(0), "refuse"),
        ("float16", lambda shape: np.full(shape, 0.5, np.float16), "accept"),
        ("float32", lambda shape: np.full(shape, 0.5, np.float32), "accept"),
        ("int64", lambda shape: np.ones(shape, np.int64), "accept"),
        ("uint8", lambda shape: np.ones(shape, np.uint8), "accept"),
        ("1e300 (clipped)", lambda shape: np.full(shape, 1e300), "accept"),
        ("-1e38 float32 (clipped)", lambda shape: np.full(shape, -1e38, np.float32), "accept"),
        ("nested lists", lambda shape: np.zeros(shape).tolist(), "accept"),
        ("a tuple", lambda shape: tuple(np.zeros(shape).tolist()), "accept"),
    ]
    cases = []
    for label, make, expect in bad:
        cases.append(Case("actions", f"gym: {label}", ("action",), expect,
                          lambda make=make: drive_gym(action=make((8,)))))
        cases.append(Case("actions", f"vector: {label}", ("actions",), expect,
                          lambda make=make: drive_vector(action=make((3, 8)))))
        cases.append(Case("actions", f"sb3 central: {label}", ("actions",), expect,
                          lambda make=make: drive_sb3("central", action=make((2, 8)))))
        cases.append(Case("actions", f"sb3 shared: {label}", ("actions",), expect,
                          lambda make=make: drive_sb3("shared", action=make((8, 2)))))
        cases.append(Case("actions", f"parallel: {label}", ("action",), expect,
                          lambda make=make: drive_parallel(actions=_dict_actions(make((2,))))))
    cases += [
        Case("actions", "parallel: a list, not a dict", ("actions",), "refuse",
             lambda: drive_parallel(actions=lambda env: [[0.0, 0.0]] * 4)),
        Case("actions", "parallel: an agent missing", ("follower_3",), "refuse",
             lambda: drive_parallel(actions=lambda env: {a: [0.0, 0.0] for a in env.agents[:3]})),
        Case("actions", "parallel: an unknown agent", ("follower_9",), "refuse",
             lambda: drive_parallel(actions=lambda env: {**{a: [0.0, 0.0] for a in env.agents},
                                                         "follower_9": [0, 0]})),
        Case("actions", "parallel: one agent's action NaN", ("follower_2",), "refuse",
             lambda: drive_parallel(actions=lambda env: {a: [math.nan if a == "follower_2" else 0.0, 0.0]
                                                         for a in env.agents})),
        Case("actions", "parallel: one agent's action None", ("follower_1",), "refuse",
             lambda: drive_parallel(actions=lambda env: {a: None if a == "follower_1" else [0.0, 0.0]
                                                         for a in env.agents})),
        Case("actions", "gym: NaN for follower 2 only", ("follower_2",), "refuse",
             lambda: drive_gym(action=np.r_[np.zeros(4), math.nan, 0.0, 0.0, 0.0])),
        Case("actions", "vector: NaN at (1, 5)", ("(1, 5)",), "refuse",
             lambda: drive_vector(action=np.where(np.arange(24).reshape(3, 8) == 13, math.nan, 0.0))),
    ]
    return cases


def seeds_cases() -> list[Case]:
    values = [(-1, "refuse"), (True, "refuse"), (False, "refuse"), (1.5, "refuse"), (2.0, "refuse"), ("3", "refuse"),
              (np.float64(3.0), "refuse"), (np.bool_(True), "refuse"), (1 + 0j, "refuse"), ([1, 2], "refuse"),
              (None, "accept"), (0, "accept"), (np.int64(7), "accept"), (np.uint8(7), "accept"), (2**64, "accept"),
              (-(2**70), "refuse")]
    cases = []
    for value, expect in values:
        cases.append(Case("seeds", f"gym: seed={_short(value)}", ("seed",), expect,
                          lambda value=value: drive_gym(seed=value)))
        cases.append(Case("seeds", f"parallel: seed={_short(value)}", ("seed",), expect,
                          lambda value=value: drive_parallel(seed=value)))
        if not isinstance(value, list):
            cases.append(Case("seeds", f"vector: seed={_short(value)}", ("seed",), expect,
                              lambda value=value: drive_vector(seed=value)))
            cases.append(Case("seeds", f"sb3: seed({_short(value)})", ("seed",), expect,
                              lambda value=value: drive_sb3(seed=value)))
    for label, value, expect in (("[1, -2, 3]", [1, -2, 3], "refuse"), ("[1.5, 2, 3]", [1.5, 2, 3], "refuse"),
                                 ("[1, 2] (2 of 3)", [1, 2], "refuse"), ("[None, 4, None]", [None, 4, None], "accept"),
                                 ("np.array([1, 2, 3])", np.array([1, 2, 3]), "accept"),
                                 ("[True, 1, 2]", [True, 1, 2], "refuse"), ("'123'", "123", "refuse"),
                                 ("{0: 1}", {0: 1}, "refuse")):
        cases.append(Case("seeds", f"vector: seed={label}", ("seed",), expect,
                          lambda value=value: drive_vector(seed=value)))
    return cases


def render_cases() -> list[Case]:
    def gym_mode(mode: Any) -> Callable:
        return lambda: drive_gym(render_mode=mode, steps=2)

    def parallel_render(mode: Any) -> None:
        from cascade_env import cascade_formation_v1

        env = cascade_formation_v1.parallel_env(render_mode=mode)
        env.reset(seed=0)
        frame = env.render()
        if mode == "rgb_array" and (frame is None or frame.shape != (512, 512, 3)):
            raise Wrong(f"frame {None if frame is None else frame.shape}")
        env.close()

    def vector_render(mode: Any) -> None:
        from cascade_env.vector import CascadeFormationVectorEnv

        env = CascadeFormationVectorEnv(2, render_mode=mode)
        env.reset(seed=0)
        frame = env.render()
        if mode == "rgb_array" and (frame is None or frame.shape != (512, 512, 3)):
            raise Wrong(f"frame {None if frame is None else frame.shape}")

    def before_reset(what: str) -> None:
        from cascade_env import cascade_formation_v1
        from cascade_env.gym_env import CascadeFormationEnv
        from cascade_env.sb3 import FollowerVecEnv, FormationVecEnv
        from cascade_env.vector import CascadeFormationVectorEnv

        if what == "gym step":
            CascadeFormationEnv().step(np.zeros(8))
        elif what == "gym render":
            CascadeFormationEnv(render_mode="rgb_array").render()
        elif what == "vector step":
            CascadeFormationVectorEnv(2).step(np.zeros((2, 8)))
        elif what == "vector render":
            CascadeFormationVectorEnv(2, render_mode="rgb_array").render()
        elif what == "sb3 central step":
            FormationVecEnv(2).step(np.zeros((2, 8)))
        elif what == "sb3 shared step":
            FollowerVecEnv(2).step(np.zeros((8, 2)))
        elif what == "parallel step":
            env = cascade_formation_v1.parallel_env()
            env.step({a: [0.0, 0.0] for a in env.possible_agents})
        elif what == "parallel render":
            cascade_formation_v1.parallel_env(render_mode="rgb_array").render()
        elif what == "gym.make step":
            import gymnasium as gym

            import cascade_env

            gym.make(cascade_env.ENV_ID).step(np.zeros(8))
        elif what in ("gym.make step after the episode", "gym step after the episode"):
            import gymnasium as gym

            import cascade_env

            env = (gym.make(cascade_env.ENV_ID, max_steps=2) if what.startswith("gym.make")
                   else CascadeFormationEnv(max_steps=2))
            env.reset(seed=0)
            env.step(np.zeros(8))
            env.step(np.zeros(8))
            before = env.unwrapped.task.fleet.step_count.copy()
            try:
                env.step(np.zeros(8))
            finally:
                if not np.array_equal(env.unwrapped.task.fleet.step_count, before):
                    raise Wrong("a step after the episode's end advanced time")
        elif what == "parallel step after the episode":
            env = cascade_formation_v1.parallel_env(max_cycles=2)
            env.reset(seed=0)
            for _ in range(2):
                env.step({a: [0.0, 0.0] for a in env.agents})
            env.step({a: [0.0, 0.0] for a in env.possible_agents})

    cases = []
    for mode, expect in (("rgb_array", "accept"), ("human", "accept"), (None, "accept"), ("rgb", "refuse"),
                         ("ansi", "refuse"), (3, "refuse"), ("RGB_ARRAY", "refuse"), (["rgb_array"], "refuse")):
        cases.append(Case("render", f"gym render_mode={mode!r}", ("render_mode",), expect, gym_mode(mode)))
        cases.append(Case("render", f"parallel render_mode={mode!r}", ("render_mode",), expect,
                          lambda mode=mode: parallel_render(mode)))
    for mode, expect in (("rgb_array", "accept"), (None, "accept"), ("human", "refuse"), ("rgb", "refuse")):
        cases.append(Case("render", f"vector render_mode={mode!r}", ("render_mode",), expect,
                          lambda mode=mode: vector_render(mode)))
    for what in ("gym step", "gym render", "vector step", "vector render", "sb3 central step", "sb3 shared step",
                 "parallel step", "parallel render", "gym.make step"):
        cases.append(Case("render", f"{what} before reset", ("reset",), "refuse", lambda what=what: before_reset(what)))
    for what in ("gym.make step after the episode", "gym step after the episode", "parallel step after the episode"):
        cases.append(Case("render", what, ("reset",), "refuse", lambda what=what: before_reset(what)))
    for size, expect in ((16, "accept"), (15, "refuse"), (4096, "either")):
        cases.append(Case("render", f"render_size_px={size} rendered", ("render_size_px",), expect,
                          lambda size=size: drive_gym(render_mode="rgb_array", steps=1,
                                                      kwargs={"render_size_px": size})))
    return cases


def cli_cases(work: Path) -> list[Case]:
    """Cheap commands only: rollouts of a few short episodes, and refusals before any work."""
    blocker = work / "a_file"
    folder = work / "a_folder"
    not_a_model = work / "notes.zip"
    short = ["--episodes", "1", "--max-steps", "5"]
    rows = [
        (["rollout", *short], ("rollout",), "accept"),
        (["rollout", *short, "--json", str(work / "new" / "r.json")], ("--json",), "accept"),
        (["rollout", *short, "--record", str(work / "r.gif")], ("--record",), "accept"),
        (["rollout", *short, "--record", str(work / "r.mp4")], ("--record",), "accept"),
        (["rollout", *short, "--record", str(work / "videos")], ("--record",), "accept"),
        (["rollout", *short, "--policy", "random"], ("--policy",), "accept"),
        (["rollout", *short, "--json", str(blocker / "r.json")], ("--json",), "refuse"),
        (["rollout", *short, "--json", str(work)], ("--json",), "refuse"),
        (["rollout", *short, "--json", "/proc/r.json"], ("--json",), "refuse"),
        (["rollout", *short, "--record", str(work / "out.avi")], ("--record",), "refuse"),
        (["rollout", *short, "--record", str(blocker / "r.mp4")], ("--record",), "refuse"),
        (["rollout", *short, "--record", str(blocker)], ("--record",), "refuse"),
        (["rollout", *short, "--policy", str(folder)], ("--policy",), "refuse"),
        (["rollout", *short, "--policy", str(not_a_model)], ("--policy",), "refuse"),
        (["rollout", *short, "--policy", str(blocker)], ("--policy",), "refuse"),
        (["rollout", *short, "--policy", "no-such-policy"], ("--policy",), "refuse"),
        (["rollout", *short, "--policy", "rllib:" + str(work / "missing")], ("--policy",), "refuse"),
        (["rollout", "--episodes", "0"], ("--episodes",), "refuse"),
        (["rollout", "--episodes", "-2"], ("--episodes",), "refuse"),
        (["rollout", "--episodes", "1.5"], ("--episodes",), "refuse"),
        (["rollout", "--episodes", "many"], ("--episodes",), "refuse"),
        (["rollout", *short, "--seed", "-1"], ("--seed",), "refuse"),
        (["rollout", *short, "--seed", "1e3"], ("--seed",), "refuse"),
        (["rollout", *short, "--seed", "99999999999999999999"], ("--seed",), "accept"),
        (["rollout", *short, "--n-followers", "0"], ("--n-followers",), "refuse"),
        (["rollout", *short, "--n-followers", "5000"], ("--n-followers",), "refuse"),
        (["rollout", *short, "--n-followers", "three"], ("--n-followers",), "refuse"),
        (["rollout", *short, "--n-followers", "2", "--formation", "line"], ("--n-followers",), "accept"),
        (["rollout", *short, "--formation", "blob"], ("--formation",), "refuse"),
        (["rollout", *short, "--formation", ""], ("--formation",), "refuse"),
        (["rollout", *short, "--trajectory", "spiral"], ("--trajectory",), "refuse"),
        (["rollout", *short, "--trajectory", "circle"], ("--trajectory",), "accept"),
        (["rollout", "--episodes", "1", "--max-steps", "0"], ("--max-steps",), "refuse"),
        (["rollout", "--episodes", "1", "--max-steps", "x"], ("--max-steps",), "refuse"),
        (["rollout", *short, "--dtype", "float16"], ("--dtype",), "refuse"),
        (["rollout", *short, "--dtype", "float32"], ("--dtype",), "accept"),
        (["rollout", *short, "--bogus"], ("--bogus",), "refuse"),
        (["evaluate", *short, "--record", str(work / "e.mp4")], ("--record",), "refuse"),
        (["evaluate", *short, "--policy", str(folder)], ("--policy",), "refuse"),
        (["evaluate", *short, "--json", str(blocker / "e.json")], ("--json",), "refuse"),
        (["train", "bc", "--out", str(blocker / "x")], ("--out",), "refuse"),
        (["train", "bc", "--out", str(blocker)], ("--out",), "refuse"),
        (["train", "bc", "--init", str(folder)], ("--init",), "refuse"),
        (["train", "bc", "--init", str(not_a_model)], ("--init",), "refuse"),
        (["train", "bc", "--timesteps", "10"], ("--timesteps",), "refuse"),
        (["train", "ppo", "--episodes", "10"], ("--episodes",), "refuse"),
        (["train", "dqn"], ("algo",), "refuse"),
        (["train", "rllib", "--env-runners", "0"], ("--env-runners",), "refuse"),
        (["train", "rllib", "--learners", "-1"], ("--learners",), "refuse"),
        (["train", "bc", "--view", "both"], ("--view",), "refuse"),
        (["reproduce", "--out", str(blocker)], ("--out",), "refuse"),
        (["reproduce", "--episodes", "0"], ("--episodes",), "refuse"),
        (["bench", "--json", str(blocker / "b.json")], ("--json",), "refuse"),
        (["bench", "--repeats", "0"], ("--repeats",), "refuse"),
        (["frobnicate"], ("command",), "refuse"),
        ([], ("command",), "refuse"),
        (["dataset", "--out", "t/x-v0", "--root", str(work / "datasets")], ("--out", "two or more"), "refuse"),
        (["train", "bc", "--dataset", "cf/x-v0", "--root", str(blocker)], ("--root", "a_file"), "refuse"),
        (["train", "bc", "--dataset", "cf/none-v0", "--root", str(folder)], ("--dataset", "cf/none-v0"), "refuse"),
    ]
    for name, words in BAD_MODELS:
        path = str(work / "models" / name)
        rows += [(["evaluate", *short, "--policy", path], ("--policy", words), "refuse"),
                 (["rollout", *short, "--policy", path], ("--policy", words), "refuse"),
                 (["train", "bc", "--episodes", "1", "--init", path, "--out", str(work / "bc")], ("--init", words),
                  "refuse")]
    return [Case("cli", " ".join(argv) or "(no arguments)", names, expect, argv=argv, timeout_s=90)
            for argv, names, expect in rows]


# Bad model files (made from the shipped model by _prepare_cli_work) and what their refusal must say.
BAD_MODELS = (("empty_data.zip", "empty_data.zip"), ("random_weights.zip", "policy.pth"),
              ("cut_weights.zip", "policy.pth"), ("only_data.zip", "policy.pth"),
              ("config_number.zip", "'config'"), ("config_null.zip", "'config'"),
              ("record_string.zip", "training record"), ("data_not_json.zip", "not JSON"),
              ("listed/model.zip", "training.json"), ("half.zip", "half.zip"),
              ("no_record/model.zip", "observations of shape"))
PRETRAINED_MODEL = ROOT / "training" / "pretrained" / "generalist.zip"


def _prepare_cli_work(work: Path) -> None:
    (work / "a_file").write_text("not a folder")
    (work / "a_folder").mkdir(exist_ok=True)
    with zipfile.ZipFile(work / "notes.zip", "w") as archive:
        archive.writestr("readme.txt", "not a model")
    _make_bad_models(work / "models")


def _make_bad_models(folder: Path) -> None:
    with zipfile.ZipFile(PRETRAINED_MODEL) as archive:
        base = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(base["data"])
    record = data["cascade_formation_training"]
    bare = {k: v for k, v in data.items() if k != "cascade_formation_training"}

    def make(name: str, members: dict) -> None:
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(path, "w") as out:
            for key, value in members.items():
                out.writestr(key, value)

    def with_record(value: Any) -> str:
        return json.dumps({**data, "cascade_formation_training": value})

    make("empty_data.zip", {**base, "data": "{}"})
    make("random_weights.zip", {**base, "policy.pth": os.urandom(4000)})
    make("cut_weights.zip", {**base, "policy.pth": base["policy.pth"][:1000]})
    make("only_data.zip", {"data": base["data"]})
    make("config_number.zip", {**base, "data": with_record({**record, "config": 5})})
    make("config_null.zip", {**base, "data": with_record({**record, "config": None})})
    make("record_string.zip", {**base, "data": with_record("a string")})
    make("data_not_json.zip", {**base, "data": "not json"})
    make("listed/model.zip", {**base, "data": json.dumps(bare)})
    (folder / "listed" / "training.json").write_text("[1, 2]")
    (folder / "half.zip").write_bytes(PRETRAINED_MODEL.read_bytes()[: PRETRAINED_MODEL.stat().st_size // 2])
    make("no_record/model.zip", {**base, "data": json.dumps(bare)})


def all_cases(work: Path | None = None, surfaces: Iterable[str] = SURFACES) -> list[Case]:
    """Every case of ``surfaces``, in a fixed order (the worker rebuilds the same list to run case ``i``)."""
    build = {"config": config_cases, "options": options_cases, "actions": actions_cases, "seeds": seeds_cases,
             "render": render_cases}
    cases: list[Case] = []
    for surface in SURFACES:
        if surface not in surfaces:
            continue
        if surface == "cli":
            cases += cli_cases(work or Path(tempfile.gettempdir()))
        elif surface == "outputs":
            cases += output_cases()
        else:
            cases += build[surface]()
    return cases


# -- outputs: what a command leaves behind when it cannot finish ------------------------------------
def record_and_interrupt_twice(target: Path, delay_s: float, cwd: Path, start_timeout_s: float = 120.0
                               ) -> tuple[int, list[str]]:
    """``rollout --record target`` in a subprocess, SIGINT once it writes frames and again ``delay_s`` later.

    Returns its exit status and the non-empty lines of its stderr; TimeoutError where it
    wrote no frame within ``start_timeout_s`` (or ended before).
    """
    import signal

    env = {**os.environ, "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy", "OMP_NUM_THREADS": "1",
           "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "training.cli", "rollout", "--episodes", "40", "--record",
                             str(target)], env=env, cwd=cwd, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not any(p.stat().st_size > 0 for p in target.parent.glob(f".{target.name}.*")):
            if time.monotonic() - t0 > start_timeout_s or proc.poll() is not None:
                raise TimeoutError(f"the recording of {target} did not start")
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        time.sleep(delay_s)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    return proc.returncode, [line for line in err.strip().splitlines() if line.strip()]


CLI_MAIN = "import sys; from training.cli import main; sys.exit(main(sys.argv[1:]))"
# SIGINT right after model.zip is renamed into place (the moment between the model and its record).
INTERRUPT_AFTER_SAVE = """
import os, signal, sys
real = os.replace
def replace(src, dst, *args, **kwargs):
    real(src, dst, *args, **kwargs)
    if str(dst).endswith("model.zip") and "checkpoints" not in str(dst):
        os.kill(os.getpid(), signal.SIGINT)
os.replace = replace
""" + CLI_MAIN
# Minari has made the dataset's folder (in the process that writes it): then SIGINT to the command.
INTERRUPT_AFTER_MINARI = """
import os, signal, sys, time
import minari
real = minari.DataCollector.create_dataset
def create_dataset(self, *args, **kwargs):
    data = real(self, *args, **kwargs)
    os.kill(os.getppid() if os.getppid() != PARENT else os.getpid(), signal.SIGINT)
    time.sleep(30)
    return data
PARENT = os.getppid()
minari.DataCollector.create_dataset = create_dataset
""" + CLI_MAIN
WITHOUT_PYARROW = "import sys; sys.modules['pyarrow'] = None; " + CLI_MAIN
WITH_A_BUG = ("import sys, training.evaluation as e\n"
              "def bug(*a, **k):\n    raise ValueError('an internal bug')\n"
              "e.evaluate = bug\n" + CLI_MAIN)


def _command(argv: Sequence[str], cwd: Path, file_limit: int | None = None, script: str = CLI_MAIN,
             timeout: float = 300) -> tuple[int, str, list[str]]:
    """The command line in a subprocess: (exit status, stdout, stderr's lines); ``file_limit``: ``ulimit -f`` bytes."""
    import resource

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (file_limit, file_limit))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg",
           "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, "-c", script, *map(str, argv)], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=timeout, preexec_fn=limit if file_limit else None)
    return proc.returncode, proc.stdout, [line for line in proc.stderr.strip().splitlines() if line.strip()]


def _leftovers(folder: Path) -> list[str]:
    """Temporaries, backups and hidden folders under ``folder`` (none should survive a command)."""
    if not folder.exists():
        return []
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if ".tmp" in p.name or p.name.endswith(".old") or p.name.startswith("tmp")
                  or (p.is_dir() and p.name.startswith(".")))


def _judge(status: int, lines: list[str], expect: int, words: Sequence[str], wrong: str | None = None
           ) -> tuple[str, str]:
    """A failure the command should report: ``expect`` (1, or 130 for SIGINT) and one line holding ``words``.

    ``wrong``: what is wrong with the outputs left (a replaced or mixed output, a leftover), ``None`` if nothing.
    """
    said = lines[-1] if lines else "(nothing on stderr)"
    if status < 0:
        return "crash", f"killed by signal {-status}: {said}"
    if status == 0:
        return "silent", "exit status 0 for a failure" + (f"; {wrong}" if wrong else "")
    if wrong:
        return "silent", f"{wrong} (exit {status}: {said})"
    if any("Traceback" in line or "Exception ignored" in line for line in lines):
        return "unclear", f"traceback: {said}"
    if status == expect and len(lines) == 1 and all(w in lines[0] for w in words):
        return "clear", lines[0]
    return "unclear", f"exit {status}: {said}" + (f" ({len(lines)} lines)" if len(lines) != 1 else "")


def _can_mount_tmpfs() -> bool:
    folder = Path(tempfile.mkdtemp(prefix="probe-mount-"))
    try:
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True)
        if proc.returncode != 0:
            return False
        subprocess.run(["umount", str(folder)], capture_output=True)
        return True
    except OSError:
        return False
    finally:
        os.rmdir(folder)


class _SmallDisk:
    """A tmpfs of ``size_kb`` mounted on ``folder/disk`` for the block: a real full disk."""

    def __init__(self, folder: Path, size_kb: int) -> None:
        self.where = folder / "disk"
        self.size_kb = size_kb

    def __enter__(self) -> Path:
        self.where.mkdir(exist_ok=True)
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={self.size_kb}k", "tmpfs", str(self.where)], check=True,
                       capture_output=True)
        return self.where

    def __exit__(self, *exc) -> None:
        subprocess.run(["umount", "-l", str(self.where)], capture_output=True)


def _null_device(work: Path) -> Path:
    """A null device of the case's own (``mknod``, as root), so that a defect replaces it, not the system's.

    ``/dev/null`` itself where devices cannot be made.
    """
    import stat

    dev = work / "null"
    if not dev.exists():
        try:
            os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        except OSError:
            return Path("/dev/null")
    return dev


def _is_char_device(path: Path) -> bool:
    import stat

    return stat.S_ISCHR(os.stat(path).st_mode)


def _good_video(path: Path) -> bytes:
    from cascade_env.video import VideoWriter

    path.parent.mkdir(parents=True, exist_ok=True)
    with VideoWriter(path, fps=20) as writer:
        for i in range(4):
            writer.add(np.full((64, 64, 3), 40 * i, np.uint8))
    return path.read_bytes()


def _previous_run(out: Path) -> dict[str, bytes]:
    out.mkdir(parents=True, exist_ok=True)
    files = {"model.zip": b"previous model", "training.json": b'{"previous": true}', "curve.csv": b"previous\n"}
    for name, data in files.items():
        (out / name).write_bytes(data)
    return files


def _run_changed(out: Path, files: dict[str, bytes]) -> str | None:
    """What is wrong with the run's set in ``out``: ``None`` where it is the previous one whole, or a new one whole.

    New and whole: a model whose own record is ``training.json``'s, and no ``curve.csv``
    of the previous run beside them.
    """
    old = [n for n, data in files.items() if (out / n).is_file() and (out / n).read_bytes() == data]
    if len(old) == len(files):
        return None
    try:
        with zipfile.ZipFile(out / "model.zip") as archive:
            inside = json.loads(archive.read("data")).get("cascade_formation_training")
        beside = json.loads((out / "training.json").read_text())
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        return f"a mixed set: the previous run's {old} beside new files ({type(exc).__name__}: {exc})"
    if old or inside != beside:
        return f"a mixed set: the previous run's {old} beside new files" + (
            "" if inside == beside else ", and training.json is not the model's record")
    return None


def output_cases() -> list[Case]:
    """What the commands leave when an output cannot be written or they are interrupted (one subprocess each)."""
    short = ["--episodes", "1", "--max-steps", "5"]
    long = ["--episodes", "1", "--max-steps", "300"]
    bc = ["train", "bc", "--episodes", "1", "--max-steps", "20", "--set", "epochs=1", "--observe-plan",
          "--no-last-action"]
    ppo = ["train", "ppo", "--timesteps", "64", "--max-steps", "20", "--set", "n_fleets=1", "--set", "n_steps=16",
           "--set", "batch_size=64", "--no-progress"]
    dataset = ["dataset", "--episodes", "6", "--max-steps", "200", "--observe-plan", "--no-last-action", "--out",
               "cf/x-v0"]
    cases: list[Case] = []

    def add(label: str, names: tuple[str, ...], run: Callable[[Path], tuple[str, str]], timeout: float = 300):
        cases.append(Case("outputs", label, names, "refuse", timeout_s=timeout, direct=run))

    def json_to_device(work: Path) -> tuple[str, str]:
        status, _, lines = _command(["rollout", *short, "--json", _null_device(work)], work)
        if not _is_char_device(_null_device(work)):
            return "silent", "the device was replaced by a regular file"
        return ("ok", "") if status == 0 else ("unclear", f"exit {status}: {lines[-1:]}")

    def json_through_symlink(work: Path) -> tuple[str, str]:
        (work / "real").mkdir(exist_ok=True)
        link = work / "r.json"
        link.symlink_to(work / "real" / "r.json")
        status, _, lines = _command(["rollout", *short, "--json", link], work)
        if status != 0:
            return "unclear", f"exit {status}: {lines[-1:]}"
        if not link.is_symlink():
            return "silent", "the symlink was replaced by a regular file"
        json.loads((work / "real" / "r.json").read_text())
        return "ok", ""

    add("rollout --json DEVICE (a null device)", ("--json",), json_to_device)
    add("rollout --json LINK (a symlink)", ("--json",), json_through_symlink)

    def recording(command: str, disk: bool) -> Callable[[Path], tuple[str, str]]:
        def run(work: Path) -> tuple[str, str]:
            def go(base: Path, limit: int | None) -> tuple[str, str]:
                target = base / ("x.mp4" if command == "rollout" else "ev/episode_0.mp4")
                good = _good_video(target)
                record = target if command == "rollout" else target.parent
                status, out, lines = _command([command, *long, "--record", record], work, file_limit=limit)
                wrong = None
                if not target.is_file() or target.read_bytes() != good:
                    wrong = "the previous video was replaced"
                elif _leftovers(base):
                    wrong = f"left {_leftovers(base)}"
                if status == 0 and "wrote" in out:
                    return "silent", "exit status 0 and 'wrote' for a failed recording" + (f"; {wrong}" if wrong
                                                                                           else "")
                return _judge(status, lines, 1, ("recording", "ffmpeg"), wrong)

            if disk:
                with _SmallDisk(work, 48) as base:
                    return go(base, None)
            return go(work, 16 * 1024)
        return run

    mountable = _can_mount_tmpfs()
    for command in ("rollout", "evaluate"):
        add(f"{command} --record past ulimit -f 16", ("--record",), recording(command, False))
        if mountable:
            add(f"{command} --record on a full disk (tmpfs)", ("--record",), recording(command, True))

    def second_interrupt(delay: float) -> Callable[[Path], tuple[str, str]]:
        def run(work: Path) -> tuple[str, str]:
            target = work / "x.mp4"
            target.write_bytes(b"the previous video")
            try:
                status, lines = record_and_interrupt_twice(target, delay, cwd=work)
            except TimeoutError:
                return "unclear", "the recording did not start"
            wrong = ("the previous video was replaced" if target.read_bytes() != b"the previous video"
                     else f"left {_leftovers(work)}" if _leftovers(work) else None)
            return _judge(status, lines, 130, ("interrupted",), wrong)
        return run

    for delay in (0.01, 0.04, 0.1):
        add(f"rollout --record: a second SIGINT {delay} s after the first", ("interrupted",), second_interrupt(delay))

    def train_interrupted(argv: list[str]) -> Callable[[Path], tuple[str, str]]:
        def run(work: Path) -> tuple[str, str]:
            out = work / "run"
            files = _previous_run(out)
            status, _, lines = _command([*argv, "--out", out], work, script=INTERRUPT_AFTER_SAVE)
            left = [p for p in _leftovers(out) if not p.startswith("checkpoints")]
            return _judge(status, lines, 130, ("interrupted",), _run_changed(out, files) or (
                f"left {left}" if left else None))
        return run

    add("train bc: SIGINT right after model.zip is written", ("interrupted",), train_interrupted(bc))
    add("train ppo: SIGINT right after model.zip is written", ("interrupted",), train_interrupted(ppo))

    def bc_past_limit(work: Path) -> tuple[str, str]:
        out = work / "run"
        files = _previous_run(out)
        status, _, lines = _command([*bc, "--out", out], work, file_limit=256 * 1024)
        return _judge(status, lines, 1, ("File too large",), _run_changed(out, files) or (
            f"left {_leftovers(out)}" if _leftovers(out) else None))

    def bc_full_disk(work: Path) -> tuple[str, str]:
        with _SmallDisk(work, 256) as disk:
            out = disk / "run"
            status, _, lines = _command([*bc, "--out", out], work)
            wrong = None
            if (out / "model.zip").exists() != (out / "training.json").exists():
                wrong = "model.zip without its training.json (or the other way)"
            elif _leftovers(disk):
                wrong = f"left {_leftovers(disk)}"
            return _judge(status, lines, 1, ("No space left on device",), wrong)

    add("train bc --out past ulimit -f 256k (a previous run there)", ("File too large",), bc_past_limit)
    if mountable:
        add("train bc --out on a full disk (tmpfs)", ("No space left on device",), bc_full_disk)

    def dataset_wrong(root: Path) -> str | None:
        if (root / "cf" / "x-v0").exists():
            return "a dataset was left (it blocks the name)"
        if _leftovers(root):
            return f"left {_leftovers(root)}"
        return None

    def dataset_interrupted(work: Path) -> tuple[str, str]:
        root = work / "datasets"
        status, _, lines = _command([*dataset, "--root", root], work, script=INTERRUPT_AFTER_MINARI)
        return _judge(status, lines, 130, ("interrupted",), dataset_wrong(root))

    def dataset_full(disk: bool) -> Callable[[Path], tuple[str, str]]:
        def run(work: Path) -> tuple[str, str]:
            if disk:
                with _SmallDisk(work, 96) as base:
                    status, _, lines = _command([*dataset, "--root", base / "datasets"], work)
                    return _judge(status, lines, 1, ("writing the dataset", "No space"),
                                  dataset_wrong(base / "datasets"))
            root = work / "datasets"
            status, _, lines = _command([*dataset, "--root", root], work, file_limit=64 * 1024)
            return _judge(status, lines, 1, ("writing the dataset", "File too large"), dataset_wrong(root))
        return run

    def arrow_without_pyarrow(work: Path) -> tuple[str, str]:
        status, _, lines = _command([*dataset, "--root", work, "--format", "arrow"], work, script=WITHOUT_PYARROW)
        return _judge(status, lines, 2, ("--format", "minari[arrow]"))

    def a_bug_shows_its_traceback(work: Path) -> tuple[str, str]:
        status, _, lines = _command(["rollout", *short], work, script=WITH_A_BUG)
        if status == 2 and len(lines) == 1:
            return "unclear", f"a bug reported as bad input: {lines[0]}"
        if status == 1 and any("Traceback" in line for line in lines) and "an internal bug" in lines[-1]:
            return "ok", ""
        return "unclear", f"exit {status}: {lines[-1:]}"

    if _have_minari():
        add("dataset: SIGINT right after Minari made its folder", ("interrupted",), dataset_interrupted)
        add("dataset past ulimit -f 64", ("writing the dataset",), dataset_full(False))
        if mountable:
            add("dataset on a full disk (tmpfs)", ("writing the dataset",), dataset_full(True))
        add("dataset --format arrow without pyarrow", ("--format",), arrow_without_pyarrow)
    add("rollout with an internal ValueError (a bug): its traceback, not 'bad input'", ("Traceback",),
        a_bug_shows_its_traceback)
    return cases


def _have_minari() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("minari", "h5py", "jax"))


# -- classifying --------------------------------------------------------------------------------
CLEAR_TYPES = (ValueError, TypeError, RuntimeError)
# numpy's floating-point warnings: an accepted input whose numbers went wrong on the way.
NUMERIC_WARNINGS = ("overflow", "invalid value", "divide by zero", "discards the imaginary part")


def classify_exception(case: Case, exc: BaseException) -> tuple[str, str]:
    import gymnasium

    text = f"{type(exc).__name__}: {exc}"
    if isinstance(exc, Wrong):
        return "silent", str(exc)
    if isinstance(exc, MemoryError) or not isinstance(exc, CLEAR_TYPES + (gymnasium.error.Error,)):
        frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" (in {Path(frame.filename).name}:{frame.lineno})" if frame else ""
        return "crash", text + where
    if case.expect == "accept":
        return "unclear", "a valid input refused: " + text
    if any(name.lower() in str(exc).lower() for name in case.names):
        return "clear", text
    return "unclear", text


def run_in_process(case: Case) -> tuple[str, str]:
    """Run one in-process case here; returns (category, detail)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with np.errstate(all="warn"):
            try:
                case.run()
            except BaseException as exc:  # noqa: BLE001 - classified
                if isinstance(exc, KeyboardInterrupt):
                    raise
                return classify_exception(case, exc)
    numeric = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)
               and any(k in str(w.message) for k in NUMERIC_WARNINGS)]
    if numeric:
        return "silent", "numpy warned: " + "; ".join(sorted(set(numeric)))[:200]
    if case.expect == "refuse":
        return "silent", "accepted"
    return "ok", ""


def run_cli(case: Case, work: Path) -> tuple[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg",
           "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    try:
        proc = subprocess.run([sys.executable, "-m", "training.cli", *case.argv], capture_output=True, text=True,
                              cwd=work, env=env, timeout=case.timeout_s)
    except subprocess.TimeoutExpired:
        return "hang", f"past {case.timeout_s} s"
    lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
    if proc.returncode < 0:
        return "crash", f"killed by signal {-proc.returncode}"
    if proc.returncode == 0:
        if case.expect == "refuse":
            return "silent", "exit status 0"
        wrong = _check_cli_outputs(case.argv, work)
        return ("silent", wrong) if wrong else ("ok", "")
    detail = f"exit {proc.returncode}: " + (lines[-1] if lines else "(nothing on stderr)")
    if any("Traceback" in line for line in lines):
        return "unclear", "traceback: " + (lines[-1] if lines else "")
    if case.expect == "accept":
        return "unclear", "a valid command refused: " + detail
    if proc.returncode == 2 and len(lines) == 1 and all(name in lines[0] for name in case.names):
        return "clear", lines[0]
    return "unclear", detail + (f" ({len(lines)} lines)" if len(lines) != 1 else "")


def _check_cli_outputs(argv: Sequence[str], work: Path) -> str | None:
    """What is wrong with the files a successful command wrote (``None``: nothing)."""
    args = list(argv)
    if "--json" in args:
        path = work / args[args.index("--json") + 1]
        try:
            json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            return f"--json {path}: {exc}"
    if "--record" in args:
        path = work / args[args.index("--record") + 1]
        if path.suffix == "":
            path = path / "episode_0.mp4"
        header = path.read_bytes()[:12] if path.is_file() else b""
        if not (header.startswith(b"GIF89a") or header[4:8] == b"ftyp"):
            return f"--record {path}: not a GIF or an mp4 ({header!r})"
    return None


# -- the worker and the driver -------------------------------------------------------------------
def worker_main() -> None:
    """Read case indices from stdin, write one JSON result line each (the protocol's own stdout)."""
    import resource

    try:
        resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_BYTES, ADDRESS_SPACE_BYTES))
    except (ValueError, OSError):
        pass
    protocol = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # anything the code under test prints goes to stderr, not into the protocol
    surfaces = [s for s in os.environ["PROBE_SURFACES"].split(",") if s]
    cases = all_cases(surfaces=surfaces)
    import gymnasium  # noqa: F401 - imported before the first case's clock starts

    import cascade_env  # noqa: F401
    import cascade_env.gym_env  # noqa: F401

    protocol.write("ready\n")
    for line in sys.stdin:
        index = int(line)
        category, detail = run_in_process(cases[index])
        protocol.write(json.dumps({"index": index, "category": category, "detail": detail}) + "\n")


class Worker:
    def __init__(self, surfaces: Sequence[str]) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg",
               "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "PROBE_SURFACES": ",".join(surfaces),
               "PYGAME_HIDE_SUPPORT_PROMPT": "1"}
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1,
                                     env=env)
        if self._read(120.0) != "ready":
            self.kill()
            raise RuntimeError("the probe's worker did not start")

    def _read(self, timeout: float) -> str | None:
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            return None
        return self.proc.stdout.readline().strip()

    def run(self, index: int, timeout: float) -> tuple[str, str] | None:
        """The case's (category, detail); None if the worker died (crash) or passed ``timeout`` (hang)."""
        try:
            self.proc.stdin.write(f"{index}\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            return None
        line = self._read(timeout)
        if not line:
            return None
        result = json.loads(line)
        return result["category"], result["detail"]

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


def run_cases(cases: Sequence[Case], surfaces: Sequence[str], work: Path, timeout_s: float = 10.0,
              progress: bool = True, only: Sequence[int] | None = None) -> list[dict]:
    """Results of ``cases`` (``all_cases(work, surfaces)``), or of those at the indices ``only``, in order."""
    chosen = range(len(cases)) if only is None else sorted(set(only))
    results: dict[int, dict] = {}
    in_process = [i for i in chosen if cases[i].argv is None and cases[i].direct is None]
    cli = [i for i in chosen if cases[i].argv is not None]
    direct = [i for i in chosen if cases[i].direct is not None]
    worker = Worker([s for s in surfaces if s not in ("cli", "outputs")]) if in_process else None
    t0 = time.perf_counter()
    try:
        for done, i in enumerate(in_process):
            case = cases[i]
            limit = case.timeout_s or timeout_s
            out = worker.run(i, limit)
            if out is None:
                alive = worker.proc.poll() is None
                category, detail = ("hang", f"past {limit:g} s") if alive else (
                    "crash", f"the worker died (status {worker.proc.returncode})")
                worker.kill()
                worker = Worker([s for s in surfaces if s not in ("cli", "outputs")])
            else:
                category, detail = out
            results[i] = {"surface": case.surface, "case": case.label, "category": category, "detail": detail}
            if progress and done % 50 == 0:
                print(f"  {done}/{len(in_process)} in-process cases, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    finally:
        if worker is not None:
            worker.kill()
    if cli:
        from concurrent.futures import ThreadPoolExecutor

        _prepare_cli_work(work)
        with ThreadPoolExecutor(max_workers=2) as pool:
            for i, (category, detail) in zip(cli, pool.map(lambda i: run_cli(cases[i], work), cli)):
                results[i] = {"surface": "cli", "case": cases[i].label, "category": category, "detail": detail}
        if progress:
            print(f"  {len(cli)} CLI cases, {time.perf_counter() - t0:.0f} s in all", file=sys.stderr)
    for i in direct:  # one at a time: they limit file sizes, mount disks and send signals
        case = cases[i]
        folder = work / f"output-case-{i}"
        folder.mkdir(parents=True, exist_ok=True)
        try:
            category, detail = case.direct(folder)
        except subprocess.TimeoutExpired:
            category, detail = "hang", f"past {case.timeout_s} s"
        except Exception as exc:  # noqa: BLE001 - the probe's own failure, shown as a crash of the case
            category, detail = "crash", f"the case itself failed: {type(exc).__name__}: {exc}"
        results[i] = {"surface": case.surface, "case": case.label, "category": category, "detail": detail}
    if direct and progress:
        print(f"  {len(direct)} output cases, {time.perf_counter() - t0:.0f} s in all", file=sys.stderr)
    return [results[i] for i in chosen]


def tally(results: Sequence[dict]) -> dict[str, dict[str, int]]:
    table: dict[str, dict[str, int]] = {}
    for row in results:
        for key in (row["surface"], "all"):
            table.setdefault(key, dict.fromkeys(CATEGORIES, 0))[row["category"]] += 1
    return table


def format_report(results: Sequence[dict]) -> str:
    table = tally(results)
    lines = [f"{'surface':<10} {'cases':>6} " + " ".join(f"{c:>8}" for c in CATEGORIES)]
    for surface in [s for s in SURFACES if s in table] + ["all"]:
        row = table[surface]
        lines.append(f"{surface:<10} {sum(row.values()):>6} " + " ".join(f"{row[c]:>8}" for c in CATEGORIES))
    bad = [r for r in results if r["category"] not in ("ok", "clear")]
    lines.append("")
    lines.append(f"{len(bad)} case(s) neither accepted-and-correct nor a clear error:" if bad else
                 "every case accepted and correct, or refused with a clear error")
    for r in bad:
        lines.append(f"  [{r['category']}] {r['surface']}: {r['case']} -- {r['detail']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--surface", nargs="+", choices=SURFACES, default=list(SURFACES))
    parser.add_argument("--no-cli", action="store_true", help="leave out the CLI and output cases (subprocesses)")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds per in-process case (default 10)")
    parser.add_argument("--json", default=None, help="write every case's result to FILE")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker_main()
        return 0
    surfaces = [s for s in args.surface if not (args.no_cli and s in ("cli", "outputs"))]
    with tempfile.TemporaryDirectory(prefix="reliability-probe-") as tmp:
        work = Path(tmp)
        cases = all_cases(work, surfaces)
        print(f"{len(cases)} cases on {', '.join(surfaces)}", file=sys.stderr)
        t0 = time.perf_counter()
        results = run_cases(cases, surfaces, work, args.timeout)
        wall = time.perf_counter() - t0
    if args.json:
        from cascade_env.io import write_json_atomic

        write_json_atomic(args.json, {"tally": tally(results), "cases": results})
    print(format_report(results))
    print(f"\n{len(results)} cases in {wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
