"""The paired-dataset generator: recipe -> rendered light groups, exact labels and camera captures.

``generate(recipe, out)`` is the top level of ``simgen generate``. Where each part lives:

* :mod:`simgen.dataset.recipe` -- the recipe schema (TOML), :func:`load_recipe`;
* :mod:`simgen.dataset.plan` -- seeds, exposure sweeps and the glare-level rule;
* :mod:`simgen.dataset.layout` -- the dataset's files (the names of every file);
* :mod:`simgen.dataset.frames` -- one frame: render, labels, captures;
* :mod:`simgen.dataset.formats` -- COCO and MOTChallenge;
* :mod:`simgen.dataset.writer` -- output directory, resume, frame and manifest writing;
* :mod:`simgen.dataset.parallel` -- the Ray driver (``workers > 1`` or a cluster ``address``).
"""

from __future__ import annotations

import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from simgen.dataset import writer
from simgen.dataset.frames import frame_tasks, process_frame
from simgen.dataset.layout import MANIFEST_NAME
from simgen.dataset.manifest import sha256_file
from simgen.dataset.parallel import (
    DEFAULT_CONNECT_TIMEOUT_S,
    DEFAULT_MAX_RETRIES,
    RayUnavailable,
    run_ray,
)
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
    address: str | None = None  # the Ray cluster connected to (None: local)
    worker_pids: list = field(default_factory=list)  # processes that rendered frames (Ray)
    nodes: list = field(default_factory=list)  # Ray node ids that rendered frames

    def as_dict(self) -> dict:
        return {"out": str(self.out), "frames": self.frames, "rendered": self.rendered,
                "resumed": self.resumed, "captures": self.captures, "files": self.files,
                "seconds": round(self.seconds, 3), "workers": self.workers,
                "manifest_sha256": self.manifest_sha256, "executor": self.executor,
                "address": self.address, "worker_pids": self.worker_pids,
                "nodes": len(self.nodes)}


def generate(recipe, out, workers: int = 1, resume: bool = False, overwrite: bool = False,
             progress: bool | None = None, max_frames: int | None = None,
             address: str | None = None, fallback_local: bool = False,
             connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
             max_retries: int = DEFAULT_MAX_RETRIES) -> GenerateResult:
    """Generate the dataset of ``recipe`` (a path or :class:`Recipe`) under ``out``.

    ``address`` (``host:port`` of a running Ray cluster's head, or ``auto``; the CLI also takes
    ``$RAY_ADDRESS``, this function only its argument): the frames run as
    tasks on that cluster (``out`` must be on storage every node mounts at the same path;
    checked before the first task). Without it, ``workers > 1`` runs frames on a private local
    Ray cluster (``ray.init(num_cpus=workers)``), one Mitsuba per worker process, and
    ``workers = 1`` runs in-process. When Ray cannot start or the cluster cannot be reached
    within ``connect_timeout_s``, :class:`RayUnavailable` is raised, unless ``fallback_local``
    (then a warning on stderr and in-process work; :attr:`GenerateResult.executor` says which
    ran). A frame task whose worker process dies is re-run up to ``max_retries`` times. The
    manifest is assembled once, here, from the frame records: the same bytes whichever ran.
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
    created = writer.prepare_output(recipe, out, resume, overwrite)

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
    executor, placed = "in-process", {"pids": [], "nodes": []}
    try:
        if todo and (address or (workers > 1 and len(todo) > 1)):
            def done(rec):
                records.append(rec)
                bar.update(1)

            try:
                placed = run_ray(todo, out, min(workers, len(todo)), done, address=address,
                                 timeout_s=connect_timeout_s, max_retries=max_retries)
                executor = "ray"
            except RayUnavailable as exc:
                if not fallback_local:
                    if created and not records:  # nothing done: leave no half-made --out
                        shutil.rmtree(out, ignore_errors=True)
                    raise RayUnavailable(f"{exc} (--fallback-local: work in-process instead)"
                                         ) from None
                print(f"warning: {exc}; generating in-process (--fallback-local)",
                      file=sys.stderr)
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
    extra = {"address": address, "worker_pids": placed["pids"], "nodes": placed["nodes"]}
    if len(records) < len(tasks):
        return GenerateResult(out, len(tasks), len(todo), resumed, 0, 0,
                              time.perf_counter() - t0, workers, "", executor, **extra)
    manifest = writer.finalize(recipe, out, records)
    ncap = sum(len(f["captures"]) for f in manifest["frames"])
    return GenerateResult(out, len(tasks), len(todo), resumed, ncap, len(manifest["files"]),
                          time.perf_counter() - t0, workers, sha256_file(out / MANIFEST_NAME),
                          executor, **extra)
