"""Output at the level of file descriptors: keep C libraries' prints off stdout.

Solvers written in C (SCIP, SoPlex, SCS, Clarabel's Rust core) may print to file
descriptors 1 and 2 directly, past Python's ``sys.stdout``; under ``--json`` one such line
makes stdout invalid JSON. :func:`quiet_c_output` silences both descriptors around a solver
call; :func:`stdout_for_python_only` (used by the ``csc`` command for its whole run) points
descriptor 1 at stderr and gives Python's ``sys.stdout`` the real stdout, so only what the
command prints itself reaches it. Both flush C's stdio buffers (``fflush(NULL)``) before
they restore a descriptor, so buffered C output cannot leak out afterwards.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library handle (not POSIX)
        pass


def _flush_python() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()


@contextlib.contextmanager
def quiet_c_output(fds: tuple[int, ...] = (1, 2)):
    """Send the C-level file descriptors ``fds`` (default stdout and stderr) to /dev/null
    for the duration; a descriptor that is not open is left alone."""
    _flush_python()
    saved: list[tuple[int, int]] = []
    try:
        null = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        yield
        return
    try:
        for fd in fds:
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:
                continue
            os.dup2(null, fd)
        yield
    finally:
        _flush_c_stdio()
        for fd, copy in reversed(saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)


@contextlib.contextmanager
def stdout_for_python_only():
    """For the duration, file descriptor 1 is a copy of stderr (anything a C library
    writes there goes to stderr) and ``sys.stdout`` writes to the real stdout.

    When ``sys.stdout`` is not the process's descriptor 1 (a test's capture, a redirect
    in Python) it is left as it is: descriptor 1 still goes to stderr.
    """
    _flush_python()
    try:
        real = os.dup(1)
    except OSError:  # no stdout at all
        yield
        return
    try:
        attached = sys.stdout is not None and sys.stdout.fileno() == 1
    except (AttributeError, OSError, ValueError):
        attached = False
    old = sys.stdout
    try:
        os.dup2(2, 1)
    except OSError:
        os.close(real)
        yield
        return
    stream = None
    if attached:
        stream = open(real, "w", buffering=1 if old.line_buffering else -1,
                      encoding=old.encoding, errors=old.errors, closefd=False)
        sys.stdout = stream
    try:
        yield
    finally:
        _flush_python()
        _flush_c_stdio()
        if stream is not None:
            sys.stdout = old
            stream.close()
        os.dup2(real, 1)
        os.close(real)
