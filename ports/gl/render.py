#!/usr/bin/env python
"""A reference GPU port of softpond: GLSL 330 through moderngl.

    python ports/gl/render.py EXPORT_DIR OUT_DIR [--map-format unorm8|float32]
        [--positions matrix|clip] [--y-flip readback|projection] [--shader-dir DIR]

reads a port kit (``softpond export CASE EXPORT_DIR``), renders the refraction pass, the
reflection pass and the main pass with the water, and writes every stage to
``OUT_DIR/stages/<stage>.npy`` (uint8 for 8-bit targets, float32 for float targets) and
``.png``, plus ``OUT_DIR/port.json`` (renderer, options). Check it with
``softpond compare EXPORT_DIR OUT_DIR``.

It needs numpy, moderngl and (for the PNGs) Pillow -- not softpond: it is the example to copy
for a port of your own, in any language. It runs headless through EGL (Mesa llvmpipe with
``EGL_PLATFORM=surfaceless``, or a GPU's EGL driver) and falls back to moderngl's default
context.

How the kit's conventions (D3D, as the paper) are met in GL (ports/gl/README.md has the table):

- matrices: softpond's row-vector ``M`` is uploaded row by row into a column-major ``mat4``
  without transposing, so GLSL holds ``transpose(M)`` and ``u * vec4(p, 1)`` is ``[p, 1] . M``;
- clip-space z: D3D's ``0..w`` becomes GL's ``-w..w`` in the vertex shader, ``z' = 2z - w``
  (GL 3.3 has no ``glClipControl``); window depth ``z/w`` is unchanged;
- y: rendered in GL's own orientation (window origin bottom-left); the rows are flipped when
  read back, the scissor is converted to ``(x0, H - y1, w, h)``, and the water samples this
  port's own render targets at ``t = 1 - v``. The picture is the same, so windings are too:
  D3D9's front faces are clockwise, ``glFrontFace(GL_CW)``; softpond's cull ``ccw`` is
  ``GL_BACK``, its ``cw`` (the reflection pass) ``GL_FRONT``. ``--y-flip projection`` negates
  y after the clip distance instead: GL's rows are then the kit's (no row flip, no ``1 - v``,
  the scissor unchanged), every winding is mirrored (``glFrontFace(GL_CCW)``), and GL's tie
  rule for pixel centres on an edge lands where D3D's top-left rule does (measured:
  scripts/port_details.py). Either way, textures from the kit are uploaded row 0 first and
  sampled at ``(u, v)`` unchanged;
- clip plane: ``gl_ClipDistance[0] = dot(plane, c)`` with ``c`` the clip position before the
  z remap (the space the kit's plane lives in), ``GL_CLIP_DISTANCE0`` enabled in the passes
  that have one;
- textures: float32 (``GL_RGB32F``), every mip level uploaded from the kit (softpond's box
  filter), never ``glGenerateMipmap``; samplers from the kit (trilinear + wrap for the terrain
  and wave maps, bilinear level 0 for clouds and the bias map, bilinear + clamp for the maps);
- targets: the maps and the frame are RGBA8 (``--map-format float32`` keeps the maps in float
  as softpond does), depth 24-bit, cleared to white and 1.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CLIP_DISTANCE0 = 0x3000  # GL_CLIP_DISTANCE0 (moderngl has no flag for it)
WATER_OUTPUTS = 6  # final + 5 debug targets (water.frag)


# --------------------------------------------------------------------------- the kit


class Kit:
    """The export folder: manifest.json and the arrays it names."""

    def __init__(self, root):
        self.root = Path(root)
        path = self.root / "manifest.json"
        if not path.is_file():
            raise SystemExit(f"render.py: {path} not found (make a kit with `softpond export CASE DIR`)")
        self.m = json.loads(path.read_text())
        if self.m.get("format") != "softpond-port-kit" or self.m.get("version") != 1:
            raise SystemExit(f"render.py: {path}: not a version-1 softpond port kit")

    def array(self, rel: str) -> np.ndarray:
        return np.load(self.root / rel, allow_pickle=False)

    def mesh(self, name: str) -> dict[str, np.ndarray]:
        return {k: self.array(v["npy"]) for k, v in self.m["meshes"][name]["arrays"].items()}


# --------------------------------------------------------------------------- GL helpers


def create_context():
    import moderngl

    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    errors = []
    for kw in ({"backend": "egl"}, {}):
        try:
            return moderngl.create_standalone_context(require=330, **kw)
        except Exception as e:  # noqa: BLE001 - try the next backend, report all
            errors.append(f"{kw or 'default'}: {e}")
    raise RuntimeError("no OpenGL 3.3 context: " + "; ".join(errors))


def shader_source(name: str, defines: list[str], shader_dir: Path, *, libs=("common.glsl",)) -> str:
    parts = ["#version 330\n"] + [f"#define {d}\n" for d in defines]
    for lib in libs:
        parts.append((shader_dir / lib).read_text())
    parts.append((shader_dir / name).read_text())
    return "".join(parts)


def set_uniform(prog, name: str, value) -> None:
    """Set a uniform if the program uses it (GLSL drops unused ones)."""
    if name not in prog:
        return
    if isinstance(value, (bool, int, float)):
        prog[name].value = value
    else:
        prog[name].value = tuple(float(v) for v in np.asarray(value, dtype=np.float64).ravel())


def upload_matrix(prog, name: str, m_row_vector) -> None:
    """softpond's row-vector M, row by row, into a column-major mat4: GLSL sees transpose(M)."""
    if name in prog:
        prog[name].write(np.ascontiguousarray(m_row_vector, dtype="<f4").tobytes())


