"""Atomic file output: a file is written whole to a temporary beside it, then renamed into place.

A crash, a kill or a full disk while a model, a JSON, a figure or a video is
being written then leaves the previous file (or none), never half of one:
``os.replace`` within one folder is atomic on POSIX and Windows. The temporary
keeps the target's suffix, so writers that pick a format by suffix (SB3's
``.save``, matplotlib's ``savefig``, imageio) see the same one.

What is replaced, and what never is:

* a symlink is written through: the temporary goes beside the file it points
  at (followed to the end of a chain; a dangling link's target is created), and
  that file is replaced; the link stays a link;
* a target that exists and is neither a regular file nor a folder (a device
  such as ``/dev/null``, a FIFO, a socket) is written directly, as a plain
  ``open(path, "w")`` would: nothing in it can be replaced atomically, and it
  is never replaced by a regular file.

Output sets. Some outputs are several files that belong together (a model
with its ``training.json`` and ``curve.csv``): :class:`AtomicSet`
(:func:`atomic_files`) publishes them whole or not at all. Every member is
written to its own temporary first, so an error, a full disk or an
interrupt while they are written leaves the previous set as it was; then the
members are renamed onto their targets in one step with SIGINT, SIGTERM (and
SIGALRM, the command line's retry) held back (:func:`held_interrupts`), each
previous member kept by a hard link until the last rename, so a rename that
fails puts the previous set back. A member the new set does not have (a
``curve.csv`` of an earlier run) can be removed in the same step
(:meth:`AtomicSet.remove`). What no user-level design can stop, a SIGKILL or a
power cut inside that step (microseconds, no data written), can leave some
members renamed: the members are renamed in the order they were named, so
callers name the one whose presence marks the set complete (the model, which
carries its own record) last.

A folder of files published as one (a Minari dataset) is written as a hidden
temporary folder beside its target and renamed into place (:func:`publish_dir`).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import stat
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["AtomicFile", "AtomicSet", "atomic_path", "atomic_files", "held_interrupts", "publish_dir",
           "write_text_atomic", "write_json_atomic", "check_writable_file", "check_writable_dir"]

# SIGALRM too: the command line raises an interrupt again with it (training/cli.py).
_INTERRUPTS = {signal.SIGINT, signal.SIGTERM} | ({signal.SIGALRM} if hasattr(signal, "SIGALRM") else set())


@contextmanager
def held_interrupts() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGALRM held back for the block, delivered (their handlers run) as it ends.

    For short steps that must not be cut in the middle: the renames that publish
    an output set, the removal of temporaries on the way out, a frame written
    into ffmpeg's pipe. Two layers, as Python runs its signal handlers in the
    main thread whichever thread the signal reached: the signals are blocked in
    this thread, and each Python-level handler is swapped for one that only
    notes the signal (a signal that reached another thread, a torch or
    TensorBoard thread, would otherwise still run the handler inside the block);
    as the block ends the handlers are put back and run for what was noted.
    Where signals cannot be handled so (not POSIX, or not the main thread,
    which alone sets handlers) the block runs as it is.
    """
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []

    def note(signum, frame) -> None:
        noted.append(signum)

    swapped = {}
    held = signal.pthread_sigmask(signal.SIG_BLOCK, _INTERRUPTS)
    try:
        for sig in _INTERRUPTS:
            handler = signal.getsignal(sig)
            if callable(handler):
                swapped[sig] = handler
                signal.signal(sig, note)
        yield
    finally:
        for sig, handler in swapped.items():
            signal.signal(sig, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, held)  # what was blocked reaches the handlers put back
        for sig in dict.fromkeys(noted):
            if sig in swapped:
                swapped[sig](sig, None)


def _resolve(path: Path) -> Path:
    """``path``, or where a symlink there points (to the end of the chain; it may not exist yet)."""
    return Path(os.path.realpath(path)) if os.path.islink(path) else path


