"""Exact labels of rendered frames: boxes, occlusion, depth, projection, lanes.

References are independent of the renderer: analytic pinhole projections of known geometry,
ray-plane intersection for the road depth, mask extents recomputed with numpy.
"""

import numpy as np
import pytest

from simgen.render.renderer import render_description, render_frame, select_variant
from simgen.render.scenes import build_scene, load_scene_recipe
from simgen.render.scenes import geometry as G
from simgen.render.scenes.model import CameraPose, Material, Part, SceneDescription

W, H = 128, 72


@pytest.fixture(scope="module")
def variant():
    return select_variant()


@pytest.fixture(scope="module")
def frame(variant):
    return render_frame("tunnel", frame_index=0, seed=0, width=W, height=H, spp=4,
                        variant=variant)


def test_boxes_equal_instance_mask_extents(frame):
    assert frame.instance.dtype == np.uint16 and frame.instance.shape == (H, W)
    assert len(frame.objects) >= 3
    ids = set(np.unique(frame.instance)) - {0}
    assert ids == {o["id"] for o in frame.objects}
    for o in frame.objects:
        rows, cols = np.nonzero(frame.instance == o["id"])
        x, y, w, h = o["bbox"]
        assert (x, y, x + w - 1, y + h - 1) == (cols.min(), rows.min(), cols.max(), rows.max())
        assert o["area"] == rows.size
        assert frame.classes[frame.instance_class[o["id"]]] == o["class"]
        assert 0.0 <= o["occlusion"] <= 1.0
        assert o["track_id"] == o["id"]


def test_depth_on_the_road_plane_matches_geometry(frame):
    road = np.array([n == "road" for n in frame.part_names])[frame.part_index]
    road &= frame.part_index >= 0
    assert road.sum() > 0.2 * W * H
    rows, cols = np.nonzero(road)
    # back-project pixel centres with the stored K and extrinsics, intersect the plane z = 0
    K, T = frame.intrinsics, frame.extrinsics
    R, t = T[:3, :3], T[:3, 3]
    c = -R.T @ t  # camera centre in world coordinates
    rays_cam = np.linalg.solve(K, np.stack([cols, rows, np.ones_like(cols)]).astype(float))
    rays_w = R.T @ rays_cam  # z_cam = 1 along each ray
    s = -c[2] / rays_w[2]  # ray parameter = z-depth because the camera-frame z of the ray is 1
    got = frame.depth[rows, cols].astype(float)
    np.testing.assert_allclose(got, s, rtol=0.01)
    assert np.median(np.abs(got / s - 1)) < 1e-4
    assert np.isinf(frame.depth[frame.part_index < 0]).all()


def _polygon_centroid_area(p):
    x, y = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    a = cross.sum() / 2
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * a), abs(a)


def test_projected_lane_marking_lands_where_it_renders(variant):
    """Corners of a lane-marking dash, projected with the stored K / extrinsics, against the
    marking as rendered: (a) the polygon's centroid and area against the centroid and area of
    the rendered coverage (box filter, 256 spp: coverage = (albedo - road) / (marking - road)),
    (b) the pixel-centre mask of the label pass against the projected quads."""
    Wp, Hp = 320, 180
    recipe = load_scene_recipe({"scene": "tunnel", "traffic": {"cars": 0, "buses": 0, "trucks": 0,
                                                               "pedestrians": 0, "signs": 0,
                                                               "traffic_lights": 0},
                                "colour_checker": {"enabled": False},
                                "road": {"dash_m": 2.0, "gap_m": 2.0}})
    desc = build_scene(recipe, 0, 0)
    fr = render_description(desc, Wp, Hp, 256, 0, 0, variant, groups_to_render=("uniform",))
    K, T = fr.intrinsics, fr.extrinsics
    fill = desc.uniform_fill_cd_m2
    a_road = recipe["road"]["albedo"]
    a_mark = recipe["road"]["marking_albedo"]
    cover = (fr.groups["uniform"][..., 1] / fill - a_road) / (a_mark - a_road)
    names = fr.part_names
    checked = 0
    for q in desc.lane_marking_quads:
        pc = q["corners"] @ T[:3, :3].T + T[:3, 3]
        if pc[:, 2].min() < 2.0:
            continue
        uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
        x0, y0 = np.floor(uv.min(0)).astype(int) - 2
        x1, y1 = np.ceil(uv.max(0)).astype(int) + 2
        if x0 < 0 or y0 < 0 or x1 >= Wp or y1 >= Hp:
            continue
        cen, area = _polygon_centroid_area(uv)
        if area < 8.0:
            continue
        win = fr.part_index[y0:y1 + 1, x0:x1 + 1]
        assert set(names[i] for i in np.unique(win)) <= {"road", "lane_markings"}
        c = np.clip(cover[y0:y1 + 1, x0:x1 + 1], 0, 1)
        yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        got = np.array([(c * xx).sum(), (c * yy).sum()]) / c.sum()
        assert np.hypot(*(got - cen)) < 0.5, (got, cen)
        assert abs(np.hypot(*(got - cen))) < 0.15  # in practice far tighter than 0.5 px
        assert c.sum() == pytest.approx(area, rel=0.05)
        checked += 1
    assert checked >= 2
    # (b) pixel-centre mask of all markings vs the projected quads
    from simgen.render.scenes.labels import rasterize

    m = next(p for p in desc.parts if p.name == "lane_markings")
    mask = rasterize(m.vertices @ T[:3, :3].T + T[:3, 3], m.faces, K, Wp, Hp)
    rendered = fr.part_index == names.index("lane_markings")
    assert np.count_nonzero(mask != rendered) <= max(2, 0.02 * mask.sum())


