"""Training of the default detector (:class:`deglare.perception.acf.AcfDetector`) on a generated
dataset's exact labels.

Data. Sequences are split by scene: every ``holdout_every``-th sequence of each scene (the 4th,
8th, ...) is held out for evaluation and never seen in training. Training images are the
glare-free and the uniform-light captures at the recommended exposure of the training frames,
for every camera and transfer function of the set, and the glare-free captures up to
``brighter`` stops over the recommended exposure.

Samples. Positives: each labelled object of a group at least ``min_train_height`` px tall and
at most ``max_occlusion`` occluded, assigned to the group's window model of the nearest aspect
ratio, cut out with its context at the model's scale (the box height fills ``obj_h`` cells; the
width is the model's aspect), and its mirror image. Negatives: random windows of every pyramid
level whose box overlaps no object of the model's group (IoU < 0.3, objects of every size), then
``rounds`` rounds of hard negatives (the highest-scoring such windows of the current model).

Classifier: L2-regularised logistic regression on the standardised features, positives and
negatives weighted equally in total, fitted with L-BFGS (scipy); the standardisation is folded
into the weight map.

Stage 2 (:func:`train_stage2`): the stage-1 candidates of the glare-free training images,
labelled by IoU with the objects, train per window model a boosted depth-2 tree classifier and
four boosted box regressors (:mod:`deglare.perception.boost`). Everything is seeded: the same
dataset and seed give the same model.
"""

from __future__ import annotations

import time

import numpy as np

from deglare.perception.acf import (
    AcfDetector,
    WindowModel,
    as_float_image,
    default_models,
    level,
    pyramid_scales,
)
from deglare.perception.channels import SHRINK, channels
from deglare.perception.groups import label_group
from simgen.errors import InputError

CONTEXT_CELLS = 2  # extra cells cut around a positive window so its channels see no border


def split_frames(dataset, holdout_every: int = 4):
    """``(train_frames, heldout_frames)``: every ``holdout_every``-th sequence of each scene
    (sorted by name) is held out."""
    if holdout_every < 2:
        raise InputError(f"holdout_every {holdout_every}: must be >= 2")
    by_scene: dict = {}
    for f in dataset.frames:
        by_scene.setdefault(f.scene, set()).add(f.sequence)
    held = set()
    for seqs in by_scene.values():
        for i, s in enumerate(sorted(seqs)):
            if i % holdout_every == holdout_every - 1:
                held.add(s)
    train = [f for f in dataset.frames if f.sequence not in held]
    test = [f for f in dataset.frames if f.sequence in held]
    return train, test


def frame_objects(frame) -> list:
    """``[(group, [x, y, w, h], occlusion)]`` of a frame's labelled objects that map to a group."""
    classes = frame.classes
    out = []
    for a in frame.objects:
        g = label_group(classes.get(int(a["category_id"]), ""))
        if g is not None:
            out.append((g, [float(v) for v in a["bbox"]], float(a.get("occlusion", 0.0))))
    return out


def training_images(frames, kinds=("glare_free", "uniform_gt"), brighter: float = 0.0):
    """Yield ``(image, objects, tag)`` for the recommended-exposure captures of ``frames``
    (each of ``kinds``) and, with ``brighter > 0``, the glare-free captures up to ``brighter``
    stops over the recommended exposure (an exposure augmentation)."""
    for f in frames:
        objs = frame_objects(f)
        for c in f.captures():
            stops = float(c.record.get("exposure_stops", 0.0))
            if c.recommended:
                ks = kinds
            elif 0.0 < stops <= brighter:
                ks = ("glare_free",)
            else:
                continue
            for k in ks:
                yield c.encoded(k), objs, f"{f.id} {c.camera} {c.tf} e{c.exposure_index} {k}"


def _assign(models, group, box):
    cand = [i for i, m in enumerate(models) if m.group == group]
    if not cand:
        return None
    a = max(box[2], 1e-3) / max(box[3], 1e-3)
    return min(cand, key=lambda i: abs(np.log(a / models[i].aspect)))


