"""``softpond export CASE DIR``: everything a GPU port needs to render the same frame.

A *port kit* is a folder of plain files that any language reads: ``manifest.json`` (every
parameter, convention and file, described in the kit's own README.md), meshes and textures as
``.npy`` arrays plus two little-endian containers with a JSON header (``meshes.bin``,
``textures.bin``), PNG previews of every texture level, and per pass the world -> clip matrix,
the clip plane, the cull modes, viewport, scissor, softpond's clip positions and triangle-id
buffer; then every stage softpond computed (``stages/<name>.npy`` float32 and ``.png``).

CASE is a golden case name (``softpond.golden``: its scene, time and size), a scene TOML file
(time 0 unless ``--time``), or ``default`` (the embedded scene, when no golden case has that
name). ``--time`` and ``--size`` override the case's.

The pass set-up (matrices, clip plane, cull flip, scissor) is recomputed here the way
``pipeline.render`` builds it, and checked bit for bit against the clip positions the renderer
drew (``PassResult.clip``): a kit whose matrices are not the renderer's is never written.

The container format (``read_bin`` reads it; README.md documents it): 8 bytes magic
``SPKBIN01``, a uint32 little-endian header length ``n``, ``n`` bytes of UTF-8 JSON
(``{"arrays": [{"name", "dtype", "shape", "offset", "nbytes"}]}``, padded with spaces so the data
starts on a 16-byte boundary), then the raw little-endian arrays, C order, each at
``12 + n + offset``.
"""

from __future__ import annotations

import hashlib
import json
import struct
import time as _time
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from .. import linalg
from .._version import __version__
from ..cliargs import add_allow_folder, allow_folders, parse_size, parse_time, progress
from .. import stages as _stages
from ..image import stage_preview

KIT_FORMAT = "softpond-port-kit"
KIT_VERSION = 1
BIN_MAGIC = b"SPKBIN01"

# name -> (kind, pass whose visibility it comes from, what it is): derived from the single table
# of stages (``softpond.stages``), which the manifest's ``stages`` and the spec (softpond/data/spec.md) also follow.
STAGE_INFO: dict[str, tuple[str, str, str]] = {st.name: (st.kind, st.source, st.meaning) for st in _stages.STAGES}


CONVENTIONS = {
    "arrays": "little-endian; .npy is NumPy format 1.0 (C order); float32 unless stated, indices int32",
    "handedness": "left-handed world, y up, x right, z forward (D3DX)",
    "matrices": (
        "row vectors: clip = [x, y, z, 1] . M (M[i][j]: row i, column j; JSON and .npy store M row by row). "
        "For column-vector code (GLSL/HLSL column-major, M * v) use transpose(M): uploading the 16 numbers "
        "in this order to a column-major uniform without transposing gives exactly that."
    ),
    "clip_space": "x, y in [-w, w]; z in [0, w] for depth 'd3d', in [-w, w] for depth 'gl' (pass.clip_z)",
    "window": (
        "D3D viewport, origin top-left, y down: X = (x/w + 1) W/2, Y = (1 - y/w) H/2; pixel (i, j) has its "
        "centre at (i + 0.5, j + 0.5); depth z/w (d3d) or 0.5 z/w + 0.5 (gl) in [0, 1]"
    ),
    "images": "(H, W, C) arrays, row 0 is the top row of the picture (as on screen)",
    "scissor": "[x0, y0, x1, y1] in window pixels, top-left origin, x1/y1 exclusive; null: the whole target",
    "planes": "(a, b, c, d): a point is kept when a x + b y + c z + d w >= 0 (clip-space planes: before any z remap)",
    "winding": (
        "clockwise as seen on screen, i.e. (X1-X0)(Y2-Y0) - (X2-X0)(Y1-Y0) > 0 in the y-down window "
        "coordinates; front = clockwise (D3D9); cull names the winding that is removed ('ccw', 'cw' or 'none')"
    ),
    "textures": (
        "row 0 is v = 0 (top), u along columns; uv (0, 0) is the top-left corner of texel (0, 0), texel "
        "centres at (i + 0.5)/W (D3D10+). Upload row 0 first and use (u, v) as GL's (s, t) unchanged."
    ),
    "projective_uv": "u = 0.5 x/w + 0.5, v = -0.5 y/w + 0.5 (v flips because texture rows run downward)",
    "colour": "linear floats in [0, 1], no sRGB encoding; float -> 8 bit: clamp, x 255, + 0.5, truncate",
}


# --------------------------------------------------------------------------- binary container


def bin_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """The SPKBIN01 container of named arrays (module docstring)."""
    entries, blobs, offset = [], [], 0
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        data = a.tobytes()
        entries.append({"name": name, "dtype": a.dtype.str, "shape": list(a.shape), "offset": offset, "nbytes": len(data)})
        pad = (-len(data)) % 16
        blobs.append(data + b"\0" * pad)
        offset += len(data) + pad
    header = json.dumps({"arrays": entries}, separators=(",", ":")).encode()
    header += b" " * ((-(12 + len(header))) % 16)
    return BIN_MAGIC + struct.pack("<I", len(header)) + header + b"".join(blobs)


