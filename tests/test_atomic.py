"""Atomic outputs: whole or absent, and readable as a plain ``open`` would have made them."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from damagemap.atomic import atomic_path, new_file_mode, staged_dir, write_json
from damagemap.scene import write_probability_png


@pytest.fixture(params=[0o022, 0o077, 0o002])
def umask(request):
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_outputs_get_the_mode_open_gives(tmp_path, umask):
    with open(tmp_path / "plain.txt", "w"):
        pass
    assert new_file_mode() == _mode(tmp_path / "plain.txt") == 0o666 & ~umask
    write_json(tmp_path / "a.json", {"x": 1})
    assert _mode(tmp_path / "a.json") == 0o666 & ~umask          # mkstemp alone gives 0600
    with staged_dir(tmp_path / "masks") as stage:
        write_probability_png(stage / "0000.png", np.zeros((4, 4)))
    assert _mode(tmp_path / "masks" / "0000.png") == 0o666 & ~umask


def test_a_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "out.ply") as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
