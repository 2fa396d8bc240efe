"""Rasterizer invariants: coverage, clipping, interpolation, robustness, validation."""

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softpond import linalg
from softpond.raster import bary_derivatives, draw, interpolate, interpolate_derivatives, pixels_of, rasterize
from softpond.raster.rasterize import BARY_EPS, Visibility

SETTINGS = settings(max_examples=25, deadline=None)


def grid(n, jitter=0.0, seed=0, angle=0.0, scale=0.8, z=0.5, size=(64, 64)):
    """An n x n vertex grid (a parallelogram), interior vertices jittered, rotated by ``angle``.

    The boundary vertices are built on the rasterizer's 1/256-pixel lattice along exactly
    straight sides, so the grid's outline is the same as the two triangles of its corners;
    ``size`` must be powers of two so that NDC <-> fixed point round-trips exactly.
    """
    rng = np.random.default_rng(seed)
    w, h = size
    step = int(scale * min(w, h) * 256 / (n - 1))
    c, s = np.cos(angle), np.sin(angle)
    ex = np.rint([c * step, s * step])
    ey = np.rint([-s * step, c * step])
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    origin = np.array([w * 128, h * 128]) - np.rint((n - 1) / 2 * (ex + ey))
    fx = origin[0] + i * ex[0] + j * ey[0]
    fy = origin[1] + i * ex[1] + j * ey[1]
    inner = np.zeros((n, n), bool)
    inner[1:-1, 1:-1] = True
    fx = np.rint(fx + np.where(inner, rng.uniform(-jitter, jitter, fx.shape) * step, 0))
    fy = np.rint(fy + np.where(inner, rng.uniform(-jitter, jitter, fy.shape) * step, 0))
    x = fx / (128.0 * w) - 1.0
    y = 1.0 - fy / (128.0 * h)
    pos = np.stack([x.ravel(), y.ravel(), np.full(n * n, z), np.ones(n * n)], 1).astype(np.float32)
    idx = np.arange(n * n).reshape(n, n)
    a, b, cc, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, cc], 1), np.stack([b, d, cc], 1)]).astype(np.int32)
    outline = idx[[0, 0, -1, -1], [0, -1, 0, -1]]
    quad = np.array([[outline[0], outline[1], outline[2]], [outline[1], outline[3], outline[2]]], np.int32)
    return pos, tris, quad


def perspective_mvp(eye=(0.0, 0.0, -3.0), target=(0.0, 0.0, 0.0), aspect=1.0, near=0.5, far=50.0):
    return linalg.chain(linalg.look_at_lh(eye, target), linalg.perspective_fov_lh(np.pi / 3, aspect, near, far))


def clip_of(points, mvp):
    return linalg.transform_points(points, mvp).astype(np.float32)


@SETTINGS
@given(
    n=st.integers(3, 24),
    jitter=st.floats(0.0, 0.2),  # below the fold-over limit: no overlapping triangles
    seed=st.integers(0, 10_000),
    angle=st.floats(0.0, 2 * np.pi),
    size=st.sampled_from([(64, 64), (128, 64), (32, 128)]),
)
def test_jittered_grid_is_watertight(n, jitter, seed, angle, size):
    pos, tris, quad = grid(n, jitter, seed, angle, size=size)
    vis, stats = rasterize(pos, tris, size, depth_test="always")
    ref, _ = rasterize(pos, quad, size, depth_test="always")
    covered = vis.tri_id >= 0
    # no gap: exactly the pixels of the outline; no pixel twice: one fragment per covered pixel
    np.testing.assert_array_equal(covered, ref.tri_id >= 0)
    assert stats.pixels_written == covered.sum()


def random_plane(rng):
    p = rng.normal(size=4)
    return p / np.linalg.norm(p[:3])


