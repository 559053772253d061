"""Shared mesh builders (trimesh) for the procedural scenes.

All builders return ``(vertices (N, 3) float64, faces (M, 3) int64[, uv (N, 2)])`` in metres with
counter-clockwise winding seen from the front (outward normal) side. Solids come from
``trimesh.creation``; flat quads and road strips are built directly so that their corners are
exact (the lane-marking corner is a label the tests project).
"""

from __future__ import annotations

import numpy as np
import trimesh


def pose(yaw_rad: float = 0.0, translation=(0.0, 0.0, 0.0), pitch_rad: float = 0.0,
         roll_rad: float = 0.0) -> np.ndarray:
    """4x4 rigid transform: rotate by roll about x, pitch about y, yaw about z (world z up),
    then translate."""
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = translation
    return T


def transform(vertices: np.ndarray, T: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices, float)
    return v @ T[:3, :3].T + T[:3, 3]


def box(extents, center=(0.0, 0.0, 0.0)):
    """Axis-aligned box of ``extents`` (dx, dy, dz) centred at ``center``."""
    m = trimesh.creation.box(extents=extents)
    return np.asarray(m.vertices) + np.asarray(center, float), np.asarray(m.faces, np.int64)


def cylinder(radius: float, height: float, center=(0.0, 0.0, 0.0), axis: str = "z",
             sections: int = 12):
    """Closed cylinder along ``axis`` ('x', 'y' or 'z') centred at ``center``."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    v = np.asarray(m.vertices)
    if axis == "x":
        v = v[:, [2, 1, 0]] * [1, 1, 1]
        f = np.asarray(m.faces)[:, ::-1]  # the axis swap mirrors: restore outward winding
    elif axis == "y":
        v = v[:, [0, 2, 1]]
        f = np.asarray(m.faces)[:, ::-1]
    else:
        f = np.asarray(m.faces)
    return v + np.asarray(center, float), np.asarray(f, np.int64)


def sphere(radius: float, center=(0.0, 0.0, 0.0), subdivisions: int = 1):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices) + np.asarray(center, float), np.asarray(m.faces, np.int64)


def quad(corners):
    """Planar quad from 4 corners (c0, c1, c2, c3) in counter-clockwise order seen from the
    front; uv (0,0) at c0, (1,0) at c1, (1,1) at c2, (0,1) at c3."""
    v = np.asarray(corners, float).reshape(4, 3)
    f = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    return v, f, uv


def disk(radius: float, center, normal, sections: int = 16):
    """Flat disk facing ``normal`` (front side), a fan of ``sections`` triangles."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    t = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.asarray(center, float) + radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * w)
    v = np.vstack([np.asarray(center, float)[None], ring])
    f = np.array([[0, 1 + i, 1 + (i + 1) % sections] for i in range(sections)], np.int64)
    return v, f


def concat(pieces):
    """Concatenate (v, f) or (v, f, uv) pieces into one mesh (uv kept only if all have it)."""
    vs, fs, uvs = [], [], []
    off = 0
    for p in pieces:
        v, f = p[0], p[1]
        vs.append(np.asarray(v, float))
        fs.append(np.asarray(f, np.int64) + off)
        uvs.append(p[2] if len(p) > 2 else None)
        off += len(v)
    v = np.vstack(vs)
    f = np.vstack(fs)
    if all(u is not None for u in uvs):
        return v, f, np.vstack(uvs)
    return v, f


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
