"""Tests of softpond.texture: mip chain, addressing, filtering, LOD, projective uv, validation."""

from __future__ import annotations

import zlib

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from softpond.texture import (
    Texture,
    compute_lod,
    mip_chain,
    projective_uv,
    projective_uv_bounds,
    sample,
    sample_projective,
)

# D3D address mode -> scipy.ndimage mode (reflect = half-sample symmetric = D3D MIRROR)
SCIPY_MODE = {
    "wrap": "grid-wrap", "clamp": "nearest", "mirror": "reflect", "border": "grid-constant"
}


def _rand_tex(rng, h, w, c, mipmaps=True):
    return Texture(rng.random((h, w, c), dtype=np.float32), mipmaps=mipmaps)


def _scipy_bilinear(level, uv, mode, border=None):
    """Reference: map_coordinates(order=1) with the sampler's own float32 coordinates."""
    h, w, c = level.shape
    if mode == "wrap":  # the sampler drops whole repeats first (exact in float32)
        uv = uv - np.floor(uv)
    col = (uv[:, 0] * np.float32(w) - np.float32(0.5)).astype(np.float64)
    row = (uv[:, 1] * np.float32(h) - np.float32(0.5)).astype(np.float64)
    out = np.empty((uv.shape[0], c))
    for ch in range(c):
        cval = 0.0 if border is None else border[ch]
        out[:, ch] = ndimage.map_coordinates(
            level[:, :, ch].astype(np.float64), [row, col], order=1, mode=SCIPY_MODE[mode],
            cval=cval, prefilter=False,
        )
    return out


# --------------------------------------------------------------------------- texture / mips


def test_uint8_is_unorm_and_float_is_kept():
    t = Texture(np.array([[[0, 255, 51]]], dtype=np.uint8), mipmaps=False)
    assert t.levels[0].dtype == np.float32
    np.testing.assert_array_equal(t.levels[0][0, 0], np.float32([0.0, 1.0, 0.2]))
    data = np.random.default_rng(0).random((3, 5, 2), dtype=np.float32)
    t = Texture(data, mipmaps=False, name="x")
    np.testing.assert_array_equal(t.levels[0], data)
    assert (t.width, t.height, t.channels, t.name, t.nlevels) == (5, 3, 2, "x", 1)
    assert t.levels[0].flags.c_contiguous


def test_levels_are_read_only():
    t = Texture(np.zeros((4, 4, 1), np.float32))
    with pytest.raises(ValueError):
        t.levels[0][0, 0, 0] = 1.0


@pytest.mark.parametrize(
    "h,w,sizes",
    [
        (8, 16, [(8, 16), (4, 8), (2, 4), (1, 2), (1, 1)]),
        (5, 7, [(5, 7), (2, 3), (1, 1)]),
        (1, 5, [(1, 5), (1, 2), (1, 1)]),
        (13, 6, [(13, 6), (6, 3), (3, 1), (1, 1)]),
        (1, 1, [(1, 1)]),
    ],
)
def test_mip_sizes_down_to_1x1(h, w, sizes):
    t = Texture(np.zeros((h, w, 3), np.float32))
    assert [lv.shape[:2] for lv in t.levels] == sizes
    assert list(t.widths) == [s[1] for s in sizes] and list(t.heights) == [s[0] for s in sizes]
    assert all(lv.dtype == np.float32 and lv.flags.c_contiguous for lv in t.levels)


def test_power_of_two_mips_are_exact_2x2_means():
    rng = np.random.default_rng(1)
    levels = mip_chain(rng.random((16, 32, 3), dtype=np.float32))
    assert len(levels) == 6
    for src, dst in zip(levels[:-1], levels[1:]):
        s = src.astype(np.float64)
        if s.shape[0] >= 2:
            a, b = s[0::2, 0::2], s[0::2, 1::2]
            c, d = s[1::2, 0::2], s[1::2, 1::2]
            expect = (0.25 * ((a + b) + (c + d))).astype(np.float32)
        else:  # 1 x 2 -> 1 x 1: the pair mean
            expect = (0.5 * (s[:, 0::2] + s[:, 1::2])).astype(np.float32)
        np.testing.assert_array_equal(dst, expect)


@pytest.mark.parametrize("shape", [(16, 16), (5, 7), (9, 3), (13, 6), (1, 11), (17, 1), (6, 10)])
def test_mips_preserve_the_mean(shape):
    rng = np.random.default_rng(2)
    levels = mip_chain(rng.random(shape + (2,), dtype=np.float32))
    m0 = levels[0].astype(np.float64).mean(axis=(0, 1))
    for lv in levels[1:]:
        np.testing.assert_allclose(lv.astype(np.float64).mean(axis=(0, 1)), m0, atol=1e-6)


