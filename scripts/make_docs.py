"""Make every image and generated section of docs/ from the real pipeline.

    python scripts/make_docs.py            # write docs/img/*.png, docs/api.md, the numbers in
                                           # docs/walkthrough.md
    python scripts/make_docs.py --check    # regenerate in memory / a temp dir and compare;
                                           # exit 1 if anything in docs/ is out of date

Nothing in docs/ is drawn by hand:

- the stage images are ``softpond.render`` stages of the default scene (``SIZE``, ``TIME``),
  previewed with ``softpond.image.stage_preview``;
- the paper's Figures 2-5 are renders of the same scene with one setting changed (no clip
  plane, no ripples, ...) or composed from the stages of such renders;
- Figures 6 and 7 and the vPerturbMod plot are drawn with Pillow (lines on a grid, Pillow's
  built-in bitmap font, no matplotlib) from curves computed by ``softpond.shading.water.fresnel_weight``
  and ``softpond.detmath``; these and every figure that is more than one stage's preview are
  ``softpond.figures``' functions, which the walkthrough notebook (scripts/make_notebook.py) calls too;
- the numbers in docs/walkthrough.md (worked examples, pixel counts) are written into its
  generated sections, ``<!-- NAME:begin -->`` ... ``<!-- NAME:end -->`` (``softpond.tools.docpage``);
- docs/api.md is generated from the docstrings and signatures of the public API.

Every link from docs/*.md into ``src/`` is verified: the file must exist and a link whose text
is a code name (``[`water.fresnel_weight`](../src/softpond/shading/water.py)``) must name something
defined in that file. tests/test_docs.py runs the same generation and checks.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import re
import sys
import tempfile
import time
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if (ROOT / "src" / "softpond").is_dir() and str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))  # document the working tree, not an installed copy

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

import softpond  # noqa: E402
from softpond import detmath, figures  # noqa: E402
from softpond.figures import (BIG_RIPPLE, CURVE_COLOR, FRESNEL_CURVES, LEAK_MARGIN, MARK_COLOR, MURK, SIZE,  # noqa: E402,F401
                              TIME, Plot, fresnel_plot, leaked_pixels, two_sided_terrain, worked_examples)
from softpond.image import atomic_write_bytes, stage_preview, write_png  # noqa: E402
from softpond.scene import default_scene  # noqa: E402

DOCS = ROOT / "docs"
IMG = DOCS / "img"
WALKTHROUGH = DOCS / "walkthrough.md"


# --------------------------------------------------------------------------------------------
# renders


def render_frames() -> dict[str, softpond.Frame]:
    """The renders behind every image: the default scene and one setting changed per figure.

    ``skip=False`` renders the maps whole (with skipping on, only the texels the water samples
    are rendered; ``Frame.final`` is the same bits either way).
    """
    scene = default_scene()
    base = dict(size=SIZE, skip=False)
    return {
        "default": softpond.render(scene, TIME, **base),
        "scene": softpond.render(scene, TIME, **base, clip_refraction=False),  # Figure 3a
        "no_clip": softpond.render(scene, TIME, **base, clip_reflection=False),  # Figure 3b
        "clean": softpond.render(scene, TIME, **base, ripple_scale=(0.0, 0.0)),  # Figures 2, 4, 5
        "clean_no_refraction_clip": softpond.render(scene, TIME, **base, ripple_scale=(0.0, 0.0),
                                                    clip_refraction=False),  # the refraction clip's ablation
        "murky": softpond.render(scene, TIME, **base, **MURK),  # impurities
        # Figure 3b again, with the terrain drawn two-sided: culling no longer hides the
        # mirrored pond floor, and only the clip plane would keep it out
        "two_sided": softpond.render(two_sided_terrain(scene), TIME, **base, clip_reflection=False),
        # the reflection pass without its cull flip: the mirror has reversed every winding
        "no_flip": softpond.render(scene, TIME, **base, flip_reflection_cull=False),
        # ripples far too strong: the lookups leave the objects and run off the maps
        "big_ripple": softpond.render(scene, TIME, **base, ripple_scale=BIG_RIPPLE),
    }


# --------------------------------------------------------------------------------------------
# the images


MAP_SIZE = (512, 530)
MAP_BOX = (40, 14, 500, 474)  # the plotted square, pixels (460 px for 160 world units)
MAP_RANGE = (-80.0, 80.0)  # world x and z shown (the pond, its shore and the default camera)
MAP_CONTOUR = 5.0  # land height contours, world units above the water
MAP_FADE = 0.45  # ground and water the camera does not frame: blended this far towards white
WATER_RGB = ((150.0, 200.0, 235.0), (30.0, 70.0, 140.0), 8.0)  # shallow, deep, the depth that is deepest
LAND_RGB = ((150.0, 190.0, 110.0), (150.0, 120.0, 90.0), 30.0)  # at the water, high, the height that is highest


def _ramp(value, ramp) -> np.ndarray:
    """(..., 3) colours of a map ramp (low colour, high colour, the value of the high one)."""
    low, high, top = ramp
    t = np.clip(np.asarray(value, dtype=np.float64) / top, 0.0, 1.0)[..., None]
    return (1.0 - t) * np.array(low) + t * np.array(high)


def figure_pond_map(layout=None) -> np.ndarray:
    """Top-down map of the default pond (docs/scenes.md, "Units and the map of the default pond"),
    drawn from ``softpond.scene.default.pond_layout``: x to the right, z up, as a camera looking
    straight down (-y) with up = +z sees it. Ground below the water plane in blues (darker is
    deeper) inside the water grid, land in greens to browns by its height above the water, with
    a contour every ``MAP_CONTOUR``; the shore (waterline) in black, labelled; the water grid's
    edge dashed; the columns as grey discs of their base radius; the camera's eye, the line to
    its target, and its field of view: the ground and water it frames in the default picture
    (``passes.in_view``) at full colour inside a red outline, the rest faded. A legend
    below gives the two colour ramps."""
    from softpond.passes import in_view
    from softpond.scene.default import pond_layout
    from softpond.scene.terrain import height_at

    lay = pond_layout() if layout is None else layout
    scene = default_scene()
    p = Plot(MAP_SIZE, MAP_RANGE, MAP_RANGE, MAP_BOX)
    x0, y0, x1, y1 = MAP_BOX
    # every pixel of the box: the terrain height at its centre
    px = MAP_RANGE[0] + (np.arange(x0, x1) + 0.5 - x0) / (x1 - x0) * (MAP_RANGE[1] - MAP_RANGE[0])
    pz = MAP_RANGE[1] - (np.arange(y0, y1) + 0.5 - y0) / (y1 - y0) * (MAP_RANGE[1] - MAP_RANGE[0])
    gx, gz = np.meshgrid(px, pz)
    ground = height_at(scene.terrain_height, scene.terrain_extent, gx, gz)
    h = ground - lay["water_height"]
    gx0, gz0, gx1, gz1 = lay["water_grid"]
    wet = (h < 0.0) & (gx >= gx0) & (gx <= gx1) & (gz >= gz0) & (gz <= gz1)
    rgb = np.where(wet[..., None], _ramp(-h, WATER_RGB), _ramp(h, LAND_RGB))
    band = np.floor(np.maximum(h, 0.0) / MAP_CONTOUR)
    contour = np.zeros_like(wet)
    contour[:, 1:] |= band[:, 1:] != band[:, :-1]
    contour[1:, :] |= band[1:, :] != band[:-1, :]
    contour &= (h > 0.0) & ~wet
    rgb[contour] *= 0.7
    # what the default picture frames: the surface (water, or ground above it) under each pixel
    surface = np.stack([gx, np.where(wet, lay["water_height"], ground), gz], axis=-1).reshape(-1, 3)
    seen = in_view(scene, surface).reshape(gx.shape)
    rgb = np.where(seen[..., None], rgb, (1.0 - MAP_FADE) * rgb + MAP_FADE * 255.0)
    p.img.paste(Image.fromarray(np.round(rgb).astype(np.uint8)), (x0, y0))
    edge = np.zeros_like(seen)
    edge[:, 1:] |= seen[:, 1:] != seen[:, :-1]
    edge[1:, :] |= seen[1:, :] != seen[:-1, :]
    ticks = (-80, -40, 0, 40, 80)
    for t in ticks[1:-1]:
        p.draw.line((p.px(t), y0, p.px(t), y1), fill=(235, 235, 235))
        p.draw.line((x0, p.py(t), x1, p.py(t)), fill=(235, 235, 235))
    for t in ticks:
        p.text((p.px(t), y1 + 3), f"{t}", anchor="c")
        p.text((x0 - 3, p.py(t) - 5), f"{t}", anchor="r")
    p.text((x1 - 2, y1 + 12), "x", anchor="r")
    p.text((2, y0 - 12), "z")
    for j, i in zip(*np.nonzero(edge)):  # the field of view's outline
        p.draw.point((x0 + i, y0 + j), fill=MARK_COLOR)
    shore = lay["shore"]["points"]
    for x, z in shore:  # the waterline
        if MAP_RANGE[0] <= x <= MAP_RANGE[1] and MAP_RANGE[0] <= z <= MAP_RANGE[1]:
            p.draw.point((p.px(x), p.py(z)), fill=(0, 0, 0))
    east = shore[np.argmax(shore[:, 0])]  # the label beside the loop's easternmost point
    p.text((p.px(east[0]) + 6, p.py(east[1]) - 5), f"shore (y = {lay['water_height']:g})")
    a, b, c, d = p.px(gx0), p.py(gz1), p.px(gx1), p.py(gz0)
    for k in range(a, c, 6):
        p.draw.line((k, b, min(k + 3, c), b), fill=(255, 255, 255))
        p.draw.line((k, d, min(k + 3, c), d), fill=(255, 255, 255))
    for k in range(b, d, 6):
        p.draw.line((a, k, a, min(k + 3, d)), fill=(255, 255, 255))
        p.draw.line((c, k, c, min(k + 3, d)), fill=(255, 255, 255))
    scale = (x1 - x0) / (MAP_RANGE[1] - MAP_RANGE[0])
    for k, col in enumerate(lay["columns"]):
        cx, cz, r = p.px(col["x"]), p.py(col["z"]), max(2, round(col["base_radius"] * scale))
        p.draw.ellipse((cx - r, cz - r, cx + r, cz + r), fill=(120, 120, 120), outline=(0, 0, 0))
        p.text((cx + r + 2, cz - 5), str(k))
    cam = lay["camera"]
    ex, ez, tx, tz = p.px(cam.eye[0]), p.py(cam.eye[2]), p.px(cam.target[0]), p.py(cam.target[2])
    p.draw.line((ex, ez, tx, tz), fill=MARK_COLOR)
    p.draw.ellipse((ex - 3, ez - 3, ex + 3, ez + 3), fill=MARK_COLOR)
    p.draw.rectangle((tx - 1, tz - 1, tx + 1, tz + 1), fill=MARK_COLOR)
    fx, fy = lay["fov_deg"]
    w, hh = scene.render.size
    p.text((ex + 6, ez - 2), f"eye; in view: {fx:g} x {fy:g} deg at {w}x{hh}", fill=MARK_COLOR)
    p.draw.rectangle((x0, y0, x1, y1), outline=(0, 0, 0))
    # the legend: the two ramps, their ends labelled
    for row, (ramp, label) in enumerate(((WATER_RGB, "water depth"), (LAND_RGB, "land above the water"))):
        ly = y1 + 26 + 14 * row
        lx0, lx1 = x0 + 150, x0 + 290
        for k in range(lx0, lx1):
            p.draw.line((k, ly, k, ly + 9), fill=tuple(int(round(c)) for c in _ramp((k - lx0) / (lx1 - lx0 - 1)
                                                                                       * ramp[2], ramp)))
        p.text((x0, ly - 1), label)
        p.text((lx0 - 4, ly - 1), "0", anchor="r")
        p.text((lx1 + 4, ly - 1), f"{ramp[2]:g} or more" + (f"; contours every {MAP_CONTOUR:g}" if row else ""))
    return p.array()


def make_images(frames: dict) -> dict[str, np.ndarray]:
    """Every docs/img image by file name, as uint8 RGB: stage previews, and the figures that are
    more than one (``softpond.figures``, which the walkthrough notebook draws with too)."""
    d, clean = frames["default"], frames["clean"]
    pv = stage_preview
    img: dict[str, np.ndarray] = {}

    # §2.1 refraction map, Figure 2
    img["refraction_map.png"] = figures.marked_refraction_map(d)
    img["fig2_projected.png"] = figures.figure2(d, clean)
    img["projected_uv.png"] = pv("projected_uv", d["projected_uv"])

    # §2.2 reflection map, Figure 3, Figure 4
    img["fig3a_scene.png"] = pv("refraction_map", frames["scene"]["refraction_map"])
    # §2.1's clip: the refraction pass without it (the same render as Figure 3a)
    img["refraction_no_clip_changes.png"] = figures.changes("refraction_map", frames["scene"]["refraction_map"],
                                                            d["refraction_map"])
    img["final_refraction_no_clip.png"] = figures.changes("final", frames["scene"].final, d.final)
    img["fig3b_no_clip.png"] = pv("reflection_map", frames["no_clip"]["reflection_map"])
    img["fig3b_leaks.png"] = figures.leaks(frames["no_clip"])
    img["fig3c_clip.png"] = pv("reflection_map", d["reflection_map"])
    two = frames["two_sided"]
    img["fig3b_two_sided.png"] = figures.leaks(two, two_sided_terrain(default_scene()))
    img["final_two_sided_no_clip.png"] = pv("final", two.final)
    img["fig4_superimposed.png"] = figures.figure4(d, clean)

    # §2.3 impurities and lighting
    img["wave_map0.png"] = figures.wave_map()
    img["wave_normal.png"] = pv("wave_normal", d["wave_normal"])
    img["specular.png"] = figures.specular_scaled(d)
    img["murky.png"] = pv("final", frames["murky"].final)

    # §3 waves and ripples, Figure 5
    img["perturbation.png"] = pv("perturbation", d["perturbation"])
    img["vperturbmod.png"] = figures.figure_vperturbmod()
    img["refract_color.png"] = pv("refract_color", d["refract_color"])
    img["reflect_color.png"] = pv("reflect_color", d["reflect_color"])
    img["fig5_clean.png"] = pv("final", clean.final)
    big = frames["big_ripple"]
    img["big_ripple_final.png"] = pv("final", big.final)
    img["big_ripple_refract.png"] = pv("refract_color", big["refract_color"])
    no_flip = frames["no_flip"]
    img["no_flip_reflection_map.png"] = pv("reflection_map", no_flip["reflection_map"])
    img["no_flip_final.png"] = pv("final", no_flip.final)

    # §4 Fresnel, Figures 6 and 7, §5 the result
    img["fig6_fresnel.png"] = figures.figure6()
    img["fig7_fresnel_pb.png"] = figures.figure7()
    img["fresnel.png"] = pv("fresnel", d["fresnel"])
    img["final.png"] = pv("final", d.final)

    # docs/scenes.md: where things are
    img["pond_map.png"] = figure_pond_map()
    return img


# --------------------------------------------------------------------------------------------
# generated Markdown sections of the walkthrough


def sections(frames: dict) -> dict[str, str]:
    d = frames["default"]
    mask = d["water_mask"] > 0
    scene = default_scene()
    wt = scene.water
    lines = []
    demo = dict(worked_examples(wt.refract_bias, wt.refract_power))
    lines.append("| θ | cos θ | w = max(cos θ, 0) | refracted share w | reflected share 1 − w | "
                 f"demo w (b = {wt.refract_bias:g}, p = {wt.refract_power:g}) |")
    lines.append("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for deg, w in worked_examples():
        c = float(detmath.cos(np.float64(deg) * (np.pi / 180.0)).astype(np.float32))
        lines.append(f"| {deg}° | {max(c, 0.0):.3f} | {w:.3f} | {100 * w:.1f} % | {100 * (1 - w):.1f} % "
                     f"| {demo[deg]:.3f} |")
    lines += ["", f"(`water.fresnel_weight(cos θ, 0, 1)`; the last column `fresnel_weight(cos θ, "
                  f"{wt.refract_bias:g}, {wt.refract_power:g})`, cos θ by `detmath.cos`.)"]
    examples = "\n".join(lines)

    flat_mask = mask.reshape(-1)

    def leak_counts(frame, sc):
        per = leaked_pixels(frame, sc)
        total = sum(int(v.size) for v in per.values())
        inside = sum(int(flat_mask[v].sum()) for v in per.values())
        return per, total, inside

    def changed_from(frame, reference):
        return int(np.sum(np.any(frame.final != reference.final, axis=-1)))

    def changed(frame):
        return changed_from(frame, d)

    per, total, inside = leak_counts(frames["no_clip"], scene)
    _, total_clip, _ = leak_counts(d, scene)
    _, total2, inside2 = leak_counts(frames["two_sided"], two_sided_terrain(scene))
    per_mesh = ", ".join(f"{k} {int(v.size)}" for k, v in per.items() if v.size)
    leak_text = (
        f"In Figure 3b, {total} of the {SIZE[0] * SIZE[1]} reflection-map pixels show geometry from "
        f"more than {LEAK_MARGIN:g} below the water ({per_mesh}), {inside} of them where the water is "
        f"on screen; the final image differs from the clipped one in {changed(frames['no_clip'])} pixels. "
        f"With the clip plane (Figure 3c): {total_clip} such pixels. With a two-sided terrain and no "
        f"clip: {total2} leaked pixels, {inside2} of them where the water is, and "
        f"{changed(frames['two_sided'])} pixels of the final image change."
    )

    refr_map = np.any(frames["scene"]["refraction_map"] != d["refraction_map"], axis=-1)
    refr_text = (
        f"Without the clip (`clip_refraction=False`), {int(refr_map.sum())} of the {refr_map.size} refraction-map "
        f"pixels change, {int((refr_map & mask).sum())} of them where the water is on screen; the final image "
        f"differs in {changed(frames['scene'])} pixels "
        f"({changed_from(frames['clean_no_refraction_clip'], frames['clean'])} without ripples, the bilinear "
        "footprint alone)."
    )

    f = d["fresnel"][mask]
    pu, pv_ = d["perturbation"][mask][:, 0], d["perturbation"][mask][:, 1]
    numbers = {
        "settings": (f"Images: the default scene at {SIZE[0]}×{SIZE[1]} (maps {d.stats['map_size'][0]}×"
                     f"{d.stats['map_size'][1]}), t = {TIME:g} s, every map rendered whole (`skip=False`); "
                     f"{int(mask.sum())} water pixels."),
        "leaks": leak_text,
        "refraction-clip": refr_text,
        "specular": (f"The specular image is scaled by 1/{float(d['specular'].max()):.3f} (its maximum) "
                     f"to be visible; {int(np.sum(d['specular'][mask][:, 0] > 0.01))} water pixels "
                     f"have a specular term above 0.01."),
        "perturbation": (f"In this frame perturbVec.x (u) spans {float(pu.min()):.4f} to {float(pu.max()):.4f} "
                         f"and perturbVec.y (v) {float(pv_.min()):.4f} to {float(pv_.max()):.4f} "
                         f"(ripple_scale = {tuple(wt.ripple_scale)}); the image shows 0.5 + 0.5·perturbVec / "
                         f"{float(np.abs(d['perturbation']).max()):.4f} in red (u) and green (v)."),
        "no-flip": no_flip_text(frames),
        "big-ripple": big_ripple_text(frames),
        "murk": (f"The impurity image is the same frame with `murk={MURK['murk']:g}, "
                 f"impurity_color={MURK['impurity_color']}`."),
        "parameters": parameter_table(scene),
        "fresnel-examples": examples,
        "fresnel-range": (f"In this frame the refraction weight ranges from {float(f.min()):.3f} to "
                          f"{float(f.max()):.3f} over the water (mean {float(f.mean()):.3f}): "
                          + ("the reflection dominates." if f.mean() < 0.5 else "the refraction dominates.")),
    }
    return numbers


def no_flip_text(frames) -> str:
    d, nf = frames["default"], frames["no_flip"]
    mask = d["water_mask"] > 0
    map_changed = np.any(nf["reflection_map"] != d["reflection_map"], axis=-1)
    changed = np.any(nf.final != d.final, axis=-1)
    return (f"Without the flip (`flip_reflection_cull=False`), {int(map_changed.sum())} of the "
            f"{map_changed.size} reflection-map pixels change, and {int(changed[mask].sum())} of the "
            f"{int(mask.sum())} water pixels of the frame.")


def big_ripple_text(frames) -> str:
    mask = frames["default"]["water_mask"] > 0

    def off_map(frame):
        look = frame["projected_uv"][mask] + frame["perturbation"][mask]
        return int(np.any((look < 0.0) | (look > 1.0), axis=-1).sum())

    return (f"With `ripple_scale={BIG_RIPPLE}`, ten times the demo's, {off_map(frames['big_ripple'])} of the "
            f"{int(mask.sum())} water pixels look up the maps outside [0, 1] (clamped to the edge row or "
            f"column), against {off_map(frames['default'])} at the demo's scale.")


def parameter_table(scene) -> str:
    """The default scene's water, light and camera settings that the walkthrough's formulas use."""
    w, light, cam, mtrl = scene.water, scene.light, scene.camera, scene.water.material

    def v(x):
        return "(" + ", ".join(f"{float(c):g}" for c in x) + ")" if isinstance(x, (tuple, list)) else f"{float(x):g}"

    rows = [
        ("water plane height `h`", "`Water.height`", v(w.height)),
        ("wave map repeats over the grid", "`Water.tex_scale`", v(w.tex_scale)),
        ("wave map velocities (uv/s)", "`Water.wave_velocity0`, `wave_velocity1`",
         f"{v(w.wave_velocity0)}, {v(w.wave_velocity1)}"),
        ("ripple scale", "`Water.ripple_scale`", v(w.ripple_scale)),
        ("refraction bias `b`, power `p`", "`Water.refract_bias`, `refract_power`",
         f"{v(w.refract_bias)}, {v(w.refract_power)}"),
        ("water material ambient, diffuse, specular, specular power", "`Water.material`",
         f"{v(mtrl.ambient)}, {v(mtrl.diffuse)}, {v(mtrl.spec)}, {v(mtrl.spec_power)}"),
        ("light direction (the way it travels), ambient", "`Light.direction`, `ambient`",
         f"{v(light.direction)}, {v(light.ambient)}"),
        ("camera eye, target, vertical field of view (rad)", "`Camera.eye`, `target`, `fov_y`",
         f"{v(cam.eye)}, {v(cam.target)}, {float(cam.fov_y):.4f}"),
    ]
    out = ["| what | setting | value |", "| --- | --- | --- |"]
    out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    out += ["", "(Read from `softpond.scene.default_scene()`.)"]
    return "\n".join(out)


_BEGIN = re.compile(r"<!-- ([\w-]+):begin -->")


def fill_sections(text: str, values: dict[str, str]) -> str:
    """``text`` with each generated section replaced (``softpond.tools.docpage``'s format,
    ``<!-- NAME:begin -->`` ... ``<!-- NAME:end -->``). The page must have exactly the known
    sections, each once: a misspelt marker is an error, never a section appended at the end."""
    from softpond.tools.docpage import replace_section

    names = _BEGIN.findall(text)
    unknown = sorted(set(names) - set(values))
    if unknown:
        raise ValueError(f"walkthrough.md: unknown generated section(s) {', '.join(unknown)}")
    missing = sorted(n for n in values if text.count(f"<!-- {n}:begin -->") != 1
                     or text.count(f"<!-- {n}:end -->") != 1)
    if missing:
        raise ValueError(f"walkthrough.md: missing or repeated generated section(s) {', '.join(missing)}")
    with tempfile.TemporaryDirectory() as tmp:
        page = Path(tmp) / "page.md"
        page.write_text(text)
        for name, body in values.items():
            # a blank line after the begin marker: the body is a block of its own
            replace_section(page, name, "\n" + body.strip("\n"))
        return page.read_text()


# --------------------------------------------------------------------------------------------
# docs/api.md from the docstrings

API_MODULES = (
    ("softpond", ("render", "Frame", "compare_frames")),
    ("softpond.framesetup", ("frame_setup", "FrameSetup", "apply_overrides", "Sizes")),
    ("softpond.stages", None),
    ("softpond.scene", None),
    ("softpond.passes", None),
    ("softpond.shading.formulas", None),
    ("softpond.shading.water", None),
    ("softpond.physical", None),
    ("softpond.raster", None),
    ("softpond.texture", None),
    ("softpond.linalg", None),
)


def _clean_repr(value) -> str:
    r = repr(value)
    return re.sub(r" at 0x[0-9a-f]+", "", r)


def _ann(a) -> str:
    if a is inspect.Parameter.empty:
        return ""
    return a if isinstance(a, str) else inspect.formatannotation(a)


def _signature(name: str, obj) -> str:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return f"{name}(...)"
    parts = []
    star_done = False
    params = list(sig.parameters.values())
    for k, p in enumerate(params):
        if p.kind is p.KEYWORD_ONLY and not star_done:
            parts.append("*")
            star_done = True
        if p.kind is p.VAR_POSITIONAL:
            star_done = True
        s = {p.VAR_POSITIONAL: "*", p.VAR_KEYWORD: "**"}.get(p.kind, "") + p.name
        if _ann(p.annotation):
            s += ": " + _ann(p.annotation)
        if p.default is not p.empty:
            s += (" = " if _ann(p.annotation) else "=") + _clean_repr(p.default)
        parts.append(s)
        if p.kind is p.POSITIONAL_ONLY and (k + 1 == len(params) or params[k + 1].kind is not p.POSITIONAL_ONLY):
            parts.append("/")
    ret = _ann(sig.return_annotation)
    tail = f" -> {ret}" if ret and not inspect.isclass(obj) else ""
    one = f"{name}({', '.join(parts)}){tail}"
    if len(one) <= 96:
        return one
    return f"{name}(\n" + "".join(f"    {s},\n" for s in parts) + f"){tail}"


def _doc(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    if dataclasses.is_dataclass(obj) and doc.startswith(obj.__name__ + "("):
        return ""  # the signature dataclasses write when there is no docstring
    return doc


def _field_comments(cls) -> dict[str, str]:
    """Trailing ``# comments`` of a dataclass's field lines."""
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    import textwrap

    src = textwrap.dedent(src)
    comments = {}
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    out = {}
    for node in ast.parse(src).body[0].body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.end_lineno in comments:
            out[node.target.id] = comments[node.end_lineno]
    return out


