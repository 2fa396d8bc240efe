#!/usr/bin/env python
"""A reference GPU port of softpond: GLSL 330 through moderngl.

    python ports/gl/render.py EXPORT_DIR OUT_DIR [--map-format kit|unorm8|float32]
        [--positions matrix|clip] [--y-flip readback|projection] [--shader-dir DIR]
        [--backend egl|default] [--renderer TEXT]

reads a port kit (``softpond export CASE EXPORT_DIR``), renders the refraction pass, the
reflection pass and the main pass with the water, and writes every stage to
``OUT_DIR/stages/<stage>.npy`` (uint8 for 8-bit targets, float32 for float targets) and
``.png``, plus ``OUT_DIR/port.json`` (renderer, options). Check it with
``softpond compare EXPORT_DIR OUT_DIR``.

It needs numpy, moderngl and (for the PNGs) Pillow -- not softpond: it is the example to copy
for a port of your own, in any language. It runs headless through EGL (Mesa llvmpipe with
``EGL_PLATFORM=surfaceless``, or a GPU's EGL driver), or through moderngl's default context
with ``--backend default``; it never falls back from one to the other, names the renderer it
got (stderr and ``port.json``) and, with ``--renderer TEXT``, refuses any renderer whose name
lacks TEXT. Exit codes: 0 done, 2 a kit it cannot render (a sampler mode it does not map, an
unknown filter: named by its manifest key, before any GL work), 3 no context or not the
renderer asked for.

The GL objects (textures, samplers, render targets, framebuffers, buffers, vertex arrays,
programs, timer queries) are made once per kit, reused by every ``Renderer.render()`` and freed
by ``Renderer.release()`` (or ``with Renderer(...)``). ``render(read_back=False)`` returns the
GPU time of each pass from GL timer queries (``GL_TIME_ELAPSED``).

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
  filter), never ``glGenerateMipmap``; one GL sampler object per texture from the kit's
  ``textures.<name>.sampler``, per axis: ``wrap`` is ``GL_REPEAT``, ``clamp``
  ``GL_CLAMP_TO_EDGE``, ``mirror`` ``GL_MIRRORED_REPEAT``, ``border`` ``GL_CLAMP_TO_BORDER``
  with the sampler's ``border_color`` (0 by default, as softpond's); unknown modes and filters
  are refused. moderngl's samplers cannot set ``GL_MIRRORED_REPEAT`` or one axis only to
  ``GL_CLAMP_TO_BORDER``, so the port makes its sampler objects itself (``SamplerObject``:
  ``glGenSamplers``, ``glSamplerParameter*``, ``glBindSampler``, from the context's
  ``eglGetProcAddress`` or ``glXGetProcAddressARB``);
- targets: the maps as the kit stores them (``map_samplers.<map>.stored_as``: RGBA8, or RGBA32F
  for ``float32``; ``--map-format`` overrides it), the frame RGBA8, depth 24-bit, cleared to
  white and 1.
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
FILTERS = ("nearest", "bilinear", "trilinear")  # softpond's (texture/sampler.py)
ADDRESS = {"wrap": "repeat", "clamp": "clamp-to-edge", "mirror": "mirrored-repeat", "border": "clamp-to-border"}
# GL's enums for the sampler objects (SamplerObject): glSamplerParameter names and values
GL_WRAP = {"repeat": 0x2901, "clamp-to-edge": 0x812F, "mirrored-repeat": 0x8370, "clamp-to-border": 0x812D}
GL_TEXTURE_MAG_FILTER, GL_TEXTURE_MIN_FILTER, GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T = 0x2800, 0x2801, 0x2802, 0x2803
GL_TEXTURE_BORDER_COLOR, GL_TEXTURE_MIN_LOD, GL_TEXTURE_MAX_LOD = 0x1004, 0x813A, 0x813B
GL_NEAREST, GL_LINEAR, GL_LINEAR_MIPMAP_LINEAR = 0x2600, 0x2601, 0x2703


class Refused(Exception):
    """A kit this port cannot render as it says: exit 2, one line naming the manifest key."""


class NoContext(Exception):
    """No OpenGL 3.3 context of the kind asked for: exit 3."""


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


def create_context(backend: str = "egl", renderer: str | None = None):
    """An OpenGL 3.3 context from ``backend`` only ("egl": headless, ``EGL_PLATFORM=surfaceless``
    unless set; "default": moderngl's default, GLX on Linux). Never another: NoContext says
    what failed. ``renderer``: a text the GL_RENDERER string must contain (case-insensitive)."""
    try:
        import moderngl
    except ImportError as e:
        raise NoContext(f"the moderngl package is not installed ({e}); pip install moderngl") from None

    if backend not in ("egl", "default"):
        raise NoContext(f"--backend: {backend!r} is not one of ['egl', 'default']")
    if backend == "egl":
        os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    try:
        ctx = moderngl.create_standalone_context(require=330, **({"backend": "egl"} if backend == "egl" else {}))
    except Exception as e:  # noqa: BLE001 - any failure: no context of this kind
        raise NoContext(f"no OpenGL 3.3 context through {backend} ({str(e).splitlines()[0] if str(e) else type(e).__name__})"
                        " and no fallback to another backend") from None
    found = ctx.info.get("GL_RENDERER", "?")
    if renderer is not None and renderer.lower() not in found.lower():
        ctx.release()
        raise NoContext(f"--renderer {renderer!r}: the {backend} context's renderer is {found!r}")
    return ctx


def sampler_state(kit: "Kit", name: str) -> dict:
    """The kit's sampler of texture ``name`` (``textures.<name>.sampler``) as GL state, or Refused."""
    info = kit.m.get("textures", {}).get(name)
    if info is None:
        raise Refused(f"textures.{name}: missing from the kit's manifest")
    return _gl_sampler(info.get("sampler", {}), f"textures.{name}.sampler", len(info.get("levels", [])))


def _gl_sampler(s: dict, key: str, nlevels: int) -> dict:
    filt = s.get("filter")
    if filt not in FILTERS:
        raise Refused(f"{key}.filter: {filt!r} is not one of {list(FILTERS)}")
    address = s.get("address")
    pair = [address, address] if isinstance(address, str) else address
    if not isinstance(pair, list) or len(pair) != 2:
        raise Refused(f"{key}.address: {address!r} is neither a mode nor a pair (u, v)")
    for axis, mode in zip("uv", pair):
        if mode not in ADDRESS:
            raise Refused(f"{key}.address: {mode!r} ({axis}) is not one of {sorted(ADDRESS)}")
    bias = s.get("lod_bias", 0.0)
    if isinstance(bias, bool) or not isinstance(bias, (int, float)) or not np.isfinite(bias):
        raise Refused(f"{key}.lod_bias: {bias!r} is not a finite number")
    border = s.get("border_color", [0.0, 0.0, 0.0, 0.0])
    if not (isinstance(border, list) and len(border) in (1, 3, 4)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in border)):
        raise Refused(f"{key}.border_color: {border!r} is not 1, 3 or 4 finite numbers")
    border = (list(border) * 4)[:4] if len(border) == 1 else list(border) + [0.0] * (4 - len(border))
    return dict(filter=filt, mips=filt == "trilinear" and nlevels > 1, wrap=[ADDRESS[m] for m in pair],
                border_color=[float(v) for v in border], lod_bias=float(bias))


