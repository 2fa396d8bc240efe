"""Mesh builders for the pond scene: height-field grids, the water grid, columns, the sky dome.

Winding: front faces are clockwise seen from the front (D3D9's default, the paper culls
``D3DCULL_CCW``). In this left-handed, y-up world a face's outward normal is
``cross(p1 - p0, p2 - p0)``; for a grid seen from above (x right, z up the screen) that means
(x0,z0) -> (x0,z1) -> (x1,z1). Grid uv follow the texture convention (0,0) top-left, v down:
u grows with x, v grows towards -z, as in Luna's ``GenTriGrid`` that the demo's water uses.

Height grids are indexed ``heights[j, i]`` with i along +x and j along +z.
All outputs are float32 (positions, attributes) and int32 (indices); the arithmetic is done in
float64 in a fixed order so the bits are machine independent.
"""

from __future__ import annotations

import numpy as np

from .. import detmath
from .model import Mesh, Water


def _normalize_rows(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    return v / np.where(n > 0.0, n, 1.0)[:, None]


def face_normals(positions: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """(M, 3) float64 un-normalized face normals cross(p1 - p0, p2 - p0) (outward for front faces)."""
    p = positions.astype(np.float64)
    a = p[indices[:, 1]] - p[indices[:, 0]]
    b = p[indices[:, 2]] - p[indices[:, 0]]
    x = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    y = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    z = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return np.stack([x, y, z], axis=1)


def inward_share(positions: np.ndarray, indices: np.ndarray) -> float | None:
    """How much of a closed mesh's surface faces inward, in [0, 1]; None when the mesh is not
    closed (an edge of its triangles, with vertices welded by position, not shared by exactly
    two), where inside and outside mean nothing. By the divergence theorem, a closed surface
    whose faces all face out (``face_normals``) encloses a positive signed volume
    ``sum(p0 . n) / 6``; the share is the inward-facing part of ``sum(|p0 . n|)`` about the
    centroid, 1 for a mesh turned inside out. It decides a warning only, never a pixel."""
    if len(indices) == 0:
        return None
    p = positions.astype(np.float64)
    _, weld = np.unique(p, axis=0, return_inverse=True)
    tri = weld.reshape(-1)[indices]
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if not np.all(counts == 2):
        return None
    c = p.mean(axis=0)
    n = face_normals(p - c, indices)
    v = np.sum((p[indices[:, 0]] - c) * n, axis=1)  # 6 x the signed volume of each face's cone
    total = np.sum(np.abs(v))
    return float(np.sum(-v[v < 0.0]) / total) if total > 0.0 else None


def normals_against_share(positions: np.ndarray, indices: np.ndarray, normals: np.ndarray) -> float | None:
    """How much of a mesh's surface, by area, has vertex normals that point against its faces'
    fronts (the sum of a triangle's three corner normals against ``face_normals``), in [0, 1];
    None for a mesh of no area. A file whose winding is right but whose normals point in is lit
    from behind. It decides a warning only, never a pixel."""
    if len(indices) == 0:
        return None
    fn = face_normals(positions, indices)
    area = np.sqrt(np.sum(fn * fn, axis=1))
    corners = normals.astype(np.float64)[indices].sum(axis=1)
    against = np.sum(fn * corners, axis=1) < 0.0
    total = np.sum(area)
    return float(np.sum(area[against]) / total) if total > 0.0 else None


def vertex_normals(positions: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """(N, 3) float32 unit vertex normals: area-weighted face normals summed in index order."""
    fn = face_normals(positions, indices)
    acc = np.zeros((len(positions), 3), dtype=np.float64)
    for k in range(3):
        np.add.at(acc, indices[:, k], fn)  # unbuffered, sequential: a fixed summation order
    return _normalize_rows(acc).astype(np.float32)


def grid_indices(nx: int, nz: int) -> np.ndarray:
    """(2 (nx-1)(nz-1), 3) int32 triangles of an nx x nz vertex grid (vertex j*nx + i), clockwise from +y."""
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(nz - 1))
    a = (j * nx + i).ravel()
    b, c, d = a + nx, a + nx + 1, a + 1  # (i,j+1), (i+1,j+1), (i+1,j)
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3).astype(np.int32)


def height_normals(heights: np.ndarray, dx: float, dz: float) -> np.ndarray:
    """(nz, nx, 3) float64 unit normals (-dh/dx, 1, -dh/dz) by central differences (one-sided at borders)."""
    h = np.asarray(heights, dtype=np.float64)
    hx = np.empty_like(h)
    hz = np.empty_like(h)
    hx[:, 1:-1] = (h[:, 2:] - h[:, :-2]) / (2.0 * dx)
    hx[:, 0] = (h[:, 1] - h[:, 0]) / dx
    hx[:, -1] = (h[:, -1] - h[:, -2]) / dx
    hz[1:-1] = (h[2:] - h[:-2]) / (2.0 * dz)
    hz[0] = (h[1] - h[0]) / dz
    hz[-1] = (h[-1] - h[-2]) / dz
    n = np.stack([-hx, np.ones_like(h), -hz], axis=-1).reshape(-1, 3)
    return _normalize_rows(n).reshape(h.shape + (3,))


def grid_mesh(
    nx: int,
    nz: int,
    x0: float,
    z0: float,
    dx: float,
    dz: float,
    heights=None,
    *,
    name: str = "grid",
    material: str = "terrain",
) -> Mesh:
    """A height-field grid of nx x nz vertices from (x0, z0) with spacing (dx, dz).

    ``heights``: None (flat at y = 0), a scalar, or an (nz, nx) array ``heights[j, i]``.
    Attributes: ``normal`` (central differences of the heights) and ``uv`` in [0, 1]
    (u along +x, v along -z).
    """
    if nx < 2 or nz < 2:
        raise ValueError(f"grid needs at least 2 x 2 vertices, got {nx} x {nz}")
    h = np.broadcast_to(np.asarray(0.0 if heights is None else heights, dtype=np.float64), (nz, nx))
    i, j = np.meshgrid(np.arange(nx, dtype=np.float64), np.arange(nz, dtype=np.float64))
    pos = np.stack([x0 + i * dx, h, z0 + j * dz], axis=-1).reshape(-1, 3)
    uv = np.stack([i / (nx - 1), (nz - 1 - j) / (nz - 1)], axis=-1).reshape(-1, 2)
    normal = height_normals(h, dx, dz).reshape(-1, 3)
    return Mesh(
        name=name,
        positions=pos.astype(np.float32),
        indices=grid_indices(nx, nz),
        attributes={"normal": normal.astype(np.float32), "uv": uv.astype(np.float32)},
        material=material,
    )


WATER_GRID_NAME = "water"  # the grid's mesh name (a scene file's water mesh has its own)


def water_mesh(water: Water) -> Mesh:
    """The demo's water grid: ``water.grid`` vertices (128 x 128), spacing ``water.spacing``,
    centred at the origin, at y = water.height; uv in [0, 1] (the shader applies tex_scale)."""
    nx, nz = water.grid
    s = float(water.spacing)
    return grid_mesh(
        nx, nz, -0.5 * (nx - 1) * s, -0.5 * (nz - 1) * s, s, s, float(water.height), name=WATER_GRID_NAME, material="water"
    )


def prism_mesh(
    center: tuple[float, float],
    radius: float,
    y0: float,
    y1: float,
    *,
    sides: int = 10,
    top_radius: float | None = None,
    name: str = "prism",
    material: str = "column",
) -> Mesh:
    """A (tapered) n-sided column from y0 to y1 around ``center`` = (x, z), with a flat top cap.

    No bottom cap (the base stands in the terrain). Sides have smooth radial normals; the seam
    vertex is duplicated so u runs 0..1 around; v = (y1 - y) / circumference keeps texels square.
    """
    rt = radius if top_radius is None else top_radius
    k = np.arange(sides + 1, dtype=np.float64)
    theta = k * (2.0 * np.pi / sides)
    c, s = detmath.cos(theta), detmath.sin(theta)
    c[-1], s[-1] = c[0], s[0]  # close the seam exactly
    cx, cz = float(center[0]), float(center[1])
    bottom = np.stack([cx + radius * c, np.full_like(c, y0), cz + radius * s], axis=1)
    top = np.stack([cx + rt * c, np.full_like(c, y1), cz + rt * s], axis=1)
    circ = 2.0 * np.pi * radius
    slope = (radius - rt) / (y1 - y0)  # outward tilt of the side normal of a taper
    side_n = _normalize_rows(np.stack([c, np.full_like(c, slope), s], axis=1))
    u = k / sides
    up = np.tile([0.0, 1.0, 0.0], (sides + 2, 1))
    pos = np.concatenate([bottom, top, top, [[cx, y1, cz]]])
    normal = np.concatenate([side_n, side_n, up])
    uv = np.concatenate(
        [
            np.stack([u, np.full_like(u, (y1 - y0) / circ)], 1),
            np.stack([u, np.zeros_like(u)], 1),
            np.stack([0.5 + c * (rt / circ), 0.5 - s * (rt / circ)], 1),  # planar cap, same texel size
            [[0.5, 0.5]],
        ]
    )
    b = np.arange(sides)
    t = b + (sides + 1)
    ring = b + 2 * (sides + 1)
    centre = np.full(sides, 3 * (sides + 1))
    tris = np.concatenate(
        [
            np.stack([b, t, t + 1], 1),
            np.stack([b, t + 1, b + 1], 1),
            np.stack([centre, ring + 1, ring], 1),
        ]
    ).astype(np.int32)
    return Mesh(
        name=name,
        positions=pos.astype(np.float32),
        indices=tris,
        attributes={"normal": normal.astype(np.float32), "uv": uv.astype(np.float32)},
        material=material,
    )


def sky_dome(radius: float = 5000.0, center=(0.0, 0.0, 0.0), *, stacks: int = 16, slices: int = 32) -> Mesh:
    """A UV sphere around ``center`` seen from inside (clockwise from inside, two-sided: cull
    "none"); attribute ``direction`` = unit vector from the centre, which the sky shader maps
    to the gradient and clouds. Full sphere: below the horizon the shader paints haze."""
    phi = np.arange(stacks + 1, dtype=np.float64) * (np.pi / stacks)  # from the zenith down
    theta = np.arange(slices + 1, dtype=np.float64) * (2.0 * np.pi / slices)
    sp, cp = detmath.sin(phi), detmath.cos(phi)
    st, ct = detmath.sin(theta), detmath.cos(theta)
    st[-1], ct[-1] = st[0], ct[0]
    shape = (stacks + 1, slices + 1)
    d = np.stack([sp[:, None] * ct[None, :], np.broadcast_to(cp[:, None], shape), sp[:, None] * st[None, :]], -1)
    d = _normalize_rows(d.reshape(-1, 3))
    pos = np.asarray(center, dtype=np.float64) + radius * d
    i, j = np.meshgrid(np.arange(slices), np.arange(stacks))
    a = (j * (slices + 1) + i).ravel()
    b, c, e = a + 1, a + slices + 2, a + slices + 1  # (i+1,j), (i+1,j+1), (i,j+1)
    tris = np.concatenate([np.stack([a, c, b], 1), np.stack([a, e, c], 1)])  # clockwise from inside
    fn = face_normals(pos, tris)
    tris = tris[(fn[:, 0] * fn[:, 0] + fn[:, 1] * fn[:, 1] + fn[:, 2] * fn[:, 2]) > 0.0].astype(np.int32)  # poles
    return Mesh(
        name="sky",
        positions=pos.astype(np.float32),
        indices=tris,
        attributes={"direction": d.astype(np.float32)},
        material="sky",
        cull="none",
    )


def merge_meshes(meshes: list[Mesh], name: str) -> Mesh:
    """One mesh from several of the same material and attribute names (fewer draw calls)."""
    offsets = np.cumsum([0] + [len(m.positions) for m in meshes[:-1]])
    return Mesh(
        name=name,
        positions=np.concatenate([m.positions for m in meshes]),
        indices=np.concatenate([m.indices + o for m, o in zip(meshes, offsets)]).astype(np.int32),
        attributes={k: np.concatenate([m.attributes[k] for m in meshes]) for k in meshes[0].attributes},
        material=meshes[0].material,
        cull=meshes[0].cull,
    )
