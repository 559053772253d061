"""Benchmark: GSF fit of one camera and joint fit of 5 cameras at full sensor resolution.

For each camera the point-source pair is made at the profile's full resolution: ``l_in`` from the
Mitsuba rig (2 mm aperture at 3 m, on axis), the capture ``l_in conv g_true`` by the project's
full-frame float64 FFT convolution plus Gaussian noise from a merged-HDR noise model (a floor
3e-9 of the peak and shot noise), with its sigma map. Timed: the fit from the in-memory arrays
(valid-pixel mask, stratified sampling and the least-squares fit) for one camera
(``ids_ui3860cp``, model ``exp``) and the joint ``exp`` fit of all 5 cameras (each camera fitted
alone is not included). Baseline measured in the same run: one full-frame FFT convolution
(``simgen.camera.convolve``, kernel spectrum cached) of each camera's frame; the ratio is fit seconds /
convolution seconds (sum over the cameras for the joint fit). Target: joint fit <= 60 s on 2
cores.

    python benchmarks/calibrate.py [--json] [--cameras a b ...]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

CAMERAS = ["ids_ui3860cp", "ids_ui3140cp", "gopro_hero5", "canon_eos2000d", "sony_a7r_55mm"]


def make_pair(prof, rng, want_radii=False):
    from simgen.calibrate import rig
    from simgen.calibrate.pairs import CalibrationPair, to_channel
    from simgen.camera.convolve import Convolver

    l_in, _ = rig.render_rig(prof, (0.0, 0.0), spp=64)
    lin = to_channel(l_in)
    conv = Convolver(max_cached=1)
    g = rig.true_gsf(prof)
    clean = conv(lin, g)  # builds and caches the kernel spectrum
    t = time.perf_counter()
    clean = conv(lin, g)
    t_conv = time.perf_counter() - t
    del conv
    peak = float(clean.max())
    floor = 3e-9 * peak
    sigma = np.sqrt(floor ** 2 + clean * (1e-9 * peak))
    capt = clean + sigma * rng.standard_normal(clean.shape)
    radii = None
    if want_radii:  # radii where the true glare is above the noise floor (5 sigma)
        ay, ax = np.nonzero(lin > 0)
        w = lin[ay, ax]
        cy, cx = (ay * w).sum() / w.sum(), (ax * w).sum() / w.sum()
        yy, xx = np.indices(clean.shape, dtype=np.float32)
        rho = np.hypot(yy - np.float32(cy), xx - np.float32(cx))
        radii = np.unique(np.round(rho[clean >= 5 * sigma]).astype(np.int64)).astype(float)
    del clean
    pair = CalibrationPair(prof.id, lin, capt, sigma, floor, f"{prof.id} (full resolution)",
                           {"reference_width_px": float(prof.width)})
    return pair, t_conv, radii


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cameras", nargs="+", default=CAMERAS)
    args = ap.parse_args(argv)
    from simgen.calibrate.fit import fit_samples
    from simgen.calibrate.pairs import sample_pairs
    from simgen.camera.profile import load_profile

    rng = np.random.default_rng(0)
    pairs, convs, sizes = [], {}, {}
    radii = None
    for i, name in enumerate(args.cameras):
        prof = load_profile(name)
        pair, t_conv, rr = make_pair(prof, rng, want_radii=i == 0)
        if i == 0:
            radii, true0 = rr, prof
        pairs.append(pair)
        convs[prof.id] = t_conv
        sizes[prof.id] = [prof.width, prof.height]
    one = pairs[0]
    t = time.perf_counter()
    s1 = sample_pairs([one])
    r1 = fit_samples(s1, "exp")
    t_one = time.perf_counter() - t
    from simgen.calibrate import rig

    g0 = rig.true_gsf(true0)
    err = np.abs(r1.gsf.radial(radii) / g0.radial(radii) - 1)
    t = time.perf_counter()
    sj = sample_pairs(pairs)
    t_sample = time.perf_counter() - t
    rj = fit_samples(sj, "exp")
    t_joint = time.perf_counter() - t
    res = {
        "cameras": sizes,
        "single_camera": one.name,
        "single_fit_s": t_one,
        "single_fit_nfev": r1.nfev,
        "single_fit_samples": int(sum(s.t.size for s in s1)),
        "single_max_rel_err_g": float(err.max()),
        "single_r_max": float(radii.max()),
        "joint_fit_s": t_joint,
        "joint_fit_nfev": rj.nfev,
        "joint_sampling_s": t_sample,
        "joint_fit_samples": int(sum(s.t.size for s in sj)),
        "baseline_fft_convolution_s": convs,
        "ratio_single_to_fft": t_one / convs[one.name],
        "ratio_joint_to_fft_sum": t_joint / sum(convs.values()),
        "target_joint_s": 60.0,
        "meets_target": t_joint <= 60.0,
        "single_params": r1.params,
        "joint_params": rj.params,
    }
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"single-camera fit ({one.name}, {sizes[one.name][0]}x{sizes[one.name][1]}): "
              f"{t_one:.2f} s = {res['ratio_single_to_fft']:.2f} x one FFT convolution "
              f"({convs[one.name]:.2f} s)")
        print(f"joint fit of {len(pairs)} cameras: {t_joint:.2f} s = "
              f"{res['ratio_joint_to_fft_sum']:.2f} x their FFT convolutions "
              f"({sum(convs.values()):.2f} s); target <= 60 s: "
              f"{'met' if res['meets_target'] else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