def read_bin(path) -> dict[str, np.ndarray]:
    """Read an SPKBIN01 container -> {name: array}."""
    raw = Path(path).read_bytes()
    if raw[:8] != BIN_MAGIC:
        raise ValueError(f"{path}: not a softpond container (magic {raw[:8]!r})")
    (n,) = struct.unpack("<I", raw[8:12])
    header = json.loads(raw[12:12 + n])
    base = 12 + n
    out = {}
    for e in header["arrays"]:
        start = base + e["offset"]
        out[e["name"]] = np.frombuffer(raw[start:start + e["nbytes"]], dtype=np.dtype(e["dtype"])).reshape(e["shape"])
    return out


# --------------------------------------------------------------------------- cases


def _golden():
    try:
        from . import golden  # the golden cases (softpond golden); optional here
    except ImportError:
        return None
    return golden


def golden_case_names() -> list[str]:
    """Names of the golden cases (empty without softpond.golden)."""
    golden = _golden()
    return [] if golden is None else list(golden.case_names())


def _golden_case(name: str):
    """(scene, time, label) of the golden case ``name``, or None when there is none.

    The scene is the one ``softpond golden`` renders (``golden.case_scene``).
    """
    golden = _golden()
    if golden is None or name not in golden.case_names():
        return None
    (case,) = golden.select([name])
    scene, t = golden.case_scene(case)
    return scene, t, name


def resolve_case(case: str, time: float | None = None, size=None, allow=()):
    """CASE -> (scene, time, label): a golden case name, a scene TOML path, or ``default`` (the
    embedded scene; the golden case of that name when there is one); ``example:NAME`` is a shipped
    example scene (``softpond.resources``). ``allow``: folders a scene file's files may lie in
    besides its own (``--allow-folder``)."""
    from ..pipeline import frame_scene
    from ..resources import scene_arg
    from ..scene import default_scene, load_scene

    case = scene_arg(case)
    found = None if case.endswith(".toml") else _golden_case(case)
    if found is not None:
        scene, t, label = found
    elif case.endswith(".toml") or Path(case).is_file():
        if not Path(case).is_file():
            raise ValueError(f"CASE: no such scene file {case!r}")
        scene, t, label = load_scene(case, allow=allow), 0.0, str(case)
    elif case == "default":
        scene, t, label = default_scene(), 0.0, "default"
    else:
        names = golden_case_names()
        hint = f"golden cases: {', '.join(names)}" if names else "no golden cases are defined"
        raise ValueError(f"CASE: {case!r} is not a golden case, 'default' or a scene .toml file ({hint})")
    if time is not None:
        t = float(time)
    # render()'s preamble: the kit's matrices and its stages are then of the same camera
    scene, t = frame_scene(scene, t, stages=True, **({} if size is None else {"size": tuple(size)}))
    return scene, t, label


# --------------------------------------------------------------------------- pass set-up


def pass_setups(setup, frame) -> list[dict]:
    """The three passes as ``pipeline.render`` drew ``frame`` from ``setup`` (its plans,
    ``passes.plan_passes``): matrix, clip plane, culls, scissor, and the clip positions the kit's
    meshes get through them."""
    st = frame.stats
    setups = []
    for name in ("refraction", "reflection", "main"):
        plan = setup.plans[name]
        setups.append(dict(
            name=name, size=plan.size, matrix=plan.matrix, clip_plane=plan.clip_plane,
            clip_method=plan.clip_method, meshes=plan.meshes, culls=plan.culls,
            scissor=st.get("map_scissor") if name != "main" else None, mirrored=plan.flip_cull,
            drawn=name in frame.passes,
            clip={m.name: linalg.transform_points_f32(m.positions, plan.matrix) for m in plan.meshes},
        ))
    return setups


# --------------------------------------------------------------------------- the kit


def _f(v):
    """JSON-safe float(s): float32/64 values are exact as Python floats (repr round-trips)."""
    a = np.asarray(v, dtype=np.float64)
    return float(a) if a.ndim == 0 else a.tolist()


def _sampler_entry(sampler, **about) -> dict:
    """A kit ``sampler`` entry: the ``texture.Sampler`` state the shaders used, plus how the
    coordinates are made (``about``)."""
    u, v = sampler.address
    entry = dict(filter=sampler.filter, address=u if u == v else [u, v], lod_bias=_f(sampler.lod_bias))
    if "border" in sampler.address:
        entry["border_color"] = _f(sampler.border_color)
    if sampler.filter in ("bilinear", "nearest"):
        entry["note"] = "level 0 only (no mip filter)"
    return {**entry, **about}


