"""The water shader (paper §2.3-§4, ``softpond.water.shade_water``) as one compiled kernel.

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

import numpy as np
from ..jit import njit, prange

from .. import detmath, water as ref
from ..raster.interpolate import bary_db_px, pixel_xy
from ..scene.samplers import samplers
from ..texture.sampler import Sampler, linear_block
from .common import F32, columns, corner, fmax, fmin, frag_args, interp, interp_d, lod, normalize, tex_args

CHUNK = 256
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_F2 = np.float32(2.0)
_HALF = np.float32(0.5)
_EPS = np.float32(1e-30)
_WRAP = np.int64(0)  # address modes (sampler.ADDRESS_MODES), typed as the sampler's functions take them
_CLAMP = np.int64(1)
_X, _Y, _Z, _W = np.int64(0), np.int64(1), np.int64(2), np.int64(3)  # columns, typed int64 as interp's others
_NO_MIPS = np.bool_(False)  # bilinear, typed bool (a literal False would be a second specialization)
# The water stages the kernel writes, in the order of its ``stages`` tuple.
# Rows of the chunk's scratch between its loops (``_water_chunk``).
(_NX, _NY, _NZ, _S, _R_EYE, _C, _SPEC, _FRES, _EX, _EY, _EZ, _UA, _VA, _PU, _PV, _DU, _DV, _CX, _CY, _CW,
 _OR, _OG, _OB, _WT, _SR, _SG, _SB, _FR, _FG, _FB) = range(30)
_N_SCRATCH = 30
STAGES = ("wave_normal", "projected_uv", "perturbation", "refract_color", "reflect_color", "fresnel", "specular")


@njit
def _finite4(a, b, c, d):
    return np.isfinite(a) and np.isfinite(b) and np.isfinite(c) and np.isfinite(d)


@njit(parallel=True)
def _water_kernel(frags, maps, k, v3, outs, stages, bad):
    """The arguments, grouped as tuples: ``frags``, the water's fragments (``common.frag_args``:
    pixels, tri_id, bary, off, tris, table, clip, width, height, quad, and here the table
    column of the uv); ``maps`` = (wave map 0, wave map 1, wave maps trilinear, reflection map,
    refraction map, maps trilinear, bias map, whether it is used), each map a
    ``common.tex_args``; ``k``: float32 scalars, ``v3``: float32 (3,) rows (see ``_constants``);
    ``outs`` = (colour, mask); ``stages``: the seven stage arrays of ``STAGES`` ((0, 3) where
    not asked for); ``bad``: set where a lookup coordinate is not finite.

    Only the chunk loop is parallel; the chunk's body is its own (serial) function, which
    numba compiles once, outside the parfor passes (a third of the cold compile time)."""
    n = frags[0].shape[0]
    # A parfor takes flat tuples only, and loses the writes to an array unpacked from a tuple
    # (numba 0.68): the maps (read only) are unpacked here, the outputs reach the chunk whole.
    w0, w1, wave_tri, m_refl, m_refr, map_tri, bmap, use_bmap = maps
    for ci in prange((n + CHUNK - 1) // CHUNK):
        _water_chunk(ci * CHUNK, min(n, ci * CHUNK + CHUNK), frags,
                     (w0, w1, wave_tri, m_refl, m_refr, map_tri, bmap, use_bmap), k, v3, outs, stages, bad)


@njit
def _water_chunk(start, stop, frags, maps, k, v3, outs, stages, bad):
    """Pixels ``pixels[start:stop]`` (at most CHUNK) of ``_water_kernel``."""
    pixels, tri_id, bary, off, tris, table, clip, width, height, quad, cu = frags
    w0, w1, wave_tri, m_refl, m_refr, map_tri, bmap, use_bmap = maps
    out, mask = outs
    st_normal, st_puv, st_pert, st_refr, st_refl, st_fres, st_spec = stages
    inv_width = 1.0 / width
    p0, o0, wd0, h0, nc0, lm0 = w0
    p1, o1, wd1, h1, nc1, lm1 = w1
    ncr = m_refl[4]
    ncf = m_refr[4]
    pb, ob, wb, hb, ncb, lmb = bmap
    ts = k[0]
    same_lod = wd0[0] == wd1[0] and h0[0] == h1[0] and lm0 == lm1
    n = stop - start
    if True:
        t0 = np.empty((nc0, CHUNK), dtype=np.float32)
        t1 = np.empty((nc1, CHUNK), dtype=np.float32)
        tr = np.empty((ncr, CHUNK), dtype=np.float32)
        tf = np.empty((ncf, CHUNK), dtype=np.float32)
        tb = np.empty((ncb, CHUNK), dtype=np.float32)
        waves = (w0, w1)
        wave_out = (t0, t1)
        both_maps = (m_refl, m_refr)
        map_out = (tr, tf)
        # Per pixel, what the second loop needs of the first: the normal, the light term s, the
        # two pow bases and exponents' results, the eye vector, the uv; a flag for pixels skipped.
        sc = np.empty((_N_SCRATCH, CHUNK), dtype=np.float32)
        ok = np.zeros(CHUNK, dtype=np.bool_)
        fine = np.empty(CHUNK, dtype=np.bool_)
        # The lookups' coordinates and LODs, per map (u, v, LOD rows; 0, a valid lookup, where a
        # pixel is skipped): the chunk's lookups of a map run at once (sampler.linear_block, the
        # sampler's bits, its blends in SIMD).
        look = np.zeros((6, CHUNK), dtype=np.float32)
        # Loop 1, per pixel: 1-2 the wave maps' coordinates and LODs.
        for j in range(n):
            q = pixels[start + j]
            i0, i1, i2, b0, b1, b2 = corner(q, tri_id, bary, off, tris)
            x, y = pixel_xy(q, width, inv_width)
            db0, db1, db2, db3 = bary_db_px(x, y, width, height, clip, i0, i1, i2, quad)
            ua = interp(table, i0, i1, i2, b0, b1, b2, cu)
            va = interp(table, i0, i1, i2, b0, b1, b2, cu + 1)
            dudx, dudy = interp_d(table, i0, i1, i2, db0, db1, db2, db3, cu)
            dvdx, dvdy = interp_d(table, i0, i1, i2, db0, db1, db2, db3, cu + 1)
            # 1-2: the scrolling wave maps, the averaged normal
            u = ua * ts
            v = va * ts
            dudx = dudx * ts
            dvdx = dvdx * ts
            dudy = dudy * ts
            dvdy = dvdy * ts
            sc[_UA, j] = ua
            sc[_VA, j] = va
            if not (_finite4(u, v, dudx, dvdx) and np.isfinite(dudy) and np.isfinite(dvdy)):
                bad[0] = 1
                continue
            if wave_tri:
                lam0 = lod(dudx, dvdx, dudy, dvdy, np.float32(wd0[0]), np.float32(h0[0]), k[1], lm0)
                if same_lod:  # the second map's LOD is the first's: same derivatives, size and levels
                    lam1 = lam0
                else:
                    lam1 = lod(dudx, dvdx, dudy, dvdy, np.float32(wd1[0]), np.float32(h1[0]), k[1], lm1)
            else:
                lam0 = _F0
                lam1 = _F0
            for m in range(2):
                look[3 * m, j] = u + k[2 + 2 * m]
                look[3 * m + 1, j] = v + k[3 + 2 * m]
            look[2, j] = lam0
            look[5, j] = lam1
            ok[j] = True
        for m in range(2):  # the two wave maps (their tuples have one type: the loop indexes them)
            pm, om, wm, hm, ncm, _ = waves[m]
            linear_block(pm, om, wm, hm, ncm, look[3 * m, :n], look[3 * m + 1, :n], look[3 * m + 2, :n], wave_tri,
                         _WRAP, _WRAP, wave_out[m])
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
            ex = v3[0, 0] - sc[_EX, j]
            ey = v3[0, 1] - sc[_EY, j]
            ez = v3[0, 2] - sc[_EZ, j]
            tx, ty, tz = normalize(ex, -ez, ey, _EPS)
            # 3: Phong specular's base
            lx, ly, lz = v3[1, 0], v3[1, 1], v3[1, 2]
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
        detmath.pow_s32_block(sc[_R_EYE, :n], k[6], sc[_SPEC, :n])
        detmath.pow_s32_block(sc[_C, :n], k[14], sc[_FRES, :n])
        # Loop 3: 4-6 projective coordinates, ripple, the maps' coordinates (arithmetic), then the
        # pixels whose coordinates are not finite.
        for m in range(2):  # the maps' LODs: one for all pixels
            for j in range(n):
                look[3 * m + 2, j] = k[9 + m]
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
            du = sc[_NX, j] * k[7]
            dv = (sc[_NZ, j] * k[8]) * vpm
            # 6: the maps' coordinates (0, a valid lookup, where a pixel is skipped)
            lu = pu + du
            lv = pv + dv
            fine[j] = np.isfinite(lu) and np.isfinite(lv)
            use = ok[j] and fine[j]
            look[0, j] = lu if use else _F0
            look[1, j] = lv if use else _F0
            sc[_PU, j] = pu
            sc[_PV, j] = pv
            sc[_DU, j] = du
            sc[_DV, j] = dv
        for j in range(n):
            if ok[j] and not fine[j]:
                bad[0] = 1
                ok[j] = False
        for m in range(2):  # reflection, refraction: both at the same coordinates
            pm, om, wm, hm, ncm, _ = both_maps[m]
            linear_block(pm, om, wm, hm, ncm, look[0, :n], look[1, :n], look[3 * m + 2, :n], map_tri, _CLAMP, _CLAMP,
                         map_out[m])
        if use_bmap:  # the bias map at the uv, bilinear level 0 (rows free again: the lookups are done)
            for j in range(n):
                look[3, j] = _F0
                look[4, j] = _F0
                look[5, j] = _F0
                if ok[j]:
                    if np.isfinite(sc[_UA, j]) and np.isfinite(sc[_VA, j]):
                        look[3, j] = sc[_UA, j]
                        look[4, j] = sc[_VA, j]
                    else:
                        bad[0] = 1
                        ok[j] = False
            linear_block(pb, ob, wb, hb, ncb, look[3, :n], look[4, :n], look[5, :n], _NO_MIPS, _CLAMP, _CLAMP, tb)
        # Loop 4: 7-8 Fresnel, colour (arithmetic only, every pixel), then the writes.
        for j in range(n):
            s = sc[_S, j]
            # zero where the light is behind the surface (s <= 0; a NaN s keeps the pow)
            spec_t = _F0 if s <= _F0 else sc[_SPEC, j]
            fr = tf[0, j]
            fg = tf[1, j]
            fb = tf[2, j]
            if k[17] > _F0:  # murk
                om = _F1 - k[11]
                fr = om * fr + v3[2, 0]
                fg = om * fg + v3[2, 1]
                fb = om * fb + v3[2, 2]
            # 7: Fresnel weight
            bias = k[12]
            if use_bmap:
                bias = bias + k[13] * tb[0, j]
            wt = bias + sc[_FRES, j]
            wt = fmin(fmax(wt, _F0), _F1)
            if k[15] > _F0:  # distance falloff
                ex = sc[_EX, j]
                ey = sc[_EY, j]
                ez = sc[_EZ, j]
                dist = np.sqrt((ex * ex + ey * ey) + ez * ez)
                wt = wt / (_F1 + k[15] * dist)
            # 8: lerp, material, lighting
            iw = _F1 - wt
            cr = iw * tr[0, j] + wt * fr
            cg = iw * tr[1, j] + wt * fg
            cb = iw * tr[2, j] + wt * fb
            sr = spec_t * v3[3, 0]
            sg = spec_t * v3[3, 1]
            sb = spec_t * v3[3, 2]
            dr = v3[4, 0] * cr
            dg = v3[4, 1] * cg
            dbb = v3[4, 2] * cb
            if k[16] > _F0:  # luna-demo: diffuse_mtrl * light.diffuse + specular
                sc[_OR, j] = dr * v3[5, 0] + sr
                sc[_OG, j] = dg * v3[5, 1] + sg
                sc[_OB, j] = dbb * v3[5, 2] + sb
            else:  # (ambient_mtrl * col * light.ambient + s * diffuse_mtrl * light.diffuse) + specular
                sc[_OR, j] = ((v3[6, 0] * cr) * v3[7, 0] + (dr * s) * v3[5, 0]) + sr
                sc[_OG, j] = ((v3[6, 1] * cg) * v3[7, 1] + (dg * s) * v3[5, 1]) + sg
                sc[_OB, j] = ((v3[6, 2] * cb) * v3[7, 2] + (dbb * s) * v3[5, 2]) + sb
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
    """Whether the compiled kernel covers this scene's water (else ``water.shade_water`` runs)."""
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


