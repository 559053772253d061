"""Sim-to-real gap diagnosis: where the gap between a real and a simulated capture lies, which
unmodelled camera effect explains it, and how far it shrinks once that effect is added.

Method
------
Both captures are compared in linear DN above black (white balance divided out) through the
per-pixel log ratio ``d = log(real) - log(sim)`` over *valid* pixels: unsaturated in both, and with
a simulated signal above the noise floor (``snr_floor`` times the temporal noise of the EMVA 1288
model). The gap is ``rms(d)``; its expected value for a perfect simulator is the noise floor
``rms(sigma_y / mu_y)`` (photon-transfer relation, EMVA 1288 Release 4.0 eq. (9)).

*Where*: the squared residual is broken down by distance from the bright (saturated) sources,
by signal level, by image region, by channel and by azimuth around the brightest source; each bin
reports its share of the squared gap and its concentration (share of gap / share of pixels).

*Which effect*: each candidate effect of the registry (:mod:`simgen.camera.effects`, the same stages
the simulator uses: nothing is implemented twice) is added to the simulator and its parameters are
fitted: amplitude parameters by variable projection, the others by coordinate descent on
shrinking grids (log-scaled where a parameter spans decades), integers by enumeration.
Each candidate is fitted on one half of the valid samples (a checkerboard of interleaved
tiles, :meth:`GapProblem.part`) and scored on the other (``explained_test``); candidates are
ranked on that held-out share, a combination grows greedily while a further effect removes a
significant share of the *remaining* held-out excess (:func:`simgen.gap.verdict.combo_step`),
and :mod:`simgen.gap.verdict` states the verdict (``no gap`` / ``explained by`` / ``partly
explained by`` / ``unexplained``). The noise floor is *measured* from the simulator's own noisy
captures (:meth:`GapProblem.noise_draws`), which carry the demosaiced R/B noise and the fixed
patterns the EMVA 1288 prediction misses. *How far it shrinks* is
``1 - gap_after / gap_before`` and the share of the excess over the noise floor that is explained,
``(gap_before^2 - gap_after^2) / (gap_before^2 - floor^2)``.

Validation (:func:`validate`): "real" captures are simulated *with* an effect and known parameters
(noise, CFA and all), the simulator is run *without* it, and the diagnosis must name the withheld
effect and close most of the gap.
"""

from __future__ import annotations

import math

import numpy as np

from simgen.camera.convolve import forward
from simgen.camera.effects import EFFECTS, resolve
from simgen.camera.model import Camera
from simgen.errors import InputError
from simgen.gap.combo import grow_combination
from simgen.gap.crossfit import CrossFit
from simgen.gap.fitcache import FitCache
from simgen.gap.floor import NoiseFloor
from simgen.gap.where import localise, structure

DEFAULT_CANDIDATES = ("vignetting", "chromatic_gsf", "ghosts", "blooming", "defocus",
                      "extra_glare", "starburst")
# parameters left at their defaults while fitting (discrete or nuisance)
_FIXED = {"blooming": ("passes",), "starburst": ("rotation_deg",),
          "chromatic_starburst": ("rotation_deg",), "contamination": ("seed",),
          "row_fpn": ("seed",), "column_fpn": ("seed",), "row_temporal": ("seed",),
          "noise_mismatch": ("seed", "read_noise_e"), "led_flicker": ("frame_interval_ms",)}


MAX_FIT_SAMPLES = 150_000  # fit on a fixed random subset of the fit tiles beyond this
PYRAMID_MIN_PIXELS = 100_000  # fit on a 2 x 2-binned level first from this size on
REFINE_GRID, REFINE_WIDTH = 3, 0.04  # refinement on the next finer level: one sweep of 3 points
# over +-0.02 of each parameter's (unit) range around the coarser level's value


