"""Full-size FFT GSF convolution against direct spatial convolution (scipy.signal.convolve2d).

References are independent of simgen.camera.convolve: the direct sum ``out[i] = sum_j img[j] g(i - j)``
over the full (2H-1) x (2W-1) kernel, and kernels written down by hand where possible.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import convolve2d

from simgen.camera.convolve import convolve, padded_shape
from simgen.camera.gsf import ExpTerm, KernelGSF, ParametricGSF, RadialTableGSF, load_gsf


def direct(img: np.ndarray, kern: np.ndarray) -> np.ndarray:
    """Direct spatial convolution with an odd (2H-1) x (2W-1) kernel, cropped to the image.

    For a kernel of odd size K, convolve2d(mode="same") keeps rows ``(K-1)//2 ..`` of the full
    output, so ``same[i] = sum_j img[j] * kern[i - j + (K-1)//2]``: the kernel's centre sample
    (index ``(K-1)//2 = H-1``) is offset 0 (checked in test_same_crop_alignment).
    """
    return convolve2d(img, kern, mode="same", boundary="fill", fillvalue=0.0)


def hand_kernel_exp(H, W, p1, p2, p3, p4):
    """The paper's g(r) = p1 delta + p2 exp(-p3 r^p4), sampled at integer offsets by hand."""
    dy = np.arange(-(H - 1), H)[:, None].astype(float)
    dx = np.arange(-(W - 1), W)[None, :].astype(float)
    r = np.sqrt(dy * dy + dx * dx)
    k = p2 * np.exp(-p3 * r**p4)
    k[H - 1, W - 1] += p1
    return k


def test_same_crop_alignment(rng):
    """A single source at (y0, x0) must give out[i, j] = kern[i - y0 + H-1, j - x0 + W-1] with an
    asymmetric kernel: checks the 'same' crop and convolution (not correlation) orientation."""
    H, W = 9, 12
    kern = rng.random((2 * H - 1, 2 * W - 1))
    img = np.zeros((H, W))
    y0, x0 = 2, 7
    img[y0, x0] = 1.0
    ref = direct(img, kern)
    by_hand = np.array([[kern[i - y0 + H - 1, j - x0 + W - 1] for j in range(W)] for i in range(H)])
    np.testing.assert_array_equal(ref, by_hand)
    out = convolve(img, KernelGSF(kern[:, :, None], "asym"))
    np.testing.assert_allclose(out, by_hand, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (5, 1), (8, 8), (13, 29), (64, 64), (37, 64)])
def test_random_images_match_direct(rng, shape):
    H, W = shape
    img = rng.random((H, W))
    gsf = ParametricGSF.exp(0.9, 0.05, 0.3, 0.6)
    kern = hand_kernel_exp(H, W, 0.9, 0.05, 0.3, 0.6)
    np.testing.assert_allclose(gsf.kernel(H, W), kern, rtol=1e-13, atol=0)
    ref = direct(img, kern)
    out = convolve(img, gsf)
    assert out.shape == (H, W) and out.dtype == np.float64
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=0)


def test_asymmetric_random_kernel_multichannel(rng):
    H, W, C = 31, 47, 3
    img = rng.random((H, W, C)).astype(np.float32)
    kern = rng.random((2 * H - 1, 2 * W - 1))
    out = convolve(img, KernelGSF(kern[:, :, None], "k"))
    assert out.shape == (H, W, C)
    for c in range(C):
        np.testing.assert_allclose(out[:, :, c], direct(img[:, :, c].astype(np.float64), kern),
                                   rtol=1e-5, atol=0)


