"""Atomic file output: a file is written whole to a temporary beside it, then renamed into place.

A crash, a kill or a full disk while a model, a JSON, a figure or a video is
being written then leaves the previous file (or none), never half of one:
``os.replace`` within one folder is atomic on POSIX and Windows. The temporary
keeps the target's suffix, so writers that pick a format by suffix (SB3's
``.save``, matplotlib's ``savefig``, imageio) see the same one.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["AtomicFile", "atomic_path", "write_text_atomic", "write_json_atomic", "check_writable_file",
           "check_writable_dir"]


class AtomicFile:
    """A temporary beside ``path`` (same folder, same suffix) that :meth:`commit` renames onto ``path``.

    For writers that live longer than one ``with`` block (a video written
    frame by frame); :func:`atomic_path` is the usual way in. :meth:`discard`
    removes the temporary, leaving ``path`` as it was.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Hidden, named after the target (so a leftover after a SIGKILL says whose it is),
        # random so that two writers of one path do not share it.
        self.tmp = self.path.with_name(f".{self.path.name}.{secrets.token_hex(4)}.tmp{self.path.suffix}")
        self.done = False

    def commit(self) -> Path:
        """Flush the temporary to disk and rename it onto ``path`` (the old file stays until then)."""
        if self.done:
            raise RuntimeError(f"{self.path} was already committed or discarded")
        try:
            fd = os.open(self.tmp, os.O_RDONLY)
        except FileNotFoundError:
            self.done = True
            raise FileNotFoundError(f"nothing was written to the temporary of {self.path}") from None
        try:
            os.fsync(fd)  # the data on disk before the name points at it
        finally:
            os.close(fd)
        if self.tmp.is_dir() and self.path.is_dir():
            # A folder (an RLlib checkpoint) cannot replace a non-empty one in one rename: the old
            # one steps aside first, so that one whole checkpoint is on disk at every moment.
            old = self.path.with_name(f".{self.path.name}.{secrets.token_hex(4)}.old")
            os.replace(self.path, old)
            os.replace(self.tmp, self.path)
            import shutil

            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.path)
        self.done = True
        try:  # the rename itself on disk: best effort (not every system opens folders)
            dir_fd = os.open(self.path.parent, os.O_RDONLY)
        except OSError:
            return self.path
        try:
            os.fsync(dir_fd)
        except OSError:
            pass
        finally:
            os.close(dir_fd)
        return self.path

    def discard(self) -> None:
        """Remove the temporary (if any); ``path`` is left untouched."""
        self.done = True
        try:
            self.tmp.unlink()
        except FileNotFoundError:
            pass
        except IsADirectoryError:
            import shutil

            shutil.rmtree(self.tmp, ignore_errors=True)


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path``, on an error it is removed.

    ``with atomic_path(out / "model.zip") as tmp: model.save(tmp)``. The folder
    is created if missing. Nothing is created at the temporary path: the
    writer makes it.
    """
    target = AtomicFile(path)
    try:
        yield target.tmp
    except BaseException:
        target.discard()
        raise
    try:
        target.commit()
    except BaseException:
        target.discard()
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """``Path(path).write_text(text)``, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json_atomic(path: str | os.PathLike, data: Any, **dumps_kwargs: Any) -> Path:
    """``data`` as JSON (``indent=2`` unless given) to ``path``, atomically; serialized before anything is written."""
    dumps_kwargs.setdefault("indent", 2)
    return write_text_atomic(path, json.dumps(data, **dumps_kwargs))


def _nearest_existing(path: Path) -> Path:
    here = path
    while not here.exists():
        if here.parent == here:
            break
        here = here.parent
    return here


def _check_dir_writable(folder: Path) -> str | None:
    """Why files cannot be made in ``folder`` (or its nearest existing ancestor), or ``None`` if they can."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        return f"{str(base)!r} is not a folder"
    # A real try, not os.access: root passes every access check, and read-only mounts fail late.
    probe = base / f".write-test.{secrets.token_hex(4)}"
    try:
        probe.touch(exist_ok=False)
        probe.unlink()
    except OSError as exc:
        return f"cannot write in {str(base)!r} ({exc.strerror or exc})"
    return None


def check_writable_file(path: str | os.PathLike) -> str | None:
    """Why ``path`` cannot be written as a file, or ``None`` if it can (nothing is created).

    For checking an output path before long work starts.
    """
    raw = os.fspath(path)
    path = Path(path)
    if path.is_dir() or raw.endswith(os.sep) or (os.altsep and raw.endswith(os.altsep)):
        return f"{raw!r} is a folder, not a file"
    return _check_dir_writable(path.parent)


def check_writable_dir(path: str | os.PathLike) -> str | None:
    """Why ``path`` cannot be used as an output folder, or ``None`` if it can (nothing is created)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        return f"{str(path)!r} is a file, not a folder"
    return _check_dir_writable(path)
