"""Glare spread functions (GSF): models, the discrete sampling convention and the file format.

Models
------
* ``exp`` -- the parametric model of Alam, Kaleem and Kelouwani (2024),
  ``g(r) = p1*delta(r) + p2*exp(-p3*r**p4)`` (saturated-pixel-aware glare reduction, eq. for the
  GSF; jointly fitted over several cameras from point-source HDR captures).
* ``exp-sum`` -- its generalisation ``g(r) = p1*delta(r) + sum_k b_k*exp(-a_k*r**c_k)``; published
  fitted camera GSFs use two terms ``G(R) = b1*exp(-a1*R^c1) + b2*exp(-a2*R^c2)``.
* ``radial-table`` -- a measured radial profile ``g(r)`` given as a table (log-linear
  interpolation in ``g`` between samples, zero beyond the last radius).
* ``kernel`` -- a measured 2-D kernel (odd-sized, centred) from an NPY or EXR file.

Any scalar parameter of ``exp``/``exp-sum`` may instead be a 3-list (R, G, B): chromatic glare.

Discrete convention (public; other tools rely on it)
----------------------------------------------------
``g`` is sampled at integer pixel offsets ``(dx, dy)`` with ``r = hypot(dx, dy)``;
``g(0) = p1 + sum of the exponential terms at r = 0``. ``g`` is **not** normalised: the sum of
the sampled kernel is the lens transmission, which :meth:`GSF.transmission` reports. For an
``H x W`` image the kernel spans ``(2H-1) x (2W-1)`` pixels (every pixel can reach every other),
the image is zero-padded (the lens hood) and nothing wraps around (see :mod:`simgen.camera.convolve`).

Resolution: a GSF may state ``reference_width_px``, the image width (in pixels) its radii refer
to (published fits are at full sensor resolution). Applied to an image of width ``W`` that differs,
the continuous part is resampled to the coarser grid with pixel scale ``s = reference_width_px/W``:
``g_s(r) = s^2 * g_c(s*r)`` for ``r > 0`` (midpoint rule on the area of one coarse pixel,
which conserves the 2-D integral), the centre pixel gets ``p1`` plus ``s^2`` times the mean of
``g_c`` over its area; with ``s = 1`` the convention above holds exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simgen import schema
from simgen.errors import ProfileError

MODELS = ("exp", "exp-sum", "radial-table", "kernel")
BIN_RADIUS_REF_PX = 24.0  # resampling: reference-grid radius binned exactly (ParametricGSF)


@dataclass(frozen=True)
class ExpTerm:
    """One term ``b * exp(-a * r**c)`` of the exponential-sum GSF."""

    b: float
    a: float
    c: float

    def __call__(self, r):
        r = np.asarray(r, dtype=np.float64)
        return self.b * np.exp(-self.a * np.power(r, self.c))

    def integral_2d(self) -> float:
        """Analytic 2-D integral over the plane: ``2*pi*b*Gamma(2/c) / (c * a**(2/c))``.

        From ``int_0^inf exp(-a r^c) r dr = Gamma(2/c) / (c a^(2/c))`` (substitute u = a r^c).
        """
        if self.b == 0:
            return 0.0
        if self.a <= 0:
            return math.inf
        return 2 * math.pi * self.b * math.gamma(2 / self.c) / (self.c * self.a ** (2 / self.c))


class GSF:
    """Base class. Subclasses implement :meth:`_sample_channel`."""

    model: str = ""
    reference_width_px: float | None = None
    n_channels: int = 1  # 1 = achromatic (same for every channel), 3 = per-channel

    @property
    def chromatic(self) -> bool:
        return self.n_channels > 1

    # -- sampling ---------------------------------------------------------------------------
    def pixel_scale(self, image_width: int | None) -> float:
        if self.reference_width_px is None or image_width is None:
            return 1.0
        return float(self.reference_width_px) / float(image_width)

    def sample(self, dy, dx, channel: int = 0, scale: float = 1.0) -> np.ndarray:
        """Kernel values at integer offsets ``(dy, dx)`` (arrays, broadcast), float64."""
        return self._sample_channel(np.asarray(dy), np.asarray(dx), channel, scale)

    def _sample_channel(self, dy, dx, channel, scale):  # pragma: no cover - abstract
        raise NotImplementedError

    def kernel(self, height: int, width: int, channel: int = 0, image_width: int | None = None
               ) -> np.ndarray:
        """The full centred kernel of shape ``(2H-1, 2W-1)`` for an ``H x W`` image (float64).

        ``image_width`` (default ``width``) sets the pixel scale against ``reference_width_px``.
        """
        s = self.pixel_scale(width if image_width is None else image_width)
        dy = np.arange(-(height - 1), height)[:, None]
        dx = np.arange(-(width - 1), width)[None, :]
        return self.sample(dy, dx, channel, s)

    def radial(self, r, channel: int = 0, scale: float = 1.0) -> np.ndarray:
        """``g`` along a radius: ``r`` in pixels (need not be integer), float64."""
        r = np.asarray(r, dtype=np.float64)
        return self.sample(r, np.zeros_like(r), channel, scale)

    def transmission(self, height: int, width: int, channel: int = 0) -> float:
        """Sum of the sampled ``(2H-1) x (2W-1)`` kernel: the lens transmission (not 1)."""
        return float(self.kernel(height, width, channel).sum())

    def is_delta(self) -> bool:
        return False

    # -- identity / serialisation ------------------------------------------------------------
    def cache_key(self):
        return (type(self).__name__, repr(self.to_table()))

    def to_table(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError


def _as_list(v, n):
    return list(v) if isinstance(v, (list, tuple)) else [v] * n


@dataclass(frozen=True, eq=False)
class ParametricGSF(GSF):
    """``p1*delta(r) + sum_k b_k exp(-a_k r^c_k)``; ``exp`` is the one-term case (p2,p3,p4).

    ``p1`` and each term may differ per channel (``channels`` = list of (p1, terms) per channel).
    """

    p1: tuple = (1.0,)
    terms: tuple = ((),)  # per channel: tuple of ExpTerm
    reference_width_px: float | None = None
    model: str = "exp-sum"
    extra: dict = field(default_factory=dict)

    @property
    def n_channels(self) -> int:  # type: ignore[override]
        return len(self.p1)

    @classmethod
    def exp(cls, p1, p2, p3, p4, reference_width_px=None):
        """The paper's model; each parameter a scalar or a 3-list (per channel)."""
        n = max(len(v) if isinstance(v, (list, tuple)) else 1 for v in (p1, p2, p3, p4))
        p1s, p2s, p3s, p4s = (_as_list(v, n) for v in (p1, p2, p3, p4))
        terms = tuple((ExpTerm(float(b), float(a), float(c)),) for b, a, c in zip(p2s, p3s, p4s))
        return cls(tuple(float(v) for v in p1s), terms, reference_width_px, "exp")

    @classmethod
    def exp_sum(cls, p1, terms, reference_width_px=None):
        """``terms``: list of ExpTerm (achromatic) or a list of 3 such lists (per channel)."""
        if terms and isinstance(terms[0], (list, tuple)):
            per = tuple(tuple(t) for t in terms)
        else:
            per = (tuple(terms),)
        n = max(len(per), len(p1) if isinstance(p1, (list, tuple)) else 1)
        p1s = tuple(float(v) for v in _as_list(p1, n))
        if len(per) == 1 and n > 1:
            per = per * n
        return cls(p1s, per, reference_width_px, "exp-sum")

    @classmethod
    def delta(cls):
        """The identity GSF ``g = delta`` (the glare-free camera)."""
        return cls((1.0,), ((),), None, "exp-sum")

    def is_delta(self) -> bool:
        return all(p == 1.0 for p in self.p1) and all(len(t) == 0 or all(x.b == 0 for x in t)
                                                      for t in self.terms)

    def channel(self, c: int) -> tuple[float, tuple]:
        i = c if self.n_channels > 1 else 0
        return self.p1[i], self.terms[i]

    def continuous(self, r, channel: int = 0) -> np.ndarray:
        """The continuous part ``sum_k b_k exp(-a_k r^c_k)`` (no delta), float64."""
        _, terms = self.channel(channel)
        r = np.asarray(r, dtype=np.float64)
        out = np.zeros(r.shape, dtype=np.float64)
        for t in terms:
            out += t(r)
        return out

    def integral(self, channel: int = 0) -> float:
        """Analytic integral of g over the infinite plane (p1 + sum of term integrals)."""
        p1, terms = self.channel(channel)
        return p1 + sum(t.integral_2d() for t in terms)

    def _sample_channel(self, dy, dx, channel, scale):
        p1, _ = self.channel(channel)
        dy, dx = dy.astype(np.float64), dx.astype(np.float64)
        r = np.hypot(dy, dx)
        centre = r == 0
        if scale == 1.0:
            out = self.continuous(r, channel)
        elif scale > 1.0:
            # coarser than the reference grid: midpoint rule far out, exact binning of the
            # reference-grid samples near the centre (see _binned_table)
            out = scale * scale * self.continuous(scale * r, channel)
            tab, n = self._binned_table(scale, channel)
            iy, ix = np.rint(dy), np.rint(dx)
            near = (np.abs(iy) <= n) & (np.abs(ix) <= n) & (iy == dy) & (ix == dx)
            if near.any():
                jy = np.clip(iy, -n, n).astype(np.int64) + n
                jx = np.clip(ix, -n, n).astype(np.int64) + n
                out = np.where(near, tab[jy, jx], out)
        else:
            out = scale * scale * self.continuous(scale * r, channel)
            if centre.any():
                out = np.where(centre, scale * scale * self._centre_mean(scale, channel), out)
        return out + np.where(centre, p1, 0.0)

    def _binned_table(self, scale, channel) -> tuple[np.ndarray, int]:
        """Continuous part on the coarse grid near the centre, binned from the reference grid.

        Within ``BIN_RADIUS_REF_PX`` reference pixels of the centre (at least the centre coarse
        pixel) each coarse pixel is the sum of the reference-grid samples ``g_c(hypot(d, d'))``
        (integer ``d``, the discrete convention at scale 1, ``g_c(0) = sum b_k`` included),
        each weighted by the overlap of its unit cell with the coarse pixel
        ``[(i - 1/2) s, (i + 1/2) s)``. The weights of every reference sample sum to 1, so the
        kernel total equals the reference-grid total there exactly; the midpoint rule
        ``s^2 g_c(s r)`` alone loses the sub-pixel peak of published fits (e.g. ``c = 0.05``
        terms: 8 % of the transmission of the Sony a7R 50 mm GSF).
        """
        key = (scale, channel if self.n_channels > 1 else 0)
        cache = self.__dict__.setdefault("_bin_cache", {})
        hit = cache.get(key)
        if hit is not None:
            return hit
        n = max(1, int(math.ceil(BIN_RADIUS_REF_PX / scale)))
        F = int(math.ceil((n + 0.5) * scale))
        d = np.arange(-F, F + 1, dtype=np.float64)
        i = np.arange(-n, n + 1, dtype=np.float64)[:, None]
        lo = np.maximum(d[None, :] - 0.5, (i - 0.5) * scale)
        hi = np.minimum(d[None, :] + 0.5, (i + 0.5) * scale)
        w = np.clip(hi - lo, 0.0, None)  # (2n+1) x (2F+1) overlap lengths
        g = self.continuous(np.hypot(d[:, None], d[None, :]), channel)
        tab = w @ g @ w.T
        cache[key] = (tab, n)
        return tab, n

    def _centre_mean(self, scale, channel) -> float:
        m = int(max(16, math.ceil(8 * scale)))
        u = (np.arange(m) + 0.5) / m - 0.5
        rr = np.hypot(u[:, None], u[None, :]) * scale
        return float(self.continuous(rr, channel).mean())

    def to_table(self) -> dict:
        chromatic = self.n_channels > 1

        def pick(values):
            return list(values) if chromatic and len(set(values)) > 1 else values[0]

        t: dict = {"model": self.model}
        if self.model == "exp":
            t["p1"] = pick(self.p1)
            t["p2"] = pick([ts[0].b for ts in self.terms])
            t["p3"] = pick([ts[0].a for ts in self.terms])
            t["p4"] = pick([ts[0].c for ts in self.terms])
        else:
            t["p1"] = pick(self.p1)
            if chromatic and len(set(self.terms)) > 1:
                t["terms"] = [[{"b": x.b, "a": x.a, "c": x.c} for x in ts] for ts in self.terms]
            else:
                t["terms"] = [{"b": x.b, "a": x.a, "c": x.c} for x in self.terms[0]]
        if self.reference_width_px is not None:
            t["reference_width_px"] = self.reference_width_px
        return t

    @property
    def params(self) -> dict:
        """``{p1, p2, p3, p4}`` of channel 0 for the ``exp`` model."""
        p1, terms = self.channel(0)
        if len(terms) != 1:
            raise ProfileError(f"params: GSF model {self.model!r} has {len(terms)} terms, not 1")
        return {"p1": p1, "p2": terms[0].b, "p3": terms[0].a, "p4": terms[0].c}