def perspective_scene(seed, n=12):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.5, 1.5, size=(n * 3, 3))
    tris = np.arange(n * 3, dtype=np.int32).reshape(n, 3)
    return clip_of(pts, perspective_mvp()), tris


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_clip_planes_are_complementary(seed):
    """Vulkan's criterion: drawing with p and with -p leaves no pixel missing, none doubled."""
    pos, tris = perspective_scene(seed)
    plane = random_plane(np.random.default_rng(seed + 1))
    size = (96, 80)
    full, s_full = rasterize(pos, tris, size, depth_test="always")
    a, s_a = rasterize(pos, tris, size, depth_test="always", clip_planes=plane)
    b, s_b = rasterize(pos, tris, size, depth_test="always", clip_planes=-plane)
    assert s_a.pixels_written + s_b.pixels_written == s_full.pixels_written
    np.testing.assert_array_equal((a.tri_id >= 0) | (b.tri_id >= 0), full.tri_id >= 0)


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_geometric_clip_matches_per_pixel_distance(seed):
    """Clipping agrees with the interpolated plane distance except within a pixel of the line."""
    pos, tris = perspective_scene(seed, n=6)
    plane = random_plane(np.random.default_rng(seed + 7))
    size = (96, 96)
    full, _ = rasterize(pos, tris, size)
    clipped, _ = rasterize(pos, tris, size, clip_planes=plane)
    pix = pixels_of(full)
    clip_xyzw = interpolate(full, pos, tris, pix)
    dist = np.zeros(size[::-1])
    dist.ravel()[pix] = clip_xyzw.astype(np.float64) @ plane
    inside = np.zeros(size[::-1], bool)
    inside.ravel()[pix] = dist.ravel()[pix] > 0
    drawn = full.tri_id >= 0
    # a pixel is "near the line" when a 3x3 neighbour lies on the other side or is empty
    pad_in = np.pad(inside, 1, constant_values=False)
    pad_dr = np.pad(drawn, 1, constant_values=False)
    near = np.zeros_like(inside)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            sl = (slice(1 + dy, 1 + dy + size[1]), slice(1 + dx, 1 + dx + size[0]))
            near |= (pad_in[sl] != inside) | (pad_dr[sl] != drawn)
    # where the clipped render shows the same surface as the full one, the test must agree
    same = clipped.tri_id == full.tri_id
    far = drawn & ~near
    np.testing.assert_array_equal((clipped.tri_id >= 0)[far & same], inside[far & same])
    assert not np.any((clipped.tri_id >= 0) & drawn & ~inside & ~near & same)


def tilted_quad():
    """A textured quad on the y = 0 plane seen obliquely: (mvp, clip positions, uv, triangles)."""
    mvp = perspective_mvp(eye=(0.3, 1.2, -2.5), target=(0.0, 0.0, 0.5))
    corners = np.array([[-1, 0, -1], [1, 0, -1], [-1, 0, 2], [1, 0, 2]], np.float64)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)
    return mvp, clip_of(corners, mvp), uv, np.array([[0, 2, 1], [1, 2, 3]], np.int32)


def test_interpolation_refuses_pixels_of_other_meshes():
    """Every per-pixel function names the problem when a pixel shows no triangle of the mesh."""
    mvp, pos, uv, tris = tilted_quad()
    vis, _ = rasterize(pos, tris, (64, 48))
    drawn, empty = pixels_of(vis), np.flatnonzero(vis.tri_id.ravel() < 0)
    assert drawn.size and empty.size
    np.testing.assert_array_equal(pixels_of(vis, 1, 1), np.flatnonzero(vis.tri_id.ravel() == 1))
    mixed = np.sort(np.concatenate([drawn[:50], empty[:1]]))
    db = np.zeros((mixed.size, 4), np.float32)
    for call in (lambda: interpolate(vis, uv, tris, mixed),
                 lambda: interpolate(vis, uv, tris[:1], pixels_of(vis)),  # pixels of triangle 1 too
                 lambda: bary_derivatives(vis, pos, tris, mixed),
                 lambda: interpolate_derivatives(vis, uv, tris, mixed, db)):
        with pytest.raises(ValueError, match="must all show a triangle of this mesh"):
            call()
    with pytest.raises(ValueError, match="out of range"):
        interpolate(vis, uv, tris, np.array([vis.tri_id.size]))