def _is_special(path: Path) -> bool:
    """Whether ``path`` exists and is neither a regular file nor a folder (a device, a FIFO, a socket)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


def _fsync_dir(folder: Path) -> None:
    try:  # the rename itself on disk: best effort (not every system opens folders)
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def _remove(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    except (IsADirectoryError, PermissionError):
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            raise


class AtomicFile:
    """A temporary beside ``path`` (same folder, same suffix) that :meth:`commit` renames onto ``path``.

    For writers that live longer than one ``with`` block (a video written
    frame by frame); :func:`atomic_path` is the usual way in. :meth:`discard`
    removes the temporary, leaving ``path`` as it was. A symlink at ``path`` is
    written through (its target is replaced); a device or a FIFO at ``path`` is
    written directly (:attr:`direct`: :attr:`tmp` is ``path`` itself, and
    commit and discard leave it be).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.target = _resolve(self.path)
        self.direct = _is_special(self.target)
        if self.direct:
            self.tmp = self.target
        else:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            # Hidden, named after the target (so a leftover after a SIGKILL says whose it is),
            # random so that two writers of one path do not share it.
            self.tmp = self.target.with_name(f".{self.target.name}.{secrets.token_hex(4)}.tmp{self.target.suffix}")
        self.done = False

    def _flush(self) -> None:
        try:
            fd = os.open(self.tmp, os.O_RDONLY)
        except FileNotFoundError:
            self.done = True
            raise FileNotFoundError(f"nothing was written to the temporary of {self.path}") from None
        try:
            os.fsync(fd)  # the data on disk before the name points at it
        finally:
            os.close(fd)

    def commit(self) -> Path:
        """Flush the temporary to disk and rename it onto ``path`` (the old file stays until then)."""
        if self.done:
            raise RuntimeError(f"{self.path} was already committed or discarded")
        if self.direct:
            self.done = True
            return self.path
        self._flush()
        if self.tmp.is_dir() and self.target.is_dir():
            # A folder (an RLlib checkpoint) cannot replace a non-empty one in one rename: the old
            # one steps aside first, so that one whole checkpoint is on disk at every moment.
            old = self.target.with_name(f".{self.target.name}.{secrets.token_hex(4)}.old")
            with held_interrupts():
                os.replace(self.target, old)
                os.replace(self.tmp, self.target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.target)
        self.done = True
        _fsync_dir(self.target.parent)
        return self.path

    def discard(self) -> None:
        """Remove the temporary (if any); ``path`` is left untouched."""
        self.done = True
        if self.direct:
            return
        with held_interrupts():  # a second Ctrl-C on the way out does not leave the temporary behind
            _remove(self.tmp)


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


