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
from . import formulas
from .kernel_common import (F32, FP_DUDX, FP_DUDY, FP_DVDX, FP_DVDY, FP_ROWS, FP_U, FP_US, FP_V, FP_VS, GATHER_ROWS,
                            LOOK_LOD, LOOK_ROWS, LOOK_U, LOOK_V, clip_at_pixels, columns, corner, fmax, frag_args,
                            interp, lod, lookup, lookup_pair, normalize, same_layout, tex_args,
                            uv_footprint_block)

CHUNK = 256
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_F2 = np.float32(2.0)
_HALF = np.float32(0.5)
_EPS = np.float32(1e-30)
# address modes, from the sampler's table, typed int64 as the sampler's functions take them
_WRAP = np.int64(ADDRESS_MODES["wrap"])
_CLAMP = np.int64(ADDRESS_MODES["clamp"])
_X, _Y, _Z = np.int64(0), np.int64(1), np.int64(2)  # columns, typed int64 as interp's others
_NO_MIPS = np.bool_(False)  # bilinear, typed bool (a literal False would be a second specialization)
# The water stages the kernel writes, in the order of its ``stages`` tuple.
# Rows of the chunk's scratch between its loops (``_water_chunk``).
(_NX, _NY, _NZ, _S, _R_EYE, _C, _SPEC, _FRES, _EX, _EY, _EZ, _PU, _PV, _DU, _DV, _CX, _CY, _CW,
 _OR, _OG, _OB, _WT, _SR, _SG, _SB) = range(25)  # _OR.._OB and _SR.._SB in channel order
_N_SCRATCH = 25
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
    """Pixels ``pixels[start:stop]`` (at most CHUNK) of ``_water_kernel``, in the paper's steps.

    Each step is a function of its own over the chunk's rows: loops over the pixels, gathers apart
    from arithmetic, at most four rows written per loop (LLVM runs those in SIMD), and the
    lookups of a map at once (``kernel_common.lookup``: the sampler's bits)."""
    n = stop - start
    t0 = np.empty((wave0.channels, CHUNK), dtype=np.float32)
    t1 = np.empty((wave1.channels, CHUNK), dtype=np.float32)
    tr = np.empty((refl.channels, CHUNK), dtype=np.float32)
    tf = np.empty((refr.channels, CHUNK), dtype=np.float32)
    tb = np.empty((bmap.channels, CHUNK), dtype=np.float32)
    sc = np.empty((_N_SCRATCH, CHUNK), dtype=np.float32)  # the steps' rows (_NX ... _SB)
    ok = np.empty(CHUNK, dtype=np.bool_)  # the pixel is shaded (its lookups are finite)
    # The lookups' coordinates and LODs (``LOOK_*`` rows; 0, a valid lookup, where a pixel is
    # skipped). ``look0``, ``look1``: the wave maps', then the reflection and refraction maps'
    # (the same coordinates, each map's LOD), then ``look0`` the bias map's.
    look0 = np.empty((LOOK_ROWS, CHUNK), dtype=np.float32)
    look1 = np.empty((LOOK_ROWS, CHUNK), dtype=np.float32)
    gathered = np.empty((GATHER_ROWS, CHUNK), dtype=np.float32)  # each pixel's triangle
    fp = np.empty((FP_ROWS, CHUNK), dtype=np.float32)  # the uv and its footprint
    # 1: the scrolling wave maps
    uv_footprint_block(frags, start, n, frags.cols, u.tex_scale, gathered, fp)
    _wave_lookups_at(wave0, wave1, u, fp, n, look0, look1, ok, bad)
    lookup(wave0, look0, n, u.wave_trilinear, _WRAP, _WRAP, t0)
    lookup(wave1, look1, n, u.wave_trilinear, _WRAP, _WRAP, t1)
    # 2-3: the averaged normal, the eye vector, the bases of the two pows, then the pows over the
    # chunk at once (detmath.pow_s32_block: pow_s32's bits in SIMD)
    _normal_and_bases(frags, start, n, t0, t1, gathered, u, sc)
    detmath.pow_s32_block(sc[_R_EYE, :n], u.spec_power, sc[_SPEC, :n])
    detmath.pow_s32_block(sc[_C, :n], u.refract_power, sc[_FRES, :n])
    # 4-6: the projective coordinates perturbed by the ripple, then the two maps' lookups
    _map_lookups_at(u, map_lod, sc, n, ok, look0, look1, bad)
    if map_lod.reflection == map_lod.refraction and same_layout(refl, refr):  # the taps found once
        lookup_pair(refl, refr, look0, n, u.map_trilinear, _CLAMP, _CLAMP, tr, tf)
    else:
        lookup(refl, look0, n, u.map_trilinear, _CLAMP, _CLAMP, tr)
        lookup(refr, look1, n, u.map_trilinear, _CLAMP, _CLAMP, tf)
    if u.bias_map:  # the bias map at the uv, bilinear level 0 (look0 free again: the lookups are done)
        _bias_lookup_at(fp, n, ok, look0, bad)
        lookup(bmap, look0, n, _NO_MIPS, _CLAMP, _CLAMP, tb)
    # 6-8: the murk blend, the Fresnel weight, the specular term, the final colour; the writes
    _shade(u, sc, tr, tf, tb, n)
    _write(frags.pixels, start, n, ok, sc, tr, tf, outs, stages)


