"""The command line's signal handling: SIGINT and SIGTERM raised in the main thread, once, until handled.

:func:`install_handlers` before the work, :func:`mark_caught` once the interrupt
is caught, :func:`restore_handlers` on the way out (:func:`training.cli.main`).
"""

from __future__ import annotations

import signal
import sys

__all__ = ["install_handlers", "mark_caught", "restore_handlers"]


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that partly written outputs are removed on the way out."""


# The interrupt asked for (KeyboardInterrupt or _Terminated) until main has handled it. C code can
# clear an exception raised in a Python callback it runs (numpy's probing of an operand's attributes
# does), and a signal's handler runs in whatever Python code is next; so the interrupt is raised
# again every _RETRY_S (SIGALRM) while no interrupt is being handled (sys.exc_info(): the clean-up
# on the way out, in except and finally blocks, is never cut short).
_pending: list[type[BaseException]] = []
_RETRY_S = 0.5
# Set once main has caught the interrupt: from then on further SIGINTs, SIGTERMs and retries raise
# nothing, so the clean-up on the way out (finalizers removing temporaries) is never cut short.
_caught: list[bool] = []


def _interrupt(kind: type[BaseException]) -> None:
    if _caught:
        return
    if not _pending:
        _pending.append(kind)
        if _CAN_RETRY:
            signal.setitimer(signal.ITIMER_REAL, _RETRY_S, _RETRY_S)
    elif isinstance(sys.exc_info()[1], (KeyboardInterrupt, _Terminated)):
        return  # a second Ctrl-C while the first is being handled: the clean-up on the way out goes on
    raise kind()


def _on_sigterm(signum, frame):
    _interrupt(_Terminated)


def _on_sigint(signum, frame):
    _interrupt(KeyboardInterrupt)


def _on_retry(signum, frame):
    if _pending and not _caught and not isinstance(sys.exc_info()[1], (KeyboardInterrupt, _Terminated)):
        raise _pending[0]()


_CAN_RETRY = hasattr(signal, "setitimer") and hasattr(signal, "SIGALRM")  # POSIX
_HANDLERS = {signal.SIGTERM: _on_sigterm, signal.SIGINT: _on_sigint,
             **({signal.SIGALRM: _on_retry} if _CAN_RETRY else {})}


def install_handlers() -> dict | None:
    """Install the handlers of SIGINT, SIGTERM (and the retry's SIGALRM); returns the ones they replace.

    ``None`` off the main thread, where signals stay as they are.
    """
    try:
        return {sig: signal.signal(sig, handler) for sig, handler in _HANDLERS.items()}
    except ValueError:  # not the main thread: signals stay as they are
        return None


def mark_caught() -> None:
    """The interrupt is caught: further SIGINTs, SIGTERMs and retries raise nothing."""
    _caught.append(True)


def restore_handlers(previous: dict | None, leaving: bool) -> None:
    """Put back the handlers :func:`install_handlers` replaced; ``leaving``: the program exits next.

    On the way out nothing more is raised: a signal now (even a first one, the
    command done) would only escape as a traceback.
    """
    _caught.append(True)
    if previous is not None:
        if _CAN_RETRY:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
        interrupted = bool(_pending)
        for sig, handler in previous.items():
            if interrupted and leaving and sig in (signal.SIGINT, signal.SIGTERM):
                # The program (not a caller's main(argv)) is on its way out after an interrupt:
                # another Ctrl-C there would only turn the one-line exit into a traceback.
                handler = signal.SIG_IGN
            signal.signal(sig, handler)
    _pending.clear()
    _caught.clear()
