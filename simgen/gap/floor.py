"""The noise floor of a gap diagnosis, measured the way the data is made, and the tests
against it (a mixin of :class:`simgen.gap.diagnose.GapProblem`).

A perfect simulator leaves the sensor noise: the floor is the squared log residual of the
simulator's own noisy captures (``camera.capture``: shot, read and dark noise, DSNU/PRNU, CFA
and demosaicing, ADC) against its noise-free mean, on the samples that pass the same validity
test as the real capture. The EMVA 1288 prediction ``(sigma_y / mu_y)^2`` (Release 4.0,
eq. (9)) misses the demosaiced R/B part and is only the fallback where no draw is valid. The
floor follows the signal: a candidate simulation gets its own draws (:meth:`NoiseFloor.
measure_floor`).

The host class provides ``camera``, ``exposure_ms``, ``base_sim``, ``mask``, ``sat``,
``snr_floor``, ``optical()``, ``noise_sigma()``, ``part()``, ``tiles()``, ``residual()`` and
``gap()``.
"""

from __future__ import annotations

import math

import numpy as np

from simgen.camera.model import Camera
from simgen.gap.verdict import NO_GAP_MARGIN, Z_NO_GAP

P_NO_GAP = 0.5 * math.erfc(Z_NO_GAP / math.sqrt(2.0))  # one-sided normal p of z = Z_NO_GAP


