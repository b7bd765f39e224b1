"""How every process of the stack stops: SIGINT or SIGTERM asks it to stop (its loop ends, its files
are written, its session closed), and a watchdog ends it STOP_WITHIN s later whatever its threads are
doing.

Why a watchdog and not only a Python handler: CPython runs a signal's handler in the main thread,
between bytecodes. A main thread blocked in native code (a Zenoh call waiting on a futex, a join, a read
retried after EINTR) never gets there, and the process ignores SIGTERM for as long as that lasts; the
launcher's SIGKILL would hide it, a user's `kill` would not. So the C-level handler also writes the
signal's number to a pipe (`signal.set_wakeup_fd`), and a daemon thread blocked on that pipe (its read
releases the GIL) sets the stop itself and, if the process is still there STOP_WITHIN s later, prints
every thread's stack to stderr (the node's log: what it was stuck in) and exits with 128 + the signal's
number, the shell's code for "ended by that signal"."""

from __future__ import annotations

import faulthandler
import logging
import os
import select
import signal
import sys
import threading
from typing import Callable

STOP_WITHIN = 4.0  # s from SIGINT/SIGTERM to the process's end, clean or not: within the launcher's
# stop_timeout (5 s by default), so a stuck process says where it was stuck before the SIGKILL
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


_stops: list[Callable[[], None]] = []  # what a stop signal calls: each node's stop (a composed process has several)


def stop_on_signals(stop: Callable[[], None], name: str, within: float = STOP_WITHIN) -> None:
    """SIGINT and SIGTERM call `stop` (thread-safe: it sets events), and end the process `within` s later
    if it has not ended by then. From the main thread, before the process's loop; a second call adds its
    `stop` to the first's (the watchdog is the process's, one), once (the simulator's loop runs before
    its Node.run, which asks again for the same stop)."""
    if stop in _stops:
        return
    _stops.append(stop)
    if len(_stops) > 1:
        return
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)  # the C handler must never block
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda *_: _stop_all())
    signal.set_wakeup_fd(write_end, warn_on_full_buffer=False)
    threading.Thread(target=_watch, args=(read_end, name, within), name="stop-watchdog", daemon=True).start()


def _stop_all() -> None:
    for stop in list(_stops):
        stop()


def _watch(read_end: int, name: str, within: float) -> None:
    """The watchdog's thread: wait for a stop signal, ask for the stop, then end the process after `within`."""
    while True:
        got = os.read(read_end, 64)
        signals = [s for s in got if s in STOP_SIGNALS]
        if signals:
            break
    signum = signals[0]
    _stop_all()  # the main thread may be where its handler cannot run
    select.select([], [], [], within)  # a plain wait: nothing here may be woken early by the signals to come
    sys.stderr.write(f"{name}: did not stop within {within:g} s of {signal.Signals(signum).name}; "
                     f"its threads were:\n")
    sys.stderr.flush()
    faulthandler.dump_traceback(all_threads=True)
    os._exit(128 + signum)


def end_process(code: int | str | None) -> None:
    """End the process with `code` (as sys.exit takes it) once its own work is done: the standard
    streams and the log flushed, then os._exit, skipping the interpreter's teardown. Zenoh's native
    threads can still be winding a closed session down at that teardown, and one of them reaching for
    the interpreter then is unwound by glibc, which aborts the process ("FATAL: exception not
    rethrown", SIGABRT) after a run that went well. Nothing is lost: every thread of the stack is a
    daemon (the teardown would not wait for one either) and every file is closed by its owner first."""
    if isinstance(code, str):
        print(code, file=sys.stderr)
        code = 1
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe, a closed stream: nothing more to say there
            pass
    os._exit(0 if code is None else code)
