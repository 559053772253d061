"""Shared pytest fixtures and helpers (keep minimal)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO.parent / "shared" / "data"


def generate_and_kill_after_first_frame(recipe, out: Path, env=None) -> subprocess.Popen:
    """Run ``simgen generate RECIPE --out OUT`` in a subprocess and SIGKILL it as soon as the
    first frame record is on disk (polled a bounded number of times, no wall-clock limit)."""
    proc = subprocess.Popen([sys.executable, "-m", "simgen.cli", "generate", str(recipe),
                             "--out", str(out), "--no-progress"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=REPO, env=env)
    try:
        for _ in range(30_000):  # poll (at most ~10 min) until the first frame is on disk
            if proc.poll() is not None or list(out.glob("*/frames/*/frame.json")):
                break
            time.sleep(0.02)
        assert proc.poll() is None, "generator finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    return proc


def write_phone_pair(d: Path, flare: np.ndarray, clear: np.ndarray, seed: int = 3,
                     noise_codes: float = 1.5) -> list:
    """Both shots of a photo pair (linear HxWx3 in 0..1) as 8-bit sRGB PNGs ``flare.png`` and
    ``clear.png`` in ``d``, each with its own noise of ``noise_codes`` code values (two
    exposures of a phone: noise and processing differ). Returns the two paths."""
    from simgen.camera.transfer import encode, quantise
    from simgen.io.png import write_png

    rng = np.random.default_rng(seed)
    paths = []
    for name, img in (("flare.png", flare), ("clear.png", clear)):
        e = encode(np.clip(img, 0, 1), "srgb") + rng.normal(0.0, noise_codes / 255, img.shape)
        write_png(d / name, quantise(np.clip(e, 0, 1), 8))
        paths.append(d / name)
    return paths


def line_clutter(rng: np.random.Generator, shape: tuple, sigma: float, blur: float) -> np.ndarray:
    """A textured background for the line detectors' tests: smoothed noise (scale ``blur`` px,
    spread ``sigma``) plus 60 bright dots (4 sigma) and 25 short bars in random directions
    (3 sigma, texture that is line-like locally), mean about 0 (float64)."""
    import cv2

    t = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), blur)
    t = t / t.std() * sigma
    for _ in range(60):
        y, x = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        t[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2] += 4 * sigma
    for _ in range(25):
        y, x = rng.uniform(0, shape[0]), rng.uniform(0, shape[1])
        a = rng.uniform(0, np.pi)
        cv2.line(t, (int(x), int(y)), (int(x + 8 * np.cos(a)), int(y + 8 * np.sin(a))),
                 float(3 * sigma), 1)
    return t.astype(np.float64)


def soft_ray(shape: tuple, cy: float, cx: float, deg: float, amp: float, fwhm: float = 1.2,
             fall: float = 0.5, r0: float = 2.0) -> np.ndarray:
    """One streak drawn for the gap tests (independent of :mod:`simgen.gap.spikes`): from
    ``(cy, cx)`` in direction ``deg`` (from +x towards +y), a Gaussian cross-section of FWHM
    ``fwhm`` px, ``amp * (max(along, r0) / r0) ** -fall`` along it, nothing behind the origin."""
    yy, xx = np.mgrid[: shape[0], : shape[1]].astype(np.float64)
    t = np.deg2rad(deg)
    along = (xx - cx) * np.cos(t) + (yy - cy) * np.sin(t)
    across = -(xx - cx) * np.sin(t) + (yy - cy) * np.cos(t)
    s = fwhm / 2.3548
    return np.where(along > 0, amp * np.exp(-0.5 * (across / s) ** 2)
                    * (np.maximum(along, r0) / r0) ** -fall, 0.0)


def fit_spikes_direct(add: np.ndarray, lamp_yx: tuple, tile: int, seed: int = 4) -> tuple:
    """Fit the photo-pair starburst (:func:`simgen.gap.streaks.fit_source_spikes`) to a smooth
    background plus ``add`` (H x W) and noise of 0.002, with a clipped lamp of radius 2.5 px at
    ``lamp_yx``, on the fit tiles (a checkerboard of ``tile`` px tiles); returns the fit (or
    None) and the held-out share of ``add`` that its field explains, ``1 - SSE / sum(add^2)``
    on the held-out tiles."""
    from simgen.gap.streaks import fit_source_spikes

    rng = np.random.default_rng(seed)
    H, W = add.shape
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    lamp = np.hypot(yy - lamp_yx[0], xx - lamp_yx[1]) <= 2.5
    sim0 = np.repeat((0.05 + 0.02 * np.sin(xx / 23.0) * np.cos(yy / 17.0))[:, :, None], 3, 2)
    real = sim0 + add[:, :, None] + rng.normal(0.0, 0.002, sim0.shape)
    real[lamp] = sim0[lamp] = 1.0
    fit = ((yy // tile + xx // tile) % 2 == 0) & ~lamp
    m = fit_source_spikes(real, sim0, np.repeat(fit[:, :, None], 3, 2), lamp, tile)
    test = ~fit & ~lamp
    got = np.zeros((H, W)) if m is None else m["field"].mean(axis=2)
    return m, float(1.0 - ((add - got)[test] ** 2).sum() / (add[test] ** 2).sum())


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, fixed-seed generator per test."""
    return np.random.default_rng(20260213)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_data():
    """``shared_data(name)`` -> ``<repo>/../shared/data/<name>`` (a folder or file of the shared
    data sets, e.g. ``"real/flare7k_test"``); skips the calling test when it is absent."""

    def get(name: str) -> Path:
        path = SHARED_DATA / name
        if not path.exists():
            pytest.skip(f"shared data {name!r} not present ({path})")
        return path

    return get


@pytest.fixture(scope="module")
def ci(tmp_path_factory) -> Path:
    """``datasets/ci.toml`` generated once per test process (shared by the test modules)."""
    from simgen.dataset.generate import generate

    root = tmp_path_factory.getbasetemp() / "ci_dataset"
    if not (root / "manifest.json").is_file():
        generate(REPO / "datasets" / "ci.toml", root, progress=False, overwrite=root.exists())
    return root
