"""Helper script of ``tests/test_render_jit.py``, run in a fresh Python process: renders frames 0
and 1 of the tunnel at 32x18, 2 spp (the renderer's defaults otherwise) with Dr.Jit's kernel
history on, and prints one JSON line: ``{"frames": [[[hash, cache_hit, cache_disk], ...] for
each frame]}`` with the JIT kernels each frame launched from this (the main) thread.

``--garbage``: first leaves a Mitsuba BSDF (not made opaque) as garbage in a reference cycle and
runs the cyclic collector between the two frames only (the collector off otherwise), so that
the BSDF is alive when frame 0 would be built unless the renderer collects it first
(``convert.collect_unreachable``).

Usage: ``python tests/jit_two_frames.py [--garbage]`` with the repository root on
``PYTHONPATH``."""

from __future__ import annotations

import gc
import json
import sys


def main(argv: list) -> None:
    import drjit as dr
    import mitsuba as mi

    from simgen.render import convert
    from simgen.render.renderer import render_description, select_variant
    from simgen.render.scenes import build_scene
    from simgen.render.scenes.model import Material

    variant = select_variant()
    mi.set_variant(variant)
    garbage = "--garbage" in argv
    if garbage:
        cycle = [convert._bsdf(mi, Material("plastic", (0.3, 0.2, 0.1), alpha=0.2), False)]
        convert._BSDF_CACHE.clear()
        cycle.append(cycle)
        del cycle
        gc.disable()  # the collector runs where this script says: between the frames
    frames = []
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history_clear()
        for f in (0, 1):
            desc = build_scene("tunnel", f, 0)
            render_description(desc, 32, 18, 2, 0, f, variant)
            frames.append([[k["hash"], bool(k["cache_hit"]), bool(k["cache_disk"])]
                           for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT])
            if garbage:
                gc.collect()
    print(json.dumps({"variant": variant, "frames": frames}))


if __name__ == "__main__":
    main(sys.argv[1:])