class Textures:
    """The kit's textures as GL textures with the kit's mip levels and sampler state."""

    def __init__(self, ctx, kit: Kit):
        import moderngl

        self.ctx, self.kit, self.tex = ctx, kit, {}
        self.moderngl = moderngl

    def get(self, name: str):
        if name in self.tex:
            return self.tex[name]
        mgl = self.moderngl
        info = self.kit.m["textures"][name]
        samp = info["sampler"]
        levels = info["levels"]
        use_mips = samp["filter"] == "trilinear" and len(levels) > 1
        lv0 = self.kit.array(levels[0]["npy"])
        h, w, c = lv0.shape
        tex = self.ctx.texture((w, h), c, np.ascontiguousarray(lv0, "<f4").tobytes(), dtype="f4")
        if use_mips:
            tex.build_mipmaps(0, len(levels) - 1)  # allocates the chain; every level is then replaced
            for lv in levels[1:]:
                data = np.ascontiguousarray(self.kit.array(lv["npy"]), "<f4")
                tex.write(data.tobytes(), level=lv["level"])
            tex.filter = (mgl.LINEAR_MIPMAP_LINEAR, mgl.LINEAR)
        else:
            flt = mgl.NEAREST if samp["filter"] == "nearest" else mgl.LINEAR
            tex.filter = (flt, flt)
        wrap = samp["address"] == "wrap"
        tex.repeat_x = tex.repeat_y = wrap  # False: CLAMP_TO_EDGE
        tex.anisotropy = 1.0
        self.tex[name] = tex
        return tex


# --------------------------------------------------------------------------- the renderer