def test_odd_size_rule_5_to_2():
    row = np.array([1.0, 2.0, 4.0, 8.0, 16.0], dtype=np.float32)[None, :, None]
    lv1 = mip_chain(row)[1]
    expect = np.float32([(2 * 1 + 2 * 2 + 4) / 5, (4 + 2 * 8 + 2 * 16) / 5])
    np.testing.assert_allclose(lv1[0, :, 0], expect, rtol=1e-7)
    # 3 -> 1: plain average of the three
    lv = mip_chain(np.float32([[3.0], [6.0], [9.0]])[:, :, None])[1]
    np.testing.assert_allclose(lv[0, 0, 0], 6.0, rtol=1e-7)


def test_mipmaps_false_keeps_level0_only():
    t = Texture(np.ones((8, 8, 1), np.float32), mipmaps=False)
    assert t.nlevels == 1


# --------------------------------------------------------------------------- bilinear vs scipy


@pytest.mark.parametrize("address", ["wrap", "clamp", "mirror", "border"])
@pytest.mark.parametrize("shape", [(8, 8, 3), (7, 12, 2), (1, 5, 1), (16, 3, 4)])
def test_bilinear_matches_scipy(address, shape):
    rng = np.random.default_rng(zlib.crc32(repr((address, shape)).encode()))
    t = _rand_tex(rng, *shape)
    uv = (rng.random((2000, 2)) * 5.0 - 2.0).astype(np.float32)  # includes far outside [0, 1]
    uv[:50] = rng.integers(-8, 9, size=(50, 2)) / np.float32(8.0)  # texel edges and centres
    border = tuple(rng.random(shape[2])) if address == "border" else None
    got = sample(t, uv, address=address, border_color=border)
    assert got.dtype == np.float32 and got.shape == (uv.shape[0], shape[2])
    ref = _scipy_bilinear(t.levels[0], uv, address, border)
    np.testing.assert_allclose(got, ref, atol=1e-6, rtol=0)


def test_bilinear_float64_uv_is_cast():
    rng = np.random.default_rng(3)
    t = _rand_tex(rng, 8, 8, 3)
    uv = rng.random((100, 2))
    np.testing.assert_array_equal(sample(t, uv), sample(t, uv.astype(np.float32)))


def test_bilinear_texel_centre_returns_texel():
    rng = np.random.default_rng(4)
    t = _rand_tex(rng, 6, 10, 3)
    j, i = np.mgrid[0:6, 0:10]
    uv = np.stack([(i + 0.5) / 10, (j + 0.5) / 6], -1).reshape(-1, 2).astype(np.float32)
    got = sample(t, uv, address="clamp")
    np.testing.assert_allclose(got, t.levels[0].reshape(-1, 3), atol=1e-6)


def test_address_pair():
    data = np.arange(4, dtype=np.float32)[None, :, None] * np.ones((4, 1, 1), np.float32)
    data = data + 10 * np.arange(4, dtype=np.float32)[:, None, None]  # value = col + 10 row
    t = Texture(data, mipmaps=False)
    uv = np.float32([[-0.125, 1.375], [1.125, -0.25]])  # col -1 / row 5; col 4 / row -1
    got = sample(t, uv, filter="nearest", address=("wrap", "clamp"))[:, 0]
    np.testing.assert_array_equal(got, [3 + 30, 0 + 0])
    got = sample(t, uv, filter="nearest", address=["clamp", "mirror"])[:, 0]
    np.testing.assert_array_equal(got, [0 + 20, 3 + 0])


# --------------------------------------------------------------------------- nearest, addressing


def test_nearest_picks_floor_u_times_w():
    rng = np.random.default_rng(5)
    t = _rand_tex(rng, 5, 7, 2)
    uv = rng.random((500, 2)).astype(np.float32)
    i = np.floor(uv[:, 0] * np.float32(7)).astype(int)
    j = np.floor(uv[:, 1] * np.float32(5)).astype(int)
    np.testing.assert_array_equal(sample(t, uv, filter="nearest"), t.levels[0][j, i])
    # exactly on texel edges: u = 2/7 -> texel 2 (not 1)
    e = np.float32([[0.25, 0.0], [0.2499, 0.0]])
    t4 = Texture(np.arange(4, dtype=np.float32)[None, :, None], mipmaps=False)
    np.testing.assert_array_equal(sample(t4, e, filter="nearest")[:, 0], [1.0, 0.0])


