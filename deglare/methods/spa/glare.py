"""Glare sums of spa (Algorithm 1 of Alam, Kaleem and Kelouwani (2024)): the sampled GSF ``g(dy, dx)``
(:class:`_Kernel`) and direct sums of it over point sources, footprints and whole images.
"""

from __future__ import annotations

import numpy as np

from simgen.camera.gsf import ParametricGSF, RadialTableGSF

_LUTS: dict = {}


def _radial_lut(gsf, ch, scale, max_r2):
    """``g`` at every integer squared radius ``0..max_r2`` (radially symmetric GSFs), cached."""
    key = (gsf.cache_key(), ch, float(scale))
    hit = _LUTS.get(key)
    if hit is not None and hit.size > max_r2:
        return hit
    r = np.sqrt(np.arange(max_r2 + 1, dtype=np.float64))
    lut = gsf.sample(r, np.zeros_like(r), ch, scale).astype(np.float64)
    if len(_LUTS) > 8:
        _LUTS.clear()
    _LUTS[key] = lut
    return lut


class _Kernel:
    """Sampled GSF ``g(dy, dx)`` at integer offsets: a squared-radius table when radial."""

    def __init__(self, gsf, ch, scale, H, W):
        self.gsf, self.ch, self.scale = gsf, ch, scale
        self.lut = None
        if isinstance(gsf, (ParametricGSF, RadialTableGSF)):
            # + margin: the exact windows of _image_glare_at reach 2 blocks past the frame
            self.lut = _radial_lut(gsf, ch, scale, (H - 1) ** 2 + (W - 1) ** 2 + 2 * 48 ** 2)

    def __call__(self, dy, dx):
        if self.lut is None:
            return self.gsf.sample(dy, dx, self.ch, self.scale)
        return self.lut[dy * dy + dx * dx]


def _point_glare_map(points, kern, H, W, step=4):
    """``sum_k R_k g(p - q_k)`` for point sources ``(q_k, R_k)``, on a ``step`` grid, H x W."""
    gy = np.arange(0, H, step)
    gx = np.arange(0, W, step)
    out = np.zeros((gy.size, gx.size))
    for (qy, qx), R in points:
        out += R * kern(gy[:, None] - int(qy), gx[None, :] - int(qx))
    return np.repeat(np.repeat(out, step, axis=0), step, axis=1)[:H, :W]


_WINDOWS: dict = {}


def _window_table(kern, block):
    """``g`` on the 3 x 3 tiles around a point at ``(a, b)`` within its ``block`` tile:
    ``table[a, b, i, j] = g(i - block - a, j - block - b)`` (the same numbers as the sampled
    GSF at those offsets), cached per kernel table."""
    key = (id(kern.lut), kern.lut.size, block)
    hit = _WINDOWS.get(key)
    if hit is not None and hit[0] is kern.lut:
        return hit[1]
    j = np.arange(3 * block)
    a = np.arange(block)
    dy = (j[None, :] - block - a[:, None])  # (a, i)
    t = kern(dy[:, None, :, None], dy[None, :, None, :])  # (a, b, i, j)
    if len(_WINDOWS) > 8:
        _WINDOWS.clear()
    _WINDOWS[key] = (kern.lut, t)
    return t


