"""Large temporary arrays of the camera stage without transparent huge pages.

NumPy asks the kernel for transparent huge pages (``madvise(MADV_HUGEPAGE)``) on every array of
4 MiB or more (NumPy 1.20 release notes, "Use of madvise hugepages"; the kernel's
``Documentation/admin-guide/mm/transhuge.rst``). Where the kernel's THP ``defrag`` setting is
``madvise`` (this project's machine: ``/sys/kernel/mm/transparent_hugepage/defrag``), every first
touch of such a page may compact memory synchronously. A capture allocates and frees tens of
full-frame temporaries, so on a loaded machine that kernel time dominated it: a 20-capture
1936x1096 sweep took 19.0 s of CPU, 11.5 s of it system time, and 9.3-10.2 s (system 1.8-2.5 s)
with the advice off (load average 12, 2026-12-15; README, ``generate.py``). The arrays
themselves are the same, only the page size the kernel backs them with changes.

:func:`small_pages` turns NumPy's advice off while the camera stage runs and restores it after
(nesting and threads counted, so concurrent captures never restore it early). It uses NumPy's
private switch ``_set_madvise_hugepage`` (the one its ``NUMPY_MADVISE_HUGEPAGE`` environment
variable sets at import); where that is missing it does nothing. ``SIMGEN_NUMPY_HUGEPAGES=1``
keeps NumPy's default.
"""

from __future__ import annotations

import contextlib
import os
import threading

_LOCK = threading.Lock()
_DEPTH = 0
_SAVED = None


def _switch():
    try:
        from numpy._core import multiarray
    except ImportError:  # NumPy < 2
        from numpy.core import multiarray
    return getattr(multiarray, "_set_madvise_hugepage", None)


@contextlib.contextmanager
def small_pages():
    """Within the block, NumPy does not advise huge pages for new arrays (see the module)."""
    global _DEPTH, _SAVED
    setter = None if os.environ.get("SIMGEN_NUMPY_HUGEPAGES") == "1" else _switch()
    if setter is None:
        yield
        return
    with _LOCK:
        if _DEPTH == 0:
            _SAVED = setter(False)
        _DEPTH += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH -= 1
            if _DEPTH == 0:
                setter(bool(_SAVED))
