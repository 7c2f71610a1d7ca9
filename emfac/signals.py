"""Stopping a run cleanly: SIGINT, SIGTERM and SIGHUP ask the trainer to stop after the update
in progress, with a checkpoint."""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from pathlib import Path


class Interrupted(Exception):
    """Training stopped on SIGINT/SIGTERM after writing a checkpoint."""

    def __init__(self, frames: int, run_dir: Path):
        super().__init__(f"interrupted at {frames} frames")
        self.frames, self.run_dir = frames, run_dir


# a closed terminal or a dropped ssh (SIGHUP) stops a run as Ctrl-C and SIGTERM do: with a
# checkpoint, instead of dying in the middle of writing the replay buffer
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, name))


@contextmanager
def stop_on_signals(trainer, abort=None, ignore_after_stop: bool = False):
    """SIGINT/SIGTERM/SIGHUP ask ``trainer`` to stop after the update in progress; a second one
    calls ``abort()`` (default: raise KeyboardInterrupt). Outside the main thread this does
    nothing. ``ignore_after_stop``: once stopped, leave both signals ignored instead of
    restoring the previous handlers (a process about to exit: Python's default handler
    would raise KeyboardInterrupt in whatever finalizer runs at exit, with a traceback).

    An exception raised from a signal handler lands wherever Python happens to be, and in a
    finalizer it is printed and swallowed; a command line tool should pass an ``abort`` that
    ends the process (``os._exit``): every file of a run is replaced atomically or flushed
    row by row, so nothing is left half-written.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        trainer.signals_received += 1
        if trainer.stop_requested:
            if abort is not None:
                abort()
            raise KeyboardInterrupt
        trainer.stop_requested = True

    old = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, h in old.items():
            stopped = ignore_after_stop and trainer.stop_requested
            signal.signal(sig, signal.SIG_IGN if stopped else h)
