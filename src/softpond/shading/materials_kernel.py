"""The scene's materials (``shading.materials``: terrain, column, textured, sky) as compiled kernels.

One kernel per material loops over the material's pixels in chunks (``prange``, each pixel
written by one iteration, so any thread count gives the same bits). Per pixel it does what the
reference does in full-frame passes, in the same order: ``fragments`` (interpolation, the
barycentric derivatives and the uv derivatives), the texture lookups through the sampler's
``linear_block`` (a chunk's lookups at once, with the bits of its ``linear_px``), then the
shader's float32 arithmetic, operation for operation as in ``shading/materials.py``
(docs/performance.md, "The compiled path").
"""

from __future__ import annotations

import numpy as np

from ..jit import njit, prange
from ..scene.samplers import TERRAIN_LAYERS, samplers
from ..texture.sampler import ADDRESS_MODES, Sampler
from .. import threads
from . import formulas
from . import materials as ref
from .uniforms import COVER, FADE, GRASS, HAZE, MUD, ROCK, SLOPE
from .kernel_common import (FP_DUDX, FP_DUDY, FP_DVDX, FP_DVDY, FP_ROWS, FP_US, FP_VS, GATHER_ROWS, LOOK_LOD, LOOK_ROWS,
                            LOOK_U, LOOK_V, columns, corner, frag_args, interp, lod, lookup, normalize, tex_args,
                            uv_footprint_block)

CHUNK = 256  # pixels per parallel iteration (its sampler scratch stays in L1)
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_EPS = np.float32(1e-20)
_WRAP = np.int64(ADDRESS_MODES["wrap"])  # the sampler's table's mode, typed int64 as linear_block takes it
_MIPS = np.bool_(True)  # typed bool: one specialization of linear_block
_NO_MIPS = np.bool_(False)
# Rows of the textured chunk's attributes: the normal, then the colour in its rows 0-2; the height y.
(_NX, _NY, _NZ, _PY) = range(4)
# Rows of the terrain stack's lookup: sand, grass, rock from these rows on (three channels each).
_SAND_T, _GRASS_T, _ROCK_T = 0, 3, 6
# Rows of the terrain chunk's weights: mud, grass, rock (_terrain_lookups reads grass and rock).
(_MUD_W, _GRASS_W, _ROCK_W) = range(3)
_TERRAIN_ROWS = 3
# Rows of the sky chunk's weights: the gradient's, d.y, the clouds', the haze's.
(_RISE, _UP, _COVER, _BELOW) = range(4)
_SKY_ROWS = 4


@njit
def _n_dot_l(attr, n, to_light, ndl):
    """``materials._lit``'s n . L of the chunk's normals (``attr`` rows 0-2), renormalized, into
    ``ndl``; ``to_light`` the ``Light`` record's."""
    for j in range(n):
        nx, ny, nz = normalize(attr[_NX, j], attr[_NY, j], attr[_NZ, j], _EPS)
        ndl[j] = formulas.dot3(nx, ny, nz, to_light[0], to_light[1], to_light[2])


