#!/usr/bin/env python
"""The study of docs/physics.md: how far the Pond Water technique is from the physics.

Renders the technique and its physical reference (``softpond.physical.render_physical``) and
writes the figures (docs/img/physics/*.png) and the generated section of docs/physics.md (the
tables between the GENERATED markers). ``--check`` builds everything in a temporary folder and
exits 1, naming what differs, when the committed figures or tables are stale (tests/test_physics_docs.py).

    python scripts/make_physics_docs.py [--check]

Errors: FLIP mean (``flip-evaluator``, LDR) of the final image over the whole frame and over the
water pixels alone (the rest of the frame is the same in both, so the whole-frame mean shrinks with
the water's share of the view), and the mean absolute error of the final colour over the water
pixels (max over channels). Not on a path whose bits reach a golden: any NumPy function may be used here.
"""

from __future__ import annotations

import argparse
import io
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from softpond.image import png_bytes, to_unorm8  # noqa: E402
from softpond.physical import fresnel, render_physical  # noqa: E402
from softpond.scene import default_scene  # noqa: E402
from softpond.scene.terrain import height_at  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "physics.md"
IMG = ROOT / "docs" / "img" / "physics"
BEGIN, END = "<!-- BEGIN GENERATED (scripts/make_physics_docs.py) -->", "<!-- END GENERATED -->"
SIZE = (192, 144)
TIME = 1.25
GOOD = 0.05  # FLIP mean below this: good enough
DEFAULT_RIPPLE = np.array([0.06, 0.03])
AMPLITUDES = (0.0, 0.5, 1.0, 2.0)
ELEVATIONS = (5.0, 15.0, 30.0, 60.0, 85.0)  # camera elevation above the water, degrees
TARGET = np.array([8.0, 2.0, 10.0])
DISTANCE = 70.0


def flip_map(ref: np.ndarray, img: np.ndarray) -> tuple[np.ndarray, float]:
    """FLIP's per-pixel error (H, W) and its mean over the frame, LDR."""
    import flip_evaluator as flip

    err, mean, _ = flip.evaluate(np.ascontiguousarray(ref, np.float32), np.ascontiguousarray(img, np.float32), "LDR",
                                 applyMagma=False)
    return np.asarray(err, np.float64).reshape(ref.shape[:2]), float(mean)


def flip_mean(ref: np.ndarray, img: np.ndarray) -> float:
    """FLIP mean over the whole frame."""
    return flip_map(ref, img)[1]


def flip_both(f, img, ref) -> tuple[float, float]:
    """(whole-frame FLIP mean, FLIP mean over ``f``'s water pixels) of ``img`` against ``ref``."""
    err, mean = flip_map(ref, img)
    m = f["water_mask"] > 0
    return mean, float(err[m].mean()) if m.any() else 0.0


def flat_weight_gap(f, scene, eye) -> tuple[float, float]:
    """(max, mean) over the water of |the technique's Fresnel weight - the same weight of the
    flat normal|: what the wave normal still does to the weight with the ripple offset at 0."""
    from softpond.shading.water import fresnel_weight

    pts, pix = f.rays["points"], f.rays["pixels"]
    to_eye = np.asarray(eye, np.float64) - pts
    cos = (to_eye[:, 1] / np.linalg.norm(to_eye, axis=1)).astype(np.float32)
    flat = fresnel_weight(cos, scene.water.refract_bias, scene.water.refract_power)
    gap = np.abs(f.technique["fresnel"].reshape(-1)[pix] - flat)
    return float(gap.max()), float(gap.mean())


def _water_mae(f, img) -> float:
    m = f["water_mask"] > 0
    if not m.any():
        return 0.0
    return float(np.abs(img - f.technique.final).max(axis=2)[m].mean())


def heat(err: np.ndarray, top: float = 0.5) -> np.ndarray:
    """(H, W) errors as an RGB image: black 0, red, yellow, white at ``top`` and above."""
    t = np.clip(err / top, 0.0, 1.0)[..., None]
    return np.clip(np.concatenate([3 * t, 3 * t - 1, 3 * t - 2], axis=-1), 0.0, 1.0)


def _side_by_side(*imgs) -> np.ndarray:
    gap = np.ones((imgs[0].shape[0], 4, 3), np.float32)
    parts = []
    for k, im in enumerate(imgs):
        parts += ([gap] if k else []) + [np.asarray(im, np.float32)]
    return np.concatenate(parts, axis=1)


