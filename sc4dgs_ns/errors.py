"""User-facing errors: one exception type for expected bad input, printed as one line without a traceback."""

from __future__ import annotations

import sys
from types import TracebackType


class InputError(ValueError):
    """Bad input a user can fix. The message names the file or option and the fix, on one line."""


INTERRUPTED_EXIT_STATUS = 130
"""Exit status of a run stopped with Ctrl-C (128 + SIGINT), as shells report it."""


def _excepthook(
    exc_type: type[BaseException], exc: BaseException, tb: TracebackType | None, _previous=sys.excepthook
) -> None:
    if isinstance(exc, InputError):
        print(f"error: {exc}", file=sys.stderr)
        return
    if isinstance(exc, KeyboardInterrupt):
        print("interrupted", file=sys.stderr)
        return
    _previous(exc_type, exc, tb)


def _interrupt_handler(signum: int, frame: object) -> None:
    print("interrupted", file=sys.stderr, flush=True)
    raise SystemExit(INTERRUPTED_EXIT_STATUS)


def install_interrupt_handler() -> None:
    """Make Ctrl-C print ``interrupted`` and exit with status 130 in processes whose main we do not own (ns-train
    catches ``KeyboardInterrupt`` itself, prints its traceback and exits 0). It raises ``SystemExit`` instead,
    which ``except KeyboardInterrupt`` lets through while ``finally`` blocks (our writers' clean-up, nerfstudio's
    profiler flush) still run. Installed from the main thread only, and only over Python's default handler."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupt_handler)


def install_excepthook() -> None:
    """Make an uncaught :class:`InputError` or Ctrl-C print one line (used for ns-train & co., whose main we do not
    own). The process still exits with status 1, as for any uncaught exception.
    """
    if sys.excepthook is not _excepthook:
        _excepthook.__defaults__ = (sys.excepthook,)
        sys.excepthook = _excepthook


def run_cli(main, *args, **kwargs) -> None:
    """Run a CLI main function: an :class:`InputError` becomes ``error: ...`` on stderr and exit status 2, Ctrl-C
    becomes ``interrupted`` and exit status 130 (temporary files are removed on the way out by their writers)."""
    try:
        main(*args, **kwargs)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        raise SystemExit(INTERRUPTED_EXIT_STATUS) from None
