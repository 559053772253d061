"""The paired-dataset generator: recipe -> rendered light groups, exact labels and camera captures.

``generate(recipe, out)`` is the top level of ``simgen generate``. Where each part lives:

* :mod:`simgen.dataset.recipe` -- the recipe schema (TOML), :func:`load_recipe`;
* :mod:`simgen.dataset.plan` -- seeds, exposure sweeps and the glare-level rule;
* :mod:`simgen.dataset.layout` -- the dataset's files (the names of every file);
* :mod:`simgen.dataset.frames` -- one frame: render, labels, captures;
* :mod:`simgen.dataset.formats` -- COCO and MOTChallenge;
* :mod:`simgen.dataset.writer` -- output directory, resume, frame and manifest writing;
* :mod:`simgen.dataset.parallel` -- the Ray driver (``workers > 1``).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from simgen.dataset import writer
from simgen.dataset.frames import frame_tasks, process_frame
from simgen.dataset.layout import MANIFEST_NAME
from simgen.dataset.manifest import sha256_file
from simgen.dataset.parallel import RayUnavailable, run_ray
from simgen.dataset.plan import DEFAULT_GLARE_LEVELS, glare_level
from simgen.dataset.recipe import Recipe, load_recipe, parse_recipe
from simgen.errors import InputError

__all__ = ["generate", "GenerateResult", "load_recipe", "parse_recipe", "Recipe",
           "glare_level", "DEFAULT_GLARE_LEVELS", "EXECUTORS"]

EXECUTORS = ("ray", "in-process")  # what ran the frames (GenerateResult.executor)


@dataclass
class GenerateResult:
    out: Path
    frames: int
    rendered: int
    resumed: int
    captures: int
    files: int
    seconds: float
    workers: int
    manifest_sha256: str
    executor: str = "in-process"  # "ray" when a Ray cluster rendered the frames

    def as_dict(self) -> dict:
        return {"out": str(self.out), "frames": self.frames, "rendered": self.rendered,
                "resumed": self.resumed, "captures": self.captures, "files": self.files,
                "seconds": round(self.seconds, 3), "workers": self.workers,
                "manifest_sha256": self.manifest_sha256, "executor": self.executor}


def generate(recipe, out, workers: int = 1, resume: bool = False, overwrite: bool = False,
             progress: bool | None = None, max_frames: int | None = None) -> GenerateResult:
    """Generate the dataset of ``recipe`` (a path or :class:`Recipe`) under ``out``.

    ``workers > 1`` runs frames on a local Ray cluster (``ray.init(num_cpus=workers)``), one
    Mitsuba per worker process; ``workers = 1`` runs in-process, as does a run whose Ray cluster
    cannot start (a warning on stderr; :attr:`GenerateResult.executor` says which ran).
    ``resume`` keeps frames whose ``frame.json`` verifies. ``progress``: a tqdm bar on stderr
    (None: only on a terminal). ``max_frames`` stops after that many new frames without writing
    the manifest (tests).
    """
    t0 = time.perf_counter()
    if not isinstance(recipe, Recipe):
        recipe = load_recipe(recipe)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers {workers!r}: must be an integer >= 1")
    out = Path(out)
    tasks = frame_tasks(recipe)  # before touching the disk: nothing partial on bad input
    writer.prepare_output(recipe, out, resume, overwrite)

    records, todo = [], []
    for t in tasks:
        rec = writer.frame_is_complete(out, t) if resume else None
        (records.append(rec) if rec is not None else todo.append(t))
    resumed = len(records)
    if max_frames is not None:
        todo = todo[:max_frames]
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), initial=resumed, desc=f"generate {recipe.name}", unit="frame",
               file=sys.stderr, disable=(None if progress is None else not progress),
               dynamic_ncols=True)
    executor = "in-process"
    try:
        if workers > 1 and len(todo) > 1:
            def done(rec):
                records.append(rec)
                bar.update(1)

            try:
                run_ray(todo, out, min(workers, len(todo)), done)
                executor = "ray"
            except RayUnavailable as exc:
                print(f"warning: {exc}; generating in-process", file=sys.stderr)
                finished = {r["id"] for r in records}
                for t in todo:
                    if t["frame_id"] not in finished:
                        records.append(process_frame(t, out))
                        bar.update(1)
        else:
            for t in todo:
                records.append(process_frame(t, out))
                bar.update(1)
    finally:
        bar.close()
    if len(records) < len(tasks):
        return GenerateResult(out, len(tasks), len(todo), resumed, 0, 0,
                              time.perf_counter() - t0, workers, "", executor)
    manifest = writer.finalize(recipe, out, records)
    ncap = sum(len(f["captures"]) for f in manifest["frames"])
    return GenerateResult(out, len(tasks), len(todo), resumed, ncap, len(manifest["files"]),
                          time.perf_counter() - t0, workers, sha256_file(out / MANIFEST_NAME),
                          executor)
