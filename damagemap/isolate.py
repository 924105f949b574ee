"""Run a function in a child process, so that a crash inside a native library is an error, not an exit.

pymeshlab's midpoint subdivision once killed ``damagemap mesh`` with SIGSEGV (session 9): the user
saw "Segmentation fault" and an exit status of 139, with no word on which file or stage. The mesh
stage now runs through :func:`call_isolated`, which turns such a death into :class:`NativeCrash`,
a one-line message naming the work that died.

Contract:
    ``call_isolated(fn, *args, what=..., progress=None, **kwargs)`` returns ``fn(*args, **kwargs)``
    computed in a fresh interpreter (``python -c``, not ``multiprocessing``: nothing is forked, so
    a library that is not fork-safe, torch's thread pool included, cannot deadlock the child; and
    the caller's main script is not run again, which ``spawn`` does to scripts without a
    ``__main__`` guard and cannot do to ``python - <<EOF`` input).

    * ``fn`` is a module-level function of an importable module (pickled by its name; the child gets
      the caller's ``sys.path``); its arguments, result and exceptions must pickle.
    * An exception raised by ``fn`` is raised again here with its type and message. The child's
      traceback is attached as a note.
    * ``progress``: when given, ``fn`` is called with ``progress=`` a callable that forwards each
      call's single argument to this process's ``progress``.
    * A child that dies without answering (a signal, ``os._exit``) raises :class:`NativeCrash`.
      Anything the child wrote atomically (damagemap's writers) is either whole or absent.
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import traceback
from pathlib import Path
from typing import Any, Callable

_CHILD = "import sys; from damagemap.isolate import _serve; _serve(int(sys.argv[1]))"


class NativeCrash(RuntimeError):
    """The child process died without answering: a crash in native code (the message says how)."""


def _serve(fd: int) -> None:
    """The child's side: read (fn, args, kwargs) from stdin, answer through ``fd``."""
    with os.fdopen(fd, "wb") as out:
        def send(message: tuple) -> None:
            pickle.dump(message, out)
            out.flush()

        stdin = sys.stdin.buffer
        sys.path[:0] = [p for p in pickle.load(stdin) if p not in sys.path]
        try:
            fn, args, kwargs, forward_progress = pickle.load(stdin)
            if forward_progress:
                kwargs = dict(kwargs, progress=lambda value: send(("progress", value)))
            answer = ("ok", fn(*args, **kwargs))
        except BaseException as err:  # noqa: BLE001 - every failure goes back to the caller
            err.add_note("in the child process:\n" + "".join(traceback.format_exception(err)).rstrip())
            answer = ("error", err)
        try:
            send(answer)
        except Exception as err:  # the result or the exception does not pickle
            what = "the result" if answer[0] == "ok" else f"the exception {answer[1]!r}"
            send(("error", RuntimeError(f"{what} could not be sent back: {err}")))


def _death(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name} (a crash in native code)"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"ended with status {returncode} without an answer (its error output, if any, is above)"


def call_isolated(fn: Callable, *args: Any, what: str, progress: Callable[[Any], None] | None = None,
                  **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a child process (see the module docstring); ``what`` names the work
    in a :class:`NativeCrash` message, e.g. ``"meshing cloud.ply"``."""
    request = pickle.dumps((fn, args, kwargs, progress is not None))
    env = dict(os.environ)
    package_root = str(Path(__file__).resolve().parents[1])  # damagemap importable however the caller found it
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    read_fd, write_fd = os.pipe()
    try:
        child = subprocess.Popen([sys.executable, "-c", _CHILD, str(write_fd)], stdin=subprocess.PIPE,
                                 pass_fds=(write_fd,), env=env)
    finally:
        os.close(write_fd)  # only the child writes: the reader sees EOF when it ends
    answer = None
    try:
        with os.fdopen(read_fd, "rb") as messages:
            try:
                pickle.dump(list(sys.path), child.stdin)
                child.stdin.write(request)
                child.stdin.close()
            except BrokenPipeError:  # it died at start-up; the returncode below says how
                pass
            while answer is None:
                try:
                    kind, value = pickle.load(messages)
                except EOFError:
                    break
                if kind == "progress":
                    progress(value)
                else:
                    answer = (kind, value)
        child.wait()
    finally:
        if child.poll() is None:  # Ctrl-C or an error in progress(): do not leave the child running
            child.kill()
            child.wait()
    if answer is None:
        raise NativeCrash(f"{what}: the worker process was {_death(child.returncode)}")
    kind, value = answer
    if kind == "error":
        raise value
    return value