class GapProblem(FitCache, NoiseFloor):
    """One (radiance, real capture, camera) triple and the machinery to score simulators."""

    def __init__(self, radiance: np.ndarray, real_linear: np.ndarray, camera: Camera,
                 exposure_ms: float, white_balance_gains=None, snr_floor: float = 3.0,
                 ccm=None):
        if real_linear.shape[:2] != radiance.shape[:2]:
            raise InputError(f"gap: real capture shape {real_linear.shape[:2]} differs from the "
                             f"radiance shape {radiance.shape[:2]}")
        if real_linear.ndim != 3 or real_linear.shape[2] != 3:
            raise InputError(f"gap: real capture must be H x W x 3, got {real_linear.shape}")
        if not np.all(np.isfinite(real_linear)):
            raise InputError("gap: real capture has non-finite pixels")
        self.radiance = radiance
        gains = np.ones(3) if white_balance_gains is None else np.asarray(white_balance_gains)
        real = real_linear.astype(np.float64)
        if ccm is not None:
            # back to white-balanced camera RGB (the capture applied WB, then the CCM)
            real = real @ np.linalg.inv(np.asarray(ccm, np.float64)).T
        self.real = real / gains[None, None, :]
        self.camera = camera
        self.exposure_ms = float(exposure_ms)
        self.snr_floor = snr_floor
        self.sat = camera.profile.sensor.saturation_dn
        self.base_sim = base = self.simulate(camera)
        self.mask = self._valid(base)
        if self.mask.sum() < 100:
            raise InputError(f"gap: only {int(self.mask.sum())} valid pixels (unsaturated, above "
                             "the noise floor); use another exposure")
        # bright sources: saturated in the real capture
        self.sources = (self.real >= 0.98 * self.sat).any(axis=2)

    # -- simulation (cached optics) -----------------------------------------------------------
    def optical(self, camera: Camera) -> np.ndarray:
        """``camera.optical_image(self.radiance)``, with the convolution (radiance- and GSF-stage
        effects) cached: candidates that act on the irradiance reuse it (and, with
        ``OPT_CACHE_BYTES``, the irradiance-stage result too: a coordinate descent revisits
        parameters, and a combination refits an effect from the same start)."""
        cache = self.__dict__.setdefault("_opt_cache", {})
        pre = [(e, p) for e, p in camera.effects if e.stage in ("radiance", "gsf")]
        key = (id(camera.gsf), tuple((e.name, tuple(sorted(p.items()))) for e, p in pre))
        post = [(e, p) for e, p in camera.effects if e.stage == "irradiance"]
        pkey = None
        if post and self.OPT_CACHE_BYTES is not None:
            pkey = (key, id(camera.profile),
                    tuple((e.name, tuple(sorted(p.items()))) for e, p in post))
            hit = self._cache_get(self.__dict__.setdefault("_post_cache", {}), pkey)
            if hit is not None:
                return hit
        img = self._cache_get(cache, key)
        if img is None:
            pcam = Camera(camera.profile, gsf=camera.gsf, effects=[(e.name, p) for e, p in pre],
                          convolver=camera.convolver)
            if any(e.stage == "radiance" for e, _ in pre):
                img = pcam.optical_image(self.radiance)
            else:  # GSF-stage effects only: the radiance's spectrum is shared (optical_image)
                H, W = self.radiance.shape[:2]
                if "_rad_spec" not in self.__dict__:
                    self._rad_spec = forward(self.radiance.astype(np.float64, copy=False),
                                             camera.convolver.workers)
                img = np.clip(camera.convolver(self.radiance, pcam.effective_gsf(H, W),
                                               image_spectrum=self._rad_spec), 0.0, None)
            self._cache_put(cache, key, img)
        H, W = img.shape[:2]
        if post:
            ctx = camera.context(H, W)
            for eff, params in post:
                img = eff.apply(img, ctx, **params)
            img = np.clip(img, 0.0, None)
            if pkey is not None:
                self._cache_put(self._post_cache, pkey, img)
        return img

    def simulate(self, camera: Camera) -> np.ndarray:
        return camera.mean_linear(self.optical(camera), self.exposure_ms)

    def noise_sigma(self, mean_dn: np.ndarray) -> np.ndarray:
        s = self.camera.profile.sensor
        K = s.conversion_gain_dn_per_e
        mu_e = np.clip(mean_dn / K, 0, None)
        var = K * K * (s.read_noise_e**2 + s.dsnu_e**2 + mu_e + (s.prnu * mu_e) ** 2) + 1 / 12
        return np.sqrt(var)

    def _valid(self, sim):
        sig = self.noise_sigma(sim)
        ok = (sim > self.snr_floor * sig) & (self.real > self.snr_floor * self.noise_sigma(self.real))
        ok &= (sim < 0.95 * self.sat) & (self.real < 0.95 * self.sat)
        return ok

    # -- pixel splits ---------------------------------------------------------------------------
    @property
    def tile_px(self) -> int:
        if self.__dict__.get("_tile_px"):
            return self._tile_px  # a pyramid level: aligned with the level above
        H, W = self.mask.shape[:2]
        return int(max(4, min(16, min(H, W) // 8)))

    def tiles(self) -> np.ndarray:
        """H x W tile index of the interleaved tiles (``tile_px`` square)."""
        ty, tx = self._tile_rc()
        return ty * (int(tx.max()) + 1) + tx

    def _tile_rc(self) -> tuple:
        yy, xx = np.mgrid[: self.mask.shape[0], : self.mask.shape[1]]
        return yy // self.tile_px, xx // self.tile_px

    def part(self, name: str = "all") -> np.ndarray:
        """Valid samples of ``"all"`` pixels, the ``"fit"`` tiles (a checkerboard of
        ``tile_px`` tiles) or the held-out ``"test"`` tiles."""
        return self.mask if name == "all" else self.mask & self.tile_split(name)

    def tile_colour(self) -> np.ndarray:
        """H x W, 0 or 1: the colour of each pixel's tile (here a checkerboard)."""
        ty, tx = self._tile_rc()
        return (ty + tx) % 2

    def tile_split(self, name: str) -> np.ndarray:
        """H x W x 1 bool: the ``"fit"`` tiles (:meth:`tile_colour` equal to ``split_phase``)
        or the ``"test"`` tiles, valid or not (``"all"``: all)."""
        if name not in ("all", "fit", "test"):
            raise ValueError(name)
        fit = np.ones(self.mask.shape[:2], bool) if name == "all" else \
            self.tile_colour() == self.split_phase
        return (~fit if name == "test" else fit)[:, :, None]

    @property
    def log_real(self) -> np.ndarray:
        if getattr(self, "_log_real_of", None) is not self.real:
            self._log_real = np.log(np.clip(self.real, 1e-12, None))
            self._log_real_of = self.real
        return self._log_real

    def residual(self, sim: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.log(self.real) - np.log(np.clip(sim, 1e-12, None))
        return np.where(self.mask, d, 0.0)

    def gap(self, sim: np.ndarray, part: str = "all") -> float:
        m = self.part(part)
        d = self.residual(sim)
        return float(np.sqrt((d[m] ** 2).mean())) if m.any() else 0.0

    def _next_effect(self, pool, base, every: bool = False):
        """The candidate of ``pool`` that, fitted on top of the effects ``base``, explains the
        most of the held-out excess (its :meth:`fit_effect` result with ``explained_test``).
        On a pyramid (:meth:`coarse`) the candidates that can be fitted there are screened on
        the coarse level (its fit-tile gap) and only the best of them is refined at full
        resolution; the others (:func:`_pyramid_ok`) are fitted at full resolution. ``every``:
        all the fitted candidates, best first."""
        coarse = self.coarse()
        pyr = [c for c in pool if coarse is not None and _pyramid_ok(c, base)]
        trials = []
        if len(pyr) > 1:
            cbase = [(e, scale_px(e, p, 0.5)) for e, p in base]
            screen = {c: coarse.fit_effect(c, base=cbase) for c in pyr}
            c = min(screen, key=lambda k: screen[k]["gap_fit"])
            trials.append(self.fit_effect(c, 1, REFINE_GRID, base=base,
                                          start=scale_px(EFFECTS[c], screen[c]["params"], 2.0)))
        else:
            trials += self._map_fits(lambda c: self.fit_effect(c, base=base), pyr)
        trials += self._map_fits(lambda c: self.fit_effect(c, base=base),
                                 [c for c in pool if c not in pyr])
        for r in trials:
            if r.get("sim") is None:
                r["sim"] = self.simulate(r["camera"])
            self.measure_floor(r["camera"], r["sim"])
            r["explained_test"] = self.explained_share(r["sim"], "test")
        trials.sort(key=lambda r: -r["explained_test"])
        return trials if every else trials[0]

    # -- where (simgen.gap.where) -------------------------------------------------------------
    def localise(self, sim: np.ndarray) -> dict:
        """Where the residual gap lies (:func:`simgen.gap.where.localise`)."""
        return localise(self, sim)

    def structure(self, sim: np.ndarray) -> dict:
        """What structure the remaining excess has (:func:`simgen.gap.where.structure`)."""
        return structure(self, sim)

    # -- which effect -------------------------------------------------------------------------
    def initial_guess(self, name: str) -> tuple[dict, set]:
        """Starting values (and parameters to hold) for an effect; overridden where the data
        themselves say more (e.g. spike directions in a real photo)."""
        return {}, set(_FIXED.get(name, ()))

    fit_sweeps, fit_grid = 3, 9
    split_phase = 0  # which colour of the checkerboard is fitted (tile_split)
    CROSS_FIT = False  # score with both folds (simgen.gap.crossfit; photo pairs)
    best_sim = None  # set by diagnose(): the simulation with the best explanation added

    def _fit_samples(self) -> np.ndarray:
        idx = np.flatnonzero(self.part("fit"))
        if idx.size > MAX_FIT_SAMPLES:
            idx = np.sort(np.random.default_rng(12).choice(idx, MAX_FIT_SAMPLES, replace=False))
        return idx

    def coarse(self) -> GapProblem | None:
        """The problem binned 2 x 2 (the next pyramid level), restricted to samples whose four
        pixels all lie in the valid **fit** tiles (the held-out tiles stay held out: the
        coarse tiles are half as wide and aligned with the fine ones); ``None`` below
        ``PYRAMID_MIN_PIXELS`` pixels, for subclasses with their own simulator (photo pairs),
        or when too few samples remain. Pixel lengths of the camera's effects are halved."""
        if "_coarse" in self.__dict__:
            return self._coarse
        c = None
        H, W = self.mask.shape[:2]
        if type(self) is GapProblem and H * W >= PYRAMID_MIN_PIXELS and self.tile_px % 2 == 0:
            h, w = H // 2, W // 2

            def half(a):
                return a[:2 * h, :2 * w].reshape(h, 2, w, 2, -1).mean(axis=(1, 3))

            fit = self.part("fit")[:2 * h, :2 * w].reshape(h, 2, w, 2, 3).all(axis=(1, 3))
            cam = Camera(self.camera.profile, gsf=self.camera.gsf,
                         effects=[(e.name, scale_px(e, p, 0.5)) for e, p in self.camera.effects],
                         convolver=self.camera.convolver)
            try:
                c = GapProblem(half(self.radiance), half(self.real), cam, self.exposure_ms,
                               snr_floor=self.snr_floor)
            except InputError:
                c = None
            else:
                c._tile_px = self.tile_px // 2
                c.mask = c.mask & fit
                if c.mask.sum() < 100:
                    c = None
        self._coarse = c
        return c

    def fit_effect(self, name: str, sweeps: int | None = None, grid: int | None = None,
                   base=None, start: dict | None = None) -> dict:
        """Fit one effect's parameters to close the gap **on the fit tiles only** (see
        :meth:`part`); the gap on all valid samples (``gap_after``) and on the held-out tiles
        (``gap_test``) are reported. ``base``: effects (``(Effect, params)``) already in the
        simulator (default the camera's; a combination adds the effects chosen so far).

        An *amplitude* parameter (the output is affine in it: a reflectance, a glare amplitude,
        a diffracted share) is solved by variable projection: for each setting of the others,
        the simulation is ``sim_0 + A * S`` with ``S`` from one extra run, and ``A`` is chosen on a
        dense log grid at the cost of array arithmetic. The other continuous parameters are
        searched by coordinate descent on shrinking grids (robust on these small non-convex
        problems, where a line-search method such as Powell stalls), integers by enumeration.

        Pyramid: on a large problem (:meth:`coarse`) the search runs first on the 2 x 2-binned
        fit tiles (pixel lengths halved, :func:`scale_px`), then at full resolution from there
        (``start``): one sweep of ``REFINE_GRID`` points over ``REFINE_WIDTH`` of each
        parameter's unit range and integers within 1 of the coarse value. Effects on the
        electrons or readout (blooming, line patterns: per-pixel, not scale-invariant) and seeded patterns
        are fitted at full resolution only.
        """
        base_effects = list(self.camera.effects) if base is None else list(base)
        if start is None and _pyramid_ok(name, base_effects):
            coarse = self.coarse()
            if coarse is not None:
                cbase = None if base is None else [(e, scale_px(e, p, 0.5)) for e, p in base]
                rc = coarse.fit_effect(name, sweeps, grid, base=cbase)
                return self.fit_effect(name, 1, REFINE_GRID, base=base,
                                       start=scale_px(EFFECTS[name], rc["params"], 2.0))
        sweeps = self.fit_sweeps if sweeps is None else sweeps
        grid = self.fit_grid if grid is None else grid
        init, fixed = self.initial_guess(name)
        if start is not None:
            init = dict(init, **{k: v for k, v in start.items() if k not in fixed})
        eff, defaults = resolve(name, init)
        amp = next((k for k, p in eff.params.items() if p.amplitude and k not in fixed), None)
        cont = [k for k, p in eff.params.items()
                if k not in fixed and k != amp and not _is_int(p)]
        ints = [k for k, p in eff.params.items() if k not in fixed and _is_int(p)]
        idx = self._fit_samples()
        lr = self.log_real.ravel()[idx]

        def gap_v(v):
            q = lr - np.log(np.clip(v, 1e-12, None))
            return float(np.sqrt(np.mean(q * q)))

        def gap_amp(A, Sv):
            """``gap_v(clip(s0v + A * Sv, 0, sat))`` in one buffer (the same values: clipping
            to [0, sat] and then from 1e-12 is clipping to [1e-12, sat])."""
            t = np.multiply(Sv, A)
            t += s0v
            np.maximum(t, 1e-12, out=t)
            np.minimum(t, self.sat, out=t)
            np.log(t, out=t)
            np.subtract(lr, t, out=t)
            return float(np.sqrt(np.mean(t * t)))

        def camera_with(params):
            specs = [(e.name, p) for e, p in base_effects] + [(name, params)]
            return Camera(self.camera.profile, gsf=self.camera.gsf, effects=specs,
                          convolver=self.camera.convolver)

        transforms = [_Transform(eff.params[k]) for k in cont]
        if amp is not None:
            pa = eff.params[amp]
            a_ref = float(pa.default)
            amps = np.concatenate([[0.0], np.geomspace(max(pa.lo, a_ref * 1e-3), pa.hi, 16)])
            if base is None:
                sim0 = self.base_sim  # amplitude 0: the effect adds nothing
            else:
                sim0 = self.simulate(Camera(self.camera.profile, gsf=self.camera.gsf,
                                            effects=[(e.name, p) for e, p in base_effects],
                                            convolver=self.camera.convolver))
            s0v = sim0.ravel()[idx]

        def evaluate(u, ivals):
            params = dict(defaults)
            for k, t, ui in zip(cont, transforms, u):
                params[k] = t.to_param(ui)
            params.update(ivals)
            try:
                if amp is None:
                    return gap_v(self.simulate(camera_with(params)).ravel()[idx]), params
                params[amp] = a_ref
                Sv = (self.simulate(camera_with(params)).ravel()[idx] - s0v) / a_ref
                best_a, best_v = _amplitude(lambda A: gap_amp(A, Sv), amps)
                params[amp] = best_a
                return best_v, params
            except InputError:
                return 1e9, params

        ivals = {k: defaults[k] for k in ints}
        best_u = np.array([t.to_unit(defaults[k]) for k, t in zip(cont, transforms)])
        best_val, best_params = evaluate(best_u, ivals)

        def enumerate_ints(keys):
            nonlocal best_val, ivals, best_params
            for k in keys:
                p = eff.params[k]
                lo, hi = int(p.lo), int(p.hi)
                if start is not None and k in start:  # refining: next to the coarse value
                    lo, hi = max(lo, int(start[k]) - 1), min(hi, int(start[k]) + 1)
                for v in range(lo, hi + 1):
                    if float(v) == float(ivals[k]):
                        continue  # the current value: evaluated
                    trial = dict(ivals, **{k: float(v)})
                    val, prm = evaluate(best_u, trial)
                    if val < best_val:
                        best_val, ivals, best_params = val, trial, prm

        if start is None and cont:
            # integers first at the starting values too (those without a data-driven start):
            # continuous parameters fitted under a wrong blade count (6 spikes against 8)
            # stay wrong when it is corrected
            enumerate_ints([k for k in ints if k not in init])
        # parameters with a data-driven start are searched locally, the rest over their range
        widths = np.array([(REFINE_WIDTH if start is not None and k in start else 0.08)
                           if k in init else 1.0 for k in cont])
        for _sweep in range(sweeps if cont else 1):
            for i in range(len(cont)):
                width = widths[i]
                lo_u, hi_u = max(0.0, best_u[i] - width / 2), min(1.0, best_u[i] + width / 2)
                for v in np.linspace(lo_u, hi_u, grid):
                    if abs(v - best_u[i]) < 1e-12:
                        continue  # the current point: evaluated
                    trial = best_u.copy()
                    trial[i] = v
                    val, prm = evaluate(trial, ivals)
                    if val < best_val:
                        best_u, best_val, best_params = trial, val, prm
            widths /= 3.0
        enumerate_ints(ints)
        params = {k: float(v) for k, v in best_params.items()}
        cam = camera_with(params)
        sim = self.simulate(cam)
        return {"effect": name, "params": params, "gap_after": self.gap(sim),
                "gap_fit": self.gap(sim, "fit"), "gap_test": self.gap(sim, "test"),
                "n_params": len(cont) + len(ints) + (amp is not None), "camera": cam,
                "sim": sim}

    def diagnose(self, candidates=None, combine: bool = True) -> dict:
        """Fit every candidate on the fit tiles, rank them by the share of the excess they
        explain on the held-out tiles (ties: by the gap on all samples), grow a combination
        greedily and state a verdict (:func:`simgen.gap.verdict.verdict`)."""
        from simgen.gap.verdict import verdict

        cands = [c for c in (candidates or DEFAULT_CANDIDATES)
                 if c not in {e.name for e, _ in self.camera.effects}]
        for c in cands:
            if c not in EFFECTS:
                raise InputError(f"gap: candidate effect {c!r} unknown "
                                 f"(one of {', '.join(sorted(EFFECTS))})")
        s = CrossFit(self) if self.CROSS_FIT else self  # who fits and scores
        g0 = self.gap(self.base_sim)
        floor = self.noise_floor()
        excess = g0**2 - floor**2
        test0 = s.excess_test(self.base_sim)
        ranked, cameras, sims = [], {}, {}
        if test0["significant"] or not combine:
            for c, r in zip(cands, s._map_fits(s.fit_effect, cands)):
                cameras[c] = r.pop("camera")
                sim = r.pop("sim", None)
                if sim is None:
                    sim = s.simulate(cameras[c])
                sims[c] = sim
                s.measure_floor(cameras[c], sim)
                r.setdefault("gap_test", s.gap(sim, "test"))
                r["shrink"] = 1.0 - r["gap_after"] / g0 if g0 > 0 else 0.0
                r["explained"] = float(1.0 - (r["gap_after"] ** 2 - self.noise_floor("all", sim)
                                              ** 2) / excess) if excess > 0 else 0.0
                r["explained_test"] = s.explained_share(sim, "test")
                ranked.append(r)
        ranked.sort(key=lambda r: (-r["explained_test"], r["gap_after"]))
        best = ranked[0] if ranked else None
        combo, final_sim = grow_combination(s, ranked, cameras, sims, g0, combine)
        report = {
            "gap_before": g0,
            "noise_floor": floor,
            "noise_floor_predicted": self.predicted_noise_floor(),
            "valid_pixels": int(self.mask.sum()),
            "tile_px": self.tile_px,
            "excess_test": test0,
            "where_before": self.localise(self.base_sim),
            "candidates": ranked,
            "best": best,
            "cross_fit": bool(self.CROSS_FIT),
            "combination": combo,
        }
        # the simulation with the best explanation added: simulated once, kept for reports
        self.best_sim = None if best is None else sims[best["effect"]]
        if best is not None:
            report["where_after"] = self.localise(self.best_sim)
            report["where_remaining"] = self.localise(final_sim)
            report["excess_test_after"] = s.excess_test(final_sim)
        report["structure"] = self.structure(final_sim)
        report["verdict"] = verdict(report)
        return report


def _amplitude(f, amps: np.ndarray, iters: int = 8) -> tuple[float, float]:
    """Minimise ``f`` over an amplitude: the best of the grid ``amps`` (0, then log-spaced),
    then a golden-section search between its grid neighbours (in log amplitude where both
    are positive), ``iters`` steps (the bracket shrinks to 0.618^iters)."""
    vals = [f(float(A)) for A in amps]
    i = int(np.argmin(vals))
    best_a, best_v = float(amps[i]), float(vals[i])
    lo, hi = float(amps[max(i - 1, 0)]), float(amps[min(i + 1, len(amps) - 1)])
    log = lo > 0
    a, b = (math.log(lo), math.log(hi)) if log else (lo, hi)
    g = (math.sqrt(5.0) - 1.0) / 2.0

    def at(t):
        return math.exp(t) if log else t

    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(at(c)), f(at(d))
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(at(c))
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(at(d))
    for t, v in ((c, fc), (d, fd)):
        if v < best_v:
            best_a, best_v = at(t), float(v)
    return best_a, best_v


def scale_px(eff, params: dict, factor: float) -> dict:
    """``params`` of ``eff`` for an image ``factor`` times as wide: its pixel lengths
    (``Param.px``) scaled, clipped to their bounds."""
    out = dict(params)
    for k, p in eff.params.items():
        if p.px and k in out:
            out[k] = float(min(max(out[k] * factor, p.lo), p.hi))
    return out


def _pyramid_ok(name: str, base_effects) -> bool:
    """Can ``name`` on top of ``base_effects`` be fitted on a binned image? Not per-pixel
    electron- and readout-stage effects (blooming spills charge to the next *row*; line
    patterns) nor seeded random patterns (drawn anew at another size)."""
    effs = [EFFECTS[name]] + [e for e, _ in base_effects]
    return all(e.stage not in ("electrons", "readout") and "seed" not in e.params for e in effs)


def _is_int(p) -> bool:
    return float(p.default).is_integer() and float(p.lo).is_integer() and \
        float(p.hi).is_integer() and p.hi - p.lo <= 32 and p.lo >= 1


class _Transform:
    """Maps a parameter's range to [0, 1], logarithmically where it spans decades."""

    def __init__(self, p):
        self.lo, self.hi = float(p.lo), float(p.hi)
        d = float(p.default)
        self.log = self.lo >= 0 and d > 0 and self.hi / d >= 20
        if self.log:
            self.a = math.log10(max(self.lo, d * 1e-3))
            self.b = math.log10(self.hi)

    def to_param(self, u):
        u = min(max(float(u), 0.0), 1.0)
        if self.log:
            return 10 ** (self.a + u * (self.b - self.a))
        return self.lo + u * (self.hi - self.lo)

    def to_unit(self, v):
        if self.log:
            return (math.log10(max(v, 10**self.a)) - self.a) / (self.b - self.a)
        return (v - self.lo) / (self.hi - self.lo) if self.hi > self.lo else 0.0


# ---------------------------------------------------------------------------------------------
# validation on data whose effect was withheld from the simulator

def read_capture(radiance_path, real_path) -> tuple[np.ndarray, np.ndarray]:
    """The scene radiance EXR (3 channels) and the real capture EXR (linear DN above black; a
    one-channel capture is repeated to R, G, B) of a diagnosis."""
    from simgen.io.exr import read_exr, validate_radiance

    radiance = validate_radiance(read_exr(radiance_path), radiance_path, channels=3)
    real = read_exr(real_path)
    if real.shape[2] == 1:
        real = np.repeat(real, 3, axis=2)
    return radiance, real


def diagnose_capture(profile, radiance: np.ndarray, real: np.ndarray, exposure_ms: float,
                     candidates, *, gsf=None, effects=(), white_balance_gains=None,
                     radiance_path=None, real_path=None, ccm=None) -> tuple[GapProblem, dict]:
    """Diagnose ``real`` against the simulator of ``profile`` (its effects plus ``effects``, GSF
    ``gsf`` or the profile's); returns the problem and :meth:`GapProblem.diagnose`'s report with
    ``camera``, ``radiance``, ``real`` (the file names) and ``exposure_ms`` added."""
    cam = Camera(profile, gsf=gsf, effects=list(profile.effects) + list(effects))
    prob = GapProblem(radiance, real, cam, exposure_ms, white_balance_gains=white_balance_gains,
                      ccm=ccm)
    rep = prob.diagnose(list(candidates))
    rep.update(camera=profile.id, radiance=str(radiance_path), real=str(real_path),
               exposure_ms=exposure_ms)
    return prob, rep