def _constants(scene, time, refl, refr, out_size):
    """The kernel's constants, each computed with the NumPy shader's own expressions."""
    w, rs, light, mtrl = scene.water, scene.render, scene.light, scene.water.material
    off0, off1 = ref.wave_offsets(w.wave_velocity0, w.wave_velocity1, time)

    def c3(v):
        return np.asarray(v, dtype=F32).reshape(3, 1)

    light_vec = ref._normalize(ref.to_tangent(-c3(light.direction)))
    ripple = np.asarray(w.ripple_scale, dtype=F32)
    map_lod = [F32(0.0), F32(0.0)]
    if rs.map_filter == "trilinear":
        out_w, out_h = out_size
        dx = np.array([1.0 / out_w, 0.0], F32)
        dy = np.array([0.0, 1.0 / out_h], F32)
        from ..texture import compute_lod

        map_lod = [compute_lod(t, dx[None], dy[None])[0] for t in (refl, refr)]
    murk = F32(w.murk)
    k = np.array([w.tex_scale, rs.lod_bias, off0[0], off0[1], off1[0], off1[1], mtrl.spec_power, ripple[0],
                  ripple[1], map_lod[0], map_lod[1], murk, w.refract_bias,
                  w.bias_map_scale, w.refract_power, w.distance_falloff if w.distance_falloff > 0.0 else 0.0,
                  1.0 if w.profile == "luna-demo" else 0.0, 1.0 if w.murk > 0.0 else 0.0], dtype=F32)
    v3 = np.stack([c3(scene.camera.eye)[:, 0], light_vec[:, 0], (murk * c3(w.impurity_color))[:, 0],
                   (c3(mtrl.spec) * c3(light.spec))[:, 0], c3(mtrl.diffuse)[:, 0], c3(light.diffuse)[:, 0],
                   c3(mtrl.ambient)[:, 0], c3(light.ambient)[:, 0]]).astype(F32)
    return k, v3


