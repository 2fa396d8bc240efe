"""The scene data model: what a pond frame is made of.

A ``Scene`` is plain data: meshes in world space with named per-vertex attributes, the
textures their materials sample, the camera, the light, the water and how to render it.
``softpond.scene.default_scene()`` builds the embedded default (procedural, no files);
``softpond.scene.load_scene(path)`` overrides it from a TOML file.

Conventions (docs/conventions.md): left-handed world, y up, row vectors; colours are linear
RGB floats in [0, 1]; a triangle is front-facing when it is clockwise on screen (the paper's
D3D9 default, ``D3DCULL_CCW`` culls counter-clockwise).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Demo values (docs/reference.md, "The original demo").
DEMO_LIGHT_DIR = (0.0, -1.0, -3.0)
DEMO_WAVE_VELOCITY0 = (0.09, 0.06)
DEMO_WAVE_VELOCITY1 = (-0.05, 0.08)


@dataclass
class Mesh:
    """A triangle mesh in world space.

    positions: (N, 3) float32 world positions.
    indices: (M, 3) int32, clockwise when seen from the front side (D3D9).
    attributes: per-vertex float32 arrays (N, k) by name, e.g. ``normal`` (N,3), ``uv`` (N,2);
        the material's shader says which it reads.
    material: the name of the material shader (``terrain``, ``column``, ``sky``, ``water``).
    cull: ``"ccw"`` (cull counter-clockwise = back faces, the D3D9 default), ``"cw"`` or
        ``"none"`` (two-sided, e.g. the sky seen from inside).
    """

    name: str
    positions: np.ndarray
    indices: np.ndarray
    attributes: dict[str, np.ndarray]
    material: str
    cull: str = "ccw"

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned world bounds (lo, hi), float64."""
        p = self.positions.astype(np.float64)
        return p.min(axis=0), p.max(axis=0)


@dataclass
class Camera:
    """A perspective camera: eye, target and up in world space; vertical field of view in
    radians; near and far plane distances (the demo's lens: pi/4, 1, 15000)."""

    # The default view: from above the south-west shore across the pond (scene/default.py).
    eye: tuple[float, float, float] = (-46.0, 21.0, -52.0)
    target: tuple[float, float, float] = (8.0, 0.0, 10.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_y: float = float(np.pi / 4)  # radians (the demo: pi/4)
    near: float = 1.0
    far: float = 15000.0


@dataclass
class Light:
    """Directional light; ``direction`` is the way the light travels (the demo's dirW)."""

    direction: tuple[float, float, float] = DEMO_LIGHT_DIR
    ambient: tuple[float, float, float] = (0.8, 0.8, 0.8)
    diffuse: tuple[float, float, float] = (1.0, 1.0, 1.0)
    spec: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass
class Material:
    """The water's material: ambient, diffuse and specular colours and the Phong exponent."""

    ambient: tuple[float, float, float] = (0.4, 0.4, 0.4)
    diffuse: tuple[float, float, float] = (1.0, 1.0, 1.0)
    spec: tuple[float, float, float] = (0.6, 0.6, 0.6)
    spec_power: float = 200.0


@dataclass
class Water:
    """The water plane and its shader parameters (paper §2-§4; defaults from the demo)."""

    height: float = 2.0  # world y of the plane (the demo: translate(0, 2, 0))
    grid: tuple[int, int] = (128, 128)  # vertices along x and z
    spacing: float = 1.0
    tex_scale: float = 10.0  # the mesh uv covers this many wave-map repeats
    wave_velocity0: tuple[float, float] = DEMO_WAVE_VELOCITY0  # wave map offsets, uv per second
    wave_velocity1: tuple[float, float] = DEMO_WAVE_VELOCITY1
    refract_bias: float = 0.1
    refract_power: float = 2.0
    ripple_scale: tuple[float, float] = (0.06, 0.03)
    material: Material = field(default_factory=Material)
    profile: str = "paper"  # or "luna-demo": the original shader, quirk included
    # The paper's extensions (all off by default):
    impurity_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    murk: float = 0.0  # 0..1, how much the impurity colour replaces the refracted colour
    bias_map: Any = None  # Texture (grayscale) stretched over the water, or None
    bias_map_scale: float = 1.0  # bias = refract_bias + bias_map_scale * map
    depth_falloff: float = 0.0  # refraction weight *= 1 / (1 + depth_falloff * water depth)
    distance_falloff: float = 0.0  # refraction weight *= 1 / (1 + distance_falloff * distance)
    wave_map0: Any = None  # Texture of tangent-space normals encoded n*0.5+0.5
    wave_map1: Any = None


@dataclass
class RenderSettings:
    """How a frame is rendered: sizes, clipping, skipping, samplers, precision (see the fields)."""

    size: tuple[int, int] = (512, 512)  # output (width, height)
    map_size: tuple[int, int] | None = None  # refraction/reflection maps; None = output size
    clip_refraction: bool = True  # the demo clips geometry above the water in the refraction pass
    clip_reflection: bool = True  # off only to show what the clip is for (paper Figure 3b)
    clip_method: str = "user-plane"  # or "oblique" (Lengyel's oblique near plane)
    clip_offset: float = 0.0  # plane moved by this (world units) before clipping
    skip: bool = True  # skip work the frame does not need (must not change a pixel)
    map_filter: str = "bilinear"  # sampler of the reflection/refraction maps
    wave_filter: str = "trilinear"  # sampler of the wave normal maps
    lod_bias: float = 0.0  # D3D MipLODBias of the wave maps' and material textures' lookups
    depth: str = "d3d"  # clip-space z convention
    derivatives: str = "quad"  # texture-LOD derivatives: "quad" (2x2, as GPUs) or "analytic"
    map_format: str = "unorm8"  # reflection/refraction maps stored as 8 bit (as GPUs) or "float32"
    supersample: int = 1  # samples per axis of the main pass (1 to 4), box-filtered down
    precision: str = "float32"  # water shader arithmetic: "float32" (as a GPU) or "float64"


@dataclass
class Scene:
    """Everything a frame is made of: meshes, textures, camera, light, water and settings."""

    meshes: list[Mesh]
    textures: dict[str, Any]
    camera: Camera = field(default_factory=Camera)
    light: Light = field(default_factory=Light)
    water: Water = field(default_factory=Water)
    render: RenderSettings = field(default_factory=RenderSettings)
    sky: dict[str, Any] = field(default_factory=dict)  # sky shader parameters
    terrain_height: Any = None  # (H, W) float32 height field of the terrain, world extent below
    terrain_extent: tuple[float, float, float, float] = (-128.0, -128.0, 128.0, 128.0)  # x0,z0,x1,z1