def kit_map_format(kit: "Kit") -> str:
    """How the kit stores the maps (``map_samplers.<map>.stored_as``), or Refused."""
    stored = {name: s.get("stored_as", "unorm8") for name, s in kit.m.get("map_samplers", {}).items()}
    for name, fmt in stored.items():
        if fmt not in ("unorm8", "float32"):
            raise Refused(f"map_samplers.{name}.stored_as: {fmt!r} is not one of ['float32', 'unorm8']")
    if len(set(stored.values())) > 1:
        raise Refused(f"map_samplers: the maps are stored as {stored}; this port keeps both in one format")
    return next(iter(stored.values()), "unorm8")


def check_kit(kit: "Kit") -> None:
    """Everything this port would refuse, before any GL work (Refused)."""
    for name in kit.m.get("textures", {}):
        sampler_state(kit, name)
    kit_map_format(kit)
    w = kit.m.get("water", {})
    if w.get("map_filter") not in FILTERS:
        raise Refused(f"water.map_filter: {w.get('map_filter')!r} is not one of {list(FILTERS)}")
    for name, s in kit.m.get("map_samplers", {}).items():
        st = _gl_sampler(s, f"map_samplers.{name}", 1)
        if st["wrap"] != ["clamp-to-edge", "clamp-to-edge"] or st["filter"] != w["map_filter"]:
            raise Refused(f"map_samplers.{name}: {s.get('filter')!r}/{s.get('address')!r}: this port samples its maps "
                          "with water.map_filter and clamp only")
    if w.get("profile") not in ("paper", "luna-demo"):
        raise Refused(f"water.profile: {w.get('profile')!r} is not one of ['paper', 'luna-demo']")
    for p in kit.m.get("passes", []):
        for e in p.get("meshes", []):
            if e.get("material") == "textured" and e.get("texture") not in kit.m.get("textures", {}):
                raise Refused(f"passes.{p.get('name')}.meshes.{e.get('name')}.texture: {e.get('texture')!r} is not "
                              "a texture of the kit (a textured mesh samples its own)")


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