def test_nearest_address_modes_by_hand():
    t = Texture(np.arange(4, dtype=np.float32)[None, :, None], mipmaps=False)  # 1x4: 0 1 2 3
    u = np.float32([-0.01, -0.3, 1.1, 1.3, 2.1, -1.1, 0.6])
    uv = np.stack([u, np.full_like(u, 0.5)], -1)
    # u*W floors:      -1    -2   4    5    8    -5   2
    cases = {
        "wrap": [3, 2, 0, 1, 0, 3, 2],
        "clamp": [0, 0, 3, 3, 3, 0, 2],
        "mirror": [0, 1, 3, 2, 0, 3, 2],  # period 8: 0 1 2 3 3 2 1 0
        "border": [9, 9, 9, 9, 9, 9, 2],
    }
    for mode, expect in cases.items():
        got = sample(t, uv, filter="nearest", address=mode, border_color=(9.0,))[:, 0]
        np.testing.assert_array_equal(got, np.float32(expect), err_msg=mode)


def test_bilinear_mirror_and_border_by_hand():
    t = Texture(np.float32([0, 1, 2, 3])[None, :, None], mipmaps=False)
    u = np.float32([1.0, 1.125, 0.0, -0.125, 1.25, -0.0625, -0.3125])
    uv = np.stack([u, np.full_like(u, 0.5)], -1)
    # x = 4u - 0.5:  3.5   4.0    -0.5   -1.0    4.5    -0.75    -1.75
    mirror = sample(t, uv, address="mirror")[:, 0]
    # mirror texels: ... 1 0 | 0 1 2 3 | 3 2 ...; x=-1.75: texels -2 -> 1, -1 -> 0, a = .25
    np.testing.assert_allclose(mirror, [3.0, 3.0, 0.0, 0.0, 2.5, 0.0, 0.75], atol=1e-7)
    border = sample(t, uv, address="border", border_color=(10.0, 0, 0, 0))[:, 0]
    # x=3.5: .5*3+.5*10; x=4: texel 4 = border; x=-.5: .5*10+.5*0; x=-1: border;
    # x=4.5: border both; x=-.75: .75*10 + .25*0; x=-1.75: border both
    np.testing.assert_allclose(border, [6.5, 10.0, 5.0, 10.0, 10.0, 7.5, 10.0], atol=1e-6)


def test_border_colour_length_4_for_fewer_channels():
    t = Texture(np.zeros((2, 2, 2), np.float32), mipmaps=False)
    got = sample(t, np.float32([[5.0, 5.0]]), address="border", border_color=(0.25, 0.5, 0.75, 1))
    np.testing.assert_array_equal(got, [[0.25, 0.5]])


@settings(max_examples=60, deadline=None)
@given(
    u=st.floats(-50, 50, width=32),
    v=st.floats(-50, 50, width=32),
    mode=st.sampled_from(["wrap", "clamp", "mirror"]),
)
def test_bilinear_is_a_convex_combination(u, v, mode):
    data = np.linspace(0.1, 0.9, 3 * 5 * 2, dtype=np.float32).reshape(3, 5, 2)
    t = Texture(data, mipmaps=False)
    got = sample(t, np.float32([[u, v]]), address=mode)
    assert np.all(got >= data.min(axis=(0, 1)) - 1e-6)
    assert np.all(got <= data.max(axis=(0, 1)) + 1e-6)


# --------------------------------------------------------------------------- small / odd textures


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 1, 4), (3, 5, 3), (7, 1, 2)])
@pytest.mark.parametrize("filt", ["nearest", "bilinear", "trilinear"])
def test_tiny_and_npot_textures_sample(shape, filt):
    rng = np.random.default_rng(6)
    t = _rand_tex(rng, *shape)
    uv = (rng.random((64, 2)) * 3 - 1).astype(np.float32)
    kw = {}
    if filt == "trilinear":
        kw = {"uv_dx": np.full_like(uv, 0.7), "uv_dy": np.full_like(uv, 0.1)}
    got = sample(t, uv, filter=filt, **kw)
    assert got.shape == (64, shape[2]) and np.isfinite(got).all()
    if shape[:2] == (1, 1):
        np.testing.assert_array_equal(got, np.broadcast_to(t.levels[0][0, 0], got.shape))


def test_empty_uv():
    t = Texture(np.zeros((2, 2, 3), np.float32))
    assert sample(t, np.zeros((0, 2), np.float32)).shape == (0, 3)


# --------------------------------------------------------------------------- LOD / trilinear


def _derivs(n, rho_u, rho_v_y, w, h):
    """uv_dx moves rho_u texels along u; uv_dy moves rho_v_y texels along v."""
    dx = np.zeros((n, 2), np.float32)
    dy = np.zeros((n, 2), np.float32)
    dx[:, 0] = rho_u / w
    dy[:, 1] = rho_v_y / h
    return dx, dy