def test_perspective_correct_interpolation_on_tilted_quad():
    """uv interpolated on a tilted quad matches the ray-plane intersection to 1e-5."""
    mvp, pos, uv, tris = tilted_quad()
    w, h = 128, 96
    vis, _ = rasterize(pos, tris, (w, h))
    pix = pixels_of(vis)
    assert pix.size > 2000
    got = interpolate(vis, uv, tris, pix)
    # analytic: un-project each pixel centre to a ray and intersect with y = 0
    inv = linalg.inverse(mvp)
    py, px = np.divmod(pix, w)
    xn = (px + 0.5) / w * 2 - 1
    yn = 1 - (py + 0.5) / h * 2
    p_near = linalg.transform_points(np.stack([xn, yn, np.zeros_like(xn), np.ones_like(xn)], 1), inv)
    p_far = linalg.transform_points(np.stack([xn, yn, np.ones_like(xn), np.ones_like(xn)], 1), inv)
    a = p_near[:, :3] / p_near[:, 3:]
    b = p_far[:, :3] / p_far[:, 3:]
    t = a[:, 1] / (a[:, 1] - b[:, 1])
    hit = a + t[:, None] * (b - a)
    expect = np.stack([(hit[:, 0] + 1) / 2, (hit[:, 2] + 1) / 3], 1)
    np.testing.assert_allclose(got, expect, atol=1e-5)


def test_analytic_derivatives_match_finite_differences():
    mvp, pos, uv, tris = tilted_quad()
    w, h = 128, 96
    vis, _ = rasterize(pos, tris, (w, h))
    img = np.zeros((h, w, 2), np.float32)
    pix = pixels_of(vis)
    img.reshape(-1, 2)[pix] = interpolate(vis, uv, tris, pix)
    db = bary_derivatives(vis, pos, tris, pix, mode="analytic")
    dx, dy = interpolate_derivatives(vis, uv, tris, pix, db)
    covered = (vis.tri_id >= 0)
    inner = covered[1:-1, 1:-1] & covered[1:-1, 2:] & covered[1:-1, :-2] & covered[2:, 1:-1] & covered[:-2, 1:-1]
    fx = (img[1:-1, 2:] - img[1:-1, :-2]) / 2
    fy = (img[2:, 1:-1] - img[:-2, 1:-1]) / 2
    dxi = np.zeros_like(img)
    dyi = np.zeros_like(img)
    dxi.reshape(-1, 2)[pix] = dx
    dyi.reshape(-1, 2)[pix] = dy
    np.testing.assert_allclose(dxi[1:-1, 1:-1][inner], fx[inner], atol=2e-5, rtol=2e-2)
    np.testing.assert_allclose(dyi[1:-1, 1:-1][inner], fy[inner], atol=2e-5, rtol=2e-2)


def test_quad_derivatives_are_differences_across_the_quad():
    """GPU-style coarse derivatives: the same for a 2x2 quad, equal to the differences of the
    interpolated values between its top-left pixel and its right and lower neighbours."""
    mvp, pos, uv, tris = tilted_quad()
    w, h = 128, 96
    vis, _ = rasterize(pos, tris, (w, h))
    pix = pixels_of(vis)
    img = np.zeros((h, w, 2), np.float32)
    img.reshape(-1, 2)[pix] = interpolate(vis, uv, tris, pix)
    dx, dy = interpolate_derivatives(vis, uv, tris, pix, bary_derivatives(vis, pos, tris, pix, mode="quad"))
    dxi = np.zeros_like(img)
    dyi = np.zeros_like(img)
    dxi.reshape(-1, 2)[pix] = dx
    dyi.reshape(-1, 2)[pix] = dy
    ids = vis.tri_id
    q = ids[0::2, 0::2]
    same = (q >= 0) & (ids[0::2, 1::2] == q) & (ids[1::2, 0::2] == q) & (ids[1::2, 1::2] == q)
    assert same.sum() > 500
    for oy in (0, 1):
        for ox in (0, 1):
            np.testing.assert_allclose(dxi[oy::2, ox::2][same], (img[0::2, 1::2] - img[0::2, 0::2])[same], atol=2e-6)
            np.testing.assert_allclose(dyi[oy::2, ox::2][same], (img[1::2, 0::2] - img[0::2, 0::2])[same], atol=2e-6)
    with pytest.raises(ValueError, match="mode"):
        bary_derivatives(vis, pos, tris, pix, mode="fine")


