"""Check that a change to the camera stage leaves its captures unchanged, bit for bit.

``dump`` writes the captures of the checkout on ``PYTHONPATH`` to an ``.npz``: every profile in
``cameras/`` on a small synthetic HDR scene (noisy captures in 7 TF / white-balance / bit-depth
cases and an ideal one), plus ``--full`` a 1936x1096 scene through ids_ui3860cp at 7 exposures
from dark to heavily clipped. ``compare`` reports every array that differs between two dumps
(fraction of values and largest difference); exit status 1 on any difference.

Usage::

    PYTHONPATH=/path/to/old python scripts/compare_captures.py dump old.npz [--full]
    PYTHONPATH=/path/to/new python scripts/compare_captures.py dump new.npz [--full]
    python scripts/compare_captures.py compare old.npz new.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

FIELDS = ("linear", "encoded", "code", "raw", "saturated")
CASES = [(0.5, None, None), (5.0, "gamma", None), (50.0, "log", "none"),
         (5.0, "srgb", [1.5, 1.0, 2.0]), (20.0, "pq", None), (2.0, "hlg", None),
         (3.0, "linear", None)]


def scene(H: int, W: int, seed: int = 3) -> np.ndarray:
    """A textured dim scene (0.5-3.5) with a street-lamp disc (3e4) and a headlamp (1e6)."""
    rng = np.random.default_rng(seed)
    rad = (0.5 + 3 * rng.random((H, W, 3))).astype(np.float32)
    yy, xx = np.mgrid[:H, :W]
    r = max(2, H // 40)
    rad[(yy - H // 4) ** 2 + (xx - W // 4) ** 2 <= (2 * r) ** 2] = 3e4
    rad[(yy - 2 * H // 3) ** 2 + (xx - 2 * W // 3) ** 2 <= r * r] = 1e6
    return rad


def dump(out: str, full: bool) -> int:
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile

    res = {}
    rad = scene(150, 222)
    for path in sorted(Path("cameras").glob("*.toml")):
        cam = Camera(load_profile(path.stem))
        opt = cam.optical_image(rad)
        for i, (t, tf, wb) in enumerate(CASES):
            for bits in (None, 16):
                c = cam.capture(opt, t, tf=tf, seed=7, white_balance=wb, bits=bits)
                res.update({f"{path.stem}/{i}/{bits}/{f}": getattr(c, f) for f in FIELDS})
        c = cam.capture(opt, 5.0, ideal=True)
        res.update({f"{path.stem}/ideal/{f}": getattr(c, f) for f in FIELDS})
    if full:
        cam = Camera(load_profile("ids_ui3860cp"))
        opt = cam.optical_image(scene(1096, 1936))
        res["full/optical"] = opt
        sat = cam.profile.sensor.saturation_dn
        k1 = float(np.max(cam.raw_mean(opt, 1.0)))
        for j, t in enumerate(np.geomspace(0.5 * sat / k1, 1e4 * sat / k1, 7)):
            c = cam.capture(opt, float(t), tf="gamma", seed=1)
            res.update({f"full/{j}/{f}": getattr(c, f) for f in FIELDS})
    np.savez(out, **res)
    print(f"{len(res)} arrays -> {out}")
    return 0


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    bad = sorted(set(a.files) ^ set(b.files))
    for k in bad:
        print("only in one:", k)
    for k in sorted(set(a.files) & set(b.files)):
        x, y = a[k], b[k]
        if x.dtype != y.dtype or x.shape != y.shape:
            print(f"{k}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}")
            bad.append(k)
        elif not np.array_equal(x, y):
            d = np.abs(x.astype(np.float64) - y.astype(np.float64))
            print(f"{k}: {(x != y).mean():.2e} of the values differ, by up to {d.max():.3g}")
            bad.append(k)
    print(f"{len(a.files)} arrays, {len(bad)} differ")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("out")
    d.add_argument("--full", action="store_true")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = ap.parse_args(argv)
    return dump(args.out, args.full) if args.cmd == "dump" else compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