def shade(result, mesh, table, pixels, scene, refl, refr, time, out, mask, stages) -> bool:
    """Shade the water mesh's ``pixels`` of the main pass into ``out``/``mask``/``stages``
    (full-frame, (H*W, k)); ``stages`` None or a subset of the water stages: the colour and
    those only. False if some lookup coordinate
    was not finite (the caller then runs the NumPy shader, which reports it)."""
    h, w = result.vis.tri_id.shape
    rs = scene.render
    k, v3 = _constants(scene, time, refl, refr, (w, h))
    cols = columns(mesh)
    bm = scene.water.bias_map
    bmap = tex_args(bm if bm is not None else refl)
    empty = np.zeros((0, 3), F32)
    st = stages or {}
    arrs = tuple(st.get(name, empty) for name in STAGES)
    bad = np.zeros(1, np.uint8)
    frags = frag_args(result, mesh, table, pixels, rs.derivatives == "quad", cols["uv"])
    maps = (tex_args(scene.water.wave_map0), tex_args(scene.water.wave_map1), rs.wave_filter == "trilinear",
            tex_args(refl), tex_args(refr), rs.map_filter == "trilinear", bmap, bm is not None)
    _water_kernel(frags, maps, k, v3, (out, mask), arrs, bad)
    return not bad[0]
