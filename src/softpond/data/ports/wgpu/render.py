#!/usr/bin/env python
"""A second reference GPU port of softpond: WGSL through the ``wgpu`` Python package (WebGPU).

    python ports/wgpu/render.py KIT OUT [--adapter TEXT] [--backend vulkan|any]
        [--clip auto|hardware|discard] [--shader-dir DIR]

reads a port kit (``softpond export CASE KIT``), renders the refraction pass, the reflection
pass and the main pass with the water (paper §2-§4), and writes every stage to
``OUT/stages/<stage>.npy`` (uint8 from 8-bit targets, float32 from float targets) and
``.png``, plus ``OUT/port.json`` (the adapter it ran on, the options). Check it with
``softpond compare KIT OUT``. It needs numpy, wgpu and (for the PNGs) Pillow, not softpond.

It is written from the kit's conventions (the kit's README.md, docs/conventions.md and
docs/porting.md), not from ports/gl. WebGPU is closer to D3D than GL is (ports/wgpu/README.md
has the table):

- matrices: the kit's row-vector ``M`` uploaded row by row into a column-major ``mat4x4f``:
  WGSL holds ``transpose(M)``, and ``m * vec4f(p, 1)`` is ``[p, 1] . M``;
- clip-space z: WebGPU clips ``0 <= z <= w`` like D3D: unchanged; a kit with ``clip_z = "gl"``
  gets ``z' = 0.5 (z + w)`` (window depth ``0.5 z/w + 0.5``, the kit's own);
- framebuffer and texture origins: top-left in WebGPU as in D3D, NDC y up: no row flip on
  read-back, the scissor as it is, this port's maps sampled at ``(u, v)`` unchanged, and the
  picture as on screen, so D3D9's front faces are WebGPU's ``front_face = "cw"``;
- clip plane: the adapter's ``clip-distances`` feature when it has one (WebGPU core has no
  user clip distances), else ``discard`` where the interpolated plane distance is negative;
- textures: rgba32float / r32float with every mip level from the kit (WebGPU cannot generate
  mips; this port never builds its own for the kit's textures), filtered (the adapter's
  ``float32-filterable`` feature is required); samplers from the kit: filters and the address
  modes ``wrap`` (repeat), ``clamp`` (clamp-to-edge) and ``mirror`` (mirror-repeat), per axis.
  WebGPU has no border colour: where the wave maps' ``address`` has ``border`` (the only
  textures a kit gives it), water.wgsl filters them itself with ``textureLoad`` (the spec's
  Samplers: the taps addressed per axis, an out-of-range tap the kit's ``border_color``); any
  other texture with ``border`` is refused. WebGPU samplers have no LOD bias: it is added to
  the spec's LOD (``textureSampleLevel``);
- targets: the maps as the kit stores them (``map_samplers.<map>.stored_as``: RGBA8, or
  rgba32float for ``float32``), an RGBA8 frame, depth32float, cleared to white and 1; read back through
  buffers whose rows are padded to 256 bytes.

The adapter is never chosen silently: it is named on stderr and in ``port.json``; ``--backend
vulkan`` (the default) refuses any other backend (wgpu also offers OpenGL, Metal, D3D12), and
``--adapter TEXT`` refuses an adapter whose name does not contain TEXT. Exit codes: 0 done, 2 bad
input or a kit this port cannot render (one line on stderr naming the key or file, before any
work), 3 no usable adapter.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEBUG_TARGETS = 5  # water.wgsl outputs 1-5

FILTERS = ("nearest", "bilinear", "trilinear")  # softpond.texture.sampler.FILTERS
ADDRESS = {"wrap": "repeat", "clamp": "clamp-to-edge", "mirror": "mirror-repeat"}  # "border": water.wgsl's own
# The textures whose ``border`` water.wgsl emulates (WAVE_BORDER); the kit gives no other texture border.
BORDER_EMULATED = ("wave_map0", "wave_map1")
MODE_INDEX = {"wrap": 0, "clamp": 1, "mirror": 2, "border": 3}  # water.wgsl's address() (softpond's ADDRESS_MODES)
FILTER_INDEX = {"nearest": 0, "bilinear": 1, "trilinear": 2}
MAP_FORMATS = {"unorm8": "rgba8unorm", "float32": "rgba32float"}  # the kit's map_samplers.<map>.stored_as
MATERIAL_TEXTURES = {"terrain": ("sand", "grass", "rock"), "column": ("stone",), "sky": ("clouds",)}
# textured (a scene file's mesh): the column shader with the mesh's own texture (its kit entry's
# ``texture``) in the stone's place
SHADER_OF = {"textured": "column"}


class Refused(Exception):
    """A kit (or an option) this port cannot render as asked: exit 2, one line."""


class NoAdapter(Exception):
    """No adapter that the options allow: exit 3."""


# --------------------------------------------------------------------------- the kit


class Kit:
    """The kit folder: manifest.json and the .npy files it names, checked before any work."""

    def __init__(self, root):
        self.root = Path(root)
        path = self.root / "manifest.json"
        if not path.is_file():
            raise Refused(f"{path} not found (make a kit with `softpond export CASE DIR`)")
        try:
            self.m = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise Refused(f"{path}: not readable JSON ({e})") from None
        if not isinstance(self.m, dict) or self.m.get("format") != "softpond-port-kit" or self.m.get("version") != 1:
            raise Refused(f"{path}: not a version-1 softpond port kit (format/version)")
        for key in ("size", "clip_z", "passes", "meshes", "textures", "materials", "water"):
            if key not in self.m:
                raise Refused(f"{path}: key {key!r} missing")
        if self.m["clip_z"] not in ("d3d", "gl"):
            raise Refused(f"{path}: clip_z must be 'd3d' or 'gl', got {self.m['clip_z']!r}")
        names = [p.get("name") for p in self.m["passes"]]
        if names != ["refraction", "reflection", "main"]:
            raise Refused(f"{path}: passes must be refraction, reflection, main; got {names}")
        self._arrays = {}

    def array(self, rel: str, key: str) -> np.ndarray:
        if rel not in self._arrays:
            p = self.root / rel
            try:
                a = np.load(p, allow_pickle=False)
            except (OSError, ValueError) as e:
                raise Refused(f"{key}: {p}: not a readable .npy file ({e})") from None
            if a.dtype.kind == "f" and not np.isfinite(a).all():
                raise Refused(f"{key}: {p}: non-finite values")
            self._arrays[rel] = a
        return self._arrays[rel]


def address_pair(kit: Kit, name: str) -> list[str]:
    """The kit's address modes (u, v) of texture ``name``, or Refused."""
    address = kit.m["textures"][name].get("sampler", {}).get("address")
    pair = [address, address] if isinstance(address, str) else address
    if not isinstance(pair, list) or len(pair) != 2:
        raise Refused(f"textures.{name}.sampler.address: {address!r} is neither a mode nor a pair (u, v)")
    return pair


