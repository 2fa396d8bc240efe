"""The embedded default scene: the demo's pond, fully procedural (no files needed).

Meshes, in draw order: ``terrain`` (basin, shores, hills), ``columns`` (standing in the water,
paper Figure 3), ``sky`` (dome), ``water`` (the demo's 128 x 128 grid at y = 2, drawn last as in
the paper's pass structure). Water, light and render settings are the demo's (the dataclass
defaults of ``model``; docs/reference.md, "The original demo"); the wave normal maps of §2.3
and the material textures are generated. The generators are pure and cached, so repeated calls are cheap; the cached arrays
are read-only and shared between scenes (each scene gets its own Mesh objects).

Default camera: from above the south-west shore, across the pond towards the north-east
hills, so the columns and the hills are mirrored in open water in front of the viewer.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np

from ..texture import Texture
from .materialmaps import SKY_DEFAULTS, material_textures
from .mesh import sky_dome, water_mesh
from .model import Camera, Light, Mesh, RenderSettings, Scene, Water
from .objects import columns_mesh
from .terrain import TERRAIN_EXTENT, procedural_heights, terrain_mesh
from .wavemaps import wave_maps

DEFAULT_CAMERA = Camera()  # the model's defaults are the default view
SKY_RADIUS = 5000.0  # well inside far = 15000, far enough that parallax is negligible


def _frozen(mesh: Mesh) -> Mesh:
    for a in (mesh.positions, mesh.indices, *mesh.attributes.values()):
        a.flags.writeable = False
    return mesh


@lru_cache(maxsize=8)
def _landscape(heights_key: bytes | None, shape: tuple[int, int], extent, columns: bool, terrain: bool = True,
               sky: bool = True) -> tuple[tuple[Mesh, ...], tuple[Mesh, ...]]:
    """(the meshes drawn before a scene's own meshes: terrain, columns; after them: the sky)."""
    heights = procedural_heights() if heights_key is None else np.frombuffer(heights_key, np.float32).reshape(shape)
    meshes = [terrain_mesh(heights, extent)] if terrain else []
    cols = columns_mesh(heights, extent) if columns and terrain else None
    if cols is not None:
        meshes.append(cols)
    return tuple(_frozen(m) for m in meshes), ((_frozen(sky_dome(SKY_RADIUS)),) if sky else ())


@lru_cache(maxsize=8)
def _water_grid(grid: tuple, spacing_bits: str, height_bits: str) -> Mesh:
    """The water grid of ``water_mesh`` (read-only), by the grid and the exact bits of the
    spacing and height: the default scenes of one water share its arrays, so the frame setup
    finds their setup again (``framesetup.scene_key``)."""
    return _frozen(water_mesh(Water(grid=grid, spacing=float.fromhex(spacing_bits), height=float.fromhex(height_bits))))


def _as_textures(textures: dict) -> dict:
    """Replacement material textures: a ``Texture``, or an image array, (H, W) gray or (H, W, 3|4)
    colour, float in [0, 1] or uint8 (mipmapped like the file textures); TypeError otherwise."""
    out = {}
    for name, t in textures.items():
        if isinstance(t, Texture):
            out[name] = t
            continue
        a = np.asarray(t) if isinstance(t, np.ndarray) else None
        ok = a is not None and a.ndim in (2, 3) and (a.ndim == 2 or a.shape[2] in (1, 3, 4)) and min(a.shape[:2]) >= 1
        if not ok or a.dtype.kind not in "fu":
            raise TypeError(f"textures[{name!r}]: expected a softpond.texture.Texture or an image array "
                            f"(H, W) or (H, W, 3|4), float in [0, 1] or uint8, got {type(t).__name__}"
                            + (f" {a.shape} {a.dtype}" if a is not None else ""))
        f = a.astype(np.float32) / np.float32(255.0) if a.dtype == np.uint8 else a.astype(np.float32)
        if not np.isfinite(f).all() or f.min() < 0.0 or f.max() > 1.0:
            raise ValueError(f"textures[{name!r}]: values must be finite and in [0, 1]")
        f = f[..., None] if f.ndim == 2 else f
        f = np.repeat(f, 3, axis=-1) if f.shape[2] == 1 else f[..., :3]
        out[name] = Texture(np.ascontiguousarray(f), mipmaps=True, name=name)
    return out


def default_scene(
    *,
    camera: Camera | None = None,
    light: Light | None = None,
    water: Water | None = None,
    render: RenderSettings | None = None,
    sky: dict | None = None,
    terrain_heights: np.ndarray | None = None,
    terrain_extent: tuple[float, float, float, float] = TERRAIN_EXTENT,
    textures: dict | None = None,
    columns: bool = True,
    terrain: bool = True,
    draw_sky: bool = True,
    meshes: tuple[Mesh, ...] | list[Mesh] = (),
) -> Scene:
    """The default pond, with any part replaced.

    ``camera``/``light``/``water``/``render``: replace the defaults (a water without wave maps
    gets the generated ones); ``sky``: overrides of ``materialmaps.SKY_DEFAULTS``, key by key (the keys of a scene file's
    ``[sky]``, ``materialmaps.SKY_KEYS``; docs/scenes.md);
    ``terrain_heights``: an (H, W) height field (``heights[j, i]``, i along +x, j along +z)
    spanning ``terrain_extent`` instead of the procedural one; ``textures``: replacements for
    the material textures by name (and the textures of ``meshes``); ``columns``: whether the
    columns stand in the pond; ``terrain``: whether the terrain is drawn (without it, no columns,
    and ``Scene.terrain_height`` is None); ``draw_sky``: whether the sky dome is; ``meshes``: the
    scene's own meshes (scene files' ``[[mesh]]``), drawn after the terrain and columns, before
    the sky; a mesh of material ``water`` among them replaces the water grid.
    """
    if terrain_heights is None:
        key, shape = None, (0, 0)
        heights = procedural_heights()
    else:
        heights = np.ascontiguousarray(terrain_heights, dtype=np.float32)
        key, shape = heights.tobytes(), heights.shape
    before, after = _landscape(key, shape, tuple(float(v) for v in terrain_extent), bool(columns), bool(terrain),
                               bool(draw_sky))
    water = Water() if water is None else water
    if water.wave_map0 is None or water.wave_map1 is None:
        w0, w1 = wave_maps()
        water = replace(water, wave_map0=water.wave_map0 if water.wave_map0 is not None else w0,
                        wave_map1=water.wave_map1 if water.wave_map1 is not None else w1)
    own = [m for m in meshes if m.material != "water"]
    surface = [_frozen(m) for m in meshes if m.material == "water"]
    if not surface and type(water.spacing) is float and type(water.height) is float:
        grid = _water_grid(tuple(water.grid), water.spacing.hex(), water.height.hex())
        surface = [replace(grid, attributes=dict(grid.attributes))]
    surface = surface or [_frozen(water_mesh(water))]
    return Scene(
        meshes=[*(replace(m, attributes=dict(m.attributes)) for m in before), *own,
                *(replace(m, attributes=dict(m.attributes)) for m in after), *surface],
        textures={**material_textures(), **_as_textures(textures or {})},
        camera=replace(DEFAULT_CAMERA) if camera is None else camera,
        light=Light() if light is None else light,
        water=water,
        render=RenderSettings() if render is None else render,
        sky={**SKY_DEFAULTS, **(sky or {})},
        terrain_height=heights if terrain else None,
        terrain_extent=tuple(float(v) for v in terrain_extent),
    )


def waterline(heights: np.ndarray, extent, height: float) -> np.ndarray:
    """(N, 2) float64 x, z where the terrain crosses the water plane: on every edge of the height
    field's grid whose ends lie on either side of ``height``, linearly between them (the shore)."""
    nz, nx = heights.shape
    x0, z0, x1, z1 = extent
    h = heights.astype(np.float64) - height
    xs = x0 + np.arange(nx, dtype=np.float64) / (nx - 1) * (x1 - x0)
    zs = z0 + np.arange(nz, dtype=np.float64) / (nz - 1) * (z1 - z0)
    out = []
    for a, b, axis in ((h[:, :-1], h[:, 1:], 1), (h[:-1], h[1:], 0)):
        j, i = np.nonzero((a < 0.0) != (b < 0.0))
        s = a[j, i] / (a[j, i] - b[j, i])
        if axis == 1:
            out.append(np.stack([xs[i] + s * (xs[i + 1] - xs[i]), zs[j]], axis=1))
        else:
            out.append(np.stack([xs[i], zs[j] + s * (zs[j + 1] - zs[j])], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2))


def pond_layout(scene: Scene | None = None) -> dict:
    """Where things are in a pond scene (the default one when None), top-down, in world units:
    the terrain's and the water grid's extents (x0, z0, x1, z1), the water height, the shore
    (``waterline``) and its distances from the origin, the columns (x, z, base and top radius,
    top y, water depth at the centre), the camera's eye and target and its fields of view in
    degrees (``fov_deg``: horizontal and vertical, for the scene's render size). docs/scenes.md
    ("Units and the map of the default pond") and its map figure are made from this."""
    from .objects import COLUMNS
    from .terrain import height_at

    scene = default_scene() if scene is None else scene
    w = scene.water
    nx, nz = w.grid
    half_x, half_z = 0.5 * (nx - 1) * w.spacing, 0.5 * (nz - 1) * w.spacing
    layout = {"terrain_extent": scene.terrain_extent, "water_height": float(w.height),
              "water_grid": (-half_x, -half_z, half_x, half_z), "camera": scene.camera, "columns": [], "shore": None}
    width, height = scene.render.size
    fov_x = 2.0 * np.arctan(np.tan(0.5 * scene.camera.fov_y) * width / height)
    layout["fov_deg"] = (float(np.degrees(fov_x)), float(np.degrees(scene.camera.fov_y)))
    if scene.terrain_height is not None:
        shore = waterline(scene.terrain_height, scene.terrain_extent, w.height)
        r = np.sqrt(shore[:, 0] * shore[:, 0] + shore[:, 1] * shore[:, 1])
        layout["shore"] = {"points": shore, "radius": (float(r.min()), float(r.max())) if len(r) else None}
        drawn = {m.name for m in scene.meshes}
        if "columns" in drawn:
            for x, z, r0, r1, top in COLUMNS:
                depth = float(w.height - height_at(scene.terrain_height, scene.terrain_extent, x, z))
                layout["columns"].append({"x": x, "z": z, "base_radius": r0, "top_radius": r1, "top_y": top,
                                          "water_depth": depth})
    return layout
