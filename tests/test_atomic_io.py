"""Atomic writes: the final file appears only on success and is readable as the umask allows."""

import os
import stat
import subprocess
import sys

import pytest

from simgen.io import atomic


def test_atomic_write_mode_follows_umask(tmp_path):
    # a child process with a known umask, so the expectation does not depend on this process's
    code = ("import os, sys; os.umask(0o022); from simgen.io import atomic; "
            "atomic.write_text(sys.argv[1], 'x'); "
            "open(sys.argv[2], 'w').write('x')")
    a, b = tmp_path / "atomic.txt", tmp_path / "plain.txt"
    subprocess.run([sys.executable, "-c", code, str(a), str(b)], check=True)
    assert stat.S_IMODE(a.stat().st_mode) == 0o644
    assert stat.S_IMODE(a.stat().st_mode) == stat.S_IMODE(b.stat().st_mode)


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert not target.exists()
    assert os.listdir(tmp_path) == []