def sampler_state(kit: Kit, name: str) -> dict:
    """The kit's sampler of texture ``name`` as WebGPU sampler arguments, or Refused. A
    ``border`` axis (emulated in water.wgsl: ``BORDER_EMULATED``) gets clamp-to-edge here: that
    sampler is not used."""
    info = kit.m["textures"].get(name)
    if info is None:
        raise Refused(f"textures.{name}: missing from the kit's manifest")
    s = info.get("sampler", {})
    key = f"textures.{name}.sampler"
    filt = s.get("filter")
    if filt not in FILTERS:
        raise Refused(f"{key}.filter: {filt!r} is not one of {list(FILTERS)}")
    pair = address_pair(kit, name)
    for axis, mode in zip("uv", pair):
        if mode == "border" and name not in BORDER_EMULATED:
            raise Refused(f"{key}.address: 'border' ({axis}) has no WebGPU equivalent (WebGPU has no border "
                          f"colour; this port emulates it for {', '.join(BORDER_EMULATED)} only)")
        if mode not in ADDRESS and mode != "border":
            raise Refused(f"{key}.address: {mode!r} ({axis}) is not one of {sorted(ADDRESS) + ['border']}")
    if "border" in pair:
        border = s.get("border_color", [0.0, 0.0, 0.0, 0.0])
        if not (isinstance(border, list) and len(border) == 4
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in border)):
            raise Refused(f"{key}.border_color: {border!r} is not 4 finite numbers")
    bias = s.get("lod_bias", 0.0)
    if not isinstance(bias, (int, float)) or not np.isfinite(bias):
        raise Refused(f"{key}.lod_bias: {bias!r} is not a finite number")
    linear = "nearest" if filt == "nearest" else "linear"
    nlevels = len(info["levels"])
    return dict(
        address_mode_u=ADDRESS.get(pair[0], "clamp-to-edge"), address_mode_v=ADDRESS.get(pair[1], "clamp-to-edge"),
        mag_filter=linear, min_filter=linear,
        mipmap_filter="linear" if filt == "trilinear" else "nearest",
        # nearest and bilinear read level 0 (softpond's sampler; D3D's MIP_NONE)
        lod_min_clamp=0.0, lod_max_clamp=float(nlevels - 1) if filt == "trilinear" else 0.0,
    ), float(bias)


# --------------------------------------------------------------------------- WGSL


def preprocess(src: str, defines: set[str], origin: str) -> str:
    """Keep or drop the lines between ``// @if NAME``, ``// @else``, ``// @endif``."""
    out, stack = [], []
    for n, line in enumerate(src.splitlines(), 1):
        m = re.match(r"\s*// @(if|else|endif)\b\s*(\w*)", line)
        if m:
            kind, name = m.groups()
            if kind == "if":
                stack.append([name in defines, False])
            elif not stack:
                raise Refused(f"{origin}:{n}: @{kind} without @if")
            elif kind == "else":
                stack[-1][0] = not stack[-1][0]
            else:
                stack.pop()
            continue
        if all(s[0] for s in stack):
            out.append(line)
    if stack:
        raise Refused(f"{origin}: @if without @endif")
    return "\n".join(out) + "\n"


def shader(shader_dir: Path, name: str, defines: set[str]) -> str:
    parts = []
    if "clip_distances" in defines:
        parts.append("enable clip_distances;\n")
    for f in ("common.wgsl", name):
        p = shader_dir / f
        if not p.is_file():
            raise Refused(f"--shader-dir: {p} not found")
        parts.append(preprocess(p.read_text(), defines, str(p)))
    return "".join(parts)


# --------------------------------------------------------------------------- the device


def adapter_info(adapter) -> dict:
    i = adapter.info
    return {k: i.get(k) for k in ("vendor", "device", "description", "architecture", "adapter_type", "backend_type",
                                  "vendor_id", "device_id")}


def adapter_name(info: dict) -> str:
    return f"{info['device']} ({info['description']}; {info['backend_type']}, {info['adapter_type']})"


