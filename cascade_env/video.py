"""Writing rendered frames to .mp4 (imageio-ffmpeg) or .gif, streamed to disk and renamed into place at the end."""

from __future__ import annotations

import atexit
import os
import signal
import subprocess
import tempfile
import weakref
from fractions import Fraction
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .io import AtomicFile, held_interrupts


class RecordingError(OSError):
    """A recording that could not be written whole (ffmpeg failed or died, the file came out incomplete).

    An ``OSError``: the command line reports it on one line with exit status 1.
    The previous file at the path is left as it was.
    """


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


_SIGNAL_MEANING = {"SIGXFSZ": "the file size limit, ulimit -f, was reached", "SIGKILL": "killed",
                   "SIGSEGV": "it crashed", "SIGPIPE": "its output was closed"}


def mp4_problem(path: str | os.PathLike) -> str | None:
    """What makes the MP4 at ``path`` incomplete (``None``: its boxes fill the file and it has ``ftyp`` and ``moov``).

    An MP4 is a sequence of boxes, each its size and its type; ffmpeg writes the
    ``moov`` box (the index a player needs) last, so a file cut short by a full
    disk or a killed ffmpeg has a box running past its end, or no ``moov``.
    """
    size = os.path.getsize(path)
    if size < 8:
        return f"it is {size} bytes long"
    seen = set()
    with open(path, "rb") as f:
        pos = 0
        while pos < size:
            f.seek(pos)
            head = f.read(8)
            if len(head) < 8:
                return f"it ends inside a box header at byte {pos}"
            length, kind = int.from_bytes(head[:4], "big"), head[4:8]
            if length == 1:
                large = f.read(8)
                length = int.from_bytes(large, "big") if len(large) == 8 else 0
            elif length == 0:
                length = size - pos
            if length < 8 or pos + length > size:
                return f"it is cut short (its {kind.decode('latin-1')!r} box ends past the file's end)"
            seen.add(kind)
            pos += length
    if b"ftyp" not in seen or b"moov" not in seen:
        return "it has no 'moov' box (the index players need)"
    return None


class _FfmpegPipe:
    """ffmpeg encoding raw RGB frames from a pipe into an H.264 MP4, its exit status checked.

    ffmpeg runs in a session of its own, so that the terminal's Ctrl-C reaches only
    Python, which then stops it (:meth:`kill`); its messages go to a temporary
    file, read for the error when it fails.
    """

    def __init__(self, path: Path, width: int, height: int, fps: float, shown: Path) -> None:
        import imageio_ffmpeg

        self.shown = shown  # the path the user asked for, for messages
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-f", "rawvideo", "-vcodec", "rawvideo", "-s",
               f"{width}x{height}", "-pix_fmt", "rgb24", "-r", str(Fraction(fps).limit_denominator()), "-i", "-",
               "-an", "-vcodec", "libx264", "-pix_fmt", "yuv420p", "-crf", "15"]
        if width % 16 or height % 16:  # as imageio's writer: sizes of whole macro blocks
            cmd += ["-vf", f"scale={width + (-width) % 16}:{height + (-height) % 16}"]
        cmd += ["-v", "error", str(path)]
        self.size = (height, width)
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._log,
                                     start_new_session=True)

    def write(self, frame: np.ndarray) -> None:
        if frame.shape != self.size + (3,):
            raise ValueError(f"video frames must all be {self.size + (3,)}, got {frame.shape}")
        try:
            with held_interrupts():  # a whole frame in the pipe, or none
                self.proc.stdin.write(np.ascontiguousarray(frame, dtype=np.uint8).tobytes())
        except OSError:  # BrokenPipeError: ffmpeg is gone
            raise self._failure() from None

    def finish(self) -> None:
        """Close the pipe and wait for ffmpeg; RecordingError unless it exited with status 0."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self.proc.wait()
        if self.proc.returncode != 0:
            raise self._failure()
        self._log.close()

    def _failure(self) -> RecordingError:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        status = self.proc.returncode
        if status < 0:
            name = _signal_name(-status)
            why = f"ffmpeg was killed by {name}" + (f" ({_SIGNAL_MEANING[name]})" if name in _SIGNAL_MEANING else "")
        else:
            why = f"ffmpeg exited with status {status}"
        said = self._last_message()
        if said:
            why += f": {said}"
        self._log.close()
        return RecordingError(f"recording {str(self.shown)!r} failed, {why}; the previous file there (if any) "
                              "was kept")

    def _last_message(self) -> str:
        try:
            self._log.seek(0)
            lines = [line.strip() for line in self._log.read().decode(errors="replace").splitlines() if line.strip()]
        except (OSError, ValueError):
            return ""
        return lines[-1][:300] if lines else ""

    def kill(self) -> None:
        """Stop ffmpeg at once (what it wrote is thrown away)."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self._log.close()


__all__ = ["VideoWriter", "VIDEO_SUFFIXES", "GifStream", "RecordingError", "mp4_problem"]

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


