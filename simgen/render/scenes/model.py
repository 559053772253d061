"""Variant-independent scene description produced by the scene builders.

The builders (``tunnel.py``, ``night_road.py``) are pure numpy/trimesh code: they return a
:class:`SceneDescription` holding triangle meshes in world coordinates, materials, emitters tagged
with their light group, the camera pose and the label geometry (instances, lane lines, lane
marking quads, colour-checker patches). :mod:`simgen.render.renderer` turns it into a Mitsuba 3 scene.

World frame (ISO 8855 vehicle axes): ``x`` forward along the road, ``y`` to the left, ``z`` up,
metres; the road surface is the plane ``z = 0``. Camera frame (OpenCV): ``x`` right, ``y`` down,
``z`` along the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: class id -> class name (the label class table; 0 is background / stuff)
CLASSES = {
    1: "car",
    2: "bus",
    3: "truck",
    4: "person",
    5: "traffic light",
    6: "traffic sign",
    7: "tail light",
    8: "street lamp",
}
CLASS_IDS = {name: cid for cid, name in CLASSES.items()}

#: light groups rendered separately (``uniform`` is the uniform-fill ground truth, not an emitter
#: group: see :mod:`simgen.render.renderer`)
EMITTER_GROUPS = ("glare", "ambient")


@dataclass
class Material:
    """Surface reflectance. ``kind``: ``diffuse`` (Lambertian), ``plastic`` (diffuse base under a
    GGX dielectric coat of roughness ``alpha``: car paint, wet asphalt, glass). ``rgb`` is the
    linear Rec.709 diffuse reflectance; ``texture`` an optional HxWx3 linear reflectance image
    (row 0 at ``v = 0``) that replaces ``rgb``."""

    kind: str = "diffuse"
    rgb: tuple = (0.5, 0.5, 0.5)
    alpha: float = 0.1
    texture: np.ndarray | None = None
    nearest: bool = False
    spectrum: np.ndarray | None = None  # spectral reflectance on spectra.wavelengths_nm()


@dataclass
class Emission:
    """Lambertian area emission of a part: luminance ``luminance_cd_m2`` (cd/m^2) with the
    chromaticity of SPD ``spd`` (:mod:`simgen.render.scenes.spectra`); ``texture`` (HxW, 0..1) modulates
    it spatially (illuminated signs). ``group`` is the light group (``glare`` / ``ambient``)."""

    group: str
    luminance_cd_m2: float
    spd: str
    source: str = "lamp"
    texture: np.ndarray | None = None


@dataclass
class Part:
    """A triangle mesh in world coordinates. ``instance_id`` 0 means stuff (road, walls, ...)."""

    name: str
    vertices: np.ndarray  # (N, 3) float64, metres, world frame
    faces: np.ndarray  # (M, 3) int64, counter-clockwise seen from the front (normal) side
    material: Material
    uv: np.ndarray | None = None  # (N, 2)
    emission: Emission | None = None
    instance_id: int = 0
    stuff: str = ""  # stuff class of instance-0 parts: road, lane marking, wall, ...


@dataclass
class SpotLight:
    """A point source with a beam pattern (headlamps). ``intensity_cd`` is the peak luminous
    intensity (cd); ``pattern`` is an HxW relative intensity table (0..1) over the square
    ``tan(angle)`` grid of half-width ``tan(cutoff_deg)`` used by Mitsuba's ``spot`` emitter
    (columns: towards the lamp's left, rows: upwards, see :func:`simgen.render.scenes.objects.
    low_beam_pattern`)."""

    name: str
    position: np.ndarray
    direction: np.ndarray
    up: np.ndarray
    intensity_cd: float
    spd: str
    group: str
    cutoff_deg: float
    pattern: np.ndarray | None = None
    source: str = "headlamp beam"
    beam_width_deg: float | None = None  # Mitsuba's smooth fall-off start; None: no fall-off


@dataclass
class EnvLight:
    """Uniform environment radiance (night sky glow), luminance in cd/m^2."""

    name: str
    luminance_cd_m2: float
    spd: str
    group: str = "ambient"
    source: str = "sky"


@dataclass
class Instance:
    id: int
    cls: str
    track_id: int
    name: str
    velocity_mps: tuple = (0.0, 0.0, 0.0)
    parent: int = 0


@dataclass
class CameraPose:
    position: np.ndarray
    forward: np.ndarray
    up: np.ndarray
    fov_x_deg: float

    def rotation_world_to_cam(self) -> np.ndarray:
        """3x3 rotation: rows are the camera right, down and forward axes in world coordinates
        (OpenCV camera convention)."""
        f = np.asarray(self.forward, float)
        f = f / np.linalg.norm(f)
        left = np.cross(np.asarray(self.up, float), f)
        left /= np.linalg.norm(left)
        up = np.cross(f, left)
        return np.stack([-left, -up, f])

    def extrinsics(self) -> np.ndarray:
        """4x4 world -> camera (OpenCV axes) rigid transform."""
        R = self.rotation_world_to_cam()
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = -R @ np.asarray(self.position, float)
        return T

    def intrinsics(self, width: int, height: int) -> np.ndarray:
        """3x3 pinhole K in pixels. Pixel-centre convention: the centre of the top-left pixel is
        (0, 0) (OpenCV), so ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``; square pixels, horizontal
        field of view ``fov_x_deg`` spanning the full image width (pixel edges)."""
        fx = (width / 2.0) / np.tan(np.radians(self.fov_x_deg) / 2.0)
        return np.array([[fx, 0.0, (width - 1) / 2.0], [0.0, fx, (height - 1) / 2.0], [0, 0, 1.0]])


@dataclass
class SceneDescription:
    scene: str
    parts: list = field(default_factory=list)
    spots: list = field(default_factory=list)
    envs: list = field(default_factory=list)
    instances: dict = field(default_factory=dict)  # id -> Instance
    lanes: list = field(default_factory=list)  # [{"id", "type", "points": (N, 3)}]
    lane_marking_quads: list = field(default_factory=list)  # [(4, 3) corners]
    checker: dict | None = None  # {"corners": (24, 4, 3), "rgb": (24, 3), "names": [...]}
    camera: CameraPose | None = None
    time_s: float = 0.0
    fps: float = 10.0
    ego_velocity_mps: tuple = (0.0, 0.0, 0.0)
    uniform_fill_cd_m2: float = 10.0
    max_depth: int = 4
    spectral: bool = False
    denoiser: str = "none"  # "oidn", "none" or "auto" (simgen.render.denoise)
    glossy_selection: bool = False  # BSDF-weighted emitter choice (simgen.render.glossy)
    meta: dict = field(default_factory=dict)

    def add_part(self, part: Part) -> Part:
        self.parts.append(part)
        return part

    def new_instance(self, cls: str, name: str, velocity=(0.0, 0.0, 0.0), parent=0) -> int:
        iid = len(self.instances) + 1
        if iid > 65535:
            raise OverflowError("more than 65535 instances do not fit 16-bit ids")
        self.instances[iid] = Instance(iid, cls, iid, name, tuple(float(v) for v in velocity),
                                       parent)
        return iid
