"""A method's working on a scored capture (today: spa's, :mod:`deglare.methods.spa.working`),
with the truth the sample knows: the noise-free glare-free reference (``glare_free_ideal``) and
the unclipped glare-free radiance (:attr:`deglare.samples.Sample.true_radiance`, from the
renders through the camera profile)."""

from __future__ import annotations

from deglare.methods.spa.working import Working, collect
from deglare.samples import IDEAL_KIND, Sample
from simgen.errors import SimgenError


def sample_working(s: Sample, result, params: dict | None = None) -> Working:
    """spa's working on the glare capture of ``s`` (``result``: its SpaResult on that capture,
    with the sample's GSF and clip levels, and ``params``)."""
    img = s.load("linear", "glare", "")
    sat = s.linear_saturation  # the clip level spa ran with (white level after WB and CCM)
    try:
        ideal = s.load("linear", IDEAL_KIND, "")
    except KeyError:
        ideal = None
    truth = None
    if s.true_radiance is not None:
        try:
            truth = s.true_radiance()
        except (KeyError, OSError, SimgenError):  # no renders to compute it from: no truth
            truth = None
    return collect(result, img, s.gsf, sat, params, truth=truth, ideal=ideal)