@pytest.fixture(scope="module")
def tri_setup():
    rng = np.random.default_rng(7)
    t = _rand_tex(rng, 32, 64, 3)  # 7 levels: 64x32 ... 1x1
    uv = (rng.random((300, 2)) * 3 - 1).astype(np.float32)
    levels = [Texture(lv, mipmaps=False) for lv in t.levels]
    return t, uv, levels


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_trilinear_at_power_of_two_scale_is_bilinear_of_level_k(tri_setup, k):
    t, uv, levels = tri_setup
    dx, dy = _derivs(len(uv), 2.0**k, 2.0 ** (k - 1), t.width, t.height)  # larger axis: 2^k
    np.testing.assert_array_equal(compute_lod(t, dx, dy), np.full(len(uv), k, np.float32))
    got = sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy)
    np.testing.assert_array_equal(got, sample(levels[k], uv))
    np.testing.assert_array_equal(got, sample(t, uv, lod=k))  # bilinear, mip point level k
    # the same scale measured along v of dy instead (non-square texture: H is used for v)
    dx2, dy2 = _derivs(len(uv), 2.0 ** (k - 1), 2.0**k, t.width, t.height)
    np.testing.assert_array_equal(sample(t, uv, filter="trilinear", uv_dx=dx2, uv_dy=dy2), got)


@pytest.mark.parametrize("k", [0, 2, 4])
def test_trilinear_half_octave_is_5050_blend(tri_setup, k):
    t, uv, levels = tri_setup
    dx, dy = _derivs(len(uv), 2.0 ** (k + 0.5), 0.0, t.width, t.height)
    np.testing.assert_allclose(compute_lod(t, dx, dy), k + 0.5, atol=1e-6)
    got = sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy)
    expect = 0.5 * sample(levels[k], uv).astype(np.float64) + 0.5 * sample(levels[k + 1], uv)
    np.testing.assert_allclose(got, expect, atol=1e-6)
    assert not np.allclose(got, sample(levels[k], uv), atol=1e-3)


def test_lod_bias_shifts_levels(tri_setup):
    t, uv, levels = tri_setup
    dx, dy = _derivs(len(uv), 4.0, 1.0, t.width, t.height)  # lambda = 2
    got = sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy, lod_bias=1.0)
    np.testing.assert_array_equal(got, sample(levels[3], uv))
    got = sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy, lod_bias=-0.5)
    expect = 0.5 * sample(levels[1], uv).astype(np.float64) + 0.5 * sample(levels[2], uv)
    np.testing.assert_allclose(got, expect, atol=1e-6)
    np.testing.assert_allclose(compute_lod(t, dx, dy, lod_bias=-0.5), 1.5, atol=0)
    # explicit lod + bias (SampleLevel with MipLODBias)
    np.testing.assert_array_equal(sample(t, uv, filter="trilinear", lod=1.0, lod_bias=2.0),
                                  sample(levels[3], uv))


def test_lod_clamps_and_magnification(tri_setup):
    t, uv, levels = tri_setup
    dx, dy = _derivs(len(uv), 0.25, 0.0, t.width, t.height)  # magnification: lambda -2 -> 0
    np.testing.assert_array_equal(compute_lod(t, dx, dy), 0.0)
    np.testing.assert_array_equal(compute_lod(t, dx, dy, clamp=False), -2.0)
    np.testing.assert_array_equal(
        sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy), sample(levels[0], uv)
    )
    zero = np.zeros_like(uv)
    assert np.all(compute_lod(t, zero, zero, clamp=False) == -np.inf)
    dx, dy = _derivs(len(uv), 1e6, 0.0, t.width, t.height)  # beyond the last level
    np.testing.assert_array_equal(compute_lod(t, dx, dy), np.float32(t.nlevels - 1))
    np.testing.assert_array_equal(
        sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy), sample(levels[-1], uv)
    )


def test_per_pixel_lod_and_mip_point_rounding(tri_setup):
    t, uv, levels = tri_setup
    lod = np.float32([0.4, 0.5, 1.49, 2.6, 99.0, -3.0] * 50)
    got = sample(t, uv, filter="nearest", lod=lod)
    expect_level = [0, 1, 1, 3, t.nlevels - 1, 0] * 50
    for p in range(12):
        ref = sample(levels[expect_level[p]], uv[p : p + 1], filter="nearest")
        np.testing.assert_array_equal(got[p : p + 1], ref)


def test_nearest_and_bilinear_ignore_derivatives(tri_setup):
    t, uv, levels = tri_setup
    dx, dy = _derivs(len(uv), 8.0, 8.0, t.width, t.height)
    for filt in ("nearest", "bilinear"):
        got = sample(t, uv, filter=filt, uv_dx=dx, uv_dy=dy, lod_bias=1.0)
        np.testing.assert_array_equal(got, sample(levels[0], uv, filter=filt))


