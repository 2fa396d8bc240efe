"""The scene's materials (``scene.materials``: terrain, column, textured, sky) as compiled kernels.

One kernel per material loops over the material's pixels in chunks (``prange``, each pixel
written by one iteration, so any thread count gives the same bits). Per pixel it does what the
reference does in full-frame passes, in the same order: ``fragments`` (interpolation, the
barycentric derivatives and the uv derivatives), the texture lookups through the sampler's
``linear_block`` (a chunk's lookups at once, with the bits of its ``linear_px``), then the
shader's float32 arithmetic, operation for operation as in ``scene/materials.py``
(docs/performance.md, "The compiled path").
"""

from __future__ import annotations

import numpy as np
from ..jit import njit, prange

from ..raster.interpolate import bary_db_px, pixel_xy
from ..scene import materials as ref
from .common import (
    F32, columns, corner, fclip, fmax, frag_args, interp, interp_d, lod, normalize, smoothstep, ss_consts, tex_args,
)
from ..scene.samplers import TERRAIN_LAYERS, samplers
from ..texture.sampler import Sampler, linear_block

CHUNK = 256  # pixels per parallel iteration (its sampler scratch stays in L1)
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_EPS = np.float32(1e-20)
_WRAP = np.int64(0)  # address mode (sampler.ADDRESS_MODES), typed as linear_block takes it
_MIPS = np.bool_(True)  # typed bool: one specialization of linear_block
_NO_MIPS = np.bool_(False)


@njit
def _lit(r, g, b, nx, ny, nz, lit):
    """``materials._lit``: ``colour * (ambient k_a + diffuse max(n . L, 0))``; ``lit`` rows:
    to_light, ambient * k_a, diffuse."""
    nx, ny, nz = normalize(nx, ny, nz, _EPS)
    ndl = fmax((nx * lit[0, 0] + ny * lit[0, 1]) + nz * lit[0, 2], _F0)
    return r * (lit[1, 0] + lit[2, 0] * ndl), g * (lit[1, 1] + lit[2, 1] * ndl), b * (lit[1, 2] + lit[2, 2] * ndl)


