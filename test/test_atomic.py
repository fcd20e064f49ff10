"""Atomic writes: the file appears whole or not at all; a failed write leaves the old file and no temporary."""

from __future__ import annotations

import os

import pytest

from objdepth_ros.atomic import atomic_path, write_bytes, write_text


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_writes_replace_and_leave_nothing_behind(tmp_path):
    target = tmp_path / "sub" / "report.json"
    assert write_text(target, "one") == target and target.read_text() == "one"
    write_bytes(target, b"two")
    assert target.read_bytes() == b"two" and _leftovers(target.parent) == []
    with atomic_path(tmp_path / "plot.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path  # same folder: os.replace is a rename
        tmp.write_bytes(b"png")
    assert (tmp_path / "plot.png").read_bytes() == b"png"


@pytest.mark.parametrize("error", [ValueError, KeyboardInterrupt])
def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path, error):
    target = tmp_path / "checkpoint.pt"
    target.write_bytes(b"old")
    with pytest.raises(error), atomic_path(target, fsync=True) as tmp:
        tmp.write_bytes(b"half")
        raise error("disk full")
    assert target.read_bytes() == b"old" and _leftovers(tmp_path) == []


def test_a_writer_that_writes_nothing_is_an_error_and_the_umask_applies(tmp_path):
    with pytest.raises(FileNotFoundError, match="did not create"), atomic_path(tmp_path / "x.txt"):
        pass
    assert list(tmp_path.iterdir()) == []
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "y.txt", "y")
    finally:
        os.umask(old)
    assert (tmp_path / "y.txt").stat().st_mode & 0o777 == 0o644  # not mkstemp's 0600
