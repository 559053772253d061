"""Paired datasets: the one writer and the one reader of the dataset layout.

``from simgen.dataset import Dataset, verify_dataset`` reads and checks a generated dataset;
:func:`simgen.dataset.generate.generate` writes one from a recipe (``datasets/*.toml``). The
file names live in :mod:`simgen.dataset.layout`, used by the writer
(:mod:`simgen.dataset.writer`) and the reader (:mod:`simgen.dataset.reader`) alone.
"""

from simgen.dataset.reader import (
    MANIFEST_NAME,
    Capture,
    CaptureSamples,
    Dataset,
    Frame,
    VerifyReport,
    View,
    is_dataset,
    mask_bbox,
    torch_dataset,
    verify_dataset,
)

__all__ = ["is_dataset", "Dataset", "Frame", "View", "Capture", "CaptureSamples", "torch_dataset",
           "verify_dataset", "VerifyReport", "mask_bbox", "MANIFEST_NAME"]