def _sampler_table(scene) -> dict[str, dict]:
    """Every texture's sampler, from the one table the shaders sample through (scene.samplers)."""
    from ..shading import materials
    from ..scene.samplers import samplers, texture_sampler

    use = samplers(scene.render)
    terrain = dict(coords="terrain uv * TERRAIN_TILE", tile=_f(materials.TERRAIN_TILE))
    table = {
        **{name: _sampler_entry(use[name], **terrain) for name in ("sand", "grass", "rock")},
        "stone": _sampler_entry(use["stone"], coords="column uv * COLUMN_TILE", tile=_f(materials.COLUMN_TILE)),
        "clouds": _sampler_entry(use["clouds"], coords="sky cloud-plane uv"),
        "wave_map0": _sampler_entry(use["wave_map0"], coords="water uv * tex_scale + wave_offset0"),
        "wave_map1": _sampler_entry(use["wave_map1"], coords="water uv * tex_scale + wave_offset1"),
        "bias_map": _sampler_entry(use["bias_map"], coords="water uv"),
        # the meshes' own textures (scene files' [[mesh]]): one per textured mesh, its Mesh.texture
        **{m.texture: _sampler_entry(texture_sampler(scene, m.texture), coords="mesh uv * TEXTURED_TILE",
                                     tile=_f(materials.TEXTURED_TILE))
           for m in scene.meshes if m.material == "textured"},
        # not a shader's texture: the terrain's height field, read by the water's depth falloff
        "terrain_height": dict(filter="bilinear", address="clamp", coords="world (x, z) over terrain_extent",
                               orientation="row j is z = z0 + j (z1 - z0)/(rows - 1), column i is x = x0 + i (x1 - x0)/(columns - 1)",
                               note="one texel per grid vertex: (u, v) = ((fx + 0.5)/columns, (fz + 0.5)/rows) with "
                                    "fx = clamp((x - x0)/(x1 - x0) (columns - 1), 0, columns - 1), fz likewise "
                                    "(README: The water shader)"),
    }
    return table


def _map_samplers(scene) -> dict[str, dict]:
    """The samplers of the two maps, which the port renders itself (README: Samplers)."""
    from ..scene.samplers import samplers

    rs = scene.render
    use = samplers(rs)
    out = {}
    for name in ("refraction_map", "reflection_map"):
        s = _sampler_entry(use[name], coords="look = projected_uv + perturbation", stored_as=rs.map_format)
        if use[name].filter == "trilinear":
            s["lod_derivatives"] = "d(uv)/dx = (1/W, 0), d(uv)/dy = (0, 1/H), (W, H) the main target's size"
            s["mips"] = ("softpond's box filter (README: Samplers, Mips) of the map as stored "
                         f"({'its 8-bit values / 255' if rs.map_format == 'unorm8' else 'float32'}), "
                         "summed in float64, each level rounded to float32")
        out[name] = s
    return out


def _texture_list(scene) -> dict:
    from ..texture import Texture

    out = dict(scene.textures)
    out["wave_map0"] = scene.water.wave_map0
    out["wave_map1"] = scene.water.wave_map1
    if scene.water.bias_map is not None:
        out["bias_map"] = scene.water.bias_map
    if scene.water.depth_falloff > 0.0 and scene.terrain_height is not None:
        out["terrain_height"] = Texture(np.asarray(scene.terrain_height, np.float32), mipmaps=False, name="terrain_height")
    return out


def _settings(obj, skip=()) -> dict:
    """A settings dataclass's fields as plain data: numbers exact (``_f``), integers and strings
    as they are, nested settings (the water's material) as tables."""
    import dataclasses

    out = {}
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = _settings(v)
        elif isinstance(v, str) or v is None:
            out[f.name] = v
        elif isinstance(v, tuple) and all(isinstance(x, int) for x in v):
            out[f.name] = list(v)
        else:
            out[f.name] = _f(v)
    return out


def _uniforms(scene, time: float, u) -> tuple[dict, dict]:
    """The water shader's uniforms at ``time`` and the material shaders' constants, from the
    frame's records ``u`` (``shading.uniforms.FrameUniforms``, which the manifest's ``uniforms``
    also holds whole) and the scene's settings."""
    w, rs = scene.water, scene.render
    off0, off1 = u.water.wave_offset0, u.water.wave_offset1
    light_u = _settings(scene.light)
    water = dict(
        time=float(time),
        # every field of the scene's Water, as the model declares them (a new option is exported
        # by being a field); the textures are in ``textures`` and named here
        **_settings(w, skip=("wave_map0", "wave_map1", "bias_map")),
    )
    water.update(
        tex_scale=_f(u.water.tex_scale),  # the shader's float32 value
        wave_offset0=_f(off0), wave_offset1=_f(off1),
        wave_offsets_rule="frac(velocity * time) per axis, in float64, then rounded to float32",
        light=light_u, eye=_f(scene.camera.eye),
        bias_map="bias_map" if w.bias_map is not None else None,
        terrain_extent=_f(scene.terrain_extent),
        map_filter=rs.map_filter, wave_filter=rs.wave_filter,
        map_lod_derivatives=(
            "trilinear maps only: d(uv)/dx = (1/W, 0), d(uv)/dy = (0, 1/H) with (W, H) the main pass's target "
            "(passes.main.target: the output size times the supersampling factor)"
        ),
        tbn="T = (1, 0, 0), B = (0, 0, -1), N = (0, 1, 0): world (x, y, z) is (x, -z, y) in tangent space",
        formulas="README.md: the port specification (softpond/data/spec.md): The water shader",
        uv_range="the water mesh's uv is in [0, 1] over the grid; tex_scale tiles the wave maps, the bias map uses it unscaled",
    )
    mats = dict(
        water_height=_f(w.height),
        light=light_u,
        to_light=_f(u.light.to_light),
        to_light_rule="-direction / |direction| in float64, rounded to float32",
        terrain=dict(tile=_f(u.terrain.tile), ambient_k=_f(u.terrain.ambient_k),
                     mud_tint=_f(u.terrain.mud_tint), textures=["sand", "grass", "rock"]),
        column=dict(tile=_f(u.column.tile), ambient_k=_f(u.column.ambient_k), textures=["stone"]),
        textured=dict(tile=_f(u.textured.tile), ambient_k=_f(u.textured.ambient_k),
                      textures="each mesh's own: meshes.<mesh>.texture (the column shader with that texture)"),
        sky={k: (_f(np.asarray(v, np.float32)) if not isinstance(v, str) else v) for k, v in scene.sky.items()},
        formulas="README.md: the port specification (softpond/data/spec.md): lighting, terrain, column, textured and sky shaders",
    )
    mats["sky"]["textures"] = ["clouds"]
    return water, mats


