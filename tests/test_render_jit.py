"""Kernel reuse across frames (simgen/render/convert.py jit_array, simgen/render/lights.py
set_lights): a frame's Dr.Jit kernels depend on the scene's structure only, so the next frame
of the same scene and size compiles nothing new. Checked by the kernels' hashes in
``dr.kernel_history()`` (the hash identifies the compiled kernel; Dr.Jit's on-disk cache
would hide a recompile from the ``cache_hit`` flag)."""

import numpy as np
import pytest

from simgen.render.convert import JIT_ALIGN, jit_array
from simgen.render.renderer import render_description, select_variant
from simgen.render.scenes import build_scene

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


@needs_jit
def test_second_frame_compiles_no_new_kernel():
    """Frames 0 and 1 of the tunnel (moving vehicles, new layout values) at 32x18, 2 spp, the
    renderer's defaults (spatial light sampling, denoiser): every kernel that frame 1 launches
    was launched by frame 0 already, i.e. it is reused from the in-memory cache.

    The BSDF cache is emptied first: BSDFs that an earlier render in this process left there
    (tunnel frame 2, say) are not built again in frame 0, so their construction kernels would
    show up as "new" in frame 1 although the process compiled them long before."""
    import drjit as dr

    from simgen.render import convert

    convert._BSDF_CACHE.clear()
    hist = []
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history_clear()
        for f in (0, 1):
            desc = build_scene("tunnel", f, 0)
            render_description(desc, 32, 18, 2, 0, f, VARIANT)
            hist.append(_jit_hashes(dr.kernel_history()))
    assert hist[1], "frame 1 launched no kernel"
    new = set(hist[1]) - set(hist[0])
    assert not new, f"frame 1 compiled {len(new)} kernel(s) that frame 0 did not use"


@needs_jit
def test_second_frame_compiles_no_new_kernel_after_an_earlier_objects_garbage():
    """The same two frames when a Mitsuba BSDF that an earlier scene built (not made opaque,
    as ``build_mitsuba`` alone leaves it) is garbage in a reference cycle, and the cyclic
    collector runs between the two frames (where it runs depends on the whole process's
    allocations: an order dependence). Dr.Jit traces each virtual call over every live BSDF
    of the process, so frame 0 traced that BSDF too and frame 1 did not: frame 1's
    path-tracing kernels were new, unless the renderer collects the garbage before it builds
    frame 0 (``convert.collect_unreachable``)."""
    import gc

    import drjit as dr
    import mitsuba as mi

    from simgen.render import convert
    from simgen.render.scenes.model import Material

    mi.set_variant(VARIANT)
    convert._BSDF_CACHE.clear()
    cycle = [convert._bsdf(mi, Material("plastic", (0.3, 0.2, 0.1), alpha=0.2), False)]
    convert._BSDF_CACHE.clear()
    cycle.append(cycle)
    del cycle
    hist = []
    enabled = gc.isenabled()
    gc.disable()  # the collector runs where this test says: between the frames
    try:
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            dr.kernel_history_clear()
            for f in (0, 1):
                desc = build_scene("tunnel", f, 0)
                render_description(desc, 32, 18, 2, 0, f, VARIANT)
                hist.append(_jit_hashes(dr.kernel_history()))
                gc.collect()
    finally:
        if enabled:
            gc.enable()
    assert hist[1], "frame 1 launched no kernel"
    new = set(hist[1]) - set(hist[0])
    assert not new, f"frame 1 compiled {len(new)} kernel(s) that frame 0 did not use"
