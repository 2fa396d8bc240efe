"""The render passes of the paper §2: refraction map, reflection map, main pass.

Each pass is the same small pipeline — transform -> clip -> rasterize -> interpolate -> shade —
over the scene's meshes, differing only in its matrices, clip plane and cull mode:

- **refraction map** (§2.1): the scene except the water, from the camera. As in the demo, the
  water plane also clips it (geometry above the water is removed) unless
  ``RenderSettings.clip_refraction`` is off.
- **reflection map** (§2.2): the scene except the water, mirrored about the world water plane
  (``linalg.reflection``), clipped by the water plane brought to homogeneous clip space with
  the inverse-transpose of W·V·P, culling flipped (the mirror reverses every winding). The
  clip keeps what lies below the plane *after* mirroring, i.e. what was above the water
  (paper Figure 3). ``clip_method="oblique"`` instead moves the near plane onto the water
  plane (Lengyel's oblique frustum, as three.js and Unity do).
- **main pass** (§2, last step): the scene, then the water surface, into the output target.

Shading uses the *unmirrored* world positions and normals even in the reflection pass: a
reflection shows the object as lit in the real world (the mirror moves where it lands on
screen, not how it is lit).

Skipping (``RenderSettings.skip``), none of which changes a pixel of the frame's ``final``
image: meshes whose bounding box lies wholly outside one frustum plane or the pass's clip plane
are not drawn (the rasterizer would reject every triangle anyway; their id ranges stay reserved
so the triangle-id buffers are bit-identical), and a map pass can be limited to a scissor
rectangle (the texels the water samples, computed by ``render``). The map *stages* then hold
the clear colour outside the scissor; ``skip=False`` (``softpond render --no-skip``) renders
them whole, and ``Frame.stats["skipped"]`` lists every skip and scissor that applied (the
entries of ``softpond.skips.SKIPS``, docs/stages.md "What softpond skips").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import linalg
from .fragments import SHADE_BLOCK, Fragments, attribute_table, fragments  # noqa: F401 - importable from here as before
from .raster import RasterStats, Visibility, draw, filled, pixels_by_range
from .scene.model import Mesh, Scene
from .shading import path as shading_path

CLEAR_COLOR = (1.0, 1.0, 1.0)  # the demo clears its render targets to 0x00ffffff
FLIPPED_CULL = {"none": "none", "cw": "ccw", "ccw": "cw"}


@dataclass
class PassResult:
    """A rendered pass: the visibility buffer, which id range belongs to which mesh, stats."""

    name: str
    vis: Visibility
    clip: dict[str, np.ndarray]  # mesh name -> (N, 4) float32 clip positions as drawn
    offsets: dict[str, int]  # mesh name -> id offset in vis.tri_id
    stats: RasterStats
    skipped: list[str] = field(default_factory=list)  # meshes culled as a whole
    color: np.ndarray | None = None  # (H, W, 3) float32, for the maps: as stored (map_format)
    ms: dict[str, float] = field(default_factory=dict)
    shaded_by: dict[str, str] = field(default_factory=dict)  # mesh name -> "compiled" or "numpy"
    counts: dict[str, int] = field(default_factory=dict)  # mesh name -> its triangles (ids off..off+count)

    def __post_init__(self):
        self._pixels = None  # mesh name -> its pixels, found on the first ``pixels`` call

    def pixels(self, mesh_name: str) -> np.ndarray:
        """The flat indices of the pixels a mesh covers, row-major (as ``raster.pixels_of``).

        The first call finds every mesh's in one pass over the buffer (their id ranges follow
        one another); the pass must be complete by then."""
        if self._pixels is None:
            names = sorted(self.offsets, key=lambda n: (self.offsets[n], self.counts[n]))
            bounds = [self.offsets[n] for n in names] + [self.offsets[names[-1]] + self.counts[names[-1]]] if names else [0]
            self._pixels = dict(zip(names, pixels_by_range(self.vis, bounds)))
        return self._pixels[mesh_name]


def water_plane_world(scene: Scene, offset: float = 0.0) -> np.ndarray:
    """The demo's local plane (0, -1, 0, 0) in world space: keeps y <= height (+ offset)."""
    world = linalg.translation(0.0, scene.water.height + offset, 0.0)
    return linalg.transform_plane((0.0, -1.0, 0.0, 0.0), world)


