"""4x4 matrices and planes in the paper's D3D9 conventions, without BLAS.

Conventions (docs/conventions.md states them once for the whole project):

- left-handed world, y up; row vectors: a point transforms as ``p' = p · M`` and a chain reads
  left to right, ``WVP = World · View · Proj`` (D3DX);
- a plane is a row 4-vector ``(a, b, c, d)``; a homogeneous point ``p`` lies on its positive side
  when ``a·x + b·y + c·z + d·w >= 0``; planes transform with the inverse-transpose
  (``D3DXPlaneTransform``): ``P' = P · (M⁻¹)ᵀ``.

Every product is written out as a sum in a fixed order in float64 (never ``@``/``np.dot``, whose
BLAS kernels pick CPU-specific, FMA-using code paths: docs/reference.md, "CPU reproducibility
hazards"), so the bits do not depend on the machine. Matrices are small: plain Python loops over 4x4 are fine; point transforms are
vectorized over the points.
"""

from __future__ import annotations

import numpy as np
from .jit import njit, prange, readonly

from . import detmath, threads


def _as_mat(m, name: str = "matrix") -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {m.shape}")
    return m


def mul(a, b) -> np.ndarray:
    """a · b for 4x4 matrices, each entry summed over k = 0..3 in that order."""
    a = _as_mat(a, "a")
    b = _as_mat(b, "b")
    out = np.empty((4, 4), dtype=np.float64)
    for i in range(4):
        for j in range(4):
            out[i, j] = ((a[i, 0] * b[0, j] + a[i, 1] * b[1, j]) + a[i, 2] * b[2, j]) + a[i, 3] * b[3, j]
    return out


def chain(*ms) -> np.ndarray:
    """m0 · m1 · … left to right (row-vector order: the first is applied first)."""
    out = _as_mat(ms[0], "m0")
    for k, m in enumerate(ms[1:], 1):
        out = mul(out, _as_mat(m, f"m{k}"))
    return out


def transform_points(points, m, w: float = 1.0) -> np.ndarray:
    """Row points (N,3) or (N,4) times M -> (N,4) float64; (N,3) get ``w`` as 4th coordinate."""
    p = np.asarray(points, dtype=np.float64)
    m = _as_mat(m, "m")
    if p.ndim != 2 or p.shape[1] not in (3, 4):
        raise ValueError(f"points must have shape (N, 3) or (N, 4), got {p.shape}")
    if p.shape[1] == 3:
        pw = np.full((p.shape[0], 1), w, dtype=np.float64)
        p = np.concatenate([p, pw], axis=1)
    x, y, z, ww = p[:, 0:1], p[:, 1:2], p[:, 2:3], p[:, 3:4]
    return ((x * m[0] + y * m[1]) + z * m[2]) + ww * m[3]


@njit
def _transform_rows(p, m, w, out, start, stop):
    for i in range(start, stop):
        x = np.float64(p[i, 0])
        y = np.float64(p[i, 1])
        z = np.float64(p[i, 2])
        for j in range(4):
            out[i, j] = np.float32(((x * m[0, j] + y * m[1, j]) + z * m[2, j]) + w * m[3, j])