class GL:
    """The GL entry points of sampler objects, which moderngl's samplers do not expose in full
    (no ``GL_MIRRORED_REPEAT``, no border on one axis only): from the current context's loader,
    ``eglGetProcAddress`` (an EGL context) or ``glXGetProcAddressARB`` (GLX)."""

    def __init__(self):
        import ctypes

        get = None
        try:
            egl = ctypes.CDLL("libEGL.so.1")
            egl.eglGetCurrentContext.restype = ctypes.c_void_p
            if egl.eglGetCurrentContext():
                get = egl.eglGetProcAddress
        except OSError:
            pass
        if get is None:
            try:
                get = ctypes.CDLL("libGL.so.1").glXGetProcAddressARB
            except (OSError, AttributeError):
                raise NoContext("no EGL or GLX loader for the GL sampler functions (libEGL.so.1, libGL.so.1)") from None
        get.restype, get.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
        self.ctypes, self._get = ctypes, get
        uint, enum, f32p = ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_float)
        load = self.function
        self.gen_samplers = load("glGenSamplers", None, ctypes.c_int, ctypes.POINTER(uint))
        self.delete_samplers = load("glDeleteSamplers", None, ctypes.c_int, ctypes.POINTER(uint))
        self.bind_sampler = load("glBindSampler", None, uint, uint)
        self.parameter_i = load("glSamplerParameteri", None, uint, enum, ctypes.c_int)
        self.parameter_f = load("glSamplerParameterf", None, uint, enum, ctypes.c_float)
        self.parameter_fv = load("glSamplerParameterfv", None, uint, enum, f32p)
        self.get_error = load("glGetError", enum)

    def function(self, name: str, restype, *argtypes):
        """The GL entry point ``name`` as a ctypes function (NoContext when the loader has none)."""
        address = self._get(name.encode())
        if not address:
            raise NoContext(f"{name}: not found by the context's loader")
        return self.ctypes.CFUNCTYPE(restype, *argtypes)(address)