def test_trilinear_without_mips_is_bilinear():
    rng = np.random.default_rng(8)
    t = _rand_tex(rng, 16, 16, 3, mipmaps=False)
    uv = rng.random((100, 2)).astype(np.float32)
    dx, dy = _derivs(100, 8.0, 8.0, 16, 16)
    got = sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy)
    np.testing.assert_array_equal(got, sample(t, uv))


# --------------------------------------------------------------------------- quantized weights


def test_quantized_weights_on_256_grid():
    ramp = Texture(np.float32([0.0, 1.0])[None, :, None], mipmaps=False)
    rng = np.random.default_rng(9)
    u = (0.25 + 0.5 * rng.random(2000)).astype(np.float32)  # between the two texel centres
    uv = np.stack([u, np.full_like(u, 0.5)], -1)
    q = sample(ramp, uv, address="clamp", quantize_weights=True)[:, 0].astype(np.float64)
    np.testing.assert_array_equal(q * 256, np.round(q * 256))
    exact = sample(ramp, uv, address="clamp")[:, 0].astype(np.float64)
    assert len(np.unique(q)) < len(np.unique(exact))
    assert np.max(np.abs(q - exact)) <= 1 / 512 + 1e-7
    # a texel difference of 0.5: error at most 1/512 of it
    ramp2 = Texture(np.float32([0.25, 0.75])[None, :, None], mipmaps=False)
    q2 = sample(ramp2, uv, address="clamp", quantize_weights=True)[:, 0].astype(np.float64)
    e2 = sample(ramp2, uv, address="clamp")[:, 0].astype(np.float64)
    assert np.max(np.abs(q2 - e2)) <= 0.5 / 512 + 1e-7
    # carry: x = 2u - 0.5 = 0.999 rounds to 1.0 -> the next texel pair, weight 0 -> texel 1
    carry = sample(ramp, np.float32([[0.7495, 0.5]]), address="clamp", quantize_weights=True)
    assert carry[0, 0] == 1.0
    # along v too
    vramp = Texture(np.float32([0.0, 1.0])[:, None, None], mipmaps=False)
    qv = sample(vramp, uv[:, ::-1].copy(), address="clamp", quantize_weights=True)[:, 0]
    np.testing.assert_array_equal(qv * 256, np.round(qv.astype(np.float64) * 256))


# --------------------------------------------------------------------------- projective uv


def test_projective_uv():
    clip = np.float64(
        [[0, 0, 0.3, 1], [1, 1, 0.5, 1], [-1, -1, 0.2, 1], [2, 2, 1, 2], [-3, 3, 0, 3],
         [0.5, -0.5, 0, 0.5]]
    )
    uv = projective_uv(clip)
    assert uv.dtype == np.float32 and uv.shape == (6, 2)
    expect = np.float32([[0.5, 0.5], [1, 0], [0, 1], [1, 0], [0, 0], [1, 1]])
    np.testing.assert_array_equal(uv, expect)
    rng = np.random.default_rng(10)
    t = _rand_tex(rng, 8, 8, 3)
    np.testing.assert_array_equal(sample_projective(t, clip, address="clamp"),
                                  sample(t, uv, address="clamp"))


# --------------------------------------------------------------------------- validation


@pytest.fixture(scope="module")
def small_tex():
    return Texture(np.zeros((4, 4, 3), np.float32))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"uv": np.zeros(3, np.float32)}, r"uv must have shape \(P, 2\), got \(3,\)"),
        ({"uv": np.zeros((3, 3), np.float32)}, r"uv must have shape \(P, 2\)"),
        ({"uv": np.zeros((3, 2), np.int32)}, "uv must be a float array"),
        ({"uv": np.float32([[np.nan, 0]])}, "uv must be finite"),
        ({"filter": "cubic"}, "filter must be one of"),
        ({"address": "repeat"}, r"address \(address_u\) must be one of"),
        ({"address": ("wrap", "bogus")}, r"address \(address_v\) must be one of"),
        ({"address": ("wrap", "clamp", "mirror")}, "address must be one of"),
        ({"border_color": (1.0, 2.0)}, "border_color must be"),
        ({"filter": "trilinear"}, "needs lod or both uv_dx and uv_dy"),
        ({"filter": "trilinear", "uv_dx": np.zeros((3, 2), np.float32)}, "uv_dy is required"),
        ({"filter": "trilinear", "uv_dx": np.zeros((2, 2), np.float32),
          "uv_dy": np.zeros((2, 2), np.float32)}, r"uv_dx must have shape \(3, 2\)"),
        ({"filter": "trilinear", "uv_dx": np.zeros((3, 2), np.float32),
          "uv_dy": np.zeros((3,), np.float32)}, r"uv_dy must have shape \(P, 2\)"),
        ({"uv_dx": np.zeros((3, 2), np.float32), "uv_dy": np.zeros((4, 2), np.float32)},
         r"uv_dy must have shape \(3, 2\) like uv_dx"),
        ({"uv_dy": np.zeros((3, 2), np.float32)}, "uv_dx is required"),
        ({"lod": np.zeros(5, np.float32)}, r"lod must have shape \(\) or \(3,\)"),
        ({"lod": "high"}, "lod must be a real number"),
        ({"lod": 1.0, "uv_dx": np.zeros((3, 2), np.float32)}, "lod and uv_dx/uv_dy are exclusive"),
        ({"lod_bias": float("inf"), "lod": 0.0}, "lod_bias must be finite"),
        ({"quantize_weights": 1}, "quantize_weights must be a bool"),
    ],
)
def test_sample_value_errors(small_tex, kwargs, match):
    kw = dict(kwargs)
    uv = kw.pop("uv", np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match=match):
        sample(small_tex, uv, **kw)