README = """\
# softpond port kit: {label}

Written by `softpond export` (softpond {version}): everything a GPU port needs to render this
frame exactly as softpond did, and softpond's result of every stage. Every value and file is in
`manifest.json`; this file says what they are. Arrays are little-endian; `.npy` is NumPy's
format (a short text header, then raw C-order data: most languages have a reader, and it is
simple to parse by hand). Check a port, from any directory, with

    softpond compare {kit_path} PORT_OUT

(`softpond compare KIT_DIR PORT_OUT`: this folder and the port's output folder). Every formula
the port needs is in the port specification at the end of this file (`softpond/data/spec.md` in softpond).

Frame: {width}x{height}, maps {map_width}x{map_height}, time {time} s, clip-space z `{depth}`.

## Conventions (manifest `conventions`)

{conventions}

Clip-space z: softpond's matrices give D3D clip space (`0 <= z <= w`) unless `clip_z` says
`gl`. A GL 3.3 port (no `glClipControl`) writes `gl_Position = vec4(c.x, c.y, 2.0*c.z - c.w, c.w)`:
the same window depth `z/w`. GL's window origin is bottom-left: a GL port that renders without
a y flip reads rows bottom-up (flip them before comparing) and samples its own render targets
at `t = 1 - v`; the picture is the same, so front faces stay clockwise (`glFrontFace(GL_CW)`).

## Files

| path | what |
| --- | --- |
| `manifest.json` | everything below, with shapes, dtypes, samplers, passes and uniforms; `files`: the SHA-256 of every other file of the kit (`softpond port-check` reuses a cached kit only when they match) |
| `meshes/<mesh>/<attribute>.npy` | per mesh: `positions` (N, 3) world, its attributes (`normal` (N, 3), `uv` (N, 2), `direction` (N, 3) for the sky), `indices` (M, 3) int32, front faces clockwise |
| `meshes.bin` | the same arrays in one container, named `<mesh>/<attribute>` |
| `textures/<name>/mip<k>.npy` | every mip level as softpond built it (box filter, `texture/texture.py`), float32 (h, w, C); upload each level explicitly rather than letting the GPU build mips |
| `textures/<name>/mip<k>.png` | the same levels as 8-bit PNG (previews; the float32 levels are the data) |
| `textures.bin` | all levels in one container, named `<name>/mip<k>` |
| `passes/<pass>/world_to_clip.npy` | the pass's 4x4 matrix (float64, row-vector convention) |
| `passes/<pass>/clip/<mesh>.npy` | softpond's clip positions (N, 4) float32 as its rasterizer drew them (for a port that wants to take the vertex transform out of a comparison) |
| `passes/<pass>/tri_id.npy` | softpond's triangle-id buffer (H, W) int32: id = mesh `id_offset` + triangle index, -1 where nothing was drawn (`softpond compare` builds its edge mask from it) |
| `passes/<pass>/subpixel_mask.npy` | (H, W) uint8, 1 where the pass's colour stage (the main pass: `scene`, off the water) moves by more than one 8-bit step when the pass's image moves by up to 1/32 pixel, as a GPU that snaps vertices to 1/16 pixel (`subpixel_bits` 4, Vulkan's minimum) draws it; `softpond compare` adds it to the pass's edge mask |
| `stages/<stage>.npy` | softpond's result of every stage, float32 |
| `stages/<stage>.png` | previews: colour stages as 8-bit (the value a GPU's 8-bit target holds), vectors as 0.5 + 0.5 v, depths stretched |
| `stages/ambiguity.npy`, `stages/ambiguous_<stage>.npy` | only with point-sampled wave maps (manifest `ambiguity`): the main pass's pixels where a nearest lookup lies within 2^-8 texel of a texel boundary (uint8, 1 where marked), and the stages as the texels across those boundaries make them; `softpond compare` accepts either value there (spec, "Conforming nearest lookups") |
| `README.md` | this file |

## Passes (manifest `passes`, in draw order)

Each pass: `target` size, `viewport` `[x, y, w, h]` (the whole target), `depth_range` [0, 1],
`scissor`, `clear_color` and `clear_depth`, `depth_test` (`less`: the first triangle drawn
wins a tie), `world_to_clip` (`M`), `clip_plane` (in clip space, `null` for none),
`clip_method`, and the meshes in draw order with their `cull`, `id_offset` and files. Shading
always uses the unmirrored world position and normal, also in the mirrored reflection pass.
Clears cover the whole target (they do not obey the scissor). A pass with `drawn: false` was
skipped (no water pixel is visible): its target is cleared and nothing is drawn, so its stages
hold the clear colour and depth 1. The water is drawn last in the main pass, depth-tested, and
writes depth (the `depth` stage includes it); `scene` is that pass's colour with the water's
pixels left at the clear colour (Passes, in the specification below).

{passes}

## Shaders (manifest `materials`, `water`)

`materials`: the constants of the terrain, column, textured and sky shaders (a `textured`
mesh, from a scene file's mesh files, samples its own texture, `meshes.<mesh>.texture`, also in
the passes' mesh entries); `water`: the water shader's
uniforms at this time; `uniforms`: every shader's record exactly as softpond's shaders read it
(`light`, `water`, `terrain`, `column`, `textured`, `sky`: float32 values by field name, the
water's in float64 for a float64-precision frame; every field is defined in the specification below,
Uniform records). Their formulas, in operation order, are in the specification below.
Samplers: per texture in `textures.<name>.sampler`, for the two maps the port renders in
`map_samplers.<map>`; how every mip level was built is in the specification (Samplers).

## Stages (manifest `stages`)

| stage | source | kind | what |
| --- | --- | --- | --- |
{stages}

Kinds (how `softpond compare` treats them): `color` images a GPU writes to an 8-bit target;
`unit` intermediate values in [0, 1]; `data` vectors, coordinates and depths. The per-water-pixel
stages are zero outside the water.

## Binary container (`*.bin`)

8 bytes `SPKBIN01`; uint32 little-endian `n`; `n` bytes of UTF-8 JSON
`{{"arrays": [{{"name", "dtype", "shape", "offset", "nbytes"}}]}}` (dtype in NumPy notation:
`<f4` float32, `<i4` int32, `<f8` float64; padded with spaces so the data starts 16-byte
aligned); then the raw arrays in C order, array `k` at byte `12 + n + offset`.
"""


