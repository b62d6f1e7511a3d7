"""What the two single-fleet envs share: one :class:`FormationTask` of batch 1, trails, rendering."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import gymnasium
import numpy as np

from .core.config import CascadeFormationConfig
from .core.task import FormationTask

TRAIL_STEPS = 400
RENDER_MODES = ("human", "rgb_array")
RESET_OPTIONS = ("initial_poses", "variant")


class ResetNeeded(gymnasium.error.ResetNeeded, RuntimeError):
    """Stepped or rendered before the first ``reset()``: gymnasium's ``ResetNeeded``, and a ``RuntimeError``.

    Before a reset there is no episode: every robot sits at the origin, and a
    step would score that as a collision.
    """


def check_keywords(owner: str, kwargs: dict, others: tuple[str, ...] = ()) -> None:
    """Refuse a keyword that is no config field, as Python refuses one: ``TypeError`` in its own wording.

    ``owner`` is the refusing callable (``"CascadeFormationEnv.__init__"``),
    ``others`` the keywords it takes besides the config's fields. The message
    reads ``CascadeFormationEnv.__init__() got an unexpected keyword argument
    'frameskip'`` and then lists every accepted keyword: wrappers that probe for
    an optional argument match Python's wording to retry without it (TorchRL's
    ``GymEnv`` with ``frameskip``), and a person sees what is accepted.
    """
    names = [f.name for f in fields(CascadeFormationConfig) if f.init]
    unknown = [k for k in kwargs if k not in names]
    if unknown:
        more = f" (and {unknown[1:]!r})" if len(unknown) > 1 else ""
        raise TypeError(f"{owner}() got an unexpected keyword argument {unknown[0]!r}{more}; it takes "
                        f"{', '.join(others) + ' and ' if others else ''}the config's fields "
                        f"{sorted(names)}")


def check_seed(seed: Any, what: str = "seed") -> int | None:
    """``seed`` as an ``int >= 0`` or ``None``; a bool, a float, a string or a negative raise naming ``what``.

    numpy's generators take any integer >= 0; ``True`` would silently be seed 1
    and ``1.5`` has no generator at all.
    """
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{what} must be None or an integer >= 0, got {seed!r} ({type(seed).__name__})")
    if seed < 0:
        raise ValueError(f"{what} must be None or an integer >= 0, got {seed!r}")
    return int(seed)


def check_options(options: Any, accepted: tuple[str, ...] = RESET_OPTIONS) -> dict:
    """``reset``'s ``options`` as a dict (``{}`` for ``None``); anything but a mapping raises TypeError naming it.

    Unknown keys only warn: other envs' options pass through wrappers and API tests.
    """
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise TypeError(f"options must be None or a dict with keys among {list(accepted)}, "
                        f"got {type(options).__name__}")
    unknown = set(options) - set(accepted)
    if unknown:
        gymnasium.logger.warn(f"reset options: ignoring unknown key(s) {sorted(unknown, key=str)}; "
                              f"accepted: {list(accepted)}")
    return options


def reset_task(task: FormationTask, ids: Any, seeds: list, poses: Any, variants: Any = None) -> None:
    """``task.reset``, a refused ``initial_poses`` reported under that name (the option's key)."""
    try:
        task.reset(ids, seeds=seeds, initial_poses=poses, variants=variants)
    except ValueError as exc:
        if poses is None or "initial_poses" in str(exc) or "variant" in str(exc):
            raise
        raise ValueError(f"initial_poses: {exc}") from None


def check_variant_option(value: Any, n_variants: int) -> list[int] | None:
    """``reset(options={"variant": v})``: ``None``, or an int in ``[0, n_variants)``, as a one-element list."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not 0 <= value < n_variants:
        raise ValueError(f"variant: the reset option 'variant' must be an integer in [0, {n_variants - 1}] (the "
                         f"config's formation-and-path variants), got {value!r}")
    return [int(value)]


def real_array(value: Any, what: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as an array of real numbers (ints or floats of any width), not yet cast.

    A ragged sequence, ``None`` (which a cast to float makes NaN), strings
    (which it parses), bools and complex numbers (whose imaginary part it drops)
    raise ValueError naming ``what`` and the expected ``shape``.
    """
    try:
        arr = np.asarray(value)
        if arr.dtype == object:  # an object array of plain numbers is fine, of None or strings not
            arr = np.asarray(arr.tolist())
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be real numbers of shape {shape}, got a {type(value).__name__} "
                         "that is not a rectangular array of numbers") from None
    if arr.dtype.kind not in "iuf":
        if arr.dtype != object:
            got = f"dtype {arr.dtype}"
        elif any(x is None for x in arr.reshape(-1)):
            got = "None (not a number)"
        else:
            got = f"a {type(value).__name__} of non-numbers"
        raise ValueError(f"{what} must be real numbers (int or float) of shape {shape}, got {got}")
    return arr