def positive_features(image, box, m: WindowModel, flip: bool = False) -> np.ndarray:
    """Feature window of model ``m`` for an object ``box`` (the height fills ``obj_h`` cells,
    the window centred on the box)."""
    import cv2

    x, y, w, h = box
    s = m.obj_h * SHRINK / max(h, 1e-3)
    cx, cy = x + w / 2.0, y + h / 2.0
    out_w = (m.win_w + 2 * CONTEXT_CELLS) * SHRINK
    out_h = (m.win_h + 2 * CONTEXT_CELLS) * SHRINK
    # output pixel (u, v) <- input (cx + (u - out_w / 2) / s, cy + (v - out_h / 2) / s)
    M = np.array([[s, 0.0, out_w / 2.0 - s * cx], [0.0, s, out_h / 2.0 - s * cy]])
    interp = cv2.INTER_LINEAR if s >= 1 else cv2.INTER_AREA
    crop = cv2.warpAffine(image, M, (out_w, out_h), flags=interp, borderMode=cv2.BORDER_REPLICATE)
    if s < 1:  # shrink with area averaging: resize from a larger crop
        big_w, big_h = int(np.ceil(out_w / s)), int(np.ceil(out_h / s))
        M1 = np.array([[1.0, 0.0, big_w / 2.0 - cx], [0.0, 1.0, big_h / 2.0 - cy]])
        big = cv2.warpAffine(image, M1, (big_w, big_h), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
        crop = cv2.resize(big, (out_w, out_h), interpolation=cv2.INTER_AREA)
    if flip:
        crop = np.ascontiguousarray(crop[:, ::-1])
    ch = channels(crop)
    c0 = CONTEXT_CELLS
    return ch[c0:c0 + m.win_h, c0:c0 + m.win_w].ravel()


def _iou_max(boxes, refs) -> np.ndarray:
    from deglare.metrics.detection import box_iou

    if len(refs) == 0 or len(boxes) == 0:
        return np.zeros(len(boxes))
    return box_iou(boxes, refs).max(axis=1)


def image_levels(image, models, min_height_px: float) -> list:
    """The pyramid of one image as ``[(chans float16, sx, sy)]`` (a compact cache)."""
    return [(ch.astype(np.float16), sx, sy) for ch, sx, sy in
            (level(image, s) for s in pyramid_scales(image.shape, min_height_px, models))]


def negative_features(levels, objs, models, rng, n_random: int, n_hard: int,
                      min_height_px: float, trained: bool) -> list:
    """Per model, an array of negative feature windows from one image's pyramid ``levels``:
    ``n_random`` random windows over all levels and (``trained``) the ``n_hard`` highest-scoring
    ones."""
    out = []
    for m in models:
        refs = np.array([b for g, b, _ in objs if g == m.group]).reshape(-1, 4)
        feats = []
        cands = []  # (level index, ys, xs)
        usable = [li for li, (ch, sx, sy) in enumerate(levels)
                  if ch.shape[0] >= m.win_h and ch.shape[1] >= m.win_w
                  and m.obj_h * SHRINK / sy >= min_height_px * 0.99]
        if not usable:
            out.append(np.zeros((0, m.win_h * m.win_w * channels_count())))
            continue
        for _ in range(n_random):
            li = usable[rng.integers(len(usable))]
            ch = levels[li][0]
            cands.append((li, np.array([rng.integers(ch.shape[0] - m.win_h + 1)]),
                          np.array([rng.integers(ch.shape[1] - m.win_w + 1)])))
        if trained and n_hard > 0:
            best = []
            for li in usable:
                sm = m.score_map(levels[li][0].astype(np.float32))
                flat = sm.ravel()
                k = min(n_hard * 4, flat.size)
                top = np.argpartition(-flat, k - 1)[:k]
                ys, xs = np.unravel_index(top, sm.shape)
                for y_, x_, v in zip(ys, xs, flat[top]):
                    best.append((v, li, y_, x_))
            best.sort(key=lambda t: -t[0])
            taken = 0
            for v, li, y_, x_ in best:
                if v < -2.0 or taken >= n_hard:
                    break
                _, sx, sy = levels[li]
                if _iou_max(m.boxes_at([x_], [y_], sx, sy), refs)[0] < 0.3:
                    cands.append((li, np.array([y_]), np.array([x_])))
                    taken += 1
        for li, ys, xs in cands:
            ch, sx, sy = levels[li]
            if _iou_max(m.boxes_at(xs, ys, sx, sy), refs)[0] >= 0.3:
                continue
            y_, x_ = int(ys[0]), int(xs[0])
            feats.append(ch[y_:y_ + m.win_h, x_:x_ + m.win_w].astype(np.float32).ravel())
        out.append(np.array(feats).reshape(len(feats), -1))
    return out


def channels_count() -> int:
    from deglare.perception.channels import N_CHANNELS

    return N_CHANNELS


def fit_logistic(X, y, l2: float = 1e-2, maxiter: int = 400):
    """L2-regularised logistic regression (classes weighted equally), L-BFGS. Returns
    ``(w, b)`` on the raw features."""
    from scipy.optimize import minimize

    X = np.asarray(X, np.float64)
    y = np.asarray(y, np.float64)
    mu = X.mean(axis=0)
    sd = X.std(axis=0) + 1e-3
    Z = (X - mu) / sd
    npos, nneg = max(y.sum(), 1.0), max((1 - y).sum(), 1.0)
    sw = np.where(y > 0, 0.5 / npos, 0.5 / nneg)

    def f(p):
        w, b = p[:-1], p[-1]
        z = Z @ w + b
        loss = np.sum(sw * (np.logaddexp(0.0, z) - y * z)) + 0.5 * l2 * (w @ w)
        r = sw * (1.0 / (1.0 + np.exp(-z)) - y)
        return loss, np.concatenate([Z.T @ r + l2 * w, [r.sum()]])

    res = minimize(f, np.zeros(Z.shape[1] + 1), jac=True, method="L-BFGS-B",
                   options={"maxiter": maxiter})
    w, b = res.x[:-1], res.x[-1]
    return w / sd, float(b - np.sum(w * mu / sd))


def train_detector(frames, seed: int = 0, rounds: int = 2, n_random: int = 40, n_hard: int = 15,
                   min_train_height: float = 10.0, max_occlusion: float = 0.6,
                   l2: float = 1e-2, max_images: int | None = None,
                   negative_images: int = 64, stage2: bool = True, mine_images: int = 600,
                   n_trees: int = 384, reg_trees: int = 64, brighter: float = 2.0,
                   log=None) -> AcfDetector:
    """Train the default detector: stage 1 (:func:`train_stage1`), then, with ``stage2``, the
    boosted re-scoring and box regression (:func:`train_stage2`) on the stage-1 candidates of
    ``mine_images`` glare-free training images; both stages also see the glare-free captures
    up to ``brighter`` stops over the recommended exposure."""
    t0 = time.perf_counter()
    det = train_stage1(frames, seed=seed, rounds=rounds, n_random=n_random, n_hard=n_hard,
                       min_train_height=min_train_height, max_occlusion=max_occlusion, l2=l2,
                       max_images=max_images, negative_images=negative_images,
                       brighter=brighter, log=log)
    if stage2:
        train_stage2(det, frames, seed=seed, mine_images=mine_images, n_trees=n_trees,
                     reg_trees=reg_trees, brighter=brighter, log=log)
    det.record["train_seconds"] = round(time.perf_counter() - t0, 1)
    return det


def train_stage1(frames, seed: int = 0, rounds: int = 2, n_random: int = 40, n_hard: int = 15,
                 min_train_height: float = 10.0, max_occlusion: float = 0.6,
                 l2: float = 1e-2, max_images: int | None = None,
                 negative_images: int = 96, brighter: float = 0.0,
                 log=None) -> AcfDetector:
    """Train the linear stage 1 on the recommended-exposure glare-free and uniform-light
    captures of ``frames``: positives from all of them (or ``max_images``), negatives from a
    seeded choice of ``negative_images``. Each model's ``cand_threshold`` is the 2nd
    percentile of its training positives' logits. ``log(str)`` receives progress lines."""
    t0 = time.perf_counter()
    say = log or (lambda s: None)
    rng = np.random.default_rng(seed)
    models = default_models()
    det = AcfDetector(models=models)
    images = list(training_images(frames, brighter=brighter))
    if max_images is not None and len(images) > max_images:
        pick = np.sort(rng.choice(len(images), max_images, replace=False))
        images = [images[i] for i in pick]
    if not images:
        raise InputError("train-detector: no recommended-exposure captures in the training frames")
    say(f"{len(images)} training images from {len(frames)} frames")
    # aspects of the reported boxes: median of the training boxes assigned to each model
    assigned: list = [[] for _ in models]
    for f in frames:
        for g, b, occ in frame_objects(f):
            if b[3] >= min_train_height and occ <= max_occlusion:
                i = _assign(models, g, b)
                if i is not None:
                    assigned[i].append(b[2] / b[3])
    for m, a in zip(models, assigned):
        if a:
            m.aspect = float(np.median(a))
    pos: list = [[] for _ in models]
    for img, objs, _ in images:
        img = as_float_image(img)
        for g, b, occ in objs:
            if b[3] < min_train_height or occ > max_occlusion:
                continue
            i = _assign(models, g, b)
            if i is None:
                continue
            for flip in (False, True):
                pos[i].append(positive_features(img, b, models[i], flip))
    for m, p in zip(models, pos):
        if not p:
            raise InputError(f"train-detector: no training object of group {m.group!r} "
                             f"(aspect {m.aspect:.2f}) at least {min_train_height} px tall")
    say("positives: " + ", ".join(f"{m.group}@{m.aspect:.2f} {len(p)}"
                                  for m, p in zip(models, pos)))
    pick = np.sort(rng.choice(len(images), min(negative_images, len(images)), replace=False))
    neg_src = [(image_levels(as_float_image(images[i][0]), models, det.min_height_px),
                images[i][1]) for i in pick]
    say(f"negative pyramids of {len(neg_src)} images ({time.perf_counter() - t0:.0f} s)")
    neg: list = [[] for _ in models]
    history = []
    for r in range(rounds + 1):
        trained = r > 0
        for levels, objs in neg_src:
            nf = negative_features(levels, objs, models, rng,
                                   n_random if r == 0 else 0, n_hard, det.min_height_px,
                                   trained)
            for i, f in enumerate(nf):
                if len(f):
                    neg[i].append(f)
        for i, m in enumerate(models):
            P = np.array(pos[i])
            N = np.concatenate(neg[i]) if neg[i] else np.zeros((0, P.shape[1]))
            X = np.concatenate([P, N])
            y = np.concatenate([np.ones(len(P)), np.zeros(len(N))])
            w, b = fit_logistic(X, y, l2=l2)
            m.weights = w.reshape(m.win_h, m.win_w, -1).astype(np.float32)
            m.bias = b
            z = X @ w + b
            history.append({"round": r, "model": i, "group": m.group, "positives": len(P),
                            "negatives": len(N),
                            "train_recall@0": float((z[y > 0] > 0).mean()),
                            "train_fpr@0": float((z[y == 0] > 0).mean()) if len(N) else 0.0})
        say(f"round {r}: negatives " + ", ".join(str(sum(len(a) for a in n)) for n in neg)
            + f" ({time.perf_counter() - t0:.0f} s)")
    for i, m in enumerate(models):
        z = np.array(pos[i]) @ m.weights.ravel().astype(np.float64) + m.bias
        m.cand_threshold = float(np.percentile(z, 2.0))
    det.record = {"seed": int(seed), "rounds": rounds, "n_random": n_random, "n_hard": n_hard,
                  "min_train_height": min_train_height, "max_occlusion": max_occlusion,
                  "l2": l2, "training_images": len(images), "brighter_stops": brighter,
                  "negative_images": len(neg_src),
                  "training_frames": len(frames),
                  "train_seconds": round(time.perf_counter() - t0, 1), "history": history}
    return det


# ------------------------------------------------------------------------------------ stage 2


def candidate_samples(det: AcfDetector, image, objs, rng, max_neg: int = 80,
                      reg_iou: float = 0.3, min_height: float = 8.0) -> dict:
    """Stage-1 candidates of one training image, per model index: ``(features, boxes, best
    IoU, regression targets (K, 4), refs, all)`` where ``refs`` are the objects of the model's
    group at least ``min_height`` px tall (the targets are towards the best-overlapping one) and
    ``all`` every object of the group. Candidates with IoU < ``reg_iou`` with every object are
    subsampled to ``max_neg`` (half the highest stage-1 logits, half random)."""
    from deglare.metrics.detection import box_iou

    out = {}
    for mi, (boxes, logits, F) in det.stage1(image).items():
        m = det.models[mi]
        refs = np.array([b for g, b, _ in objs if g == m.group and b[3] >= min_height])
        refs = refs.reshape(-1, 4)
        allg = np.array([b for g, b, _ in objs if g == m.group]).reshape(-1, 4)
        iou = box_iou(boxes, refs) if len(refs) else np.zeros((len(boxes), 0))
        best = iou.max(axis=1) if iou.shape[1] else np.zeros(len(boxes))
        arg = iou.argmax(axis=1) if iou.shape[1] else np.zeros(len(boxes), int)
        any_iou = box_iou(boxes, allg).max(axis=1) if len(allg) else np.zeros(len(boxes))
        near = np.flatnonzero(any_iou >= reg_iou)
        negs = np.flatnonzero(any_iou < reg_iou)
        if len(negs) > max_neg:
            hard = negs[np.argsort(-logits[negs], kind="stable")[:max_neg // 2]]
            rest = np.setdiff1d(negs, hard)
            negs = np.concatenate([hard, rng.choice(rest, max_neg - len(hard), replace=False)])
        keep = np.concatenate([near, negs])
        t = np.zeros((len(keep), 4))
        if len(refs):
            g = refs[arg[keep]]
            b = boxes[keep]
            t[:, 0] = (g[:, 0] + g[:, 2] / 2 - b[:, 0] - b[:, 2] / 2) / b[:, 2]
            t[:, 1] = (g[:, 1] + g[:, 3] / 2 - b[:, 1] - b[:, 3] / 2) / b[:, 3]
            t[:, 2] = np.log(np.maximum(g[:, 2], 1.0) / b[:, 2])
            t[:, 3] = np.log(np.maximum(g[:, 3], 1.0) / b[:, 3])
        out[mi] = (F[keep], boxes[keep], best[keep], t, refs, allg)
    return out


def train_stage2(det: AcfDetector, frames, seed: int = 0, mine_images: int = 200,
                 n_trees: int = 256, reg_trees: int = 64, max_neg: int = 80,
                 max_samples: int = 40000, pos_iou: float = 0.5, neg_iou: float = 0.4,
                 reg_iou: float = 0.5, label_regressed: bool = False,
                 brighter: float = 0.0, log=None) -> AcfDetector:
    """Box regression and boosted re-scoring of every model of ``det`` (in place), trained on
    the stage-1 candidates (:func:`candidate_samples`) of a seeded choice of ``mine_images``
    glare-free training images (recommended exposure and up to ``brighter`` stops over it: the
    classifier learns the kind of image it is evaluated on, not the uniform-light ones).

    The regressors are fitted first (candidates with IoU >= ``reg_iou``). The classifier's
    labels: positive at IoU >= ``pos_iou`` with an object of the group, negative below
    ``neg_iou`` with every object of it, the rest left out; of the proposed boxes (or, with
    ``label_regressed``, of the regressed ones)."""
    from deglare.metrics.detection import box_iou
    from deglare.perception.boost import fit_trees

    t0 = time.perf_counter()
    say = log or (lambda s: None)
    rng = np.random.default_rng(seed + 1)
    images = list(training_images(frames, kinds=("glare_free",), brighter=brighter))
    pick = np.sort(rng.choice(len(images), min(mine_images, len(images)), replace=False))
    per: dict = {}
    for n, i in enumerate(pick):
        img, objs, _ = images[i]
        for mi, smp in candidate_samples(det, as_float_image(img), objs, rng, max_neg,
                                         min(reg_iou, neg_iou)).items():
            per.setdefault(mi, []).append(smp)
        if (n + 1) % 50 == 0:
            say(f"stage 2: mined {n + 1}/{len(pick)} images ({time.perf_counter() - t0:.0f} s)")
    hist = []
    for mi, m in enumerate(det.models):
        if mi not in per:
            continue
        parts = per[mi]
        X = np.concatenate([p[0] for p in parts])
        best = np.concatenate([p[2] for p in parts])
        T = np.concatenate([p[3] for p in parts])
        R = best >= reg_iou
        if R.sum() >= 50:
            m.boxreg = [fit_trees(X[R], np.clip(T[R, k], -1.0, 1.0), None, "squared",
                                  n_trees=reg_trees, seed=seed + 10 * mi + k + 1)
                        for k in range(4)]
        # labels of the regressed boxes
        y = []
        for F, b, _, _, refs, allg in parts:
            rb = m.rescore(F, np.zeros(len(F)), b, scores=False)[1] if label_regressed else b
            ri = box_iou(rb, refs).max(axis=1) if len(refs) and len(rb) else np.zeros(len(rb))
            ai = box_iou(rb, allg).max(axis=1) if len(allg) and len(rb) else np.zeros(len(rb))
            y.append(np.where(ri >= pos_iou, 1.0, np.where(ai < neg_iou, 0.0, np.nan)))
        y = np.concatenate(y)
        ok = np.isfinite(y)
        Xc, yc = X[ok], y[ok]
        if len(Xc) > max_samples:  # keep every positive, subsample negatives
            negi = np.flatnonzero(yc == 0)
            drop = rng.choice(negi, min(len(negi), len(Xc) - max_samples), replace=False)
            keep = np.setdiff1d(np.arange(len(Xc)), drop)
            Xc, yc = Xc[keep], yc[keep]
        npos, nneg = int(yc.sum()), int((1 - yc).sum())
        if npos < 20 or nneg < 20:
            say(f"stage 2: model {mi} ({m.group}) has {npos} positives, {nneg} negatives; "
                "no re-scoring")
        else:
            w = np.where(yc > 0, 0.5 / npos, 0.5 / nneg)
            m.stage2 = fit_trees(Xc, yc, w, "logistic", n_trees=n_trees, seed=seed + 10 * mi)
        hist.append({"model": mi, "group": m.group, "positives": npos, "negatives": nneg,
                     "regression": int(R.sum()), "ignored": int((~ok).sum())})
        say(f"stage 2: model {mi} {m.group}@{m.aspect:.2f}: {npos} pos, {nneg} neg, "
            f"{int(R.sum())} box targets ({time.perf_counter() - t0:.0f} s)")
    det.record.update({"stage2": {"mine_images": int(len(pick)), "brighter_stops": brighter,
                                  "n_trees": n_trees,
                                  "reg_trees": reg_trees, "max_neg": max_neg,
                                  "pos_iou": pos_iou, "neg_iou": neg_iou, "reg_iou": reg_iou,
                                  "label_regressed": label_regressed,
                                  "seconds": round(time.perf_counter() - t0, 1),
                                  "models": hist}})
    return det