def test_triangle_crossing_w_zero_matches_homogeneous_test():
    """A triangle with a vertex behind the eye covers exactly the pixels whose ray hits it."""
    mvp = perspective_mvp(eye=(0, 0, 0), target=(0, 0, 1), near=0.1, far=100)
    pts = np.array([[-2.0, -1.0, 3.0], [2.5, -1.5, 2.0], [0.2, 1.0, -4.0]])  # last one behind
    pos = clip_of(pts, mvp)
    assert pos[2, 3] < 0 < pos[0, 3]
    tris = np.array([[0, 1, 2]], np.int32)
    w = h = 64
    vis, stats = rasterize(pos, tris, (w, h))
    assert stats.clipped == 1 and stats.drawn == 1
    # homogeneous barycentrics at each pixel centre
    M = pos[:, [0, 1, 3]].astype(np.float64).T
    adj = np.linalg.inv(M) * np.linalg.det(M)
    yy, xx = np.mgrid[0:h, 0:w]
    xn = (xx + 0.5) / w * 2 - 1
    yn = 1 - (yy + 0.5) / h * 2
    L = np.einsum("ij,jhw->ihw", adj, np.stack([xn, yn, np.ones_like(xn)]))
    S = L.sum(0)
    b = L / S
    P = np.einsum("ik,ihw->khw", pos.astype(np.float64), b)
    expect = np.all(b > 0, axis=0) & (P[3] > 0) & (P[2] >= 0) & (P[2] <= P[3])
    got = vis.tri_id >= 0
    diff = got != expect
    # only pixels whose centre is within a pixel of an edge may differ
    margin = np.min(np.abs(b), axis=0) * np.abs(S) / np.maximum(np.abs(L).max(0), 1e-12)
    assert expect.sum() > 200
    assert diff.sum() <= 0.02 * expect.sum()
    assert not np.any(diff & (margin > 0.05))


# An edge-on water triangle (every vertex at clip y = -2.13e-4) crossing the near plane, seen
# from an eye on its plane with fov 1e-3 in a 7x1 target (stress seed 424242, case 1955). The
# pixel row's centres lie 4e-5 px outside the unsnapped polygon (its height: 0.02 px), so their
# screen weights are slightly negative, and the near-plane vertices' 1/w is 480x the others':
# the old perspective division cancelled to 1e-12 of its terms and gave weights of 1.45e12.
GRAZING_SLIVER = np.array([
    [347.0028076171875, -0.00021320246742106974, 2.413952350616455, 2.418977975845337],
    [109.52860260009766, -0.00021320246742106974, -0.024675587192177773, -0.01964975893497467],
    [-120.10989379882812, -0.00021320246742106974, 1.6102157831192017, 1.6152414083480835],
], np.float32)


def all_barycentrics(vis):
    """(P, 3) float64 b0, b1, 1 - b0 - b1 of the drawn pixels (as the stress check takes them)."""
    b = vis.bary[vis.tri_id >= 0].astype(np.float64)
    return np.concatenate([b, 1.0 - b.sum(axis=1, keepdims=True)], axis=1)


def test_grazing_sliver_weights_and_interpolation_stay_in_range():
    tris = np.array([[0, 1, 2]], np.int32)
    vis, stats = rasterize(GRAZING_SLIVER, tris, (7, 1), depth_test="always")
    assert stats.clipped == 1 and stats.pixels_written == 7
    b = all_barycentrics(vis)
    # the negative part outweighed the slack and was dropped: weights of the triangle's edge
    assert b.min() >= -2.0**-24 and b.max() <= 1.0, b
    np.testing.assert_array_equal(b[:, 1], 0.0)
    # what the shaders see: an attribute stays within its vertex values (up to float32)
    attr = np.array([[0.0, 10.0], [1.0, -5.0], [2.0, 3.0]], np.float32)
    got = interpolate(vis, attr, tris)
    assert np.all(got >= attr.min(axis=0) - 1e-5) and np.all(got <= attr.max(axis=0) + 1e-5), got