class NoiseFloor:
    """Noise-floor measurement and the excess / improvement tests (see the module docstring)."""

    noise_draw_count = 2

    def noise_draws(self, camera: Camera | None = None) -> list:
        """Independent noisy captures of the simulator itself (``camera.capture``: shot, read,
        dark noise, the fixed patterns, CFA and demosaicing, ADC), seeded apart from any real
        capture; their log ratio to the noise-free mean is what a perfect simulator leaves.
        ``camera``: of that simulator (a candidate added) instead of the problem's."""
        cam = self.camera if camera is None else camera
        if camera is None and getattr(self, "_draws", None) is not None:
            return self._draws
        fpn = getattr(self.camera, "_fpn", None)
        if cam is not self.camera and fpn:
            cam._fpn = fpn  # same profile, same fixed patterns: computed once
        opt = self.optical(cam)
        draws = [cam.capture(opt, self.exposure_ms, seed=2**20 + 17 * i,
                             white_balance="none").linear.astype(np.float64)
                 for i in range(self.noise_draw_count)]
        if camera is None:
            self._draws = draws
        return draws

    def _sq_against(self, draws: list, mean: np.ndarray) -> list:
        """Squared log residual of each noise draw against the mean, on the samples where the
        draw passes the same validity test as the real capture (else NaN): the real capture's
        samples are selected by that test, so the draws must be too."""
        ls = np.log(np.clip(mean, 1e-12, None))
        out = []
        for dr in draws:
            ok = (dr > self.snr_floor * self.noise_sigma(dr)) & (dr < 0.95 * self.sat)
            with np.errstate(divide="ignore", invalid="ignore"):
                q = (np.log(np.clip(dr, 1e-12, None)) - ls) ** 2
            out.append(np.where(ok, q, np.nan))
        return out

    def _combine(self, q: list, mean: np.ndarray) -> np.ndarray:
        """Mean over the draws valid at a sample; the EMVA 1288 prediction where none is."""
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all draws invalid: NaN
            n = np.nanmean(np.stack(q), axis=0)
        rel = self.noise_sigma(mean) / np.clip(mean, 1e-12, None)
        return np.where(np.isfinite(n), n, rel**2)

    def _draw_sq(self, sim: np.ndarray | None = None) -> list:
        """:meth:`_sq_against` for the base draws, or for the draws measured for ``sim``
        (:meth:`measure_floor`)."""
        rec = self._floor_record(sim)
        if rec is not None:
            return rec[1]
        if getattr(self, "_draw_sq_cache", None) is None:
            self._draw_sq_cache = self._sq_against(self.noise_draws(), self.base_sim)
        return self._draw_sq_cache

    def _floor_record(self, sim):
        if sim is None or sim is self.base_sim:
            return None
        rec = self.__dict__.get("_floors", {}).get(id(sim))
        return rec if rec is not None and rec[0] is sim else None

    def measure_floor(self, camera: Camera, sim: np.ndarray) -> None:
        """Measure the floor of the simulator ``camera`` (mean ``sim``) from its own noise
        draws, for :meth:`noise_sq` of ``sim``: the floor follows the signal (a withheld
        vignetting darkens the corners of the real capture and raises their relative noise;
        judged against the floor of the simulator without it, even the true simulator leaves a
        "gap"). Subclasses whose draws are not captures of a camera keep the base floor."""
        if type(self).noise_draws is not NoiseFloor.noise_draws or sim is self.base_sim:
            return
        floors = self.__dict__.setdefault("_floors", {})
        m = self.mask
        if np.allclose(sim[m], self.base_sim[m], rtol=1e-4, atol=0.0):
            # the candidate changes nothing that is scored (amplitude 0): the base floor
            floors[id(sim)] = (sim, self._draw_sq(), self.noise_sq(), None)
            return
        q = self._sq_against(self.noise_draws(camera), sim)
        floors[id(sim)] = (sim, q, self._combine(q, sim), camera)

    def noise_sq(self, sim: np.ndarray | None = None) -> np.ndarray:
        """Per-sample squared log residual of a perfect simulator (mean over the draws that are
        valid there; the EMVA 1288 prediction where none is): of the simulator without
        candidates, or of the one whose mean is ``sim`` when its floor was measured
        (:meth:`measure_floor`; otherwise the base floor)."""
        rec = self._floor_record(sim)
        if rec is not None:
            return rec[2]
        if getattr(self, "_noise_sq", None) is None:
            self._noise_sq = self._combine(self._draw_sq(), self.base_sim)
        return self._noise_sq

    def predicted_noise_floor(self) -> float:
        """The EMVA 1288 floor ``rms(sigma_y / mu_y)`` (temporal noise and DSNU only)."""
        sim = self.base_sim
        rel = self.noise_sigma(sim) / np.clip(sim, 1e-12, None)
        return float(np.sqrt((rel[self.mask] ** 2).mean()))

    def noise_floor(self, part: str = "all", sim: np.ndarray | None = None) -> float:
        """rms log residual of the simulator's own noisy captures against its mean
        (:meth:`noise_draws`) over the valid samples of ``part``; at the signal of ``sim``
        when given (:meth:`noise_sq`)."""
        m = self.part(part)
        return float(np.sqrt(self.noise_sq(sim)[m].mean())) if m.any() else 0.0

    null_draw_count = 6

    def _exchangeable(self) -> bool:
        """Can the no-gap test draw captures exactly as the real one was made (the draws are
        plain captures of the camera, :meth:`noise_draws`, and the mask is the validity test
        at full resolution)? Subclasses with their own draws (photo pairs, joint folders) and
        pyramid levels use the two-draw test."""
        return type(self).noise_draws is NoiseFloor.noise_draws and "_tile_px" not in self.__dict__

    def null_draws(self, sim: np.ndarray | None = None) -> list:
        """``null_draw_count`` further captures of the simulator whose mean is ``sim`` (the
        base one, or a candidate measured by :meth:`measure_floor`), seeded apart from the
        floor's draws (:meth:`noise_draws`): stand-ins for a real capture under "no gap"."""
        rec = self._floor_record(sim)
        cam = self.camera if rec is None or rec[3] is None else rec[3]
        cache = self.__dict__.setdefault("_null_cache", {})
        key = id(cam)
        if key not in cache or cache[key][0] is not cam:
            fpn = getattr(self.camera, "_fpn", None)
            if cam is not self.camera and fpn:
                cam._fpn = fpn
            opt = self.optical(cam)
            cache[key] = (cam, [cam.capture(opt, self.exposure_ms, seed=2**21 + 31 * i,
                                            white_balance="none").linear.astype(np.float64)
                                for i in range(self.null_draw_count)])
        return cache[key][1]

    def excess_test(self, sim: np.ndarray, part: str = "all") -> dict:
        """Is the squared gap above the noise floor? (The stated no-gap test.)

        ``e = sum(d^2 - n^2) / N`` over the valid samples of ``part`` (``n^2``: the floor of
        :meth:`noise_sq`, from the two floor draws). Under "no gap" the real capture is one
        more capture of the simulator; the test compares it with ``null_draw_count`` (6) such
        captures made here (:meth:`null_draws`), each selected by the same validity test and
        scored by the same ``e`` against the same floor: ``excess = e_real - mean_j e_j``.
        The comparison is exact whatever the selection does. (Against the floor directly, ``e``
        was biased upward by ~5 % of the floor's square on rendered frames: samples next to a
        clipped source read it through the demosaicing, lie near the 0.95 x saturation
        validity limit, and count in the real capture when just below it while the draws at
        the same place are often above it and drop out; ``z`` of the null case averaged 3.6
        on a tunnel frame.) Its standard error comes from the spread of the per-tile sums over
        the null draws, ``se^2 = (1 + 1/K) sum_t s_t^2 / N^2`` (tiles are much larger than the
        demosaicing's correlation), so the test accounts for the number of pixels through the
        tiles and their spread; ``z = excess / se`` is referred to Student's t with the
        Welch-Satterthwaite degrees of freedom ``nu = (K - 1) (sum_t s_t^2)^2 / sum_t s_t^4``
        (a few dominant tiles leave few degrees of freedom). Significant when the one-sided
        ``p`` is below that of ``z = Z_NO_GAP`` under the normal law (0.00135) and
        ``excess_rel = excess / floor^2 >= NO_GAP_MARGIN``.

        Problems whose draws are not plain captures (:meth:`_exchangeable`: photo pairs,
        joint folders, pyramid levels) use the two-draw test: ``e`` against the floor, the
        standard error from the tile sums of the difference of the two floor draws."""
        from scipy import stats

        m = self.part(part)
        d = self.residual(sim)
        n2 = self.noise_sq(sim)
        tid = self.tiles().ravel()
        ntiles = int(tid.max()) + 1

        def tile_sums(x, mask):
            return (np.bincount(tid, weights=np.where(mask, x, 0.0).sum(axis=2).ravel(),
                                minlength=ntiles),
                    np.bincount(tid, weights=mask.sum(axis=2).ravel().astype(np.float64),
                                minlength=ntiles))

        S, N = tile_sums(d * d - n2, m)
        keep = N > 0
        k = int(keep.sum())
        e = float(S.sum() / N.sum())
        f2 = float(n2[m].mean()) if m.any() else 0.0
        out = {"tiles": k}
        if self._exchangeable():
            ls = np.log(np.clip(sim, 1e-12, None))
            base = self.base_sim
            simok = (base > self.snr_floor * self.noise_sigma(base)) & (base < 0.95 * self.sat)
            geom = self.tile_split(part) & simok
            X, E = [], []
            for dr in self.null_draws(sim):
                mj = geom & (dr > self.snr_floor * self.noise_sigma(dr)) & (dr < 0.95 * self.sat)
                with np.errstate(divide="ignore", invalid="ignore"):
                    q = (np.log(np.clip(dr, 1e-12, None)) - ls) ** 2 - n2
                Sj, Nj = tile_sums(np.where(mj, q, 0.0), mj)
                X.append(Sj)
                E.append(Sj.sum() / max(Nj.sum(), 1.0))
            K = len(X)
            offset = float(np.mean(E))
            v = np.var(np.stack(X)[:, keep], axis=0, ddof=1)
            excess = e - offset
            se = float(np.sqrt((1.0 + 1.0 / K) * v.sum()) / N.sum())
            dof = float((K - 1) * v.sum() ** 2 / (v**2).sum()) if (v**2).sum() > 0 else math.inf
            out.update(null_draws=K, null_offset=offset / f2 if f2 > 0 else 0.0, dof=dof)
        else:
            q = self._draw_sq(sim)
            excess = e
            if len(q) >= 2:
                # Var(d^2 - (n1^2 + n2^2) / 2) = 1.5 Var(n^2) = 0.75 Var(n1^2 - n2^2) per tile
                T, _ = tile_sums(np.nan_to_num(q[0] - q[1]), m)
                se = float(np.sqrt(0.75 * (T[keep] ** 2).sum()) / N.sum())
            else:
                se = float(np.sqrt(((S[keep] - e * N[keep]) ** 2).sum() * k / max(k - 1, 1))
                           / N.sum())
            dof = math.inf
        z = excess / se if se > 0 else (math.inf if excess > 0 else 0.0)
        p = float(stats.t.sf(z, dof)) if math.isfinite(dof) else float(stats.norm.sf(z))
        rel = excess / f2 if f2 > 0 else math.inf
        out.update(excess=float(excess), se=float(se), z=float(z), p=p, excess_rel=float(rel),
                   significant=bool(p < P_NO_GAP and rel >= NO_GAP_MARGIN))
        return out

    def explained_share(self, sim: np.ndarray, part: str = "test", base=None) -> float:
        """Share of the excess over the floor on ``part`` that ``sim`` removes: ``1 - (g1^2 -
        f1^2) / (g0^2 - f0^2)``, each floor at its own simulation's signal (:meth:`noise_sq`)."""
        base = self.base_sim if base is None else base
        g0, f0 = self.gap(base, part), self.noise_floor(part, base)
        g1, f1 = self.gap(sim, part), self.noise_floor(part, sim)
        ex = g0**2 - f0**2
        return float(1.0 - (g1**2 - f1**2) / ex) if ex > 0 else 0.0

    def improvement_test(self, sim_before: np.ndarray, sim_after: np.ndarray,
                         part: str = "test") -> dict:
        """Does ``sim_after`` fit ``part`` better than ``sim_before``, beyond what noise does?
        With ``Delta = log(sim_after) - log(sim_before)`` the drop of the squared residual is
        ``d_b^2 - d_a^2 = 2 d_b Delta - Delta^2``; its noise part ``2 n Delta`` is what a
        change that does not bring the simulation closer to the truth can gain by chance. ``z``
        is the total drop (each squared residual less its own floor, :meth:`noise_sq`) over
        the standard error of that noise part, taken over the interleaved tiles from the
        difference of the two noise draws, ``(n_1 - n_2) / sqrt(2)``, so that the demosaicing's
        correlation of neighbouring samples is in it (tiles close to independent, see
        :meth:`excess_test`). A tile-paired t statistic would count a gain that is real but
        concentrated (a ghost covers few tiles) as spread and miss it. ``reduction``: the mean
        per-sample drop."""
        m = self.part(part)
        d0, d1 = self.residual(sim_before), self.residual(sim_after)
        x = (d0 * d0 - self.noise_sq(sim_before)) - (d1 * d1 - self.noise_sq(sim_after))
        tid = self.tiles().ravel()
        D = np.bincount(tid, weights=np.where(m, x, 0.0).sum(axis=2).ravel())
        N = np.bincount(tid, weights=m.sum(axis=2).ravel().astype(np.float64))
        tot = float(D.sum())
        res = self._draw_res()
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.log(np.clip(sim_after, 1e-12, None)) - np.log(np.clip(sim_before, 1e-12,
                                                                             None))
        if len(res) >= 2:
            e = np.nan_to_num((res[0] - res[1]) / math.sqrt(2.0))
        else:  # one draw: its own residual (the mean is noise-free)
            e = np.nan_to_num(res[0])
        C = np.bincount(tid, weights=np.where(m, 2.0 * e * delta, 0.0).sum(axis=2).ravel())
        se = float(np.sqrt((C[N > 0] ** 2).sum()))
        z = tot / se if se > 0 else (math.inf if tot > 0 else 0.0)
        return {"z": float(z), "reduction": tot / max(float(N.sum()), 1.0),
                "tiles": int((N > 0).sum())}

    def _draw_res(self) -> list:
        """Log residual of each base noise draw against ``base_sim`` (NaN where the draw is
        not valid; see :meth:`_sq_against`)."""
        if getattr(self, "_draw_res_cache", None) is None:
            q = self._draw_sq()
            ls = np.log(np.clip(self.base_sim, 1e-12, None))
            self._draw_res_cache = [
                np.where(np.isfinite(qi), np.log(np.clip(dr, 1e-12, None)) - ls, np.nan)
                for qi, dr in zip(q, self.noise_draws())]
        return self._draw_res_cache
