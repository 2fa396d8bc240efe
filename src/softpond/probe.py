"""One pixel's whole computation: every value spec.md names, in its order (``--probe X,Y``).

What a porter compares against a ``printf`` or a debug buffer in their shader, and what a
student reads to follow one pixel through the paper: the main pass's inputs at the pixel (the
triangle, its barycentrics, the window depth, the interpolated attributes and their screen
derivatives), the two wave lookups (coordinates, LOD, the texels each reads with their weights),
the averaged wave normal, the specular term, the projective and perturbed map coordinates, the
two map lookups with their texels, the murk blend, the Fresnel weight and its fall-offs, and the
blend into the water's colour and the frame's pixel.

The values come from the NumPy reference: the frame's passes (``pipeline.render``), and the
water shader (``water.shade_water``) run again on a one-pixel ``Fragments`` taken from the main
pass (``passes.fragments``), so each stage's value is the stage's own array at that pixel
(tests/test_probe.py). The texels of a lookup are found by the sampler's own addressing
(``texture.sampler``'s ``_linear_axis``/``_address``, ``compute_lod``) and their weighted sum is
checked against the sampled value. The quantities in between that are no stage (to-eye vector,
cosines, ``vPerturbMod``) are the spec's formulas on those values, in float32, for reading.
Nothing here is on a path whose bits matter: it only reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

F32 = np.float32


@dataclass
class Probe:
    """The values at one pixel: ``rows`` (section, name, value, note) in the spec's order, and
    ``stages``: stage name -> its value at the pixel (1-D float32), as the frame holds it."""

    x: int
    y: int
    case: str
    rows: list = field(default_factory=list)
    stages: dict = field(default_factory=dict)
    water: bool = False
    shaded: dict = field(default_factory=dict)  # the one-pixel water shader's stages (water pixels)
    shapes: dict = field(default_factory=dict)  # stage name -> (H, W) of its array
    supersample: int = 1

    def add(self, section: str, name: str, value, note: str = "", stage: str | None = None, at=None) -> None:
        """A value; ``stage``/``at``: the stage array and (row, column) it is the value of, where
        a port's output can be read beside it."""
        self.rows.append((section, name, value, note, stage, at))


def parse_xy(text: str, flag: str = "--probe") -> tuple[int, int]:
    """``"X,Y"`` -> (x, y) non-negative integers; ValueError naming ``flag`` otherwise."""
    parts = str(text).split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = int(parts[0]), int(parts[1])
    except ValueError:
        raise ValueError(f"{flag}: expected X,Y (pixel column and row, from 0 at the top left), got {text!r}") from None
    if x < 0 or y < 0:
        raise ValueError(f"{flag}: X,Y must be >= 0, got {text!r}")
    return x, y


def check_inside(xy, size, flag: str = "--probe") -> None:
    w, h = size
    if not (xy[0] < w and xy[1] < h):
        raise ValueError(f"{flag}: {xy[0]},{xy[1]} is outside the {w}x{h} pass (X < {w}, Y < {h})")


# --------------------------------------------------------------------------- lookups


def footprint(tex, sampler, uv, uv_dx=None, uv_dy=None) -> dict:
    """The texels one lookup reads and their weights, by the sampler's rules (spec.md,
    "Samplers"): ``lod`` (None without derivatives), and ``taps``: (level, column, row, weight,
    texel value; column/row -1 for the border colour). ``value`` is the weighted sum; the caller
    compares it with the sampler's own result."""
    from .texture.sampler import ADDRESS_MODES, _address, _linear_axis, _to_index, compute_lod

    u, v = F32(uv[0]), F32(uv[1])
    au, av = (ADDRESS_MODES[m] for m in sampler.address)
    border = np.asarray(sampler.border_color[:tex.channels], F32)
    lod = None
    if sampler.filter == "trilinear":
        lod = float(compute_lod(tex, np.asarray([uv_dx], F32), np.asarray([uv_dy], F32), sampler.lod_bias)[0])
        k = int(np.floor(F32(lod)))
        f = F32(lod) - F32(k)
        levels = [(k, F32(1.0) - f if f > 0 else F32(1.0))] + ([(k + 1, f)] if f > 0 else [])
    else:
        levels = [(0, F32(1.0))]  # nearest and bilinear read level 0 (no LOD: spec, "Samplers")
    taps = []

    def texel(level, i, j):
        if i < 0 or j < 0:
            return border
        return tex.levels[level][j, i]

    for level, g in levels:
        w, h = int(tex.widths[level]), int(tex.heights[level])
        if sampler.filter == "nearest":
            i = int(_address(_to_index(u * F32(w)), w, au))
            j = int(_address(_to_index(v * F32(h)), h, av))
            taps.append((level, i, j, g, texel(level, i, j)))
            continue
        x0, x1, a = _linear_axis(u, w, au, False)
        y0, y1, b = _linear_axis(v, h, av, False)
        a, b = F32(a), F32(b)
        for i, j, wt in ((x0, y0, (F32(1.0) - b) * (F32(1.0) - a)), (x1, y0, (F32(1.0) - b) * a),
                         (x0, y1, b * (F32(1.0) - a)), (x1, y1, b * a)):
            taps.append((level, int(i), int(j), F32(g * wt), texel(level, int(i), int(j))))
    value = np.zeros(tex.channels, np.float64)
    for *_, wt, t in taps:
        value += np.float64(wt) * np.asarray(t, np.float64)
    return dict(lod=lod, taps=taps, value=value.astype(F32))