def test_random_grazing_slivers_keep_barycentrics_within_the_stated_bound():
    """Attack of the bound: edge-on triangles (one clip y for all three vertices, so a band
    that only snapping makes cover a centre) across the near plane, 1/w ratios up to 1e5 and
    vertices behind the eye, in tiny targets and both depth conventions. The code before the
    bound gave weights up to 6.7e13 in 9 of these 57 drawn triangles; now the worst is 3e-8."""
    rng = np.random.default_rng(12)
    tris = np.array([[0, 1, 2]], np.int32)
    worst, drawn = 0.0, 0
    for k in range(1000):
        depth = ("d3d", "gl")[k % 2]
        w = 10.0 ** rng.uniform(-4.0, 1.0, 3) * rng.choice([1.0, 1.0, -1.0], 3)
        near = 10.0 ** rng.uniform(-5.0, -1.0)
        z = w - near if depth == "d3d" else w - 2.0 * near
        x = rng.uniform(-1.0, 1.0, 3) * 10.0 ** rng.uniform(-1.0, 3.0)
        y = np.full(3, rng.uniform(-1.0, 1.0) * 10.0 ** rng.uniform(-7.0, -2.0))
        pos = np.stack([x, y, z, w], 1).astype(np.float32)
        size = (int(rng.integers(1, 10)), int(rng.integers(1, 4)))
        vis, _ = rasterize(pos, tris, size, depth=depth, depth_test="always")
        if (vis.tri_id >= 0).any():
            drawn += 1
            b = all_barycentrics(vis)
            assert np.isfinite(b).all()
            worst = max(worst, -b.min(), b.max() - 1.0)
    assert drawn > 50
    assert worst <= BARY_EPS, worst


def test_an_overflowed_one_over_w_keeps_the_weights_finite_and_bounded():
    """The scan's last resort, called directly (a clipped vertex at w < 1e-308 has 1/w = inf,
    which no float32 input reaches in one step): with 1/w0 = inf both perspective sums are
    infinite, and the weights must still come out finite and in [0, 1] (the snapped
    screen-space ones), not inf * 0 = NaN."""
    import importlib

    scan = importlib.import_module("softpond.raster.rasterize")._scan_triangle
    w, h = 8, 4
    tri_id = np.full((h, w), -1, np.int32)
    bary = np.zeros((h, w, 2), np.float32)
    depth = np.ones((h, w), np.float32)
    X = np.array([0, 8 * 256, 0], np.int64)  # screen (0, 0), (8, 0), (0, 4): clockwise, y down
    Y = np.array([0, 0, 4 * 256], np.int64)
    f = np.array([0.0, 0.0, 8.0, 0.0, 0.0, 4.0])
    no_cuts = (np.zeros((8, 5), np.int64), 0, np.zeros((48, 5), np.int64), 0)
    n = scan((X[0], X[1], X[2]), (Y[0], Y[1], Y[2]), f, (0.5, 0.5, 0.5), (np.inf, 1.0, 1.0), np.eye(3), no_cuts,
             np.int32(0), (np.array([0, 0, w, h], np.int64), 0, 1), (2, True), (tri_id, bary, depth))
    assert n == 16 and (tri_id == 0).sum() == 16
    b = all_barycentrics(Visibility(tri_id, bary, depth))
    assert np.isfinite(b).all() and b.min() >= -2.0**-24 and b.max() <= 1.0, b


def test_huge_triangle_covers_the_viewport():
    pos = np.array([[-1e7, -1e7, 0.5, 1], [1e7, -1e7, 0.5, 1], [0, 1e7, 0.5, 1]], np.float32)
    tris = np.array([[0, 2, 1]], np.int32)
    vis, stats = rasterize(pos, tris, (200, 150))
    assert np.all(vis.tri_id == 0)
    assert stats.pixels_written == 200 * 150
    np.testing.assert_allclose(vis.depth, 0.5, atol=1e-6)