def _shell_quote(path: str) -> str:
    import shlex

    return shlex.quote(path)


def spec_for_kit() -> str:
    """The port specification (softpond/data/spec.md, shipped in the package) as the last part
    of the kit's README.md, its headings one level down: a kit stands alone (the spec names
    softpond's pages in words and by ``softpond docs PAGE``, never by a link that would lead
    nowhere from a kit)."""
    from ..resources import spec_path

    text = spec_path().read_text()
    lines = [("#" + line) if line.startswith("#") else line for line in text.splitlines()]
    return "\n".join(lines) + "\n"


def write_kit(scene, time: float | None, out_dir, *, label: str = "scene", frame=None, progress=None) -> dict:
    """Render ``scene`` at ``time`` (unless ``frame`` is given) and write the kit to ``out_dir``.

    ``scene``: a Scene, set up here as ``render`` sets it up (``framesetup.frame_setup``: the
    camera on its camera path at ``time``, the checks), so the kit's passes, uniforms and eye are
    those of the frame it holds; or a ``FrameSetup`` (``time`` None). ``frame``: that frame,
    when the caller has rendered it (ValueError when its camera or size are not the setup's).
    Returns the manifest. The kit is built whole beside ``out_dir`` and switched with it in one
    step (``outputs.AtomicSet``, docs/reproducibility.md "Outputs"): a kill at any instant leaves
    the old kit or the new one.
    """
    from ..image import npy_bytes, png_bytes, to_unorm8
    from ..outputs import AtomicSet, set_target

    from ..framesetup import setup_of

    setup = setup_of(scene, time, {}, stages=True, caller="write_kit", left_out=None)
    _check_kit_materials(setup.scene)
    if frame is not None and (tuple(frame.stats["internal_size"]) != setup.sizes.main
                              or frame.stats["camera"] != setup.camera_record()):
        raise ValueError("write_kit: frame is not the frame of this scene at this time (its camera or size differ); "
                         "leave it out to render it here")
    say = progress or (lambda msg: None)
    shown = out_dir
    parent = Path(out_dir).absolute().parent
    if not parent.exists():  # DIR is created with its parents, as before the atomic switch
        parent.mkdir(parents=True)
    out = set_target(out_dir, "DIR", recognise=lambda d: (d / "manifest.json").is_file(), what="port kit")
    digests: dict[str, str] = {}  # the manifest's ``files``: what check_kit holds a kit to
    with AtomicSet(out) as kit:  # switched with DIR on success, removed on any exception

        def atomic_write_bytes(path, data):
            rel = path.relative_to(out).as_posix()
            if rel != "manifest.json":
                digests[rel] = hashlib.sha256(data).hexdigest()
            kit.write(rel, data)

        def write_npy(path, a):
            atomic_write_bytes(path, npy_bytes(a))

        def write_png(path, img):
            atomic_write_bytes(path, png_bytes(img if img.dtype == np.uint8 else to_unorm8(img)))

        manifest = _write_kit(setup, out, shown, label, frame, say, _KitFiles(write_npy, write_png, atomic_write_bytes))
        manifest["files"] = dict(sorted(digests.items()))  # every file but the manifest, as written
        atomic_write_bytes(out / "manifest.json", (json.dumps(manifest, indent=1) + "\n").encode())
    say(f"softpond: wrote the kit to {shown}")
    return manifest


