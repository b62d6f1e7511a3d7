"""What the two single-fleet envs share: one :class:`FormationTask` of batch 1, trails, rendering."""

from __future__ import annotations

from typing import Any

import numpy as np

from .core.config import CascadeFormationConfig
from .core.task import FormationTask

TRAIL_STEPS = 400
RENDER_MODES = ("human", "rgb_array")


def check_action(name: str, action: Any) -> np.ndarray:
    """One agent's action as float64 ``(2,)``; NaN/inf or a wrong shape raise ValueError naming ``name``."""
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action of {name} must be numeric of shape (2,), got {action!r}") from exc
    if arr.shape != (2,):
        raise ValueError(f"action of {name} must have shape (2,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"action of {name} holds NaN or inf: {arr.tolist()}")
    return arr


class SingleFleetView:
    """Holds the batch-1 task, the trails and the renderer of a single env."""

    metadata_render_fps = 20

    def _init_view(self, config: CascadeFormationConfig | None, render_mode: str | None, kwargs: dict) -> None:
        self.config = CascadeFormationConfig.from_kwargs(config, **kwargs)
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.task = FormationTask(self.config, 1)
        self._renderer = None
        self._trail_buffer = np.zeros((TRAIL_STEPS, self.config.n_robots, 2))
        self._trail_len = 0

    def _reset_task(self, seed: int | None, options: dict | None) -> None:
        options = options or {}
        unknown = set(options) - {"initial_poses"}
        if unknown:
            # Other envs' options pass through wrappers and API tests, so they are not an error.
            import gymnasium

            gymnasium.logger.warn(f"reset options: ignoring unknown key(s) {sorted(unknown)}; "
                                  "accepted: ['initial_poses']")
        poses = options.get("initial_poses")
        if poses is not None:
            poses = np.asarray(poses, dtype=float)
            if poses.ndim == 2:
                poses = poses[None]
        self.task.reset([0], seeds=[seed], initial_poses=poses)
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
            import gymnasium

            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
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
