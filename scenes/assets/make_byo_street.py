"""Writes byo_street.glb, the example bring-your-own scene (run from this folder).

World axes as the recipes: x forward, y left, z up, metres. Mesh names carry the rules of
scenes/byo_street.toml: glare_* / ambient_* emit, car_* / person_* / sign_* are labelled objects.
"""

import numpy as np
import trimesh


def quad(c):
    return trimesh.Trimesh(np.array(c, float), [[0, 1, 2], [0, 2, 3]], process=False)


def box(ext, ctr):
    m = trimesh.creation.box(extents=ext)
    m.apply_translation(ctr)
    return m


def coloured(m, rgb):
    m.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.SimpleMaterial(diffuse=[int(255 * c) for c in rgb]
                                                        + [255]))
    return m


sc = trimesh.Scene()
parts = {
    "road": coloured(quad([(-10, -5, 0), (120, -5, 0), (120, 5, 0), (-10, 5, 0)]), (0.35,) * 3),
    "wall_left": coloured(quad([(-10, 9, 0), (-10, 9, 6), (120, 9, 6), (120, 9, 0)]),
                          (0.6, 0.55, 0.5)),
    "wall_right": coloured(quad([(-10, -9, 0), (120, -9, 0), (120, -9, 6), (-10, -9, 6)]),
                           (0.6, 0.55, 0.5)),
    "car_01_body": coloured(box((4.5, 1.8, 1.4), (25, 1.75, 0.7)), (0.7, 0.1, 0.1)),
    "car_01_roof": coloured(box((2.2, 1.6, 0.1), (25, 1.75, 1.45)), (0.2, 0.2, 0.2)),
    "person_01": coloured(box((0.4, 0.5, 1.75), (18, 5.5, 0.875)), (0.3, 0.3, 0.6)),
    "sign_01": coloured(quad([(30, -6, 2), (30, -7, 2), (30, -7, 3), (30, -6, 3)]),
                        (0.8, 0.8, 0.8)),
    # a luminaire facing down over the road, and a lit shop window facing the road
    "glare_lamp_01": quad([(20, -1, 6), (20, 1, 6), (21, 1, 6), (21, -1, 6)]),
    "glare_lamp_02": quad([(50, -1, 6), (50, 1, 6), (51, 1, 6), (51, -1, 6)]),
    "ambient_window_01": quad([(26, 8.9, 1), (32, 8.9, 1), (32, 8.9, 3), (26, 8.9, 3)]),
}
for name, m in parts.items():
    sc.add_geometry(m, node_name=name, geom_name=name)
sc.export("byo_street.glb")