def choose_adapter(wanted: str | None, backend: str):
    """The adapter to run on, by the options; never another one (NoAdapter instead)."""
    import wgpu

    found = wgpu.gpu.enumerate_adapters_sync()
    seen = [adapter_name(adapter_info(a)) for a in found]
    ok = []
    for a in found:
        info = adapter_info(a)
        if backend != "any" and str(info["backend_type"]).lower() != backend:
            continue
        text = " ".join(str(info[k]) for k in ("vendor", "device", "description")).lower()
        if wanted and wanted.lower() not in text:
            continue
        ok.append(a)
    if not ok:
        want = f"backend {backend}" + (f" and a name containing {wanted!r}" if wanted else "")
        raise NoAdapter(f"no WebGPU adapter with {want}; found: {'; '.join(seen) or 'none'} "
                        "(lavapipe: apt-get install mesa-vulkan-drivers libvulkan1)")
    # among those allowed, wgpu's own high-performance choice when it is one of them
    pick = wgpu.gpu.request_adapter_sync(power_preference="high-performance")
    pinfo = adapter_info(pick) if pick is not None else None
    for a in ok:
        if pinfo is not None and adapter_info(a) == pinfo:
            return a
    return ok[0]


def open_device(adapter, clip: str):
    """The device with the features this port needs, and the clip method it will use."""
    feats = set(adapter.features)
    limits = adapter.limits
    if "float32-filterable" not in feats:
        raise NoAdapter(f"{adapter_name(adapter_info(adapter))}: no 'float32-filterable' feature; the kit's "
                        "float32 textures need filtering (this port does not convert them to 16-bit floats)")
    # rgba8unorm + 5 x rgba32float in the water pass; WebGPU counts each attachment at its
    # format's alignment (4 bytes of rgba8unorm padded to rgba32float's 8): 88
    bytes_needed = 8 + 16 * DEBUG_TARGETS
    if limits.get("max-color-attachment-bytes-per-sample", 0) < bytes_needed or limits.get("max-color-attachments", 0) < 6:
        raise NoAdapter(f"{adapter_name(adapter_info(adapter))}: the water pass needs 6 colour attachments and "
                        f"{bytes_needed} bytes per sample")
    has_hw = "clip-distances" in feats
    if clip == "hardware" and not has_hw:
        raise NoAdapter(f"--clip hardware: {adapter_name(adapter_info(adapter))} has no 'clip-distances' feature")
    method = "hardware" if (clip == "hardware" or (clip == "auto" and has_hw)) else "discard"
    required = ["float32-filterable"] + (["clip-distances"] if method == "hardware" else [])
    device = adapter.request_device_sync(
        required_features=required,
        required_limits={"max-color-attachment-bytes-per-sample": bytes_needed, "max-color-attachments": 6},
    )
    return device, method


# --------------------------------------------------------------------------- the renderer


def f32(values, n=4) -> list[float]:
    """A vector padded with zeros to n floats (WGSL's vec4f slots)."""
    v = [float(x) for x in np.asarray(values, dtype=np.float64).ravel()]
    return v + [0.0] * (n - len(v))


# WGSL's uniform layout (the WGSL spec, "Alignment and Size"): each member at the next multiple of
# its type's alignment, the struct's size a multiple of its largest; (floats, alignment in floats).
WGSL_TYPES = {"f32": (1, 1), "vec2f": (2, 2), "vec3f": (3, 4), "vec4f": (4, 4)}
_MEMBER = re.compile(r"^\s*(\w+)\s*:\s*(\w+)\s*,")


def struct_members(source: str, name: str) -> list[tuple[str, str]]:
    """The members ``(name, type)`` of ``struct NAME { ... }`` in a WGSL source, in order."""
    m = re.search(r"struct\s+" + name + r"\s*\{(.*?)\n\}", source, re.S)
    if m is None:
        raise Refused(f"the shader has no struct {name}")
    members = [(g.group(1), g.group(2)) for g in map(_MEMBER.match, m.group(1).splitlines()) if g]
    if any(t not in WGSL_TYPES for _, t in members):
        raise Refused(f"struct {name}: a member type this port does not pack: {members}")
    return members


def pack_struct(members: list[tuple[str, str]], values: dict) -> list[float]:
    """``values`` (member name -> number or vector, a vector shorter than its type zero-padded)
    laid out as the struct's ``members``: the uniform buffer's floats. The shader's struct is the
    one list of the members: a name without a value, or a value the struct does not have, is an
    error naming it."""
    if set(values) != {n for n, _ in members}:
        raise ValueError(f"uniform values {sorted(set(values) - {n for n, _ in members})} are not in the struct; "
                         f"its members {sorted({n for n, _ in members} - set(values))} have no value")
    out: list[float] = []
    for n, t in members:
        size, align = WGSL_TYPES[t]
        out += [0.0] * (-len(out) % align)
        v = [float(x) for x in np.asarray(values[n], dtype=np.float64).ravel()]
        if len(v) > size:
            raise ValueError(f"uniform {n}: {len(v)} values for a {t}")
        out += v + [0.0] * (size - len(v))
    largest = max(WGSL_TYPES[t][1] for _, t in members)
    return out + [0.0] * (-len(out) % largest)


def pad256(n: int) -> int:
    return (n + 255) // 256 * 256


