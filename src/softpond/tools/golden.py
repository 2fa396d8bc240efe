"""Golden images: named cases whose stage arrays must keep their exact bits.

A *case* is a scene + camera + time + settings (``CASES``). Its golden record in
``golden/manifest.json`` holds, per stage of the frame (``Frame.stages``), the shape, dtype and
SHA-256 of the C-contiguous little-endian float32 bytes, plus a low-cost summary (min, max,
exact mean, non-zero count) for diagnosis; the final image is also stored as an 8-bit PNG
(``golden/<case>.png``, to look at) whose decoded RGB pixel bytes are hashed too (not the PNG
file bytes, which depend on zlib), and ``golden/<case>.npz`` holds a 16 x 16 float64
block-mean thumbnail of every stage. The float32 stages themselves are not stored.

``softpond golden check [CASE...]`` renders the cases and compares every hash: exit 0 when all
match; otherwise exit 1 with, per case, which stages differ and by how much, and a diff image.
What "by how much" can say is limited by what is stored (docs/reproducibility.md):

- the final image: exact at 8 bits, from the stored PNG (pixels that differ, max |delta| in
  1/255 units), and a full-resolution diff image;
- every stage, the final one included: the hash says *whether* its float32 bits changed; the
  stored thumbnail gives the largest change of a block mean and how many of the 16 x 16 blocks
  changed (a lower bound of the largest per-pixel change, and a map of where), the summary the
  change of min, max, mean and of the non-zero count.

``softpond golden update [CASE...]`` re-renders on purpose and prints what changed. It is
atomic as a whole (docs/reproducibility.md, "Outputs"): the new golden folder is built beside
the old one (new files written, the others hard-linked), fsynced, and switched with it in one
step (``outputs.AtomicSet``), so a kill at any instant leaves the old goldens or the new ones,
and the next run removes the leftovers. Cases whose bits did not change keep their files
untouched (same inode and bytes; no churn from a different zlib).

Nothing here is on a path whose bits reach a golden: hashing, summaries and reports may use any
numpy function.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import resources

MANIFEST = "manifest.json"
FORMAT = "softpond-golden/1"
THUMB = 16  # thumbnail blocks per axis
STAGING_PREFIX = ".golden-update-"  # staging folders of softpond before the atomic switch
# The goldens shipped in the package (softpond/data/golden, ``softpond.resources``), so that
# ``softpond golden check`` means the same from any directory, installed or in a checkout.
# ``golden update`` rewrites them in place only in a source checkout (``_refuse_installed``).
DEFAULT_GOLDEN_DIR = str(resources.golden_dir())
DEFAULT_DIFF_DIR = "out/golden-diff"
HASH_DEFINITION = (
    "stage: sha256 of the C-contiguous little-endian bytes of the array (float32), shape and "
    "dtype recorded beside it; png: sha256 of the decoded 8-bit RGB pixels, shape (H, W, 3), "
    "C order; thumbnails: 16 x 16 block means (float64) in <case>.npz, for diagnosis only"
)

# The camera of the Figure 3 cases: close to the tallest column, whose submerged part, mirrored,
# would land in front of the reflection without the clip plane.
FIG3_CAMERA = {"eye": [-20.0, 9.0, -24.0], "target": [8.0, 6.0, 12.0]}
# The clip-method cases: low over the shallow water near the far-shore column.
SHORE_CAMERA = {"eye": [6.0, 5.0, -4.0], "target": [31.0, 5.0, 29.0]}
SMALL = [160, 120]


@dataclass(frozen=True)
class Case:
    """A golden case: ``softpond.render(default_scene(), time, **settings)``.

    ``settings`` are ``render`` overrides (fields of the scene's render/water/camera/light
    settings) as JSON values (lists for tuples). ``bias_map`` names a procedural map of
    ``PROCEDURAL_MAPS`` instead of a Texture, so that every setting can be written down.
    ``scene``: a scene file (a path relative to the package's data folder) to start from instead of the
    default scene.
    """

    name: str
    description: str
    time: float
    settings: dict = field(default_factory=dict)
    scene: str | None = None


def _c(name, description, time=1.25, **settings) -> Case:
    settings.setdefault("size", SMALL)
    return Case(name, description, float(time), settings)


CASES: tuple[Case, ...] = (
    _c("default", "the default view and settings (the demo's pond, paper Figure 1)", 0.0, size=[256, 256]),
    _c("fig5_clean", "paper Figure 5 top: texture coordinates not perturbed (ripple_scale 0)", 2.0,
       ripple_scale=[0.0, 0.0]),
    _c("fig5_perturbed", "paper Figure 5 bottom: the default ripple perturbation", 2.0),
    _c("fig3_clipped", "paper Figure 3c: reflection with the water clip plane (user plane)",
       **FIG3_CAMERA),
    _c("fig3_unclipped", "paper Figure 3b: reflection without the clip plane (submerged parts "
       "mirrored above the water)", clip_reflection=False, **FIG3_CAMERA),
    _c("fresnel_bias_plus1", "Fresnel extreme refract_bias = 1: refraction only (paper §4)",
       refract_bias=1.0),
    _c("fresnel_bias_minus1", "Fresnel extreme refract_bias = -1: reflection only (paper §4)",
       refract_bias=-1.0),
    _c("murk", "impurities: murk 0.45 towards a green-brown impurity colour (paper §2.3)",
       murk=0.45, impurity_color=[0.18, 0.22, 0.1]),
    _c("bias_map", "per-pixel bias map stretched over the water, more refractive near the "
       "shore (paper §4 note)", bias_map="radial-64", bias_map_scale=0.6, refract_bias=-0.25),
    _c("depth_falloff", "refraction weight falling off with water depth", depth_falloff=0.35),
    _c("distance_falloff", "refraction weight falling off with viewing distance",
       distance_falloff=0.03),
    _c("luna_demo", "profile luna-demo: the original demo's final colour, its ambient term never added",
       profile="luna-demo"),
    _c("clip_user_plane", "clip method user-plane (the paper's clip plane) near the shore",
       clip_method="user-plane", **SHORE_CAMERA),
    _c("clip_oblique", "clip method oblique (Lengyel's oblique near plane) near the shore",
       clip_method="oblique", **SHORE_CAMERA),
    _c("camera_grazing", "grazing view: eye 2 units above the water, looking across the pond",
       eye=[-58.0, 4.0, -50.0], target=[20.0, 2.5, 20.0]),
    _c("camera_top_down", "top-down view of the pond (up = +z)", eye=[4.0, 70.0, 6.0],
       target=[4.0, 0.0, 6.0], up=[0.0, 0.0, 1.0]),
    _c("camera_just_above", "eye 0.05 above the water plane: the near plane cuts the water, "
       "the water is a thin band at the horizon", eye=[-20.0, 2.05, -20.0], target=[10.0, 3.0, 10.0]),
    _c("camera_low", "eye 0.5 above the water plane, looking slightly down",
       eye=[-20.0, 2.5, -20.0], target=[10.0, 1.0, 10.0]),
    _c("camera_underwater", "eye below the water plane: the water's back face is culled, maps "
       "and water shader skipped", eye=[-10.0, 0.5, -10.0], target=[10.0, 2.5, 10.0]),
    _c("water_offscreen", "water outside the view (looking up at the sky): maps and water "
       "shader skipped", eye=[-46.0, 21.0, -52.0], target=[-46.0, 60.0, 40.0]),
    _c("low_res_maps", "refraction/reflection maps at half the output size (80 x 60)",
       map_size=[80, 60]),
    _c("stress_square_maps", "square 64 x 64 maps under a 160 x 120 output (anisotropic "
       "projection of the maps)", map_size=[64, 64]),
    _c("stress_odd_size", "odd sizes: 97 x 61 output, 45 x 31 maps", size=[97, 61], map_size=[45, 31]),
    _c("stress_large_time", "t = 86400.25 s (a day): wave offsets computed as frac(v t)", 86400.25),
    _c("stress_trilinear_maps", "trilinear filtering of the reflection/refraction maps "
       "(per-frame mip chains)", map_filter="trilinear"),
    _c("stress_gl_depth", "GL depth convention (-w <= z <= w)", depth="gl"),
    _c("stress_clip_offset", "clip plane lowered by 0.2 (the related demo's fix against "
       "perturbation artefacts)", clip_offset=-0.2, **FIG3_CAMERA),
    _c("wave_nearest", "wave_filter nearest: the wave maps point-sampled at level 0, no LOD "
       "(the spec, Samplers)", 2.0, wave_filter="nearest"),
    _c("supersample_2", "supersample 2: the main pass and the water stages at 320 x 240, the maps at "
       "160 x 120, final box-filtered to 160 x 120", 2.0, supersample=2),
    # the sampler and format paths no other case takes (issue 37): a port's code there is judged
    _c("wave_mirror", "wave_address mirror: the wave maps mirrored at every other repeat (D3D MIRROR, GL "
       "MIRRORED_REPEAT)", 2.0, wave_address="mirror"),
    _c("wave_border", "wave_address border, border colour (0.5, 0.5, 1, 1) (a flat normal): the wave maps "
       "within their one repeat (tex_scale 1.5), flat water beyond", 2.0, wave_address="border",
       wave_border_color=[0.5, 0.5, 1.0, 1.0], tex_scale=1.5),
    _c("wave_address_pair", "wave_address [border, mirror]: beyond their repeat along u the wave maps' border "
       "colour (transparent black, the default), along v the maps mirrored (tex_scale 2.5)", 2.0,
       wave_address=["border", "mirror"], tex_scale=2.5),
    _c("lod_bias", "lod_bias 1.25: every trilinear lookup (terrain, columns, wave maps) 1.25 levels coarser",
       lod_bias=1.25),
    _c("float32_maps", "map_format float32: the reflection and refraction maps kept in float32, not 8 bits",
       map_format="float32"),
    _c("precision_float64", "precision float64: the water shader's arithmetic in float64 (its accuracy "
       "reference; the materials stay float32)", precision="float64"),
)

# -- physical reference cases (softpond.physical, docs/physics.md) ------------------------------
# Rendered by ``render_physical`` (render_case below), which keeps every stage of the technique
# and adds the physical_* and error_* stages; their settings are ordinary render overrides.
PHYSICAL_CASES: tuple[Case, ...] = (
    _c("physical_default", "physical reference: the default view, reflected and Snell-refracted rays traced, "
       "exact Fresnel (ior 1.333)", 0.0),
    _c("physical_grazing", "physical reference at a grazing view (eye 2 above the water): Fresnel "
       "reflectance near 1", 0.5, eye=[-58.0, 4.0, -50.0], target=[20.0, 2.5, 20.0]),
    _c("physical_underwater", "physical reference from under the water: the surface drawn two-sided, "
       "total internal reflection beyond 48.6 degrees", 2.0, eye=[-10.0, 0.5, -10.0], target=[10.0, 2.5, 10.0]),
)
PHYSICAL_CASE_NAMES = frozenset(c.name for c in PHYSICAL_CASES)

# -- the example scenes (examples/, scripts/make_examples.py): meshes from glTF and OBJ files --------
EXAMPLE_CASES: tuple[Case, ...] = (
    Case("example_gltf", "examples/gltf_scene: a cove, a boat and a pier from a glTF binary, no terrain "
         "(textured material, node transforms)", 1.25, {"size": SMALL}, "examples/gltf_scene/scene.toml"),
    Case("example_obj", "examples/obj_scene: the default pond with a lighthouse from an OBJ file, textured "
         "and in stone", 1.25, {"size": SMALL}, "examples/obj_scene/scene.toml"),
)
# -- textures of no power-of-two size (issue 37): a port's odd mip chains and wrapped addressing ----
ODD_TEXTURE_CASES: tuple[Case, ...] = (
    Case("odd_textures", "the default pond with its sand 37 x 23 and the columns' stone 23 x 37 texels "
         "(scenes/odd_textures): mip chains of odd sizes, wrapped", 1.25, {"size": SMALL},
         "scenes/odd_textures/scene.toml"),
)
CASES = CASES + PHYSICAL_CASES + EXAMPLE_CASES + ODD_TEXTURE_CASES


def _radial_bias_map(n: int = 64) -> np.ndarray:
    """(n, n, 1) float32: squared distance from the centre, saturated (0 in the middle of the
    water, 1 at its edges); only +, -, * in float64, rounded once."""
    c = (np.arange(n, dtype=np.float64) + 0.5) * (2.0 / n) - 1.0
    r2 = c[None, :] * c[None, :] + c[:, None] * c[:, None]
    return np.minimum(r2, 1.0).astype(np.float32)[..., None]


PROCEDURAL_MAPS = {"radial-64": lambda: _radial_bias_map(64)}


def case_names(cases=CASES) -> list[str]:
    return [c.name for c in cases]


def select(names, cases=CASES) -> list[Case]:
    """The cases named (all when ``names`` is empty), in the order given; ValueError if unknown."""
    by_name = {c.name: c for c in cases}
    if not names:
        return list(cases)
    out = []
    for n in names:
        if n not in by_name:
            raise ValueError(f"unknown golden case {n!r} (known: {', '.join(by_name)})")
        if by_name[n] not in out:
            out.append(by_name[n])
    return out


def _overrides(settings: dict) -> dict:
    from ..texture import Texture

    out = {}
    for key, value in settings.items():
        if key == "bias_map":
            if value not in PROCEDURAL_MAPS:
                raise ValueError(f"bias_map: unknown procedural map {value!r}")
            value = Texture(PROCEDURAL_MAPS[value](), mipmaps=True, name=f"bias_map:{value}")
        elif isinstance(value, list):
            value = tuple(value)
        out[key] = value
    return out


def _scene_for(case: Case):
    """The scene a case starts from (tests replace this to change a constant)."""
    from ..scene import default_scene, load_scene

    return default_scene() if case.scene is None else load_scene(resources.data_dir() / case.scene)


def case_scene(case: Case):
    """The case's scene with its settings applied, and its time: ``(scene, time)`` (render()'s
    preamble, ``pipeline.frame_scene``: the camera placed on its path, then the settings)."""
    from ..pipeline import frame_scene

    return frame_scene(_scene_for(case), case.time, stages=True, **_overrides(case.settings))


def render_case(case: Case):
    from ..pipeline import render

    scene, t = case_scene(case)
    if case.name in PHYSICAL_CASE_NAMES:
        from ..physical import render_physical

        return render_physical(scene, time=t)
    return render(scene, time=t)


# -- hashing and summaries ----------------------------------------------------------------------

def stage_hash(arr: np.ndarray) -> str:
    """SHA-256 of the array's C-contiguous little-endian bytes (same for any memory layout)."""
    a = np.asarray(arr)
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    return hashlib.sha256(a.tobytes()).hexdigest()