@dataclass(frozen=True, eq=False)
class RadialTableGSF(GSF):
    """A measured radial profile: ``g`` at radii ``r`` (pixels, increasing, r[0] = 0).

    ``g(0)`` is the centre-pixel value (delta included). Between samples ``g`` is interpolated
    linearly in ``log g`` (linear where a sample is 0); beyond the last radius ``g = 0``.
    """

    r: tuple = (0.0,)
    g: tuple = ((1.0,),)  # per channel
    reference_width_px: float | None = None
    model: str = "radial-table"

    @property
    def n_channels(self) -> int:  # type: ignore[override]
        return len(self.g)

    def _interp(self, r, channel):
        g = np.asarray(self.g[channel if len(self.g) > 1 else 0], dtype=np.float64)
        rt = np.asarray(self.r, dtype=np.float64)
        pos = g > 0
        if pos.all():
            v = np.exp(np.interp(r, rt, np.log(g)))
        else:
            v = np.interp(r, rt, g)
        return np.where(r > rt[-1], 0.0, v)

    def _sample_channel(self, dy, dx, channel, scale):
        r = np.hypot(dy.astype(np.float64), dx.astype(np.float64))
        if scale == 1.0:
            return self._interp(r, channel)
        return np.where(r == 0, self._interp(np.zeros(1), channel)[0] * 1.0,
                        scale * scale * self._interp(scale * r, channel))

    def to_table(self) -> dict:
        t = {"model": self.model, "r": list(self.r)}
        t["g"] = [list(x) for x in self.g] if len(self.g) > 1 else list(self.g[0])
        if self.reference_width_px is not None:
            t["reference_width_px"] = self.reference_width_px
        return t


