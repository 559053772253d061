"""The deglare stress test of ``simgen demo``: every method across the exposure sweep of the demo
dataset, scored with the protocol of :mod:`deglare.protocol`; writes a full report and returns a
Markdown section for the demo's report.
"""

from __future__ import annotations

import time
from pathlib import Path

from deglare.report import markdown_section, write_report
from deglare.scoring import Options, score_dataset
from simgen.dataset.reader import Dataset


def stress_test_markdown(dataset_dir, out_dir, methods="all", cameras=None, tfs=None,
                         frames_per_sequence: int | None = None, perception: bool = True,
                         gsf=None, detector="default", reference: bool = False,
                         exposures="spread") -> str:
    """Score every method across the exposure sweep of ``dataset_dir``, write the plots, the
    gallery and a full report under ``out_dir/deglare/`` and return a Markdown section for the
    demo report (links relative to ``out_dir``).

    To keep the demo short it scores, by default, the dataset's first camera, every transfer
    function, every exposure and every frame (tracking needs the sequences), against the exact
    labels only (``reference=False``: the uniform-light reference comparisons of the paper's
    protocol would double the work), and three exposures of the sweep (``exposures="spread"``:
    the lowest, the middle and the highest index; ``None`` for all, or a set of indices).
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    ds = Dataset(dataset_dir)
    if cameras is None:
        cams = ds.cameras or sorted({c.camera for f in ds.frames for c in f.captures()})
        cameras = cams[:1]
    if exposures == "spread":
        idx = sorted({c.exposure_index for c in ds.frames[0].captures()})
        exposures = sorted({idx[0], idx[len(idx) // 2], idx[-1]})
    res = score_dataset(dataset_dir, methods, cameras=cameras, tfs=tfs, gsf=gsf,
                        opts=Options(perception=perception, detector=detector,
                                     reference=reference),
                        exposures=exposures, frames_per_sequence=frames_per_sequence)
    res.notes.append(f"stress test subset: cameras {', '.join(cameras)}"
                     + (f"; exposures {', '.join(map(str, exposures))}" if exposures else "")
                     + (f"; first {frames_per_sequence} frames per sequence"
                        if frames_per_sequence else ""))
    res.run_notes.append(f"scored in {time.perf_counter() - t0:.1f} s")
    sub = out_dir / "deglare"
    write_report(res, sub, title="deglare stress test")
    return markdown_section(res, sub, link_prefix="deglare/")