# The materials of a scene softpond renders that the port specification (spec.md) defines no
# shader for, so no port could render a kit of them: refused before anything is written.
NOT_IN_SPEC = {"unlit": "the unlit material (docs/scenes.md, [[mesh]] material) is softpond's own: the port "
                        "specification has no shader for it"}


def _check_kit_materials(scene) -> None:
    """ValueError naming the first mesh whose material is in ``NOT_IN_SPEC``."""
    for m in scene.meshes:
        if m.material in NOT_IN_SPEC:
            raise ValueError(f"export: mesh {m.name!r}: material {m.material!r}: {NOT_IN_SPEC[m.material]}, so no "
                             "port could render this kit; export the scene with that mesh textured or left out")


def _write_ambiguity(setup, frame, out, write_npy) -> dict | None:
    """The conforming-lookup ambiguity of a frame whose wave maps are point-sampled (spec.md,
    "Conforming nearest lookups"; ``shading.ambiguity``): ``stages/ambiguity.npy``, the main
    pass's pixels where a nearest wave lookup lies within 2^-8 texel of a texel boundary (uint8
    0/1), and ``stages/ambiguous_<stage>.npy``, each stage as the texels across those boundaries
    make it, for every stage they change (the wave normal and everything computed from it).
    The manifest's ``ambiguity`` entry names them; None (no entry) for other frames."""
    from ..shading import ambiguity

    if setup.scene.render.wave_filter != "nearest" or not frame.stats.get("water_pixels"):
        return None
    from ..pipeline import render

    with ambiguity.alternatives(setup.sizes.main) as marked:
        alt = render(setup)
    entry = dict(coordinate_bits=ambiguity.SUBTEXEL_BITS, mask="stages/ambiguity.npy", mask_pass="main",
                 marked_pixels=int(marked.sum()), stages={})
    write_npy(out / entry["mask"], marked.astype(np.uint8))
    for name, arr in frame.stages.items():
        other = alt.stages.get(name)
        if other is None or np.array_equal(other, arr):
            continue
        rel = f"stages/ambiguous_{name}.npy"
        write_npy(out / rel, np.asarray(other, dtype=np.float32))
        entry["stages"][name] = rel
    return entry


class _KitFiles(NamedTuple):
    """How ``write_kit`` writes a kit's files into its set: arrays as .npy, images as PNG, bytes."""

    npy: Callable
    png: Callable
    raw: Callable


def _write_kit(setup, out, shown, label, frame, say, files: _KitFiles) -> dict:
    """The kit of ``setup``'s frame into the set ``out``, part by part (meshes, textures, passes,
    stages, the manifest and README); the manifest, without its ``files`` (``write_kit``'s)."""
    from ..pipeline import render
    from ..shading.uniforms import as_plain
    from .batch import code_fingerprint

    scene, time = setup.scene, setup.time
    if frame is None:
        t0 = _time.perf_counter()
        frame = render(setup)
        say(f"softpond: rendered {label} in {_time.perf_counter() - t0:.2f} s")
    rs = scene.render
    meshes = _write_meshes(scene, out, files)
    say(f"softpond: wrote {len(meshes)} meshes")
    textures = _write_textures(scene, out, files)
    say(f"softpond: wrote {len(textures)} textures with their mip levels")
    passes = _write_passes(setup, frame, out, files)
    say(f"softpond: wrote {len(passes)} passes")
    stages = _write_stages(frame, out, files)
    say(f"softpond: wrote {len(stages)} stages")
    ambiguous = _write_ambiguity(setup, frame, out, files.npy)

    records = setup.uniforms  # what the shaders read
    water, materials = _uniforms(scene, time, records)
    w, h = rs.size
    mw, mh = rs.map_size or rs.size
    manifest = dict(
        format=KIT_FORMAT, version=KIT_VERSION, softpond_version=__version__, softpond_code=code_fingerprint(),
        case=label, time=float(time),
        size=[int(w), int(h)], map_size=[int(mw), int(mh)], clip_z=rs.depth, conventions=CONVENTIONS,
        draw_order=[m.name for m in scene.meshes], meshes=meshes, textures=textures, passes=passes,
        materials=materials, water=water, uniforms=as_plain(records), stages=stages,
        map_samplers=_map_samplers(scene),
        render=dict(skip=bool(rs.skip), map_filter=rs.map_filter, wave_filter=rs.wave_filter, lod_bias=_f(rs.lod_bias),
                    clip_method=rs.clip_method, clip_offset=_f(rs.clip_offset), clip_refraction=bool(rs.clip_refraction),
                    map_scissor=None if frame.stats.get("map_scissor") is None else [int(v) for v in frame.stats["map_scissor"]]),
        water_pixels=int(frame.stats.get("water_pixels", 0)),
        **({"ambiguity": ambiguous} if ambiguous else {}),
    )
    files.raw(out / "README.md", _kit_readme(label, scene, time, passes, stages, shown).encode())
    return manifest


