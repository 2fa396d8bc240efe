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

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..raster import DERIVATIVES
from . import checks

# Demo values (docs/reference.md, "The original demo").
DEMO_LIGHT_DIR = (0.0, -1.0, -3.0)
DEMO_WAVE_VELOCITY0 = (0.09, 0.06)
DEMO_WAVE_VELOCITY1 = (-0.05, 0.08)
# The materials that sample a mesh's own texture (``Mesh.texture``, its base colour): ``textured``
# lights it as the columns are, ``unlit`` shows it as it is (shading.materials).
OWN_TEXTURE_MATERIALS = ("textured", "unlit")


@dataclass
class Mesh:
    """A triangle mesh in world space.

    positions: (N, 3) float32 world positions.
    indices: (M, 3) int32, clockwise when seen from the front side (D3D9).
    attributes: per-vertex float32 arrays (N, k) by name, e.g. ``normal`` (N,3), ``uv`` (N,2);
        the material's shader says which it reads.
    material: the name of the material shader (``terrain``, ``column``, ``textured``, ``unlit``,
        ``sky``, ``water``).
    cull: ``"ccw"`` (cull counter-clockwise = back faces, the D3D9 default), ``"cw"`` or
        ``"none"`` (two-sided, e.g. the sky seen from inside).
    texture: the name in ``Scene.textures`` of the texture a ``textured`` or ``unlit`` mesh
        samples (its base colour, ``OWN_TEXTURE_MATERIALS``); None for the other materials,
        whose textures are fixed.
    """

    name: str
    positions: np.ndarray
    indices: np.ndarray
    attributes: dict[str, np.ndarray]
    material: str
    cull: str = "ccw"
    texture: str | None = None

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned world bounds (lo, hi), float64."""
        def build():
            p = self.positions.astype(np.float64)
            return p.min(axis=0), p.max(axis=0)

        return self.frozen_cache("bounds", build)

    def frozen_cache(self, key: str, build):
        """``build()``'s result, kept while the mesh's arrays are the same read-only ones.

        A frozen mesh cannot change under its cache: a new array, or a writeable one, builds
        anew. For what passes derive per mesh every frame (bounds, attribute tables)."""
        arrays = (self.positions, self.indices, *self.attributes.values())
        if not all(_frozen(a) for a in arrays):
            return build()
        cache = self.__dict__.setdefault("_frozen_cache", {})
        hit = cache.get(key)  # (names, arrays, value): the arrays held, so compared by identity
        if (hit is None or hit[0] != tuple(self.attributes) or len(hit[1]) != len(arrays)
                or not all(a is b for a, b in zip(hit[1], arrays))):
            hit = cache[key] = (tuple(self.attributes), arrays, build())
        return hit[2]


def _frozen(a) -> bool:
    """An array nothing can write: read-only, and so is every array it is a view of (a read-only
    view of a writeable array still changes with it)."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return True


def setting(default, check, doc: str, *, file=True, factory=None):
    """A settings field: its default, the check every value is held to (``scene.checks``), and
    what it means. ``file``: how a scene file gives it: True (the same check), False (Python
    only), or another check (a bias map is a path in a file, a ``Texture`` in Python)."""
    meta = {"check": check, "doc": doc, "file": file}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def _texture(optional=False):
    from ..texture import Texture  # the texture package imports nothing of the scene's

    return checks.instance(Texture, "a softpond.texture.Texture", optional)


@dataclass
class Camera:
    """A perspective camera (the demo's lens: pi/4, 1, 15000)."""

    # The default view: from above the south-west shore across the pond (scene/default.py).
    eye: tuple[float, float, float] = setting((-46.0, 21.0, -52.0), checks.vector(3), "eye position, world space")
    target: tuple[float, float, float] = setting((8.0, 0.0, 10.0), checks.vector(3), "the point looked at")
    up: tuple[float, float, float] = setting((0.0, 1.0, 0.0), checks.vector(3, nonzero=True),
                                             "up direction, not parallel to target - eye")
    fov_y: float = setting(float(np.pi / 4), checks.number(checks.MIN_FOV_Y, np.pi, hi_open=True),
                           "vertical field of view in radians (scene files: fov_y_deg, in degrees)", file=False)
    near: float = setting(1.0, checks.positive, "near plane distance (far / near at most 1e10)")
    far: float = setting(15000.0, checks.positive, "far plane distance, > near")