def test_subpixel_triangles_cover_exactly_the_centres_inside():
    # pixel centre (10.5, 20.5) in screen -> ndc
    w = h = 64
    def ndc(sx, sy):
        return [sx / w * 2 - 1, 1 - sy / h * 2, 0.5, 1.0]
    inside = np.array([ndc(10.3, 20.3), ndc(10.8, 20.4), ndc(10.4, 20.9)], np.float32)
    outside = np.array([ndc(11.6, 20.6), ndc(11.9, 20.6), ndc(11.7, 20.9)], np.float32)
    tris = np.array([[0, 1, 2]], np.int32)
    vis, _ = rasterize(inside, tris, (w, h))
    assert (vis.tri_id >= 0).sum() == 1 and vis.tri_id[20, 10] == 0
    vis, stats = rasterize(outside, tris, (w, h))
    assert (vis.tri_id >= 0).sum() == 0 and stats.drawn == 1


def test_zero_area_and_nonfinite_triangles_are_counted():
    pos = np.array(
        [[0, 0, 0.5, 1], [0.5, 0.5, 0.5, 1], [1, 1, 0.5, 1], [np.nan, 0, 0.5, 1], [0, np.inf, 0.5, 1], [0.5, -0.5, 0.5, 1]],
        np.float32,
    )
    tris = np.array([[0, 1, 2], [0, 3, 1], [4, 0, 5], [0, 5, 1]], np.int32)
    vis, stats = rasterize(pos, tris, (32, 32))
    assert stats.degenerate == 1
    assert stats.discarded_nonfinite == 2
    assert stats.drawn == 1
    assert set(np.unique(vis.tri_id)) == {-1, 3}


def test_nan_clip_distance_discards():
    pos, tris, _ = grid(3)
    plane = np.array([0.0, 0.0, 0.0, 1.0])
    pos = pos.copy()
    pos[0, 3] = np.inf  # w = inf gives an infinite distance to the plane
    _, stats = rasterize(pos, tris, (16, 16), clip_planes=plane)
    assert stats.discarded_nonfinite >= 1


def test_draw_order_and_depth_tests():
    pos, _, quad = grid(2, z=0.25)
    vis = Visibility.empty(16, 16)
    draw(vis, pos, quad, id_offset=0)
    draw(vis, pos, quad, id_offset=10, depth_test="less")
    assert set(np.unique(vis.tri_id)) == {-1, 0, 1}  # first drawn wins a tie with "less"
    draw(vis, pos, quad, id_offset=10, depth_test="less-equal")
    assert set(np.unique(vis.tri_id)) == {-1, 10, 11}
    far, _, _ = grid(2, z=0.75)
    draw(vis, far, quad, id_offset=20, depth_test="less")
    assert set(np.unique(vis.tri_id)) == {-1, 10, 11}
    draw(vis, far, quad, id_offset=20, depth_test="always", depth_write=False)
    assert set(np.unique(vis.tri_id)) == {-1, 20, 21}
    np.testing.assert_allclose(vis.depth[vis.tri_id >= 0], 0.25, atol=1e-7)


def test_top_left_rule_on_pixel_centres():
    """An axis-aligned rectangle whose edges pass exactly through pixel centres."""
    w = h = 16
    def ndc(sx, sy):
        return [sx / w * 2 - 1, 1 - sy / h * 2, 0.5, 1.0]
    # rectangle from centre (2.5, 3.5) to centre (6.5, 9.5)
    pos = np.array([ndc(2.5, 3.5), ndc(6.5, 3.5), ndc(2.5, 9.5), ndc(6.5, 9.5)], np.float32)
    tris = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
    vis, stats = rasterize(pos, tris, (w, h))
    cov = vis.tri_id >= 0
    # left column (x=2) and top row (y=3) are in, right column (x=6) and bottom row (y=9) out
    expect = np.zeros((h, w), bool)
    expect[3:9, 2:6] = True
    np.testing.assert_array_equal(cov, expect)
    assert stats.pixels_written == expect.sum()  # the diagonal is not drawn twice