@njit(parallel=True)
def _textured_kernel(frags, tex, consts, terrain, out, bad):
    """Terrain (``terrain`` true: the stacked sand/grass/rock layers) or column (stone): one
    trilinear, wrapped lookup at ``uv * tile`` with its derivatives, then the shader.

    The arguments, grouped as tuples: ``frags`` the mesh's fragments (``common.frag_args``; its
    columns: the table columns of y, normal, uv), ``tex`` the texture (``common.tex_args``),
    ``consts`` = (tile, LOD bias, smoothstep constants, mud tint - 1, lighting rows). Only the
    chunk loop is parallel; its body is a serial function of its own, compiled once outside
    numba's parfor passes."""
    n = frags[0].shape[0]
    for ci in prange((n + CHUNK - 1) // CHUNK):
        _textured_chunk(ci * CHUNK, min(n, ci * CHUNK + CHUNK), frags, tex, consts, terrain, out, bad)


@njit
def _textured_chunk(start, stop, frags, tex, consts, terrain, out, bad):
    """Pixels ``pixels[start:stop]`` (at most CHUNK) of ``_textured_kernel``."""
    pixels, tri_id, bary, off, tris, table, clip, width, height, quad, cols = frags
    packed, offsets, widths, heights, nc, lmax = tex
    tile, bias, ss, tint, lit = consts
    inv_width = 1.0 / width
    wf = np.float32(widths[0])
    hf = np.float32(heights[0])
    n = stop - start
    if True:
        tmp = np.empty((nc, CHUNK), dtype=np.float32)
        # Loop 1, per pixel: the lookup's coordinates and LOD; then the chunk's lookups at once
        # (linear_block: the sampler's bits, its blends in SIMD); loop 2, per pixel: the shader.
        look = np.zeros((3, CHUNK), dtype=np.float32)  # u, v, LOD; 0 (a valid lookup) where skipped
        ok = np.zeros(CHUNK, dtype=np.bool_)
        for j in range(n):
            q = pixels[start + j]
            i0, i1, i2, b0, b1, b2 = corner(q, tri_id, bary, off, tris)
            x, y = pixel_xy(q, width, inv_width)
            db0, db1, db2, db3 = bary_db_px(x, y, width, height, clip, i0, i1, i2, quad)
            cu = cols[2]
            u = interp(table, i0, i1, i2, b0, b1, b2, cu) * tile
            v = interp(table, i0, i1, i2, b0, b1, b2, cu + 1) * tile
            dudx, dudy = interp_d(table, i0, i1, i2, db0, db1, db2, db3, cu)
            dvdx, dvdy = interp_d(table, i0, i1, i2, db0, db1, db2, db3, cu + 1)
            dudx = dudx * tile
            dvdx = dvdx * tile
            dudy = dudy * tile
            dvdy = dvdy * tile
            if not (np.isfinite(u) and np.isfinite(v) and np.isfinite(dudx) and np.isfinite(dvdx)
                    and np.isfinite(dudy) and np.isfinite(dvdy)):
                bad[0] = 1  # the sampler refuses it: the caller runs the reference, which says so
                continue
            look[0, j] = u
            look[1, j] = v
            look[2, j] = lod(dudx, dvdx, dudy, dvdy, wf, hf, bias, lmax)
            ok[j] = True
        linear_block(packed, offsets, widths, heights, nc, look[0, :n], look[1, :n], look[2, :n], _MIPS, _WRAP, _WRAP,
                     tmp)
        # The shader: the gathers, then the arithmetic in a loop of its own (which LLVM then
        # vectorizes), then the writes.
        attr = np.empty((4, CHUNK), dtype=np.float32)  # the normal and y, then the colour
        cn = cols[1]
        for j in range(n):
            i0, i1, i2, b0, b1, b2 = corner(pixels[start + j], tri_id, bary, off, tris)
            for c in range(3):
                attr[c, j] = interp(table, i0, i1, i2, b0, b1, b2, cn + c)
            attr[3, j] = interp(table, i0, i1, i2, b0, b1, b2, cols[0])
        if not terrain:
            for j in range(n):
                attr[0, j], attr[1, j], attr[2, j] = _lit(tmp[0, j], tmp[1, j], tmp[2, j], attr[0, j], attr[1, j],
                                                          attr[2, j], lit)
        else:
            for j in range(n):
                py = attr[3, j]
                nx, ny, nz = normalize(attr[0, j], attr[1, j], attr[2, j], _EPS)
                mud = smoothstep(py, ss[0, 0], ss[0, 1], ss[0, 2] != 0)
                grass_w = smoothstep(py, ss[1, 0], ss[1, 1], ss[1, 2] != 0)
                rock_w = fmax(smoothstep(py, ss[2, 0], ss[2, 1], ss[2, 2] != 0),
                              smoothstep(ny, ss[3, 0], ss[3, 1], ss[3, 2] != 0) * (_F1 - mud))
                r0 = tmp[0, j] * (_F1 + tint[0] * mud)  # sand * lerp(1, MUD_TINT, mud)
                g0 = tmp[1, j] * (_F1 + tint[1] * mud)
                bb0 = tmp[2, j] * (_F1 + tint[2] * mud)
                r0 = r0 + (tmp[3, j] - r0) * grass_w  # lerp(sand, grass, grass_w)
                g0 = g0 + (tmp[4, j] - g0) * grass_w
                bb0 = bb0 + (tmp[5, j] - bb0) * grass_w
                r0 = r0 + (tmp[6, j] - r0) * rock_w  # lerp(., rock, rock_w)
                g0 = g0 + (tmp[7, j] - g0) * rock_w
                bb0 = bb0 + (tmp[8, j] - bb0) * rock_w
                attr[0, j], attr[1, j], attr[2, j] = _lit(r0, g0, bb0, nx, ny, nz, lit)
        for j in range(n):
            if ok[j]:
                q = pixels[start + j]
                for c in range(3):
                    out[q, c] = attr[c, j]


@njit
def _lerp_c(a, b, t):
    return a + (b - a) * t


@njit(parallel=True)
def _sky_kernel(frags, tex, ss, sky, scale, out, bad):
    """``materials._sky``; ``frags`` as ``_textured_kernel``'s (its column: the direction's),
    ``tex`` the clouds; ``sky`` rows: horizon, zenith - horizon, cloud colour, haze."""
    n = frags[0].shape[0]
    for ci in prange((n + CHUNK - 1) // CHUNK):
        _sky_chunk(ci * CHUNK, min(n, ci * CHUNK + CHUNK), frags, tex, ss, sky, scale, out, bad)


@njit
def _sky_chunk(start, stop, frags, tex, ss, sky, scale, out, bad):
    """Pixels ``pixels[start:stop]`` (at most CHUNK) of ``_sky_kernel``."""
    pixels, tri_id, bary, off, tris, table = frags[:6]
    col = frags[10]
    packed, offsets, widths, heights, nc = tex[:5]
    n = stop - start
    if True:
        tmp = np.empty((nc, CHUNK), dtype=np.float32)
        rows = np.empty((3, CHUNK), dtype=np.float32)  # the interpolated direction, then the colour
        look = np.zeros((3, CHUNK), dtype=np.float32)  # u, v, LOD 0 (level 0); 0 where skipped
        keep = np.empty((2, CHUNK), dtype=np.float32)  # t, up
        ok = np.empty(CHUNK, dtype=np.bool_)
        # Gathers and arithmetic in separate loops: LLVM vectorizes the arithmetic only there.
        for j in range(n):
            i0, i1, i2, b0, b1, b2 = corner(pixels[start + j], tri_id, bary, off, tris)
            for c in range(3):
                rows[c, j] = interp(table, i0, i1, i2, b0, b1, b2, col + c)
        for j in range(n):
            dx, up, dz = normalize(rows[0, j], rows[1, j], rows[2, j], _EPS)
            t = _F1 - fclip(up, _F0, _F1)
            t = _F1 - (t * t) * t
            inv = _F1 / fmax(up, np.float32(0.02))
            u = (dx * inv) * scale
            v = (dz * inv) * scale
            fine = np.isfinite(u) and np.isfinite(v)
            look[0, j] = u if fine else _F0
            look[1, j] = v if fine else _F0
            keep[0, j] = t
            keep[1, j] = up
            ok[j] = fine
        for j in range(n):
            if not ok[j]:
                bad[0] = 1  # the sampler refuses it: the caller runs the reference, which says so
        # the chunk's lookups at once (linear_block, as _textured_chunk's), bilinear level 0
        linear_block(packed, offsets, widths, heights, nc, look[0, :n], look[1, :n], look[2, :n], _NO_MIPS, _WRAP,
                     _WRAP, tmp)
        for j in range(n):  # every pixel's colour (a skipped one's is not written)
            t = keep[0, j]
            up = keep[1, j]
            cover = (smoothstep(tmp[0, j], ss[0, 0], ss[0, 1], ss[0, 2] != 0)
                     * smoothstep(up, ss[1, 0], ss[1, 1], ss[1, 2] != 0)) * np.float32(0.85)
            below = smoothstep(up, ss[2, 0], ss[2, 1], ss[2, 2] != 0)
            for c in range(3):
                sc = sky[0, c] + sky[1, c] * t
                sc = _lerp_c(sc, sky[2, c], cover)
                rows[c, j] = _lerp_c(sc, sky[3, c], below)
        for j in range(n):
            if ok[j]:
                q = pixels[start + j]
                for c in range(3):
                    out[q, c] = rows[c, j]


def _ss(*edges) -> np.ndarray:
    return np.array([ss_consts(e0, e1) for e0, e1 in edges], dtype=np.float32)


def _lit_rows(scene, k_a) -> np.ndarray:
    """``materials._lit``'s constants with its own expressions: to_light, ambient * k_a, diffuse."""
    d = np.asarray(scene.light.direction, dtype=np.float64)
    to_light = (-d / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])).astype(F32)
    return np.stack([to_light, (ref._vec3(scene.light.ambient) * k_a)[:, 0], ref._vec3(scene.light.diffuse)[:, 0]])


