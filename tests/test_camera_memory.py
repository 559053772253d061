"""The camera stage turns NumPy's huge-page advice off while it runs and restores it after
(simgen.camera.memory): counted over nesting and threads."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import simgen.camera.model as model
from simgen.camera.memory import _switch, small_pages
from simgen.camera.profile import load_profile

try:
    from numpy._core import multiarray
except ImportError:  # NumPy < 2
    from numpy.core import multiarray


def advised() -> bool:
    return bool(multiarray._get_madvise_hugepage())


@pytest.fixture
def advice_on():
    before = multiarray._set_madvise_hugepage(True)
    yield
    multiarray._set_madvise_hugepage(before)


def test_numpy_has_the_switch():
    # a hard dependency: the installed NumPy exposes it (else small_pages would do nothing)
    assert _switch() is not None


def test_capture_runs_without_the_advice_and_restores_it(monkeypatch, advice_on):
    seen = []
    real = model.read_dn

    def spy(*a, **k):
        seen.append(advised())
        return real(*a, **k)

    monkeypatch.setattr(model, "read_dn", spy)
    cam = model.Camera(load_profile("ids_ui3860cp"), effects=[])
    rad = np.full((16, 24, 3), 5.0, np.float32)
    cam.sweep(rad, [1.0, 2.0, 4.0, 8.0], seed=1, threads=2)
    assert seen == [False] * 4
    assert advised()  # restored


def test_nested_and_concurrent_blocks_restore_only_at_the_end(advice_on):
    inside = threading.Barrier(2)
    leave = threading.Event()
    states = []

    def worker():
        with small_pages():
            inside.wait()
            leave.wait()

    t = threading.Thread(target=worker)
    t.start()
    with small_pages():
        with small_pages():
            inside.wait()
        states.append(advised())  # the inner block ended, the worker's still runs
    states.append(advised())  # ours ended, the worker's still runs
    leave.set()
    t.join()
    assert states == [False, False]
    assert advised()


def test_environment_keeps_numpys_default(monkeypatch, advice_on):
    monkeypatch.setenv("SIMGEN_NUMPY_HUGEPAGES", "1")
    with small_pages():
        assert advised()