def test_hdr_1e7_range_every_pixel(rng):
    """1e7:1 radiance with a short-range GSF: the darkest outputs stay ~1e-7 of the brightest.
    float32 FFTs fail this by orders of magnitude; the requirement is 1e-3 in every pixel."""
    H, W = 64, 64
    img = 1.0 + 0.5 * rng.random((H, W))  # dark textured background
    img[10, 12] = 1e7
    img[50, 40:43] = 3e6
    img[30, 60] = 1e7
    p = (0.95, 1e-3, 1.5, 1.0)
    gsf = ParametricGSF.exp(*p)
    ref = direct(img, hand_kernel_exp(H, W, *p))
    assert ref.max() / ref.min() > 1e6  # the output itself spans ~1e7:1
    out = convolve(img, gsf)
    rel = np.abs(out - ref) / ref
    assert rel.max() < 1e-3, rel.max()
    darkest = np.unravel_index(np.argmin(ref), ref.shape)
    assert rel[darkest] < 1e-3
    # and the fast path really is float64: a float32 input must not degrade it
    out32 = convolve(img.astype(np.float32), gsf)
    ref32 = direct(img.astype(np.float32).astype(np.float64), hand_kernel_exp(H, W, *p))
    assert (np.abs(out32 - ref32) / ref32).max() < 1e-3


def test_no_wrap_around_left_source_right_edge():
    """A source on the left edge lights the right edge by exactly g at distance W-1 (and a
    circular convolution without padding would give g at distance 1 there instead)."""
    H, W = 24, 40
    p = (0.5, 1.0, 0.5, 0.5)  # long tail: g(W-1) is a sizeable fraction of g(1)
    gsf = ParametricGSF.exp(*p)
    img = np.zeros((H, W))
    y0 = 11
    img[y0, 0] = 1000.0
    out = convolve(img, gsf)
    rows = np.arange(H)
    r = np.hypot(rows - y0, W - 1)
    expected = 1000.0 * p[1] * np.exp(-p[2] * r ** p[3])
    np.testing.assert_allclose(out[:, W - 1], expected, rtol=1e-9)
    # the column just left of the source (x = -1) does not exist: nothing may come back around
    assert abs(out[y0, W - 1] - 1000.0 * p[1] * np.exp(-p[2] * (W - 1) ** p[3])) < 1e-9
    wrapped = 1000.0 * p[1] * np.exp(-p[2] * 1.0)
    assert out[y0, W - 1] < 0.2 * wrapped
    # the same with a source at the top edge, seen at the bottom edge
    img = np.zeros((H, W))
    img[0, 5] = 1000.0
    out = convolve(img, gsf)
    r = np.hypot(H - 1, np.arange(W) - 5)
    np.testing.assert_allclose(out[H - 1], 1000.0 * p[1] * np.exp(-p[2] * r ** p[3]), rtol=1e-9)


def test_padded_shape_is_large_enough():
    for H, W in [(1, 1), (2, 3), (270, 480), (1096, 1936)]:
        P, Q = padded_shape(H, W)
        assert P >= 2 * H - 1 and Q >= 2 * W - 1


def test_flux_out_equals_flux_in_times_kernel_sum(rng):
    """Compact GSF (radial table, zero beyond r = 6) and sources >= 6 px from every edge: all
    scattered light stays in the frame, so sum(out) = sum(in) * sum(kernel)."""
    H, W = 40, 50
    gsf = RadialTableGSF((0.0, 1.0, 3.0, 6.0), ((0.8, 0.05, 0.01, 0.001),))
    img = np.zeros((H, W))
    img[6:H - 6, 6:W - 6] = rng.random((H - 12, W - 12)) * 100
    out = convolve(img, gsf)
    ksum = gsf.kernel(H, W).sum()
    assert ksum == pytest.approx(gsf.transmission(H, W), rel=1e-14)
    assert out.sum() == pytest.approx(img.sum() * ksum, rel=1e-10)
    # with a long-range GSF light leaves the frame: flux out < flux in * kernel sum
    g2 = ParametricGSF.exp(0.5, 0.2, 0.2, 0.5)
    assert convolve(img, g2).sum() < img.sum() * g2.kernel(H, W).sum()


def test_chromatic_gsf_per_channel(rng):
    H, W = 20, 28
    p1, p2, p3, p4 = [0.9, 0.92, 0.94], [0.05, 0.03, 0.02], [0.3, 0.5, 0.8], [0.7, 0.8, 0.9]
    gsf = ParametricGSF.exp(p1, p2, p3, p4)
    assert gsf.chromatic and gsf.n_channels == 3
    img = rng.random((H, W, 3)) * 10
    out = convolve(img, gsf)
    for c in range(3):
        kern = hand_kernel_exp(H, W, p1[c], p2[c], p3[c], p4[c])
        np.testing.assert_allclose(out[:, :, c], direct(img[:, :, c], kern), rtol=1e-9)
    # channels really differ
    assert not np.allclose(out[:, :, 0], out[:, :, 2])


