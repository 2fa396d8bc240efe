"""The walkthrough's figures (docs/walkthrough.md) that are more than one stage's preview: marked
pixels, the maps projected onto the water, the leaks and changes of an ablation tinted, the
scaled specular term, the paper's Figures 6 and 7 and the vPerturbMod plot. One code for both
places they appear: scripts/make_docs.py writes them into docs/img/, and the walkthrough
notebook (``softpond examples DIR`` copies it: DIR/walkthrough.ipynb) draws them with the same
functions, so its pictures are the page's pixel for pixel (tests/test_notebook.py).

Each figure function returns an (H, W, 3) uint8 picture; the frames it takes are
``softpond.render(time=TIME, size=SIZE, skip=False, ...)`` renders with the setting its
docstring names changed. The plots are drawn with Pillow's built-in bitmap font and lines on a
grid, from curves computed by ``shading.water.fresnel_weight`` and ``detmath``: the same pixels
on every machine.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from . import detmath
from .image import stage_preview, to_unorm8
from .passes import fragments
from .scene import default_scene
from .shading.water import fresnel_weight

SIZE = (256, 256)  # every image at most 256 x 256 (the maps are the output size)
TIME = 0.0  # seconds: the wave maps' scroll offsets are zero
LEAK_MARGIN = 0.05  # world units: "below the water" means y < height - this (float32 slack)
MARK_AT = (0.60, 0.80)  # the marked water pixel x of Figures 2 and 4, as fractions of W, H
MURK = dict(murk=0.6, impurity_color=(0.12, 0.30, 0.22))  # the impurity example (§2.3)
BIG_RIPPLE = (0.6, 0.3)  # ten times the demo's ripple scale (§3)
# Figure 7: (label, power p, bias b, colour)
FRESNEL_CURVES = (
    ("p=1 b=0 (Fig. 6)", 1.0, 0.0, (150, 150, 150)),
    ("p=2 b=0.1 (demo)", 2.0, 0.1, (30, 80, 200)),
    ("p=4 b=0", 4.0, 0.0, (200, 40, 40)),
    ("p=8 b=0", 8.0, 0.0, (230, 140, 0)),
    ("p=2 b=0.3", 2.0, 0.3, (30, 150, 60)),
    ("p=2 b=-0.2", 2.0, -0.2, (140, 50, 170)),
)
WORKED_ANGLES = (0, 45, 90)  # degrees, the paper's examples (§4)
CURVE_COLOR = (30, 80, 200)  # Figure 6 and the vPerturbMod plot
MARK_COLOR = (255, 40, 40)
LEAK_COLOR = (1.0, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# what the ablations change


def two_sided_terrain(scene):
    """``scene`` with the terrain drawn without back-face culling."""
    meshes = [dataclasses.replace(m, cull="none") if m.name == "terrain" else m for m in scene.meshes]
    return dataclasses.replace(scene, meshes=meshes)


def leaked_pixels(frame, scene=None) -> dict[str, np.ndarray]:
    """Per mesh, the reflection-map pixels that show geometry from below the water.

    The reflection pass shades with unmirrored world positions (``passes.fragments``), so a
    pixel whose world y is below the water plane is mirrored geometry that came from under
    the water: exactly what the clip plane is for (paper Figure 3).
    """
    scene = default_scene() if scene is None else scene
    res = frame.passes["reflection"]
    limit = scene.water.height - LEAK_MARGIN
    out = {}
    for mesh in scene.meshes:
        if mesh.material == "water" or mesh.name not in res.clip:
            continue
        frag = fragments(res, mesh)
        out[mesh.name] = frag.pixels[frag.position[:, 1] < limit]
    return out


def marked_pixel(mask: np.ndarray) -> tuple[int, int]:
    """The water pixel nearest to MARK_AT (deterministic, any scene with visible water)."""
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    tx, ty = MARK_AT[0] * w, MARK_AT[1] * h
    k = int(np.argmin((xs - tx) ** 2 + (ys - ty) ** 2))
    return int(xs[k]), int(ys[k])


def tint_leaks(frame, scene=None) -> np.ndarray:
    """The reflection map with the leaked pixels (``leaked_pixels``) blended half with magenta."""
    refl = frame["reflection_map"]
    flat = refl.reshape(-1, 3).copy()
    for pix in leaked_pixels(frame, scene).values():
        flat[pix] = np.float32(0.5) * flat[pix] + np.float32(0.5) * np.asarray(LEAK_COLOR, np.float32)
    return flat.reshape(refl.shape)


def tint_changes(image: np.ndarray, other: np.ndarray) -> np.ndarray:
    """``image`` with every pixel that differs from ``other`` blended half with magenta."""
    changed = np.any(image != other, axis=-1)[..., None]
    half = np.float32(0.5)
    return np.where(changed, half * image + half * np.asarray(LEAK_COLOR, np.float32), image).astype(np.float32)


def over_water(mask: np.ndarray, water: np.ndarray, rest: np.ndarray) -> np.ndarray:
    return np.where(mask[..., None], water, rest).astype(np.float32)


# --------------------------------------------------------------------------------------------
# drawing helpers (Pillow, bitmap font: the same pixels on every machine)


def font():
    # Pillow >= 10.1 returns a FreeType font from load_default(); the bitmap one is stable.
    loader = getattr(ImageFont, "load_default_imagefont", None)
    return loader() if loader is not None else ImageFont.load_default()


def mark(rgb8: np.ndarray, xy: tuple[int, int], label: str) -> np.ndarray:
    img = Image.fromarray(rgb8)
    d = ImageDraw.Draw(img)
    x, y = xy
    d.ellipse((x - 5, y - 5, x + 5, y + 5), outline=MARK_COLOR)
    d.point((x, y), fill=MARK_COLOR)
    d.rectangle((x + 6, y - 17, x + 14, y - 6), fill=(255, 255, 255))
    d.text((x + 8, y - 17), label, fill=MARK_COLOR, font=font())
    return np.asarray(img)


class Plot:
    """A line plot on a grid, data -> pixel mapping exposed for the tests."""

    def __init__(self, size, x_range, y_range, box):
        self.img = Image.new("RGB", size, (255, 255, 255))
        self.draw = ImageDraw.Draw(self.img)
        self.font = font()
        self.x_range, self.y_range, self.box = x_range, y_range, box  # box: (x0, y0, x1, y1) px

    def px(self, x: float) -> int:
        (a, b), (x0, _, x1, _) = self.x_range, self.box
        return int(round(x0 + (x - a) / (b - a) * (x1 - x0)))

    def py(self, y: float) -> int:
        (a, b), (_, y0, _, y1) = self.y_range, self.box
        return int(round(y1 - (y - a) / (b - a) * (y1 - y0)))

    def text(self, xy, s, fill=(0, 0, 0), anchor="l"):
        w = self.font.getbbox(s)[2]
        x, y = xy
        x = x - w // 2 if anchor == "c" else (x - w if anchor == "r" else x)
        self.draw.text((x, y), s, fill=fill, font=self.font)

    def grid(self, xticks, yticks, xfmt, yfmt, title, xlabel, ylabel):
        x0, y0, x1, y1 = self.box
        for t in xticks:
            self.draw.line((self.px(t), y0, self.px(t), y1), fill=(225, 225, 225))
            self.text((self.px(t), y1 + 3), xfmt(t), anchor="c")
        for t in yticks:
            self.draw.line((x0, self.py(t), x1, self.py(t)), fill=(225, 225, 225))
            self.text((x0 - 3, self.py(t) - 5), yfmt(t), anchor="r")
        self.draw.rectangle((x0, y0, x1, y1), outline=(0, 0, 0))
        self.text(((x0 + x1) // 2, 2), title, anchor="c")
        self.text(((x0 + x1) // 2, y1 + 15), xlabel, anchor="c")
        self.text((2, y0 - 13), ylabel)

    def curve(self, xs, ys, color):
        pts = [(self.px(float(x)), self.py(float(y))) for x, y in zip(xs, ys)]
        for dx, dy in ((0, 0), (1, 0), (0, 1)):  # 2 px thick, width-1 lines only
            self.draw.line([(x + dx, y + dy) for x, y in pts], fill=color, width=1)

    def dot(self, x, y, color, label=None, dx=5, dy=-12):
        cx, cy = self.px(x), self.py(y)
        self.draw.rectangle((cx - 2, cy - 2, cx + 2, cy + 2), fill=color)
        if label:
            self.text((cx + dx, cy + dy), label, fill=color)

    def array(self) -> np.ndarray:
        return np.asarray(self.img)


FRESNEL_SIZE = (256, 240)
FRESNEL_BOX = (34, 26, 246, 176)


def fresnel_plot() -> Plot:
    return Plot(FRESNEL_SIZE, (0.0, 90.0), (0.0, 1.0), FRESNEL_BOX)


def fresnel_curve(power: float, bias: float, n: int = 181) -> tuple[np.ndarray, np.ndarray]:
    """(angles in degrees, refraction weight) sampled every 0.5 degree, by softpond."""
    deg = np.linspace(0.0, 90.0, n)
    cos = detmath.cos(deg * (np.pi / 180.0)).astype(np.float32)
    return deg, fresnel_weight(cos, bias, power)


def _fresnel_grid(p: Plot, title: str) -> None:
    p.grid(range(0, 91, 15), (0.0, 0.25, 0.5, 0.75, 1.0), lambda t: f"{t}", lambda t: f"{t:g}",
           title, "angle between n and v (degrees)", "w")


def figure6() -> np.ndarray:
    p = fresnel_plot()
    _fresnel_grid(p, "w = max(n.v, 0)")
    p.curve(*fresnel_curve(1.0, 0.0), CURVE_COLOR)
    for deg, w in worked_examples():
        p.dot(deg, w, MARK_COLOR, f"{w:.3f}", dx=-34 if deg == 90 else 5, dy=-14 if deg == 90 else (2 if deg == 0 else -12))
    return p.array()


def figure7() -> np.ndarray:
    p = fresnel_plot()
    _fresnel_grid(p, "w = saturate(b + max(n.v, 0)^p)")
    for _, power, bias, color in FRESNEL_CURVES:
        p.curve(*fresnel_curve(power, bias), color)
    for k, (label, _, _, color) in enumerate(FRESNEL_CURVES):  # legend: 2 columns under the axes
        x = 6 + (k // 3) * 126
        y = 203 + (k % 3) * 12
        p.draw.line((x, y + 5, x + 14, y + 5), fill=color, width=1)
        p.draw.line((x, y + 6, x + 14, y + 6), fill=color, width=1)
        p.text((x + 18, y), label, fill=color)
    return p.array()


VPERTURB_SIZE = (256, 200)
VPERTURB_BOX = (34, 26, 246, 156)


def v_perturb_mod(v: np.ndarray) -> np.ndarray:
    """The water shader's ``vPerturbMod = 1 - |v|^10`` (water.shade_water, step 5), float32."""
    v = np.asarray(v, dtype=np.float32)
    return np.float32(1.0) - detmath.ipow(np.abs(v), 10)