def _write_meshes(scene, out, files: _KitFiles) -> dict:
    """Every mesh's arrays (positions, attributes, indices) as .npy and in ``meshes.bin``; the
    manifest's ``meshes``."""
    meshes, bin_arrays = {}, {}
    for m in scene.meshes:
        arrays = {"positions": m.positions, **m.attributes, "indices": m.indices}
        entry = dict(material=m.material, cull=m.cull, vertices=int(m.positions.shape[0]),
                     triangles=int(m.indices.shape[0]), arrays={}, **({"texture": m.texture} if m.texture else {}))
        for k, a in arrays.items():
            a = np.ascontiguousarray(a, dtype=np.int32 if k == "indices" else np.float32)
            rel = f"meshes/{m.name}/{k}.npy"
            files.npy(out / rel, a)
            bin_arrays[f"{m.name}/{k}"] = a
            entry["arrays"][k] = dict(npy=rel, bin=f"meshes.bin#{m.name}/{k}", dtype=a.dtype.str, shape=list(a.shape))
        meshes[m.name] = entry
    files.raw(out / "meshes.bin", bin_bytes(bin_arrays))
    return meshes


def _write_textures(scene, out, files: _KitFiles) -> dict:
    """Every texture's mip levels as .npy, PNG and in ``textures.bin``, with its sampler state;
    the manifest's ``textures``."""
    samplers = _sampler_table(scene)
    textures, bin_arrays = {}, {}
    for name, tex in _texture_list(scene).items():
        levels = []
        for k, lv in enumerate(tex.levels):
            a = np.ascontiguousarray(lv, dtype=np.float32)
            base = f"textures/{name}/mip{k}"
            files.npy(out / f"{base}.npy", a)
            files.png(out / f"{base}.png", a[..., 0] if a.shape[2] == 1 else (a[..., :3] if a.shape[2] >= 3 else stage_preview("x", a)))
            bin_arrays[f"{name}/mip{k}"] = a
            levels.append(dict(level=k, width=int(a.shape[1]), height=int(a.shape[0]), npy=f"{base}.npy",
                               png=f"{base}.png", bin=f"textures.bin#{name}/mip{k}"))
        textures[name] = dict(channels=int(tex.channels), levels=levels, dtype="<f4",
                              sampler=samplers.get(name, dict(filter="trilinear", address="wrap")))
    files.raw(out / "textures.bin", bin_bytes(bin_arrays))
    return textures


def _write_passes(setup, frame, out, files: _KitFiles) -> list[dict]:
    """Each pass's matrix, its meshes' clip positions, its triangle ids and the pixels a
    conforming GPU's sub-pixel snapping may move (``subpixel``); the manifest's ``passes``."""
    from . import subpixel

    rs = setup.scene.render
    moved = subpixel.masks(setup, frame)  # the pixels a conforming GPU's snapping may move (subpixel)
    passes = []
    for s in pass_setups(setup, frame):
        pdir = f"passes/{s['name']}"
        files.npy(out / f"{pdir}/world_to_clip.npy", s["matrix"])
        entry_meshes, offset = [], 0
        for m, cull in zip(s["meshes"], s["culls"]):
            rel = f"{pdir}/clip/{m.name}.npy"
            files.npy(out / rel, s["clip"][m.name])
            entry_meshes.append(dict(name=m.name, material=m.material, cull=cull, id_offset=offset,
                                     triangles=int(m.indices.shape[0]), clip_positions=rel,
                                     **({"texture": m.texture} if m.texture else {})))
            offset += m.indices.shape[0]
        tri_rel, sub = None, {}
        if s["drawn"]:
            tri_rel = f"{pdir}/tri_id.npy"
            files.npy(out / tri_rel, frame.passes[s["name"]].vis.tri_id)
            if s["name"] in moved:
                sub = dict(subpixel_mask=f"{pdir}/subpixel_mask.npy", subpixel_bits=subpixel.SUBPIXEL_BITS)
                files.npy(out / sub["subpixel_mask"], moved[s["name"]].astype(np.uint8))
        w, h = s["size"]
        passes.append(dict(
            name=s["name"], drawn=s["drawn"], target=dict(width=int(w), height=int(h)),
            viewport=[0, 0, int(w), int(h)], depth_range=[0.0, 1.0],
            scissor=None if s["scissor"] is None else [int(v) for v in s["scissor"]],
            clear_color=[1.0, 1.0, 1.0], clear_depth=1.0, depth_test="less", depth_write=True,
            clip_z=rs.depth, world_to_clip=_f(s["matrix"]), world_to_clip_npy=f"{pdir}/world_to_clip.npy",
            clip_plane=None if s["clip_plane"] is None else _f(s["clip_plane"]), clip_method=s["clip_method"],
            mirrored=s["mirrored"], meshes=entry_meshes, tri_id=tri_rel, **sub,
            output=("refraction_map" if s["name"] == "refraction" else
                    "reflection_map" if s["name"] == "reflection" else "scene, then the water -> final"),
        ))
    return passes