@dataclass
class Light:
    """Directional light; ``direction`` is the way the light travels (the demo's dirW)."""

    direction: tuple[float, float, float] = setting(DEMO_LIGHT_DIR, checks.vector(3, nonzero=True),
                                                    "the way the light travels")
    ambient: tuple[float, float, float] = setting((0.8, 0.8, 0.8), checks.color, "ambient colour")
    diffuse: tuple[float, float, float] = setting((1.0, 1.0, 1.0), checks.color, "diffuse colour")
    spec: tuple[float, float, float] = setting((1.0, 1.0, 1.0), checks.color, "specular colour")


@dataclass
class Material:
    """The water's material: ambient, diffuse and specular colours and the Phong exponent."""

    ambient: tuple[float, float, float] = setting((0.4, 0.4, 0.4), checks.color, "ambient reflectance")
    diffuse: tuple[float, float, float] = setting((1.0, 1.0, 1.0), checks.color, "diffuse reflectance")
    spec: tuple[float, float, float] = setting((0.6, 0.6, 0.6), checks.color, "specular reflectance")
    spec_power: float = setting(200.0, checks.non_negative, "Phong exponent of the specular term")


@checks.described("a softpond.scene.Material or a dict of its fields")
def _material(v):
    """A ``Material``, or a dict of its fields, each held to its own check."""
    if isinstance(v, Material):
        v = {f.name: getattr(v, f.name) for f in fields(Material)}
    if not isinstance(v, dict):
        raise checks.WrongKind(_material.desc)
    own = {f.name: f.metadata["check"] for f in fields(Material)}
    unknown = [k for k in v if k not in own]
    if unknown:
        raise checks.Bad(f"a Material's fields ({', '.join(own)}), not {checks.show_value(unknown[0])}")
    return Material(**{k: own[k](x) for k, x in v.items()})


@dataclass
class Water:
    """The water plane and its shader parameters (paper §2-§4; defaults from the demo)."""

    height: float = setting(2.0, checks.finite, "world y of the plane (the demo: translate(0, 2, 0))")
    grid: tuple[int, int] = setting((128, 128), checks.int_pair(2, checks.MAX_WATER_GRID),
                                    "vertices of the water grid along x and z")
    spacing: float = setting(1.0, checks.positive, "distance between the grid's vertices")
    tex_scale: float = setting(10.0, checks.positive, "the mesh uv covers this many wave-map repeats")
    wave_velocity0: tuple[float, float] = setting(DEMO_WAVE_VELOCITY0, checks.vector(2),
                                                  "wave map offset 0, uv per second (paper §3)")
    wave_velocity1: tuple[float, float] = setting(DEMO_WAVE_VELOCITY1, checks.vector(2),
                                                  "wave map offset 1, uv per second")
    refract_bias: float = setting(0.1, checks.finite, "refract bias of the Fresnel weight (paper §4)")
    refract_power: float = setting(2.0, checks.non_negative, "refract power of the Fresnel weight (paper §4)")
    ripple_scale: tuple[float, float] = setting((0.06, 0.03), checks.vector(2, checks.unit),
                                                "ripple scale: the perturbation per normal component (paper §3)")
    material: Material = setting(None, _material, "the water's material ([water.material] in a file)",
                                 factory=Material)
    profile: str = setting("paper", checks.choice("paper", "luna-demo"),
                           "the paper's shader, or the original demo's final colour (quirk included)")
    # The paper's extensions (all off by default):
    impurity_color: tuple[float, float, float] = setting((0.0, 0.0, 0.0), checks.vector(3, checks.unit),
                                                         "colour of the impurities (paper §2.3)")
    murk: float = setting(0.0, checks.unit, "how much the impurity colour replaces the refracted colour")
    bias_map: Any = setting(None, _texture(optional=True), "a grayscale map stretched over the water: "
                            "bias = refract_bias + bias_map_scale * map (a file: a PNG path)", file=checks.path)
    bias_map_scale: float = setting(1.0, checks.finite, "scale of the bias map")
    depth_falloff: float = setting(0.0, checks.non_negative,
                                   "refraction weight *= 1 / (1 + depth_falloff * water depth)")
    distance_falloff: float = setting(0.0, checks.non_negative,
                                      "refraction weight *= 1 / (1 + distance_falloff * distance)")
    wave_map0: Any = setting(None, _texture(), "the first wave normal map: tangent-space normals encoded "
                             "n * 0.5 + 0.5 (x along u, y along v, z up; a file: an 8-bit RGB(A) image in a format "
                             "pillow reads, PNG, JPEG, BMP, TGA, TIFF, ...); none: the generated one", file=checks.path)
    wave_map1: Any = setting(None, _texture(), "the second wave map, as wave_map0", file=checks.path)