@njit
def _wave_lookups_at(wave0, wave1, u, fp, n, look0, look1, ok, bad):
    """Steps 1-2's lookups: the wave maps' LODs from the footprint (trilinear maps; the second
    map's is the first's where size and levels are), then their coordinates, the uv scrolled by
    the wave map offsets; ``ok`` false and ``bad`` set where the footprint is not finite."""
    wave_tri = u.wave_trilinear
    w0_w, w0_h = np.float32(wave0.widths[0]), np.float32(wave0.heights[0])  # level 0's size
    w1_w, w1_h = np.float32(wave1.widths[0]), np.float32(wave1.heights[0])
    same_lod = w0_w == w1_w and w0_h == w1_h and wave0.lmax == wave1.lmax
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


@njit
def _normal_and_bases(frags, start, n, t0, t1, gathered, u, sc):
    """Steps 2-3 into ``sc``: the world position's gathers and the clip position (from the
    footprint's gathers), then in SIMD loops the averaged normal, the vector to the eye, and
    the bases of the specular and Fresnel pows with the light term ``s``."""
    pixels, tri_id, bary, off, tris, table = frags.pixels, frags.tri_id, frags.bary, frags.off, frags.tris, frags.table
    ex0, ey0, ez0 = u.eye
    lx, ly, lz = u.to_light
    for j in range(n):
        i0, i1, i2, b0, b1, b2 = corner(pixels[start + j], tri_id, bary, off, tris)
        sc[_EX, j] = interp(table, i0, i1, i2, b0, b1, b2, _X)
        sc[_EY, j] = interp(table, i0, i1, i2, b0, b1, b2, _Y)
        sc[_EZ, j] = interp(table, i0, i1, i2, b0, b1, b2, _Z)
    clip_at_pixels(gathered, n, sc, _CX, _CY, _CW)  # loop 3's, from the footprint's gathers
    # Then arithmetic only, in loops of at most four rows written each (LLVM runs them in SIMD).
    for j in range(n):  # 2: the averaged normal
        nx = ((t0[0, j] * _F2 - _F1) + (t1[0, j] * _F2 - _F1)) * _HALF
        ny = ((t0[1, j] * _F2 - _F1) + (t1[1, j] * _F2 - _F1)) * _HALF
        nz = ((t0[2, j] * _F2 - _F1) + (t1[2, j] * _F2 - _F1)) * _HALF
        sc[_NX, j], sc[_NY, j], sc[_NZ, j] = normalize(nx, ny, nz, _EPS)
    for j in range(n):  # to the eye
        sc[_EX, j] = ex0 - sc[_EX, j]
        sc[_EY, j] = ey0 - sc[_EY, j]
        sc[_EZ, j] = ez0 - sc[_EZ, j]
    for j in range(n):  # 3: Phong specular's base, 7: the Fresnel term's
        nx, ny, nz = sc[_NX, j], sc[_NY, j], sc[_NZ, j]
        tx, ty, tz = normalize(sc[_EX, j], -sc[_EZ, j], sc[_EY, j], _EPS)  # in tangent space (x, -z, y)
        ln = formulas.dot3(lx, ly, lz, nx, ny, nz)
        rx = formulas.reflect(ln, nx, lx)
        ry = formulas.reflect(ln, ny, ly)
        rz = formulas.reflect(ln, nz, lz)
        sc[_R_EYE, j] = fmax(formulas.dot3(rx, ry, rz, tx, ty, tz), _F0)
        sc[_S, j] = fmax(ln, _F0)
        sc[_C, j] = fmax(formulas.dot3(tx, ty, tz, nx, ny, nz), _F0)


