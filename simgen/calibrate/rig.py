"""The simulated point-source calibration rig and its capture as a raw exposure stack.

Rig (the GSF calibration set-up of Alam, Kaleem and Kelouwani, 2024): a small light source
behind a circular aperture of diameter ``d`` (2 mm) with radiance ``phi`` (cd/m^2, white: R = G
= B = phi), i.e. luminous intensity ``I = phi * pi d^2 / 4`` (cd), at a stated distance from the
camera, on or off the optical axis, in an otherwise black room. It is rendered with Mitsuba 3 as
a ``disk`` area emitter facing the camera on black, through a pinhole ``perspective`` sensor
with the profile's focal length and pixel pitch (``f_px = f / pitch``) and a box pixel filter,
so each pixel holds the area-average radiance of the disk over the pixel: the glare-free
radiance map ``l_in``. Only a crop of the film around the disk is rendered (Mitsuba
``crop_offset``); the rest of the frame is exactly black.

Frames may be the full sensor or a **window** (``width x height`` pixels at the sensor's native
pitch, centred on the optical axis): a window is the full-resolution frame restricted to a crop,
so the GSF applies at native pixel scale (``reference_width_px`` is dropped: radii are full-
resolution pixels). Nothing outside the window is lit, so the crop's capture equals the full
frame's capture on the crop exactly.

Capture: every exposure goes through the camera model (:class:`simgen.camera.model.Camera`: GSF
convolution, PRNU, shot/dark/read noise, DSNU, full-well clip, ADC; no optical effects such as
vignetting so that ``l_in conv g`` is the whole optics) and the **raw** samples are kept (no
demosaicing: with a white source and an achromatic GSF every CFA site, divided by its channel's
``dn_per_unit_radiance``, measures ``(l_in conv g)`` at that site). A dark frame is taken at every
exposure (same exposure, lens capped) and subtracted in the merge. Exposure series:
``t_1`` makes the brightest noise-free raw sample 50 % of saturation (no saturated pixel, checked
on the noisy frame and halved until true), ``t_k = t_1 * ratio^(k-1)``; default 8 exposures at
ratio 8 (``t_8 / t_1 = 8^7 ~ 2e6``, 21 stops): the depth the slowly decaying second terms of the
``exp-sum`` profiles need (with ratio 4 the Sony a7R + 55 mm tail stays below the floor beyond
20 px and its recovery error reaches 13 %; with ratio 8 every profile is below 1 %).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.camera.gsf import GSF, ParametricGSF
from simgen.errors import InputError

# the rig's defaults: the one source of the ``simgen calibrate simulate`` defaults too
APERTURE_DIAMETER_MM = 2.0
DEFAULT_DISTANCE_M = 3.0
DEFAULT_RADIANCE = 1.0e6  # cd/m^2: a bright lamp behind the aperture (headlamp order)
DEFAULT_EXPOSURES = 8  # exposures in the stack
DEFAULT_RATIO = 8.0  # t_k+1 / t_k: 8 exposures at ratio 8 span 8^7 ~ 2e6
DEFAULT_SPP = 256  # Mitsuba samples per pixel


@dataclass(frozen=True)
class RigFrame:
    """Where the captured frame lies on the sensor: full sensor ``W x H`` and the window."""

    sensor_width: int
    sensor_height: int
    x0: int
    y0: int
    width: int
    height: int
    f_px: float

    @property
    def windowed(self) -> bool:
        return (self.width, self.height) != (self.sensor_width, self.sensor_height)


def rig_frame(profile, width: int | None = None, height: int | None = None) -> RigFrame:
    """The full sensor, or a ``width x height`` native-pitch window centred on the axis."""
    W, H = int(profile.width), int(profile.height)
    w = W if width is None else int(width)
    h = H if height is None else int(height)
    if not (3 <= w <= W and 3 <= h <= H):
        raise InputError(f"{profile.path or profile.id}: window {w} x {h} must lie within the "
                         f"sensor {W} x {H}")
    return RigFrame(W, H, (W - w) // 2, (H - h) // 2, w, h, float(profile.focal_length_px()))


def aperture_diameter_px(profile, distance_m: float, aperture_mm: float = APERTURE_DIAMETER_MM
                         ) -> float:
    """Diameter of the aperture's image in pixels: ``f d / (D pitch)`` (thin lens, D >> f)."""
    return profile.focal_length_mm * 1e-3 * aperture_mm * 1e-3 / distance_m / (
        profile.sensor.pixel_pitch_um * 1e-6)