def _write_stages(frame, out, files: _KitFiles) -> dict:
    """Every stage of the frame as float32 .npy and its PNG preview; the manifest's ``stages``."""
    stages = {}
    for name, arr in frame.stages.items():
        st = _stages.BY_NAME.get(name)
        kind, pass_name, what = STAGE_INFO.get(name, ("data", "main", ""))
        files.npy(out / f"stages/{name}.npy", np.asarray(arr, dtype=np.float32))
        files.png(out / f"stages/{name}.png", stage_preview(name, arr))
        stages[name] = dict(kind=kind, source_pass=pass_name, description=what, shape=list(arr.shape),
                            channels=list(st.channels) if st else [], paper=st.paper if st else "",
                            npy=f"stages/{name}.npy", png=f"stages/{name}.png")
    return stages


def _kit_readme(label, scene, time, passes, stages, shown) -> str:
    """The kit's README.md: its frame, conventions, passes and stages, then the whole spec."""
    rs = scene.render
    w, h = rs.size
    mw, mh = rs.map_size or rs.size

    def pass_line(p):
        plane = "none" if p["clip_plane"] is None else "(" + ", ".join(f"{v:.6g}" for v in p["clip_plane"]) + ")"
        culls = ", ".join(f"{m['name']} {m['cull']}" for m in p["meshes"])
        return (f"- `{p['name']}`{'' if p['drawn'] else ' (not drawn: the water is not visible; cleared, nothing drawn)'}: "
                f"{p['target']['width']}x{p['target']['height']}, scissor {p['scissor']}, clip plane {plane} "
                f"({p['clip_method']}), cull: {culls}; writes {p['output']}")

    return README.format(
        label=label, version=__version__, width=w, height=h, map_width=mw, map_height=mh,
        time=f"{time:g}", depth=rs.depth,
        conventions="\n".join(f"- **{k}**: {v}" for k, v in CONVENTIONS.items()),
        passes="\n".join(pass_line(p) for p in passes),
        stages="\n".join(f"| `{n}` | {s['source_pass']} | {s['kind']} | {s['description']} |" for n, s in stages.items()),
        kit_path=_shell_quote(str(Path(shown).absolute())),
    ) + "\n" + spec_for_kit()


def load_manifest(kit_dir) -> dict:
    """The manifest of a kit folder (ValueError naming the file when it is missing or wrong)."""
    path = Path(kit_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: missing (not a softpond port kit)") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: unreadable ({e})") from None
    if manifest.get("format") != KIT_FORMAT:
        raise ValueError(f"{path}: not a softpond port kit (format {manifest.get('format')!r})")
    return manifest


def kit_digests(kit_dir) -> dict[str, str]:
    """SHA-256 of every file in a kit folder, by its '/'-separated path in the kit (manifest.json
    included); ValueError for an entry that is neither a file nor a folder (a link, a FIFO)."""
    root = Path(kit_dir)
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_symlink() or not (p.is_file() or p.is_dir()):
            raise ValueError(f"{p}: not a plain file or folder")
        if p.is_file():
            out[p.relative_to(root).as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def check_kit(kit_dir, case: str | None = None) -> dict[str, str]:
    """That a kit folder is one this softpond wrote (its version and source code, ``case`` when
    given) and that nothing in it changed since: every file as the manifest's ``files`` records
    it, none missing, none added. Returns ``kit_digests``; ValueError saying what differs (a
    cache of kits reuses one only when this passes: softpond port-check)."""
    from .batch import code_fingerprint

    m = load_manifest(kit_dir)
    if m.get("softpond_version") != __version__:
        raise ValueError(f"written by softpond {m.get('softpond_version')!r}, not this {__version__}")
    if m.get("softpond_code") != code_fingerprint():
        raise ValueError(f"written by other source code of softpond {__version__}")
    if case is not None and m.get("case") != case:
        raise ValueError(f"the kit of case {m.get('case')!r}, not {case!r}")
    files = m.get("files")
    if not isinstance(files, dict):
        raise ValueError("its manifest records no files")
    digests = kit_digests(kit_dir)
    on_disk = {k: v for k, v in digests.items() if k != "manifest.json"}
    changed = sorted(k for k in files.keys() | on_disk.keys() if files.get(k) != on_disk.get(k))
    if changed:
        raise ValueError(f"{len(changed)} files differ from its manifest: {', '.join(changed[:3])}"
                         + (", ..." if len(changed) > 3 else ""))
    return digests


# --------------------------------------------------------------------------- CLI


def cmd_export(args) -> int:
    scene, t, label = resolve_case(args.case, args.time, args.size, allow_folders(args))
    progress(f"softpond: exporting {label} at t={t:g} s, {scene.render.size[0]}x{scene.render.size[1]} ...", args.quiet)
    write_kit(scene, t, args.dir, label=label, progress=lambda m: progress(m, args.quiet))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export", help="write a port kit: meshes, textures, passes, uniforms and every stage",
        description="Write everything a GPU port needs to render the same frame, and softpond's stages, to DIR.",
    )
    p.add_argument("case", metavar="CASE", help="a golden case name, a scene .toml file, example:NAME (softpond examples) or 'default'")
    p.add_argument("dir", metavar="DIR", help="output folder (created; an existing kit is overwritten)")
    p.add_argument("--time", type=parse_time, default=None, help="time in seconds (default: the case's, 0 for files)")
    p.add_argument("--size", type=parse_size, default=None, help="output size WxH (default: the case's)")
    add_allow_folder(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_export)