def test_other_value_errors(small_tex):
    with pytest.raises(ValueError, match="tex must be a softpond.texture.Texture"):
        sample(np.zeros((4, 4, 3)), np.zeros((1, 2), np.float32))
    msg = r"data must have shape \(H, W, C\) with C in 1..16, got \(4, 4, 17\)"
    with pytest.raises(ValueError, match=msg):
        Texture(np.zeros((4, 4, 17), np.float32))
    with pytest.raises(ValueError, match=r"data must have shape \(H, W, C\)"):
        Texture(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match=r"data must be uint8 \(UNORM\) or float, got dtype int16"):
        Texture(np.zeros((4, 4, 3), np.int16))
    with pytest.raises(ValueError, match="data must be at least 1x1"):
        Texture(np.zeros((0, 4, 3), np.float32))
    with pytest.raises(ValueError, match="data must be finite"):
        Texture(np.full((2, 2, 1), np.inf, np.float32))
    with pytest.raises(ValueError, match="mipmaps must be a bool"):
        Texture(np.zeros((2, 2, 1), np.float32), mipmaps="yes")
    with pytest.raises(ValueError, match=r"clip must have shape \(P, 4\), got \(3, 3\)"):
        projective_uv(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="clip must be finite with w != 0"):
        projective_uv(np.float64([[0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="clip must be a float array"):
        projective_uv(np.zeros((1, 4), np.int64))
    with pytest.raises(ValueError, match=r"uv_dy must have shape \(2, 2\) like uv_dx"):
        compute_lod(small_tex, np.zeros((2, 2), np.float32), np.zeros((3, 2), np.float32))


# --------------------------------------------------------------------------- determinism


def test_same_call_same_bits_any_thread_count():
    rng = np.random.default_rng(11)
    t = _rand_tex(rng, 33, 47, 3)
    uv = (rng.random((5000, 2)) * 4 - 2).astype(np.float32)
    dx = (rng.standard_normal((5000, 2)) * 0.05).astype(np.float32)
    dy = (rng.standard_normal((5000, 2)) * 0.05).astype(np.float32)
    calls = [
        lambda: sample(t, uv),
        lambda: sample(t, uv, filter="nearest", address="mirror"),
        lambda: sample(t, uv, filter="trilinear", uv_dx=dx, uv_dy=dy, address="border",
                       quantize_weights=True),
        lambda: compute_lod(t, dx, dy),
    ]
    first = [f() for f in calls]
    for f, a in zip(calls, first):
        np.testing.assert_array_equal(f().view(np.uint32), a.view(np.uint32))
    n = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        for f, a in zip(calls, first):
            np.testing.assert_array_equal(f().view(np.uint32), a.view(np.uint32))
    finally:
        numba.set_num_threads(n)
    t2 = Texture(t.levels[0])
    for a, b in zip(t.levels, t2.levels):
        np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))


@pytest.mark.parametrize("address", ["wrap", "clamp", "mirror"])
@pytest.mark.parametrize("filt", ["bilinear", "trilinear"])
def test_fast_kernel_gives_the_general_kernels_bits(address, filt):
    """The common-case kernel (no border, no quantization) must equal the general one."""
    from softpond.texture import sampler as S

    rng = np.random.default_rng(11)
    t = _rand_tex(rng, 37, 64, 3)
    uv = (rng.random((3000, 2)) * 6.0 - 2.0).astype(np.float32)
    dx = (rng.random((3000, 2)) * 0.05).astype(np.float32)
    dy = (rng.random((3000, 2)) * 0.05).astype(np.float32)
    au = av = S.ADDRESS_MODES[address]
    tri = filt == "trilinear"
    lod = S.compute_lod(t, dx, dy) if tri else np.zeros(1, np.float32)
    args = (t.packed, t.offsets, t.widths, t.heights, t.channels, uv, lod, np.float32(0.3), tri, au, av)
    fast = S._linear_fast_kernel(*args)
    general = S._linear_kernel(*args, False, np.zeros(3, np.float32))
    assert fast.tobytes() == general.tobytes()


def test_lod_log2_is_accurate_and_exact_at_powers_of_two():
    """The LOD's float32 log2 (``sampler._half_log2``) against numpy's float64 log2."""
    from softpond.texture.sampler import _half_log2

    rng = np.random.default_rng(7)
    x = np.concatenate([
        np.float32(2.0) ** np.arange(-149, 128, dtype=np.float32),  # subnormals to the largest power
        (rng.random(3000) * 10.0 ** rng.uniform(-44, 38, 3000)).astype(np.float32),
    ])
    x = x[np.isfinite(x) & (x > 0)]
    got = np.array([_half_log2(v) for v in x], dtype=np.float64)
    np.testing.assert_allclose(got, 0.5 * np.log2(x.astype(np.float64)), rtol=0, atol=4e-6)
    powers = np.float32(2.0) ** np.arange(-149, 128, dtype=np.float32)
    assert all(_half_log2(p) == np.float32(0.5 * k) for p, k in zip(powers, range(-149, 128)))
    assert _half_log2(np.float32(0.0)) == -np.inf and _half_log2(np.float32(np.inf)) == np.inf
    assert _half_log2(np.float32(np.nan)) == -np.inf  # no footprint: the LOD clamps to level 0


# ---------------------------------------------------------------------------- samplers as data


@pytest.mark.parametrize("kwargs, needle", [
    (dict(filter="anisotropic"), "filter"),
    (dict(address="repeat"), "address"),
    (dict(address=("wrap", "bogus")), "address"),
    (dict(lod_bias=float("nan")), "lod_bias"),
    (dict(border_color=(0, 0, 0)), "border_color"),
    (dict(border_color=(0, 0, float("inf"), 1)), "border_color"),
])
def test_a_sampler_is_validated_when_made(kwargs, needle):
    from softpond.texture import Sampler

    with pytest.raises(ValueError, match=needle):
        Sampler(**kwargs)


def test_a_sampler_samples_as_its_state_says():
    from softpond.texture import Sampler

    rng = np.random.default_rng(4)
    tex = Texture(rng.random((16, 8, 3), dtype=np.float32), mipmaps=True)
    uv = rng.uniform(-1.5, 2.5, (200, 2)).astype(np.float32)
    d = rng.uniform(-0.2, 0.2, (200, 2)).astype(np.float32)
    s = Sampler("trilinear", ("mirror", "border"), -0.5, (0.25, 0.5, 0.75, 1.0))
    assert s.address == ("mirror", "border") and Sampler(address="clamp").address == ("clamp", "clamp")
    got = s.sample(tex, uv, uv_dx=d, uv_dy=d[:, ::-1])
    want = sample(tex, uv, filter="trilinear", address=("mirror", "border"), border_color=(0.25, 0.5, 0.75),
                  uv_dx=d, uv_dy=d[:, ::-1], lod_bias=-0.5)
    assert np.array_equal(got, want)
    assert s.describe()["address_v"] == "border"


def test_every_texture_of_the_scene_has_its_sampler():
    from softpond.scene import default_scene
    from softpond.scene.samplers import samplers

    scene = default_scene()
    table = samplers(scene.render)
    # the uses: every texture by its name, the water's and the maps', and "textured" (every mesh's own)
    uses = {"wave_map0", "wave_map1", "bias_map", "refraction_map", "reflection_map", "textured"}
    assert set(scene.textures) | uses == set(table)
    assert table["wave_map0"].filter == scene.render.wave_filter and table["refraction_map"].address == ("clamp", "clamp")


def test_a_unorm8_target_texture_is_the_copied_texture_without_the_copy():
    """The maps' textures read the render target itself: the same packed texels, levels and
    samples as a Texture built from it, and the target stays the caller's (writeable)."""
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (9, 13, 3)).astype(np.float32) / np.float32(255.0)
    t1, t2 = Texture(a, mipmaps=False), Texture.of_unorm8_target(a)
    for k in ("packed", "offsets", "heights", "widths"):
        assert np.array_equal(getattr(t1, k), getattr(t2, k)), k
    assert (t2.channels, t2.width, t2.height, t2.nlevels) == (t1.channels, t1.width, t1.height, t1.nlevels)
    assert np.shares_memory(t2.packed, a) and a.flags.writeable and not t2.packed.flags.writeable
    uv = rng.uniform(-0.2, 1.2, (500, 2)).astype(np.float32)
    assert (sample(t1, uv, filter="bilinear", address="clamp").tobytes()
            == sample(t2, uv, filter="bilinear", address="clamp").tobytes())
    with pytest.raises(ValueError, match="C-contiguous"):
        Texture.of_unorm8_target(a[:, ::2])