@njit(parallel=True)
def _transform_points_f32(p, m, w, out):
    n = p.shape[0]
    step = 4096
    for c in prange((n + step - 1) // step):
        _transform_rows(p, m, w, out, c * step, min(n, c * step + step))


def transform_points_f32(points, m, w: float = 1.0) -> np.ndarray:
    """``transform_points(points, m, w).astype(np.float32)`` for (N, 3) points, in one pass: the
    same float64 sums in the same order, rounded once (a pass's clip-space vertices)."""
    p = readonly(np.ascontiguousarray(points))  # read-only, as every kernel input: one specialization
    if p.ndim != 2 or p.shape[1] != 3 or p.dtype.kind != "f":
        raise ValueError(f"points must be float with shape (N, 3), got {p.dtype} {p.shape}")
    mat = readonly(np.ascontiguousarray(_as_mat(m, "m")))
    out = np.empty((p.shape[0], 4), dtype=np.float32)
    with threads.sized("points", p.shape[0]):
        _transform_points_f32(p, mat, float(w), out)
    return out


def transform_vectors(vectors, m) -> np.ndarray:
    """Directions (N,3) times the upper 3x3 of M (w = 0) -> (N,3) float64."""
    return transform_points(vectors, m, w=0.0)[:, :3]


def _minor3(m, rows, cols) -> float:
    a = [[m[r, c] for c in cols] for r in rows]
    return (
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    )


def _adjugate(m) -> np.ndarray:
    adj = np.empty((4, 4), dtype=np.float64)
    idx = (0, 1, 2, 3)
    for i in range(4):
        for j in range(4):
            rows = [r for r in idx if r != j]
            cols = [c for c in idx if c != i]
            sign = 1.0 if (i + j) % 2 == 0 else -1.0
            adj[i, j] = sign * _minor3(m, rows, cols)
    return adj


class SingularMatrix(ValueError):
    """A matrix has no inverse in float64 (its determinant is 0 or not finite)."""


def inverse(m) -> np.ndarray:
    """Inverse by the adjugate (cofactors), deterministic; SingularMatrix if singular."""
    m = _as_mat(m)
    adj = _adjugate(m)
    d = ((m[0, 0] * adj[0, 0] + m[0, 1] * adj[1, 0]) + m[0, 2] * adj[2, 0]) + m[0, 3] * adj[3, 0]
    if not np.isfinite(d) or d == 0.0:
        raise SingularMatrix("matrix is singular and has no inverse")
    return adj / d


def inverse_transpose(m) -> np.ndarray:
    """(M⁻¹)ᵀ, the matrix that transforms planes (and normals) along with points."""
    return inverse(m).T.copy()


def transform_plane(plane, m) -> np.ndarray:
    """Plane (a,b,c,d) given in the space before M, expressed in the space after M.

    ``P' = P · (M⁻¹)ᵀ``, what the paper does with D3DXPlaneTransform and the inverse-transpose
    of the world and of W·V·P (paper §2.2).
    """
    p = np.asarray(plane, dtype=np.float64).reshape(1, 4)
    return transform_points(p, inverse_transpose(m))[0]


def normalize_plane(plane) -> np.ndarray:
    """Scale (a,b,c,d) so that (a,b,c) has unit length."""
    p = np.asarray(plane, dtype=np.float64)
    n = np.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
    if not n > 0:
        raise ValueError("plane normal (a, b, c) must be non-zero")
    return p / n


def normalize(v) -> np.ndarray:
    """A 3-vector scaled to unit length (ValueError for the zero vector)."""
    v = np.asarray(v, dtype=np.float64)
    n = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if not n > 0:
        raise ValueError("cannot normalize a zero vector")
    return v / n


def cross(a, b) -> np.ndarray:
    """The cross product a x b of two 3-vectors."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]],
        dtype=np.float64,
    )


def dot3(a, b) -> float:
    """The dot product of two 3-vectors, summed in a fixed order."""
    return float((a[0] * b[0] + a[1] * b[1]) + a[2] * b[2])


def identity() -> np.ndarray:
    """The 4x4 identity."""
    return np.eye(4, dtype=np.float64)


def translation(tx: float, ty: float, tz: float) -> np.ndarray:
    """Translation by (tx, ty, tz), row-vector form (in the last row)."""
    m = identity()
    m[3, :3] = (tx, ty, tz)
    return m


def scaling(sx: float, sy: float, sz: float) -> np.ndarray:
    """Scaling by (sx, sy, sz)."""
    return np.diag([sx, sy, sz, 1.0]).astype(np.float64)


def rotation_y(angle: float) -> np.ndarray:
    """Rotation about +y by ``angle`` radians, D3DXMatrixRotationY (left-handed)."""
    c = float(detmath.cos(angle))
    s = float(detmath.sin(angle))
    m = identity()
    m[0, 0], m[0, 2] = c, -s
    m[2, 0], m[2, 2] = s, c
    return m


def look_at_lh(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """D3DXMatrixLookAtLH: view space x right, y up, z forward (towards the target)."""
    eye = np.asarray(eye, dtype=np.float64)
    zaxis = normalize(np.asarray(target, dtype=np.float64) - eye)
    xaxis = cross(np.asarray(up, dtype=np.float64), zaxis)
    if not np.sqrt(dot3(xaxis, xaxis)) > 1e-12:
        raise ValueError("camera up vector is parallel to the view direction")
    xaxis = normalize(xaxis)
    yaxis = cross(zaxis, xaxis)
    m = identity()
    m[:3, 0] = xaxis
    m[:3, 1] = yaxis
    m[:3, 2] = zaxis
    m[3, 0] = -dot3(xaxis, eye)
    m[3, 1] = -dot3(yaxis, eye)
    m[3, 2] = -dot3(zaxis, eye)
    return m


def perspective_fov_lh(fov_y: float, aspect: float, zn: float, zf: float, depth: str = "d3d") -> np.ndarray:
    """D3DXMatrixPerspectiveFovLH; ``depth='gl'`` maps view depth to -w <= z <= w instead of 0..w."""
    if not (0.0 < fov_y < np.pi):
        raise ValueError(f"fov_y must be in (0, pi), got {fov_y}")
    if not (aspect > 0):
        raise ValueError(f"aspect must be positive, got {aspect}")
    if not (0.0 < zn < zf):
        raise ValueError(f"need 0 < near < far, got near={zn}, far={zf}")
    y_scale = 1.0 / float(detmath.tan(0.5 * fov_y))
    x_scale = y_scale / aspect
    m = np.zeros((4, 4), dtype=np.float64)
    m[0, 0] = x_scale
    m[1, 1] = y_scale
    if depth == "d3d":
        m[2, 2] = zf / (zf - zn)
        m[3, 2] = -zn * zf / (zf - zn)
    elif depth == "gl":
        m[2, 2] = (zf + zn) / (zf - zn)
        m[3, 2] = -2.0 * zn * zf / (zf - zn)
    else:
        raise ValueError(f"depth must be 'd3d' or 'gl', got {depth!r}")
    m[2, 3] = 1.0
    return m


def reflection(plane) -> np.ndarray:
    """D3DXMatrixReflect: mirror about the (normalized) plane a·x + b·y + c·z + d = 0."""
    a, b, c, d = normalize_plane(plane)
    return np.array(
        [
            [1 - 2 * a * a, -2 * b * a, -2 * c * a, 0.0],
            [-2 * a * b, 1 - 2 * b * b, -2 * c * b, 0.0],
            [-2 * a * c, -2 * b * c, 1 - 2 * c * c, 0.0],
            [-2 * a * d, -2 * b * d, -2 * c * d, 1.0],
        ],
        dtype=np.float64,
    )