class Renderer:
    def __init__(self, device, kit: Kit, clip_method: str, shader_dir: Path):
        import wgpu

        self.wgpu, self.device, self.kit, self.m = wgpu, device, kit, kit.m
        self.shader_dir = shader_dir
        self._structs: dict = {}
        self.defines = {"CLIP_HW", "clip_distances"} if clip_method == "hardware" else {"CLIP_DISCARD"}
        if self.m["clip_z"] == "gl":
            self.defines.add("GL_Z")
        self.w, self.h = (int(x) for x in self.m["size"])
        self.map_format = MAP_FORMATS[self.m.get("map_samplers", {}).get("refraction_map", {}).get("stored_as", "unorm8")]
        self.samplers = {}  # texture name -> (GPUSampler, lod bias)
        self.textures = {}
        self.buffers = {}
        self.pipelines = {}
        self._validate()

    # -- checks before any work

    def _validate(self) -> None:
        m = self.m
        used = set()
        for p in m["passes"]:
            for e in p.get("meshes", []):
                mat = e.get("material")
                if mat not in MATERIAL_TEXTURES and mat not in ("water", "textured"):
                    raise Refused(f"passes.{p['name']}.meshes.{e.get('name')}: no shader for material {mat!r}")
                if mat == "textured" and e.get("texture") not in m["textures"]:
                    raise Refused(f"passes.{p['name']}.meshes.{e.get('name')}.texture: {e.get('texture')!r} is not a "
                                  "texture of the kit (a textured mesh samples its own)")
                if e.get("cull") not in ("ccw", "cw", "none"):
                    raise Refused(f"passes.{p['name']}.meshes.{e.get('name')}.cull: {e.get('cull')!r}")
                if e.get("name") not in m["meshes"]:
                    raise Refused(f"passes.{p['name']}.meshes: {e.get('name')!r} not in meshes")
                used.update(self._textures_of(mat, e.get("texture")))
            if p.get("depth_test", "less") not in ("less", "less-equal", "always"):
                raise Refused(f"passes.{p['name']}.depth_test: {p.get('depth_test')!r}")
        w = m["water"]
        if w.get("bias_map"):
            used.add("bias_map")
        for name in sorted(used):
            sampler_state(self.kit, name)
        if w.get("map_filter") not in FILTERS:
            raise Refused(f"water.map_filter: {w.get('map_filter')!r} is not one of {list(FILTERS)}")
        stored = {name: s.get("stored_as", "unorm8") for name, s in m.get("map_samplers", {}).items()}
        for name, fmt in stored.items():
            if fmt not in MAP_FORMATS:
                raise Refused(f"map_samplers.{name}.stored_as: {fmt!r} is not one of {sorted(MAP_FORMATS)}")
        if len(set(stored.values())) > 1:
            raise Refused(f"map_samplers: the maps are stored as {stored}; this port keeps both in one format")
        if w.get("profile") not in ("paper", "luna-demo"):
            raise Refused(f"water.profile: {w.get('profile')!r} is not 'paper' or 'luna-demo'")

    # -- resources

    def texture(self, name: str):
        """The kit's texture with every level from the kit, and its sampler."""
        if name in self.textures:
            return self.textures[name], self.samplers[name]
        wgpu = self.wgpu
        info = self.m["textures"][name]
        state, bias = sampler_state(self.kit, name)
        levels = [self.kit.array(lv["npy"], f"textures.{name}.levels[{k}]") for k, lv in enumerate(info["levels"])]
        h, w = levels[0].shape[:2]
        c = levels[0].shape[2] if levels[0].ndim == 3 else 1
        fmt = "r32float" if c == 1 else "rgba32float"
        tex = self.device.create_texture(size=(w, h, 1), format=fmt, mip_level_count=len(levels),
                                         usage=wgpu.TextureUsage.TEXTURE_BINDING | wgpu.TextureUsage.COPY_DST)
        for k, a in enumerate(levels):
            a = a.reshape(a.shape[0], a.shape[1], -1).astype("<f4")
            if c != 1:  # RGB(A) -> RGBA, alpha 1
                rgba = np.ones(a.shape[:2] + (4,), "<f4")
                rgba[..., : min(c, 4)] = a[..., :4]
                a = rgba
            lh, lw = a.shape[:2]
            self.device.queue.write_texture({"texture": tex, "mip_level": k, "origin": (0, 0, 0)},
                                            np.ascontiguousarray(a).tobytes(),
                                            {"offset": 0, "bytes_per_row": lw * a.shape[2] * 4, "rows_per_image": lh},
                                            (lw, lh, 1))
        self.textures[name] = tex
        self.samplers[name] = (self.device.create_sampler(**state), bias)
        return tex, self.samplers[name]

    def vertex_buffers(self, mesh: str, attrs: tuple[str, ...]):
        key = (mesh, attrs)
        if key not in self.buffers:
            wgpu = self.wgpu
            arrays = self.m["meshes"][mesh]["arrays"]
            bufs = []
            for a in ("positions",) + attrs:
                if a not in arrays:
                    raise Refused(f"meshes.{mesh}.arrays: {a!r} missing")
                data = np.ascontiguousarray(self.kit.array(arrays[a]["npy"], f"meshes.{mesh}.{a}"), "<f4")
                bufs.append(self.device.create_buffer_with_data(data=data.tobytes(), usage=wgpu.BufferUsage.VERTEX))
            idx = self.kit.array(arrays["indices"]["npy"], f"meshes.{mesh}.indices")
            nv = len(self.kit.array(arrays["positions"]["npy"], f"meshes.{mesh}.positions"))
            if idx.size and (idx.min() < 0 or idx.max() >= nv):
                raise Refused(f"meshes.{mesh}.indices: out of range 0..{nv - 1}")
            ibuf = self.device.create_buffer_with_data(data=np.ascontiguousarray(idx, "<u4").tobytes(),
                                                       usage=wgpu.BufferUsage.INDEX)
            self.buffers[key] = (bufs, ibuf, int(idx.size))
        return self.buffers[key]

    def uniform(self, values: list[float]):
        data = np.asarray(values, "<f4").tobytes()
        return self.device.create_buffer_with_data(data=data, usage=self.wgpu.BufferUsage.UNIFORM)

    def pass_uniform(self, p: dict):
        m = np.asarray(p["world_to_clip"], dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise Refused(f"passes.{p['name']}.world_to_clip: not a finite 4x4 matrix")
        plane = p["clip_plane"] if p.get("clip_plane") is not None else [0.0, 0.0, 0.0, 1.0]
        # row by row: the column-major mat4x4f holds transpose(M) (common.wgsl)
        return self.uniform(list(m.ravel()) + f32(plane) + [p["target"]["width"], p["target"]["height"],
                                                            1.0 / self.w, 1.0 / self.h])

    @staticmethod
    def _textures_of(material: str, texture: str | None = None) -> tuple:
        if material == "textured":
            return (texture,)
        return MATERIAL_TEXTURES.get(material, ("wave_map0", "wave_map1"))

    def material_uniform(self, material: str, texture: str | None = None):
        """scene.wgsl's ``Material`` for one material (the sky's members zero for the others, and
        the others' for the sky)."""
        mats = self.m["materials"]
        light = mats["light"]
        values = dict(to_light=mats["to_light"], light_ambient=light["ambient"], light_diffuse=light["diffuse"],
                      mud_tint=[0.0] * 3, tile=0.0, ambient_k=0.0, water_height=0.0, lod_bias=0.0,
                      zenith=[0.0] * 3, horizon=[0.0] * 3, haze=[0.0] * 3, cloud_color=[0.0] * 3,
                      cloud_scale=0.0, cloud_cover=[0.0, 0.0])
        if material in ("terrain", "column", "textured"):
            t = mats[material]
            values.update(tile=t["tile"], ambient_k=t["ambient_k"], water_height=mats["water_height"],
                          mud_tint=t.get("mud_tint", [0.0, 0.0, 0.0]),
                          # the per-texture bias of the kit (the same lod_bias for every lit material's texture)
                          lod_bias=self.texture(self._textures_of(material, texture)[0])[1][1])
        else:
            s = mats["sky"]
            values.update(zenith=s["zenith"], horizon=s["horizon"], haze=s["haze"], cloud_color=s["cloud_color"],
                          cloud_scale=s["cloud_scale"], cloud_cover=s["cloud_cover"])
        return self.uniform(pack_struct(self.struct("scene.wgsl", "Material"), values))

    def struct(self, source: str, name: str) -> list[tuple[str, str]]:
        """The members of a uniform struct of one of this port's shaders (read once)."""
        key = (source, name)
        if key not in self._structs:
            path = self.shader_dir / source
            if not path.is_file():
                raise Refused(f"--shader-dir: {path} not found")
            self._structs[key] = struct_members(path.read_text(), name)
        return self._structs[key]

    def map_step(self) -> list[float]:
        """The trilinear maps' derivatives d(uv)/dx = (1/W, 0), d(uv)/dy = (0, 1/H): (W, H) the
        main pass's target (the output times the supersampling factor; spec.md, Samplers)."""
        main = next(p for p in self.m["passes"] if p["name"] == "main")
        return [1.0 / main["target"]["width"], 1.0 / main["target"]["height"]]
    def water_uniform(self):
        w = self.m["water"]
        mt, light = w["material"], w["light"]
        mode, border = self.wave_sampler()
        values = dict(
            eye=w["eye"], light_dir=light["direction"], light_ambient=light["ambient"],
            light_diffuse=light["diffuse"], light_spec=light["spec"], mtrl_ambient=mt["ambient"],
            mtrl_diffuse=mt["diffuse"], mtrl_spec=mt["spec"], impurity_color=w["impurity_color"],
            wave_offset0=w["wave_offset0"], wave_offset1=w["wave_offset1"], ripple_scale=w["ripple_scale"],
            map_step=self.map_step(), terrain_extent=w["terrain_extent"], tex_scale=w["tex_scale"],
            spec_power=mt["spec_power"], refract_bias=w["refract_bias"], refract_power=w["refract_power"],
            murk=w["murk"], bias_map_scale=w["bias_map_scale"], depth_falloff=w["depth_falloff"],
            distance_falloff=w["distance_falloff"], height=w["height"],
            lod_bias=self.texture("wave_map0")[1][1], wave_mode=mode, wave_border=border)
        return self.uniform(pack_struct(self.struct("water.wgsl", "Water"), values))

    def wave_border(self) -> bool:
        """Whether the wave maps' address has ``border``: water.wgsl filters them itself (WAVE_BORDER)."""
        return any("border" in address_pair(self.kit, name) for name in BORDER_EMULATED)

    def wave_sampler(self) -> tuple[list[float], list[float]]:
        """water.wgsl's ``wave_mode`` (the address modes of u and v, the filter, the levels) and
        ``wave_border`` (the border colour) of the wave maps, for its own filter (WAVE_BORDER);
        both maps share one sampler (the kit's are the same: scene.samplers)."""
        s = self.m["textures"]["wave_map0"]["sampler"]
        u, v = address_pair(self.kit, "wave_map0")
        levels = len(self.m["textures"]["wave_map0"]["levels"])
        return ([float(MODE_INDEX[u]), float(MODE_INDEX[v]), float(FILTER_INDEX[s["filter"]]), float(levels)],
                list(s.get("border_color", [0.0, 0.0, 0.0, 0.0])))

    # -- pipelines

    def pipeline(self, material: str, cull: str, depth_test: str, targets: list[str]):
        key = (material, cull, depth_test, tuple(targets))
        if key in self.pipelines:
            return self.pipelines[key]
        w = self.m["water"]
        defines = set(self.defines)
        if material == "water":
            if w["map_filter"] == "trilinear":
                defines.add("MAP_TRILINEAR")
            if w["profile"] == "luna-demo":
                defines.add("LUNA_DEMO")
            if w.get("bias_map"):
                defines.add("BIAS_MAP")
            if w["depth_falloff"] > 0.0 and "terrain_height" in self.m["textures"]:
                defines.add("DEPTH_FALLOFF")
            if self.wave_border():
                defines.add("WAVE_BORDER")
            src, vs, fs, attrs = "water.wgsl", "vs_water", "fs_water", (("positions", 3), ("uv", 2))
        else:
            shader_name = SHADER_OF.get(material, material)
            defines.add(shader_name.upper())
            src, fs = "scene.wgsl", f"fs_{shader_name}"
            if material == "sky":
                vs, attrs = "vs_sky", (("positions", 3), ("direction", 3))
            else:
                vs, attrs = "vs_lit", (("positions", 3), ("normal", 3), ("uv", 2))
        module = self.device.create_shader_module(code=shader(self.shader_dir, src, defines))
        buffers = [{"array_stride": 4 * n, "step_mode": "vertex",
                    "attributes": [{"format": f"float32x{n}", "offset": 0, "shader_location": k}]}
                   for k, (_, n) in enumerate(attrs)]
        # The kit's cull names the winding removed as seen on screen; front faces are clockwise
        # (D3D9). WebGPU's picture is the same (NDC y up, framebuffer y down, as D3D's).
        cull_mode = {"ccw": "back", "cw": "front", "none": "none"}[cull]
        pipe = self.device.create_render_pipeline(
            layout="auto",
            vertex={"module": module, "entry_point": vs, "buffers": buffers},
            primitive={"topology": "triangle-list", "front_face": "cw", "cull_mode": cull_mode},
            depth_stencil={"format": "depth32float", "depth_write_enabled": True,
                           "depth_compare": {"less": "less", "less-equal": "less-equal", "always": "always"}[depth_test]},
            multisample={"count": 1},
            fragment={"module": module, "entry_point": fs, "targets": [{"format": f} for f in targets]},
        )
        self.pipelines[key] = (pipe, tuple(a for a, _ in attrs[1:]))
        return self.pipelines[key]

    def bind_group(self, pipe, material: str, pass_buf, maps=None, texture: str | None = None):
        entries = [{"binding": 0, "resource": {"buffer": pass_buf}}]
        if material == "water":
            entries.append({"binding": 1, "resource": {"buffer": self.water_uniform()}})
            names = [("wave_map0", 2), ("wave_map1", 4)]
            if self.m["water"].get("bias_map"):
                names.append(("bias_map", 9))
        else:
            entries.append({"binding": 1, "resource": {"buffer": self.material_uniform(material, texture)}})
            names = [(n, 2 + 2 * k) for k, n in enumerate(self._textures_of(material, texture))]
        for name, b in names:
            tex, (samp, _) = self.texture(name)
            entries.append({"binding": b, "resource": tex.create_view()})
            if not (name in BORDER_EMULATED and self.wave_border()):  # else water.wgsl has no sampler there
                entries.append({"binding": b + 1, "resource": samp})
        if material == "water":
            refr, refl = maps
            f = "nearest" if self.m["water"]["map_filter"] == "nearest" else "linear"
            ms = self.device.create_sampler(address_mode_u="clamp-to-edge", address_mode_v="clamp-to-edge",
                                            mag_filter=f, min_filter=f, mipmap_filter="linear" if
                                            self.m["water"]["map_filter"] == "trilinear" else "nearest",
                                            lod_max_clamp=32.0 if self.m["water"]["map_filter"] == "trilinear" else 0.0)
            entries += [{"binding": 6, "resource": refr.create_view()},
                        {"binding": 7, "resource": refl.create_view()},
                        {"binding": 8, "resource": ms}]
            w = self.m["water"]
            if w["depth_falloff"] > 0.0 and "terrain_height" in self.m["textures"]:
                entries.append({"binding": 11, "resource": self.texture("terrain_height")[0].create_view()})
        return self.device.create_bind_group(layout=pipe.get_bind_group_layout(0), entries=entries)

    # -- passes

    def draw(self, rp, p: dict, which, targets: list[str], maps=None) -> None:
        pass_buf = self.pass_uniform(p)
        for e in p["meshes"]:
            if not which(e["material"]):
                continue
            pipe, attrs = self.pipeline(e["material"], e["cull"], p.get("depth_test", "less"), targets)
            bufs, ibuf, n = self.vertex_buffers(e["name"], attrs)
            rp.set_pipeline(pipe)
            rp.set_bind_group(0, self.bind_group(pipe, e["material"], pass_buf, maps, e.get("texture")))
            for k, b in enumerate(bufs):
                rp.set_vertex_buffer(k, b)
            rp.set_index_buffer(ibuf, "uint32")
            rp.draw_indexed(n)

    def target(self, w: int, h: int, fmt: str, mips: int = 1):
        u = self.wgpu.TextureUsage
        return self.device.create_texture(size=(w, h, 1), format=fmt, mip_level_count=mips,
                                          usage=u.RENDER_ATTACHMENT | u.TEXTURE_BINDING | u.COPY_SRC)

    def begin(self, enc, p: dict, colors: list, depth, load: bool = False, clears=None):
        cc = p["clear_color"]
        clears = clears or [[cc[0], cc[1], cc[2], 1.0]] * len(colors)
        atts = [{"view": v, "load_op": "load" if (load and k == 0) else "clear", "store_op": "store",
                 "clear_value": clears[k]} for k, v in enumerate(colors)]
        rp = enc.begin_render_pass(
            color_attachments=atts,
            depth_stencil_attachment={"view": depth, "depth_load_op": "load" if load else "clear",
                                      "depth_store_op": "store", "depth_clear_value": float(p["clear_depth"])})
        w, h = p["target"]["width"], p["target"]["height"]
        rp.set_viewport(0, 0, w, h, 0.0, 1.0)
        if p.get("scissor") is not None:  # top-left origin, as the kit's: unchanged
            x0, y0, x1, y1 = (int(v) for v in p["scissor"])
            x0, y0 = max(0, min(x0, w)), max(0, min(y0, h))
            x1, y1 = max(x0, min(x1, w)), max(y0, min(y1, h))
            rp.set_scissor_rect(x0, y0, x1 - x0, y1 - y0)
        return rp

    def map_pass(self, p: dict):
        w, h = p["target"]["width"], p["target"]["height"]
        mips = 1
        if self.m["water"]["map_filter"] == "trilinear":
            mips = int(np.floor(np.log2(max(w, h)))) + 1  # to 1x1 (D3D11's size rule)
        color = self.target(w, h, self.map_format, mips)
        depth = self.target(w, h, "depth32float")
        enc = self.device.create_command_encoder()
        rp = self.begin(enc, p, [color.create_view(base_mip_level=0, mip_level_count=1)], depth.create_view())
        if p.get("drawn", True):
            self.draw(rp, p, lambda mat: mat != "water", [self.map_format])
        rp.end()
        self.device.queue.submit([enc.finish()])
        if mips > 1:
            self.build_mips(color, mips)
        return color, depth

    def build_mips(self, tex, mips: int) -> None:
        """This port's own maps' mips by softpond's box filter (mip.wgsl), never the GPU's own."""
        key = ("mip", self.map_format)
        if key not in self.pipelines:
            module = self.device.create_shader_module(code=(self.shader_dir / "mip.wgsl").read_text())
            self.pipelines[key] = self.device.create_render_pipeline(
                layout="auto", vertex={"module": module, "entry_point": "vs_full", "buffers": []},
                primitive={"topology": "triangle-list"}, depth_stencil=None, multisample={"count": 1},
                fragment={"module": module, "entry_point": "fs_mip", "targets": [{"format": self.map_format}]})
        pipe = self.pipelines[key]
        enc = self.device.create_command_encoder()
        for k in range(1, mips):
            bg = self.device.create_bind_group(layout=pipe.get_bind_group_layout(0), entries=[
                {"binding": 0, "resource": tex.create_view(base_mip_level=k - 1, mip_level_count=1)}])
            rp = enc.begin_render_pass(color_attachments=[{
                "view": tex.create_view(base_mip_level=k, mip_level_count=1), "load_op": "clear",
                "store_op": "store", "clear_value": [0, 0, 0, 0]}])
            rp.set_pipeline(pipe)
            rp.set_bind_group(0, bg)
            rp.draw(3)
            rp.end()
        self.device.queue.submit([enc.finish()])

    def read(self, tex, fmt: str) -> np.ndarray:
        """A target's level 0 as (H, W, C) rows top-down (WebGPU's row 0 is the top), through a
        buffer whose rows are padded to 256 bytes."""
        wgpu = self.wgpu
        w, h = tex.width, tex.height
        bpp, dtype, c = {"rgba8unorm": (4, np.uint8, 4), "rgba32float": (16, "<f4", 4), "depth32float": (4, "<f4", 1)}[fmt]
        row = pad256(w * bpp)
        buf = self.device.create_buffer(size=row * h, usage=wgpu.BufferUsage.COPY_DST | wgpu.BufferUsage.MAP_READ)
        enc = self.device.create_command_encoder()
        src = {"texture": tex, "mip_level": 0, "origin": (0, 0, 0)}
        if fmt == "depth32float":
            src["aspect"] = "depth-only"
        enc.copy_texture_to_buffer(src, {"buffer": buf, "offset": 0, "bytes_per_row": row, "rows_per_image": h}, (w, h, 1))
        self.device.queue.submit([enc.finish()])
        buf.map_sync(wgpu.MapMode.READ)
        raw = np.frombuffer(buf.read_mapped(), dtype=np.uint8).reshape(h, row)[:, : w * bpp]
        buf.unmap()
        a = np.ascontiguousarray(raw).view(dtype).reshape(h, w, c)
        return a[..., 0].copy() if c == 1 else a.copy()

    def render(self) -> dict[str, np.ndarray]:
        passes = {p["name"]: p for p in self.m["passes"]}
        st = {}
        refr, refr_d = self.map_pass(passes["refraction"])
        refl, refl_d = self.map_pass(passes["reflection"])
        st["refraction_map"] = self.read(refr, self.map_format)[..., :3]
        st["refraction_depth"] = self.read(refr_d, "depth32float")
        st["reflection_map"] = self.read(refl, self.map_format)[..., :3]
        st["reflection_depth"] = self.read(refl_d, "depth32float")

        main = passes["main"]
        w, h = main["target"]["width"], main["target"]["height"]
        color = self.target(w, h, "rgba8unorm")
        depth = self.target(w, h, "depth32float")
        debug = [self.target(w, h, "rgba32float") for _ in range(DEBUG_TARGETS)]
        enc = self.device.create_command_encoder()
        rp = self.begin(enc, main, [color.create_view()], depth.create_view())
        self.draw(rp, main, lambda mat: mat != "water", ["rgba8unorm"])
        rp.end()
        self.device.queue.submit([enc.finish()])
        st["scene"] = self.read(color, "rgba8unorm")[..., :3]

        targets = ["rgba8unorm"] + ["rgba32float"] * DEBUG_TARGETS
        enc = self.device.create_command_encoder()
        rp = self.begin(enc, main, [color.create_view()] + [t.create_view() for t in debug], depth.create_view(),
                        load=True, clears=[[0, 0, 0, 0]] * (1 + DEBUG_TARGETS))
        self.draw(rp, main, lambda mat: mat == "water", targets, maps=(refr, refl))
        rp.end()
        self.device.queue.submit([enc.finish()])
        st["final"] = resolve(self.read(color, "rgba8unorm")[..., :3], self.m["size"])
        st["depth"] = self.read(depth, "depth32float")
        wn, uvp, rf, rl, sp = (self.read(t, "rgba32float") for t in debug)
        st["water_mask"] = rl[..., 3].copy()
        st["wave_normal"] = wn[..., :3].copy()
        st["projected_uv"] = uvp[..., :2].copy()
        st["perturbation"] = uvp[..., 2:4].copy()
        st["refract_color"] = rf[..., :3].copy()
        st["reflect_color"] = rl[..., :3].copy()
        st["fresnel"] = rf[..., 3].copy()
        st["specular"] = sp[..., :3].copy()
        return st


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
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def png_bytes(a: np.ndarray) -> bytes | None:
    try:
        from PIL import Image
    except ImportError:
        return None
    if a.dtype != np.uint8:  # previews of float stages: values as they are, clamped
        a = (np.clip(np.nan_to_num(a), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if a.ndim == 3 and a.shape[2] == 2:
        a = np.concatenate([a, np.zeros(a.shape[:2] + (1,), np.uint8)], axis=2)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Render a softpond port kit with WebGPU (WGSL, the wgpu package).")
    ap.add_argument("kit", help="port kit folder (softpond export CASE DIR)")
    ap.add_argument("out", help="where stages/<stage>.npy|.png and port.json go")
    ap.add_argument("--adapter", help="run only on an adapter whose vendor/device/description contains this text")
    ap.add_argument("--backend", choices=("vulkan", "metal", "d3d12", "opengl", "any"), default="vulkan",
                    help="the only backend allowed (default vulkan; lavapipe is Vulkan)")
    ap.add_argument("--clip", choices=("auto", "hardware", "discard"), default="auto",
                    help="clip plane by the clip-distances feature (auto: when the adapter has it) or by discard")
    ap.add_argument("--shader-dir", default=str(HERE), help="folder of the WGSL files (default: next to this script)")
    args = ap.parse_args(argv)
    try:
        kit = Kit(args.kit)
        shader_dir = Path(args.shader_dir)
        for f in ("common.wgsl", "scene.wgsl", "water.wgsl", "mip.wgsl"):
            if not (shader_dir / f).is_file():
                raise Refused(f"--shader-dir: {shader_dir / f} not found")
        try:
            import wgpu  # noqa: F401
        except ImportError as e:
            raise NoAdapter(f"the wgpu package is not installed ({e}); pip install wgpu") from None
        adapter = choose_adapter(args.adapter, args.backend)
        info = adapter_info(adapter)
        device, method = open_device(adapter, args.clip)
        renderer = Renderer(device, kit, method, shader_dir)
        stages = renderer.render()
        map_format = {v: k for k, v in MAP_FORMATS.items()}[renderer.map_format]
    except Refused as e:
        print(f"render.py: {e}", file=sys.stderr)
        return 2
    except NoAdapter as e:
        print(f"render.py: {e}", file=sys.stderr)
        return 3
    out = Path(args.out)
    for name, a in stages.items():
        atomic_write(out / "stages" / f"{name}.npy", npy_bytes(a))
        png = png_bytes(a)
        if png is not None:
            atomic_write(out / "stages" / f"{name}.png", png)
    import wgpu

    record = dict(port="softpond ports/wgpu (WGSL, wgpu-py)", renderer=adapter_name(info), adapter=info,
                  wgpu_version=wgpu.__version__, clip=method, backend=args.backend, map_format=map_format,
                  case=kit.m.get("case"), stages=sorted(stages))
    atomic_write(out / "port.json", (json.dumps(record, indent=1) + "\n").encode())
    print(f"render.py: {adapter_name(info)}, clip {method}: wrote {len(stages)} stages to {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
