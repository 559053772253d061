"""Exact labels from the scene geometry: pinhole projection, instance boxes, occlusion ratios,
lane polylines clipped to visibility and colour-checker patch positions.

Conventions (stated once):

* intrinsics ``K`` (3x3, pixels) follow OpenCV: the *centre* of pixel (col ``i``, row ``j``) is
  the image point ``(i, j)``; the top-left pixel covers ``[-0.5, 0.5]^2``; a camera point
  ``(X, Y, Z)`` (x right, y down, z forward) projects to ``(fx X/Z + cx, fy Y/Z + cy)``;
* extrinsics are 4x4 world -> camera rigid transforms;
* boxes are COCO ``[x, y, w, h]`` in the pixel-*edge* convention of COCO/pycocotools: the box of
  a mask spanning columns ``c0..c1`` and rows ``r0..r1`` is ``[c0, r0, c1 - c0 + 1, r1 - r0 + 1]``
  (pixel ``i`` covers ``[i, i + 1)`` there), so a box equals the extent of its instance mask;
* labels (instance ids, depth) are sampled at pixel centres (1 ray per pixel through the centre).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

NEAR_M = 0.05


def to_camera(points_world: np.ndarray, extrinsics: np.ndarray) -> np.ndarray:
    p = np.asarray(points_world, float).reshape(-1, 3)
    return p @ extrinsics[:3, :3].T + extrinsics[:3, 3]


def project(points_world: np.ndarray, K: np.ndarray, extrinsics: np.ndarray):
    """Project world points: returns (uv (N, 2) pixel coordinates, z (N,) depth in metres)."""
    pc = to_camera(points_world, extrinsics)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[:, 0] / z + K[0, 1] * pc[:, 1] / z + K[0, 2]
        v = K[1, 1] * pc[:, 1] / z + K[1, 2]
    return np.stack([u, v], 1), z


def boxes_from_instances(instance: np.ndarray) -> dict:
    """{id: ([x, y, w, h], area_px)} of every nonzero id of an instance image (COCO boxes of
    the mask extent, pixel-edge convention)."""
    out = {}
    ids = np.unique(instance)
    ids = ids[ids > 0]
    if not len(ids):
        return out
    counts = np.bincount(instance.ravel().astype(np.int64), minlength=int(ids.max()) + 1)
    for sl_id, sl in enumerate(ndimage.find_objects(instance.astype(np.int32)), start=1):
        if sl is None:
            continue
        r, c = sl
        out[sl_id] = ([int(c.start), int(r.start), int(c.stop - c.start), int(r.stop - r.start)],
                      int(counts[sl_id]))
    return out


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-space polygon against z >= near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def rasterize(vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int,
              height: int, near: float = NEAR_M) -> np.ndarray:
    """Boolean HxW mask of the pixel centres covered by the triangles (camera coordinates),
    i.e. the mask a 1-ray-per-pixel-centre render of the mesh alone would give. Triangles are
    clipped at ``z = near`` (the renderer's near clip) and tested with edge functions."""
    mask = np.zeros((height, width), bool)
    tris = vertices_cam[faces]
    zmax = tris[:, :, 2].max(1)
    for tri in tris[zmax >= near]:
        poly = tri if tri[:, 2].min() >= near else _clip_near(tri, near)
        if len(poly) < 3:
            continue
        u = K[0, 0] * poly[:, 0] / poly[:, 2] + K[0, 2]
        v = K[1, 1] * poly[:, 1] / poly[:, 2] + K[1, 2]
        c0, c1 = max(int(np.ceil(u.min())), 0), min(int(np.floor(u.max())), width - 1)
        r0, r1 = max(int(np.ceil(v.min())), 0), min(int(np.floor(v.max())), height - 1)
        if c0 > c1 or r0 > r1:
            continue
        xs, ys = np.meshgrid(np.arange(c0, c1 + 1, dtype=float), np.arange(r0, r1 + 1,
                                                                          dtype=float))
        for k in range(1, len(poly) - 1):  # fan triangulation of the clipped polygon
            ax, ay, bx, by, cx, cy = u[0], v[0], u[k], v[k], u[k + 1], v[k + 1]
            e0 = (bx - ax) * (ys - ay) - (by - ay) * (xs - ax)
            e1 = (cx - bx) * (ys - by) - (cy - by) * (xs - bx)
            e2 = (ax - cx) * (ys - cy) - (ay - cy) * (xs - cx)
            inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
            mask[r0:r1 + 1, c0:c1 + 1] |= inside
    return mask


def _clip_segment_rect(p, q, x0, y0, x1, y1):
    """Liang-Barsky: the part of segment p->q inside the rectangle, as (t0, t1) or None."""
    d = q - p
    t0, t1 = 0.0, 1.0
    for pk, qk in ((-d[0], p[0] - x0), (d[0], x1 - p[0]), (-d[1], p[1] - y0), (d[1], y1 - p[1])):
        if pk == 0:
            if qk < 0:
                return None
            continue
        t = qk / pk
        if pk < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return None
    return t0, t1


def lane_polylines(lanes: list, K: np.ndarray, extrinsics: np.ndarray, depth: np.ndarray,
                   near: float = NEAR_M, rel_tol: float = 0.02) -> list:
    """Project 3-D lane lines, clip them to the image (exactly, Liang-Barsky on the projected
    segments of the polyline; straight 3-D segments project to straight 2-D segments) and to
    visibility: a vertex is visible if nothing in the depth map at its pixel is nearer than its
    own depth by more than ``rel_tol`` (2 %) + 5 cm. Returns [{"id", "type", "points" (all
    visible vertices, near to far), "segments" [[[x, y], ...], ...]}] with points in the K
    convention (pixel centres at integers)."""
    H, W = depth.shape
    out = []

    def visible(uv, z):
        i = min(max(int(round(uv[1])), 0), H - 1)
        j = min(max(int(round(uv[0])), 0), W - 1)
        return depth[i, j] >= z * (1.0 - rel_tol) - 0.05

    def flush(cur, segs):
        if len(cur) >= 2:
            segs.append([[round(float(a), 3), round(float(b), 3)] for a, b in cur])
        cur.clear()

    for lane in lanes:
        pc = to_camera(lane["points"], extrinsics)
        segs, cur = [], []
        for a, b in zip(pc[:-1], pc[1:]):
            if a[2] < near and b[2] < near:
                flush(cur, segs)
                continue
            if a[2] < near or b[2] < near:
                t = (near - a[2]) / (b[2] - a[2])
                m = a + t * (b - a)
                a, b = (m, b) if a[2] < near else (a, m)
            pa = np.array([K[0, 0] * a[0] / a[2] + K[0, 2], K[1, 1] * a[1] / a[2] + K[1, 2]])
            pb = np.array([K[0, 0] * b[0] / b[2] + K[0, 2], K[1, 1] * b[1] / b[2] + K[1, 2]])
            tt = _clip_segment_rect(pa, pb, -0.5, -0.5, W - 0.5, H - 0.5)
            if tt is None:
                flush(cur, segs)
                continue
            t0, t1 = tt
            qa, qb = pa + t0 * (pb - pa), pa + t1 * (pb - pa)
            # depth along the 3-D segment at the clipped ends (perspective-correct: 1/z linear)
            za = 1.0 / (1.0 / a[2] + t0 * (1.0 / b[2] - 1.0 / a[2]))
            zb = 1.0 / (1.0 / a[2] + t1 * (1.0 / b[2] - 1.0 / a[2]))
            va, vb = visible(qa, za), visible(qb, zb)
            if va and vb:
                if not cur or np.hypot(*(np.array(cur[-1]) - qa)) > 1e-6:
                    flush(cur, segs)
                    cur.append(tuple(qa))
                cur.append(tuple(qb))
                if t1 < 1.0:
                    flush(cur, segs)
            else:
                flush(cur, segs)
        flush(cur, segs)
        if segs:
            pts = [p for s in segs for p in s]
            out.append({"id": int(lane["id"]), "type": lane["type"], "points": pts,
                        "segments": segs})
    return out


def checker_patches(checker: dict, K: np.ndarray, extrinsics: np.ndarray, part_map: np.ndarray,
                    patch_parts: list) -> list:
    """Image positions of the 24 colour-checker patches: projected corners (4 x 2) and centre,
    plus the number of pixels where the patch is actually visible (``part_map`` entries equal to
    the patch's part index), and its linear Rec.709 reflectance."""
    out = []
    for i in range(len(checker["corners"])):
        c = checker["corners"][i]
        uv, z = project(c, K, extrinsics)
        cen, zc = project(c.mean(0, keepdims=True), K, extrinsics)
        n = int(np.count_nonzero(part_map == patch_parts[i]))
        out.append({"index": i, "name": checker["names"][i],
                    "rgb_reflectance": [round(float(x), 5) for x in checker["rgb"][i]],
                    "corners_px": [[round(float(a), 3), round(float(b), 3)] for a, b in uv],
                    "center_px": [round(float(cen[0, 0]), 3), round(float(cen[0, 1]), 3)],
                    "depth_m": round(float(zc[0]), 4), "visible_px": n})
    return out
