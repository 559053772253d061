"""Compatibility face of the scoring API (the import path the docs and older scripts use).

Everything here lives in one owner module and is only re-exported:

* :mod:`deglare.protocol` -- metric catalogue ``METRICS``, ``TABLE_TASKS``, ``REAL_TABLE_TASKS``,
  ``BASELINE``, ``GLARE_LEVELS``, the trend rule :func:`trend`;
* :mod:`deglare.samples` -- :class:`Labels`, :class:`Sample` (with its camera encode / decode);
* :mod:`deglare.runner` -- :class:`MethodEntry`, :func:`resolve_methods`, :class:`MethodRunner`;
* :mod:`deglare.scoring` -- :class:`Options`, :func:`score_capture`, pooled metrics,
  :func:`aggregate`, :func:`summary_table`, :class:`ScoreResult`, :func:`score_samples`,
  :func:`score_dataset`;
* :mod:`deglare.dataset_samples` -- :func:`dataset_samples`, :func:`is_dataset`;
* :mod:`deglare.real` -- :func:`real_photo_pairs`, :func:`score_real_folder`;
* :mod:`deglare.stress` -- :func:`stress_test_markdown` (the stress test of ``simgen demo``).

No deglare module imports this one.
"""

from deglare.dataset_samples import dataset_samples, is_dataset
from deglare.protocol import BASELINE, GLARE_LEVELS, METRICS, REAL_TABLE_TASKS, TABLE_TASKS, trend
from deglare.real import IMAGE_EXTS, real_photo_pairs, score_real_folder
from deglare.runner import MethodEntry, MethodRunner, resolve_methods
from deglare.samples import KINDS, LIGHT_WORDS, PEDESTRIAN_NAMES, Labels, Sample
from deglare.scoring import (
    Options,
    ScoreResult,
    aggregate,
    pooled_metrics,
    score_capture,
    score_dataset,
    score_samples,
    summary_table,
    track_sequences,
)
from deglare.stress import stress_test_markdown

__all__ = [
    "BASELINE", "GLARE_LEVELS", "IMAGE_EXTS", "KINDS", "LIGHT_WORDS", "METRICS", "PEDESTRIAN_NAMES",
    "REAL_TABLE_TASKS", "TABLE_TASKS", "Labels", "MethodEntry", "MethodRunner", "Options",
    "Sample", "ScoreResult", "aggregate", "dataset_samples", "is_dataset", "pooled_metrics",
    "real_photo_pairs", "resolve_methods", "score_capture", "score_dataset", "score_real_folder",
    "score_samples", "stress_test_markdown", "summary_table", "track_sequences", "trend",
]