def test_cull_modes():
    pos, tris, quad = grid(2)
    cw = quad  # y-up NDC grid: (v00, v01, v10) turns counter-clockwise on a y-down screen?
    _, s_none = rasterize(pos, cw, (8, 8), cull="none")
    _, s_cw = rasterize(pos, cw, (8, 8), cull="cw")
    _, s_ccw = rasterize(pos, cw, (8, 8), cull="ccw")
    assert s_none.culled == 0 and s_none.drawn == 2
    assert {s_cw.culled, s_ccw.culled} == {0, 2}
    flipped = quad[:, [0, 2, 1]].copy()
    _, f_cw = rasterize(pos, flipped, (8, 8), cull="cw")
    assert f_cw.culled == 2 - s_cw.culled


def test_screen_clockwise_is_positive_and_culled_by_cw():
    w = h = 8
    def ndc(sx, sy):
        return [sx / w * 2 - 1, 1 - sy / h * 2, 0.5, 1.0]
    # on screen (y down): (1,1) -> (7,1) -> (1,7) turns clockwise
    pos = np.array([ndc(1, 1), ndc(7, 1), ndc(1, 7)], np.float32)
    tris = np.array([[0, 1, 2]], np.int32)
    _, s = rasterize(pos, tris, (w, h), cull="cw")
    assert s.culled == 1
    _, s = rasterize(pos, tris, (w, h), cull="ccw")
    assert s.culled == 0 and s.drawn == 1


def test_gl_depth_convention():
    pos = np.array([[-1, -1, 0.0, 1], [3, -1, 0.0, 1], [-1, 3, 0.0, 1]], np.float32)
    tris = np.array([[0, 1, 2]], np.int32)
    vis, _ = rasterize(pos, tris, (8, 8), depth="gl")
    np.testing.assert_allclose(vis.depth, 0.5)
    behind = pos.copy()
    behind[:, 2] = -1.5  # z < -w: outside in gl
    _, s = rasterize(behind, tris, (8, 8), depth="gl")
    assert s.rejected == 1


def test_scissor_limits_writes():
    pos, tris, _ = grid(9, scale=1.0)
    vis, s = rasterize(pos, tris, (40, 30), scissor=(5, 7, 20, 12))
    cov = vis.tri_id >= 0
    assert cov.sum() == 15 * 5 and cov[7:12, 5:20].all()


def test_thread_count_does_not_change_bits():
    pos, tris = perspective_scene(3, n=200)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a, _ = rasterize(pos, tris, (120, 90), clip_planes=[0.1, 1.0, 0.0, 0.2])
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        b, _ = rasterize(pos, tris, (120, 90), clip_planes=[0.1, 1.0, 0.0, 0.2])
    finally:
        numba.set_num_threads(before)
    for name in ("tri_id", "bary", "depth"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()


@pytest.mark.parametrize("n_bands", [1, 3, 5, 16])
def test_band_count_does_not_change_bits(monkeypatch, n_bands):
    """The scan splits rows into as many interleaved bands as numba has threads, and a band
    skips the triangles none of whose rows it owns (``_in_band``, issue 15). Any number of
    bands, also more than this machine's threads (the prange runs them all), gives the bits
    and the counts of one band: small triangles, large ones, clipped ones and cut ones."""
    import sys

    raster_module = sys.modules["softpond.raster.rasterize"]
    pos, tris = perspective_scene(7, n=300)
    small, small_tris, _ = grid(40, scale=1.0)
    cases = [dict(pos=pos, tris=tris, clip_planes=[0.1, 1.0, 0.0, 0.2]), dict(pos=small, tris=small_tris)]
    for case in cases:
        monkeypatch.setattr(raster_module.numba, "get_num_threads", lambda: 1)
        a, sa = rasterize(case["pos"], case["tris"], (133, 101), clip_planes=case.get("clip_planes"))
        monkeypatch.setattr(raster_module.numba, "get_num_threads", lambda: n_bands)
        b, sb = rasterize(case["pos"], case["tris"], (133, 101), clip_planes=case.get("clip_planes"))
        assert sa == sb and sa.pixels_written > 0
        for name in ("tri_id", "bary", "depth"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes()


def test_in_band_is_any_row_of_the_band():
    from softpond.raster.rasterize import BAND_SHIFT, _in_band, _set_rows

    rows = np.empty(3, dtype=np.int64)
    for n_bands in (1, 2, 3, 7, 16):
        for band in range(n_bands):
            for py0 in range(-3, 70, 5):
                for py1 in range(py0 - 2, 90, 3):
                    want = any(((r >> BAND_SHIFT) % n_bands) == band for r in range(py0, py1 + 1))
                    _set_rows(py0, py1, n_bands, rows)
                    assert _in_band(rows, band, n_bands) == want, (n_bands, band, py0, py1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(positions=np.zeros((3, 4), np.float64)), "positions"),
        (dict(positions=np.zeros((3, 3), np.float32)), "positions"),
        (dict(triangles=np.zeros((1, 3), np.int64)), "triangles"),
        (dict(triangles=np.array([[0, 1, 5]], np.int32)), "triangles"),
        (dict(cull="back"), "cull"),
        (dict(depth_test="greater"), "depth_test"),
        (dict(depth="vulkan"), "depth"),
        (dict(clip_planes=np.zeros((9, 4))), "clip_planes"),
        (dict(clip_planes=[np.nan, 0, 0, 0]), "clip_planes"),
        (dict(scissor=(0, 0, 1)), "scissor"),
        (dict(size=(0, 4)), "width"),
    ],
)
def test_bad_input_names_the_argument(kwargs, match):
    args = dict(positions=np.zeros((3, 4), np.float32), triangles=np.array([[0, 1, 2]], np.int32), size=(4, 4))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        rasterize(args.pop("positions"), args.pop("triangles"), args.pop("size"), **args)


