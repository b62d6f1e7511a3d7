"""Writing rendered frames to .mp4 (imageio-ffmpeg) or .gif."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["VideoWriter", "VIDEO_SUFFIXES"]

VIDEO_SUFFIXES = (".mp4", ".gif")


class VideoWriter:
    """Collects ``(H, W, 3)`` uint8 frames into ``path`` (.mp4 or .gif), keeping every ``frame_skip``-th.

    ``fps`` is the playback rate of the kept frames. GIFs are large: the default
    keeps every third frame for them.
    """

    def __init__(self, path: str | Path, fps: float = 20.0, frame_skip: int | None = None) -> None:
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in VIDEO_SUFFIXES:
            raise ValueError(f"recording path must end in one of {VIDEO_SUFFIXES}, got {str(path)!r}")
        self.frame_skip = (3 if suffix == ".gif" else 1) if frame_skip is None else int(frame_skip)
        if self.frame_skip < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip!r}")
        self.fps = float(fps) / self.frame_skip
        self._suffix = suffix
        self._frames: list[np.ndarray] = []
        self._writer = None
        self._count = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def add(self, frame: np.ndarray) -> None:
        if self._count % self.frame_skip == 0:
            frame = np.asarray(frame, dtype=np.uint8)
            if self._suffix == ".mp4":
                if self._writer is None:
                    import imageio.v2 as imageio

                    self._writer = imageio.get_writer(self.path, fps=self.fps, codec="libx264", quality=7,
                                                      macro_block_size=16, ffmpeg_log_level="error")
                self._writer.append_data(frame)
            else:
                self._frames.append(frame)
        self._count += 1

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._frames:
            import imageio.v2 as imageio

            imageio.mimsave(self.path, self._frames, duration=1000.0 / self.fps, loop=0)
            self._frames = []
        return self.path

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
