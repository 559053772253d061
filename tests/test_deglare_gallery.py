"""The gallery shows the most informative capture of each sequence: a first frame, at most 10 %
of its pixels clipped, the highest such exposure."""

from types import SimpleNamespace

from deglare.scoring import GALLERY_MAX_CLIPPED, gallery_score


def _pick(caps):
    return max(caps, key=lambda c: gallery_score(c[0], c[1]))[0].exposure_index


def _cap(frame, exposure, clipped):
    return (SimpleNamespace(frame_index=frame, exposure_index=exposure),
            {"saturated_fraction": clipped})


def test_highest_exposure_with_little_clipping_on_a_first_frame():
    caps = [_cap(0, 0, 0.0), _cap(0, 1, 0.02), _cap(0, 2, 0.08), _cap(0, 3, 0.57),
            _cap(1, 2, 0.05), _cap(1, 3, 0.09)]
    assert _pick(caps) == 2
    assert GALLERY_MAX_CLIPPED == 0.10


def test_least_clipped_when_every_capture_clips_heavily():
    caps = [_cap(0, 0, 0.30), _cap(0, 1, 0.45), _cap(0, 2, 0.70)]
    assert _pick(caps) == 0
