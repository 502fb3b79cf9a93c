"""Inert records that the scene index produces and renderers consume.

Plain numpy arrays and numbers only; no pxr past this point. World space is
Z-up, world units (metres in the sample). Matrices are 4x4 float64 in the
column-vector convention: p_world = M @ [p_local, 1].
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class TreeGrids:
    """A volume-tree prototype: density and colour on one grid, plus shading."""

    prim: str
    density: np.ndarray          # (nx, ny, nz) float32, dimensionless
    color: np.ndarray            # (nx, ny, nz, 3) float32 albedo in [0, 1]
    origin: tuple[float, float, float]   # local space, world units
    spacing: tuple[float, float, float]
    gamma: float                 # extinction per unit density per world unit
    shading: str
    anisotropy: float
    source: tuple[str, ...]      # the field files read
    root: str = ""               # prototype root prim (the asset's prim), "" for loose volumes
    asset: str = ""              # asset name (assetInfo), names its bake files
    bake: dict | None = None     # SylvaBakeCacheAPI on the prototype root: atlas, shadow, contentHash
    frame: np.ndarray | None = None   # 4x4 grid frame -> the Volume's space (a rotated OpenVDB grid);
    #                                   origin and spacing are in the frame, instances carry it

    @property
    def local_box(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.asarray(self.origin, np.float64)
        return lo, lo + (np.asarray(self.density.shape) - 1) * np.asarray(self.spacing, np.float64)

    @property
    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        lo, hi = self.local_box
        return 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))


@dataclass(frozen=True)
class Camera:
    path: str
    to_world: np.ndarray          # 4x4 camera-to-world (camera looks down -Z, +Y up)
    focal_length: float           # same unit as the apertures (mm by convention)
    h_aperture: float             # after conforming to the image aspect
    v_aperture: float
    h_offset: float
    v_offset: float
    near: float
    far: float
    width: int
    height: int
    orthographic: bool = False    # then apertures are the window size in world units

    @property
    def position(self) -> np.ndarray:
        return self.to_world[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        f = -self.to_world[:3, 2]
        return f / np.linalg.norm(f)


@dataclass(frozen=True)
class Sun:
    direction: np.ndarray         # unit vector towards the sun, world space
    irradiance: np.ndarray        # rgb irradiance on a plane facing the sun (UsdLux units)
    paths: tuple = ()             # the DistantLights it is (coincident ones sum into one)


@dataclass(frozen=True)
class Dome:
    """A DomeLight's texture: radiance in every direction (UsdLux units)."""
    texture: np.ndarray           # (H, W, 3) float32 lat-long radiance (emission applied), kernels/dome.py
    frame: np.ndarray             # (3, 3) world direction -> the map's frame (+Y its pole)
    key: str                      # sha256 of the file's pixels, the emission and the frame


@dataclass(frozen=True)
class Mesh:
    path: str
    triangles: np.ndarray         # (n, 3, 3) world-space vertices
    color: np.ndarray             # rgb albedo (display colour)


@dataclass(frozen=True)
class Instances:
    """Every volume-tree instance: which prototype, and where."""

    prototype: np.ndarray         # (n,) int32 index into Scene.prototypes
    to_world: np.ndarray          # (n, 4, 4) prototype-local to world
    paths: tuple[str, ...]        # an id per instance, e.g. /World/Forest[17]

    def __len__(self) -> int:
        return len(self.prototype)


@dataclass(frozen=True)
class Quad:
    """An emitted billboard or shadow card: a textured parallelogram in world space.

    Points are centre + s * right + t * up for s, t in [-1, 1]; texture (u, v)
    runs from uv_rect[0:2] at (-1, +1) (top left) to uv_rect[2:4] at (+1, -1).
    """

    instance: int
    centre: np.ndarray            # world
    right: np.ndarray             # half-extent vector, world units
    up: np.ndarray
    normal: np.ndarray            # unit: towards the camera (billboard) or the sun (card)
    uv_rect: np.ndarray           # (u0, v0, u1, v1) in the texture
    texture: str                  # EXR file
    depth_scale: float = 1.0      # world units per texture depth unit


@dataclass(frozen=True)
class RenderProduct:
    name: str                     # output pattern (may hold #### or $F4)
    vars: tuple[str, ...]         # source names: color, alpha, depth
    path: str = ""                # the RenderProduct prim


@dataclass(frozen=True)
class Scene:
    time: float
    camera: Camera
    sun: Sun
    sky: np.ndarray               # rgb radiance of the sky dome (background, ambient); textured: its mean
    meshes: tuple[Mesh, ...]
    prototypes: tuple             # TreeGrids, shared between instances
    instances: Instances
    products: tuple[RenderProduct, ...] = ()
    settings_path: str = ""
    forest: dict = field(default_factory=dict)    # SylvaForestAPI settings, by short name
    meters_per_unit: float = 1.0
    billboards: tuple = ()        # Quad per visible instance, from the emitted frame layer (or the emit in memory)
    shadow_cards: tuple = ()      # Quad per instance
    textures: dict = field(default_factory=dict)   # texture name -> (H, W, C) float32 held in memory (else a file)
    bakes: dict = field(default_factory=dict)      # asset -> viewtex.BakedTree, for the blend impostor mode
    dome: Dome | None = None      # a textured dome (sky is then its mean over the sphere)
    notes: tuple = ()             # legal but odd inputs and the fallback taken (stderr and the EXR header)
    other_suns: tuple = ()        # Sun per other DistantLight direction, brightest first (sun: the key)
    local_lights: tuple = ()      # local_lights.LocalLight per Sphere/Rect/Disk/CylinderLight
    # the impostors' light passes (plugins/impostor/shot.Shot): per other sun, in other_suns' order, this
    # scene lit by it alone (no dome), with the bakes it baked and cards facing it; their
    # frames add to this one's
    sun_passes: tuple = ()

    @property
    def has_dome(self) -> bool:
        """Whether there is dome light (a textured dome's sky is its map's mean)."""
        return bool(np.any(np.asarray(self.sky) > 0))