def _cell(s: str) -> str:
    return s.replace("|", "\\|")


def _source_path(module_name: str) -> str:
    rel = module_name.replace(".", "/")
    if (ROOT / "src" / (rel + ".py")).is_file():
        return f"../src/{rel}.py"
    return f"../src/{rel}/__init__.py"


def _api_names(mod, only):
    if only is not None:
        return list(only)
    if hasattr(mod, "__all__"):
        return [n for n in mod.__all__ if not n.startswith("_")]
    names = []
    for n, obj in vars(mod).items():
        if n.startswith("_"):
            continue
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and getattr(obj, "__module__", None) == mod.__name__:
            names.append(n)
        elif n.isupper() and isinstance(obj, (int, float, str, tuple, dict, list)):
            names.append(n)
    return names


def _api_entry(qual: str, name: str, obj) -> list[str]:
    out = [f"### `{qual}`", ""]
    if inspect.isclass(obj) or inspect.isfunction(obj) or callable(obj):
        where = _source_path(obj.__module__)
        kind = ("exception" if inspect.isclass(obj) and issubclass(obj, BaseException) else
                "dataclass" if dataclasses.is_dataclass(obj) else "class" if inspect.isclass(obj) else "function")
        out += [f"{kind}, defined in [`{obj.__module__}`]({where})", ""]
        if dataclasses.is_dataclass(obj):  # the field table below gives types and defaults
            out += ["```python", f"{name}({', '.join(f.name for f in dataclasses.fields(obj))})", "```", ""]
        elif not (inspect.isclass(obj) and issubclass(obj, BaseException)):
            out += ["```python", _signature(name, obj), "```", ""]
        doc = _doc(obj)
        out += (["```text", doc, "```", ""] if doc else ["*(no docstring)*", ""])
        if dataclasses.is_dataclass(obj):
            notes = _field_comments(obj)
            out += ["| field | type | default | note |", "| --- | --- | --- | --- |"]
            for f in dataclasses.fields(obj):
                if f.default is not dataclasses.MISSING:
                    default = _clean_repr(f.default)
                elif f.default_factory is not dataclasses.MISSING:
                    fac = f.default_factory
                    default = f"{fac.__name__}()" if inspect.isclass(fac) else "(factory)"
                else:
                    default = "(required)"
                out.append(f"| `{f.name}` | `{_cell(_ann(f.type))}` | `{_cell(default)}` | {_cell(notes.get(f.name, ''))} |")
            out.append("")
        if inspect.isclass(obj) and not issubclass(obj, BaseException):
            for mname, member in vars(obj).items():
                if mname.startswith("_"):
                    continue
                if isinstance(member, property):
                    out += [f"- property `{mname}`" + (f": {_doc(member.fget)}" if _doc(member.fget) else "")]
                elif isinstance(member, (classmethod, staticmethod)) or inspect.isfunction(member):
                    fn = member.__func__ if isinstance(member, (classmethod, staticmethod)) else member
                    sig = _signature(f"{name}.{mname}", getattr(obj, mname))
                    line = f"- method `{sig}`" if "\n" not in sig else f"- method `{name}.{mname}(...)`"
                    doc = _doc(fn)
                    out += [line + (f": {doc.splitlines()[0]}" if doc else "")]
            if out[-1] != "":
                out.append("")
    else:
        out += ["constant", "", "```python", f"{name} = {_clean_repr(obj)}", "```", ""]
    return out