def camera_at(elev_deg: float) -> dict:
    e = math.radians(elev_deg)
    az = np.array([-54.0, -62.0]) / math.hypot(54.0, 62.0)  # the default view's azimuth
    eye = TARGET + DISTANCE * np.array([math.cos(e) * az[0], math.sin(e), math.cos(e) * az[1]])
    return {"eye": tuple(float(x) for x in eye), "target": tuple(float(x) for x in TARGET)}


def fit_fresnel(ior: float = 1.333):
    """The (refract_bias, refract_power) whose saturate(b + cos^p) is closest (least squares,
    uniform in the angle 0..90 degrees) to the exact refraction weight 1 - R."""
    theta = np.radians(np.linspace(0.0, 89.5, 180))
    c = np.cos(theta)
    target = 1.0 - fresnel(c, 1.0, ior)
    best = None
    for p in np.arange(0.02, 12.0001, 0.01):
        cp = c ** p
        b = float(np.mean(target - cp))
        for _ in range(3):  # refine b under the saturation
            model = np.clip(b + cp, 0.0, 1.0)
            inside = (b + cp > 0.0) & (b + cp < 1.0)
            if inside.any():
                b = float(np.mean((target - cp)[inside]))
        res = np.clip(b + cp, 0.0, 1.0) - target
        rms = float(np.sqrt(np.mean(res * res)))
        if best is None or rms < best[2]:
            best = (b, float(p), rms, float(np.abs(res).max()))
    default = np.clip(0.1 + c ** 2.0, 0.0, 1.0) - target
    return best, (float(np.sqrt(np.mean(default * default))), float(np.abs(default).max())), (theta, target, c)


def _fresnel_plot(fit, curves) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    theta, target, c = curves
    fig, ax = plt.subplots(figsize=(5.6, 3.2), dpi=80)
    deg = np.degrees(theta)
    ax.plot(deg, target, label="exact 1 - R (water, n = 1.333)", color="k")
    ax.plot(deg, np.clip(0.1 + c ** 2, 0, 1), label="technique default: 0.1 + cos^2", color="tab:red")
    ax.plot(deg, np.clip(fit[0] + c ** fit[1], 0, 1), "--", label=f"fit: {fit[0]:.3f} + cos^{fit[1]:.2f}",
            color="tab:blue")
    ax.set_xlabel("angle of incidence (degrees)")
    ax.set_ylabel("refraction weight")
    ax.set_ylim(0, 1.12)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    from PIL import Image

    with Image.open(io.BytesIO(buf.getvalue())) as im:  # re-encoded: the pixels only, no metadata
        return png_bytes(np.ascontiguousarray(np.asarray(im.convert("RGB"))))


