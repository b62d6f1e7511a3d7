"""Writing rendered frames to .mp4 (imageio-ffmpeg) or .gif, streamed to disk and renamed into place at the end."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .io import AtomicFile

# SIGALRM too: the command line raises an interrupt again with it (training/cli.py).
_INTERRUPTS = {signal.SIGINT, signal.SIGTERM} | ({signal.SIGALRM} if hasattr(signal, "SIGALRM") else set())


def _append_whole(writer, frame: np.ndarray) -> None:
    """``writer.append_data(frame)`` with SIGINT, SIGTERM and SIGALRM held back until the frame is in ffmpeg's pipe.

    An interrupt then lands between frames, never inside the pipe write: one raised
    there left ffmpeg a partial frame (an error on stderr) or the pipe mid-write
    (the process could hang on its way out). Where signals cannot be masked (not
    POSIX, or not the main thread, which alone runs Python's handlers) the frame
    is written as it is.
    """
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        writer.append_data(frame)
        return
    held = signal.pthread_sigmask(signal.SIG_BLOCK, _INTERRUPTS)
    try:
        writer.append_data(frame)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)

__all__ = ["VideoWriter", "VIDEO_SUFFIXES", "GifStream"]

VIDEO_SUFFIXES = (".mp4", ".gif")


class GifStream:
    """An animated GIF written frame by frame: memory stays one frame whatever the length.

    imageio's and Pillow's GIF writers hold every frame until the file is
    closed (Pillow compares each with the next before writing any); an episode
    of 512 px frames is then gigabytes. Here each frame is quantized to its own
    256-colour palette and written as soon as the next one shows it differs
    (only the changed rectangle; an unchanged frame lengthens the one before),
    with Pillow's per-frame GIF encoder. Held: the last frame and the one
    waiting to be written.
    """

    def __init__(self, fp: BinaryIO, duration_ms: float, loop: int = 0) -> None:
        self._fp = fp
        self._duration = float(duration_ms)
        self._loop = int(loop)
        self._last: np.ndarray | None = None  # the last frame added, RGB
        self._pending: list | None = None  # [P image, offset, duration_ms] not yet written
        self._header = False
        self.frames_written = 0

    @property
    def frames_held(self) -> int:
        """Frames kept in memory (the last one and the one waiting to be written): at most 2."""
        return int(self._last is not None) + int(self._pending is not None)

    def append(self, frame: np.ndarray) -> None:
        """Add an ``(H, W, 3)`` uint8 frame."""
        from PIL import Image

        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"GIF frames must be (H, W, 3) uint8, got shape {frame.shape}")
        offset = (0, 0)
        part = frame
        if self._last is not None:
            if frame.shape != self._last.shape:
                raise ValueError(f"GIF frames must all be {self._last.shape}, got {frame.shape}")
            changed = np.any(frame != self._last, axis=2)
            rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
            if len(rows) == 0:
                self._pending[2] += self._duration
                return
            y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            part, offset = frame[y0:y1, x0:x1], (int(x0), int(y0))
        image = Image.fromarray(np.ascontiguousarray(part, dtype=np.uint8))  # (H, W, 3) uint8: RGB
        image = image.quantize(256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        self._write_pending()
        self._pending = [image, offset, self._duration]
        self._last = frame.copy()

    def _write_pending(self) -> None:
        if self._pending is None:
            return
        from PIL import GifImagePlugin

        image, offset, duration = self._pending
        if not self._header:  # the first frame is whole: its size and palette make the header
            header, _ = GifImagePlugin.getheader(image, info={"loop": self._loop, "duration": duration})
            self._fp.writelines(header)
            self._header = True
        # Every frame carries its own palette; the header's is the first frame's.
        self._fp.writelines(GifImagePlugin.getdata(image, offset, duration=duration, include_color_table=True))
        self._pending = None
        self.frames_written += 1

    def close(self) -> None:
        """Write the last frame and the GIF trailer (the file object stays open)."""
        self._write_pending()
        if self._header:
            self._fp.write(b";")
        self._last = None


class VideoWriter:
    """Streams ``(H, W, 3)`` uint8 frames into ``path`` (.mp4 or .gif), keeping every ``frame_skip``-th.

    ``fps`` is the playback rate of the kept frames. GIFs are large: the default
    keeps every third frame for them. Frames go to a temporary beside ``path``
    as they come (memory does not grow with the recording's length), which
    :meth:`close` renames onto ``path``; an error inside ``with VideoWriter(...)``,
    :meth:`abort`, or a writer dropped unclosed discards the temporary, so an
    interrupted recording never replaces a good one.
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
        self._writer = None  # imageio's ffmpeg writer (.mp4)
        self._gif: GifStream | None = None
        self._gif_file: BinaryIO | None = None
        self._count = 0
        self._target = AtomicFile(self.path)

    @property
    def frames_held(self) -> int:
        """Frames this writer keeps in memory (a GIF's last one or two; none for mp4, which ffmpeg encodes)."""
        return 0 if self._gif is None else self._gif.frames_held

    def add(self, frame: np.ndarray) -> None:
        if self._target.done:
            raise RuntimeError(f"the recording {self.path} is closed")
        if self._count % self.frame_skip == 0:
            frame = np.asarray(frame, dtype=np.uint8)
            if self._suffix == ".mp4":
                if self._writer is None:
                    import imageio.v2 as imageio

                    self._writer = imageio.get_writer(self._target.tmp, format="FFMPEG", fps=self.fps,
                                                      codec="libx264", quality=7, macro_block_size=16,
                                                      ffmpeg_log_level="error")
                _append_whole(self._writer, frame)
            else:
                if self._gif is None:
                    self._gif_file = open(self._target.tmp, "wb")
                    self._gif = GifStream(self._gif_file, 1000.0 / self.fps)
                self._gif.append(frame)
        self._count += 1

    def close(self) -> Path:
        """Finish the file and rename it onto ``path``; a recording with no frame writes nothing."""
        if self._target.done:
            return self.path
        try:
            self._finish_writers()
        except BaseException:
            self.abort()
            raise
        if self._count == 0:
            self._target.discard()
            return self.path
        return self._target.commit()

    def abort(self) -> None:
        """Stop and discard the recording: ``path`` keeps what it held before."""
        try:
            self._finish_writers()
        except Exception:  # noqa: BLE001 - the partial file is thrown away anyway
            pass
        self._target.discard()

    def _finish_writers(self) -> None:
        writer, self._writer = self._writer, None
        gif, self._gif = self._gif, None
        gif_file, self._gif_file = self._gif_file, None
        try:
            if writer is not None:
                writer.close()
            if gif is not None:
                gif.close()
        finally:
            if gif_file is not None:
                gif_file.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __del__(self) -> None:
        target = getattr(self, "_target", None)
        if target is not None and not target.done:
            self.abort()