def figure_vperturbmod() -> np.ndarray:
    p = Plot(VPERTURB_SIZE, (0.0, 1.0), (0.0, 1.0), VPERTURB_BOX)
    p.grid((0.0, 0.25, 0.5, 0.75, 1.0), (0.0, 0.25, 0.5, 0.75, 1.0), lambda t: f"{t:g}",
           lambda t: f"{t:g}", "vPerturbMod = 1 - v^10", "projected v (0 top, 1 bottom)", "")
    v = np.linspace(0.0, 1.0, 201)
    p.curve(v, v_perturb_mod(v), CURVE_COLOR)
    return p.array()


def worked_examples(bias: float = 0.0, power: float = 1.0) -> list[tuple[int, float]]:
    """(angle in degrees, refraction weight) at the paper's 0, 45 and 90 degrees."""
    cos = detmath.cos(np.array(WORKED_ANGLES, np.float64) * (np.pi / 180.0)).astype(np.float32)
    w = fresnel_weight(cos, bias, power)
    return [(a, float(v)) for a, v in zip(WORKED_ANGLES, w)]


# --------------------------------------------------------------------------------------------
# the figures


def marked_refraction_map(frame) -> np.ndarray:
    """§1: the refraction map with texel p (``marked_pixel`` of the frame's water) marked."""
    return mark(stage_preview("refraction_map", frame["refraction_map"]), marked_pixel(frame["water_mask"] > 0), "p")