# --------------------------------------------------------------------------- the probe


def _shade_one(frag, setup, refr, refl, ground):
    """The NumPy water shader on the one-pixel fragment (the probe's one coupling to it), with
    the frame's own water record."""
    from .shading.water import shade_water

    return shade_water(frag, setup.scene, refr, refl, setup.time, terrain_height=ground, uniforms=setup.uniforms.water)


def _maps(frame, scene):
    """The two maps as the water shader samples them (pipeline._shade_water's textures)."""
    from .texture import Texture

    trilinear = scene.render.map_filter == "trilinear"
    return (Texture(np.ascontiguousarray(frame.stages["refraction_map"]), mipmaps=trilinear, name="refraction_map"),
            Texture(np.ascontiguousarray(frame.stages["reflection_map"]), mipmaps=trilinear, name="reflection_map"))


def probe(setup, xy, *, frame=None, case: str = "") -> Probe:
    """Every value of the pixel ``xy`` (column, row of the main pass; with ``supersample`` k the
    output pixel is (x // k, y // k)) of the frame of ``setup`` (``framesetup.frame_setup(scene,
    time, **overrides)``: the camera on its path, then the overrides); ``frame``: that frame
    rendered (all stages) when the caller has it. The rows follow the paper's steps, one
    function each: the main pass's inputs, the wave maps (steps 1-2), the specular (3), the map
    coordinates (4-5), the map lookups (6), the Fresnel weight (7), the blend (8)."""
    from . import stages as stage_table
    from .pipeline import render
    from .scene.samplers import samplers

    scene = setup.scene
    if frame is None:
        frame = render(setup)
    main = frame.passes["main"]
    check_inside(xy, (main.vis.width, main.vis.height))
    p = Probe(xy[0], xy[1], case)
    p.supersample = k = scene.render.supersample
    for name, arr in frame.stages.items():
        p.shapes[name] = arr.shape[:2]
        if name == "final" or arr.shape[:2] == (main.vis.height, main.vis.width):
            p.stages[name] = np.atleast_1d(np.asarray(arr[stage_at(p, name)], F32))
    mesh = _main_pass_rows(p, frame, scene)
    if mesh is None or mesh.material != "water":
        p.add("water", "water", None, "not a water pixel: the water shader does not run here")
        _final_rows(p, frame, p.x // k, p.y // k)
        return p
    p.water = True
    frag, ground = _fragment_rows(p, main, mesh, scene)
    refr, refl = _maps(frame, scene)
    out = _shade_one(frag, setup, refr, refl, ground)
    use = samplers(scene.render)
    normal = _wave_rows(p, setup, frag, use, out)
    to_eye = _specular_rows(p, setup, frag, normal, out)
    look = _coordinate_rows(p, scene, out)
    _map_rows(p, scene, frag, use, look, refr, refl, out)
    _fresnel_rows(p, setup.uniforms.water, to_eye, normal, frag, use, ground, scene.water)
    p.add("fresnel", "fresnel", out["fresnel"][0:1], "refractWt", "fresnel", (p.y, p.x))
    _blend_rows(p, scene, out)
    _final_rows(p, frame, p.x // k, p.y // k)
    p.shaded = {n: np.asarray(out[n][:, 0] if out[n].ndim == 2 else out[n][0:1], F32) for n in stage_table.WATER_STAGES}
    return p


def _main_pass_rows(p: Probe, frame, scene):
    """The main pass at the pixel: its centre, the triangle and mesh that cover it, the
    barycentrics, the window depth, the scene's colour; the mesh (None where nothing is drawn)."""
    main, x, y, k = frame.passes["main"], p.x, p.y, p.supersample
    w, h = main.vis.width, main.vis.height
    tid = int(main.vis.tri_id[y, x])
    p.add("main pass", "pixel centre", (x + 0.5, y + 0.5), f"of the {w}x{h} main pass"
          + (f" (supersample {k}: output pixel {x // k},{y // k})" if k > 1 else ""))
    mesh = None
    if tid >= 0:
        for m in scene.meshes:
            off = main.offsets.get(m.name)
            if off is not None and off <= tid < off + main.counts.get(m.name, 0):
                mesh, local = m, tid - off
        b0, b1 = (F32(c) for c in main.vis.bary[y, x])
        p.add("main pass", "mesh, triangle", (mesh.name if mesh else "?", local if mesh else tid),
              f"material {mesh.material}" if mesh else "")
        if mesh is not None:
            p.add("main pass", "vertex indices", tuple(int(i) for i in mesh.indices[local]))
        p.add("main pass", "barycentrics b0, b1, b2", (b0, b1, F32(1.0) - b0 - b1), "perspective-correct")
    else:
        p.add("main pass", "triangle", None, "nothing drawn: the clear colour")
    p.add("main pass", "window depth", F32(main.vis.depth[y, x]), "stage depth", "depth", (y, x))
    if "scene" in frame.stages:
        p.add("main pass", "scene", frame.stages["scene"][y, x], "the main pass without the water's colour", "scene", (y, x))
    return mesh


def _fragment_rows(p: Probe, main, mesh, scene):
    """The water's fragment at the pixel (``passes.fragments``, one pixel) and its
    interpolated inputs; with the ground height under it where the depth fall-off reads one."""
    from .passes import fragments
    from .scene.terrain import height_at

    wtr, rs = scene.water, scene.render
    p.add("main pass", "water_mask", F32(1.0), "", "water_mask", (p.y, p.x))
    flat = np.asarray([p.y * main.vis.width + p.x], np.int64)
    frag = fragments(main, mesh, flat, derivatives=rs.derivatives, clip=True)
    p.add("main pass", "world position", frag.position[0], "interpolated")
    p.add("main pass", "uv", frag.attributes["uv"][0], "the water grid's texture coordinate")
    p.add("main pass", "d(uv)/dx, d(uv)/dy", (frag.dx["uv"][0], frag.dy["uv"][0]), f"derivatives = {rs.derivatives!r}")
    p.add("main pass", "clip position", frag.clip[0], "interpolated, the demo's projTexC = posH")
    ground = None
    if wtr.depth_falloff > 0.0 and scene.terrain_height is not None:
        ground = height_at(scene.terrain_height, scene.terrain_extent, frag.position[:, 0], frag.position[:, 2])
    return frag, ground


def _wave_rows(p: Probe, setup, frag, use, out):
    """Steps 1-2: each wave map's offset, coordinates, texels and normal, their average and the
    stage ``wave_normal`` (returned, the normal the later steps read)."""
    from .shading.water import wave_offsets

    wtr = setup.scene.water
    off0, off1 = wave_offsets(wtr.wave_velocity0, wtr.wave_velocity1, setup.time)
    tex_scale = F32(wtr.tex_scale)
    uv = frag.attributes["uv"][0].astype(F32) * tex_scale
    duv = (frag.dx["uv"][0] * tex_scale, frag.dy["uv"][0] * tex_scale)
    normals = []
    for i, (off, tex) in enumerate(((off0, wtr.wave_map0), (off1, wtr.wave_map1))):
        s = use[f"wave_map{i}"]
        look = uv + off
        p.add("wave maps", f"wave_map{i} offset, uv", (off, look), f"frac(velocity{i} t); uv tex_scale + offset")
        fp = footprint(tex, s, look, *duv)
        got = s.sample(tex, look[None], uv_dx=duv[0][None], uv_dy=duv[1][None])[0]
        _lookup_rows(p, "wave maps", f"wave_map{i}", s, fp, got)
        n = got[:3].astype(F32) * F32(2.0) - F32(1.0)
        normals.append(n)
        p.add("wave maps", f"n{i} = 2 texel - 1", n)
    p.add("wave maps", "0.5 (n0 + n1)", F32(0.5) * (normals[0] + normals[1]))
    normal = out["wave_normal"][:, 0]
    p.add("wave maps", "wave_normal = normalize(0.5 (n0 + n1))", normal, "", "wave_normal", (p.y, p.x))
    return normal


def _specular_rows(p: Probe, setup, frag, normal, out):
    """Step 3, from the frame's water record and the shader's own formulas (``shading.formulas``):
    the tangent-space vectors, the reflection, the stage ``specular``; the to-eye vector
    (returned, which step 7 reads)."""
    from .shading import formulas
    from .shading.water import to_tangent

    u = setup.uniforms.water
    position = frag.position[0].astype(F32)
    to_eye = _unit(to_tangent((u.eye - position).reshape(3, 1))[:, 0])
    light = u.to_light
    ln = _dot(light, normal)
    r = formulas.reflect(ln, normal, light)
    p.add("specular", "toEye (tangent space)", to_eye, "normalize(eye - world), (x, -z, y)")
    p.add("specular", "L (tangent space)", light, "normalize(-light direction)")
    p.add("specular", "s = max(L.n, 0)", formulas.maximum(ln, F32(0.0)))
    p.add("specular", "r = 2 (L.n) n - L", r)
    p.add("specular", "r.toEye", _dot(r, to_eye),
          f"t = pow(max(r.toEye, 0), {setup.scene.water.material.spec_power:g}), 0 where s = 0")
    from .stages import BY_NAME  # the stage's formula in the stage table's words, not restated here

    p.add("specular", "specular", out["specular"][:, 0], BY_NAME["specular"].meaning, "specular", (p.y, p.x))
    return to_eye


def _coordinate_rows(p: Probe, scene, out):
    """Steps 4-5: the projective coordinates, vPerturbMod, the perturbation and the maps'
    lookup coordinates (returned)."""
    from .shading import formulas

    uvp = out["projected_uv"][:, 0]
    p.add("map coordinates", "projected_uv (u, v)", uvp, "u = 0.5 x/w + 0.5, v = -0.5 y/w + 0.5", "projected_uv",
          (p.y, p.x))
    p.add("map coordinates", "vPerturbMod = 1 - |v|^10", formulas.v_perturb_mod(uvp[1]))
    pert = out["perturbation"][:, 0]
    p.add("map coordinates", "perturbation", pert,
          f"normal.xz ripple_scale {tuple(scene.water.ripple_scale)}, v times vPerturbMod", "perturbation", (p.y, p.x))
    look = (uvp + pert).astype(F32)
    p.add("map coordinates", "lookup = projected_uv + perturbation", look)
    return look


def _map_rows(p: Probe, scene, frag, use, look, refr, refl, out) -> None:
    """Step 6: each map's lookup at ``look`` (its texels and weights), the murk blend, the
    stages ``reflect_color`` and ``refract_color``."""
    wtr = scene.water
    kw = {}
    if scene.render.map_filter == "trilinear":
        kw = dict(uv_dx=np.array([1.0 / frag.size[0], 0.0], F32), uv_dy=np.array([0.0, 1.0 / frag.size[1]], F32))
    for name, tex, stage in (("reflection_map", refl, "reflect_color"), ("refraction_map", refr, "refract_color")):
        s = use[name]
        fp = footprint(tex, s, look, kw.get("uv_dx"), kw.get("uv_dy"))
        got = s.sample(tex, look[None], **{k2: v[None] for k2, v in kw.items()})[0]
        _lookup_rows(p, "map lookups", name, s, fp, got, stage=name)
        if stage == "refract_color" and wtr.murk > 0.0:
            p.add("map lookups", "murk blend", (F32(wtr.murk), np.asarray(wtr.impurity_color, F32)),
                  "(1 - murk) refraction + murk impurity_color")
        p.add("map lookups", stage, out[stage][:, 0], "", stage, (p.y, p.x))


def _blend_rows(p: Probe, scene, out) -> None:
    """Step 8: the Fresnel blend of the two colours and the water's colour."""
    wt = F32(out["fresnel"][0])
    col = (F32(1.0) - wt) * out["reflect_color"][:, 0] + wt * out["refract_color"][:, 0]
    p.add("blend", "lerp = (1 - w) reflect_color + w refract_color", col)
    p.add("blend", "water colour", out["color"][:, 0],
          "luna-demo: diffuse_mtrl diffuse + specular" if scene.water.profile == "luna-demo"
          else "(mtrl.ambient lerp light.ambient + s mtrl.diffuse lerp light.diffuse) + specular")


def _fresnel_rows(p: Probe, u, to_eye, normal, frag, use, ground, wtr) -> None:
    """Step 7's values at the pixel, each what the shader's formula (``shading.formulas``)
    returns for the frame's water record ``u``: the weight before its fall-offs, the depth and
    distance they divide by."""
    from . import detmath
    from .shading import formulas

    cos_t = _dot(to_eye, normal)
    bias = u.refract_bias
    p.add("fresnel", "cos = toEye.n", cos_t)
    if u.bias_map:
        bt = use["bias_map"].sample(wtr.bias_map, frag.attributes["uv"])[0, 0]
        bias = formulas.fresnel_bias(u.refract_bias, u.bias_map_scale, F32(bt))
        p.add("fresnel", "bias = refract_bias + bias_map_scale bias_map(uv)", bias)
    powered = detmath.pow(np.atleast_1d(formulas.maximum(cos_t, F32(0.0))), u.refract_power)[0]
    p.add("fresnel", "saturate(bias + pow(max(cos, 0), refract_power))", formulas.refract_weight(bias, powered),
          f"refract_bias {wtr.refract_bias:g}, refract_power {wtr.refract_power:g}")
    if ground is not None:
        p.add("fresnel", "ground height, depth", (F32(ground[0]), formulas.water_depth(u.height, F32(ground[0]))),
              f"depth = max(water height {wtr.height:g} - ground, 0); weight / (1 + {wtr.depth_falloff:g} depth)")
    if u.distance_falloff > 0.0:
        d = u.eye - frag.position[0].astype(F32)
        p.add("fresnel", "distance to the eye", formulas.eye_distance(d[0], d[1], d[2]),
              f"weight / (1 + {wtr.distance_falloff:g} distance)")


def stage_at(p: Probe, name: str) -> tuple[int, int]:
    """(row, column) of the probed pixel in a stage's array: the output pixel for ``final``."""
    k = p.supersample
    return (p.y // k, p.x // k) if name == "final" else (p.y, p.x)


def shape_of(p: Probe, name: str):
    return p.shapes.get(name)


def _final_rows(p: Probe, frame, ox: int, oy: int) -> None:
    p.add("frame", "final", frame.stages["final"][oy, ox], f"saturated; output pixel {ox},{oy}", "final", (oy, ox))


def _unit(v):
    n = np.sqrt(_dot(v, v))
    return (v / max(n, F32(1e-30))).astype(F32)


def _dot(a, b):
    from .shading.formulas import dot3

    return F32(dot3(F32(a[0]), F32(a[1]), F32(a[2]), F32(b[0]), F32(b[1]), F32(b[2])))


def _lookup_rows(p: Probe, section: str, name: str, s, fp: dict, got, stage: str | None = None) -> None:
    """A lookup's sampler, LOD, texels with their weights (``stage``: the map whose level-0
    texels a port's output has), and the sampled value."""
    addr = s.address[0] if s.address[0] == s.address[1] else "/".join(s.address)
    p.add(section, f"{name} sampler", f"{s.filter}, {addr}, lod_bias {s.lod_bias:g}"
          + (f", border {tuple(s.border_color)}" if "border" in s.address else ""))
    if fp["lod"] is not None:
        p.add(section, f"{name} LOD", F32(fp["lod"]), "log2(max(|dx|, |dy|) in level-0 texels) + bias, clamped")
    for level, i, j, wt, t in fp["taps"]:
        where = "border colour" if i < 0 or j < 0 else f"level {level} texel ({i}, {j})"
        tap_stage = stage if (stage and level == 0 and i >= 0 and j >= 0) else None
        p.add(section, f"  {where}", np.asarray(t, F32), f"weight {float(wt):.6f}", tap_stage, (j, i))
    diff = float(np.max(np.abs(fp["value"].astype(np.float64) - np.asarray(got, np.float64))))
    p.add(section, f"{name} sample", np.asarray(got, F32),
          "the weighted texels" + (" (equal)" if diff < 1e-6 else f" (differ by {diff:.2g}: the sampler's order of sums)"))


# --------------------------------------------------------------------------- text


def fmt(value) -> str:
    """A value as a porter's printf shows it: floats to 7 significant digits."""
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, (tuple, list)):
        return "(" + ", ".join(fmt(v) for v in value) + ")"
    a = np.asarray(value)
    if a.dtype.kind == "f":
        vals = [f"{float(v):.7g}" for v in a.ravel()]
        return vals[0] if a.ndim == 0 else "(" + ", ".join(vals) + ")"
    if a.dtype.kind in "iu":
        return str(a.tolist())
    return str(value)


def port_value(arr, at):
    """A port's stage array at (row, column), as float32 values (PNG previews: 8-bit / 255)."""
    a = np.asarray(arr)
    v = a[at] if a.ndim >= 2 and at[0] < a.shape[0] and at[1] < a.shape[1] else None
    if v is None:
        return None
    v = np.atleast_1d(v)
    return v.astype(F32) / F32(255.0) if v.dtype == np.uint8 else v.astype(F32)


def not_judged(judged: dict | None, stage: str, at) -> str | None:
    """Why ``softpond compare`` does not judge ``stage`` at ``at`` (row, column), or None where
    it does. ``judged``: stage -> (domain, edge mask), (H, W) bool arrays or None, the
    reference's (``tools.compare.judging``)."""
    domain, mask = (judged or {}).get(stage, (None, None))

    def value(arr):
        return None if arr is None or not (at[0] < arr.shape[0] and at[1] < arr.shape[1]) else bool(arr[at])

    if value(domain) is False:
        return "not judged here (outside the stage's domain: the reference's water mask)"
    if value(mask) is True:
        return "not judged here (the edge mask)"
    return None


def format_probe(p: Probe, port: dict | None = None, judged: dict | None = None) -> str:
    """The probe as text: a line per value in the spec's order; ``port``: stage name -> the
    port's whole stage array, read at each line's stage and pixel (texel) and printed beneath
    it with the largest difference, and ``not judged here (...)`` where compare's ``judged``
    (``not_judged``) leaves that pixel out of the stage: a difference there decides nothing."""
    lines = [f"softpond probe: pixel {p.x},{p.y}" + (f" of {p.case}" if p.case else "")]
    section = None
    for sec, name, value, note, stage, at in p.rows:
        if sec != section:
            lines.append(f"[{sec}]")
            section = sec
        line = f"  {name:<46} {fmt(value)}"
        if note:
            line += f"    # {note}"
        lines.append(line)
        if port is not None and stage is not None and stage in port:
            got = port_value(port[stage], at)
            if got is None:
                continue
            ref = np.atleast_1d(np.asarray(value, np.float64))[:got.size]
            d = float(np.max(np.abs(got[:ref.size].astype(np.float64) - ref)))
            why = not_judged(judged, stage, at)
            lines.append(f"  {'  port':<46} {fmt(got)}    # |d| {d:.3g} ({d * 255:.2f}/255)" + (f"; {why}" if why else ""))
    if port is not None:
        shown = {r[4] for r in p.rows}
        rest = [n for n in port if n not in shown]
        if rest:
            lines.append(f"[not at this pixel's lines: {', '.join(rest)}]")
    return "\n".join(lines)


def probe_json(p: Probe, port: dict | None = None, judged: dict | None = None) -> list[dict]:
    """The rows as JSON-ready dicts (``compare --json --probe``): section, name, value, note,
    stage, and where the port has that stage its value and ``judged`` (false where compare does
    not judge the stage at that pixel, with ``not_judged``'s reason)."""
    def plain(v):
        if v is None or isinstance(v, str):
            return v
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        a = np.asarray(v)
        return a.tolist() if a.dtype.kind in "fiu" else str(v)

    rows = []
    for sec, name, value, note, stage, at in p.rows:
        row = dict(section=sec, name=name, value=plain(value), note=note, stage=stage)
        if port is not None and stage is not None and stage in port:
            got = port_value(port[stage], at)
            row["port"] = None if got is None else got.tolist()
            why = not_judged(judged, stage, at)
            row["judged"] = why is None
            if why:
                row["not_judged"] = why
        rows.append(row)
    return rows
