"""Many captures at once: ``simgen gap diagnose --real DIR --radiance DIR``.

Pairing
-------
Every real capture ``DIR/<name>.exr`` (linear DN above black, as written by ``simgen expose
--tf linear --out <name>.exr``) has its sidecar ``<name>.exr.json`` (written by ``simgen
expose``), which gives ``exposure_ms`` (required), ``tf`` (must be ``linear``), ``camera`` (must
be the ``--camera`` profile's id when given), ``white_balance_gains`` (divided out; default 1)
and ``ccm`` (undone first, the capture applied it after white balance; default none).
The simulator side is either

* a folder of scene radiance EXRs paired **by file name** (``<name>.exr``), or
* a generated dataset (a folder with ``manifest.json``), read only through
  :class:`simgen.dataset.reader.Dataset`: frame ``<sequence>/<index>`` pairs with the real file
  ``<sequence>_<index>.exr`` and its radiance is the frame's light groups mixed with the
  recipe's ``mix.glare`` weights (exactly what the dataset's glare captures saw).

Bad input stops with an :class:`~simgen.errors.InputError` naming the file: a real capture with
no radiance of its name, a radiance (or dataset frame, when no real capture matches any) with
no real capture, a missing or malformed sidecar, a sidecar without ``exposure_ms``.

What is shared
--------------
All captures are of **one camera**, so every effect parameter (a ghost's reflectance, a GSF
term, a starburst's strength, vignetting, a PWM period ...) is **one value for all captures**:
:class:`JointGapProblem` stacks the captures (rows, zero-padded to the widest, padding masked)
and the diagnosis of :meth:`simgen.gap.diagnose.GapProblem.diagnose` fits each candidate to the
*joint* residual, ranks on the joint held-out tiles, grows the combination and states one
verdict over all captures. Per capture only the exposure (from its sidecar) and the frame index
(its position in name order; the PWM phase advances with it) differ. The noise floor is
measured from the simulator's own noisy captures of every capture.

Effects that need several captures
----------------------------------
* ``led_flicker`` (PWM flicker) becomes a candidate: per capture the recorded share of an LED's
  light depends on the exposure time and the PWM phase (:mod:`simgen.camera.effects.flicker`).
  A single capture cannot tell it from an exposure error (one factor); ``diagnose`` refuses it.
* ``row_temporal`` (temporal row noise) has mean 0, so no fitted mean shows it; instead the
  per-row means of the residuals are split into a part common to all captures (row FPN) and a
  part that changes from capture to capture (temporal), as the EMVA 1288 Release 4.0 (sec. 8.3)
  splits the spatial variance: :func:`row_noise_split`. One capture cannot split them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgen.camera.model import Camera
from simgen.errors import InputError
from simgen.gap.diagnose import DEFAULT_CANDIDATES, GapProblem

SEQUENCE_ONLY = ("led_flicker", "row_temporal")  # need several captures
JOINT_EXTRA = ("led_flicker",)  # added to the default candidates of a joint diagnosis


def read_sidecar(real_path: Path, camera_id: str | None = None) -> dict:
    """The ``simgen expose`` sidecar of a real capture: ``exposure_ms``, ``white_balance_gains``
    and the optional ``ccm`` (both undone: the capture applied white balance, then the CCM;
    checked; errors name the sidecar and the field)."""
    from simgen import schema
    from simgen.dataset.manifest import load_json

    side = Path(str(real_path) + ".json")
    if not side.is_file():
        raise InputError(f"{real_path}: no sidecar {side.name} (written by simgen expose; it "
                         "gives exposure_ms)")
    meta = load_json(side, "sidecar")
    src = str(side)
    t = schema.number(meta, "exposure_ms", src, lo=0, lo_open=True)
    tf = meta.get("tf", "linear")
    if tf != "linear":
        raise InputError(f"{side}: tf = {tf!r}; the real capture must be linear DN (simgen "
                         "expose --tf linear --out NAME.exr)")
    if camera_id is not None and meta.get("camera") not in (None, camera_id):
        raise InputError(f"{side}: camera = {meta.get('camera')!r}, but --camera is "
                         f"{camera_id!r}")
    gains = meta.get("white_balance_gains", [1.0, 1.0, 1.0])
    if not (isinstance(gains, list) and len(gains) == 3):
        raise InputError(f"{side}: white_balance_gains must be a list of 3 numbers, got "
                         f"{gains!r}")
    gains = [schema.check_number(g, schema.field(src, "white_balance_gains"), lo=0, lo_open=True)
             for g in gains]
    ccm = meta.get("ccm")
    if ccm is not None:
        ok = (isinstance(ccm, list) and len(ccm) == 3
              and all(isinstance(r, list) and len(r) == 3 for r in ccm))
        if not ok:
            raise InputError(f"{side}: ccm must be a 3 x 3 list of numbers, got {ccm!r}")
        ccm = [[schema.check_number(v, schema.field(src, "ccm")) for v in r] for r in ccm]
        if abs(np.linalg.det(np.asarray(ccm, np.float64))) < 1e-9:
            raise InputError(f"{side}: ccm {ccm!r} is singular")
    return {"exposure_ms": float(t), "white_balance_gains": gains, "ccm": ccm,
            "sidecar": str(side)}


def dataset_frame_key(frame_id: str) -> str:
    """File stem a real capture of dataset frame ``frame_id`` (``<sequence>/<index>``) has."""
    return frame_id.replace("/", "_")


def pair_folders(real_dir, radiance_dir, camera_id: str | None = None) -> list[dict]:
    """The paired captures, in name order: ``name``, ``real`` (path), ``radiance`` (a path, or a
    callable returning the dataset frame's radiance), ``exposure_ms``, ``white_balance_gains``,
    ``frame`` (index in name order). See the module docstring for the rules and errors."""
    from simgen.dataset.reader import Dataset, is_dataset

    real_dir, radiance_dir = Path(real_dir), Path(radiance_dir)
    for d, what in ((real_dir, "--real"), (radiance_dir, "--radiance")):
        if not d.is_dir():
            raise InputError(f"{what} {d}: not a folder")
    reals = {p.stem: p for p in sorted(real_dir.glob("*.exr"))}
    if not reals:
        raise InputError(f"--real {real_dir}: no *.exr captures")
    if is_dataset(radiance_dir):
        ds = Dataset(radiance_dir)
        weights = ds.manifest["recipe"]["mix"]["glare"]
        sims = {dataset_frame_key(f.id): (lambda f=f: f.mix(weights)) for f in ds.frames}
        where = f"dataset {radiance_dir}"
        unpaired_sims = []  # a real folder may hold a subset of the frames
        if not set(reals) & set(sims):
            raise InputError(f"--real {real_dir}: no capture named after a frame of {where} "
                             f"(expected e.g. {next(iter(sims), '?')}.exr)")
    else:
        sims = {p.stem: p for p in sorted(radiance_dir.glob("*.exr"))}
        where = str(radiance_dir)
        unpaired_sims = sorted(set(sims) - set(reals))
    missing = sorted(set(reals) - set(sims))
    if missing:
        raise InputError(f"{reals[missing[0]]}: no radiance named {missing[0]!r} in {where}"
                         + (f" (and {len(missing) - 1} more unpaired)" if len(missing) > 1
                            else ""))
    if unpaired_sims:
        raise InputError(f"{sims[unpaired_sims[0]]}: no real capture {unpaired_sims[0]}.exr in "
                         f"{real_dir}")
    out = []
    for i, name in enumerate(sorted(reals)):
        side = read_sidecar(reals[name], camera_id)
        out.append(dict(side, name=name, real=reals[name], radiance=sims[name], frame=i))
    return out


class FramePart(GapProblem):
    """One capture of a joint diagnosis: :class:`GapProblem` whose simulation and noise draws
    know the capture's frame index (time-varying effects read it)."""

    def __init__(self, *args, frame: int = 0, **kw):
        self.frame = int(frame)
        super().__init__(*args, **kw)

    def simulate(self, camera: Camera) -> np.ndarray:
        return camera.mean_linear(self.optical(camera), self.exposure_ms, frame=self.frame)

    def noise_draws(self) -> list:
        if getattr(self, "_draws", None) is None:
            opt = self.optical(self.camera)
            self._draws = [self.camera.capture(opt, self.exposure_ms, seed=2**20 + 17 * i,
                                               white_balance="none", frame=self.frame
                                               ).linear.astype(np.float64)
                           for i in range(self.noise_draw_count)]
        return self._draws


def _stack(arrays: list, width: int, fill) -> np.ndarray:
    out = []
    for a in arrays:
        pad = width - a.shape[1]
        if pad:
            widths = [(0, 0), (0, pad)] + [(0, 0)] * (a.ndim - 2)
            a = np.pad(a, widths, constant_values=fill)
        out.append(a)
    return np.concatenate(out, axis=0)


class JointGapProblem(GapProblem):
    """Several captures of one camera as one :class:`GapProblem` (module docstring, "What is
    shared"): arrays are the captures stacked down the rows, padded to the widest."""

    def __init__(self, parts: list[GapProblem]):
        if not parts:
            raise InputError("gap: no captures to diagnose")
        self.parts = parts
        self.camera = parts[0].camera
        self.snr_floor = parts[0].snr_floor
        self.sat = parts[0].sat
        self.exposure_ms = float(np.median([p.exposure_ms for p in parts]))
        self.width = max(p.real.shape[1] for p in parts)
        self.rows = np.cumsum([0] + [p.real.shape[0] for p in parts])
        self.real = _stack([p.real for p in parts], self.width, 1.0)
        self.radiance = None  # per part
        self.base_sim = self.simulate(self.camera)
        self.mask = _stack([p.mask for p in parts], self.width, False)
        self.sources = _stack([p.sources for p in parts], self.width, False)

    def optical(self, camera: Camera) -> np.ndarray:
        return _stack([p.optical(camera) for p in self.parts], self.width, 0.0)

    def simulate(self, camera: Camera) -> np.ndarray:
        return _stack([p.simulate(camera) for p in self.parts], self.width, 1.0)

    def noise_draws(self) -> list:
        if getattr(self, "_draws", None) is None:
            per = [p.noise_draws() for p in self.parts]
            self._draws = [_stack([d[i] for d in per], self.width, 1.0)
                           for i in range(self.noise_draw_count)]
        return self._draws

    def split(self, stacked: np.ndarray) -> list[np.ndarray]:
        """Per-capture views of a stacked array (padding cut off)."""
        return [stacked[a:b, : p.real.shape[1]] for p, a, b in
                zip(self.parts, self.rows[:-1], self.rows[1:])]


def row_noise_split(prob: JointGapProblem, sim: np.ndarray | None = None) -> dict:
    """Row offsets common to all captures (row FPN) against row offsets that change between them
    (temporal row noise), from the per-row mean of the residual ``real - sim`` in DN (valid
    pixels; captures of equal height only). With ``m_ir`` the mean residual of row ``r`` in
    capture ``i`` (its capture mean removed), the temporal variance is the mean over rows of the
    variance over captures, ``s_t^2``, and the fixed variance that of the capture average less
    ``s_t^2 / n`` (EMVA 1288 Release 4.0, sec. 8.3, applied to row means). Both less the part
    pixel noise explains (``sigma^2 / n_r``, ``n_r`` valid pixels per row). In DN and, divided by
    the conversion gain, electrons."""
    sim = prob.base_sim if sim is None else sim
    heights = {p.real.shape[0] for p in prob.parts}
    n = len(prob.parts)
    out = {"captures": n, "row_fpn_e": None, "row_temporal_e": None}
    if n < 2 or len(heights) != 1:
        out["reason"] = "needs at least 2 captures of equal height"
        return out
    K = prob.camera.profile.sensor.conversion_gain_dn_per_e
    M, P = [], []
    for real, s, m, p in zip(prob.split(prob.real), prob.split(sim), prob.split(prob.mask),
                             prob.parts):
        r = np.where(m, real - s, 0.0).sum(axis=(1, 2))
        k = m.sum(axis=(1, 2)).astype(float)
        mean = np.where(k > 0, r / np.maximum(k, 1), np.nan)
        M.append(mean - np.nanmean(mean))
        var = np.where(m, p.noise_sigma(s) ** 2, 0.0).sum(axis=(1, 2))
        P.append(np.where(k > 0, var / np.maximum(k, 1) ** 2, np.nan))
    M, P = np.array(M), np.array(P)
    ok = np.isfinite(M).all(axis=0)
    if ok.sum() < 8:
        out["reason"] = "fewer than 8 rows valid in every capture"
        return out
    M, P = M[:, ok], P[:, ok]
    pix = float(np.mean(P))
    s_t2 = float(np.mean(M.var(axis=0, ddof=1))) - pix
    s_f2 = float(np.var(M.mean(axis=0), ddof=1)) - max(s_t2, 0) / n - pix / n
    out.update(rows=int(ok.sum()), row_temporal_dn=float(np.sqrt(max(s_t2, 0))),
               row_fpn_dn=float(np.sqrt(max(s_f2, 0))),
               row_temporal_e=float(np.sqrt(max(s_t2, 0)) / K),
               row_fpn_e=float(np.sqrt(max(s_f2, 0)) / K), pixel_noise_dn=float(np.sqrt(pix)))
    return out


def diagnose_folders(profile, real_dir, radiance_dir, candidates=None, *, gsf=None, effects=()
                     ) -> tuple[JointGapProblem, dict]:
    """Pair the folders (:func:`pair_folders`), diagnose all captures jointly
    (:class:`JointGapProblem`) and add ``captures`` (name, exposure, per-capture gap before and
    after the verdict's combination), ``shared`` (what is fitted jointly) and
    ``row_noise`` (:func:`row_noise_split`)."""
    from simgen.io.exr import read_exr, validate_radiance

    pairs = pair_folders(real_dir, radiance_dir, camera_id=profile.id)
    cam = Camera(profile, gsf=gsf, effects=list(profile.effects) + list(effects))
    parts = []
    for c in pairs:
        rad = c["radiance"]() if callable(c["radiance"]) else read_exr(c["radiance"])
        rad = validate_radiance(rad, str(c["radiance"]) if not callable(c["radiance"])
                                else f"{radiance_dir}: frame {c['name']}", channels=3)
        real = read_exr(c["real"])
        if real.shape[2] == 1:
            real = np.repeat(real, 3, axis=2)
        try:
            parts.append(FramePart(rad, real, cam, c["exposure_ms"],
                                   white_balance_gains=c["white_balance_gains"],
                                   ccm=c.get("ccm"), frame=c["frame"]))
        except InputError as exc:
            raise InputError(f"{c['real']}: {exc}") from None
    prob = JointGapProblem(parts)
    if candidates is None:
        candidates = list(DEFAULT_CANDIDATES) + (list(JOINT_EXTRA) if len(parts) > 1 else [])
    rep = prob.diagnose(list(candidates))
    final = prob.best_sim if prob.best_sim is not None else prob.base_sim
    caps = []
    for c, part, sim_b, sim_a in zip(pairs, parts, prob.split(prob.base_sim), prob.split(final)):
        caps.append({"name": c["name"], "real": str(c["real"]),
                     "radiance": str(c["radiance"]) if not callable(c["radiance"]) else
                     f"{radiance_dir}#{c['name']}", "exposure_ms": c["exposure_ms"],
                     "frame": c["frame"], "gap_before": part.gap(sim_b),
                     "gap_after_best": part.gap(sim_a)})
    rep.update(camera=profile.id, real=str(real_dir), radiance=str(radiance_dir), captures=caps,
               shared="every effect parameter is one value for all captures (one camera); per "
               "capture only the exposure (sidecar) and the frame index differ",
               row_noise=row_noise_split(prob))
    return prob, rep