def check_action(name: str, action: Any) -> np.ndarray:
    """One agent's action as float64 ``(2,)``; NaN/inf or a wrong shape raise ValueError naming ``name``."""
    arr = real_array(action, f"action of {name}", (2,)).astype(np.float64, copy=False)
    if arr.shape != (2,):
        raise ValueError(f"action of {name} must have shape (2,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"action of {name} holds NaN or inf: {arr.tolist()}")
    return arr


class CopiesWithoutRenderer:
    """Copies (pickle, cloudpickle, deepcopy) of an env keep its episodes but not its ``_renderer``.

    The renderer's pygame surfaces cannot be copied; a copy draws with a fresh one.
    """

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)


class SingleFleetView(CopiesWithoutRenderer):
    """Holds the batch-1 task, the trails and the renderer of a single env."""

    metadata_render_fps = 20

    def _init_view(self, config: CascadeFormationConfig | None, render_mode: str | None, kwargs: dict,
                   others: tuple[str, ...] = ("config", "render_mode")) -> None:
        check_keywords(f"{type(self).__name__}.__init__", kwargs, others)
        self.config = CascadeFormationConfig.from_kwargs(config, **kwargs)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.task = FormationTask(self.config, 1)
        self._renderer = None
        self._trail_buffer = np.zeros((TRAIL_STEPS, self.config.n_robots, 2))
        self._trail_len = 0
        self._has_reset = False

    def _check_reset(self, call: str) -> None:
        if not self._has_reset:
            raise ResetNeeded(f"{call} called before reset(): call reset() first to start an episode")

    def _reset_task(self, seed: int | None, options: dict | None) -> None:
        seed = check_seed(seed)
        options = check_options(options)
        poses = options.get("initial_poses")
        if poses is not None:
            poses = real_array(poses, "initial_poses", (self.config.n_followers, 3)).astype(np.float64)
            if poses.ndim == 2:
                poses = poses[None]
        variants = check_variant_option(options.get("variant"), self.task.scenario.n_variants)
        reset_task(self.task, [0], [seed], poses, variants)
        self._has_reset = True
        self._trail_buffer = np.repeat(self.task.fleet.pose[:, :, :2], TRAIL_STEPS, axis=0)
        self._trail_len = 1

    @property
    def _trail(self) -> np.ndarray:
        """The last positions ``(T, R, 2)``, oldest first."""
        return self._trail_buffer[TRAIL_STEPS - self._trail_len:]

    def _after_step(self) -> None:
        if self.render_mode is None:
            return  # trails are only drawn
        buf = self._trail_buffer
        buf[:-1] = buf[1:]
        buf[-1] = self.task.fleet.pose[0, :, :2]
        self._trail_len = min(self._trail_len + 1, TRAIL_STEPS)
        if self.render_mode == "human":
            self.render()

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        self._check_reset("render()")
        if self._renderer is None:
            from .rendering import FleetRenderer

            self._renderer = FleetRenderer(self.config, self.metadata_render_fps)
        frame = self._renderer.draw(self.task, 0, self._trail)
        if self.render_mode == "human":
            self._renderer.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