class AtomicSet:
    """Files published together, whole or not at all (see the module's docstring).

    :meth:`path` gives the temporary a member is written to; :meth:`commit`
    renames every member onto its target in one step (interrupts held, the
    previous members put back if a rename fails); :meth:`discard` removes the
    temporaries. :func:`atomic_files` is the usual way in.
    """

    def __init__(self) -> None:
        self._files: dict[Path, AtomicFile] = {}
        self._removed: list[Path] = []
        self.done = False

    def path(self, target: str | os.PathLike) -> Path:
        """The temporary to write the member ``target`` to (the same one each time it is asked for)."""
        key = Path(target)
        if key not in self._files:
            self._files[key] = AtomicFile(key)
        return self._files[key].tmp

    def write_text(self, target: str | os.PathLike, text: str) -> Path:
        self.path(target).write_text(text)
        return Path(target)

    def write_json(self, target: str | os.PathLike, data: Any, **dumps_kwargs: Any) -> Path:
        dumps_kwargs.setdefault("indent", 2)
        return self.write_text(target, json.dumps(data, **dumps_kwargs))

    def write_csv(self, target: str | os.PathLike, rows: list[dict[str, Any]]) -> Path:
        """A member written as CSV: a header of the first row's keys, then one line per row."""
        import csv

        with self.path(target).open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        return Path(target)

    def remove(self, target: str | os.PathLike) -> None:
        """Remove ``target`` (if there is one) in the commit's step: a file of an earlier set this one lacks."""
        self._removed.append(Path(target))

    def commit(self) -> list[Path]:
        """Rename every member onto its target in one step; returns the members' paths.

        On any error (a member never written, a rename refused) the members
        already renamed are put back and the temporaries removed: the previous
        set stays, and the error is raised.
        """
        if self.done:
            raise RuntimeError("this set of files was already committed or discarded")
        files = list(self._files.values())
        try:
            for f in files:
                if not f.direct:
                    f._flush()
            self._rename_all(files)
        except BaseException:
            self.discard()
            raise
        self.done = True
        for f in files:
            f.done = True
        for folder in {f.target.parent for f in files}:
            _fsync_dir(folder)
        return [f.path for f in files]

    def _rename_all(self, files: list[AtomicFile]) -> None:
        renamed = [f for f in files if not f.direct]
        removed = [t for t in (_resolve(p) for p in self._removed if p not in self._files) if t.is_file()]
        undo: list[tuple[Path, Path | None, bool]] = []  # (target, where its previous version is, did it exist)
        kept: list[Path] = []
        with held_interrupts():
            try:
                for f in renamed:
                    existed = f.target.is_file()
                    backup = None
                    if existed:  # a hard link to the previous version: the target stays in place meanwhile
                        backup = f.target.with_name(f".{f.target.name}.{secrets.token_hex(4)}.old")
                        try:
                            os.link(f.target, backup)
                            kept.append(backup)
                        except OSError:
                            backup = None  # no hard links here: this member cannot be put back
                    os.replace(f.tmp, f.target)
                    undo.append((f.target, backup, existed))
                for target in removed:
                    aside = target.with_name(f".{target.name}.{secrets.token_hex(4)}.old")
                    os.replace(target, aside)
                    kept.append(aside)
                    undo.append((target, aside, True))
            except BaseException:
                for target, backup, existed in reversed(undo):  # the previous set back
                    try:
                        if backup is not None:
                            os.replace(backup, target)
                        elif not existed:
                            target.unlink()
                    except OSError:
                        pass
                raise
            finally:
                for backup in kept:
                    try:
                        backup.unlink()
                    except OSError:
                        pass

    def discard(self) -> None:
        """Remove every member's temporary; the targets are left as they were."""
        self.done = True
        with held_interrupts():
            for f in self._files.values():
                f.discard()


@contextmanager
def atomic_files() -> Iterator[AtomicSet]:
    """An :class:`AtomicSet` committed on a clean exit of the block, discarded on an error.

    ``with atomic_files() as files: model.save(files.path(out / "model.zip")); files.write_json(out / "training.json",
    record)``.
    """
    files = AtomicSet()
    try:
        yield files
    except BaseException:
        files.discard()
        raise
    files.commit()


def publish_dir(tmp: str | os.PathLike, target: str | os.PathLike) -> Path:
    """Rename the folder ``tmp`` onto ``target``, which must not exist (or be an empty folder): in one step.

    ``tmp`` is a folder written whole beside ``target`` (the same file system).
    FileExistsError where ``target`` is there already (and not empty).
    """
    tmp, target = Path(tmp), Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with held_interrupts():
        if target.exists() and (not target.is_dir() or any(target.iterdir())):
            raise FileExistsError(f"{str(target)!r} exists already")
        os.replace(tmp, target)
    _fsync_dir(target.parent)
    return target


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
    target = _resolve(path)
    if _is_special(target):  # a device or a FIFO: written directly (AtomicFile), not beside
        return None if os.access(target, os.W_OK) else f"{raw!r} cannot be opened for writing"
    return _check_dir_writable(target.parent)


def check_writable_dir(path: str | os.PathLike) -> str | None:
    """Why ``path`` cannot be used as an output folder, or ``None`` if it can (nothing is created)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        return f"{str(path)!r} is a file, not a folder"
    return _check_dir_writable(path)
