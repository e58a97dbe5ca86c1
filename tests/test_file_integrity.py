"""Files the study writes: atomic writes with the usual permissions, stale partial files of dead
writers only, concurrent writers of one dataset or proxy recording, checksummed model files.

Each test writes under its own ``tmp_path``; the concurrency tests run two real processes.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ccrlib import paths
from ccrlib.paths import ROOT, atomic_write, remove_stale_partials


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


# =============================================================================================
# atomic_write
# =============================================================================================

@pytest.mark.parametrize("content", ["text é\n", b"\x00bytes", "callable"])
def test_atomic_write_gives_umask_permissions(tmp_path, umask_022, content):
    target = tmp_path / "sub" / "file.bin"
    if content == "callable":
        atomic_write(target, lambda tmp: Path(tmp).write_bytes(b"by a writer"))
        expected = b"by a writer"
    else:
        atomic_write(target, content)
        expected = content.encode() if isinstance(content, str) else content
    assert target.read_bytes() == expected
    assert _mode(target) == 0o644                      # not mkstemp's 0o600
    assert sorted(p.name for p in target.parent.iterdir()) == ["file.bin"]


def test_atomic_write_follows_another_umask(tmp_path):
    old = os.umask(0o002)
    try:
        atomic_write(tmp_path / "f", "x")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "f") == 0o664


def test_atomic_write_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "f.txt"
    atomic_write(target, "old")

    def half_then_crash(tmp):
        Path(tmp).write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half_then_crash)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.txt"]


def test_partial_file_name_carries_host_and_pid(tmp_path):
    seen = []

    def writer(tmp):
        seen.append(Path(tmp).name)
        Path(tmp).write_text("x")

    atomic_write(tmp_path / "f.npz", writer)
    host, pid, token = seen[0][len("f.npz."):-len(".partial")].split(".")
    assert host == paths._host() and int(pid) == os.getpid() and token


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid                 # reaped: no process has this id (until it is reused)


def test_remove_stale_partials_keeps_live_writers(tmp_path):
    target = tmp_path / "d.npz"
    host = paths._host()
    live = tmp_path / f"d.npz.{host}.{os.getpid()}.aa.partial"
    dead = tmp_path / f"d.npz.{host}.{_dead_pid()}.bb.partial"
    other_host = tmp_path / "d.npz.otherhost.1.cc.partial"
    legacy = tmp_path / "d.npz.k2j4x9.partial"                    # an older version's mkstemp name
    unrelated = tmp_path / "e.npz.otherhost.1.dd.partial"
    for p in (live, dead, other_host, legacy, unrelated):
        p.write_bytes(b"PK")
    removed = remove_stale_partials(target)
    assert sorted(removed) == sorted([dead, legacy])
    assert live.exists() and other_host.exists() and unrelated.exists()
    # an old partial file is stale whoever owns it (a PID can be reused; another host cannot be asked)
    past = time.time() - 2 * paths.STALE_PARTIAL_AGE_S
    os.utime(live, (past, past))
    os.utime(other_host, (past, past))
    assert sorted(remove_stale_partials(target)) == sorted([live, other_host])
    assert unrelated.exists()