@dataclass(frozen=True, eq=False)
class KernelGSF(GSF):
    """A measured 2-D kernel: float64 array (kh x kw [x C]), odd sizes, centre = origin."""

    array: np.ndarray = field(default_factory=lambda: np.ones((1, 1, 1)))
    file: str = ""
    model: str = "kernel"

    @property
    def n_channels(self) -> int:  # type: ignore[override]
        return self.array.shape[2]

    def _sample_channel(self, dy, dx, channel, scale):
        if scale != 1.0:
            raise ProfileError(f"{self.file}: kernel GSF cannot be resampled (pixel scale {scale})")
        k = self.array[:, :, channel if self.n_channels > 1 else 0]
        cy, cx = k.shape[0] // 2, k.shape[1] // 2
        dy, dx = np.broadcast_arrays(dy, dx)
        iy, ix = dy + cy, dx + cx
        ok = (iy >= 0) & (iy < k.shape[0]) & (ix >= 0) & (ix < k.shape[1])
        out = np.zeros(dy.shape, dtype=np.float64)
        out[ok] = k[iy[ok], ix[ok]]
        return out

    def cache_key(self):
        import hashlib

        return ("kernel", hashlib.sha256(np.ascontiguousarray(self.array).tobytes()).hexdigest())

    def to_table(self) -> dict:
        return {"model": "kernel", "file": self.file}