def test_projective_uv_bounds_are_the_bounds_of_projective_uv():
    """The maps' scissor takes the bounds of the water's projected uv from one pass
    (``projective_uv_bounds``): bit for bit the column minima and maxima of ``projective_uv``,
    for float32 and float64 clip positions (negative w too), and the same refusals."""
    rng = np.random.default_rng(3)
    for dtype in (np.float32, np.float64):
        clip = rng.normal(0.0, 3.0, (5000, 4)).astype(dtype)
        clip[:10, 3] = -np.abs(clip[:10, 3])
        uv = projective_uv(clip)
        want = np.stack([uv.min(axis=0), uv.max(axis=0)])
        got = projective_uv_bounds(clip)
        assert got.dtype == np.float32 and got.tobytes() == want.tobytes()
        assert projective_uv_bounds(clip[::7]).tobytes() == np.stack(
            [projective_uv(clip[::7]).min(axis=0), projective_uv(clip[::7]).max(axis=0)]).tobytes()
    for bad in (np.float64([[0, 0, 0, 0]]), np.float32([[1, 2, np.nan, 1]]), np.float32([[np.inf, 0, 0, 1]])):
        with pytest.raises(ValueError, match="clip must be finite with w != 0"):
            projective_uv_bounds(bad)
    for other in (np.float16, np.longdouble):  # the kernel's two dtypes, else the reference's result
        clip = rng.normal(0.0, 3.0, (50, 4)).astype(other)
        uv = projective_uv(clip)
        assert projective_uv_bounds(clip).tobytes() == np.stack([uv.min(axis=0), uv.max(axis=0)]).tobytes()
        with pytest.raises(ValueError, match="clip must be finite with w != 0"):
            projective_uv_bounds(np.zeros((1, 4), other))
    with pytest.raises(ValueError, match=r"clip must have shape \(P, 4\)"):
        projective_uv_bounds(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="clip must be a float array"):
        projective_uv_bounds(np.zeros((1, 4), np.int64))


