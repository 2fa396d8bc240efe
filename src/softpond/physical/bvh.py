"""A bounding volume hierarchy over the scene's triangles, and closest-hit ray queries
(docs/physics.md, "The physical frame").

Built in NumPy (median split of the centroids along the widest axis, stable sorts, so the tree
is a function of the input alone), traversed in numba in float64. A triangle is hit as its mesh
is drawn by the passes: ``cull="ccw"`` meshes only from the front (the side its clockwise
winding faces, outward normal ``cross(p1 - p0, p2 - p0)``), ``"cw"`` only from the back,
``"none"`` from both, so a ray sees what the rasterizer would.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from ..jit import njit

LEAF = 4  # triangles per leaf at most
CULL_CODE = {"none": 0, "ccw": 1, "cw": 2}
STACK = 64


@dataclass(frozen=True)
class BVH:
    """Nodes (``lo``/``hi`` boxes, ``left`` child index or -1 for a leaf, ``start``/``count`` of
    its triangles in ``tris`` order) and the triangles: ``tris`` (M, 9) float64 vertices,
    ``cull`` (M,) int8, ``tri_id`` (M,) the triangle's id in the scene (mesh offset + index)."""

    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray
    start: np.ndarray
    count: np.ndarray
    tris: np.ndarray
    cull: np.ndarray
    tri_id: np.ndarray

    def arrays(self) -> tuple:
        """The tree as the kernels take it: (lo, hi, left, start, count, tris, cull, tri_id)."""
        return self.lo, self.hi, self.left, self.start, self.count, self.tris, self.cull, self.tri_id


def _build(verts: np.ndarray) -> tuple:
    m = verts.shape[0]
    tlo = verts.reshape(m, 3, 3).min(axis=1)
    thi = verts.reshape(m, 3, 3).max(axis=1)
    cen = (tlo + thi) * 0.5
    order = np.arange(m)
    lo, hi, left, start, count = [], [], [], [], []

    def new_node():
        lo.append(None), hi.append(None), left.append(-1), start.append(0), count.append(0)
        return len(lo) - 1

    root = new_node()
    stack = [(root, 0, m)]
    while stack:
        node, s, e = stack.pop()
        sub = order[s:e]
        lo[node] = tlo[sub].min(axis=0)
        hi[node] = thi[sub].max(axis=0)
        if e - s <= LEAF:
            start[node], count[node] = s, e - s
            continue
        c = cen[sub]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        order[s:e] = sub[np.argsort(c[:, axis], kind="stable")]
        mid = (s + e) // 2
        a = new_node()
        b = new_node()
        assert b == a + 1
        left[node] = a
        stack.append((b, mid, e))
        stack.append((a, s, mid))
    return (np.array(lo), np.array(hi), np.array(left, np.int64), np.array(start, np.int64),
            np.array(count, np.int64), order)


_CACHE: dict[bytes, BVH] = {}


def build(meshes, offsets: dict[str, int]) -> BVH:
    """The BVH of ``meshes`` (scene.model.Mesh), triangle ids offset by ``offsets[mesh.name]``
    (the main pass's id ranges). Cached by the bytes of the geometry."""
    key = hashlib.sha256()
    for mesh in meshes:
        key.update(mesh.name.encode() + mesh.cull.encode() + str(offsets[mesh.name]).encode())
        key.update(np.ascontiguousarray(mesh.positions).tobytes())
        key.update(np.ascontiguousarray(mesh.indices).tobytes())
    k = key.digest()
    if k in _CACHE:
        return _CACHE[k]
    verts, cull, ids = [], [], []
    for mesh in meshes:
        p = mesh.positions.astype(np.float64)
        idx = mesh.indices.astype(np.int64)
        verts.append(np.concatenate([p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]], axis=1))
        cull.append(np.full(idx.shape[0], CULL_CODE[mesh.cull], np.int8))
        ids.append(offsets[mesh.name] + np.arange(idx.shape[0], dtype=np.int64))
    verts = np.concatenate(verts) if verts else np.zeros((0, 9))
    cull = np.concatenate(cull) if cull else np.zeros(0, np.int8)
    ids = np.concatenate(ids) if ids else np.zeros(0, np.int64)
    if verts.shape[0] == 0:
        z = np.zeros((1, 3))
        bvh = BVH(z + 1.0, z - 1.0, np.full(1, -1, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64),
                  verts, cull, ids)
    else:
        lo, hi, left, start, count, order = _build(verts)
        bvh = BVH(lo, hi, left, start, count, np.ascontiguousarray(verts[order]), cull[order], ids[order])
    if len(_CACHE) > 8:
        _CACHE.clear()
    _CACHE[k] = bvh
    return bvh