class SamplerObject:
    """One GL sampler object with a kit sampler's state (``sampler_state``): filters, the wrap
    mode of each axis, the border colour and the LOD range (level 0 only without mips)."""

    def __init__(self, gl: GL, st: dict, nlevels: int):
        ct = gl.ctypes
        for _ in range(16):  # an error left by earlier calls is not this object's
            if not gl.get_error():
                break
        self.gl, name = gl, ct.c_uint(0)
        gl.gen_samplers(1, ct.byref(name))
        self.name = name.value
        flt = GL_NEAREST if st["filter"] == "nearest" else GL_LINEAR
        gl.parameter_i(self.name, GL_TEXTURE_MIN_FILTER, GL_LINEAR_MIPMAP_LINEAR if st["mips"] else flt)
        gl.parameter_i(self.name, GL_TEXTURE_MAG_FILTER, flt)
        gl.parameter_i(self.name, GL_TEXTURE_WRAP_S, GL_WRAP[st["wrap"][0]])
        gl.parameter_i(self.name, GL_TEXTURE_WRAP_T, GL_WRAP[st["wrap"][1]])
        gl.parameter_fv(self.name, GL_TEXTURE_BORDER_COLOR, (ct.c_float * 4)(*st["border_color"]))
        gl.parameter_f(self.name, GL_TEXTURE_MIN_LOD, 0.0)
        gl.parameter_f(self.name, GL_TEXTURE_MAX_LOD, float(nlevels - 1) if st["mips"] else 0.0)
        error = gl.get_error()
        if error:
            raise RuntimeError(f"render.py: a GL sampler object for {st} failed (GL error 0x{error:04x})")

    def use(self, unit: int) -> None:
        self.gl.bind_sampler(unit, self.name)

    def release(self) -> None:
        if self.name:
            self.gl.delete_samplers(1, self.gl.ctypes.byref(self.gl.ctypes.c_uint(self.name)))
            self.name = 0


class Textures:
    """The kit's textures as GL textures with the kit's mip levels, and a GL sampler object each."""

    def __init__(self, ctx, kit: Kit):
        import moderngl

        self.ctx, self.kit, self.tex, self.samplers = ctx, kit, {}, {}
        self.moderngl = moderngl
        self.gl = GL()

    def get(self, name: str):
        if name in self.tex:
            return self.tex[name]
        info = self.kit.m["textures"][name]
        st = sampler_state(self.kit, name)
        levels = info["levels"]
        lv0 = self.kit.array(levels[0]["npy"])
        h, w, c = lv0.shape
        tex = self.ctx.texture((w, h), c, np.ascontiguousarray(lv0, "<f4").tobytes(), dtype="f4")
        if st["mips"]:
            # allocates the chain; every level is then replaced by the kit's (portlint: allow gpu-mips)
            tex.build_mipmaps(0, len(levels) - 1)
            for lv in levels[1:]:
                data = np.ascontiguousarray(self.kit.array(lv["npy"]), "<f4")
                tex.write(data.tobytes(), level=lv["level"])
        self.tex[name], self.samplers[name] = tex, SamplerObject(self.gl, st, len(levels))
        return tex

    def use(self, name: str, unit: int) -> None:
        self.get(name).use(unit)
        self.samplers[name].use(unit)

    def release(self) -> None:
        for obj in (*self.tex.values(), *self.samplers.values()):
            obj.release()
        self.tex.clear()
        self.samplers.clear()


# --------------------------------------------------------------------------- the renderer