def test_kernel_file_npy(tmp_path, rng):
    """A measured 2-D kernel from an .npy file (smaller than the image, asymmetric)."""
    H, W = 30, 33
    kern = rng.random((9, 15)) * 0.01
    kern[4, 7] = 0.9
    np.save(tmp_path / "k.npy", kern)
    (tmp_path / "k.toml").write_text('[gsf]\nmodel = "kernel"\nfile = "k.npy"\n')
    gsf = load_gsf(tmp_path / "k.toml")
    img = rng.random((H, W))
    # kernel files are read as float32 images (simgen.io.exr.read_image_linear)
    kern32 = kern.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(convolve(img, gsf), direct(img, kern32), rtol=1e-9)
    assert not np.allclose(convolve(img, gsf), direct(img, kern[:, ::-1]), rtol=1e-3)


def test_radial_table_gsf_log_linear(rng):
    """Radial table: log-linear interpolation in g between samples, 0 beyond the last radius."""
    H, W = 25, 25
    rt = np.array([0.0, 1.0, 2.5, 5.0, 9.0])
    gt = np.array([0.9, 0.02, 0.008, 0.002, 0.0005])
    gsf = RadialTableGSF(tuple(rt), (tuple(gt),))
    dy = np.arange(-(H - 1), H)[:, None]
    dx = np.arange(-(W - 1), W)[None, :]
    r = np.hypot(dy, dx)
    kern = np.where(r > 9.0, 0.0, np.exp(np.interp(r, rt, np.log(gt))))
    # a hand value: r = 5 -> 0.002; r = 3.75 -> geometric mean of 0.008 and 0.002
    assert gsf.radial([5.0])[0] == pytest.approx(0.002)
    assert gsf.radial([3.75])[0] == pytest.approx(np.sqrt(0.008 * 0.002))
    assert gsf.radial([9.5])[0] == 0.0
    img = rng.random((H, W))
    np.testing.assert_allclose(convolve(img, gsf), direct(img, kern), rtol=1e-9)


def test_exp_sum_two_terms(rng):
    H, W = 16, 24
    t1, t2 = ExpTerm(0.05, 0.94, 1.0), ExpTerm(0.002, 7.27, 0.078)
    gsf = ParametricGSF.exp_sum(0.9, [t1, t2])
    dy = np.arange(-(H - 1), H)[:, None]
    dx = np.arange(-(W - 1), W)[None, :]
    r = np.hypot(dy, dx)
    kern = 0.05 * np.exp(-0.94 * r) + 0.002 * np.exp(-7.27 * r**0.078)
    kern[H - 1, W - 1] += 0.9
    img = rng.random((H, W))
    np.testing.assert_allclose(convolve(img, gsf), direct(img, kern), rtol=1e-9)


def test_delta_gsf_is_identity(rng):
    img = rng.random((7, 9, 3)).astype(np.float32)
    out = convolve(img, ParametricGSF.delta())
    np.testing.assert_array_equal(out, img.astype(np.float64))


def test_kernel_file_exr_chromatic(tmp_path, rng):
    """A 3-channel measured kernel from an EXR file: each channel convolves its own plane."""
    from simgen.io.exr import write_exr

    H, W = 18, 21
    kern = (rng.random((7, 11, 3)) * 0.02).astype(np.float32)
    kern[3, 5] = [0.9, 0.8, 0.7]
    write_exr(tmp_path / "k.exr", kern)
    (tmp_path / "k.toml").write_text('[gsf]\nmodel = "kernel"\nfile = "k.exr"\n')
    gsf = load_gsf(tmp_path / "k.toml")
    assert gsf.chromatic and gsf.n_channels == 3
    img = rng.random((H, W, 3))
    out = convolve(img, gsf)
    for c in range(3):
        np.testing.assert_allclose(out[:, :, c], direct(img[:, :, c], kern[:, :, c].astype(float)),
                                   rtol=1e-9)
