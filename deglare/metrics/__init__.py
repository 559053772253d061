"""Metrics for scoring glare reduction: image metrics and classical perception tasks.

Modules (each a set of pure functions on numpy arrays; images are ``H x W x C`` float, linear
unless the name says ``encoded``):

* :mod:`deglare.metrics.image` -- PSNR and SSIM in the encoded domain, log-radiance RMSE on
  unsaturated pixels, residual glare in dark regions, no-reference statistics for real photos.
* :mod:`deglare.metrics.detection` -- mean IoU of the union of boxes (the protocol of Alam,
  Kaleem and Kelouwani (2024)), COCO detection AP (pycocotools, and a weighted re-implementation
  for the bootstrap), recognition counts, the MSER detector of real-photo scoring.
* :mod:`deglare.metrics.bootstrap` -- the paired percentile bootstrap of the summary table.
* :mod:`deglare.metrics.lanes` -- classical lane detection (Canny + probabilistic Hough) and the
  RMSE of lane points plus the number of detected points.
* :mod:`deglare.metrics.depth` -- StereoSGBM depth from a rectified stereo pair, depth RMSE.
* :mod:`deglare.metrics.tracking` -- a SORT-style tracker, CLEAR MOT (MOTA, MOTP) and IDF1.
* :mod:`deglare.metrics.cdp` -- IEEE P2020 contrast detection probability.
"""