class Renderer:
    def __init__(self, ctx, kit: Kit, *, map_format="kit", positions="matrix", y_flip="readback", shader_dir=HERE):
        self.ctx, self.kit, self.m = ctx, kit, kit.m
        # the maps' targets: as the kit stores them (map_samplers.<map>.stored_as) unless asked otherwise
        self.map_format = kit_map_format(kit) if map_format == "kit" else map_format
        self.positions, self.shader_dir = positions, Path(shader_dir)
        self.flipped = y_flip == "projection"  # else: GL's orientation, rows flipped on read-back
        # GL's 2x2 derivative quads pair window rows from the bottom, D3D's (softpond's) from the
        # top: with an odd height and rows bottom-up, they would pair other rows, and every
        # dFdx/dFdy (so the spec's LOD) would differ. The main pass then draws into a target one
        # row taller, its picture in rows 1..H, which pairs the rows D3D pairs.
        mh = next(p["target"]["height"] for p in self.m["passes"] if p["name"] == "main")
        self.main_pad = 1 if (mh % 2 == 1 and not self.flipped) else 0
        self.textures = Textures(ctx, kit)
        self.d3d_z = self.m["clip_z"] == "d3d"
        self.meshes = {name: kit.mesh(name) for name in self.m["meshes"]}
        self.programs, self.vaos, self.buffers = {}, {}, []
        self.targets = None  # made by the first render(), reused by the next ones
        self.queries = {k: ctx.query(time=True) for k in ("refraction_map", "reflection_map", "main")}
        self.timings = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    def release(self) -> None:
        """Free every GL object this renderer made (the context stays the caller's)."""
        objects = [*self.vaos.values(), *self.buffers, *self.programs.values()]
        if self.targets is not None:
            objects += self.targets["all"]
        for obj in objects:
            obj.release()
        for q in self.queries.values():  # moderngl 5.13 has no Query.release: freed with the context
            if hasattr(q, "release"):
                q.release()
        self.vaos.clear()
        self.buffers.clear()
        self.programs.clear()
        self.queries.clear()
        self.targets = None
        self.textures.release()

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
            fs = shader_source("water.frag", defines, self.shader_dir, libs=("common.glsl", "lod.glsl"))
        else:
            # textured (a scene file's mesh): the column shader with the mesh's own texture
            frag = {"terrain": "terrain.frag", "column": "column.frag", "textured": "column.frag",
                    "sky": "sky.frag"}.get(material)
            if frag is None:
                raise SystemExit(f"render.py: no shader for material {material!r}")
            attrs = {"terrain": ("HAS_NORMAL", "HAS_UV"), "column": ("HAS_NORMAL", "HAS_UV"),
                     "textured": ("HAS_NORMAL", "HAS_UV"), "sky": ("HAS_DIRECTION",)}
            defines += list(attrs[material])
            vs = shader_source("scene.vert", defines, self.shader_dir)
            libs = ("common.glsl",) if material == "sky" else ("common.glsl", "lit.glsl", "lod.glsl")
            fs = shader_source(frag, defines, self.shader_dir, libs=libs)
        prog = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
        self._material_uniforms(prog, material)
        self.programs[material] = prog
        return prog

    def _bind(self, prog, uniform: str, tex_name: str, unit: int) -> None:
        if uniform in prog:
            self.textures.use(tex_name, unit)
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
        elif material in ("column", "textured"):
            set_uniform(prog, "u_tile", mats[material]["tile"])
            set_uniform(prog, "u_ambient_k", mats[material]["ambient_k"])
        elif material == "sky":
            s = mats["sky"]
            for k in ("zenith", "horizon", "haze", "cloud_color", "cloud_scale", "cloud_cover"):
                set_uniform(prog, f"u_{k}", s[k])
        elif material == "water":
            mt = w["material"]
            main = next(p for p in self.m["passes"] if p["name"] == "main")
            main_w, main_h = main["target"]["width"], main["target"]["height"]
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
                ("u_map_lod_step", [1.0 / main_w, 1.0 / main_h]),  # the main target's (W, H): spec.md, Samplers
            ):
                set_uniform(prog, name, value)

    def _textures_for(self, prog, material: str, texture: str | None = None) -> None:
        units = {"terrain": (("u_sand", "sand"), ("u_grass", "grass"), ("u_rock", "rock")),
                 "column": (("u_stone", "stone"),), "textured": (("u_stone", texture),), "sky": (("u_clouds", "clouds"),),
                 "water": (("u_wave_map0", "wave_map0"), ("u_wave_map1", "wave_map1"), ("u_bias_map", "bias_map"),
                           ("u_terrain_height", "terrain_height"))}[material]
        for unit, (uniform, tex) in enumerate(units):
            if tex in self.m["textures"]:
                self._bind(prog, uniform, tex, unit)

    def vertex_array(self, prog, mesh_name: str, clip_rel: str | None):
        """The mesh's vertex array for ``prog`` (made once: buffers and all)."""
        key = (id(prog), mesh_name, clip_rel if self.positions == "clip" else None)
        if key not in self.vaos:
            self.vaos[key] = self._make_vertex_array(prog, mesh_name, clip_rel)
        return self.vaos[key]

    def _make_vertex_array(self, prog, mesh_name: str, clip_rel: str | None):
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
                self.buffers.append(content[-1][0])
        ibo = self.ctx.buffer(np.ascontiguousarray(arrays["indices"], "<i4").tobytes())
        self.buffers.append(ibo)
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

    def _make_targets(self) -> dict:
        """Every render target and framebuffer of the frame, made once per kit."""
        mgl = self.textures.moderngl
        passes = {p["name"]: p for p in self.m["passes"]}
        t, made = {}, []
        for name in ("refraction", "reflection"):
            w, h = passes[name]["target"]["width"], passes[name]["target"]["height"]
            color, depth = self._target(w, h, self.map_format), self.ctx.depth_texture((w, h))
            flt = mgl.NEAREST if self.m["water"]["map_filter"] == "nearest" else mgl.LINEAR
            color.filter = (flt, flt)
            if self.m["water"]["map_filter"] == "trilinear":
                color.build_mipmaps()  # allocates the chain; rebuilt after each pass (portlint: allow gpu-mips)
                color.filter = (mgl.LINEAR_MIPMAP_LINEAR, mgl.LINEAR)
            color.repeat_x = color.repeat_y = False  # CLAMP_TO_EDGE (the maps' sampler)
            fbo = self.ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
            t[name] = (color, depth, fbo)
            made += [fbo, color, depth]
        main = passes["main"]
        w, h = main["target"]["width"], main["target"]["height"]
        h += self.main_pad
        color, depth = self._target(w, h, "unorm8"), self.ctx.depth_texture((w, h))
        debug = [self._target(w, h, "float32") for _ in range(WATER_OUTPUTS - 1)]
        scene_fbo = self.ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
        water_fbo = self.ctx.framebuffer(color_attachments=[color, *debug], depth_attachment=depth)
        debug_fbos = [self.ctx.framebuffer(color_attachments=[d]) for d in debug]
        t["main"] = (color, depth, scene_fbo, water_fbo, debug, debug_fbos)
        made += [scene_fbo, water_fbo, *debug_fbos, color, depth, *debug]
        t["all"] = made
        return t

    def _draw_meshes(self, p: dict, materials_filter) -> None:
        for entry in p["meshes"]:
            if not materials_filter(entry["material"]):
                continue
            prog = self.program(entry["material"])
            upload_matrix(prog, "u_world_to_clip", p["world_to_clip"])
            plane = p["clip_plane"]
            set_uniform(prog, "u_clip_plane", plane if plane is not None else [0.0, 0.0, 0.0, 1.0])
            self._textures_for(prog, entry["material"], entry.get("texture"))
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
        pad = self.main_pad if p["name"] == "main" else 0  # the picture's rows start at GL row pad
        fbo.use()
        fbo.viewport = (0, pad, w, h)
        fbo.scissor = None
        cc = p["clear_color"]
        fbo.clear(cc[0], cc[1], cc[2], 1.0, depth=p["clear_depth"])
        if p["scissor"] is not None:
            x0, y0, x1, y1 = p["scissor"]
            # GL counts rows from the bottom; with y flipped the kit's rows are GL's rows
            fbo.scissor = (x0, y0 if self.flipped else pad + h - y1, x1 - x0, y1 - y0)
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.depth_func = "<"
        if p["clip_plane"] is not None:
            self.ctx.enable_direct(CLIP_DISTANCE0)
        else:
            self.ctx.disable_direct(CLIP_DISTANCE0)

    def map_pass(self, p: dict):
        color, depth, fbo = self.targets[p["name"]]
        self._begin(fbo, p)
        if p["drawn"]:  # drawn: false -- cleared, nothing drawn (the spec, Passes)
            self._draw_meshes(p, lambda mat: mat != "water")
        self.ctx.disable_direct(CLIP_DISTANCE0)
        fbo.scissor = None
        if self.m["water"]["map_filter"] == "trilinear":
            # GL's own mips of its own map (softpond: box filter of its map) (portlint: allow gpu-mips)
            color.build_mipmaps()
        return color, depth

    def _settle(self) -> None:
        """Wait for every draw before reading a target back. glGetTexImage should do that by
        itself, but Mesa 22.3's llvmpipe, with its threads descheduled by other processes, was
        seen to return a map some of whose tiles still held the clear colour or lacked a draw
        (13 of 50 read-backs of one Renderer beside two busy processes; 0 of 60 with this wait)."""
        self.ctx.finish()

    def render(self, read_back: bool = True) -> dict[str, np.ndarray]:
        """All passes; the stages as arrays. ``read_back=False`` (benchmarks) reads nothing back
        and returns ``self.timings`` instead: GPU seconds per pass from timer queries."""
        if self.targets is None:
            self.targets = self._make_targets()
        passes = {p["name"]: p for p in self.m["passes"]}
        stages = {}
        with self.queries["refraction_map"]:
            self.refract_tex, rdepth = self.map_pass(passes["refraction"])
        with self.queries["reflection_map"]:
            self.reflect_tex, ldepth = self.map_pass(passes["reflection"])
        if read_back:
            self._settle()
            stages["refraction_map"] = read_texture(self.refract_tex, self.map_format, not self.flipped)
            stages["refraction_depth"] = read_depth(rdepth, not self.flipped)
            stages["reflection_map"] = read_texture(self.reflect_tex, self.map_format, not self.flipped)
            stages["reflection_depth"] = read_depth(ldepth, not self.flipped)

        main = passes["main"]
        w, h = main["target"]["width"], main["target"]["height"]
        color, depth, scene_fbo, water_fbo, debug, debug_fbos = self.targets["main"]
        with self.queries["main"]:
            self._begin(scene_fbo, main)
            self._draw_meshes(main, lambda mat: mat != "water")
            if read_back:
                self._settle()
                stages["scene"] = read_texture(color, "unorm8", not self.flipped)[:h, :, :3]
            for f in debug_fbos:  # the debug targets start at 0; the final target keeps the scene
                f.clear(0.0, 0.0, 0.0, 0.0)
            water_fbo.use()
            water_fbo.viewport = (0, self.main_pad, w, h)
            self._draw_meshes(main, lambda mat: mat == "water")
        # GPU seconds per pass (waits for the GPU). moderngl reads the 32-bit result: 2^32 - 1 ns
        # is its "no result" (llvmpipe's first query of a context) and is reported as None.
        self.timings = {k: (None if q.elapsed >= 0xFFFFFFFF else q.elapsed * 1e-9) for k, q in self.queries.items()}
        if not read_back:
            return self.timings
        self._settle()
        # rows top-down: the padding row (GL's row 0) is the last one, cut off ([:h])
        stages["final"] = resolve(read_texture(color, "unorm8", not self.flipped)[:h, :, :3], self.m["size"])
        stages["depth"] = np.ascontiguousarray(read_depth(depth, not self.flipped)[:h])
        wn, uvp, refr, refl, spec = (read_texture(t, "float32", not self.flipped)[:h] for t in debug)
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