def api_markdown() -> str:
    import importlib

    head = [
        "# API reference",
        "",
        "<!-- Generated by scripts/make_docs.py from the docstrings: do not edit by hand; rerun",
        "     `python scripts/make_docs.py` (tests/test_docs.py fails when this page is stale). -->",
        "",
        "Generated from the docstrings and signatures of softpond's public API, so it is always",
        "the code's own word. The step-by-step reading order is in [walkthrough.md](walkthrough.md).",
        "",
    ]
    toc, body = [], []
    for mod_name, only in API_MODULES:
        mod = importlib.import_module(mod_name)
        names = _api_names(mod, only)
        anchor = mod_name.replace(".", "").lower()
        toc.append(f"- [`{mod_name}`](#{anchor}): " + ", ".join(f"`{n}`" for n in names))
        body += [f"## `{mod_name}`", ""]
        mod_doc = inspect.getdoc(mod) or ""
        body += [f"[source]({_source_path(mod_name)})", ""]
        if mod_doc and only is None:
            body += ["```text", mod_doc, "```", ""]
        for n in names:
            body += _api_entry(f"{mod_name}.{n}", n, getattr(mod, n))
    return "\n".join(head + toc + [""] + body).rstrip("\n") + "\n"


# --------------------------------------------------------------------------------------------
# link checks