def test_lanes_are_visible_image_polylines(frame):
    assert {ln["id"] for ln in frame.lanes} <= {0, 1, 2}
    assert len(frame.lanes) >= 2
    for ln in frame.lanes:
        p = np.array(ln["points"])
        assert p.ndim == 2 and p.shape[1] == 2 and len(p) >= 2
        assert (p[:, 0] >= -0.5).all() and (p[:, 0] <= W - 0.5).all()
        assert (p[:, 1] >= -0.5).all() and (p[:, 1] <= H - 0.5).all()
        r = np.clip(np.rint(p[:, 1]).astype(int), 0, H - 1)
        c = np.clip(np.rint(p[:, 0]).astype(int), 0, W - 1)
        assert np.mean(frame.instance[r, c] > 0) < 0.1  # clipped where vehicles hide them


def test_occlusion_and_z_depth_of_known_boxes(variant):
    """Box A (2 x 2 m face at 20 m) half hidden by box B at 10 m: visible and full pixel counts
    from the analytic projection of the faces; depth on A is its z (20 m), not ray length."""
    Wb, Hb = 81, 61
    desc = SceneDescription(scene="test", max_depth=2)
    desc.camera = CameraPose(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0]),
                             np.array([0, 0, 1.0]), 60.0)
    a = desc.new_instance("car", "A")
    b = desc.new_instance("person", "B")
    va, fa = G.box((1.0, 2.0, 2.0), (20.5, 0.0, 1.0))
    vb, fb = G.box((1.0, 2.95, 5.0), (10.5, 0.05 + 2.95 / 2, 1.5))
    desc.add_part(Part("A", va, fa, Material(), instance_id=a))
    desc.add_part(Part("B", vb, fb, Material(), instance_id=b))
    fr = render_description(desc, Wb, Hb, 1, 0, 0, variant, groups_to_render=())
    K = fr.intrinsics
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    # image u = cx - f * y / x (world y is to the left), v = cy - f * (z - 1) / x
    ua = (cx - f * 1.0 / 20.0, cx + f * 1.0 / 20.0)
    va_ = (cy - f * 1.0 / 20.0, cy + f * 1.0 / 20.0)
    ub_max = cx - f * 0.05 / 10.0
    cols_all = np.arange(np.ceil(ua[0]), np.floor(ua[1]) + 1)
    rows_all = np.arange(np.ceil(va_[0]), np.floor(va_[1]) + 1)
    cols_vis = cols_all[cols_all > ub_max]
    obj = {o["id"]: o for o in fr.objects}
    assert obj[a]["area"] == len(cols_vis) * len(rows_all)
    assert obj[a]["unoccluded_area"] == len(cols_all) * len(rows_all)
    assert obj[a]["occlusion"] == pytest.approx(1 - len(cols_vis) / len(cols_all), abs=1e-6)
    assert obj[a]["bbox"] == [int(cols_vis[0]), int(rows_all[0]), len(cols_vis), len(rows_all)]
    assert obj[b]["occlusion"] == 0.0
    np.testing.assert_allclose(fr.depth[fr.instance == a], 20.0, rtol=1e-5)
    np.testing.assert_allclose(fr.depth[fr.instance == b], 10.0, rtol=1e-5)


