"""Aggregated channel features (Dollar, Appel, Belongie, Perona, "Fast feature pyramids for object
detection", IEEE PAMI 36(8), 2014): LUV colour, normalised gradient magnitude and 6 orientation
channels of the gradient magnitude, each averaged over ``SHRINK`` x ``SHRINK`` pixel cells and
smoothed with a [1 2 1]/4 filter. Colour is the LUV of the cell-averaged RGB; gradients are those
of the encoded luma. Computed exactly at every pyramid scale (no power-law
approximation; the images are small).
"""

from __future__ import annotations

import numpy as np

SHRINK = 4
N_ORIENT = 6
N_CHANNELS = 4 + N_ORIENT
_NORM_RADIUS = 5
_NORM_CONST = 0.005


def channels(image: np.ndarray, clean: bool = False) -> np.ndarray:
    """``(H // SHRINK, W // SHRINK, N_CHANNELS)`` float32 channel map of an encoded RGB image in
    [0, 1] (float) or uint8; a grey image is taken as R = G = B. ``clean``: the image is
    already finite float32 in [0, 1] (skips the clean-up)."""
    import cv2

    img = np.asarray(image)
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / 255.0
    if not (clean and img.dtype == np.float32):
        img = np.clip(np.nan_to_num(img.astype(np.float32)), 0.0, 1.0)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    img = img[:, :, :3]
    h, w = (img.shape[0] // SHRINK) * SHRINK, (img.shape[1] // SHRINK) * SHRINK
    img = np.ascontiguousarray(img[:h, :w])
    size = (w // SHRINK, h // SHRINK)
    # colour: CIELUV of the cell-averaged RGB (colour needs no more than cell resolution)
    rgb_cells = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    luv = cv2.cvtColor(rgb_cells, cv2.COLOR_RGB2Luv)
    colour = [luv[:, :, 0] / 100.0, (luv[:, :, 1] + 88.0) / 270.0, (luv[:, :, 2] + 134.0) / 270.0]
    # gradients of the encoded luma (Rec.601 weights)
    L = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    planes = []
    gx = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(L, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    k = 2 * _NORM_RADIUS + 1
    smooth = cv2.blur(mag, (k, k), borderType=cv2.BORDER_REFLECT)
    mag = mag / (smooth + _NORM_CONST)
    planes.append(mag)
    bins = (ang * (N_ORIENT / np.pi)).astype(np.int32)  # 0 .. 2 N_ORIENT (angle in [0, 2 pi])
    bins[bins >= N_ORIENT] -= N_ORIENT
    bins[bins >= N_ORIENT] = N_ORIENT - 1
    for b in range(N_ORIENT):
        planes.append(mag * (bins == b))
    kern = np.array([[0.25, 0.5, 0.25]], np.float32)
    small = colour + [cv2.resize(p.astype(np.float32), size, interpolation=cv2.INTER_AREA)
                      for p in planes]
    small = [cv2.sepFilter2D(p.astype(np.float32), -1, kern, kern, borderType=cv2.BORDER_REFLECT)
             for p in small]
    agg = np.stack(small, axis=2)
    return agg.reshape(h // SHRINK, w // SHRINK, N_CHANNELS).astype(np.float32)
