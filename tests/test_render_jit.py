"""Kernel reuse across frames (simgen/render/convert.py jit_array, simgen/render/lights.py
set_lights): a frame's Dr.Jit kernels depend on the scene's structure only, so the next frame
of the same scene and size compiles nothing new. Checked with ``dr.kernel_history()``: by the
kernels' hashes (the hash identifies the compiled kernel), and for the two-frame tests, run in
a fresh process, by ``cache_hit`` and ``cache_disk`` (Dr.Jit's on-disk cache would hide a
recompile from ``cache_hit`` alone)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simgen.render.convert import JIT_ALIGN, jit_array
from simgen.render.renderer import select_variant

REPO = Path(__file__).resolve().parent.parent
VARIANT = select_variant()
needs_jit = pytest.mark.skipif(VARIANT.startswith("scalar"),
                               reason="needs an llvm or cuda Mitsuba variant")


def _jit_hashes(hist) -> list:
    import drjit as dr

    return [k["hash"] for k in hist if k.get("type") == dr.KernelType.JIT]


@needs_jit
def test_jit_array_kernel_does_not_depend_on_the_host_address():
    """The same gather from buffers whose NumPy copies start at 0, 4, 16, 32 and 48 bytes past a
    JIT_ALIGN boundary compiles to one kernel (plain ``mi.Float(ndarray)`` maps the buffer and
    gives a packet gather only when it is 32-byte aligned), with the right values."""
    import drjit as dr
    import mitsuba as mi

    mi.set_variant(VARIANT)
    hashes, vals = set(), []
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        for off in (0, 4, 16, 32, 48):
            raw = np.zeros(8 * JIT_ALIGN, np.uint8)
            base = (-raw.ctypes.data) % JIT_ALIGN + off
            src = raw[base:base + 16].view(np.float32)
            src[:] = [1.0, 2.0, 3.0, 4.0]
            x = jit_array(mi.Float, src, np.float32)
            dr.make_opaque(x)
            s = jit_array(mi.Float, src[1:2], np.float32)  # a one-element (scalar) input
            dr.make_opaque(s)
            p = dr.gather(mi.Point2f, x, dr.arange(mi.UInt32, 6) % 2)
            y = p[0] * s + p[1]
            dr.eval(y)
            hashes.update(_jit_hashes(dr.kernel_history()))
            vals.append(np.array(y))
    assert len(hashes) == 1
    for v in vals:
        assert np.array_equal(v, np.array([4.0, 10.0] * 3, np.float32))


def _two_frames(*args) -> list:
    """Kernels of the tunnel's frames 0 and 1 rendered in a fresh Python process
    (``tests/jit_two_frames.py``): per frame, [hash, cache_hit, cache_disk] of each JIT kernel."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
    out = subprocess.run([sys.executable, str(REPO / "tests" / "jit_two_frames.py"), *args],
                         cwd=REPO, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])["frames"]


def _compiled_in_frame_1(frames) -> list:
    """Frame 1's kernels that were not in Dr.Jit's in-memory kernel cache when it launched them
    (compiled now, or loaded from the on-disk cache: ``cache_disk``), i.e. kernels that this
    process had not compiled before frame 1. In a fresh process that renders frame 0 and then
    frame 1 and nothing else, that is: frame 1 kernels that frame 0 did not compile."""
    return sorted({h for h, hit, disk in frames[1] if not hit or disk})


@needs_jit
def test_second_frame_compiles_no_new_kernel():
    """Frames 0 and 1 of the tunnel (moving vehicles, new layout values) at 32x18, 2 spp, the
    renderer's defaults (spatial light sampling, denoiser): every kernel that frame 1 launches
    was compiled by frame 0 already, i.e. it is reused from the in-memory cache.

    Run in a fresh Python process (``tests/jit_two_frames.py``) and judged by each frame-1
    launch's ``cache_hit`` / ``cache_disk``, not by comparing the two frames' hash sets in the
    test process, because both depend on process state: (1) Dr.Jit's flags, KernelHistory
    included, are per thread, and ``mi.load_dict`` (``parallel=True``, the default) builds some
    nested objects on Mitsuba's worker threads, whose launches the history then misses: a
    bitmap texture's two construction kernels (luminance mean, [0, 1] range check; 128x128)
    went unrecorded in 2 of 60 single-BSDF loads, and 20 runs of this file recorded 364-378
    kernels for frame 0 and 357-360 for frame 1 (2026-12-22); when every copy of a kernel
    went unrecorded in frame 0 and one copy was recorded in frame 1, the hash comparison
    reported it as new although frame 1 found it in the in-memory cache (all 7190 frame-1
    launches recorded in those runs were in-memory hits). (2) In the test process, kernels
    and cached BSDFs that earlier tests compiled and built would make an in-memory hit say
    nothing about frame 0; a fresh process has run nothing but frame 0 before frame 1."""
    frames = _two_frames()
    assert frames[0] and frames[1], "a frame launched no kernel"
    new = _compiled_in_frame_1(frames)
    assert not new, f"frame 1 compiled {len(new)} kernel(s) that frame 0 did not: {new}"


@needs_jit
def test_second_frame_compiles_no_new_kernel_after_an_earlier_objects_garbage():
    """The same two frames when a Mitsuba BSDF that an earlier scene built (not made opaque,
    as ``build_mitsuba`` alone leaves it) is garbage in a reference cycle, and the cyclic
    collector runs between the two frames (where it runs depends on the whole process's
    allocations: an order dependence). Dr.Jit traces each virtual call over every live BSDF
    of the process, so frame 0 traced that BSDF too and frame 1 did not: frame 1's
    path-tracing kernels were new, unless the renderer collects the garbage before it builds
    frame 0 (``convert.collect_unreachable``). In a fresh process for the reasons of
    :func:`test_second_frame_compiles_no_new_kernel` (and there an in-memory hit in frame 1
    can only come from frame 0)."""
    frames = _two_frames("--garbage")
    assert frames[0] and frames[1], "a frame launched no kernel"
    new = _compiled_in_frame_1(frames)
    assert not new, f"frame 1 compiled {len(new)} kernel(s) that frame 0 did not: {new}"