class Renderer:
    def __init__(self, ctx, kit: Kit, *, map_format="unorm8", positions="matrix", y_flip="readback", shader_dir=HERE):
        self.ctx, self.kit, self.m = ctx, kit, kit.m
        self.map_format, self.positions, self.shader_dir = map_format, positions, Path(shader_dir)
        self.flipped = y_flip == "projection"  # else: GL's orientation, rows flipped on read-back
        self.textures = Textures(ctx, kit)
        self.d3d_z = self.m["clip_z"] == "d3d"
        self.meshes = {name: kit.mesh(name) for name in self.m["meshes"]}
        self.programs = {}

    # -- programs and vertex arrays

    def program(self, material: str):
        if material in self.programs:
            return self.programs[material]
        defines = ["D3D_CLIP_Z"] if self.d3d_z else []
        if self.flipped:
            defines.append("Y_FLIPPED")
        if self.positions == "clip":
            defines.append("CLIP_INPUT")
        w = self.m["water"]
        if material == "water":
            if w["map_filter"] == "trilinear":
                defines.append("MAP_TRILINEAR")
            if w["profile"] == "luna-demo":
                defines.append("LUNA_DEMO")
            if w.get("bias_map"):
                defines.append("BIAS_MAP")
            if w["depth_falloff"] > 0.0 and "terrain_height" in self.m["textures"]:
                defines.append("DEPTH_FALLOFF")
            vs = shader_source("water.vert", defines, self.shader_dir)
            fs = shader_source("water.frag", defines, self.shader_dir)
        else:
            frag = {"terrain": "terrain.frag", "column": "column.frag", "sky": "sky.frag"}.get(material)
            if frag is None:
                raise SystemExit(f"render.py: no shader for material {material!r}")
            attrs = {"terrain": ("HAS_NORMAL", "HAS_UV"), "column": ("HAS_NORMAL", "HAS_UV"), "sky": ("HAS_DIRECTION",)}
            defines += list(attrs[material])
            vs = shader_source("scene.vert", defines, self.shader_dir)
            libs = ("common.glsl",) if material == "sky" else ("common.glsl", "lit.glsl")
            fs = shader_source(frag, defines, self.shader_dir, libs=libs)
        prog = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
        self._material_uniforms(prog, material)
        self.programs[material] = prog
        return prog

    def _bind(self, prog, uniform: str, tex_name: str, unit: int) -> None:
        if uniform in prog:
            self.textures.get(tex_name).use(unit)
            prog[uniform].value = unit

    def _material_uniforms(self, prog, material: str) -> None:
        mats, w = self.m["materials"], self.m["water"]
        light = mats["light"]
        set_uniform(prog, "u_to_light", mats["to_light"])
        set_uniform(prog, "u_light_ambient", light["ambient"])
        set_uniform(prog, "u_light_diffuse", light["diffuse"])
        set_uniform(prog, "u_lod_bias", self.m["render"].get("lod_bias", 0.0))
        if material == "terrain":
            t = mats["terrain"]
            set_uniform(prog, "u_tile", t["tile"])
            set_uniform(prog, "u_ambient_k", t["ambient_k"])
            set_uniform(prog, "u_water_height", mats["water_height"])
            set_uniform(prog, "u_mud_tint", t["mud_tint"])
        elif material == "column":
            set_uniform(prog, "u_tile", mats["column"]["tile"])
            set_uniform(prog, "u_ambient_k", mats["column"]["ambient_k"])
        elif material == "sky":
            s = mats["sky"]
            for k in ("zenith", "horizon", "haze", "cloud_color", "cloud_scale", "cloud_cover"):
                set_uniform(prog, f"u_{k}", s[k])
        elif material == "water":
            mt = w["material"]
            for name, value in (
                ("u_tex_scale", w["tex_scale"]), ("u_wave_offset0", w["wave_offset0"]),
                ("u_wave_offset1", w["wave_offset1"]), ("u_eye", w["eye"]), ("u_light_dir", w["light"]["direction"]),
                ("u_light_ambient", w["light"]["ambient"]), ("u_light_diffuse", w["light"]["diffuse"]),
                ("u_light_spec", w["light"]["spec"]), ("u_mtrl_ambient", mt["ambient"]),
                ("u_mtrl_diffuse", mt["diffuse"]), ("u_mtrl_spec", mt["spec"]), ("u_spec_power", mt["spec_power"]),
                ("u_refract_bias", w["refract_bias"]), ("u_refract_power", w["refract_power"]),
                ("u_ripple_scale", w["ripple_scale"]), ("u_murk", w["murk"]),
                ("u_impurity_color", w["impurity_color"]), ("u_bias_map_scale", w["bias_map_scale"]),
                ("u_depth_falloff", w["depth_falloff"]), ("u_distance_falloff", w["distance_falloff"]),
                ("u_water_height", w["height"]), ("u_terrain_extent", w["terrain_extent"]),
                ("u_map_lod_step", [1.0 / self.m["size"][0], 1.0 / self.m["size"][1]]),
            ):
                set_uniform(prog, name, value)

    def _textures_for(self, prog, material: str) -> None:
        units = {"terrain": (("u_sand", "sand"), ("u_grass", "grass"), ("u_rock", "rock")),
                 "column": (("u_stone", "stone"),), "sky": (("u_clouds", "clouds"),),
                 "water": (("u_wave_map0", "wave_map0"), ("u_wave_map1", "wave_map1"), ("u_bias_map", "bias_map"),
                           ("u_terrain_height", "terrain_height"))}[material]
        for unit, (uniform, tex) in enumerate(units):
            if tex in self.m["textures"]:
                self._bind(prog, uniform, tex, unit)

    def vertex_array(self, prog, mesh_name: str, clip_rel: str | None):
        arrays = self.meshes[mesh_name]
        attrs = [("in_position", arrays["positions"])]
        for key, attr in (("normal", "in_normal"), ("uv", "in_uv"), ("direction", "in_direction")):
            if key in arrays:
                attrs.append((attr, arrays[key]))
        if self.positions == "clip" and clip_rel:
            attrs.append(("in_clip", self.kit.array(clip_rel)))
        content = []
        for attr, a in attrs:
            if attr in prog:
                a = np.ascontiguousarray(a, "<f4")
                content.append((self.ctx.buffer(a.tobytes()), f"{a.shape[1]}f", attr))
        ibo = self.ctx.buffer(np.ascontiguousarray(arrays["indices"], "<i4").tobytes())
        return self.ctx.vertex_array(prog, content, index_buffer=ibo, index_element_size=4)

    # -- passes

    def _cull(self, cull: str) -> None:
        """softpond's cull (the winding removed, as seen on the screen): the picture is the same
        in GL (only the window's y axis points the other way), so a clockwise triangle is
        clockwise for GL too. D3D9's front faces are clockwise: glFrontFace(GL_CW), and
        softpond's ``ccw`` is GL_BACK, its ``cw`` (the reflection pass) GL_FRONT."""
        mgl = self.textures.moderngl
        self.ctx.front_face = "ccw" if self.flipped else "cw"  # a y flip mirrors every winding
        if cull == "none":
            self.ctx.disable(mgl.CULL_FACE)
            return
        self.ctx.enable(mgl.CULL_FACE)
        self.ctx.cull_face = "back" if cull == "ccw" else "front"

    def _target(self, w: int, h: int, fmt: str):
        return self.ctx.texture((w, h), 4, dtype="f4" if fmt == "float32" else "f1")

    def _draw_meshes(self, p: dict, materials_filter) -> None:
        for entry in p["meshes"]:
            if not materials_filter(entry["material"]):
                continue
            prog = self.program(entry["material"])
            upload_matrix(prog, "u_world_to_clip", p["world_to_clip"])
            plane = p["clip_plane"]
            set_uniform(prog, "u_clip_plane", plane if plane is not None else [0.0, 0.0, 0.0, 1.0])
            self._textures_for(prog, entry["material"])
            if entry["material"] == "water":
                self.refract_tex.use(6)
                self.reflect_tex.use(7)
                set_uniform(prog, "u_refract_map", 6)
                set_uniform(prog, "u_reflect_map", 7)
            self._cull(entry["cull"])
            self.vertex_array(prog, entry["name"], entry.get("clip_positions")).render()

    def _begin(self, fbo, p: dict) -> None:
        mgl = self.textures.moderngl
        w, h = p["target"]["width"], p["target"]["height"]
        fbo.use()
        fbo.viewport = (0, 0, w, h)
        fbo.scissor = None
        cc = p["clear_color"]
        fbo.clear(cc[0], cc[1], cc[2], 1.0, depth=p["clear_depth"])
        if p["scissor"] is not None:
            x0, y0, x1, y1 = p["scissor"]
            # GL counts rows from the bottom; with y flipped the kit's rows are GL's rows
            fbo.scissor = (x0, y0 if self.flipped else h - y1, x1 - x0, y1 - y0)
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.depth_func = "<"
        if p["clip_plane"] is not None:
            self.ctx.enable_direct(CLIP_DISTANCE0)
        else:
            self.ctx.disable_direct(CLIP_DISTANCE0)

    def map_pass(self, p: dict):
        w, h = p["target"]["width"], p["target"]["height"]
        color = self._target(w, h, self.map_format)
        depth = self.ctx.depth_texture((w, h))
        fbo = self.ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
        self._begin(fbo, p)
        if p["drawn"]:
            self._draw_meshes(p, lambda mat: mat != "water")
        self.ctx.disable_direct(CLIP_DISTANCE0)
        fbo.scissor = None
        self.ctx.finish()
        color.filter = (self.textures.moderngl.LINEAR, self.textures.moderngl.LINEAR)
        if self.m["water"]["map_filter"] == "nearest":
            color.filter = (self.textures.moderngl.NEAREST, self.textures.moderngl.NEAREST)
        color.repeat_x = color.repeat_y = False  # CLAMP_TO_EDGE
        if self.m["water"]["map_filter"] == "trilinear":
            color.build_mipmaps()  # GL's own mips of its own map (softpond: box filter of its map)
            color.filter = (self.textures.moderngl.LINEAR_MIPMAP_LINEAR, self.textures.moderngl.LINEAR)
        return color, depth

    def render(self, read_back: bool = True) -> dict[str, np.ndarray]:
        """All passes; the stages as arrays. ``read_back=False`` (benchmarks) reads nothing back
        and returns ``self.timings`` instead: seconds per pass, each ended by glFinish."""
        passes = {p["name"]: p for p in self.m["passes"]}
        stages = {}
        t0 = time.perf_counter()
        self.refract_tex, rdepth = self.map_pass(passes["refraction"])
        t1 = time.perf_counter()
        self.reflect_tex, ldepth = self.map_pass(passes["reflection"])
        t2 = time.perf_counter()
        if read_back:
            stages["refraction_map"] = read_texture(self.refract_tex, self.map_format, not self.flipped)
            stages["refraction_depth"] = read_depth(rdepth, not self.flipped)
            stages["reflection_map"] = read_texture(self.reflect_tex, self.map_format, not self.flipped)
            stages["reflection_depth"] = read_depth(ldepth, not self.flipped)

        main = passes["main"]
        w, h = main["target"]["width"], main["target"]["height"]
        color = self._target(w, h, "unorm8")
        depth = self.ctx.depth_texture((w, h))
        debug = [self._target(w, h, "float32") for _ in range(WATER_OUTPUTS - 1)]
        scene_fbo = self.ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
        water_fbo = self.ctx.framebuffer(color_attachments=[color, *debug], depth_attachment=depth)
        t3 = time.perf_counter()
        self._begin(scene_fbo, main)
        self._draw_meshes(main, lambda mat: mat != "water")
        if read_back:
            stages["scene"] = read_texture(color, "unorm8", not self.flipped)[..., :3]
        for tex in debug:  # the debug targets start at 0; the final target keeps the scene
            self.ctx.framebuffer(color_attachments=[tex]).clear(0.0, 0.0, 0.0, 0.0)
        water_fbo.use()
        water_fbo.viewport = (0, 0, w, h)
        self._draw_meshes(main, lambda mat: mat == "water")
        self.ctx.finish()
        if not read_back:
            self.timings = {"refraction_map": t1 - t0, "reflection_map": t2 - t1, "main": time.perf_counter() - t3}
            return self.timings
        stages["final"] = read_texture(color, "unorm8", not self.flipped)[..., :3]
        stages["depth"] = read_depth(depth, not self.flipped)
        wn, uvp, refr, refl, spec = (read_texture(t, "float32", not self.flipped) for t in debug)
        stages["water_mask"] = refl[..., 3].copy()
        stages["wave_normal"] = wn[..., :3].copy()
        stages["projected_uv"] = uvp[..., :2].copy()
        stages["perturbation"] = uvp[..., 2:4].copy()
        stages["refract_color"] = refr[..., :3].copy()
        stages["reflect_color"] = refl[..., :3].copy()
        stages["fresnel"] = refr[..., 3].copy()
        stages["specular"] = spec[..., :3].copy()
        stages["refraction_map"] = stages["refraction_map"][..., :3]
        stages["reflection_map"] = stages["reflection_map"][..., :3]
        return stages