def _layers(scene):
    texs = [scene.textures[k] for k in ("sand", "grass", "rock")]
    if len({(t.width, t.height, t.nlevels) for t in texs}) == 1 and min(t.channels for t in texs) >= 3:
        return ref._stacked(*texs)
    return None


def _samplers_as_built(render) -> bool:
    """The kernels are built for the sampler table's states (``scene.samplers``): trilinear,
    wrapped layers and stone with the settings' LOD bias, bilinear wrapped clouds. A table that
    says otherwise sends the materials to the NumPy shaders."""
    use = samplers(render)
    textured = Sampler("trilinear", "wrap", render.lod_bias)
    return (all(use[k] == textured for k in (*TERRAIN_LAYERS, "stone", "textured"))
            and use["clouds"] == Sampler("bilinear", "wrap"))


def supports(material: str, mesh, scene) -> bool:
    """Whether the compiled kernel covers this mesh (else the NumPy shader runs)."""
    attrs = mesh.attributes
    if not _samplers_as_built(scene.render):
        return False
    if material == "terrain":
        return _layers(scene) is not None and "uv" in attrs and "normal" in attrs
    if material in ("column", "textured"):  # textured: the column's kernel with the mesh's texture
        tex = scene.textures.get("stone" if material == "column" else mesh.texture)
        return tex is not None and tex.channels >= 3 and "uv" in attrs and "normal" in attrs
    if material == "sky":
        return "direction" in attrs
    return False