@njit(parallel=True)
def _textured_kernel(frags, tex, base, surf, light, terrain, out, bad):
    """Terrain (``terrain`` true: the stacked sand/grass/rock layers) or column (stone): one
    trilinear, wrapped lookup at ``uv * tile`` with its derivatives, then the shader.

    The arguments, each a flat record: ``frags`` the mesh's fragments (``kernel_common.Frags``; its
    ``cols``: the table columns of y, normal, uv), ``tex`` the texture (``kernel_common.Tex``),
    ``base`` the terrain's first layer (sand) alone, with the same size and levels as ``tex``
    (a column passes ``tex`` again, unused), ``surf`` the material's
    ``shading.uniforms.Surface``, ``light`` the frame's ``Light``.
    Only the chunk loop is parallel; its body is a serial function of its own, compiled once
    outside numba's parfor passes."""
    n = frags.pixels.shape[0]
    for ci in prange((n + CHUNK - 1) // CHUNK):
        _textured_chunk(ci * CHUNK, min(n, ci * CHUNK + CHUNK), frags, tex, base, surf, light, terrain, out, bad)


@njit
def _textured_chunk(start, stop, frags, tex, base, surf, light, terrain, out, bad):
    """Pixels ``pixels[start:stop]`` (at most CHUNK) of ``_textured_kernel``.

    A terrain pixel where the grass and rock weights are both exactly 0 (all of the
    refraction map's terrain, which is under water, and some of the rest) looks up its sand
    alone, in ``base``: the box mip filter and the bilinear weights act per channel, so those
    are the bits of the stack's first channels. Its grass and rock rows are set to 0, and a
    blend by weight 0 gives back its first operand exactly (``a + (0 - a) * 0 = a``), so the
    shader's arithmetic is the reference's, operation for operation."""
    pixels, tri_id, bary, off, tris = frags.pixels, frags.tri_id, frags.bary, frags.off, frags.tris
    table = frags.table
    col_y, col_normal, col_uv = frags.cols
    tile, bias, ss = surf.tile, surf.lod_bias, surf.edges
    wf = np.float32(tex.widths[0])
    hf = np.float32(tex.heights[0])
    lmax = tex.lmax
    n = stop - start
    tmp = np.empty((tex.channels, CHUNK), dtype=np.float32)
    # The lookup's coordinates and LOD (uv_footprint_block, then the LOD and the finiteness
    # test in SIMD loops); the normal and y; then the weights (terrain); then the chunk's
    # lookups at once (linear_block: the sampler's bits, its blends in SIMD); then the shader.
    gathered = np.empty((GATHER_ROWS, CHUNK), dtype=np.float32)
    fp = np.empty((FP_ROWS, CHUNK), dtype=np.float32)
    uv_footprint_block(frags, start, n, col_uv, tile, gathered, fp)
    look = np.empty((LOOK_ROWS, CHUNK), dtype=np.float32)  # 0 (a valid lookup) where skipped
    ok = np.empty(CHUNK, dtype=np.bool_)
    for j in range(n):
        look[LOOK_LOD, j] = lod(fp[FP_DUDX, j], fp[FP_DVDX, j], fp[FP_DUDY, j], fp[FP_DVDY, j], wf, hf, bias, lmax)
    for j in range(n):
        u, v = fp[FP_US, j], fp[FP_VS, j]
        fine = (np.isfinite(u) and np.isfinite(v) and np.isfinite(fp[FP_DUDX, j]) and np.isfinite(fp[FP_DVDX, j])
                and np.isfinite(fp[FP_DUDY, j]) and np.isfinite(fp[FP_DVDY, j]))
        ok[j] = fine
        look[LOOK_U, j] = u if fine else _F0
        look[LOOK_V, j] = v if fine else _F0
        look[LOOK_LOD, j] = look[LOOK_LOD, j] if fine else _F0
    for j in range(n):
        if not ok[j]:
            bad[0] = 1  # the sampler refuses it: the caller runs the reference, which says so
    attr = np.empty((_PY + 1, CHUNK), dtype=np.float32)  # the normal and y, then the colour
    for j in range(n):
        i0, i1, i2, b0, b1, b2 = corner(pixels[start + j], tri_id, bary, off, tris)
        for c in range(3):
            attr[_NX + c, j] = interp(table, i0, i1, i2, b0, b1, b2, col_normal + c)
        attr[_PY, j] = interp(table, i0, i1, i2, b0, b1, b2, col_y)
    to_light, ambient, diffuse, k_a = light.to_light, light.ambient, light.diffuse, surf.ambient_k
    ndl = np.empty(CHUNK, dtype=np.float32)  # the renormalized normal's n . L
    if not terrain:
        lookup(tex, look, n, _MIPS, _WRAP, _WRAP, tmp)
        _n_dot_l(attr, n, to_light, ndl)
        for c in range(3):  # formulas.lit, channel by channel
            for j in range(n):
                attr[c, j] = formulas.lit(tmp[c, j], ndl[j], ambient[c], k_a, diffuse[c])
    else:
        mud_e, grass_e, rock_e, slope_e = ss[MUD], ss[GRASS], ss[ROCK], ss[SLOPE]
        wts = np.empty((_TERRAIN_ROWS, CHUNK), dtype=np.float32)
        for j in range(n):  # the normal, normalized once here for the slope weight and kept for the shader
            attr[_NX, j], attr[_NY, j], attr[_NZ, j] = normalize(attr[_NX, j], attr[_NY, j], attr[_NZ, j], _EPS)
        for j in range(n):  # the layers' weights
            py = attr[_PY, j]
            mud = formulas.smoothstep(py, mud_e[0], mud_e[1], mud_e[2] != 0)
            wts[_MUD_W, j] = mud
            wts[_GRASS_W, j] = formulas.smoothstep(py, grass_e[0], grass_e[1], grass_e[2] != 0)
            wts[_ROCK_W, j] = formulas.rock_weight(formulas.smoothstep(py, rock_e[0], rock_e[1], rock_e[2] != 0),
                                                   formulas.smoothstep(attr[_NY, j], slope_e[0], slope_e[1],
                                                                       slope_e[2] != 0), mud)
        _terrain_lookups(tex, base, look, wts, n, tmp)
        _n_dot_l(attr, n, to_light, ndl)
        for c in range(3):  # the layers blended and lit, channel by channel
            for j in range(n):
                sand = formulas.mud_tinted(tmp[_SAND_T + c, j], surf.mud_tint[c], wts[_MUD_W, j])
                color = formulas.terrain_color(sand, tmp[_GRASS_T + c, j], tmp[_ROCK_T + c, j], wts[_GRASS_W, j], wts[_ROCK_W, j])
                attr[c, j] = formulas.lit(color, ndl[j], ambient[c], k_a, diffuse[c])
    for j in range(n):
        if ok[j]:
            q = pixels[start + j]
            for c in range(3):
                out[q, c] = attr[c, j]


@njit
def _terrain_lookups(tex, base, look, wts, n, tmp):
    """The chunk's terrain lookups into ``tmp`` (9 rows: sand, grass, rock): the whole stack
    ``tex`` at pixels whose grass or rock weight (``wts`` rows _GRASS_W, _ROCK_W) is not 0, the sand layer
    ``base`` alone at the others, whose grass and rock rows are 0. Each set is packed into
    consecutive columns for ``lookup`` and scattered back; a lookup's bits depend on its pixel
    alone."""
    idx = np.empty((2, CHUNK), dtype=np.int64)  # the chunk's pixels: layered ones, sand-only ones
    counts = np.zeros(2, dtype=np.int64)
    for j in range(n):
        s = 0 if (wts[_GRASS_W, j] != _F0 or wts[_ROCK_W, j] != _F0) else 1
        idx[s, counts[s]] = j
        counts[s] += 1
    if counts[1] == 0:  # every pixel layered (most chunks above the water): no packing
        lookup(tex, look, n, _MIPS, _WRAP, _WRAP, tmp)
        return
    if counts[0] == 0 and base.channels == 3:  # every pixel sand only (the refraction map's)
        lookup(base, look, n, _MIPS, _WRAP, _WRAP, tmp[:3])
        tmp[_GRASS_T:, :n] = _F0
        return
    packed_look = np.empty((LOOK_ROWS, CHUNK), dtype=np.float32)
    for s in range(2):
        m = counts[s]
        if m == 0:
            continue
        for k in range(m):
            for r in range(LOOK_ROWS):
                packed_look[r, k] = look[r, idx[s, k]]
        if s == 0:
            got = np.empty((tex.channels, CHUNK), dtype=np.float32)
            lookup(tex, packed_look, m, _MIPS, _WRAP, _WRAP, got)
            for k in range(m):
                for c in range(tex.channels):
                    tmp[c, idx[s, k]] = got[c, k]
        else:
            got = np.empty((base.channels, CHUNK), dtype=np.float32)
            lookup(base, packed_look, m, _MIPS, _WRAP, _WRAP, got)
            for k in range(m):
                j = idx[s, k]
                for c in range(3):
                    tmp[c, j] = got[c, k]
                for c in range(3, tex.channels):
                    tmp[c, j] = _F0


@njit(parallel=True)
def _sky_kernel(frags, tex, sky, out, bad):
    """``materials._sky``; ``frags`` as ``_textured_kernel``'s (its ``cols``: the direction's
    column), ``tex`` the clouds, ``sky`` the frame's ``shading.uniforms.Sky``."""
    n = frags.pixels.shape[0]
    for ci in prange((n + CHUNK - 1) // CHUNK):
        _sky_chunk(ci * CHUNK, min(n, ci * CHUNK + CHUNK), frags, tex, sky, out, bad)


@njit
def _sky_chunk(start, stop, frags, tex, sky, out, bad):
    """Pixels ``pixels[start:stop]`` (at most CHUNK) of ``_sky_kernel``."""
    pixels, tri_id, bary, off, tris, table = frags.pixels, frags.tri_id, frags.bary, frags.off, frags.tris, frags.table
    col = frags.cols
    cover_e, fade_e, haze_e = sky.edges[COVER], sky.edges[FADE], sky.edges[HAZE]
    horizon, zenith, cloud, haze = sky.horizon, sky.zenith, sky.cloud_color, sky.haze
    scale = sky.cloud_scale
    n = stop - start
    tmp = np.empty((tex.channels, CHUNK), dtype=np.float32)
    rows = np.empty((3, CHUNK), dtype=np.float32)  # the interpolated direction, then the colour
    look = np.zeros((LOOK_ROWS, CHUNK), dtype=np.float32)  # LOD 0 (level 0); coordinates 0 where skipped
    weights = np.empty((_SKY_ROWS, CHUNK), dtype=np.float32)
    ok = np.empty(CHUNK, dtype=np.bool_)
    # Gathers and arithmetic in separate loops: LLVM vectorizes the arithmetic only there.
    for j in range(n):
        i0, i1, i2, b0, b1, b2 = corner(pixels[start + j], tri_id, bary, off, tris)
        for c in range(3):
            rows[c, j] = interp(table, i0, i1, i2, b0, b1, b2, col + c)
    for j in range(n):  # the direction, the gradient's weight, the cloud plane's coordinates
        dx, up, dz = normalize(rows[0, j], rows[1, j], rows[2, j], _EPS)
        u = formulas.cloud_coord(dx, up, scale)
        v = formulas.cloud_coord(dz, up, scale)
        fine = np.isfinite(u) and np.isfinite(v)
        look[LOOK_U, j] = u if fine else _F0
        look[LOOK_V, j] = v if fine else _F0
        weights[_RISE, j] = formulas.sky_rise(up)
        weights[_UP, j] = up
        ok[j] = fine
    for j in range(n):
        if not ok[j]:
            bad[0] = 1  # the sampler refuses it: the caller runs the reference, which says so
    # the chunk's lookups at once (linear_block, as _textured_chunk's), bilinear level 0
    lookup(tex, look, n, _NO_MIPS, _WRAP, _WRAP, tmp)
    for j in range(n):  # the clouds' and the haze's weights
        up = weights[_UP, j]
        weights[_COVER, j] = formulas.cloud_cover(formulas.smoothstep(tmp[0, j], cover_e[0], cover_e[1], cover_e[2] != 0),
                                                  formulas.smoothstep(up, fade_e[0], fade_e[1], fade_e[2] != 0))
        weights[_BELOW, j] = formulas.smoothstep(up, haze_e[0], haze_e[1], haze_e[2] != 0)
    for c in range(3):  # every pixel's colour, channel by channel (a skipped one's is not written)
        for j in range(n):
            rows[c, j] = formulas.sky_color(horizon[c], zenith[c], cloud[c], haze[c], weights[_RISE, j],
                                            weights[_COVER, j], weights[_BELOW, j])
    for j in range(n):
        if ok[j]:
            q = pixels[start + j]
            for c in range(3):
                out[q, c] = rows[c, j]


def _layers(scene):
    texs = [scene.textures[k] for k in ("sand", "grass", "rock")]
    if len({(tx.width, tx.height, tx.nlevels) for tx in texs}) == 1 and min(tx.channels for tx in texs) >= 3:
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
    from ..scene.samplers import texture_sampler

    attrs = mesh.attributes
    if not _samplers_as_built(scene.render):
        return False
    if material == "terrain":
        return _layers(scene) is not None and "uv" in attrs and "normal" in attrs
    if material in ("column", "textured"):  # textured: the column's kernel with the mesh's texture
        tex = scene.textures.get("stone" if material == "column" else mesh.texture)
        if material == "textured" and texture_sampler(scene, mesh.texture) != samplers(scene.render)["textured"]:
            return False  # a [[mesh]] filter or address: built for the table's state only
        return tex is not None and tex.channels >= 3 and "uv" in attrs and "normal" in attrs
    if material == "sky":
        return "direction" in attrs
    return False


def shade(material: str, result, mesh, table, pixels, scene, out, uniforms) -> bool:
    """Shade ``pixels`` of ``mesh`` in the pass ``result`` into ``out`` ((H*W, 3) float32);
    ``uniforms`` the frame's ``shading.uniforms.FrameUniforms`` (the frame setup's). False if a lookup coordinate was not finite (the caller then runs the NumPy shader,
    whose sampler reports it)."""
    u = uniforms
    bad = np.zeros(1, np.uint8)
    cols = columns(mesh)
    quad = scene.render.derivatives == "quad"
    if material == "sky":
        with threads.sized("pixels", pixels.shape[0]):
            _sky_kernel(frag_args(result, mesh, table, pixels, quad, np.int64(cols["direction"])),
                        tex_args(scene.textures["clouds"]), u.sky, out, bad)
        return not bad[0]
    terrain = material == "terrain"
    tex = _layers(scene) if terrain else scene.textures["stone" if material == "column" else mesh.texture]
    base = tex
    if terrain:  # the sand alone (_textured_chunk), where its levels are the stack's
        sand = scene.textures[TERRAIN_LAYERS[0]]
        if (sand.width, sand.height, sand.nlevels) == (tex.width, tex.height, tex.nlevels):
            base = sand
    cols_arr = np.array([1, cols["normal"], cols["uv"]], dtype=np.int64)
    with threads.sized("pixels", pixels.shape[0]):
        _textured_kernel(frag_args(result, mesh, table, pixels, quad, cols_arr), tex_args(tex), tex_args(base),
                         u.of(material), u.light, terrain, out, bad)
    return not bad[0]