def read_texture(tex, fmt: str, flip_rows: bool = True) -> np.ndarray:
    """A colour target as (H, W, 4) with rows top-down: GL's row 0 is the bottom one, so the
    rows are flipped (``flip_rows=False`` for a picture rendered with y flipped)."""
    w, h = tex.size
    if fmt == "float32":
        a = np.frombuffer(tex.read(), dtype="<f4").reshape(h, w, 4)
    else:
        a = np.frombuffer(tex.read(), dtype=np.uint8).reshape(h, w, 4)
    return np.ascontiguousarray(a[::-1] if flip_rows else a)


def read_depth(tex, flip_rows: bool = True) -> np.ndarray:
    w, h = tex.size
    a = np.frombuffer(tex.read(), dtype="<f4").reshape(h, w)
    return np.ascontiguousarray(a[::-1] if flip_rows else a)


# --------------------------------------------------------------------------- output


def atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def npy_bytes(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def png_bytes(a: np.ndarray) -> bytes | None:
    try:
        from PIL import Image
    except ImportError:
        return None
    import io

    if a.dtype != np.uint8:  # previews of float stages: values as they are, clamped
        a = (np.clip(np.nan_to_num(a), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if a.ndim == 3 and a.shape[2] == 2:
        a = np.concatenate([a, np.zeros(a.shape[:2] + (1,), np.uint8)], axis=2)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def write_stages(out: Path, stages: dict[str, np.ndarray], info: dict) -> None:
    for name, a in stages.items():
        atomic_write(out / "stages" / f"{name}.npy", npy_bytes(a))
        png = png_bytes(a)
        if png is not None:
            atomic_write(out / "stages" / f"{name}.png", png)
    atomic_write(out / "port.json", (json.dumps(info, indent=1) + "\n").encode())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Render a softpond port kit with OpenGL 3.3 (moderngl).")
    ap.add_argument("export_dir", help="port kit folder (softpond export CASE DIR)")
    ap.add_argument("out_dir", help="where stages/<stage>.npy|.png and port.json go")
    ap.add_argument("--map-format", choices=("unorm8", "float32"), default="unorm8",
                    help="reflection/refraction targets: RGBA8 like a GPU port (default) or RGBA32F like softpond")
    ap.add_argument("--positions", choices=("matrix", "clip"), default="matrix",
                    help="transform the vertices with the kit's matrices (default) or use softpond's clip positions")
    ap.add_argument("--y-flip", choices=("readback", "projection"), default="readback",
                    help="render in GL's orientation and flip the rows when reading back (default), or flip y in "
                         "the projection so that GL's rows are the kit's (then GL's tie rule matches D3D's)")
    ap.add_argument("--shader-dir", default=str(HERE), help="folder of the GLSL files (default: next to this script)")
    args = ap.parse_args(argv)
    kit = Kit(args.export_dir)
    ctx = create_context()
    renderer = Renderer(ctx, kit, map_format=args.map_format, positions=args.positions, y_flip=args.y_flip,
                        shader_dir=args.shader_dir)
    stages = renderer.render()
    info = dict(port="softpond ports/gl (GLSL 330, moderngl)", renderer=ctx.info["GL_RENDERER"],
                gl_version=ctx.info["GL_VERSION"], map_format=args.map_format, positions=args.positions, y_flip=args.y_flip,
                case=kit.m.get("case"), stages=sorted(stages))
    write_stages(Path(args.out_dir), stages, info)
    print(f"render.py: {info['renderer']}: wrote {len(stages)} stages to {args.out_dir}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
