"""Pygame rendering of a fleet, headless by default where there is no display.

``rgb_array`` draws on an off-screen surface and needs no window at all;
``human`` opens a window. On Linux with neither ``DISPLAY`` nor
``WAYLAND_DISPLAY`` set, SDL's dummy video driver is selected before pygame is
imported, so nothing tries to reach a display server.
"""

from __future__ import annotations

import os
import sys

import numpy as np

if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame  # noqa: E402

from .core.config import CascadeFormationConfig  # noqa: E402
from .core.modes import Mode  # noqa: E402

__all__ = ["FleetRenderer", "MODE_RGB"]

#: Colours by follower mode (every :class:`~cascade_env.core.modes.Mode`, sub-states included); -1: no expert
#: driving. The slot's sub-states (turn-around, approach) in greens beside following the leader's, l-phi's
#: (detour, squeeze) in gold and light orange beside its orange.
MODE_RGB = {
    -1: (120, 120, 120),
    Mode.TURN_TO_POP: (148, 103, 189),
    Mode.GO_TO_POP: (31, 119, 180),
    Mode.FOLLOW_PREDECESSOR: (23, 190, 207),
    Mode.FOLLOW_LEADER: (44, 160, 44),
    Mode.L_PHI: (255, 127, 14),
    Mode.L_L: (214, 39, 40),
    Mode.YIELD: (227, 119, 194),
    Mode.TURN_AROUND: (188, 189, 34),
    Mode.APPROACH: (152, 223, 138),
    Mode.DETOUR: (255, 215, 0),
    Mode.SQUEEZE: (255, 187, 120),
}
LEADER_RGB = (20, 20, 20)


class FleetRenderer:
    """Draws one fleet of a :class:`~cascade_env.core.task.FormationTask` into an ``(H, W, 3)`` uint8 frame.

    The view follows the fleet's centroid at ``render_px_per_m``. Drawn: trails,
    formation slots (small squares), clearance circles, robots as oriented
    triangles coloured by mode (the leader black; :data:`MODE_RGB`), the P.O.P
    spots (crosses) a driving policy shows (``FormationTask.show``), and a
    heads-up line with the time, mean formation error and collisions.
    """

    def __init__(self, config: CascadeFormationConfig, render_fps: int = 20) -> None:
        self.config = config
        self.size = int(config.render_size_px)
        self.render_fps = render_fps
        self._surface = pygame.Surface((self.size, self.size))
        self._window = None
        self._clock = None
        self._font = None

    def _to_px(self, xy: np.ndarray, centre: np.ndarray) -> np.ndarray:
        scale = self.config.render_px_per_m
        px = (xy - centre) * scale
        return np.stack((self.size / 2 + px[..., 0], self.size / 2 - px[..., 1]), axis=-1)

    def draw(self, task, b: int = 0, trail: np.ndarray | None = None) -> np.ndarray:
        cfg, fleet = self.config, task.fleet
        surf = self._surface
        surf.fill((250, 250, 250))
        pose = fleet.pose[b]
        centre = pose[:, :2].mean(axis=0)
        scale = cfg.render_px_per_m
        if trail is not None and len(trail) > 1:
            pts = self._to_px(trail, centre)  # (T, R, 2)
            for r in range(pts.shape[1]):
                pygame.draw.lines(surf, (200, 200, 200) if r else (90, 90, 90), False, pts[:, r].tolist(), 1)
        for sx, sy in self._to_px(fleet.scenario.slot_positions(pose[0], variant=fleet.variant[b]), centre):
            pygame.draw.rect(surf, (180, 180, 220), pygame.Rect(int(sx) - 3, int(sy) - 3, 7, 7), 1)
        spots = task.display_pop_xy[b]
        if np.any(task.display_mode[b] >= 0) and np.all(np.isfinite(spots)):
            for px, py in self._to_px(spots, centre):
                pygame.draw.line(surf, (140, 86, 75), (px - 4, py - 4), (px + 4, py + 4), 2)
                pygame.draw.line(surf, (140, 86, 75), (px - 4, py + 4), (px + 4, py - 4), 2)
        body = max(2.0, cfg.body_radius_m * scale)
        clear = max(3, int(round(cfg.clearance_radius_m * scale)))
        tri = np.array([[1.6, 0.0], [-1.0, 0.9], [-0.6, 0.0], [-1.0, -0.9]]) * body
        centres = self._to_px(pose[:, :2], centre)
        for r in range(pose.shape[0]):
            colour = LEADER_RGB if r == 0 else MODE_RGB.get(int(task.display_mode[b, r - 1]), MODE_RGB[-1])
            c, s = np.cos(pose[r, 2]), np.sin(pose[r, 2])
            pts = centres[r] + tri @ np.array([[c, -s], [s, c]])  # screen y points down
            pygame.draw.circle(surf, colour, centres[r].tolist(), clear, 1)
            pygame.draw.polygon(surf, colour, pts.tolist())
        self._hud(surf, task, b)
        return np.transpose(pygame.surfarray.array3d(surf), (1, 0, 2)).copy()

    def _hud(self, surf, task, b: int) -> None:
        if self._font is None:
            pygame.font.init()
            self._font = pygame.font.Font(None, 18)
        text = (f"t = {task.fleet.time_s[b]:5.1f} s   formation error {task.pos_err_m[b].mean():.3f} m   "
                f"collision {'yes' if task.collided[b] else 'no'}")
        surf.blit(self._font.render(text, True, (0, 0, 0)), (6, 6))

    def show(self, frame: np.ndarray) -> None:
        """Put ``frame`` in a window, paced at ``render_fps`` (``human`` mode)."""
        if self._window is None:
            pygame.display.init()
            self._window = pygame.display.set_mode((self.size, self.size))
            pygame.display.set_caption("cascade-formation")
            self._clock = pygame.time.Clock()
        pygame.event.pump()
        self._window.blit(pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2))), (0, 0))
        pygame.display.flip()
        self._clock.tick(self.render_fps)

    def close(self) -> None:
        if self._window is not None:
            pygame.display.quit()
            self._window = None
