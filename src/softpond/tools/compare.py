"""``softpond compare REFERENCE TEST``: does a port's output agree with softpond's?

REFERENCE and TEST are two images (``.png`` or ``.npy``), or two folders: REFERENCE a port kit
(``softpond export``) and TEST a port's output (``stages/<stage>.npy`` or ``.png``, the layout
``ports/gl/render.py`` writes; a kit works too). Folders are compared stage by stage: every
stage of the kit (or those ``--stages`` names) that TEST has; a deciding stage TEST lacks fails.
REFERENCE may also be a stage folder of ``softpond render --stages`` (``frametools.is_stage_folder``:
its ``.npy`` stages; no triangle ids, so no edge mask, and no ``--probe``); between two such
folders (a change to a scene or to softpond, not a port) the first stage beyond tolerance is
named without a port's troubleshooting.

Per stage, over the *counted* pixels (the stage's domain minus the edge mask):

- max abs error, RMSE, PSNR (peak 1), the share of pixels with any channel beyond ``k/255``
  and the share within 2/255;
- FLIP mean / p95 / p99 for colour stages (NVIDIA's ``flip-evaluator``, optional extra
  ``softpond[flip]``; the images are taken as the 8-bit display values they are, and the
  uncounted pixels of TEST are replaced by REFERENCE's before FLIP so its filters do not
  spread them);
- a heat-map PNG of the per-pixel max channel difference (``--heatmap``).

Domain: the per-water-pixel stages count the water pixels, the ``scene`` stage the pixels
outside the water (what is under the water is not part of it), the others every pixel; the
water is the REFERENCE's water mask, never TEST's (``water_domains``): a port whose own mask
said "water everywhere" would otherwise have no ``scene`` pixel judged. Every mask and domain
comes from the reference.

Edge mask (folders only, profile ``gpu-8bit``): rasterizers may legitimately disagree on
pixels next to a geometric edge (the fill rule on a centre exactly on an edge, vertex
precision that moves an edge by 1/256 px, depth precision where two surfaces meet). From the
kit's triangle-id buffers, a pixel is masked when one of its 4 neighbours shows a triangle that
is not *connected* to its own: a different mesh, nothing (the clear colour), or a triangle of
the same mesh sharing no vertex index with it (silhouettes, creases and seams, clip-plane cuts).
Triangles that share a vertex index meet smoothly (same attributes) and are not masked.
Neighbours are the 4 axis neighbours: an edge that passes close enough to a pixel centre to
flip its coverage has one of them on its other side. Stages sampled from the maps
(``refract_color``, ``reflect_color``, ``final``) also mask the water pixels whose map lookup
(reference projected uv + perturbation, its bilinear footprint) touches a masked texel of
either map: the ripples carry the maps' edges onto the water, and a lookup that moves by a
fraction of a texel there (the wave normals' LOD differs legitimately, docs/porting.md) lands
on the other side of the edge.

Profiles (``PROFILES``; docs/porting.md says why):

- ``exact``: every value identical (float32 bits, or 8-bit values when either side is a PNG);
  no mask; every stage decides;
- ``gpu-8bit``: colour stages quantized to UNORM8 as an 8-bit target stores them; per
  channel tolerance 3/255 (piglit's 3/2^bits, dEQP's 2-4 LSB); at most 0.5% of the counted
  pixels beyond it (three.js allows 0.1% past a much looser per-pixel threshold; the GL port on
  llvmpipe measures at most 0.022%, docs/porting.md); the edge mask; FLIP mean <= 0.05 (wgpu's bound) when
  flip-evaluator is installed. The colour stages decide; the ``unit`` and ``data`` stages are
  compared in their own units against the same absolute tolerance and reported, because a
  GPU's LOD from quad differences moves them legitimately (``--gate-all`` lets them decide).

Conforming-lookup ambiguity (a kit's manifest ``ambiguity``, spec.md "Conforming nearest
lookups", ``kit_alternatives``): where a point-sampled wave lookup lies within 2^-8 texel of a
texel boundary, the texel across it is a conforming answer too; at those pixels (every stage the
other texel changes, as the edge mask's stages inherit it) TEST is judged against the nearer of
the two answers, under every profile but ``exact``; no tolerance changes. A pixel counts as
ambiguous only where the alternative can decide (its answer beyond the tolerance of the
reference's, or TEST passing through it alone), and the accepted ones are counted ("ambiguous,
accepted").

Where a port first departs (``diagnose.first_departing``, docs/porting.md, "Troubleshooting"):
besides the first stage beyond the profile, the report names the first stage, in pipeline
order, with a counted pixel beyond ``diagnose.DEPART``/255 among the stages where the reference
ports' own noise stays within ``diagnose.QUIET_NOISE``/255 (``StageResult.departing_pixels``);
the troubleshooting row keys on it when it comes first. It does not change the verdict.

Exit codes (docs/porting.md, "Exit codes"): 0 every deciding stage passes; 1 the port's output
fails: a deciding stage beyond the profile, any non-finite value in a compared stage of TEST
(every profile, kind and region), or a deciding stage missing from TEST; 2 an input that cannot
be compared (``CompareError``, one line with the path and the reason, raised before anything is
compared; ``cli.main`` maps it to 2).

A TEST ``.npy`` is checked from its header (shape, dtype, size) against the reference before its
data is read (``_load_npy``), and a PNG from its header before it is decoded: a file that claims
gigabytes costs nothing.

Every pixel TEST gives is bounded, whatever the mask hides (``value_range``): a finite value
outside the stage's range fails the stage as a non-finite one does; masked pixels need not match,
and the report counts them and shows the worst (``masked_lines``). A TEST file that resolves to a
file of the kit (a link, a hard link) is refused (``refuse_kit_file``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from . import diagnose
from .export import load_manifest
from .report import ambiguous_cell, heatmap_rgb
from ..frametools import is_stage_folder
from ..stages import BY_NAME, MAP_SAMPLED, WATER_STAGES
from ..image import to_unorm8, write_png
from ..outputs import remove_debris_in



@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    exact: bool = False  # identical values, nothing else counts
    quantize: bool = True  # colour stages -> UNORM8 before comparing
    edge_mask: bool = True
    tolerance: int = 3  # per channel, in units of 1/255
    max_share_beyond: float = 0.01  # of the counted pixels
    flip_mean_max: float | None = 0.05
    flip_p99_max: float | None = None
    gate: tuple = ("color",)  # the stage kinds that decide pass/fail; the others are reported


PROFILES = {
    "exact": Profile(
        "exact", "identical values (float32 bits; 8-bit values where a side is a PNG), no mask",
        exact=True, quantize=False, edge_mask=False, tolerance=0, max_share_beyond=0.0, flip_mean_max=None,
        gate=("color", "unit", "data"),
    ),
    "gpu-8bit": Profile(
        "gpu-8bit",
        "colour stages (the maps, scene, final) as UNORM8: <= 0.5% of the pixels off the edge mask beyond 3/255 "
        "in any channel, FLIP mean <= 0.05; the intermediate stages are reported against the same tolerance",
        max_share_beyond=0.005,
    ),
}


@dataclass
class StageResult:
    name: str
    kind: str
    shape: list
    domain_pixels: int = 0
    masked_pixels: int = 0
    counted_pixels: int = 0
    nonfinite_pixels: int = 0  # of TEST, over the whole stage (any channel NaN or +-inf): a failure
    value_range: list = field(default_factory=list)  # [lo, hi]: where every value of TEST must lie
    outside_range_pixels: int = 0  # of TEST, over the whole stage, finite but outside value_range: a failure
    masked_max_abs: float = 0.0  # the worst difference the edge mask hid (its pixels are not judged)
    masked_beyond: int = 0  # masked pixels beyond the tolerance
    departing_pixels: int = 0  # counted pixels beyond diagnose.DEPART/255: where a port departs (diagnose)
    # counted pixels where the conforming other texel can decide (_judge_alternatives): its answer
    # more than the tolerance from the reference's, or the value passes through it alone
    ambiguous_pixels: int = 0
    ambiguous_accepted: int = 0  # of those, judged against the alternative: within it, beyond the reference
    max_abs: float = 0.0
    rmse: float = 0.0
    psnr: float = math.inf
    share_beyond: float = 0.0
    share_within_2: float = 1.0
    # counted pixels outside the ambiguity within 2/255: the agreement measure of docs/porting.md's tables
    # (issue 37: "outside the edge mask and the conforming-lookup ambiguity")
    share_within_2_unambiguous: float = 1.0
    flip_mean: float | None = None
    flip_p95: float | None = None
    flip_p99: float | None = None
    quantized: bool = False
    gated: bool = True  # decides pass/fail (the profile's gate kinds)
    passed: bool = True
    reasons: list = field(default_factory=list)
    note: str = ""


# --------------------------------------------------------------------------- loading


class CompareError(ValueError):
    """An input that cannot be compared: one line naming the file (or option) and the reason;
    ``cli.main`` prints it and exits 2 (docs/porting.md, "Exit codes")."""


NPY_MAGIC = b"\x93NUMPY"  # the first bytes of every .npy (numpy.lib.format)


def _npy_header(path: Path):
    """(shape, dtype, bytes of data the file holds) as a .npy's header states them, read
    without the data: what is checked before an array is mapped or loaded (a header may promise
    gigabytes). ValueError/OSError for a file that is no .npy or whose header is broken."""
    with open(path, "rb") as f:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(f)
        return tuple(shape), dtype, os.fstat(f.fileno()).st_size - f.tell()


def _npy_reason(path: Path, e: Exception) -> str:
    """Why a .npy did not load, in words: a file without NumPy's header is 'not a .npy file'
    (numpy itself calls anything else pickled data), a short one 'truncated'."""
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        head = NPY_MAGIC
    if not head:
        return "empty (0 bytes): not a .npy file"
    if not head.startswith(NPY_MAGIC):
        return f"not a .npy file (it does not begin with NumPy's header; its first bytes: {head!r})"
    if isinstance(e, EOFError) or "EOF" in text or "mmap length" in text or "not fully written" in text:
        return f"truncated ({text})"
    return f"unreadable .npy ({text})"


def _load_npy(path, check=None) -> np.ndarray:
    """A .npy, its header read and checked first: pickled objects, and a header that promises
    more data than the file holds, are refused before anything is mapped or allocated;
    ``check(shape, dtype)`` (it raises) runs then too, so a file whose shape is not the one
    wanted is never read. Then a read-only map, copied. CompareError naming the file."""
    path = Path(path)
    if path.is_dir():
        raise CompareError(f"{path}: is a directory, expected a .npy file")
    try:
        shape, dtype, have = _npy_header(path)
    except FileNotFoundError:
        raise CompareError(f"{path}: missing") from None
    except (OSError, ValueError, EOFError) as e:
        raise CompareError(f"{path}: {_npy_reason(path, e)}") from None
    if dtype.hasobject:
        raise CompareError(f"{path}: {list(shape)} {dtype}: pickled Python objects, not loaded (allow_pickle stays off)")
    need = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if have < need:
        raise CompareError(f"{path}: truncated: the header says {list(shape)} {dtype} ({need} bytes of data), "
                           f"the file holds {have}")
    if check is not None:
        check(shape, dtype)
    try:
        return np.array(np.load(path, mmap_mode="r", allow_pickle=False))
    except (OSError, ValueError, EOFError) as e:
        raise CompareError(f"{path}: {_npy_reason(path, e)}") from None
    except MemoryError:
        raise CompareError(f"{path}: {list(shape)} {dtype} does not fit in memory") from None


def _image_shape_ok(shape) -> bool:
    return len(shape) in (2, 3) and shape[0] >= 1 and shape[1] >= 1 and (len(shape) == 2 or 1 <= shape[2] <= 4)


def _shapes_agree(ref_shape, test_shape, test_png: bool) -> bool:
    """Whether TEST's shape can be compared with the reference's (``_harmonize``): the same
    (H, W) and channels, or a PNG preview's 3 channels of a 1- or 2-channel stage."""
    r, t = tuple(ref_shape) + (1,) * (3 - len(ref_shape)), tuple(test_shape) + (1,) * (3 - len(test_shape))
    return r[:2] == t[:2] and (r[2] == t[2] or (test_png and t[2] == 3 and r[2] < 3))


