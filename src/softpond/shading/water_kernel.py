"""The water shader (paper §2.3-§4, ``shading.water.shade_water``) as one compiled kernel.

Per water pixel, in the reference's order: interpolation of the uv, the world position and the
clip position, the uv derivatives, the two wave-map lookups (the sampler's linear filter), the
averaged normal, Phong specular, projective coordinates, the ripple perturbation, the two map
lookups, the Fresnel weight and its falloffs, the final colour; the stages are written straight
into the frame's arrays. A chunk of pixels runs in four loops, and between them, over the whole
chunk at once, the two wave-map lookups, the two pows (``detmath.pow_s32_block``: ``pow_s32``'s
bits, vectorized), the two map lookups and the bias map's (``texture.sampler.linear_block``:
``linear_px``'s bits, its blends vectorized). Each pixel is written by one iteration, so the
bits do not depend on the thread count. ``supports`` names what falls back to the NumPy shader: float64
precision, a nearest-filtered wave map, the depth falloff.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import detmath, threads
from ..jit import njit, prange
from ..scene.samplers import samplers
from ..texture.sampler import ADDRESS_MODES, Sampler
from . import water as reference
from .kernel_common import (F32, FP_DUDX, FP_DUDY, FP_DVDX, FP_DVDY, FP_ROWS, FP_U, FP_US, FP_V, FP_VS, GATHER_ROWS,
                            LOOK_LOD, LOOK_ROWS, LOOK_U, LOOK_V, columns, corner, fmax, fmin, frag_args, interp, lod,
                            lookup, normalize, tex_args, uv_footprint_block)

CHUNK = 256
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_F2 = np.float32(2.0)
_HALF = np.float32(0.5)
_EPS = np.float32(1e-30)
# address modes, from the sampler's table, typed int64 as the sampler's functions take them
_WRAP = np.int64(ADDRESS_MODES["wrap"])
_CLAMP = np.int64(ADDRESS_MODES["clamp"])
_X, _Y, _Z, _W = np.int64(0), np.int64(1), np.int64(2), np.int64(3)  # columns, typed int64 as interp's others
_NO_MIPS = np.bool_(False)  # bilinear, typed bool (a literal False would be a second specialization)
# Step 6's murk blend and step 8 are the reference's own functions, compiled here for float32
# scalars: the formula is written once, in ``shading.water`` (tests/test_compiled.py holds the
# bits, tests/test_extending.py that no kernel restates them).
_murk_mix = njit(reference.murk_mix)
_final_mix = njit(reference.final_mix)
# The water stages the kernel writes, in the order of its ``stages`` tuple.
# Rows of the chunk's scratch between its loops (``_water_chunk``).
(_NX, _NY, _NZ, _S, _R_EYE, _C, _SPEC, _FRES, _EX, _EY, _EZ, _PU, _PV, _DU, _DV, _CX, _CY, _CW,
 _OR, _OG, _OB, _WT, _SR, _SG, _SB, _FR, _FG, _FB) = range(28)
_N_SCRATCH = 28
STAGES = ("wave_normal", "projected_uv", "perturbation", "refract_color", "reflect_color", "fresnel", "specular")


@njit
def _finite4(a, b, c, d):
    return np.isfinite(a) and np.isfinite(b) and np.isfinite(c) and np.isfinite(d)


@njit(parallel=True)
def _water_kernel(frags, wave0, wave1, refl, refr, bmap, u, map_lod, outs, stages, bad):
    """The arguments, each a flat record: ``frags`` the water's fragments (``kernel_common.Frags``, its
    ``cols`` the table column of the uv); the textures (``kernel_common.Tex``): the two wave maps, the
    reflection and refraction maps, the bias map (any texture where ``u.bias_map`` is off);
    ``u`` the frame's ``shading.uniforms.Water``; ``map_lod`` the two maps' LODs (``MapLod``);
    ``outs`` = (colour, mask); ``stages``: the seven stage arrays of ``STAGES`` ((0, 3) where
    not asked for); ``bad``: set where a lookup coordinate is not finite.

    Only the chunk loop is parallel; the chunk's body is its own (serial) function, which
    numba compiles once, outside the parfor passes (a third of the cold compile time). A parfor
    takes flat records only, and loses the writes to an array unpacked from a tuple (numba
    0.68): the outputs reach the chunk whole."""
    n = frags.pixels.shape[0]
    for ci in prange((n + CHUNK - 1) // CHUNK):
        _water_chunk(ci * CHUNK, min(n, ci * CHUNK + CHUNK), frags, wave0, wave1, refl, refr, bmap, u, map_lod, outs,
                     stages, bad)


@njit
def _water_chunk(start, stop, frags, wave0, wave1, refl, refr, bmap, u, map_lod, outs, stages, bad):
    """Pixels ``pixels[start:stop]`` (at most CHUNK) of ``_water_kernel``."""
    pixels, tri_id, bary, off, tris = frags.pixels, frags.tri_id, frags.bary, frags.off, frags.tris
    table, clip, cu = frags.table, frags.clip, frags.cols
    out, mask = outs
    st_normal, st_puv, st_pert, st_refr, st_refl, st_fres, st_spec = stages
    wave_tri = u.wave_trilinear
    ts = u.tex_scale
    w0_w, w0_h = np.float32(wave0.widths[0]), np.float32(wave0.heights[0])  # level 0's size
    w1_w, w1_h = np.float32(wave1.widths[0]), np.float32(wave1.heights[0])
    same_lod = w0_w == w1_w and w0_h == w1_h and wave0.lmax == wave1.lmax
    ex0, ey0, ez0 = u.eye
    lx, ly, lz = u.to_light
    n = stop - start
    t0 = np.empty((wave0.channels, CHUNK), dtype=np.float32)
    t1 = np.empty((wave1.channels, CHUNK), dtype=np.float32)
    tr = np.empty((refl.channels, CHUNK), dtype=np.float32)
    tf = np.empty((refr.channels, CHUNK), dtype=np.float32)
    tb = np.empty((bmap.channels, CHUNK), dtype=np.float32)
    # Per pixel, what the second loop needs of the first: the normal, the light term s, the
    # two pow bases and exponents' results, the eye vector; a flag for pixels skipped.
    sc = np.empty((_N_SCRATCH, CHUNK), dtype=np.float32)
    ok = np.empty(CHUNK, dtype=np.bool_)
    fine = np.empty(CHUNK, dtype=np.bool_)
    # The lookups' coordinates and LODs (``LOOK_*`` rows; 0, a valid lookup, where a pixel is
    # skipped): the chunk's lookups of a map run at once (sampler.linear_block, the sampler's
    # bits, its blends in SIMD). ``look0``, ``look1``: the wave maps', then the reflection and
    # refraction maps' (the same coordinates, each map's LOD), then ``look0`` the bias map's.
    look0 = np.empty((LOOK_ROWS, CHUNK), dtype=np.float32)
    look1 = np.empty((LOOK_ROWS, CHUNK), dtype=np.float32)
    # 1-2: the scrolling wave maps' coordinates and LODs: the uv footprint
    # (uv_footprint_block), then the LODs and the finiteness test in SIMD loops.
    gathered = np.empty((GATHER_ROWS, CHUNK), dtype=np.float32)
    fp = np.empty((FP_ROWS, CHUNK), dtype=np.float32)
    uv_footprint_block(frags, start, n, cu, ts, gathered, fp)
    for j in range(n):
        lam0 = _F0
        lam1 = _F0
        if wave_tri:
            lam0 = lod(fp[FP_DUDX, j], fp[FP_DVDX, j], fp[FP_DUDY, j], fp[FP_DVDY, j], w0_w, w0_h, u.lod_bias,
                       wave0.lmax)
            lam1 = lam0  # the second map's LOD is the first's where size and levels are
            if not same_lod:
                lam1 = lod(fp[FP_DUDX, j], fp[FP_DVDX, j], fp[FP_DUDY, j], fp[FP_DVDY, j], w1_w, w1_h, u.lod_bias,
                           wave1.lmax)
        look0[LOOK_LOD, j] = lam0
        look1[LOOK_LOD, j] = lam1
    for j in range(n):
        uu, vv = fp[FP_US, j], fp[FP_VS, j]
        use = (_finite4(uu, vv, fp[FP_DUDX, j], fp[FP_DVDX, j]) and np.isfinite(fp[FP_DUDY, j])
               and np.isfinite(fp[FP_DVDY, j]))
        ok[j] = use
        look0[LOOK_U, j] = uu + u.wave_offset0[0] if use else _F0
        look0[LOOK_V, j] = vv + u.wave_offset0[1] if use else _F0
        look1[LOOK_U, j] = uu + u.wave_offset1[0] if use else _F0
        look1[LOOK_V, j] = vv + u.wave_offset1[1] if use else _F0
        look0[LOOK_LOD, j] = look0[LOOK_LOD, j] if use else _F0
        look1[LOOK_LOD, j] = look1[LOOK_LOD, j] if use else _F0
    for j in range(n):
        if not ok[j]:
            bad[0] = 1
    lookup(wave0, look0, n, wave_tri, _WRAP, _WRAP, t0)  # the two wave maps
    lookup(wave1, look1, n, wave_tri, _WRAP, _WRAP, t1)
    # Loop 2: the averaged normal, 3 the bases of the two pows. Its gathers first (the world
    # position, and loop 3's clip position), then its arithmetic in a loop of its own, which
    # LLVM vectorizes; every pixel (a skipped one's values are defined and unused).
    for j in range(n):
        i0, i1, i2, b0, b1, b2 = corner(pixels[start + j], tri_id, bary, off, tris)
        sc[_EX, j] = interp(table, i0, i1, i2, b0, b1, b2, _X)
        sc[_EY, j] = interp(table, i0, i1, i2, b0, b1, b2, _Y)
        sc[_EZ, j] = interp(table, i0, i1, i2, b0, b1, b2, _Z)
        sc[_CX, j] = interp(clip, i0, i1, i2, b0, b1, b2, _X)
        sc[_CY, j] = interp(clip, i0, i1, i2, b0, b1, b2, _Y)
        sc[_CW, j] = interp(clip, i0, i1, i2, b0, b1, b2, _W)
    for j in range(n):
        nx = ((t0[0, j] * _F2 - _F1) + (t1[0, j] * _F2 - _F1)) * _HALF
        ny = ((t0[1, j] * _F2 - _F1) + (t1[1, j] * _F2 - _F1)) * _HALF
        nz = ((t0[2, j] * _F2 - _F1) + (t1[2, j] * _F2 - _F1)) * _HALF
        nx, ny, nz = normalize(nx, ny, nz, _EPS)
        # to the eye, in tangent space (x, -z, y)
        ex = ex0 - sc[_EX, j]
        ey = ey0 - sc[_EY, j]
        ez = ez0 - sc[_EZ, j]
        tx, ty, tz = normalize(ex, -ez, ey, _EPS)
        # 3: Phong specular's base
        ln = (lx * nx + ly * ny) + lz * nz
        rx = (_F2 * ln) * nx - lx
        ry = (_F2 * ln) * ny - ly
        rz = (_F2 * ln) * nz - lz
        sc[_R_EYE, j] = fmax((rx * tx + ry * ty) + rz * tz, _F0)
        sc[_S, j] = fmax(ln, _F0)
        sc[_C, j] = fmax((tx * nx + ty * ny) + tz * nz, _F0)  # 7: the Fresnel term's base
        sc[_NX, j] = nx
        sc[_NY, j] = ny
        sc[_NZ, j] = nz
        sc[_EX, j] = ex
        sc[_EY, j] = ey
        sc[_EZ, j] = ez
    # The two pows over the chunk at once: detmath.pow_s32_block, pow_s32's bits in SIMD.
    detmath.pow_s32_block(sc[_R_EYE, :n], u.spec_power, sc[_SPEC, :n])
    detmath.pow_s32_block(sc[_C, :n], u.refract_power, sc[_FRES, :n])
    # Loop 3: 4-6 projective coordinates, ripple, the maps' coordinates (arithmetic), then the
    # pixels whose coordinates are not finite.
    for j in range(n):  # the maps' LODs: one for all pixels
        look0[LOOK_LOD, j] = map_lod.reflection
        look1[LOOK_LOD, j] = map_lod.refraction
    for j in range(n):
        # 4: projective texture coordinates
        inv_w = _F1 / sc[_CW, j]
        pu = _HALF * (sc[_CX, j] * inv_w) + _HALF
        pv = np.float32(-0.5) * (sc[_CY, j] * inv_w) + _HALF
        # 5: ripple perturbation, v-edge modulation 1 - |v|^10 (detmath.ipow's order)
        av = np.abs(pv)
        a2 = _F1 * (av * av)
        a8 = (av * av) * (av * av)
        a8 = a8 * a8
        vpm = _F1 - a2 * a8
        du = sc[_NX, j] * u.ripple[0]
        dv = (sc[_NZ, j] * u.ripple[1]) * vpm
        # 6: the maps' coordinates (0, a valid lookup, where a pixel is skipped)
        lu = pu + du
        lv = pv + dv
        fine[j] = np.isfinite(lu) and np.isfinite(lv)
        use = ok[j] and fine[j]
        look0[LOOK_U, j] = lu if use else _F0
        look0[LOOK_V, j] = lv if use else _F0
        look1[LOOK_U, j] = look0[LOOK_U, j]
        look1[LOOK_V, j] = look0[LOOK_V, j]
        sc[_PU, j] = pu
        sc[_PV, j] = pv
        sc[_DU, j] = du
        sc[_DV, j] = dv
    for j in range(n):
        if ok[j] and not fine[j]:
            bad[0] = 1
            ok[j] = False
    # reflection, refraction: both at the same coordinates
    lookup(refl, look0, n, u.map_trilinear, _CLAMP, _CLAMP, tr)
    lookup(refr, look1, n, u.map_trilinear, _CLAMP, _CLAMP, tf)
    if u.bias_map:  # the bias map at the uv, bilinear level 0 (look0 free again: the lookups are done)
        for j in range(n):
            look0[LOOK_U, j] = _F0
            look0[LOOK_V, j] = _F0
            look0[LOOK_LOD, j] = _F0
            if ok[j]:
                if np.isfinite(fp[FP_U, j]) and np.isfinite(fp[FP_V, j]):
                    look0[LOOK_U, j] = fp[FP_U, j]
                    look0[LOOK_V, j] = fp[FP_V, j]
                else:
                    bad[0] = 1
                    ok[j] = False
        lookup(bmap, look0, n, _NO_MIPS, _CLAMP, _CLAMP, tb)
    # Loop 4: 7-8 Fresnel, colour (arithmetic only, every pixel), then the writes.
    for j in range(n):
        s = sc[_S, j]
        # zero where the light is behind the surface (s <= 0; a NaN s keeps the pow)
        spec_t = _F0 if s <= _F0 else sc[_SPEC, j]
        fr = tf[0, j]
        fg = tf[1, j]
        fb = tf[2, j]
        if u.murk > _F0:  # 6: the murk blend (water.murk_blend)
            fr = _murk_mix(fr, u.murk, u.murk_color[0])
            fg = _murk_mix(fg, u.murk, u.murk_color[1])
            fb = _murk_mix(fb, u.murk, u.murk_color[2])
        # 7: Fresnel weight
        bias = u.refract_bias
        if u.bias_map:
            bias = bias + u.bias_map_scale * tb[0, j]
        wt = bias + sc[_FRES, j]
        wt = fmin(fmax(wt, _F0), _F1)
        if u.distance_falloff > _F0:  # distance falloff
            ex = sc[_EX, j]
            ey = sc[_EY, j]
            ez = sc[_EZ, j]
            dist = np.sqrt((ex * ex + ey * ey) + ez * ez)
            wt = wt / (_F1 + u.distance_falloff * dist)
        # 8: lerp, material, lighting (water.water_color), channel by channel
        sr = spec_t * u.specular[0]
        sg = spec_t * u.specular[1]
        sb = spec_t * u.specular[2]
        d, a, ld, la, luna = u.diffuse, u.ambient, u.light_diffuse, u.light_ambient, u.luna_demo
        sc[_OR, j] = _final_mix(tr[0, j], fr, wt, s, sr, d[0], a[0], ld[0], la[0], luna)
        sc[_OG, j] = _final_mix(tr[1, j], fg, wt, s, sg, d[1], a[1], ld[1], la[1], luna)
        sc[_OB, j] = _final_mix(tr[2, j], fb, wt, s, sb, d[2], a[2], ld[2], la[2], luna)
        sc[_WT, j] = wt
        sc[_SR, j] = sr
        sc[_SG, j] = sg
        sc[_SB, j] = sb
        sc[_FR, j] = fr
        sc[_FG, j] = fg
        sc[_FB, j] = fb
    for j in range(n):
        if not ok[j]:
            continue
        q = pixels[start + j]
        out[q, 0] = sc[_OR, j]
        out[q, 1] = sc[_OG, j]
        out[q, 2] = sc[_OB, j]
        mask[q] = _F1
        if st_normal.shape[0]:  # each stage only where the frame asks for it
            st_normal[q, 0] = sc[_NX, j]
            st_normal[q, 1] = sc[_NY, j]
            st_normal[q, 2] = sc[_NZ, j]
        if st_puv.shape[0]:
            st_puv[q, 0] = sc[_PU, j]
            st_puv[q, 1] = sc[_PV, j]
        if st_pert.shape[0]:
            st_pert[q, 0] = sc[_DU, j]
            st_pert[q, 1] = sc[_DV, j]
        if st_refr.shape[0]:
            st_refr[q, 0] = sc[_FR, j]
            st_refr[q, 1] = sc[_FG, j]
            st_refr[q, 2] = sc[_FB, j]
        if st_refl.shape[0]:
            st_refl[q, 0] = tr[0, j]
            st_refl[q, 1] = tr[1, j]
            st_refl[q, 2] = tr[2, j]
        if st_fres.shape[0]:
            st_fres[q, 0] = sc[_WT, j]
        if st_spec.shape[0]:
            st_spec[q, 0] = sc[_SR, j]
            st_spec[q, 1] = sc[_SG, j]
            st_spec[q, 2] = sc[_SB, j]


def supports(scene) -> bool:
    """Whether the compiled kernel covers this scene's water (else ``shading.water.shade_water`` runs)."""
    w, rs = scene.water, scene.render
    use = samplers(rs)  # the kernel is built for the table's states (scene.samplers)
    if not (use["wave_map0"] == use["wave_map1"] == Sampler(rs.wave_filter, "wrap", rs.lod_bias)
            and use["refraction_map"] == use["reflection_map"] == Sampler(rs.map_filter, "clamp")
            and use["bias_map"] == Sampler("bilinear", "clamp")):
        return False
    return (rs.precision == "float32" and rs.wave_filter in ("bilinear", "trilinear")
            and rs.map_filter in ("bilinear", "trilinear") and not w.depth_falloff > 0.0
            and all(t is not None and t.channels >= 3 for t in (w.wave_map0, w.wave_map1))
            and (w.bias_map is None or w.bias_map.channels >= 1))