def resolve(final: np.ndarray, size) -> np.ndarray:
    """The final frame at the kit's ``size``: a main pass of k times the size per axis
    (``render.supersample``; spec.md, Passes) is box-filtered k x k, its 8-bit samples
    averaged in float64 and stored as float32 (softpond averages the unsaturated float colours,
    then saturates: the two differ by the samples' rounding, and where a sample is above 1)."""
    w, h = int(size[0]), int(size[1])
    if final.shape[:2] == (h, w):
        return final
    k = final.shape[1] // w
    if final.shape[:2] != (h * k, w * k):
        raise SystemExit(f"render.py: the main pass is {final.shape[1]}x{final.shape[0]}, not a multiple of size {w}x{h}")
    a = final.astype(np.float64) / 255.0
    acc = np.zeros((h, w, a.shape[2]), np.float64)
    for dy in range(k):
        for dx in range(k):
            acc += a[dy::k, dx::k]
    return (acc / (k * k)).astype(np.float32)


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
    ap.add_argument("--map-format", choices=("kit", "unorm8", "float32"), default="kit",
                    help="reflection/refraction targets: as the kit stores the maps (default: its map_samplers' "
                         "stored_as, RGBA8 unless the scene's map_format is float32), RGBA8, or RGBA32F")
    ap.add_argument("--positions", choices=("matrix", "clip"), default="matrix",
                    help="transform the vertices with the kit's matrices (default) or use softpond's clip positions")
    ap.add_argument("--y-flip", choices=("readback", "projection"), default="readback",
                    help="render in GL's orientation and flip the rows when reading back (default), or flip y in "
                         "the projection so that GL's rows are the kit's (then GL's tie rule matches D3D's)")
    ap.add_argument("--shader-dir", default=str(HERE), help="folder of the GLSL files (default: next to this script)")
    ap.add_argument("--backend", choices=("egl", "default"), default="egl",
                    help="the context: EGL, headless (default), or moderngl's default (GLX); never the other")
    ap.add_argument("--renderer", default=None, metavar="TEXT",
                    help="refuse (exit 3) a context whose GL_RENDERER does not contain TEXT, e.g. NVIDIA or llvmpipe")
    args = ap.parse_args(argv)
    kit = Kit(args.export_dir)
    try:
        check_kit(kit)  # every refusal before any GL work
    except Refused as e:
        print(f"render.py: {e}", file=sys.stderr)
        return 2
    try:
        ctx = create_context(args.backend, args.renderer)
    except NoContext as e:
        print(f"render.py: {e}", file=sys.stderr)
        return 3
    try:
        renderer = Renderer(ctx, kit, map_format=args.map_format, positions=args.positions, y_flip=args.y_flip,
                            shader_dir=args.shader_dir)
    except NoContext as e:  # the context has no loader for the sampler functions
        ctx.release()
        print(f"render.py: {e}", file=sys.stderr)
        return 3
    with renderer:
        print(f"render.py: renderer: {ctx.info['GL_RENDERER']} ({ctx.info['GL_VENDOR']}, {ctx.info['GL_VERSION']}, "
              f"{args.backend})", file=sys.stderr)
        stages = renderer.render()
        gpu_ms = {k: None if v is None else round(v * 1e3, 3) for k, v in renderer.timings.items()}
    info = dict(port="softpond ports/gl (GLSL 330, moderngl)", renderer=ctx.info["GL_RENDERER"],
                vendor=ctx.info["GL_VENDOR"], gl_version=ctx.info["GL_VERSION"], backend=args.backend,
                map_format=renderer.map_format, positions=args.positions, y_flip=args.y_flip,
                case=kit.m.get("case"), stages=sorted(stages), gpu_ms=gpu_ms,
                gpu_ms_note="GL_TIME_ELAPSED per pass of this run, read-backs of the map and scene stages included")
    ctx.release()
    write_stages(Path(args.out_dir), stages, info)
    print(f"render.py: {info['renderer']}: wrote {len(stages)} stages to {args.out_dir}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