@njit
def _map_lookups_at(u, map_lod, sc, n, ok, look0, look1, bad):
    """Steps 4-6's coordinates: the projective texture coordinates, the ripple perturbation
    with the v-edge modulation, the maps' coordinates and LODs; ``ok`` false and ``bad`` set where
    they are not finite."""
    fine = np.empty(CHUNK, dtype=np.bool_)
    for j in range(n):  # 4: projective texture coordinates
        sc[_PU, j] = formulas.projected_u(sc[_CX, j], sc[_CW, j])
        sc[_PV, j] = formulas.projected_v(sc[_CY, j], sc[_CW, j])
    for j in range(n):  # 5: ripple perturbation, with the v-edge modulation
        sc[_DU, j] = formulas.perturbation_u(sc[_NX, j], u.ripple[0])
        sc[_DV, j] = formulas.perturbation_v(sc[_NZ, j], u.ripple[1], formulas.v_perturb_mod(sc[_PV, j]))
    for j in range(n):  # 6: the maps' coordinates (0, a valid lookup, where a pixel is skipped)
        lu = sc[_PU, j] + sc[_DU, j]
        lv = sc[_PV, j] + sc[_DV, j]
        fine[j] = np.isfinite(lu) and np.isfinite(lv)
        use = ok[j] and fine[j]
        look0[LOOK_U, j] = lu if use else _F0
        look0[LOOK_V, j] = lv if use else _F0
    for j in range(n):  # the maps' LODs: one for all pixels
        look0[LOOK_LOD, j] = map_lod.reflection
        look1[LOOK_U, j] = look0[LOOK_U, j]
        look1[LOOK_V, j] = look0[LOOK_V, j]
        look1[LOOK_LOD, j] = map_lod.refraction
    for j in range(n):  # the pixels whose coordinates are not finite
        if ok[j] and not fine[j]:
            bad[0] = 1
            ok[j] = False


@njit
def _bias_lookup_at(fp, n, ok, look0, bad):
    """The bias map's coordinates: the uv, at level 0; ``ok`` false and ``bad`` set where the uv
    is not finite."""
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


@njit
def _shade(u, sc, tr, tf, tb, n):
    """Steps 6-8: the murk blend on the refracted colour (in place), the Fresnel weight with its
    bias and falloff, the specular term, the final colour (``shading.formulas``)."""
    if u.murk > _F0:  # 6: the murk blend, on the refracted colour in place
        for c in range(3):
            for j in range(n):
                tf[c, j] = formulas.murk_mix(tf[c, j], u.murk, u.murk_color[c])
    if u.bias_map:  # 7: the Fresnel weight, its bias from the bias map or the record
        for j in range(n):
            sc[_WT, j] = formulas.refract_weight(formulas.fresnel_bias(u.refract_bias, u.bias_map_scale, tb[0, j]),
                                                 sc[_FRES, j])
    else:
        for j in range(n):
            sc[_WT, j] = formulas.refract_weight(u.refract_bias, sc[_FRES, j])
    if u.distance_falloff > _F0:  # and its distance falloff
        for j in range(n):
            sc[_WT, j] = formulas.falloff(sc[_WT, j], u.distance_falloff,
                                          formulas.eye_distance(sc[_EX, j], sc[_EY, j], sc[_EZ, j]))
    for c in range(3):  # 3: the specular term, channel by channel
        for j in range(n):
            sc[_SR + c, j] = formulas.specular(sc[_S, j], sc[_SPEC, j], u.specular[c])
    d, a, ld, la, luna = u.diffuse, u.ambient, u.light_diffuse, u.light_ambient, u.luna_demo
    for c in range(3):  # 8: lerp, material, lighting (water.water_color), channel by channel
        for j in range(n):
            sc[_OR + c, j] = formulas.final_mix(tr[c, j], tf[c, j], sc[_WT, j], sc[_S, j], sc[_SR + c, j], d[c], a[c],
                                                ld[c], la[c], luna)


@njit
def _write(pixels, start, n, ok, sc, tr, tf, outs, stages):
    """The shaded pixels' colour and mask, and each stage the frame asks for."""
    out, mask = outs
    st_normal, st_puv, st_pert, st_refr, st_refl, st_fres, st_spec = stages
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
            st_refr[q, 0] = tf[0, j]
            st_refr[q, 1] = tf[1, j]
            st_refr[q, 2] = tf[2, j]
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