def figure2(frame, clean) -> np.ndarray:
    """Figure 2: the refraction map projected onto the water (``refract_color`` of ``clean``, a
    render with ``ripple_scale=(0, 0)``), the main pass elsewhere, pixel x marked."""
    mask = frame["water_mask"] > 0
    return mark(to_unorm8(over_water(mask, clean["refract_color"], clean["scene"])), marked_pixel(mask), "x")


def figure4(frame, clean) -> np.ndarray:
    """Figure 4: both maps on the water of ``clean`` (no ripples), blended half and half, pixel x marked."""
    mask = frame["water_mask"] > 0
    half = np.float32(0.5)
    blend = half * clean["refract_color"] + half * clean["reflect_color"]
    return mark(to_unorm8(over_water(mask, blend, clean["scene"])), marked_pixel(mask), "x")


def changes(stage: str, image: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The preview of ``stage``'s ``image`` with every pixel that differs from ``reference``
    tinted magenta (``tint_changes``): what an ablation changed."""
    return stage_preview(stage, tint_changes(image, reference))


def leaks(frame, scene=None) -> np.ndarray:
    """Figure 3b's leaks: the reflection map of a render without its clip plane, each pixel that
    shows geometry from below the water (``leaked_pixels``) tinted magenta; ``scene`` the
    scene rendered when it is not the default (``two_sided_terrain``)."""
    return stage_preview("reflection_map", tint_leaks(frame, scene))


def wave_map(scene=None) -> np.ndarray:
    """§3: the first wave normal map of ``scene`` (the default scene's), its top level as RGB."""
    scene = default_scene() if scene is None else scene
    return to_unorm8(scene.water.wave_map0.levels[0])


def specular_scaled(frame) -> np.ndarray:
    """§3: the specular term scaled by 1 / its largest value in the frame, so the few bright
    highlights show (as it is, the stage is nearly black: most water pixels' term is far below
    1/255)."""
    spec = frame["specular"]
    return stage_preview("specular", spec / max(float(spec.max()), 1e-12))