@njit
def _box_entry(lo, hi, node, o, inv, t_max):
    """The ray's entry distance into the node's box, or -1 if it misses within [0, t_max]."""
    t0 = 0.0
    t1 = t_max
    for a in range(3):
        ta = (lo[node, a] - o[a]) * inv[a]
        tb = (hi[node, a] - o[a]) * inv[a]
        if ta > tb:
            ta, tb = tb, ta
        if ta != ta:  # 0 * inf: the ray lies in the slab's plane
            ta = -1e300
        if tb != tb:
            tb = 1e300
        if ta > t0:
            t0 = ta
        if tb < t1:
            t1 = tb
        if t0 > t1:
            return -1.0
    return t0


@njit
def _hit_tri(tris, cull, k, o, d, t_min, t_best, res):
    """Möller-Trumbore: if triangle k is hit (as its cull mode allows) in (t_min, t_best),
    writes (t, b1, b2) into ``res`` and returns True."""
    det, b1n, b2n, tn = _mt_terms(tris, k, o, d)  # det = -d . cross(e1, e2): > 0 from the front
    c = cull[k]
    if c == 1 and not det > 0.0:
        return False
    if c == 2 and not det < 0.0:
        return False
    if det == 0.0:
        return False
    inv = 1.0 / det
    b1 = b1n * inv
    if b1 < 0.0 or b1 > 1.0:
        return False
    b2 = b2n * inv
    if b2 < 0.0 or b1 + b2 > 1.0:
        return False
    t = tn * inv
    if not (t > t_min and t < t_best):
        return False
    res[0] = t
    res[1] = b1
    res[2] = b2
    return True


@njit
def _mt_terms(tris, k, o, d):
    """Möller-Trumbore's terms for the ray o + t d and triangle k's plane: the determinant and
    the numerators of b1, b2 and t (each divided by the determinant gives the value)."""
    e1x = tris[k, 3] - tris[k, 0]
    e1y = tris[k, 4] - tris[k, 1]
    e1z = tris[k, 5] - tris[k, 2]
    e2x = tris[k, 6] - tris[k, 0]
    e2y = tris[k, 7] - tris[k, 1]
    e2z = tris[k, 8] - tris[k, 2]
    px = d[1] * e2z - d[2] * e2y
    py = d[2] * e2x - d[0] * e2z
    pz = d[0] * e2y - d[1] * e2x
    det = e1x * px + e1y * py + e1z * pz
    sx = o[0] - tris[k, 0]
    sy = o[1] - tris[k, 1]
    sz = o[2] - tris[k, 2]
    qx = sy * e1z - sz * e1y
    qy = sz * e1x - sx * e1z
    qz = sx * e1y - sy * e1x
    return det, sx * px + sy * py + sz * pz, d[0] * qx + d[1] * qy + d[2] * qz, e2x * qx + e2y * qy + e2z * qz


@njit
def closest_hit(tree, o, d, t_min, res):
    """The closest hit of the ray o + t d, t > t_min, in ``tree`` (``BVH.arrays()``): returns
    the triangle's index in ``tris`` (``tri_id`` maps it to the scene's id), -1 if none, and
    writes (t, b1, b2) into ``res``. Near child first; the result depends only on the inputs."""
    lo, hi, left, start, count, tris, cull, _ = tree
    inv = np.empty(3)
    for a in range(3):
        inv[a] = 1.0 / d[a] if d[a] != 0.0 else 1e300
    stack = np.empty(STACK, np.int64)
    sp = 0
    best = -1
    t_best = 1e300
    tmp = np.empty(3)
    if tris.shape[0] == 0 or _box_entry(lo, hi, 0, o, inv, t_best) < 0.0:
        return -1
    stack[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if _box_entry(lo, hi, node, o, inv, t_best) < 0.0:
            continue
        if left[node] < 0:
            for k in range(start[node], start[node] + count[node]):
                if _hit_tri(tris, cull, k, o, d, t_min, t_best, tmp):
                    t_best = tmp[0]
                    res[0] = tmp[0]
                    res[1] = tmp[1]
                    res[2] = tmp[2]
                    best = k
            continue
        a = left[node]
        b = a + 1
        ta = _box_entry(lo, hi, a, o, inv, t_best)
        tb = _box_entry(lo, hi, b, o, inv, t_best)
        if ta >= 0.0 and tb >= 0.0:
            if ta <= tb:  # the far child below the near one on the stack
                stack[sp] = b
                stack[sp + 1] = a
            else:
                stack[sp] = a
                stack[sp + 1] = b
            sp += 2
        elif ta >= 0.0:
            stack[sp] = a
            sp += 1
        elif tb >= 0.0:
            stack[sp] = b
            sp += 1
    return best


@njit
def plane_bary(tris, k, o, d, res):
    """Barycentrics (b1, b2) where the ray o + t d meets triangle k's *plane* (inside the
    triangle or not: ray differentials), into ``res``; False if the ray is parallel to it."""
    det, b1n, b2n, _ = _mt_terms(tris, k, o, d)
    if det == 0.0:
        return False
    inv = 1.0 / det
    res[0] = b1n * inv
    res[1] = b2n * inv
    return True