@dataclass
class RenderSettings:
    """How a frame is rendered: sizes, clipping, skipping, samplers, precision (see the fields)."""

    size: tuple[int, int] = setting((512, 512), checks.size, "output (width, height)")
    map_size: tuple[int, int] | None = setting(None, checks.optional(checks.size),
                                               "refraction/reflection maps (width, height); none: the output's")
    clip_refraction: bool = setting(True, checks.boolean,
                                    "clip the refraction pass at the water plane (the demo does)")
    clip_reflection: bool = setting(True, checks.boolean,
                                    "clip the reflection pass (off only to show what it is for, Figure 3b)")
    flip_reflection_cull: bool = setting(True, checks.boolean,
                                         "flip culling in the reflection pass, as the mirror reverses every "
                                         "winding (off only to show what the flip is for)")
    clip_method: str = setting("user-plane", checks.choice("user-plane", "oblique"),
                               "the paper's user clip plane, or Lengyel's oblique near plane")
    clip_offset: float = setting(0.0, checks.finite, "the clip plane moved by this (world units)")
    skip: bool = setting(True, checks.boolean, "skip work the frame does not need (never changes final)")
    map_filter: str = setting("bilinear", checks.choice("nearest", "bilinear", "trilinear"),
                              "sampler of the reflection/refraction maps")
    wave_filter: str = setting("trilinear", checks.choice("nearest", "bilinear", "trilinear"),
                               "sampler of the wave normal maps")
    lod_bias: float = setting(0.0, checks.number(-16.0, 16.0),
                              "D3D MipLODBias of the wave maps' and material textures' lookups")
    wave_address: Any = setting("wrap", checks.address_mode(("wrap", "clamp", "mirror", "border")),
                                "address mode of the wave normal maps (the demo's: wrap)")
    wave_border_color: tuple[float, float, float, float] = setting(
        (0.0, 0.0, 0.0, 0.0), checks.vector(4, checks.unit),
        "the wave maps' border colour (RGBA texel values, 0.5 + 0.5 n) where wave_address is border")
    depth: str = setting("d3d", checks.choice("d3d", "gl"), "clip-space z convention (0..w or -w..w)")
    derivatives: str = setting("quad", checks.choice(*DERIVATIVES),
                               "texture-LOD derivatives: 2x2 quads as GPUs take them, or exact")
    map_format: str = setting("unorm8", checks.choice("unorm8", "float32"),
                              "how the maps are stored: 8 bits per channel as GPUs, or float32")
    supersample: int = setting(1, checks.choice(1, 2, 3, 4), "samples per axis of the main pass, box-filtered down")
    precision: str = setting("float32", checks.choice("float32", "float64"),
                             "water shader arithmetic: float32 as a GPU, or float64")
    shading: str = setting("compiled", checks.choice("compiled", "numpy"),
                           "per-pixel path: one compiled loop per material (softpond.shading's kernels), or the "
                           "NumPy reference shaders; the same bits")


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
    camera_path: Any = None  # a scene.camera_path.CameraPath: render(scene, t) puts the camera on it at t
    # texture name -> (filter, address) of a textured mesh's texture ([[mesh]] filter, address;
    # scene.samplers.texture_sampler); a texture not here samples trilinear and wrapped
    texture_samplers: dict[str, tuple] = field(default_factory=dict)