def build(out_dir: Path) -> dict:
    """Render the study; write the figures into ``out_dir``; return the generated markdown."""
    out_dir.mkdir(parents=True, exist_ok=True)
    scene = default_scene()
    md = []
    images = {}

    fit, dflt, curves = fit_fresnel()
    fitted = {"refract_bias": fit[0], "refract_power": fit[1]}

    # 1. the default view, whole and split by component
    full = render_physical(scene, TIME, size=SIZE)
    tech = full.technique.final
    images["default.png"] = _side_by_side(tech, full.final, heat(full["error_final"]))
    images["components.png"] = _side_by_side(heat(full["error_reflect"]), heat(full["error_refract"]),
                                             heat(full["error_fresnel"]))
    md += ["### The error split by approximation", "",
           f"The default view at {SIZE[0]}x{SIZE[1]}, t = {TIME}: the technique against the physical frame with "
           "all three approximations replaced, and with each one replaced alone (the others as the "
           "technique has them). FLIP of the whole frame and of the water pixels alone "
           f"({float((full['water_mask'] > 0).mean()):.0%} of this frame); mean |error| of the final colour on the water.", "",
           "| physical components | FLIP mean | FLIP, water | water mean abs error |", "| --- | --- | --- | --- |"]
    split = {}
    for comps in (("reflect",), ("refract",), ("fresnel",), ("reflect", "refract", "fresnel")):
        f = full if len(comps) == 3 else render_physical(scene, TIME, size=SIZE, components=comps)
        split[comps] = (*flip_both(f, f.final, tech), _water_mae(f, f.final))
        md.append(f"| {' + '.join(comps)} | " + " | ".join(f"{x:.4f}" for x in split[comps]) + " |")
    md.append("")

    # 2. growth with the ripple amplitude
    rows, gap = [], None
    for a in AMPLITUDES:
        kw = dict(size=SIZE, ripple_scale=tuple(float(x) for x in a * DEFAULT_RIPPLE), normal_scale=a)
        f = render_physical(scene, TIME, **kw)
        parts = [flip_mean(render_physical(scene, TIME, components=(c,), **kw).final, f.technique.final)
                 for c in ("reflect", "refract", "fresnel")]
        rows.append(f"| {a:g} | " + " | ".join(f"{x:.4f}" for x in flip_both(f, f.final, f.technique.final))
                    + f" | {_water_mae(f, f.final):.4f} | " + " | ".join(f"{x:.4f}" for x in parts) + " |")
        if a == 0.0:
            gap = flat_weight_gap(f, scene, scene.camera.eye)
    md += ["### With the ripple amplitude", "",
           "Amplitude a: the technique's ripple_scale = a (0.06, 0.03) and the physical normal's tilt "
           "scaled by a (``normal_scale``). At a = 0 the physical frame is a flat mirror and the technique's "
           "lookups are not offset, but the technique's Fresnel weight still uses the rippled wave normal: on "
           f"the water it is up to {gap[0]:.2f} (mean {gap[1]:.3f}) off the weight of the flat normal, so a = 0 "
           "is not a flat surface for the technique. The component columns are whole-frame FLIP.", "",
           "| a | FLIP mean | FLIP, water | water mean abs error | reflect only | refract only | Fresnel only |",
           "| --- | --- | --- | --- | --- | --- | --- |", *rows]
    md.append("")

    # 3. water depth, per pixel of the default view
    pts = full.rays["points"]
    pix = full.rays["pixels"]
    ground = height_at(scene.terrain_height, scene.terrain_extent, pts[:, 0].astype(np.float32),
                       pts[:, 2].astype(np.float32))
    depth = scene.water.height - np.asarray(ground, np.float64)
    err_r = full["error_refract"].reshape(-1)[pix]
    err_f = full["error_final"].reshape(-1)[pix]  # supersample 1: the final image is the main pass's size
    md += ["### With the water depth", "",
           "The default view's water pixels binned by the depth of the water under them: the refracted "
           "colour's error (the offset lookup against Snell's ray) and the final colour's.", "",
           "| depth | pixels | refracted colour mean abs error | final mean abs error |", "| --- | --- | --- | --- |"]
    for lo, hi in ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, 1e9)):
        sel = (depth >= lo) & (depth < hi)
        if sel.any():
            label = f"{lo:g}-{hi:g}" if hi < 1e8 else f"> {lo:g}"
            md.append(f"| {label} | {int(sel.sum())} | {err_r[sel].mean():.4f} | {err_f[sel].mean():.4f} |")
    md.append("")

    # 4. viewing angle
    md += ["### With the viewing angle", "",
           f"The camera {DISTANCE:g} units from the point {tuple(TARGET.tolist())}, on the default view's azimuth, "
           "at elevations above the water; the water's share of the frame and the mean exact Fresnel reflectance R "
           "of the water pixels beside it. Whole-frame FLIP counts the pixels that are not water, the same in both "
           "frames, as no error: at grazing views, where little of the frame is water, it flatters the technique; "
           "FLIP over the water alone does not. The component columns are whole-frame FLIP.", "",
           "The last columns: the technique with the fitted Fresnel weight (below) against the same physical "
           f"frame, at the default ripple (a = 1) and with the ripple doubled (a = 2, as above), and whether the "
           f"technique is good enough (FLIP on the water below {GOOD}) with the default or the fitted weight at a = 1.", "",
           "| elevation | water share | mean R | FLIP mean | FLIP, water | reflect only | refract only | Fresnel only "
           "| FLIP, fitted weight | FLIP water, fitted | FLIP water, fitted, a = 2 | good enough |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    view_imgs, good_at = [], {1: [], 2: []}
    rip2 = dict(ripple_scale=tuple(float(x) for x in 2.0 * DEFAULT_RIPPLE))
    for elev in ELEVATIONS:
        cam = camera_at(elev)
        f = render_physical(scene, TIME, size=SIZE, **cam)
        fl, fw = flip_both(f, f.final, f.technique.final)
        parts = [flip_mean(render_physical(scene, TIME, size=SIZE, components=(c,), **cam).final, f.technique.final)
                 for c in ("reflect", "refract", "fresnel")]
        r = f.rays["reflectance"]
        ff, ffw = flip_both(f, f.final, render_physical(scene, TIME, size=SIZE, **cam, **fitted).technique.final)
        f2 = render_physical(scene, TIME, size=SIZE, normal_scale=2.0, **rip2, **cam)
        _, ffw2 = flip_both(f2, f2.final, render_physical(scene, TIME, size=SIZE, **rip2, **cam, **fitted).technique.final)
        good = "default" if fw < GOOD else ("fitted" if ffw < GOOD else "no")
        for a, v in ((1, ffw), (2, ffw2)):
            if v < GOOD:
                good_at[a].append(elev)
        md.append(f"| {elev:g}° | {float((f['water_mask'] > 0).mean()):.0%} | {float(r.mean()) if r.size else 0.0:.3f} | "
                  + " | ".join(f"{x:.4f}" for x in (fl, fw, *parts, ff, ffw, ffw2)) + f" | {good} |")
        if elev in (5.0, 60.0):
            view_imgs.append(_side_by_side(f.technique.final, f.final, heat(f["error_final"])))
    images["elevation_5.png"], images["elevation_60.png"] = view_imgs
    said = lambda els: ", ".join(f"{e:g}°" for e in els) if els else "none of these elevations"  # noqa: E731
    md += ["", f"With the fitted weight the technique's FLIP on the water is below {GOOD} at {said(good_at[1])} with "
           f"the default ripple (a = 1), and at {said(good_at[2])} with the ripple doubled (a = 2).", ""]

    # 5. the Fresnel fit
    md += ["### The Fresnel fit", "",
           "The refract_bias b and refract_power p whose saturate(b + cos^p) is closest in least squares "
           "(uniform in the angle, 0 to 89.5 degrees) to the exact weight 1 - R for water:", "",
           "| weight | refract_bias | refract_power | RMS residual | max residual |", "| --- | --- | --- | --- | --- |",
           f"| best fit | {fit[0]:.4f} | {fit[1]:.2f} | {fit[2]:.4f} | {fit[3]:.4f} |",
           f"| technique default | 0.1 | 2 | {dflt[0]:.4f} | {dflt[1]:.4f} |", ""]
    tech_fit = render_physical(scene, TIME, size=SIZE, **fitted).technique
    fit_all, fit_water = flip_both(full, full.final, tech_fit.final)
    md += [f"With the fitted weight in the technique (refract_bias {fit[0]:.4f}, refract_power {fit[1]:.2f}), the "
           f"default view's FLIP against the physical frame is {fit_all:.4f}, {fit_water:.4f} on the water "
           f"(default weight: {split[('reflect', 'refract', 'fresnel')][0]:.4f}, "
           f"{split[('reflect', 'refract', 'fresnel')][1]:.4f} on the water).", ""]

    files = {name: png_bytes(to_unorm8(np.clip(img, 0.0, 1.0))) for name, img in images.items()}
    files["fresnel_fit.png"] = _fresnel_plot(fit, curves)
    for name, data in files.items():
        (out_dir / name).write_bytes(data)
    return {"markdown": "\n".join(md).rstrip() + "\n", "files": sorted(files)}


def _splice(page: str, generated: str) -> str:
    a, b = page.index(BEGIN) + len(BEGIN), page.index(END)
    return page[:a] + "\n" + generated + page[b:]


def _pixels(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def stale(out_dir: Path, built: dict) -> list[str]:
    """What of the committed study differs from a fresh build (empty: up to date)."""
    problems = []
    have = sorted(p.name for p in IMG.glob("*.png")) if IMG.is_dir() else []
    if have != built["files"]:
        problems.append(f"docs/img/physics holds {have}, the study makes {built['files']}")
    for name in built["files"]:
        p = IMG / name
        if p.is_file() and not np.array_equal(_pixels(p), _pixels(out_dir / name)):
            problems.append(f"docs/img/physics/{name} is stale")
    page = PAGE.read_text()
    if page != _splice(page, built["markdown"]):
        problems.append("docs/physics.md: the generated tables are stale")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the committed figures or tables are stale")
    args = ap.parse_args(argv)
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            built = build(Path(tmp))
            problems = stale(Path(tmp), built)
        for p in problems:
            print(f"make_physics_docs: {p}: run `python scripts/make_physics_docs.py`", file=sys.stderr)
        return 1 if problems else 0
    built = build(IMG)
    for p in IMG.glob("*.png"):
        if p.name not in built["files"]:
            p.unlink()
    PAGE.write_text(_splice(PAGE.read_text(), built["markdown"]))
    print(f"make_physics_docs: wrote {len(built['files'])} figures to {IMG.relative_to(ROOT)} and the tables of "
          f"{PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
