"""Atomic writes: an output file either appears whole or not at all (and ``read_json``, their reader).

``atomic_path(dest)`` yields a temporary path in the same folder; on success it is renamed over
``dest`` (``os.replace`` is atomic on POSIX within a filesystem); on any exception it is removed.
The file gets the mode a plain ``open`` would give it (0o666 less the umask), not mkstemp's 0600.
``staged_dir(dest)`` does the same for a set of files written together (the outputs of one verb).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_path(dest: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``dest``; rename it to ``dest`` if the block succeeds."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=suffix or dest.suffix, dir=dest.parent)
    os.fchmod(fd, new_file_mode())  # mkstemp's 0600 would make every output private to its writer
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, dest)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def new_file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: 0o666 less the process umask (read from
    /proc on Linux, so that the umask is never changed, even for a moment, under other threads)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def write_text(dest: str | Path, text: str) -> None:
    with atomic_path(dest) as tmp:
        tmp.write_text(text, encoding="utf-8")


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; a missing, undecodable or malformed file raises a one-line InputError."""
    from damagemap.errors import InputError

    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("file not found", path) from None
    except json.JSONDecodeError as err:
        raise InputError(f"not valid JSON ({err})", path) from None
    except UnicodeDecodeError:
        raise InputError("not valid JSON (not UTF-8 text)", path) from None


def write_json(dest: str | Path, obj: Any) -> None:
    write_text(dest, json.dumps(obj, indent=2, allow_nan=False) + "\n")


@contextlib.contextmanager
def staged_dir(dest: str | Path) -> Iterator[Path]:
    """Yield an empty staging folder; on success move each file in it into ``dest``.

    Files are moved one by one with ``os.replace`` only after the whole block succeeded, so a
    failure leaves ``dest`` as it was (no partial set of outputs).
    """
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".staging-", dir=dest))
    try:
        yield stage
        for item in sorted(stage.rglob("*")):
            target = dest / item.relative_to(stage)
            if item.is_dir():
                target.mkdir(parents=True, exist_ok=True)
            else:
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(item, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