def shade(material: str, result, mesh, table, pixels, scene, out) -> bool:
    """Shade ``pixels`` of ``mesh`` in the pass ``result`` into ``out`` ((H*W, 3) float32);
    False if a lookup coordinate was not finite (the caller then runs the NumPy shader, whose
    sampler reports it)."""
    bad = np.zeros(1, np.uint8)
    cols = columns(mesh)
    quad = scene.render.derivatives == "quad"
    if material == "sky":
        p = {**ref.SKY_DEFAULTS, **scene.sky}
        lo, hi = p["cloud_cover"]
        sky = np.stack([ref._vec3(p["horizon"])[:, 0], (ref._vec3(p["zenith"]) - ref._vec3(p["horizon"]))[:, 0],
                        ref._vec3(p["cloud_color"])[:, 0], ref._vec3(p["haze"])[:, 0]])
        _sky_kernel(frag_args(result, mesh, table, pixels, quad, np.int64(cols["direction"])),
                    tex_args(scene.textures["clouds"]), _ss((lo, hi), (0.03, 0.3), (0.0, -0.12)), sky,
                    F32(p["cloud_scale"]), out, bad)
        return not bad[0]
    terrain = material == "terrain"
    tex = _layers(scene) if terrain else scene.textures["stone" if material == "column" else mesh.texture]
    wh = F32(scene.water.height)
    ss = _ss((wh - 0.3, wh - 3.0), (wh + 1.0, wh + 3.0), (wh + 24.0, wh + 38.0), (0.82, 0.66))
    tint = (ref._vec3(ref.MUD_TINT) - F32(1.0))[:, 0]  # lerp(1, tint, mud) = 1 + (tint - 1) mud
    k_a = {"terrain": ref.TERRAIN_AMBIENT, "column": ref.COLUMN_AMBIENT}.get(material, ref.TEXTURED_AMBIENT)
    tile = {"terrain": ref.TERRAIN_TILE, "column": ref.COLUMN_TILE}.get(material, ref.TEXTURED_TILE)
    cols_arr = np.array([1, cols["normal"], cols["uv"]], dtype=np.int64)
    _textured_kernel(frag_args(result, mesh, table, pixels, quad, cols_arr), tex_args(tex),
                     (tile, F32(scene.render.lod_bias), ss, tint, _lit_rows(scene, k_a)), terrain, out, bad)
    return not bad[0]