def native_gsf(gsf: GSF) -> GSF:
    """The GSF at native (full-resolution) pixel scale: ``reference_width_px`` dropped."""
    if getattr(gsf, "reference_width_px", None) is None:
        return gsf
    return dataclasses.replace(gsf, reference_width_px=None)


def render_rig(profile, position=(0.0, 0.0), *, distance_m: float = DEFAULT_DISTANCE_M,
               aperture_mm: float = APERTURE_DIAMETER_MM, radiance: float = DEFAULT_RADIANCE,
               width: int | None = None, height: int | None = None, spp: int = DEFAULT_SPP,
               variant: str | None = None, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Render ``l_in`` (H x W x 3 float32 radiance, cd/m^2) of the rig with Mitsuba.

    ``position``: (x, y) in normalised frame coordinates, -1..1 from the frame centre to its
    right/bottom edge (0, 0 = on the optical axis for an axis-centred frame).
    """
    if not (distance_m > 0 and math.isfinite(distance_m)):
        raise InputError(f"distance_m = {distance_m} must be a positive number")
    if not (aperture_mm > 0 and math.isfinite(aperture_mm)):
        raise InputError(f"aperture_mm = {aperture_mm} must be a positive number")
    if not (radiance > 0 and math.isfinite(radiance)):
        raise InputError(f"radiance = {radiance} must be a positive number")
    px, py = (float(v) for v in position)
    if not (-1.0 <= px <= 1.0 and -1.0 <= py <= 1.0):
        raise InputError(f"position {px},{py} must lie in -1..1 (normalised frame coordinates)")
    fr = rig_frame(profile, width, height)
    d_px = aperture_diameter_px(profile, distance_m, aperture_mm)
    if d_px >= min(fr.width, fr.height) / 2:
        raise InputError(f"{profile.path or profile.id}: aperture larger than the frame (its image "
                         f"is {d_px:.1f} px across in a {fr.width} x {fr.height} frame at "
                         f"{distance_m} m; move the source back or use a smaller aperture)")
    # disk centre in full-sensor continuous pixel coordinates (pixel i covers [i, i+1))
    u = fr.x0 + fr.width / 2.0 + px * (fr.width / 2.0 - d_px / 2.0 - 2.0)
    v = fr.y0 + fr.height / 2.0 + py * (fr.height / 2.0 - d_px / 2.0 - 2.0)
    cx, cy = fr.sensor_width / 2.0, fr.sensor_height / 2.0
    d = np.array([(u - cx) / fr.f_px, (v - cy) / fr.f_px, 1.0])
    d /= np.linalg.norm(d)
    centre = d * distance_m
    # image of the disk: a slightly elliptical spot off axis; crop with margin
    half = 0.5 * d_px / max(d[2], 1e-6) + 3.0
    cx0 = max(fr.x0, int(math.floor(u - half)))
    cy0 = max(fr.y0, int(math.floor(v - half)))
    cx1 = min(fr.x0 + fr.width, int(math.ceil(u + half)))
    cy1 = min(fr.y0 + fr.height, int(math.ceil(v + half)))
    import mitsuba as mi

    from simgen.render.renderer import select_variant

    var = select_variant(variant)
    if mi.variant() != var:
        mi.set_variant(var)
    T = mi.ScalarTransform4f
    fov = math.degrees(2.0 * math.atan(fr.sensor_width / 2.0 / fr.f_px))
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": {
            "type": "perspective", "fov": fov, "fov_axis": "x",
            # up = -y: image x grows with camera +x, image y with camera +y (pinhole mapping)
            "to_world": T.look_at(origin=[0, 0, 0], target=[0, 0, 1], up=[0, -1, 0]),
            "sampler": {"type": "stratified", "sample_count": int(spp), "seed": int(seed)},
            "film": {"type": "hdrfilm", "width": fr.sensor_width, "height": fr.sensor_height,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb",
                     "crop_offset_x": cx0, "crop_offset_y": cy0,
                     "crop_width": cx1 - cx0, "crop_height": cy1 - cy0},
        },
        "aperture": {
            "type": "disk",
            "to_world": T.look_at(origin=centre.tolist(), target=[0, 0, 0], up=[0, 1, 0])
            @ T.scale(aperture_mm * 1e-3 / 2.0),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [radiance] * 3}},
        },
    })
    crop = np.array(mi.render(scene), dtype=np.float32)[:, :, :3]
    img = np.zeros((fr.height, fr.width, 3), dtype=np.float32)
    img[cy0 - fr.y0:cy1 - fr.y0, cx0 - fr.x0:cx1 - fr.x0] = crop
    info = {
        "position": [px, py],
        "distance_m": float(distance_m),
        "aperture_mm": float(aperture_mm),
        "radiance_cd_m2": float(radiance),
        "intensity_cd": float(radiance * math.pi * (aperture_mm * 1e-3) ** 2 / 4.0),
        "aperture_diameter_px": float(d_px),
        "centre_px": [float(u - fr.x0 - 0.5), float(v - fr.y0 - 0.5)],
        "window": [fr.x0, fr.y0, fr.width, fr.height],
        "sensor": [fr.sensor_width, fr.sensor_height],
        "variant": var,
        "spp": int(spp),
        "seed": int(seed),
    }
    return img, info


@dataclass
class RawStack:
    """A captured exposure stack: raw DN frames (with black level), dark frames, masks."""

    frames: list
    darks: list
    saturated: list
    exposures_ms: list
    kappa_per_ms: list  # DN per unit radiance per ms for each raw plane (1 for mono/CFA sites)
    cfa: str | None
    black_level_dn: float
    saturation_dn: float
    noise: dict
    meta: dict


def exposure_series(profile, optical_peak: np.ndarray, n: int, ratio: float,
                    camera) -> list[float]:
    """``t_1`` putting the brightest noise-free raw sample at 50 % of saturation, then x ratio."""
    s = profile.sensor
    peak = float(np.max(camera.raw_response(1.0) @ np.asarray(optical_peak, np.float64)))
    if not peak > 0:
        raise InputError("rig: the source gives no signal")
    t1 = 0.5 * s.saturation_dn / peak
    return [t1 * ratio ** i for i in range(n)]


def capture_stack(profile, l_in: np.ndarray, *, n_exposures: int = DEFAULT_EXPOSURES,
                  ratio: float = DEFAULT_RATIO,
                  gsf: GSF | None = None, seed: int = 0, dark_frames: bool = True
                  ) -> RawStack:
    """Capture ``l_in`` through the camera model at an exposure series (see module docstring).

    ``gsf``: the GSF to simulate (default the profile's at native pixel scale).
    """
    from simgen.camera.model import Camera

    if n_exposures < 1 or n_exposures > 24:
        raise InputError(f"n_exposures = {n_exposures} out of range (1..24)")
    if not (ratio > 1 and math.isfinite(ratio)):
        raise InputError(f"exposure ratio = {ratio} must be > 1")
    g = native_gsf(profile.gsf if gsf is None else gsf)
    cam = Camera(profile, gsf=g, effects=[])
    optical = cam.optical_image(np.asarray(l_in, dtype=np.float32))
    peak = optical.reshape(-1, 3).max(axis=0)
    times = exposure_series(profile, peak, n_exposures, ratio, cam)
    zero = np.zeros_like(optical)
    s = profile.sensor
    for _ in range(30):
        first = cam.capture(optical, times[0], tf="linear", seed=seed)
        if not first.saturated.any():
            break
        times = [t / 2.0 for t in times]
    else:
        raise InputError("rig: cannot find an exposure without saturated pixels")
    frames, darks, sats = [], [], []
    for i, t in enumerate(times):
        cap = first if i == 0 else cam.capture(optical, t, tf="linear", seed=seed)
        frames.append(cap.raw)
        sats.append(_raw_saturated(cap.raw, s))
        if dark_frames:
            dk = cam.capture(zero, t, tf="linear", seed=seed + 7919)
            darks.append(dk.raw)
    k1 = cam.dn_per_unit_radiance(1.0)
    kappa = [float(k1.sum())] if s.mono else [float(v) for v in k1]
    K = s.conversion_gain_dn_per_e
    dark_dn = K * math.sqrt(s.dark_current_e_per_s * times[-1] * 1e-3)
    noise = {"conversion_gain_dn_per_e": K, "read_noise_dn": K * s.read_noise_e,
             "dark_noise_dn": dark_dn}
    meta = {"camera": profile.id, "gsf": g.to_table(), "seed": int(seed),
            "exposure_ratio": float(ratio)}
    return RawStack(frames, darks if dark_frames else [], sats, times, kappa, s.cfa,
                    float(s.black_level_dn), float(s.saturation_dn), noise, meta)


def _raw_saturated(raw: np.ndarray, s) -> np.ndarray:
    above = raw.astype(np.float64) - s.black_level_dn
    m = above >= 0.98 * s.saturation_dn
    return m.any(axis=2) if m.ndim == 3 else m


def merge_raw_stack(st: RawStack, n_iter: int = 3, demosaic: bool = False):
    """Merge a :class:`RawStack` per raw site (:func:`simgen.calibrate.merge.merge_raw`): one
    ``Y`` plane of per-site radiance for CFA/mono sensors, R,G,B for three-plane sensors."""
    from simgen.calibrate.merge import NoiseModel, merge_raw, merge_stack

    frames = [f.astype(np.float64) - st.black_level_dn for f in st.frames]
    if st.darks:
        frames = [f - (d.astype(np.float64) - st.black_level_dn)
                  for f, d in zip(frames, st.darks)]
    noise = NoiseModel(st.noise["conversion_gain_dn_per_e"], st.noise["read_noise_dn"],
                       st.noise["dark_noise_dn"], bool(st.darks))
    if frames[0].ndim == 2:
        return merge_raw(frames, st.exposures_ms, st.saturated, st.cfa, st.kappa_per_ms, noise,
                         demosaic, n_iter)
    return merge_stack(frames, st.exposures_ms, st.saturated, st.kappa_per_ms, noise, None,
                       n_iter)


def write_raw_stack(stack_dir, st: RawStack) -> Path:
    """Write a :class:`RawStack` as a ``kind = "raw"`` stack directory (NPY frames + darks)."""
    from simgen.calibrate.merge import STACK_FORMAT
    from simgen.io.atomic import write_json
    from simgen.io.exr import write_npy

    d = Path(stack_dir)
    d.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (f, t) in enumerate(zip(st.frames, st.exposures_ms)):
        e = {"file": f"exp_{i:02d}.npy", "exposure_ms": float(t)}
        write_npy(d / e["file"], f)
        if st.darks:
            e["dark"] = f"dark_{i:02d}.npy"
            write_npy(d / e["dark"], st.darks[i])
        entries.append(e)
    meta = {"format": STACK_FORMAT, "kind": "raw", "frames": entries,
            "saturation_dn": st.saturation_dn, "black_level_dn": st.black_level_dn,
            "saturation_fraction": 0.98,
            "cfa": st.cfa or "none", "dn_per_unit_radiance_per_ms": list(st.kappa_per_ms),
            "noise": dict(st.noise), **st.meta}
    write_json(d / "stack.json", meta)
    return d


def simulate_pair(profile, position=(0.0, 0.0), *, gsf: GSF | None = None,
                  distance_m: float = DEFAULT_DISTANCE_M, aperture_mm: float = APERTURE_DIAMETER_MM,
                  radiance: float = DEFAULT_RADIANCE, width=None, height=None,
                  n_exposures: int = DEFAULT_EXPOSURES, ratio: float = DEFAULT_RATIO,
                  seed: int = 0, spp: int = DEFAULT_SPP,
                  variant=None, l_in: np.ndarray | None = None):
    """Render the rig, capture the stack and merge it -> (l_in, HDRResult, RawStack, info)."""
    info = {}
    if l_in is None:
        l_in, info = render_rig(profile, position, distance_m=distance_m, aperture_mm=aperture_mm,
                                radiance=radiance, width=width, height=height, spp=spp,
                                variant=variant, seed=seed)
    st = capture_stack(profile, l_in, n_exposures=n_exposures, ratio=ratio, gsf=gsf, seed=seed)
    hdr = merge_raw_stack(st)
    return l_in, hdr, st, info


def true_gsf(profile, gsf: GSF | None = None) -> ParametricGSF:
    return native_gsf(profile.gsf if gsf is None else gsf)


def simulate(profile, out_dir, positions=((0.0, 0.0),), *, gsf: GSF | None = None,
             distance_m: float = DEFAULT_DISTANCE_M, aperture_mm: float = APERTURE_DIAMETER_MM,
             radiance: float = DEFAULT_RADIANCE, n_exposures: int = DEFAULT_EXPOSURES,
             ratio: float = DEFAULT_RATIO, width: int | None = None, height: int | None = None,
             seed: int = 0, spp: int = DEFAULT_SPP, variant: str | None = None) -> dict:
    """Simulate point-source HDR captures of ``profile`` into ``out_dir``; returns the manifest.

    Per position ``i``: render the rig, capture the exposure stack and merge it, then write
    ``NAME_in.exr`` (the glare-free radiance map), ``NAME_capt.exr`` (the merged capture, with
    sigma channels) and ``NAME_stack/`` (the raw stack), ``NAME = <profile id>_<i:02d>``, seed
    ``seed + i``; finally ``captures.json`` (the manifest).
    """
    from simgen.calibrate.merge import write_hdr
    from simgen.io.atomic import write_json
    from simgen.io.exr import write_exr

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    captures = []
    true = true_gsf(profile, gsf)
    for i, pos in enumerate(positions):
        name = f"{profile.id}_{i:02d}"
        l_in, info = render_rig(profile, pos, distance_m=distance_m, aperture_mm=aperture_mm,
                                radiance=radiance, width=width, height=height, spp=spp,
                                variant=variant, seed=seed + i)
        st = capture_stack(profile, l_in, n_exposures=n_exposures, ratio=ratio, gsf=gsf,
                           seed=seed + i)
        hdr = merge_raw_stack(st)
        write_exr(out / f"{name}_in.exr", l_in, attributes={"units": "radiance cd/m^2"})
        # radii of a native-pitch window are full-resolution pixels: state the sensor width
        write_hdr(out / f"{name}_capt.exr", hdr, attributes={
            "camera": profile.id, "reference_width_px": float(profile.width)})
        write_raw_stack(out / f"{name}_stack", st)
        captures.append({"name": name, "in": f"{name}_in.exr", "capt": f"{name}_capt.exr",
                         "stack": f"{name}_stack", "exposures_ms": st.exposures_ms,
                         "noise_floor": float(hdr.noise_floor[0]), **info})
    manifest = {"camera": profile.id, "profile": profile.path, "gsf": true.to_table(),
                "window_native_pitch": width is not None or height is not None,
                "captures": captures, "seed": seed}
    write_json(out / "captures.json", manifest)
    return manifest