class MapLod(NamedTuple):
    """The two maps' LODs: one for every pixel (their derivatives are the screen's, 1/W and
    1/H per pixel), 0 for bilinear maps."""

    reflection: np.float32
    refraction: np.float32


def _map_lod(u, refl, refr) -> MapLod:
    """The maps' LODs as ``sample`` computes them for the NumPy shader's derivatives."""
    if not u.map_trilinear:
        return MapLod(F32(0.0), F32(0.0))
    from ..texture import compute_lod

    dx = np.array([[u.map_du, 0.0]], F32)
    dy = np.array([[0.0, u.map_dv]], F32)
    return MapLod(*(compute_lod(t, dx, dy)[0] for t in (refl, refr)))


def shade(result, mesh, table, pixels, scene, refl, refr, out, mask, stages, uniforms) -> bool:
    """Shade the water mesh's ``pixels`` of the main pass into ``out``/``mask``/``stages``
    (full-frame, (H*W, k)); ``stages`` None or a subset of the water stages: the colour and
    those only; ``uniforms`` the frame's ``Water`` record (the frame setup's, built once:
    ``framesetup.FrameSetup``). False if some lookup coordinate was not finite (the caller then
    runs the NumPy shader, which reports it)."""
    u = uniforms
    cols = columns(mesh)
    bm = scene.water.bias_map
    empty = np.zeros((0, 3), F32)
    st = stages or {}
    arrs = tuple(st.get(name, empty) for name in STAGES)
    bad = np.zeros(1, np.uint8)
    frags = frag_args(result, mesh, table, pixels, scene.render.derivatives == "quad", cols["uv"])
    with threads.sized("pixels", pixels.shape[0]):
        _water_kernel(frags, tex_args(scene.water.wave_map0), tex_args(scene.water.wave_map1), tex_args(refl),
                      tex_args(refr), tex_args(bm if bm is not None else refl), u, _map_lod(u, refl, refr), (out, mask),
                      arrs, bad)
    return not bad[0]