def test_scatter_rows_puts_channel_rows_at_flat_pixels():
    from softpond.raster import scatter_rows

    rng = np.random.default_rng(3)
    pixels = rng.choice(50, 20, replace=False).astype(np.int64)
    rows = rng.random((3, 20))  # float64 rows into a float32 image: rounded once, like assignment
    dst = np.zeros((50, 3), np.float32)
    scatter_rows(dst, pixels, rows)
    expect = np.zeros((50, 3), np.float32)
    expect[pixels] = rows.T
    np.testing.assert_array_equal(dst, expect)
    one = np.zeros((50, 1), np.float32)
    scatter_rows(one, pixels, rows[0])  # a (P,) row for a one-channel stage
    np.testing.assert_array_equal(one[pixels, 0], rows[0].astype(np.float32))
    with pytest.raises(ValueError, match="dst must have shape"):
        scatter_rows(np.zeros((50, 2), np.float32), pixels, rows)
    with pytest.raises(ValueError, match="out of range"):
        scatter_rows(dst, np.array([0, 50]), rows[:, :2])


def test_pixels_by_range_is_pixels_of_for_each_range_in_one_pass():
    """One pass over the buffer gives every range's pixels, in row-major order, as pixels_of
    does range by range; empty ranges and ids outside all ranges included."""
    from softpond.raster import pixels_by_range, pixels_of

    rng = np.random.default_rng(3)
    tri_id = rng.integers(-1, 50, size=(37, 53)).astype(np.int32)
    vis = Visibility(tri_id, np.zeros((37, 53, 2), np.float32), np.ones((37, 53), np.float32))
    bounds = [0, 7, 7, 20, 49]  # an empty range; ids 49 are in none
    got = pixels_by_range(vis, bounds)
    assert len(got) == 4
    for r, px in enumerate(got):
        want = pixels_of(vis, bounds[r], bounds[r + 1] - bounds[r])
        assert px.dtype == np.int64 and np.array_equal(px, want), r
    with pytest.raises(ValueError, match="bounds"):
        pixels_by_range(vis, [5, 3])


def test_filled_is_np_full_for_scalars_and_rows():
    from softpond.raster import filled

    for shape, value, dtype in (((5, 7, 2), 0.5, np.float32), ((4, 4), -1, np.int32), ((6, 3), (1, 2, 3), np.float32),
                                ((70000,), 2.5, np.float32), ((0, 3), (1, 1, 1), np.float32)):
        got = filled(shape, value, dtype)
        want = np.empty(shape, dtype)
        want[...] = value
        assert got.dtype == dtype and got.shape == want.shape and np.array_equal(got, want)
    with pytest.raises(ValueError, match="value"):
        filled((4, 3), (1, 2), np.float32)
