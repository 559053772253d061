"""Point-source GSF calibration: the simulated rig, HDR merging, the joint fit and its validation.

The calibration of Alam, Kaleem and Kelouwani (2024): point-source captures of each camera and one
GSF fitted jointly over the cameras.

* :mod:`simgen.calibrate.rig` -- their calibration rig (a small source behind a 2 mm circular
  aperture at a stated distance) rendered with Mitsuba, and its capture through the camera model
  as an exposure stack;
* :mod:`simgen.calibrate.merge` -- noise-aware (inverse-variance) HDR merge of an exposure stack;
* :mod:`simgen.calibrate.fit` -- the joint log-domain GSF fit over several cameras (the import
  path of the fit), built from :mod:`simgen.calibrate.pairs` (inputs, valid pixels, pixel
  sampling) and :mod:`simgen.calibrate.objective` (exact model, least-squares problem, start
  points);
* :mod:`simgen.calibrate.validate` -- recovery, held-out and joint-set experiments, plots, report.
"""
