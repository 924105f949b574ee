"""damagemap.isolate: a function run in a child process gives back its result, its progress and its
exceptions, and a child killed inside native code becomes a one-line NativeCrash (CLI status 1)."""

from __future__ import annotations

import os
import signal

import pytest
import typer

from damagemap.errors import InputError
from damagemap.isolate import NativeCrash, call_isolated


def _work(n: int, *, scale: float = 1.0, progress=None) -> list[float]:
    for i in range(n):
        if progress is not None:
            progress(f"step {i}")
    return [i * scale for i in range(n)]


def _bad_input(path: str) -> None:
    raise InputError("PLY has no points", path)


def _segfault() -> None:
    os.kill(os.getpid(), signal.SIGSEGV)


def _exit_silently() -> None:
    os._exit(3)


def test_result_and_progress_come_back():
    seen = []
    assert call_isolated(_work, 3, scale=2.0, what="test", progress=seen.append) == [0.0, 2.0, 4.0]
    assert seen == ["step 0", "step 1", "step 2"]
    assert call_isolated(_work, 2, what="test") == [0.0, 1.0]  # no progress: none is passed


def test_exception_keeps_its_type_message_and_child_traceback():
    with pytest.raises(InputError) as info:
        call_isolated(_bad_input, "cloud.ply", what="meshing cloud.ply")
    assert str(info.value) == "cloud.ply: PLY has no points"
    assert "_bad_input" in "\n".join(info.value.__notes__)


@pytest.mark.parametrize("fn, death", [(_segfault, "killed by SIGSEGV"), (_exit_silently, "ended with status 3")])
def test_a_dead_child_is_a_native_crash(fn, death):
    with pytest.raises(NativeCrash) as info:
        call_isolated(fn, what="meshing cloud.ply")
    message = str(info.value)
    assert message.startswith("meshing cloud.ply: ") and death in message and "\n" not in message


def test_cli_prints_a_native_crash_as_one_line_with_status_1(capsys):
    from damagemap.cli_support import run_app

    app = typer.Typer()

    @app.command()
    def crash() -> None:
        call_isolated(_segfault, what="meshing cloud.ply")

    @app.command()
    def other() -> None:  # two commands, so typer keeps the command name on the command line
        pass

    with pytest.raises(SystemExit) as info:
        run_app(app, ["crash"])
    assert info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("damagemap: error: meshing cloud.ply:") and "SIGSEGV" in err and "\n" not in err