_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def _defined_names(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return names


def links(text: str) -> list[tuple[bool, str, str]]:
    """(is_image, text, target) of every Markdown link outside fenced code blocks."""
    return [(m.group(1) == "!", m.group(2), m.group(3)) for m in _LINK.finditer(_FENCE.sub("", text))]


def check_links(md: Path) -> list[str]:
    """Broken relative links of one page: missing files, and code names a file does not define."""
    problems = []
    for _, label, target in links(md.read_text()):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        path = (md.parent / target.split("#", 1)[0]).resolve()
        if not path.exists():
            problems.append(f"{md.name}: link to {target} (missing file)")
            continue
        code = re.fullmatch(r"`([A-Za-z_][\w.]*)(?:\(\))?`", label.strip())
        if path.suffix == ".py" and code and not code.group(1).endswith(".py"):
            name = code.group(1).split(".")[-1]
            own = path.parent.name if path.stem == "__init__" else path.stem  # the module itself
            if name != own and name not in _defined_names(path):
                problems.append(f"{md.name}: `{code.group(1)}` is not defined in {target}")
    return problems


# --------------------------------------------------------------------------------------------
# build / check


IMAGE_SIDE = 256  # docs/img images are small PNGs, at most this many pixels a side ...
IMAGE_SIDES = {"pond_map.png": max(MAP_SIZE)}  # ... but the map, which places are read off to a unit or two


def image_side(name: str) -> int:
    """The most pixels a side docs/img/``name`` may have."""
    return IMAGE_SIDES.get(name, IMAGE_SIDE)


def build(img_dir: Path) -> dict:
    """Render, write every image into ``img_dir`` and return the generated texts and images."""
    frames = render_frames()
    images = make_images(frames)
    for name, arr in images.items():
        if max(arr.shape[:2]) > image_side(name):
            raise ValueError(f"{name}: {arr.shape[1]}x{arr.shape[0]} is larger than {image_side(name)}")
        write_png(img_dir / name, arr)
    texts = {
        "walkthrough.md": fill_sections(WALKTHROUGH.read_text(), sections(frames)),
        "api.md": api_markdown(),
    }
    return {"frames": frames, "images": images, "texts": texts}


def differences(out: dict, img_dir: Path) -> list[str]:
    """What in docs/ differs from a fresh ``build`` (``img_dir``: where it wrote the images)."""
    diffs = []
    made = {p.name for p in img_dir.glob("*.png")}
    have = {p.name for p in IMG.glob("*.png")} if IMG.is_dir() else set()
    diffs += [f"docs/img/{n} is missing" for n in sorted(made - have)]
    diffs += [f"docs/img/{n} is not made by make_docs (remove it)" for n in sorted(have - made)]
    for n in sorted(made & have):
        a = np.asarray(Image.open(img_dir / n).convert("RGB"))
        b = np.asarray(Image.open(IMG / n).convert("RGB"))
        if a.shape != b.shape or not np.array_equal(a, b):
            diffs.append(f"docs/img/{n} is out of date")
    for name, text in out["texts"].items():
        path = DOCS / name
        if not path.exists() or path.read_text() != text:
            diffs.append(f"docs/{name} is out of date")
    return diffs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with docs/ instead of writing; exit 1 if stale")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            out = build(Path(tmp))
            diffs = differences(out, Path(tmp))
    else:
        out = build(IMG)
        for stale in sorted(set(p.name for p in IMG.glob("*.png")) - set(out["images"])):
            (IMG / stale).unlink()
        for name, text in out["texts"].items():
            atomic_write_bytes(DOCS / name, text.encode())
        diffs = []
    problems = [p for md in sorted(DOCS.glob("*.md")) for p in check_links(md)]
    for line in diffs + problems:
        print(f"make_docs: {line}", file=sys.stderr)
    if diffs:
        print("make_docs: docs/ is out of date: run `python scripts/make_docs.py`", file=sys.stderr)
    verb = "checked" if args.check else "wrote"
    print(f"make_docs: {verb} {len(out['images'])} images and {len(out['texts'])} pages "
          f"in {time.perf_counter() - t0:.1f} s")
    return 1 if diffs or problems else 0


if __name__ == "__main__":
    sys.exit(main())