def _block_summary(image, block):
    """Tile sums and radiance-weighted (rounded) centroids of ``block x block`` tiles."""
    H, W = image.shape
    nby, nbx = -(-H // block), -(-W // block)
    pad = np.zeros((nby * block, nbx * block))
    pad[:H, :W] = image
    t = pad.reshape(nby, block, nbx, block)
    w = t.sum(axis=(1, 3))
    ys = np.arange(nby * block, dtype=np.float64).reshape(nby, block)
    xs = np.arange(nbx * block, dtype=np.float64).reshape(nbx, block)
    with np.errstate(invalid="ignore", divide="ignore"):
        cy = np.where(w > 0, np.einsum("aibj,ai->ab", t, ys) / w, 0.0)
        cx = np.where(w > 0, np.einsum("aibj,bj->ab", t, xs) / w, 0.0)
    return w, np.rint(cy).astype(np.int64), np.rint(cx).astype(np.int64)


def padded_image(H, W, block=16):
    """A zero frame for :func:`_image_glare_at` and the view of its ``H x W`` image part: write
    the image into the view and pass the frame as ``padded`` (no copy of the image)."""
    pad0 = np.zeros((H + 3 * block, W + 3 * block))
    return pad0, pad0[block:block + H, block:block + W]


def _image_glare_at(image, py, px, kern, block=16, super_block=64, chunk=256, padded=None):
    """``(g * image)(p) - g(0) image(p)`` at points ``p`` by direct summation on three levels:
    the pixels of the 3 x 3 ``block`` tiles around a point exactly, the other ``block`` tiles of
    the 3 x 3 ``super_block`` tiles around it at their radiance-weighted centroids, and the
    remaining ``super_block`` tiles at theirs (midpoint rule; relative error ~ (tile/distance)^2).
    ``padded``: the frame of :func:`padded_image` that ``image`` is the view of, or None.
    """
    H, W = image.shape
    r = super_block // block
    w1, cy1, cx1 = _block_summary(image, block)
    w2, cy2, cx2 = _block_summary(image, super_block)
    nz = w2.ravel() > 0
    out = _basis_column(py, px, cy2.ravel()[nz], cx2.ravel()[nz], w2.ravel()[nz], kern)
    g0 = float(kern(np.zeros(1, np.int64), np.zeros(1, np.int64))[0])
    out -= g0 * image[py, px]
    # zero-padded copies so that every neighbourhood has a fixed size
    if padded is None:
        padded, view = padded_image(H, W, block)
        view[...] = image
    pad0 = padded
    p1w, p1y, p1x = (np.pad(a, ((r, 2 * r), (r, 2 * r))) for a in (w1, cy1, cx1))
    p2w, p2y, p2x = (np.pad(a, 1) for a in (w2, cy2, cx2))
    j0 = np.arange(3 * block)
    table = _window_table(kern, block) if kern.lut is not None else None
    windows = np.lib.stride_tricks.sliding_window_view(pad0, (3 * block, 3 * block))
    j1 = np.arange(3 * r)
    j2 = np.arange(3)
    for i0 in range(0, py.size, chunk):
        y = py[i0:i0 + chunk].astype(np.int64)
        x = px[i0:i0 + chunk].astype(np.int64)
        by, bx, sy, sx = y // block, x // block, y // super_block, x // super_block
        # level 2: remove the 3 x 3 super tiles around the point
        ry, rx = (sy[:, None] + j2)[:, :, None], (sx[:, None] + j2)[:, None, :]
        acc = -(p2w[ry, rx] * kern(p2y[ry, rx] - y[:, None, None],
                                   p2x[ry, rx] - x[:, None, None])).sum(axis=(1, 2))
        # level 1: their tiles (rows (sy-1)r .. (sy+2)r-1), except the 3 x 3 around the point
        ry, rx = (sy[:, None] * r + j1)[:, :, None], (sx[:, None] * r + j1)[:, None, :]
        t = p1w[ry, rx] * kern(p1y[ry, rx] - y[:, None, None], p1x[ry, rx] - x[:, None, None])
        oy = (by - (sy - 1) * r)[:, None]
        ox = (bx - (sx - 1) * r)[:, None]
        keep = ~((np.abs(j1[None, :] - oy) <= 1)[:, :, None]
                 & (np.abs(j1[None, :] - ox) <= 1)[:, None, :])
        acc += (t * keep).sum(axis=(1, 2))
        # level 0: the pixels of the 3 x 3 tiles exactly (image rows (by-1)b .. (by+2)b-1);
        # the kernel's offsets there depend only on the point's place in its tile
        # (y mod b, x mod b): one of b^2 windows, tabled once per kernel
        if table is not None:
            acc += (windows[by * block, bx * block]
                    * table[y - by * block, x - bx * block]).sum(axis=(1, 2))
        else:
            ry = (by[:, None] * block + j0)[:, :, None]
            rx = (bx[:, None] * block + j0)[:, None, :]
            acc += (pad0[ry, rx] * kern(ry - block - y[:, None, None],
                                        rx - block - x[:, None, None])).sum(axis=(1, 2))
        out[i0:i0 + chunk] += acc
    return out


def _basis_column(py, px, fy, fx, fw, kern, chunk=2_000_000):
    """``sum_j fw_j g(p - f_j)`` at points ``p`` (direct summation of the sampled GSF)."""
    out = np.zeros(py.size, dtype=np.float64)
    step = max(1, chunk // max(py.size, 1))
    for j in range(0, fy.size, step):
        k = kern(py[:, None] - fy[None, j:j + step], px[:, None] - fx[None, j:j + step])
        out += k @ fw[j:j + step]
    return out