def test_intrinsics_and_extrinsics_conventions(frame):
    K, T = frame.intrinsics, frame.extrinsics
    assert K[0, 2] == (W - 1) / 2 and K[1, 2] == (H - 1) / 2 and K[0, 0] == K[1, 1]
    assert K[0, 0] == pytest.approx((W / 2) / np.tan(np.radians(30.0)))
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    cam = frame.meta["camera_position_m"]
    np.testing.assert_allclose(T[:3, :3] @ cam + T[:3, 3], 0.0, atol=1e-9)
    # the world up axis (z) maps to camera -y (image up), forward (x) to camera +z
    np.testing.assert_allclose(R @ [0, 0, 1.0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(R @ [1.0, 0, 0], [0, 0, 1], atol=1e-12)


def test_colour_checker_patches_are_reported(frame):
    cc = frame.meta["colour_checker"]
    assert cc["white_index"] == 18 and len(cc["patches"]) == 24
    white = cc["patches"][18]
    assert white["visible_px"] >= 1
    cx, cy = white["center_px"]
    assert 0 <= cx < W and 0 <= cy < H
    # the patch visible at its projected centre is the white patch
    i = frame.part_index[int(round(cy)), int(round(cx))]
    assert frame.part_names[i] == "checker_patch_18"


def test_projected_box_corner_lands_where_it_renders(variant):
    """The top-left corner of a fronto-parallel 2 x 2 m face at 20 m, projected with the stored
    K, against its rendered position: with a box filter the coverage of an edge pixel is the
    covered fraction of its area, so the edge lies at ``j + 0.5 - c(j)`` for the partial pixel
    ``j`` (pixel j spans [j - 0.5, j + 0.5] in the K convention)."""
    Wb, Hb = 81, 61
    desc = SceneDescription(scene="test", max_depth=2, uniform_fill_cd_m2=1.0)
    desc.camera = CameraPose(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0]),
                             np.array([0, 0, 1.0]), 60.0)
    a = desc.new_instance("car", "A")
    va, fa = G.box((1.0, 2.0, 2.0), (20.5, 0.13, 1.07))  # off-centre: edges mid-pixel
    desc.add_part(Part("A", va, fa, Material("diffuse", (1.0, 1.0, 1.0)), instance_id=a))
    fr = render_description(desc, Wb, Hb, 1024, 0, 0, variant, groups_to_render=("uniform",))
    cov = fr.groups["uniform"][..., 1].astype(float)
    K, T = fr.intrinsics, fr.extrinsics
    corner = np.array([20.0, 0.13 + 1.0, 1.07 + 1.0])  # left (+y), top (+z) corner
    pc = T[:3, :3] @ corner + T[:3, 3]
    u, v = (K @ pc)[:2] / pc[2]
    row = int(np.round(v)) + 3  # a row well inside the face, crossing the left edge
    col = int(np.round(u)) + 3
    j0 = int(np.nonzero(cov[row] > 1e-3)[0][0])  # the partial (or first) pixel of the edge
    x_left = j0 + 0.5 - cov[row, j0]
    i0 = int(np.nonzero(cov[:, col] > 1e-3)[0][0])
    y_top = i0 + 0.5 - cov[i0, col]
    assert abs(x_left - u) < 0.5 and abs(y_top - v) < 0.5
    # Monte Carlo coverage noise of one edge pixel at 1024 spp: sigma ~ 0.016 px
    assert abs(x_left - u) < 0.1 and abs(y_top - v) < 0.1


def test_colour_checker_positions_in_meta_match_the_rendered_patches(variant):
    """Each patch's reported centre pixel shows that patch's colour-science reflectance in the
    uniform-light truth (albedo x fill), in the standard layout (dark skin top-left, white
    bottom-left seen from the front)."""
    from simgen.render.scenes.objects import add_colour_checker
    from simgen.render.scenes.spectra import checker_rgb

    desc = SceneDescription(scene="test", max_depth=2, uniform_fill_cd_m2=10.0)
    desc.camera = CameraPose(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0]),
                             np.array([0, 0, 1.0]), 40.0)
    add_colour_checker(desc, G.pose(np.pi, (6.0, 0.1, 0.0)), 1.2, "checker", 1.0)
    fr = render_description(desc, 192, 128, 16, 0, 0, variant, groups_to_render=("uniform",))
    patches = fr.meta["colour_checker"]["patches"]
    rgb = checker_rgb()
    for p in patches:
        cx, cy = p["center_px"]
        got = fr.groups["uniform"][int(round(cy)), int(round(cx))] / 10.0
        np.testing.assert_allclose(got, rgb[p["index"]], atol=0.01)
        assert p["visible_px"] >= 9
    assert patches[0]["center_px"][0] < patches[5]["center_px"][0]  # row 1: dark skin ... bluish green
    assert patches[18]["center_px"][1] > patches[0]["center_px"][1]  # white row below
    assert patches[18]["center_px"][0] < patches[23]["center_px"][0]  # white left of black