# Recordings begun and neither closed nor aborted. At exit they are aborted (ffmpeg killed, the
# temporary removed): a writer the program dropped on its way out (an interrupt's traceback kept it
# alive, or a reference cycle did) would otherwise leave ffmpeg to finish the temporary after Python.
_UNFINISHED: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _abort_unfinished() -> None:
    for writer in list(_UNFINISHED):
        writer.__del__()


class VideoWriter:
    """Streams ``(H, W, 3)`` uint8 frames into ``path`` (.mp4 or .gif), keeping every ``frame_skip``-th.

    ``fps`` is the playback rate of the kept frames. GIFs are large: the default
    keeps every third frame for them. Frames go to a temporary beside ``path``
    as they come (memory does not grow with the recording's length), which
    :meth:`close` renames onto ``path`` once the file is whole: for an MP4,
    ffmpeg exited with status 0 and the file's boxes are complete
    (:func:`mp4_problem`). Otherwise (ffmpeg killed by a file size limit, a full
    disk, ...) :meth:`add` or :meth:`close` raises :class:`RecordingError` (an
    ``OSError`` saying what failed) and ``path`` keeps what it held. An error
    inside ``with VideoWriter(...)``, :meth:`abort`, or a writer dropped
    unclosed stops ffmpeg and discards the temporary, so an interrupted
    recording never replaces a good one.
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
        self._ffmpeg: _FfmpegPipe | None = None  # .mp4
        self._gif: GifStream | None = None
        self._gif_file: BinaryIO | None = None
        self._count = 0
        self._target = AtomicFile(self.path)
        _UNFINISHED.add(self)

    @property
    def frames_held(self) -> int:
        """Frames this writer keeps in memory (a GIF's last one or two; none for mp4, which ffmpeg encodes)."""
        return 0 if self._gif is None else self._gif.frames_held

    def add(self, frame: np.ndarray) -> None:
        if self._target.done:
            raise RuntimeError(f"the recording {self.path} is closed")
        if self._count % self.frame_skip == 0:
            frame = np.asarray(frame, dtype=np.uint8)
            try:
                if self._suffix == ".mp4":
                    if self._ffmpeg is None:
                        if frame.ndim != 3 or frame.shape[2] != 3:
                            raise ValueError(f"video frames must be (H, W, 3) uint8, got shape {frame.shape}")
                        self._ffmpeg = _FfmpegPipe(self._target.tmp, frame.shape[1], frame.shape[0], self.fps,
                                                   self.path)
                    self._ffmpeg.write(frame)
                else:
                    if self._gif is None:
                        self._gif_file = open(self._target.tmp, "wb")
                        self._gif = GifStream(self._gif_file, 1000.0 / self.fps)
                    self._gif.append(frame)
            except RecordingError:
                self.abort()
                raise
        self._count += 1

    def close(self) -> Path:
        """Finish the file and rename it onto ``path``; a recording with no frame writes nothing.

        RecordingError (``path`` left as it was) where the file did not come out whole.
        """
        if self._target.done:
            return self.path
        _UNFINISHED.discard(self)
        try:
            self._finish_writers()
            if self._count and not self._target.direct:
                problem = mp4_problem(self._target.tmp) if self._suffix == ".mp4" else self._gif_problem()
                if problem:
                    raise RecordingError(f"recording {str(self.path)!r} failed: the file ffmpeg wrote is incomplete "
                                         f"({problem}); the previous file there (if any) was kept")
        except BaseException:
            self.abort()
            raise
        if self._count == 0:
            self._target.discard()
            return self.path
        return self._target.commit()

    def _gif_problem(self) -> str | None:
        size = os.path.getsize(self._target.tmp)
        with open(self._target.tmp, "rb") as f:
            head = f.read(6)
            f.seek(max(size - 1, 0))
            tail = f.read(1)
        if head != b"GIF89a" or tail != b";":
            return "it lacks the GIF header or trailer"
        return None

    def abort(self) -> None:
        """Stop and discard the recording: ``path`` keeps what it held before.

        Quick and not cut short by a second Ctrl-C: ffmpeg is killed (not left to
        finish a file that is thrown away) with interrupts held.
        """
        with held_interrupts():
            ffmpeg, self._ffmpeg = self._ffmpeg, None
            gif_file, self._gif_file = self._gif_file, None
            self._gif = None
            try:
                if ffmpeg is not None:
                    ffmpeg.kill()
            except OSError:
                pass
            finally:
                if gif_file is not None:
                    try:
                        gif_file.close()
                    except OSError:
                        pass
                self._target.discard()
                _UNFINISHED.discard(self)

    def _finish_writers(self) -> None:
        ffmpeg, self._ffmpeg = self._ffmpeg, None
        gif, self._gif = self._gif, None
        gif_file, self._gif_file = self._gif_file, None
        try:
            if ffmpeg is not None:
                try:
                    ffmpeg.finish()
                except BaseException:
                    ffmpeg.kill()
                    raise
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
        for _ in range(3):  # an interrupt landing just before abort() holds interrupts: once more
            if target is None or target.done:
                return
            try:
                self.abort()
            except BaseException:  # noqa: BLE001 - never an "Exception ignored" traceback from a finalizer
                pass