# -- file format ------------------------------------------------------------------------------

def _num(d, key, source, lo=None, lo_open=False, required=True):
    """A GSF parameter: a number or a 3-list (per channel), checked by :func:`simgen.schema.number`."""
    return schema.number(d, key, source, lo=lo, lo_open=lo_open,
                         default=schema.REQUIRED if required else None, per_channel=True)


def _term(d, source, i):
    if not isinstance(d, dict):
        raise ProfileError(f"{source}: terms[{i}] must be a table {{b, a, c}}, got {d!r}")
    src = f"{source}: terms[{i}]"
    b = _num(d, "b", src, lo=0)
    a = _num(d, "a", src, lo=0)
    c = _num(d, "c", src, lo=0, lo_open=True)
    return ExpTerm(b, a, c)


def gsf_from_table(d: dict, source="gsf", base_dir: Path | None = None) -> GSF:
    """Build a GSF from a ``[gsf]`` table (see module docstring). Errors name ``source``."""
    if not isinstance(d, dict):
        raise ProfileError(f"{source}: [gsf] must be a table")
    model = d.get("model")
    if model is None:
        raise ProfileError(f"{source}: missing field 'model' (one of {', '.join(MODELS)})")
    if model not in MODELS:
        raise ProfileError(f"{source}: field 'model' = {model!r} unknown (one of {', '.join(MODELS)})")
    ref = _num(d, "reference_width_px", source, lo=1, required=False)
    if model == "exp":
        p1 = _num(d, "p1", source, lo=0)
        p2 = _num(d, "p2", source, lo=0)
        p3 = _num(d, "p3", source, lo=0)
        p4 = _num(d, "p4", source, lo=0, lo_open=True)
        return ParametricGSF.exp(p1, p2, p3, p4, ref)
    if model == "exp-sum":
        p1 = _num(d, "p1", source, lo=0)
        terms = d.get("terms")
        if terms is None:
            raise ProfileError(f"{source}: missing field 'terms'")
        if not isinstance(terms, list):
            raise ProfileError(f"{source}: field 'terms' must be a list of {{b, a, c}} tables")
        if terms and isinstance(terms[0], list):
            if len(terms) != 3:
                raise ProfileError(f"{source}: per-channel 'terms' needs 3 lists, got {len(terms)}")
            per = [[_term(t, f"{source}: channel {c}", i) for i, t in enumerate(ts)]
                   for c, ts in enumerate(terms)]
            return ParametricGSF.exp_sum(p1, per, ref)
        return ParametricGSF.exp_sum(p1, [_term(t, source, i) for i, t in enumerate(terms)], ref)
    if model == "radial-table":
        r, g = d.get("r"), d.get("g")
        if "file" in d:
            path = _resolve(d["file"], base_dir, source)
            try:
                tab = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
            except Exception as exc:
                raise ProfileError(f"{path}: unreadable radial table ({exc})") from None
            r, g = tab[:, 0].tolist(), (tab[:, 1:].T.tolist() if tab.shape[1] > 2 else
                                        tab[:, 1].tolist())
        if r is None or g is None:
            raise ProfileError(f"{source}: radial-table needs fields 'r' and 'g' (or 'file')")
        rr = np.asarray(r, dtype=np.float64)
        gg = np.asarray(g, dtype=np.float64)
        gg = gg[None, :] if gg.ndim == 1 else gg
        if rr.ndim != 1 or rr.size < 2 or gg.shape[1] != rr.size or gg.shape[0] not in (1, 3):
            raise ProfileError(f"{source}: field 'g' must match 'r' ({rr.size} samples), "
                               f"got shape {gg.shape}")
        if rr[0] != 0 or np.any(np.diff(rr) <= 0):
            raise ProfileError(f"{source}: field 'r' must start at 0 and increase strictly")
        if not np.all(np.isfinite(gg)) or np.any(gg < 0):
            raise ProfileError(f"{source}: field 'g' must be finite and >= 0")
        return RadialTableGSF(tuple(rr.tolist()), tuple(tuple(x) for x in gg.tolist()), ref)
    # kernel
    if "file" not in d:
        raise ProfileError(f"{source}: kernel GSF needs field 'file' (.npy or .exr)")
    path = _resolve(d["file"], base_dir, source)
    from simgen.io.exr import read_image_linear

    try:
        arr = read_image_linear(path).astype(np.float64)
    except ProfileError:
        raise
    except Exception as exc:
        raise ProfileError(f"{path}: {exc}") from None
    if arr.shape[0] % 2 == 0 or arr.shape[1] % 2 == 0:
        raise ProfileError(f"{path}: kernel must have odd height and width, got {arr.shape[:2]}")
    if arr.shape[2] not in (1, 3):
        raise ProfileError(f"{path}: kernel must have 1 or 3 channels, got {arr.shape[2]}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ProfileError(f"{path}: kernel values must be finite and >= 0")
    return KernelGSF(arr, str(path))


def _resolve(name, base_dir, source) -> Path:
    p = Path(name)
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    if not p.is_file():
        raise ProfileError(f"{source}: field 'file' = {str(name)!r}: no such file ({p})")
    return p


def load_gsf(path) -> GSF:
    """Load a GSF TOML file (fields at top level or under ``[gsf]``)."""
    path = Path(path)
    data = schema.read_toml(path)
    table = data.get("gsf", data)
    return gsf_from_table(table, str(path), path.parent)


def gsf_to_toml(gsf: GSF, provenance: dict | None = None) -> str:
    """Serialise ``gsf`` as a GSF file (``[gsf]`` table plus optional ``[provenance]``)."""
    import tomli_w

    doc = {"gsf": gsf.to_table()}
    if provenance:
        doc["provenance"] = provenance
    return tomli_w.dumps(doc)


def save_gsf(path, gsf: GSF, provenance: dict | None = None) -> Path:
    from simgen.io.atomic import write_text

    write_text(path, gsf_to_toml(gsf, provenance))
    return Path(path)