def pixel_hash(rgb8: np.ndarray) -> str:
    """SHA-256 of decoded 8-bit pixels (H, W, 3), C order."""
    a = np.ascontiguousarray(rgb8, dtype=np.uint8)
    return hashlib.sha256(a.tobytes()).hexdigest()


def summarize(arr: np.ndarray) -> dict:
    """min/max of the finite values, their exact mean (math.fsum), non-zero and NaN counts."""
    a = np.asarray(arr, dtype=np.float64).ravel()
    finite = a[np.isfinite(a)]
    return {
        "min": float(finite.min()) if finite.size else None,
        "max": float(finite.max()) if finite.size else None,
        "mean": math.fsum(finite.tolist()) / finite.size if finite.size else None,
        "nonzero": int(np.count_nonzero(a)),
        "nan": int(np.count_nonzero(np.isnan(a))),
    }


def thumbnail(arr: np.ndarray, n: int = THUMB) -> np.ndarray:
    """Block means (float64) over an n x n grid of blocks (fewer where the stage is smaller);
    block edges at ``i * H // n``."""
    a = np.asarray(arr, dtype=np.float64)
    h, w = a.shape[:2]
    ey = [i * h // min(n, h) for i in range(min(n, h))]
    ex = [i * w // min(n, w) for i in range(min(n, w))]
    s = np.add.reduceat(np.add.reduceat(a, ey, axis=0), ex, axis=1)
    cnt = np.outer(np.diff(ey + [h]), np.diff(ex + [w])).astype(np.float64)
    return s / (cnt if a.ndim == 2 else cnt.reshape(cnt.shape + (1,) * (a.ndim - 2)))


def _jsonable(x):
    return json.loads(json.dumps(x))


def _png_name(name: str) -> str:
    return f"{name}.png"


def _npz_name(name: str) -> str:
    return f"{name}.npz"


@dataclass
class Rendered:
    """A case rendered and hashed: its manifest entry, the 8-bit image, the thumbnails."""

    case: Case
    frame: object
    entry: dict
    rgb8: np.ndarray
    seconds: float
    thumbs: dict = field(default_factory=dict)


def render_and_hash(case: Case, with_summaries: bool = True) -> Rendered:
    from ..image import to_unorm8

    t0 = time.perf_counter()
    frame = render_case(case)
    seconds = time.perf_counter() - t0
    rgb8 = to_unorm8(frame.final)
    stages = {}
    for name, arr in frame.stages.items():
        rec = {"shape": list(arr.shape), "dtype": str(arr.dtype), "sha256": stage_hash(arr)}
        if with_summaries:
            rec.update(summarize(arr))
        stages[name] = rec
    entry = {
        "description": case.description,
        "time": case.time,
        "settings": _jsonable(case.settings),
        **({"scene": case.scene} if case.scene is not None else {}),
        "size": list(frame.stats["size"]),
        "map_size": list(frame.stats["map_size"]),
        "png": _png_name(case.name),
        "png_sha256": pixel_hash(rgb8),
        "png_shape": list(rgb8.shape),
        "thumbnails": _npz_name(case.name),
        "water_pixels": int(frame.stats["water_pixels"]),
        "skipped": list(frame.stats["skipped"]),
        "stages": stages,
    }
    thumbs = {k: thumbnail(v) for k, v in frame.stages.items()} if with_summaries else {}
    return Rendered(case, frame, entry, rgb8, seconds, thumbs)


# -- the golden folder --------------------------------------------------------------------------

def load_manifest(golden_dir, required: bool = True) -> dict:
    path = Path(golden_dir) / MANIFEST
    if not path.exists():
        if required:
            raise ValueError(f"{path}: not found (pass --golden-dir, or create the goldens there with "
                             f"`softpond golden update --golden-dir {golden_dir}`)")
        return {"format": FORMAT, "cases": {}}
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot be read as JSON ({e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("cases"), dict):
        raise ValueError(f"{path}: not a {FORMAT} manifest")
    return data


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        if im.mode != "RGB":
            raise ValueError(f"{path}: expected an 8-bit RGB PNG, got mode {im.mode}")
        return np.asarray(im).copy()


def _read_thumbs(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return {}


# -- comparison and report ----------------------------------------------------------------------

def _fmt(x) -> str:
    return "-" if x is None else f"{x:.9g}"


def _delta(a, b) -> str:
    if a is None or b is None:
        return f"{_fmt(a)} -> {_fmt(b)}"
    d = b - a
    return "0" if d == 0 else f"{d:+.3g}"


def _block_diff(old: np.ndarray | None, new: np.ndarray) -> tuple[float, int, int, np.ndarray | None]:
    """max |delta| of block means, blocks that changed, total blocks, per-block |delta| map."""
    if old is None or old.shape != new.shape:
        return math.nan, -1, int(np.prod(new.shape[:2])), None
    same = (old == new) | (np.isnan(old) & np.isnan(new))
    d = np.where(same, 0.0, np.abs(np.nan_to_num(new - old, nan=np.inf)))
    per_block = d.max(axis=tuple(range(2, d.ndim))) if d.ndim > 2 else d
    return float(d.max()), int(np.count_nonzero(per_block)), int(per_block.size), per_block


def compare(rendered: Rendered, entry: dict) -> dict:
    """What differs between a fresh render and its manifest entry (empty 'stages' and no
    'problems' when everything matches)."""
    problems: list[str] = []
    if entry.get("settings") != rendered.entry["settings"] or entry.get("time") != rendered.entry["time"]:
        problems.append(
            "the case definition changed since the golden was made (manifest: "
            f"time {entry.get('time')!r}, settings {json.dumps(entry.get('settings'))}; now: time "
            f"{rendered.entry['time']!r}, settings {json.dumps(rendered.entry['settings'])})"
        )
    old_stages = entry.get("stages", {})
    new_stages = rendered.entry["stages"]
    differ = []
    for name in list(old_stages) + [n for n in new_stages if n not in old_stages]:
        o, n = old_stages.get(name), new_stages.get(name)
        if o is None:
            differ.append((name, "new stage (not in the golden)"))
        elif n is None:
            differ.append((name, "stage missing from the render"))
        elif o["shape"] != n["shape"] or o["dtype"] != n["dtype"]:
            differ.append((name, f"shape/dtype {tuple(n['shape'])} {n['dtype']} != golden "
                                 f"{tuple(o['shape'])} {o['dtype']}"))
        elif o["sha256"] != n["sha256"]:
            differ.append((name, None))
    png_differs = entry.get("png_sha256") != rendered.entry["png_sha256"]
    return {"problems": problems, "stages": differ, "png_differs": png_differs}


def _report_case(rendered: Rendered, entry: dict, result: dict, golden_dir: Path, diff_dir: Path | None,
                 out) -> None:
    from ..image import stage_preview, to_unorm8, write_npy, write_png

    name = rendered.case.name
    frame = rendered.frame
    for p in result["problems"]:
        print(f"  {p}", file=out)
    golden_png_path = golden_dir / entry.get("png", _png_name(name))
    golden_rgb = None
    try:
        golden_rgb = _read_png(golden_png_path)
        if pixel_hash(golden_rgb) != entry.get("png_sha256"):
            print(f"  {golden_png_path}: its pixels do not match the manifest's png_sha256 (edited by "
                  "hand, or left from another update): the 8-bit comparison below uses it anyway", file=out)
    except (OSError, ValueError) as e:
        print(f"  {golden_png_path}: cannot be read ({str(e).splitlines()[0]})", file=out)
    thumbs = _read_thumbs(golden_dir / entry.get("thumbnails", _npz_name(name)))
    old_stages = entry.get("stages", {})
    n_total = len(set(old_stages) | set(rendered.entry["stages"]))
    if result["stages"]:
        print(f"  stages that differ ({len(result['stages'])} of {n_total}):", file=out)
    heat = {}
    for stage, why in result["stages"]:
        if why is not None:
            print(f"    {stage}: {why}", file=out)
            continue
        arr = frame.stages[stage]
        new_sum = summarize(arr)
        old = old_stages[stage]
        new_thumb = thumbnail(arr)
        bmax, bcount, btotal, per_block = _block_diff(thumbs.get(stage), new_thumb)
        print(f"    {stage} {tuple(arr.shape)}: float32 bits differ", file=out)
        if bcount >= 0:
            print(f"      block means: max |d| {bmax:.3g} (a lower bound of the per-pixel max), "
                  f"in {bcount} of {btotal} blocks", file=out)
        else:
            print("      block means: no stored thumbnail to compare with", file=out)
        if "min" in old:
            print(f"      summary: d min {_delta(old['min'], new_sum['min'])}, d max {_delta(old['max'], new_sum['max'])}, "
                  f"d mean {_delta(old['mean'], new_sum['mean'])}, nonzero {old['nonzero']} -> {new_sum['nonzero']}",
                  file=out)
        if per_block is not None and per_block.max() > 0:
            heat[stage] = per_block
    if golden_rgb is not None and golden_rgb.shape == rendered.rgb8.shape:
        d8 = np.abs(golden_rgb.astype(np.int16) - rendered.rgb8.astype(np.int16))
        npx = int(np.count_nonzero(d8.max(axis=-1)))
        print(f"  final image at 8 bits (vs {golden_png_path.name}): {npx} of {d8.shape[0] * d8.shape[1]} "
              f"pixels differ, max |d| {int(d8.max())}/255", file=out)
    elif golden_rgb is not None:
        d8 = None
        print(f"  final image at 8 bits: shape {rendered.rgb8.shape} != golden {golden_rgb.shape}", file=out)
    else:
        d8 = None
    if not result["stages"] and result["png_differs"]:
        print("  the 8-bit image differs although every float32 stage matches: the float -> UNORM8 "
              "conversion (image.to_unorm8) changed, or the manifest was edited", file=out)
    if diff_dir is None:
        return
    # The diff image: golden | current | 8-bit difference, then where each stage changed.
    from ..image import contact_sheet

    tiles = {}
    if golden_rgb is not None:
        tiles["golden"] = golden_rgb
    tiles["current"] = rendered.rgb8
    if d8 is not None:
        m = int(d8.max())
        gain = 255 // m if m else 1
        label = f"8-bit |d| (max {m}) x{gain}" if m else "8-bit |d|: none"
        tiles[label] = np.minimum(d8.max(axis=-1, keepdims=True) * gain, 255).astype(np.uint8).repeat(3, -1)
    for stage, pb in heat.items():
        tiles[f"{stage}: blocks, max {pb.max():.2g}"] = to_unorm8(np.repeat((pb / pb.max())[..., None], 3, axis=-1))
    case_dir = Path(diff_dir) / name
    write_png(Path(diff_dir) / f"{name}.png", contact_sheet(tiles, tile=192))
    write_png(case_dir / "current.png", rendered.rgb8)
    for stage, why in result["stages"]:
        if stage in frame.stages:
            write_npy(case_dir / f"{stage}.npy", frame.stages[stage])
            write_png(case_dir / f"{stage}.png", stage_preview(stage, frame.stages[stage]))
    print(f"  diff image: {Path(diff_dir) / f'{name}.png'} (current stages as .npy in {case_dir}/)", file=out)


def _record(rendered: Rendered, entry: dict, result: dict, ok: bool, golden_dir: Path) -> dict:
    """What the HTML report (``report.golden_html``) shows of one checked case: the golden and
    current 8-bit images and their difference, and per differing stage the stored 16 x 16
    block means beside the current ones and their change."""
    from .report import block_rgb

    rec = {"name": rendered.case.name, "description": entry.get("description", rendered.case.description),
           "ok": ok, "problems": list(result["problems"]), "stages": list(result["stages"]),
           "current": rendered.rgb8, "golden": None, "diff": None, "final8": "", "stage_maps": {}}
    if ok:
        return rec
    try:
        golden_rgb = _read_png(golden_dir / entry.get("png", _png_name(rendered.case.name)))
    except (OSError, ValueError):
        golden_rgb = None
    if golden_rgb is not None and golden_rgb.shape == rendered.rgb8.shape:
        d8 = np.abs(golden_rgb.astype(np.int16) - rendered.rgb8.astype(np.int16)).max(axis=-1)
        m = int(d8.max())
        rec["golden"] = golden_rgb
        rec["diff"] = np.repeat(np.minimum(d8 * (255 // m if m else 1), 255).astype(np.uint8)[..., None], 3, -1)
        rec["final8"] = f"{int(np.count_nonzero(d8))} of {d8.size} pixels differ, max |d| {m}/255"
    thumbs = _read_thumbs(golden_dir / entry.get("thumbnails", _npz_name(rendered.case.name)))
    for stage, why in result["stages"]:
        if why is not None or stage not in rendered.frame.stages or stage not in thumbs:
            continue
        new, old = thumbnail(rendered.frame.stages[stage]), thumbs[stage]
        if new.shape != old.shape:
            continue
        both = np.concatenate([old.ravel(), new.ravel()])
        both = both[np.isfinite(both)]
        lo, hi = (float(both.min()), float(both.max())) if both.size else (0.0, 1.0)
        d = np.abs(np.nan_to_num(new - old, nan=np.inf))
        d = d.max(axis=tuple(range(2, d.ndim))) if d.ndim > 2 else d
        rec["stage_maps"][stage] = (block_rgb(old, lo, hi), block_rgb(new, lo, hi),
                                    block_rgb(d, 0.0, float(d.max()) if d.max() > 0 else 1.0))
    return rec


def _bar(items, quiet: bool, desc: str):
    """A tqdm progress bar on stderr, silent when stderr is not a terminal or with -q."""
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="case", file=sys.stderr, leave=False,
                disable=quiet or not sys.stderr.isatty())


def check(names=(), golden_dir=DEFAULT_GOLDEN_DIR, diff_dir=DEFAULT_DIFF_DIR, out=None, cases=CASES,
          records=None, quiet=False) -> int:
    """Render the cases and compare them with the goldens: 0 if every hash matches, else 1.
    ``records`` (a list), when given, receives what the HTML report shows of each case."""
    out = sys.stdout if out is None else out
    from ..outputs import remove_debris

    golden_dir = Path(golden_dir)
    selected = select(names, cases)
    remove_debris(Path(os.path.realpath(golden_dir)))  # what a killed update left beside it
    manifest = load_manifest(golden_dir)
    failed = []
    t_all = time.perf_counter()
    for case in _bar(selected, quiet, "golden check"):
        entry = manifest["cases"].get(case.name)
        if entry is None:
            print(f"golden: {case.name}: FAIL: no golden in {golden_dir / MANIFEST} "
                  f"(create it with `softpond golden update {case.name}`)", file=out)
            failed.append(case.name)
            if records is not None:
                records.append({"name": case.name, "description": case.description, "ok": False, "stages": [],
                                "problems": [f"no golden in {golden_dir / MANIFEST}"], "current": None})
            continue
        rendered = render_and_hash(case, with_summaries=False)
        result = compare(rendered, entry)
        ok = not (result["problems"] or result["stages"] or result["png_differs"])
        png_path = golden_dir / entry.get("png", _png_name(case.name))
        if ok:
            # the stored PNG must be the one the manifest describes (an interrupted or hand copy)
            try:
                if pixel_hash(_read_png(png_path)) != entry["png_sha256"]:
                    result["problems"].append(f"{png_path}: its pixels do not match the manifest's png_sha256")
                    ok = False
            except (OSError, ValueError) as e:
                result["problems"].append(f"{png_path}: cannot be read ({str(e).splitlines()[0]})")
                ok = False
        if records is not None:
            records.append(_record(rendered, entry, result, ok, golden_dir))
        if ok:
            print(f"golden: {case.name}: ok ({rendered.seconds:.2f} s)", file=out)
            continue
        failed.append(case.name)
        print(f"golden: {case.name}: FAIL ({entry.get('description', case.description)})", file=out)
        _report_case(rendered, entry, result, golden_dir, Path(diff_dir) if diff_dir else None, out)
    dt = time.perf_counter() - t_all
    if failed:
        print(f"golden: {len(failed)} of {len(selected)} cases differ: {' '.join(failed)} ({dt:.1f} s)", file=out)
        print("golden: if the change is intended (docs/reproducibility.md, 'When to update'), run "
              f"`softpond golden update {' '.join(failed)}` and commit the result", file=out)
        return 1
    print(f"golden: all {len(selected)} cases match ({dt:.1f} s)", file=out)
    return 0


# -- update -------------------------------------------------------------------------------------

def _write(staged, name: str, data: bytes) -> None:
    """Write one file of the new golden folder (tests replace this to interrupt the writing)."""
    staged.write(name, data)


def _commit(staged) -> None:
    """Switch the new golden folder in, in one step (tests replace this to interrupt it)."""
    staged.commit()


def _npz_bytes(thumbs: dict) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.ascontiguousarray(v) for k, v in thumbs.items()})
    return buf.getvalue()


def _flat(obj) -> bool:
    """A value written on one line: a scalar, or a list/dict of scalars and scalar lists."""
    if isinstance(obj, dict):
        return all(_flat(v) and not isinstance(v, dict) for v in obj.values())
    if isinstance(obj, list):
        return all(not isinstance(v, (dict, list)) for v in obj)
    return True


def _json_lines(obj, indent: str = "") -> str:
    if _flat(obj):
        return json.dumps(obj)
    inner = indent + " "
    items = [f"{inner}{json.dumps(k)}: {_json_lines(v, inner)}" for k, v in obj.items()]
    return "{\n" + ",\n".join(items) + "\n" + indent + "}"


def _manifest_bytes(manifest: dict) -> bytes:
    """The manifest as JSON with one line per stage record (a diff shows which stages changed)."""
    text = _json_lines(manifest) + "\n"
    assert json.loads(text) == manifest
    return text.encode()


def _describe_change(old: dict | None, new: dict, golden_dir: Path) -> str | None:
    """None when nothing changed, else one line saying what did."""
    if old is None:
        return "new"
    parts = []
    if old.get("settings") != new["settings"] or old.get("time") != new["time"]:
        parts.append("case definition changed")
    os_, ns = old.get("stages", {}), new["stages"]
    changed = [n for n in ns if n not in os_ or os_[n]["sha256"] != ns[n]["sha256"] or os_[n]["shape"] != ns[n]["shape"]]
    gone = [n for n in os_ if n not in ns]
    if changed:
        parts.append(f"stages {', '.join(changed)}")
    if gone:
        parts.append(f"stages removed: {', '.join(gone)}")
    if old.get("png_sha256") != new["png_sha256"]:
        parts.append("8-bit image")
    if not parts:
        if not (golden_dir / old.get("png", "")).is_file() or not (golden_dir / old.get("thumbnails", "")).is_file():
            return "files restored"
        if old.get("description") != new["description"]:
            return "description"
        return None
    return "; ".join(parts)


def _is_golden_folder(folder: Path) -> bool:
    return (folder / MANIFEST).is_file()


def _refuse_installed(golden_dir) -> None:
    """The shipped goldens are rewritten in place only in a source checkout: an installed
    softpond's are part of the install (site-packages), not the user's to change unasked."""
    if resources.source_tree() is None and os.path.realpath(golden_dir) == os.path.realpath(resources.golden_dir()):
        raise ValueError(f"--golden-dir: {golden_dir} holds the goldens of the installed softpond, which "
                         "`golden update` does not rewrite; pass --golden-dir DIR for goldens of your own")


def update(names=(), golden_dir=DEFAULT_GOLDEN_DIR, out=None, cases=CASES, quiet=False) -> int:
    """Re-render the cases and store them as the goldens (atomically); prints what changed."""
    from .._version import __version__
    from ..image import png_bytes

    import numba

    from ..outputs import AtomicSet, set_target

    out = sys.stdout if out is None else out
    shown = golden_dir
    selected = select(names, cases)
    _refuse_installed(golden_dir)
    # validated before any rendering; removes what a killed update left beside it
    golden_dir = set_target(golden_dir, "--golden-dir", recognise=_is_golden_folder, what="golden")
    old = load_manifest(golden_dir, required=False)
    known = {c.name for c in cases}
    new_cases: dict[str, dict] = {}
    # full update: the manifest holds exactly the defined cases; partial: the others stay
    keep = [] if not names else [n for n in old["cases"] if n not in {c.name for c in selected}]
    changes: list[str] = []
    renders = {}
    for case in _bar(selected, quiet, "golden update"):
        r = render_and_hash(case)
        renders[case.name] = r
        change = _describe_change(old["cases"].get(case.name), r.entry, golden_dir)
        changes.append(f"golden: {case.name}: {change or 'unchanged'}")
        print(changes[-1], file=out)
    order = [c.name for c in cases if c.name in renders or c.name in keep] + [
        n for n in keep if n not in known]
    for n in order:
        new_cases[n] = renders[n].entry if n in renders else old["cases"][n]
    manifest = {
        "format": FORMAT,
        "softpond_version": __version__,
        "hash": HASH_DEFINITION,
        "generated_with": {"python": ".".join(map(str, sys.version_info[:3])), "numpy": np.__version__,
                           "numba": numba.__version__},
        "cases": new_cases,
    }
    removed = [n for n in old["cases"] if n not in new_cases]
    referenced = {e[k] for e in new_cases.values() for k in ("png", "thumbnails")}
    gone = {old["cases"][n].get(k) for n in removed for k in ("png", "thumbnails")} - referenced - {None}
    # The new folder is built whole beside the old one and switched with it in one step
    # (outputs.AtomicSet): a kill at any instant leaves the old goldens or the new ones.
    new_files: dict[str, bytes] = {}
    for n, r in renders.items():
        if _describe_change(old["cases"].get(n), r.entry, golden_dir) is None:
            continue  # same bits: keep the stored files byte for byte
        new_files[r.entry["png"]] = png_bytes(r.rgb8)
        new_files[r.entry["thumbnails"]] = _npz_bytes(r.thumbs)
    manifest_data = _manifest_bytes(manifest)
    old_path = golden_dir / MANIFEST
    if not old_path.exists() or old_path.read_bytes() != manifest_data:
        new_files[MANIFEST] = manifest_data
    stale_staging = [p.name for p in golden_dir.glob(STAGING_PREFIX + "*")] if golden_dir.is_dir() else []
    if new_files or gone or stale_staging:
        with AtomicSet(golden_dir) as staged:
            for fname, data in new_files.items():
                _write(staged, fname, data)
            if golden_dir.is_dir():  # everything else the folder holds comes along unchanged
                staged.keep_tree(golden_dir, skip=set(new_files) | gone | set(stale_staging))
            _commit(staged)
    for n in removed:
        print(f"golden: {n}: removed (no longer defined)", file=out)
    n_changed = sum(not c.endswith(": unchanged") for c in changes)
    print(f"golden: updated {shown}: {n_changed} of {len(selected)} cases changed"
          + (f", {len(removed)} removed" if removed else ""), file=out)
    return 0


def list_cases(out=None, cases=CASES) -> int:
    out = sys.stdout if out is None else out
    for c in cases:
        settings = ", ".join(f"{k}={json.dumps(v)}" for k, v in c.settings.items())
        print(f"{c.name:<22} t={c.time:g}  {settings}\n{'':<22} {c.description}", file=out)
    return 0


# -- command line -------------------------------------------------------------------------------

def _cmd_check(args) -> int:
    from . import report

    html = report.check_html_target(args.html) if args.html else None  # before any rendering
    records = [] if html else None
    code = check(args.cases, golden_dir=args.golden_dir, diff_dir=args.diff_dir, records=records, quiet=args.quiet)
    if html:
        report.write_report(html, report.golden_html(records, args.golden_dir))
    return code


def _cmd_update(args) -> int:
    return update(args.cases, golden_dir=args.golden_dir, quiet=args.quiet)


def _cmd_list(args) -> int:
    return list_cases()


def register(subparsers) -> None:
    g = subparsers.add_parser("golden", help="check or update the golden images (docs/reproducibility.md)")
    sub = g.add_subparsers(dest="golden_command", required=True)
    c = sub.add_parser("check", help="render the golden cases and compare their hashes (exit 1 if any differs)")
    c.add_argument("cases", nargs="*", metavar="CASE", help="case names (default: all)")
    c.add_argument("--golden-dir", default=DEFAULT_GOLDEN_DIR, help=f"folder of manifest.json (default: {DEFAULT_GOLDEN_DIR})")
    c.add_argument("--diff-dir", default=DEFAULT_DIFF_DIR,
                   help=f"where diff images of failing cases go (default: {DEFAULT_DIFF_DIR})")
    c.add_argument("--html", default=None, metavar="REPORT.html",
                   help="also write a self-contained HTML report: golden and current images, what differs")
    c.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_cmd_check)
    u = sub.add_parser("update", help="re-render golden cases on purpose and store them (atomically)")
    u.add_argument("cases", nargs="*", metavar="CASE", help="case names (default: all)")
    u.add_argument("--golden-dir", default=DEFAULT_GOLDEN_DIR, help=f"folder of manifest.json (default: {DEFAULT_GOLDEN_DIR})")
    u.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    u.set_defaults(func=_cmd_update)
    ls = sub.add_parser("list", help="list the golden cases and their settings")
    ls.set_defaults(func=_cmd_list)


__all__ = [
    "CASES", "Case", "PROCEDURAL_MAPS", "case_names", "check", "compare", "list_cases", "load_manifest",
    "pixel_hash", "register", "render_and_hash", "render_case", "select", "stage_hash", "summarize",
    "thumbnail", "update",
]