@pytest.mark.parametrize("channels", [1, 3, 4, 9])
def test_linear_block_is_the_sampler(channels):
    """The compiled shaders sample a chunk of pixels at a time (``sampler.linear_block``: taps
    gathered apart, blends in SIMD): bit for bit the sampler's own linear filter, bilinear and
    trilinear, in every unbordered address mode, at coordinates inside, across and far outside
    the texture, at integer and fractional LODs (and a block whose pixels all have one level,
    which gathers one), for any channel count and a block size that does not divide the pixel
    count."""
    from softpond.texture.sampler import ADDRESS_MODES, LINEAR_BLOCK, linear_block

    rng = np.random.default_rng(channels)
    tex = Texture(rng.uniform(0.0, 1.0, (37, 53, channels)).astype(np.float32))
    n = 7 * LINEAR_BLOCK + 5
    u = np.concatenate([rng.uniform(-3.0, 4.0, n - 40), rng.uniform(-1e6, 1e6, 20), (np.arange(20) + 0.5) / 53]).astype(np.float32)
    v = np.concatenate([rng.uniform(-3.0, 4.0, n - 40), (np.arange(20) + 0.5) / 37, rng.uniform(-1e6, 1e6, 20)]).astype(np.float32)
    lmax = tex.nlevels - 1
    lam = rng.uniform(0.0, lmax, n).astype(np.float32)
    lam[::9] = np.floor(lam[::9])
    lam[::13] = lmax
    lam[LINEAR_BLOCK:2 * LINEAR_BLOCK] = np.floor(lam[LINEAR_BLOCK:2 * LINEAR_BLOCK])  # a block of one level each
    for filt in ("bilinear", "trilinear"):
        for address in (("wrap", "wrap"), ("clamp", "mirror"), ("mirror", "clamp")):
            want = sample(tex, np.stack([u, v], 1), filter=filt, address=address, lod=lam)
            got = np.full((channels, n), np.nan, np.float32)
            linear_block(tex.packed, tex.offsets, tex.widths, tex.heights, tex.channels, u, v, lam,
                         np.bool_(filt == "trilinear"), np.int64(ADDRESS_MODES[address[0]]),
                         np.int64(ADDRESS_MODES[address[1]]), got)
            assert got.T.tobytes() == np.ascontiguousarray(want).tobytes(), (filt, address)