def camera_matrices(scene: Scene, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The camera's view and projection matrices for a target of ``size`` (its aspect ratio)."""
    cam = scene.camera
    view = linalg.look_at_lh(cam.eye, cam.target, cam.up)
    proj = linalg.perspective_fov_lh(cam.fov_y, size[0] / size[1], cam.near, cam.far, scene.render.depth)
    return view, proj


def in_view(scene: Scene, points, size=None) -> np.ndarray:
    """(N,) bool: which world points (N, 3) the camera of ``scene`` frames in a picture of
    ``size`` (W, H; the scene's ``[render] size`` when None), through ``camera_matrices``: in
    front of it, between the near and far planes and inside the picture's edges. What stands in
    front of a point is not considered. The pond map draws the ground and water it frames
    (docs/scenes.md); a mesh placed where it is False is out of the picture."""
    size = scene.render.size if size is None else size
    view, proj = camera_matrices(scene, size)
    x, y, z, w = linalg.transform_points(points, linalg.mul(view, proj)).T
    z_lo = -w if scene.render.depth == "gl" else 0.0
    return (w > 0.0) & (np.abs(x) <= w) & (np.abs(y) <= w) & (z >= z_lo) & (z <= w)


def camera_record(scene: Scene, size: tuple[int, int]) -> dict:
    """The camera a frame was drawn with, as plain data (``Frame.stats["camera"]``, a data set
    item's record): eye, target, up, ``fov_y`` (radians), near, far, and the view and projection
    matrices for a target of ``size`` (row vectors: a point's clip position is ``p · view ·
    projection``, the main pass's matrix), every number exact as a Python float."""
    cam = scene.camera
    view, proj = camera_matrices(scene, size)

    def plain(v):
        return np.asarray(v, dtype=np.float64).tolist()

    return {"eye": plain(cam.eye), "target": plain(cam.target), "up": plain(cam.up), "fov_y": float(cam.fov_y),
            "near": float(cam.near), "far": float(cam.far), "view": plain(view), "projection": plain(proj)}


def oblique_projection(proj: np.ndarray, plane_view: np.ndarray, depth: str) -> np.ndarray:
    """Lengyel's oblique near plane, in row-vector form: the near plane becomes ``plane_view``.

    The z column of the projection is replaced by a multiple of the view-space plane, scaled so
    that the far plane still passes through the frustum corner opposite the plane. The camera
    must be on the plane's negative side (the kept side faces away from it).
    """
    c = np.asarray(plane_view, dtype=np.float64)
    inv = linalg.inverse(proj)
    sx = 1.0 if c[0] > 0 else (-1.0 if c[0] < 0 else 0.0)
    sy = 1.0 if c[1] > 0 else (-1.0 if c[1] < 0 else 0.0)
    q = linalg.transform_points(np.array([[sx, sy, 1.0, 1.0]]), inv)[0]
    cq = float(((c[0] * q[0] + c[1] * q[1]) + c[2] * q[2]) + c[3] * q[3])
    out = proj.copy()
    if depth == "d3d":  # z_clip = C'·v keeps z >= 0 on the plane's positive side; z = w at q
        out[:, 2] = c * (1.0 / cq)
    else:  # gl: z_clip = 2 C'·v - w
        out[:, 2] = c * (2.0 / cq) - proj[:, 3]
    return out


@dataclass
class PassPlan:
    """How one pass is drawn: target size, world -> clip matrix, clip plane, meshes, culling.

    ``plan_passes`` makes the three plans of a frame; ``render`` draws them and
    ``softpond export`` writes them for GPU ports, so both read the same numbers.
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    clip_plane: np.ndarray | None  # in clip space; None: no user plane
    clip_method: str  # "user-plane", "oblique" (in the matrix) or "none"
    meshes: list[Mesh]
    flip_cull: bool  # the mirror reverses windings

    @property
    def culls(self) -> list[str]:
        return [FLIPPED_CULL[m.cull] if self.flip_cull else m.cull for m in self.meshes]

    def outside(self, depth: str) -> np.ndarray:
        """(M,) bool, read-only: the meshes whose boxes lie wholly outside the view or the clip
        plane (those ``rasterize_pass`` skips), tested once per plan: the frames of a kept
        plan (``framesetup``) share it."""
        found = self.__dict__.setdefault("_outside", {})
        if depth not in found:
            out = _boxes_outside(self.meshes, self.matrix, pass_planes(depth, self.clip_plane))
            out.flags.writeable = False
            found[depth] = out
        return found[depth]


def plan_passes(scene: Scene, size: tuple[int, int], map_size: tuple[int, int]) -> dict[str, PassPlan]:
    """The refraction, reflection and main pass plans of a frame (paper §2).

    The clip plane is the water plane (moved by ``clip_offset``) brought to the camera's clip
    space with the inverse-transpose of W·V·P (§2.2). With ``clip_method="oblique"`` it becomes
    the near plane of an oblique projection instead, which needs the camera on the plane's
    negative side, i.e. above the water; below it, the user plane is used.
    """
    try:
        return _plan_passes(scene, size, map_size)
    except linalg.SingularMatrix:
        cam = scene.camera
        raise ValueError(
            f"[camera] near = {cam.near!r}: too close for this camera (eye {list(cam.eye)!r}, far {cam.far!r}): "
            "the world -> clip matrix of the maps has no float64 inverse, so the water plane cannot "
            "be carried into clip space; raise near (docs/stability.md, \"Cameras\")") from None


def _plan_passes(scene: Scene, size: tuple[int, int], map_size: tuple[int, int]) -> dict[str, PassPlan]:
    rs = scene.render
    view, proj = camera_matrices(scene, size)
    _, map_proj = camera_matrices(scene, map_size)
    map_vp = linalg.mul(view, map_proj)
    scene_meshes = [m for m in scene.meshes if m.material != "water"]
    water_meshes = [m for m in scene.meshes if m.material == "water"]
    plane_w = water_plane_world(scene, rs.clip_offset)
    oblique = rs.clip_method == "oblique" and scene.camera.eye[1] > scene.water.height
    plans = {}
    for name, world, clipped in (("refraction", None, rs.clip_refraction),
                                 ("reflection", linalg.reflection(plane_w), rs.clip_reflection)):
        matrix = map_vp if world is None else linalg.mul(world, map_vp)
        clip_plane, method = None, "none"
        if clipped and oblique:
            p_obl = oblique_projection(map_proj, linalg.transform_plane(plane_w, view), rs.depth)
            matrix = linalg.chain(view, p_obl) if world is None else linalg.chain(world, view, p_obl)
            method = "oblique"
        elif clipped:
            clip_plane, method = linalg.transform_plane(plane_w, map_vp), "user-plane"
        flip = world is not None and rs.flip_reflection_cull  # the mirror reverses windings
        plans[name] = PassPlan(name, map_size, matrix, clip_plane, method, scene_meshes, flip)
    plans["main"] = PassPlan("main", size, linalg.mul(view, proj), None, "none", scene_meshes + water_meshes, False)
    return plans


def _box_corners(mesh: Mesh) -> np.ndarray:
    """(8, 3) float64: the corners of the mesh's bounds, x slowest, z fastest (kept as its bounds)."""
    def build():
        lo, hi = mesh.bounds
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    return mesh.frozen_cache("box_corners", build)


def _boxes_outside(meshes: list[Mesh], matrix, planes) -> np.ndarray:
    """(M,) bool: whether each mesh's bounding box, its 8 corners through ``matrix``, lies
    strictly outside one of ``planes``; every mesh and plane in one pass of array arithmetic,
    each corner's plane distance summed in the order of a dot product ``((x a + y b) + z c) + w d``."""
    if not meshes:
        return np.zeros(0, np.bool_)
    clip = linalg.transform_points(np.concatenate([_box_corners(m) for m in meshes]), matrix)
    terms = clip.reshape(len(meshes), 8, 1, 4) * np.asarray(planes, dtype=np.float64)  # (M, 8, P, 4)
    d = ((terms[..., 0] + terms[..., 1]) + terms[..., 2]) + terms[..., 3]
    a = np.abs(terms)
    scale = (a[..., 0] + a[..., 1]) + (a[..., 2] + a[..., 3])
    return np.any(np.all(d < -1e-5 * scale, axis=1), axis=1)  # a margin for float32 rounding of the vertices


def frustum_planes(depth: str) -> list[tuple[float, float, float, float]]:
    """The six view-frustum planes in clip space for a depth convention (used for culling)."""
    near = (0.0, 0.0, 1.0, 0.0) if depth == "d3d" else (0.0, 0.0, 1.0, 1.0)
    return [near, (0.0, 0.0, -1.0, 1.0), (1.0, 0.0, 0.0, 1.0), (-1.0, 0.0, 0.0, 1.0), (0.0, 1.0, 0.0, 1.0), (0.0, -1.0, 0.0, 1.0)]


def pass_planes(depth: str, clip_plane=None) -> list[tuple]:
    """The planes a pass culls meshes against: the frustum's, and its clip plane when it has one."""
    return frustum_planes(depth) + ([tuple(clip_plane)] if clip_plane is not None else [])


def rasterize_pass(
    name: str,
    meshes: list[Mesh],
    matrix: np.ndarray,
    size: tuple[int, int],
    *,
    depth: str,
    clip_plane=None,
    flip_cull: bool = False,
    scissor=None,
    skip: bool = True,
    outside=None,
) -> PassResult:
    """Draw ``meshes`` (world space) through ``matrix`` (world -> clip) into a fresh target;
    with ``skip``, not the meshes whose boxes lie wholly outside (``outside``: their flags when
    the caller has them, a plan's ``PassPlan.outside``; else tested here)."""
    t0 = time.perf_counter()
    vis = Visibility.empty(*size)
    result = PassResult(name=name, vis=vis, clip={}, offsets={}, stats=RasterStats())
    offset = 0
    if not skip:
        outside = np.zeros(len(meshes), np.bool_)
    elif outside is None:
        outside = _boxes_outside(meshes, matrix, pass_planes(depth, clip_plane))
    for mesh, out in zip(meshes, outside):
        result.offsets[mesh.name] = offset
        n_tris = mesh.indices.shape[0]
        result.counts[mesh.name] = n_tris
        if out:
            result.skipped.append(mesh.name)
        else:
            clip = linalg.transform_points_f32(mesh.positions, matrix)
            result.clip[mesh.name] = clip
            cull = FLIPPED_CULL[mesh.cull] if flip_cull else mesh.cull
            result.stats = result.stats + draw(
                vis, clip, mesh.indices, cull=cull, depth=depth, id_offset=offset, scissor=scissor,
                clip_planes=None if clip_plane is None else np.asarray(clip_plane, dtype=np.float64).reshape(1, 4),
            )
        offset += n_tris
    result.ms["raster"] = (time.perf_counter() - t0) * 1e3
    return result


def shade_pass(result: PassResult, meshes: list[Mesh], setup, exclude=("water",)) -> np.ndarray:
    """(H, W, 3) float32: every drawn mesh's pixels shaded with its material, the rest the
    clear colour (the water, excluded, is shaded by the water shader), each by
    ``shading.path.shade_material`` (a kernel, or the NumPy shader: the same bits; the NumPy
    shader also where the kernel meets a lookup coordinate that is not finite).
    ``setup``: the frame's ``framesetup.FrameSetup``: its scene, its records (``uniforms``) and
    each mesh's per-pixel path (``material_path``)."""
    t0 = time.perf_counter()
    h, w = result.vis.tri_id.shape
    scene = setup.scene
    color = filled((h * w, 3), CLEAR_COLOR, np.float32)
    for mesh in meshes:
        if mesh.material in exclude or mesh.name not in result.clip:
            continue
        pixels = result.pixels(mesh.name)
        result.shaded_by[mesh.name] = shading_path.shade_material(
            mesh, scene, result, pixels, color, setup.uniforms, via=setup.material_path(mesh))
    result.ms["shade"] = (time.perf_counter() - t0) * 1e3
    return color.reshape(h, w, 3)