def _shape_error(test_path, test_shape, ref_path, ref_shape) -> CompareError:
    return CompareError(f"{test_path}: shape {list(test_shape)} differs from the reference's {list(ref_shape)} ({ref_path})")


def _read_image(path: Path, like=None):
    """(array, eight_bit): a .npy as float32, or uint8 when it holds 8-bit values (uint8, or
    another integer type within 0..255); a .png as uint8 (H, W) or (H, W, 3).

    CompareError (exit 2) naming the file for what cannot be compared: unreadable or truncated
    files, files that are no .npy, pickled objects, a shape that is not (H, W) or (H, W, C) with
    C in 1..4 and H, W >= 1, a dtype that is not a real number (bool, complex, structured,
    strings), integers outside 0..255; with ``like`` (the reference's path and array), a shape
    that cannot agree with it. All of these but the integers' range are read from the file's
    header before its data: a TEST file is never loaded whole before its shape is known to be
    the reference's. Non-finite values load as they are: in a port's output they are a failure,
    decided by ``compare_arrays``.
    """
    path = Path(path)
    if path.is_dir():
        raise CompareError(f"{path}: is a directory, expected a .npy or .png file")

    def check(shape, dtype, png=False):
        if not _image_shape_ok(shape):
            raise CompareError(f"{path}: shape {list(shape)} is not an image: expected (H, W) or (H, W, C), C in 1..4"
                               if not png else f"{path}: image of shape {list(shape)} is empty")
        if dtype is not None and (dtype.kind == "b" or dtype.kind not in "fiu"):
            raise CompareError(f"{path}: dtype {dtype} is not an image's: write float32 (or uint8 for 8-bit values)")
        if like is not None and not _shapes_agree(np.shape(like[1]), shape, png):
            raise _shape_error(path, shape, like[0], np.shape(like[1]))

    if path.suffix == ".npy":
        a = _load_npy(path, check)
        if a.dtype == np.uint8:
            return a, True
        if a.dtype.kind in "iu":
            lo, hi = int(a.min()), int(a.max())
            if lo < 0 or hi > 255:
                raise CompareError(f"{path}: {a.dtype} values {lo}..{hi} outside 0..255: integers are 8-bit values "
                                   "(write float32 for other values)")
            return a.astype(np.uint8), True
        with np.errstate(over="ignore"):  # beyond float32: inf, a non-finite value of the stage
            return a.astype(np.float32), False
    from PIL import Image

    try:
        with Image.open(path) as im:
            grey = im.mode in ("L", "I;16", "I", "1")
            shape = (im.height, im.width) if grey else (im.height, im.width, 3)
            check(shape, None, png=True)  # the size from the PNG's header, before it is decoded
            im = im.convert("L") if grey else im.convert("RGB")
            a = np.asarray(im)
    except CompareError:
        raise
    except FileNotFoundError:
        raise CompareError(f"{path}: missing") from None
    except Exception as e:  # noqa: BLE001 - PIL raises OSError, SyntaxError, ValueError, struct.error ...
        raise CompareError(f"{path}: unreadable image ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    return a, True


def _stage_file(folder: Path, name: str) -> Path | None:
    """TEST's file of a stage: ``stages/<name>.npy`` or ``.png``, then ``<name>.*`` at the top
    (a .npy first). Something of that name that is not a file is an error, not an absence."""
    for base in (folder / "stages", folder):
        for ext in (".npy", ".png"):
            p = base / f"{name}{ext}"
            if p.is_file():
                return p
            if p.exists():
                raise CompareError(f"{p}: is {'a directory' if p.is_dir() else 'not a regular file'}, expected a file")
    return None


def _as_hwc(a: np.ndarray) -> np.ndarray:
    return a[..., None] if a.ndim == 2 else a


def _harmonize(ref, test, test_png: bool):
    """Bring both to (H, W, C) with the reference's channel count (a PNG preview of a 1- or
    2-channel stage has 3 channels); None when the shapes cannot agree (``_shapes_agree``)."""
    if not _shapes_agree(np.shape(ref), np.shape(test), test_png):
        return None
    r, t = _as_hwc(ref), _as_hwc(test)
    return r, t[..., : r.shape[2]]


# --------------------------------------------------------------------------- edge mask


def edge_mask(tri_id: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels with a neighbour (4-neighbourhood) showing an unconnected triangle.

    ``triangles``: (T, 3) global vertex ids of every triangle id (mesh vertex indices offset per
    mesh so meshes never share a vertex). Connected = same triangle, or sharing a vertex id.
    """
    tri_id = np.asarray(tri_id)
    h, w = tri_id.shape
    mask = np.zeros((h, w), dtype=bool)
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        ys = slice(max(0, -dy), h - max(0, dy))
        xs = slice(max(0, -dx), w - max(0, dx))
        yq = slice(max(0, dy), h - max(0, -dy))
        xq = slice(max(0, dx), w - max(0, -dx))
        a, b = tri_id[ys, xs], tri_id[yq, xq]
        diff = a != b
        both = diff & (a >= 0) & (b >= 0)
        connected = np.zeros_like(diff)
        if both.any():
            va = triangles[a[both]]
            vb = triangles[b[both]]
            connected[both] = (va[:, :, None] == vb[:, None, :]).any(axis=(1, 2))
        mask[ys, xs] |= diff & ~connected
    return mask


def _pass_triangles(kit: Path, manifest: dict, pass_entry: dict) -> np.ndarray:
    parts, base = [], 0
    for m in pass_entry["meshes"]:
        idx = _load_npy(kit / manifest["meshes"][m["name"]]["arrays"]["indices"]["npy"]).astype(np.int64)
        parts.append(idx + base)
        base += manifest["meshes"][m["name"]]["vertices"]
    return np.concatenate(parts) if parts else np.zeros((0, 3), np.int64)


def kit_masks(kit, manifest: dict | None = None) -> dict[str, np.ndarray]:
    """Edge masks of a kit by stage name (module docstring)."""
    kit = Path(kit)
    manifest = manifest or load_manifest(kit)
    by_pass = {}
    for p in manifest["passes"]:
        if p.get("tri_id"):
            tri_id, triangles = _load_npy(kit / p["tri_id"]), _pass_triangles(kit, manifest, p)
            if tri_id.ndim != 2 or tri_id.dtype.kind not in "iu" or tri_id.size and not (
                    -1 <= tri_id.min() and tri_id.max() < len(triangles)):
                raise CompareError(f"{kit / p['tri_id']}: expected (H, W) integer triangle ids in -1..{len(triangles) - 1}")
            by_pass[p["name"]] = edge_mask(tri_id, triangles)
            if p.get("subpixel_mask"):  # the pixels a conforming GPU's snapping may move (tools.subpixel)
                moved = _load_npy(kit / p["subpixel_mask"]) > 0
                if moved.shape != tri_id.shape:
                    raise CompareError(f"{kit / p['subpixel_mask']}: {list(moved.shape)} does not fit the pass's "
                                       f"{list(tri_id.shape)} triangle ids")
                by_pass[p["name"]] |= moved
    masks = {}
    for name, info in manifest["stages"].items():
        src = info.get("source_pass", BY_NAME[name].source if name in BY_NAME else "main")
        if src == "water":
            src = "main"
        if src in by_pass:
            masks[name] = by_pass[src].copy()
    main = by_pass.get("main")
    stages = manifest["stages"]
    maps = [by_pass[n] for n in ("refraction", "reflection") if n in by_pass]
    if main is not None and maps and "projected_uv" in stages and "perturbation" in stages:
        look = _load_npy(kit / stages["projected_uv"]["npy"]) + _load_npy(kit / stages["perturbation"]["npy"])
        water = _load_npy(kit / stages["water_mask"]["npy"]) > 0 if "water_mask" in stages else np.ones(main.shape, bool)
        mw, mh = manifest["map_size"]
        reach = {"nearest": (0, 0), "bilinear": (0, 1), "trilinear": (-1, 2)}[manifest["water"].get("map_filter", "bilinear")]
        sampled = np.zeros(main.shape, bool)
        ys, xs = np.nonzero(water)
        if ys.size:
            u, v = look[ys, xs, 0].astype(np.float64), look[ys, xs, 1].astype(np.float64)
            if reach == (0, 0):
                x0, y0 = np.floor(u * mw), np.floor(v * mh)
            else:
                x0, y0 = np.floor(u * mw - 0.5), np.floor(v * mh - 0.5)
            hit = np.zeros(ys.size, bool)
            for oy in range(reach[0], reach[1] + 1):
                for ox in range(reach[0], reach[1] + 1):
                    xi = np.clip(x0 + ox, 0, mw - 1).astype(np.int64)
                    yi = np.clip(y0 + oy, 0, mh - 1).astype(np.int64)
                    for mm in maps:
                        hit |= mm[yi, xi]
            sampled[ys[hit], xs[hit]] = True
        for name in MAP_SAMPLED:
            if name in masks:
                masks[name] |= sampled
    if "final" in masks and isinstance(manifest.get("size"), list):
        masks["final"] = supersampled_mask(masks["final"], manifest["size"])
    return masks


def kit_alternatives(kit: Path, manifest: dict, refs: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """stage -> (ambiguous (H, W) bool, the alternative values) of a kit's conforming-lookup
    ambiguity (its manifest's ``ambiguity``, spec.md "Conforming nearest lookups"): the marked
    main-pass pixels (``final``'s through ``supersampled_mask``) where the alternative differs
    from the reference; ``refs``: name -> (path, reference array, eight_bit) of the stages
    compared. Empty for a kit without it; CompareError for an entry that does not fit."""
    entry = manifest.get("ambiguity")
    if not entry:
        return {}
    try:
        marked = _load_npy(kit / entry["mask"]) > 0
        files = {n: kit / rel for n, rel in entry["stages"].items() if n in refs}
    except (KeyError, TypeError, AttributeError) as e:
        raise CompareError(f"REFERENCE: {kit / 'manifest.json'}: malformed 'ambiguity' ({type(e).__name__} {e})") from None
    out = {}
    for name, path in files.items():
        ref_path, ref = refs[name][:2]

        def same_shape(shape, dtype, path=path, ref_path=ref_path, ref=ref):
            if tuple(shape) != ref.shape:
                raise _shape_error(path, shape, ref_path, ref.shape)

        alt = _load_npy(path, same_shape)
        base = supersampled_mask(marked, manifest["size"]) if name == "final" else marked
        if base.shape != ref.shape[:2]:
            raise CompareError(f"REFERENCE: {kit / entry['mask']}: {list(base.shape)} does not fit {name} "
                               f"{list(ref.shape[:2])}")
        differs = _as_hwc(alt.astype(np.float32) != ref.astype(np.float32)).any(axis=2)
        out[name] = (base & differs, alt.astype(np.float32))
    return out


def supersampled_mask(mask: np.ndarray, size) -> np.ndarray:
    """A main-pass mask for the output frame: with ``supersample`` k the main pass is k times
    the output per axis and ``final`` its k x k box filter, so an output pixel is masked when any
    of its k x k samples is (unchanged when the sizes agree or are no multiple)."""
    w, h = int(size[0]), int(size[1])
    mh, mw = mask.shape
    if (mh, mw) == (h, w) or w <= 0 or h <= 0 or mw % w or mh % h or mw // w != mh // h:
        return mask
    k = mw // w
    return mask.reshape(h, k, w, k).any(axis=(1, 3))


# --------------------------------------------------------------------------- metrics


def _flip(ref01: np.ndarray, test01: np.ndarray):
    """FLIP error map (H, W) of two [0, 1] RGB images, or None without flip-evaluator."""
    try:
        import flip_evaluator
    except ImportError:
        return None
    err, _, _ = flip_evaluator.evaluate(
        np.ascontiguousarray(ref01, dtype=np.float32), np.ascontiguousarray(test01, dtype=np.float32), "LDR",
        applyMagma=False,
    )
    return np.asarray(err, dtype=np.float64).reshape(ref01.shape[:2])


def compare_arrays(name, ref, test, profile: Profile, *, kind=None, ref_png=False, test_png=False,
                   domain=None, mask=None, flip=True, alternative=None):
    """Compare one stage -> (StageResult, per-pixel max channel difference in 1/255 or None).

    ``alternative``: (marked (H, W) bool, values) of a conforming-lookup ambiguity
    (``kit_alternatives``): at a marked counted pixel TEST is judged against the nearer of the
    two conforming answers (``_judge_alternatives``); the tolerance itself never changes.

    Any non-finite value of TEST fails the stage, whatever its kind, profile or region
    (docs/porting.md, "Exit codes"): it decides even where the profile only reports the kind,
    and its pixels count as beyond every tolerance. Shapes that cannot agree: CompareError.
    """
    kind = kind or (BY_NAME[name].kind if name in BY_NAME else "color")
    res = StageResult(name=name, kind=kind, shape=list(np.shape(ref)), gated=kind in profile.gate)
    pair = _harmonize(ref, test, test_png)
    if pair is None:
        raise CompareError(f"{name}: shape {list(np.shape(test))} differs from the reference's {list(np.shape(ref))}")
    r, t = pair
    bad_px = np.zeros(r.shape[:2], bool) if test_png else ~np.isfinite(t).all(axis=2)
    res.nonfinite_pixels = int(bad_px.sum())
    if res.nonfinite_pixels:
        res.gated = True
        res.passed = False
        res.reasons.append(f"{res.nonfinite_pixels} pixels non-finite (NaN or inf)")
    _check_value_range(res, name, kind, r, t, ref_png, test_png, bad_px)
    if kind != "color" and (ref_png or test_png):
        res.note = "not compared: a PNG preview of a non-colour stage is not its value (write .npy)"
        if res.gated:
            res.passed = False
            res.reasons.append("a PNG preview cannot decide: write .npy")
        return res, None
    v = _Values.of(r, t, kind, profile, ref_png, test_png)
    res.quantized = v.quant
    dom, msk, counted, hidden = _regions(res, r.shape[:2], domain, mask, profile)
    with np.errstate(invalid="ignore"):
        diff = v.rf - v.tf
    diff[bad_px] = np.inf  # quantization took NaN to 0 and -inf to 0: they stay beyond everything
    dmax = np.abs(diff).max(axis=2)
    amb = np.zeros(r.shape[:2], bool)  # counted pixels where the conforming other texel can decide
    if alternative is not None and not profile.exact:
        marked = np.asarray(alternative[0], bool) & dom & ~msk
        dmax, amb = _judge_alternatives(res, alternative[1], marked, v, bad_px, diff, dmax, profile)
    lsb = dmax * 255.0
    if profile.exact:
        _exact_verdict(res, r, t, v, ref_png or test_png, bad_px, dom)
    _statistics(res, diff, dmax, lsb, counted, hidden, amb, profile)
    if flip and kind == "color" and r.shape[2] == 3 and res.counted_pixels and not res.nonfinite_pixels:
        _flip_metrics(res, v, counted)
    if not profile.exact:
        _profile_verdict(res, profile)
    heat = np.where(dom, lsb, np.nan)
    heat = np.where(dom & msk, -1.0, heat)
    return res, heat


@dataclass
class _Values:
    """Both sides as compared: float64 in [0, 1] for colour (their 8-bit values when quantized:
    the profile's ``quantize`` or a PNG side), the values themselves for the other kinds."""

    rf: np.ndarray
    tf: np.ndarray
    quant: bool
    r8: np.ndarray | None = None
    t8: np.ndarray | None = None

    @staticmethod
    def of(r, t, kind, profile, ref_png: bool, test_png: bool) -> _Values:
        if kind == "color" and (profile.quantize or ref_png or test_png):
            r8 = r if ref_png else to_unorm8(r)
            t8 = t if test_png else to_unorm8(t)
            return _Values(r8.astype(np.float64) / 255.0, t8.astype(np.float64) / 255.0, True, r8, t8)
        rf = (r.astype(np.float64) / 255.0) if ref_png else r.astype(np.float64)
        tf = (t.astype(np.float64) / 255.0) if test_png else t.astype(np.float64)
        return _Values(rf, tf, False)


def _regions(res: StageResult, shape, domain, mask, profile):
    """The stage's domain, the edge mask (the profile's), the pixels counted (the domain less
    the mask) and those hidden (in the domain, masked), counted into ``res``."""
    dom = np.ones(shape, bool) if domain is None else np.asarray(domain, bool)
    msk = np.zeros(shape, bool) if (mask is None or not profile.edge_mask) else np.asarray(mask, bool)
    counted = dom & ~msk
    res.domain_pixels = int(dom.sum())
    res.masked_pixels = int((dom & msk).sum())
    res.counted_pixels = int(counted.sum())
    return dom, msk, counted, dom & msk


def _judge_alternatives(res: StageResult, values, marked, v: _Values, bad_px, diff, dmax, profile):
    """At a marked counted pixel (``marked``: the kit's conforming other texel changes the stage
    there) TEST is judged against the nearer of the two conforming answers, the reference's and
    the alternative's, as dEQP's lookup verifier accepts any texel a conforming GPU may read:
    ``diff`` takes the alternative's difference where that is the smaller (in place), so every
    statistic and the verdict measure the distance to a conforming answer.

    Ambiguous (``ambiguous_pixels``: the share docs/porting.md holds under 3%, and the pixels the
    agreement's ``share_within_2_unambiguous`` leaves out) are the marked pixels where the
    alternative can decide: where its answer is more than the tolerance from the reference's (a
    conforming GPU's answer can fail against the reference alone), and where TEST passes only
    through it (``ambiguous_accepted``: beyond the tolerance of the reference, within it of the
    alternative). A marked pixel whose two answers agree within the tolerance is not ambiguous in
    effect: either answer passes. Returns (the new per-pixel maximum, the ambiguous pixels)."""
    a = _as_hwc(values)
    af = to_unorm8(a).astype(np.float64) / 255.0 if v.quant else a.astype(np.float64)
    with np.errstate(invalid="ignore"):
        adiff = af - v.tf
    adiff[bad_px] = np.inf
    amax = np.abs(adiff).max(axis=2)
    tol = (profile.tolerance + 1e-6) / 255.0
    apart = marked & (np.abs(af - v.rf).max(axis=2) > tol)  # the two conforming answers
    take = marked & (dmax > tol) & (amax <= tol)
    nearer = marked & (amax < dmax)
    diff[nearer] = adiff[nearer]
    ambiguous = apart | take
    res.ambiguous_pixels = int(ambiguous.sum())
    res.ambiguous_accepted = int(take.sum())
    return np.abs(diff).max(axis=2), ambiguous


def _exact_verdict(res: StageResult, r, t, v: _Values, png: bool, bad_px, dom) -> None:
    """The exact profile: every value of the domain identical (float bits, or 8-bit values)."""
    if v.quant:
        same = v.r8 == v.t8
    elif r.dtype == t.dtype and not png:
        same = (r.view(np.uint8 if r.dtype.itemsize == 1 else f"u{r.dtype.itemsize}")
                == t.view(np.uint8 if t.dtype.itemsize == 1 else f"u{t.dtype.itemsize}"))
    else:
        same = v.rf == v.tf
    bad = (~same.all(axis=2) | bad_px) & dom
    res.share_beyond = float(bad.sum() / max(res.counted_pixels, 1))
    if bad.any():
        res.passed = False
        res.reasons.append(f"{int(bad.sum())} pixels differ")


def _statistics(res: StageResult, diff, dmax, lsb, counted, hidden, amb, profile) -> None:
    """The counted pixels' metrics (max, RMSE, PSNR, the shares within 2/255 and beyond the
    tolerance, the departing pixels) and what the mask hid."""
    if res.counted_pixels:
        res.max_abs = float(dmax[counted].max())
        sq = diff[counted]
        mse = float(np.mean(sq * sq))
        res.rmse = math.sqrt(mse)
        # zero error: inf ("identical"); a non-finite error: -inf, never log10(0)
        res.psnr = math.inf if mse == 0 else (10.0 * math.log10(1.0 / mse) if math.isfinite(mse) else -math.inf)
        eps = 1e-6
        res.share_within_2 = float(np.mean(lsb[counted] <= 2.0 + eps))
        clear = counted & ~amb
        res.share_within_2_unambiguous = float(np.mean(lsb[clear] <= 2.0 + eps)) if clear.any() else 1.0
        if not profile.exact:
            res.share_beyond = float(np.mean(lsb[counted] > profile.tolerance + eps))
        res.departing_pixels = int((lsb[counted] > diagnose.DEPART + eps).sum())
    if hidden.any():  # not judged, but reported: what the mask hid, and its worst
        res.masked_max_abs = float(dmax[hidden].max())
        res.masked_beyond = int((lsb[hidden] > profile.tolerance + 1e-6).sum())


def _flip_metrics(res: StageResult, v: _Values, counted) -> None:
    """FLIP's mean and percentiles over the counted pixels (none without flip-evaluator)."""
    # uncounted pixels (outside the domain, masked) take the reference's value, so that
    # FLIP's spatial filters do not spread their differences onto counted neighbours
    fm = _flip(np.clip(v.rf, 0, 1), np.clip(np.where(counted[..., None], v.tf, v.rf), 0, 1))
    if fm is not None:
        vals = fm[counted]
        res.flip_mean = float(vals.mean())
        res.flip_p95 = float(np.percentile(vals, 95))
        res.flip_p99 = float(np.percentile(vals, 99))


def _profile_verdict(res: StageResult, profile) -> None:
    """A tolerance profile's limits: the share beyond the tolerance, FLIP's mean and p99."""
    if res.share_beyond > profile.max_share_beyond:
        res.passed = False
        res.reasons.append(
            f"{100 * res.share_beyond:.3g}% of pixels beyond {profile.tolerance}/255 (limit {100 * profile.max_share_beyond:.3g}%)"
        )
    if profile.flip_mean_max is not None and res.flip_mean is not None and res.flip_mean > profile.flip_mean_max:
        res.passed = False
        res.reasons.append(f"FLIP mean {res.flip_mean:.4f} > {profile.flip_mean_max}")
    if profile.flip_p99_max is not None and res.flip_p99 is not None and res.flip_p99 > profile.flip_p99_max:
        res.passed = False
        res.reasons.append(f"FLIP p99 {res.flip_p99:.4f} > {profile.flip_p99_max}")


RANGE_SLACK = 1.0 / 255.0  # a float target may overshoot its nominal range by rounding; one 8-bit step


def value_range(name: str, kind: str, ref: np.ndarray, ref_png: bool = False) -> tuple[float, float]:
    """Where every value of a stage must lie, whatever the mask and the domain: colour and
    ``unit`` stages and depths in [0, 1], the wave normal in [-1, 1] (each widened to the
    reference's own values, and by ``RANGE_SLACK``); other data stages (coordinates, offsets)
    within the reference's values widened by their own span on each side. A masked pixel need
    not match, but a value outside this range is no edge disagreement: it fails the stage."""
    stage = BY_NAME.get(name)
    rv = ref.astype(np.float64) / (255.0 if ref_png else 1.0)
    rv = rv[np.isfinite(rv)]
    rlo, rhi = (float(rv.min()), float(rv.max())) if rv.size else (0.0, 1.0)
    nominal = None
    if kind in ("color", "unit") or (stage is not None and stage.preview == "depth"):
        nominal = (0.0, 1.0)
    elif stage is not None and stage.preview == "vector":
        nominal = (-1.0, 1.0)
    if nominal is not None:
        return min(nominal[0], rlo) - RANGE_SLACK, max(nominal[1], rhi) + RANGE_SLACK
    span = max(rhi - rlo, RANGE_SLACK)
    return rlo - span, rhi + span


def _check_value_range(res: StageResult, name, kind, r, t, ref_png, test_png, bad_px) -> None:
    """Fail ``res`` for any finite value of TEST outside ``value_range`` (every pixel: masked,
    outside the domain or counted); it decides even where the kind only reports, as a
    non-finite value does."""
    lo, hi = value_range(name, kind, r, ref_png)
    res.value_range = [lo, hi]
    tv = t.astype(np.float64) / (255.0 if test_png else 1.0)
    with np.errstate(invalid="ignore"):
        out = ((tv < lo) | (tv > hi)).any(axis=2) & ~bad_px
    n = int(out.sum())
    res.outside_range_pixels = n
    if n:
        vals = tv[out]
        vals = vals[(vals < lo) | (vals > hi)]
        worst = float(vals[np.argmax(np.abs(vals))])
        res.gated = True
        res.passed = False
        res.reasons.append(f"{n} pixels outside the stage's values [{lo:.4g}, {hi:.4g}] (worst {worst:.4g})")




# --------------------------------------------------------------------------- folders and images


def water_domains(water) -> dict[str, np.ndarray]:
    """Each stage's domain from the REFERENCE's water mask (None: every pixel): the water
    stages count its water pixels, ``scene`` the others. Never from TEST's: a port whose
    ``water_mask`` says "water everywhere" would take ``scene``'s whole domain away (and "no
    water" the water stages'); where the port's water differs, ``water_mask`` and ``final``
    (whose domain is every pixel) are judged, and ``scene`` is judged at its own pixels."""
    if water is None:
        return {}
    water = np.asarray(water) > 0
    return {**{n: water for n in WATER_STAGES}, "scene": ~water}


def _domains(ref_dir: Path, manifest: dict) -> dict[str, np.ndarray]:
    if "water_mask" not in manifest["stages"]:
        return {}
    return water_domains(_load_npy(ref_dir / manifest["stages"]["water_mask"]["npy"]))


def judging(ref_dir: Path, manifest: dict, edge_masked: bool):
    """(edge masks, domains) by stage name: where each stage of a REFERENCE folder is judged
    (its domain minus its mask), all of it from the reference (``compare_dirs``, and the
    probe's "not judged here" notes); CompareError for a kit whose arrays are inconsistent."""
    try:
        masks = kit_masks(ref_dir, manifest) if edge_masked else {}
        return masks, _domains(ref_dir, manifest)
    except CompareError:
        raise
    except (KeyError, TypeError, IndexError, ValueError) as e:
        raise CompareError(f"REFERENCE: {ref_dir} is not a consistent kit (manifest.json or the arrays it names: "
                           f"{type(e).__name__} {e})") from None


def is_kit(folder: Path) -> bool:
    """Whether a REFERENCE folder is read as a port kit (its manifest.json; a folder that is
    neither is refused as a kit that lacks one), not as a stage folder."""
    return not is_stage_folder(folder)


def _reference_manifest(ref_dir: Path) -> dict:
    """What a REFERENCE folder holds: a kit's manifest, or for a stage folder (``render
    --stages``) one that names its ``.npy`` stages and no passes (so no edge mask)."""
    if is_kit(ref_dir):
        return _kit_manifest(ref_dir)
    names = diagnose.pipeline_order(p.stem for p in sorted(ref_dir.glob("*.npy")))
    if not names:
        raise CompareError(f"REFERENCE: {ref_dir} is a stage folder without .npy stages (render --stages "
                           "--format npy or both writes them)")
    return dict(stages={n: dict(npy=f"{n}.npy", kind=BY_NAME[n].kind if n in BY_NAME else "data") for n in names},
                passes=[])


def _kit_manifest(ref_dir: Path) -> dict:
    """The kit's manifest, with the part every comparison reads checked (CompareError otherwise)."""
    path = ref_dir / "manifest.json"
    try:
        manifest = load_manifest(ref_dir)
    except AttributeError:  # JSON, but not an object
        raise CompareError(f"{path}: not a softpond port kit (not a JSON object)") from None
    st = manifest.get("stages")
    if not (isinstance(st, dict) and st and all(isinstance(v, dict) and isinstance(v.get("npy"), str) for v in st.values())):
        raise CompareError(f"{path}: malformed: 'stages' must name every stage's 'npy' file")
    return manifest


def kit_files(ref_dir: Path) -> frozenset:
    """(device, inode) of every file of the kit folder: a TEST file that is one of them (through
    a symbolic link, a hard link or a path into the kit) would compare the kit with itself."""
    ids = set()
    for root, _, files in os.walk(ref_dir):
        for f in files:
            try:
                st = os.stat(os.path.join(root, f))
            except OSError:
                continue
            ids.add((st.st_dev, st.st_ino))
    return frozenset(ids)


def refuse_kit_file(test_path: Path, ref_dir: Path, ids: frozenset) -> None:
    """CompareError when ``test_path`` resolves (``realpath``, or its inode) to a file of the kit."""
    real = Path(os.path.realpath(test_path))
    try:
        st = os.stat(real)
        same = (st.st_dev, st.st_ino) in ids
    except OSError:
        same = False
    if same or Path(os.path.realpath(ref_dir)) in real.parents:
        raise CompareError(f"TEST: {test_path} is a file of the REFERENCE kit (-> {real}): nothing would be compared")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.samefile(b)
    except OSError:
        return False


def _check_reference(path: Path, ref: np.ndarray, eight_bit: bool) -> None:
    if not eight_bit:
        bad = int((~np.isfinite(_as_hwc(ref)).all(axis=2)).sum())
        if bad:
            raise CompareError(f"{path}: the reference has {bad} non-finite pixels: a reference must be finite")


def compare_dirs(ref_dir, test_dir, profile: Profile, *, stages=None, heatmap_dir=None, flip=True, edge=True,
                 arrays=None):
    """A kit (or a stage folder) against a port's output, stage by stage -> (results by stage,
    stages not in TEST).

    Every input is read and checked before anything is compared (CompareError: exit 2). A
    deciding stage missing from TEST is a failing result; a stage that only reports is listed
    in ``missing``. ``arrays`` (a dict), when given, receives per stage (reference, test or
    None, heat or None): what the HTML report shows (``report.compare_html``).
    """
    ref_dir, test_dir = Path(ref_dir), Path(test_dir)
    manifest = _reference_manifest(ref_dir)
    kinds = {n: v.get("kind") or (BY_NAME[n].kind if n in BY_NAME else "data") for n, v in manifest["stages"].items()}
    names = list(manifest["stages"]) if stages is None else list(dict.fromkeys(stages))
    unknown = [n for n in names if n not in manifest["stages"]]
    if unknown:
        raise CompareError(f"--stages: {', '.join(unknown)} not in the reference kit (has {', '.join(manifest['stages'])})")
    if not any(kinds[n] in profile.gate for n in names):
        raise CompareError(f"--stages: none of {', '.join(names)} decides under profile {profile.name} "
                           f"(kinds {', '.join(profile.gate)}): add one, or pass --gate-all")
    refs, tests, missing = {}, {}, []
    own = kit_files(ref_dir)
    for name in names:
        rp = ref_dir / manifest["stages"][name]["npy"]
        refs[name] = (rp, *_read_image(rp))
        _check_reference(*refs[name])
        tp = _stage_file(test_dir, name)
        if tp is None:
            missing.append(name)
            continue
        if _same_file(rp, tp):
            raise CompareError(f"TEST: {tp} is the REFERENCE's own file: nothing would be compared")
        refuse_kit_file(tp, ref_dir, own)
        tests[name] = (tp, *_read_image(tp, like=refs[name][:2]))  # its shape checked before its data is read
    if not tests:
        raise CompareError(f"TEST: {test_dir} has none of the reference's stages (stages/<name>.npy or .png)")
    masks, domains = judging(ref_dir, manifest, profile.edge_mask and edge)
    alternatives = {} if profile.exact else kit_alternatives(ref_dir, manifest, {n: refs[n] for n in tests})
    for what, by_name in (("edge mask", masks), ("water mask", domains)):
        for name in tests:
            if name in by_name and np.shape(by_name[name]) != refs[name][1].shape[:2]:
                raise CompareError(f"REFERENCE: {ref_dir}: the {what} for {name} is {list(np.shape(by_name[name]))}, "
                                   f"the stage {list(refs[name][1].shape[:2])}")
    results = {}
    for name in names:
        rp, ref, ref8 = refs[name]
        if name not in tests:
            if arrays is not None:
                arrays[name] = (ref, None, None)
            if kinds[name] in profile.gate:
                results[name] = StageResult(name=name, kind=kinds[name], shape=list(ref.shape), passed=False,
                                            note="not in TEST (stages/<name>.npy or .png)",
                                            reasons=["a deciding stage is missing"])
            continue
        tp, test, test8 = tests[name]
        res, heat = compare_arrays(name, ref, test, profile, kind=kinds[name], ref_png=ref8, test_png=test8,
                                   domain=domains.get(name), mask=masks.get(name), flip=flip,
                                   alternative=alternatives.get(name))
        results[name] = res
        if arrays is not None:
            arrays[name] = (ref, test, heat)
        if heatmap_dir is not None and heat is not None:
            write_png(Path(heatmap_dir) / f"{name}_diff.png", heatmap_rgb(heat, max(profile.tolerance, 1)))
    return results, missing


def compare_images(ref_path, test_path, profile: Profile, *, heatmap=None, flip=True, arrays=None):
    ref_path, test_path = Path(ref_path), Path(test_path)
    if _same_file(ref_path, test_path):
        raise CompareError(f"TEST: {test_path} is the REFERENCE itself: nothing would be compared")
    ref, rpng = _read_image(ref_path)
    _check_reference(ref_path, ref, rpng)
    test, tpng = _read_image(test_path, like=(ref_path, ref))
    name = ref_path.stem
    kind = BY_NAME[name].kind if name in BY_NAME else "color"
    if kind != "color" and (rpng or tpng):
        kind = "color"
    res, heat = compare_arrays(name, ref, test, profile, kind=kind, ref_png=rpng, test_png=tpng, flip=flip)
    res.gated = True  # one image: it is the verdict
    if arrays is not None:
        arrays[name] = (ref, test, heat)
    if heatmap is not None and heat is not None:
        write_png(heatmap, heatmap_rgb(heat, max(profile.tolerance, 1)))
    return {name: res}, []


def _whole_number(value) -> int | None:
    """``value`` as an int when it is a whole number (an int, a NumPy integer, a float such as
    2.0), else None (bool, NaN, 1.5, a string)."""
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer():
        return int(value)
    return None


def resolve_profile(profile: str, *, tolerance=None, gate_all: bool = False, prefix: str = "--") -> Profile:
    """The profile named ``profile`` with ``--tolerance`` and ``--gate-all`` applied (``run``,
    ``softpond.compare_frames`` with ``prefix`` ""); CompareError naming the option.

    The tolerance is a whole number of 1/255 steps in 0..255: the colour stages are compared as
    8-bit values, so a fraction would only round to a step (1.5 would mean 1); it is refused,
    as NaN is, rather than rounded silently."""
    if not isinstance(profile, str) or profile not in PROFILES:
        raise CompareError(f"{prefix}profile: expected one of {', '.join(PROFILES)}, got {profile!r}")
    prof = PROFILES[profile]
    if gate_all:
        prof = replace(prof, gate=("color", "unit", "data"))
    if tolerance is not None:
        if prof.exact:
            raise CompareError(f"{prefix}tolerance: the exact profile has none")
        k = _whole_number(tolerance)
        if k is None or not 0 <= k <= 255:
            raise CompareError(f"{prefix}tolerance: expected a whole number of 1/255 steps in 0..255, got {tolerance!r}")
        prof = replace(prof, tolerance=k)
    return prof


def run(reference, test, profile="gpu-8bit", *, tolerance=None, stages=None, heatmap=None, flip=True, edge=True,
        gate_all=False, arrays=None):
    """Compare -> report dict (``passed``, ``stages``: name -> StageResult as dict, ``missing``);
    ``arrays``: a dict to receive each stage's (reference, test, heat) arrays (``compare_dirs``)."""
    prof = resolve_profile(profile, tolerance=tolerance, gate_all=gate_all)
    if stages is not None and not list(stages):
        raise CompareError("--stages: no stage named")
    ref, tst = Path(reference), Path(test)
    for p, what in ((ref, "REFERENCE"), (tst, "TEST")):
        if not p.exists():
            raise CompareError(f"{what}: {p} does not exist")
    if ref.is_dir() != tst.is_dir():
        raise CompareError("REFERENCE and TEST must both be images or both be folders")
    if ref.is_dir() and _same_file(ref, tst):
        raise CompareError(f"TEST: {tst} is the REFERENCE folder itself: nothing would be compared")
    if heatmap is not None:
        hm = Path(heatmap)
        if ref.is_dir() and hm.exists() and not hm.is_dir():
            raise CompareError(f"--heatmap: {hm} is a file; comparing folders it names the folder the heat-maps go to")
        if ref.is_dir():
            try:
                hm.mkdir(parents=True, exist_ok=True)  # now, not after the comparison: an unwritable place is bad input
            except OSError as e:
                raise CompareError(f"--heatmap: {hm}: cannot create the folder ({e.strerror or e})") from None
        if not ref.is_dir() and hm.is_dir():
            raise CompareError(f"--heatmap: {hm} is a folder; comparing two images it names the PNG to write")
        remove_debris_in(hm if ref.is_dir() else hm.parent)  # what a killed run's writes left there
    kind = "image" if not ref.is_dir() else ("kit" if is_kit(ref) else "stage folder")
    if ref.is_dir():
        results, missing = compare_dirs(ref, tst, prof, stages=stages, heatmap_dir=heatmap, flip=flip, edge=edge,
                                        arrays=arrays)
    else:
        for p, what in ((ref, "REFERENCE"), (tst, "TEST")):
            if p.suffix not in (".png", ".npy"):
                raise CompareError(f"{what}: {p} is not a .png or .npy image")
        if stages:
            raise CompareError("--stages: only for folders")
        results, missing = compare_images(ref, tst, prof, heatmap=heatmap, flip=flip, arrays=arrays)
    report = dict(
        reference=str(ref), test=str(tst), profile=asdict(prof),
        reference_kind=kind, edge_mask=bool(prof.edge_mask and edge and kind == "kit"),
        flip_available=_flip_available(), passed=all(r.passed for r in results.values() if r.gated),
        stages={n: asdict(r) for n, r in results.items()}, missing=missing,
    )
    # the stage that locates the bug; between two of softpond's own stage folders (a change to
    # softpond or a scene, not a port) without a port's troubleshooting
    hints = not (kind == "stage folder" and is_stage_folder(tst))
    report["first_failing"] = diagnose.first_failing(report, hints=hints)
    report["first_departing"] = diagnose.first_departing(report, hints=hints)  # far outside a quiet stage's noise
    return report


def _flip_available() -> bool:
    try:
        import flip_evaluator  # noqa: F401
    except ImportError:
        return False
    return True


def format_report(report: dict) -> str:
    p = report["profile"]
    head = (f"softpond compare: {report['reference']} vs {report['test']}, profile {p['name']}"
            + ("" if p["exact"] else f" (tolerance {p['tolerance']}/255, <= {100 * p['max_share_beyond']:g}% beyond"
               f", edge mask {'on' if report['edge_mask'] else 'off'}, FLIP {'on' if report['flip_available'] else 'not installed'})"))
    cols = (f"{'stage':<16} {'kind':<5} {'pixels':>7} {'masked':>7} {'max|d|':>9} {'RMSE':>9} {'PSNR':>6} {'>k':>7} "
            f"{'<=2/255':>8} {'FLIP mean/p95/p99':>19} {'ambiguous, accepted':>19}  result")
    lines = [head]
    if "first_failing" in report:
        lines.append(diagnose.headline(report["first_failing"], report["passed"], report.get("first_departing")))
    lines.append(cols)
    for n, r in report["stages"].items():
        if r["note"]:
            fail = "" if r["passed"] or not r["gated"] else "  FAIL: " + "; ".join(r["reasons"])
            lines.append(f"{n:<16} {r['kind']:<5} {r['note']}{fail}")
            continue
        flip = "-" if r["flip_mean"] is None else f"{r['flip_mean']:.3f}/{r['flip_p95']:.3f}/{r['flip_p99']:.3f}"
        maxd = f"{r['max_abs'] * 255:.1f}/255" if r["kind"] != "data" else f"{r['max_abs']:.2e}"
        masked = f"{100 * r['masked_pixels'] / max(r['domain_pixels'], 1):.1f}%"
        psnr = f"{r['psnr']:.1f}" if math.isfinite(r["psnr"]) else ("inf" if r["psnr"] > 0 else "-inf")
        verdict = "pass" if r["passed"] else "FAIL: " + "; ".join(r["reasons"])
        if not r["gated"]:
            verdict = "(info) " + ("within" if r["passed"] else "beyond: " + "; ".join(r["reasons"]))
        lines.append(f"{n:<16} {r['kind']:<5} {r['counted_pixels']:>7} {masked:>7} {maxd:>9} {r['rmse']:>9.2e} {psnr:>6} "
                     f"{100 * r['share_beyond']:>6.2f}% {100 * r['share_within_2']:>7.2f}% {flip:>19} "
                     f"{ambiguous_cell(r):>19}  {verdict}")
    lines += masked_lines(report)
    if report["missing"]:
        lines.append(f"not in TEST (not compared): {', '.join(report['missing'])}")
    gated = sum(r["gated"] for r in report["stages"].values())
    compared = sum(not r["note"] for r in report["stages"].values())
    lines.append(f"result: {'PASS' if report['passed'] else 'FAIL'} ({compared} stages compared, "
                 f"{gated} decide: kinds {', '.join(p['gate'])})")
    return "\n".join(lines)


def masked_lines(report: dict) -> list[str]:
    """What the edge mask hid, per stage that masks any pixel: not judged, but shown with its worst."""
    lines = []
    for n, r in report["stages"].items():
        if r["note"] or not r["masked_pixels"]:
            continue
        worst = f"{r['masked_max_abs'] * 255:.1f}/255" if r["kind"] != "data" else f"{r['masked_max_abs']:.2e}"
        lines.append(f"masked (not judged) {n}: {r['masked_pixels']} pixels "
                     f"({100 * r['masked_pixels'] / max(r['domain_pixels'], 1):.1f}% of its domain), worst {worst}, "
                     f"{r['masked_beyond']} beyond {report['profile']['tolerance']}/255")
    return lines


def _json_safe(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
    if isinstance(o, dict):
        return {k: _json_safe(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_json_safe(v) for v in o]
    return o


def error_json(reference, test, error: str) -> str:
    """The JSON of a comparison that could not be made (exit 2): CI loops that write ``--json``
    to a file per case keep a valid file naming the error (docs/porting.md, "Exit codes").
    ``reference``/``test`` None (null): a usage error, before the arguments were read."""
    return json.dumps(dict(reference=None if reference is None else str(reference),
                           test=None if test is None else str(test), passed=False, exit_code=2, error=error,
                           stages={}, missing=[], first_failing=None, first_departing=None), indent=1)


def usage_json(argv, message: str) -> str | None:
    """``error_json`` for a usage error (argparse's) when the command line asks for ``--json``
    (or an abbreviation argparse accepts): the docs promise the JSON object for every exit 2."""
    if not any(a == "--json" or (len(a) > 3 and "--json".startswith(a)) for a in argv):
        return None
    return error_json(None, None, message)


def cmd_compare(args) -> int:
    if not args.json:
        return _cmd_compare(args)
    try:
        return _cmd_compare(args)
    except (ValueError, OSError) as e:  # what cli.main turns into exit 2, with the same one line
        print(error_json(args.reference, args.test, str(e).splitlines()[0] if str(e) else type(e).__name__))
        raise


def main_pass_size(manifest: dict) -> tuple[int, int] | None:
    """(width, height) of a kit's main pass, where ``--probe`` X, Y lie (with ``supersample`` k
    it is k times the output ``size``, as ``render --probe`` takes them); None when the manifest
    says neither."""
    for p in manifest.get("passes") or ():
        t = p.get("target") if isinstance(p, dict) and p.get("name") == "main" else None
        if isinstance(t, dict) and all(isinstance(t.get(k), int) for k in ("width", "height")):
            return t["width"], t["height"]
    size = manifest.get("size")
    return tuple(size) if isinstance(size, list) and len(size) == 2 else None


def _cmd_compare(args) -> int:
    stages = None if args.stages is None else [s.strip() for s in args.stages.split(",") if s.strip()]
    # the stages' arrays as compared, for the report and the probe (which reads no other file)
    arrays = {} if args.probe is not None or args.html is not None else None
    if args.probe is not None:  # checked before anything is compared
        from ..probe import parse_xy

        ref = Path(args.reference)
        if not ref.is_dir():
            raise CompareError("--probe: only for a kit and a port's output (folders)")
        if not is_kit(ref):
            raise CompareError(f"--probe: REFERENCE {ref} is a stage folder; the probe re-renders a kit's case "
                               "(softpond export CASE DIR), or use softpond render --probe")
        args.probe_xy = parse_xy(args.probe)
        size = main_pass_size(_kit_manifest(ref))
        if size is not None and not (args.probe_xy[0] < size[0] and args.probe_xy[1] < size[1]):
            raise CompareError(f"--probe: {args.probe} is outside the kit's {size[0]}x{size[1]} main pass "
                               f"(X < {size[0]}, Y < {size[1]})")
    html_path = None
    if args.html is not None:  # checked before anything is compared
        from . import report as html_report

        try:
            html_path = html_report.check_html_target(args.html)
        except ValueError as e:
            raise CompareError(str(e)) from None
    report = run(args.reference, args.test, args.profile, tolerance=args.tolerance, stages=stages,
                 heatmap=args.heatmap, flip=not args.no_flip, edge=not args.no_edge_mask, gate_all=args.gate_all,
                 arrays=arrays)
    if html_path is not None:
        command = (f"softpond compare {args.reference} {args.test} --probe X,Y"
                   if report["reference_kind"] == "kit" else None)
        html_report.write_report(html_path, html_report.compare_html(
            report, html_report.compare_images_for(report, arrays),
            html_report.probe_values(arrays, command) if Path(args.reference).is_dir() else None))
    probe_text = None
    if args.probe is not None:
        probe_text = _probe(args, report, arrays)
    if args.json:
        print(json.dumps(_json_safe(report), indent=1, allow_nan=False))  # inf as "inf": JSON has no NaN
    else:
        print(format_report(report))
        if probe_text:
            print(probe_text)
    return 0 if report["passed"] else 1


def _kit_probe(kit: Path, manifest: dict, xy):
    """The probe of the frame a kit holds (``softpond.probe.probe``): its case re-rendered at
    the kit's time and size; with the stages where the kit's own values at the pixel differ from
    the re-render's (a kit made by another softpond version, or edited)."""
    from .. import probe
    from ..framesetup import frame_setup
    from .export import resolve_case

    case = manifest.get("case")
    try:
        scene, t, label = resolve_case(str(case), manifest.get("time"), tuple(manifest["size"]))
    except (ValueError, OSError, KeyError, TypeError) as e:
        raise ValueError(f"--probe: the kit's case {case!r} cannot be rendered here: {str(e).splitlines()[0]}") from None
    p = probe.probe(frame_setup(scene, t, stages=True), xy, case=label)
    stale = []
    for name, info in manifest.get("stages", {}).items():
        if name in p.stages:
            try:
                kit_val = np.load(kit / info["npy"], mmap_mode="r")
            except (OSError, ValueError):
                continue
            at = probe.stage_at(p, name)
            if kit_val.shape[:2] != probe.shape_of(p, name) or not np.array_equal(np.atleast_1d(kit_val[at]),
                                                                                   p.stages[name]):
                stale.append(name)
    return p, stale


def _probe(args, report: dict, arrays: dict) -> str:
    """``--probe X,Y``: the pixel's whole computation (``softpond.probe``) with the port's value
    beside each stage it wrote and compare read (``arrays``: ``--stages`` leaves the others
    unread), and where compare does not judge that stage at the pixel, why (the reference's
    domain, the edge mask); into ``report["probe"]`` too (the JSON's)."""
    from .. import probe

    kit = Path(args.reference)
    manifest = _kit_manifest(kit)
    p, stale = _kit_probe(kit, manifest, args.probe_xy)
    port = {name: _as_hwc(test) for name, (_, test, _) in arrays.items() if test is not None}
    masks, domains = judging(kit, manifest, report["edge_mask"])
    judged = {n: (domains.get(n), masks.get(n)) for n in port}
    report["probe"] = dict(x=p.x, y=p.y, case=p.case, stale_kit_stages=stale, rows=probe.probe_json(p, port, judged))
    text = probe.format_probe(p, port, judged)
    if stale:
        text += (f"\nnote: the kit's {', '.join(stale)} at this pixel differ from this softpond's render of "
                 f"{p.case}: the kit was made by softpond {manifest.get('softpond_version')} or edited")
    return text


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compare", help="compare two images, or a port kit with a port's output, stage by stage",
        description="Compare a port's output with softpond's: metrics per stage, a tolerance profile, exit 0 pass / 1 fail / 2 bad input.",
    )
    p.add_argument("reference", metavar="REFERENCE", help="reference image (.png/.npy) or port kit folder (softpond export)")
    p.add_argument("test", metavar="TEST", help="test image, or a port's output folder (stages/<stage>.npy or .png)")
    p.add_argument("--profile", default="gpu-8bit", choices=sorted(PROFILES), help="tolerance profile (default gpu-8bit)")
    p.add_argument("--tolerance", type=int, default=None, metavar="K", help="per-channel tolerance in 1/255 (overrides the profile's)")
    p.add_argument("--stages", default=None, help="comma-separated stages to compare (default: all in both)")
    p.add_argument("--heatmap", default=None, metavar="PATH", help="write diff heat-maps: a PNG for images, a folder for folders")
    p.add_argument("--no-edge-mask", action="store_true", help="count the pixels next to geometric edges too")
    p.add_argument("--no-flip", action="store_true", help="skip FLIP even when flip-evaluator is installed")
    p.add_argument("--gate-all", action="store_true", help="let every stage decide, not only the profile's kinds")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--probe", default=None, metavar="X,Y",
                   help="also print pixel X,Y's whole computation (softpond.probe) with the port's value beside "
                        "each stage it wrote")
    p.add_argument("--html", default=None, metavar="REPORT.html",
                   help="also write a self-contained HTML report: images side by side, a toggle, the metrics")
    p.set_defaults(func=cmd_compare)
    p.usage_json = usage_json  # cli.main: a usage error under --json prints the JSON object too


def compare_frames(a, b, profile: str = "gpu-8bit", *, stages=None, tolerance=None, flip: bool = True,
                   gate_all: bool = False) -> dict:
    """``softpond compare`` of frame ``b`` (the test) against frame ``a`` (the reference): the
    report dict of ``softpond compare --json`` (``passed``; ``stages``: per stage ``max_abs``,
    ``rmse``, ``psnr``, ``share_beyond``, ``share_within_2``, FLIP, ...; ``missing``: stages of
    ``a`` that ``b`` lacks), without the edge mask (module docstring). ``stages``: names to
    compare (default: every stage both frames have); ``profile``, ``tolerance``, ``flip``,
    ``gate_all`` as the command's options: ``tolerance`` a whole number of 1/255 steps in
    0..255 (1.5 or NaN is a ValueError naming it, never rounded). The domains are frame ``a``'s:
    ``b``'s own ``water_mask`` never moves where its stages are judged."""
    from ..frametools import frame_stage

    for frame, which in ((a, "a"), (b, "b")):
        if not isinstance(getattr(frame, "stages", None), dict):
            raise TypeError(f"compare_frames: {which}: expected a frame (softpond.render's), got {type(frame).__name__}")
    prof = resolve_profile(profile, tolerance=tolerance, gate_all=gate_all, prefix="")
    names = [n for n in a.stages if n in b.stages] if stages is None else list(dict.fromkeys(stages))
    for n in names:
        frame_stage(a, n)
    missing = [n for n in (a.stages if stages is None else names) if n not in b.stages]
    names = [n for n in names if n in b.stages]
    if not names:
        raise CompareError("compare_frames: the frames have no stage in common")
    domains = water_domains(a.stages.get("water_mask"))  # frame a's, the reference's, only
    results = {}
    for n in names:
        _check_reference(f"frame a: {n}", a[n], False)
        res, _ = compare_arrays(n, a[n], b[n], prof, domain=domains.get(n), flip=flip)
        results[n] = res
    return dict(reference="frame a", test="frame b", profile=asdict(prof), edge_mask=False,
                flip_available=_flip_available(), passed=all(r.passed for r in results.values() if r.gated),
                stages={n: asdict(r) for n, r in results.items()}, missing=missing)
