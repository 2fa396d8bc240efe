"""Stress cases and the invariants every one of them must keep (docs/stability.md).

A ``Case`` is one hostile frame: a camera placed where renderers break (exactly on the water
plane, 1e-6 above or below it, straight down or up, parallel to the water, inside the terrain,
anywhere), extreme shader parameters (ripple scale 0..1, refract power 0..1000, bias -10..10,
specular power 0..1e4, time up to +-1e7 s), the whole scene scaled by 1e-3..1e5, near/far
ratios up to 1e7, 1x1 and non-power-of-two textures and render targets, plus raster-level
geometry: degenerate and sliver triangles, vertices at w = 0 and behind the eye.

``make_case(pick)`` draws a case from a *picker* (``choice``/``uniform``/``integer``), so the
same distribution serves the long run (``RandomPicker`` over numpy, ``scripts/stress.py``) and
hypothesis (a picker over ``st.data()`` in ``tests/test_stress.py``, which shrinks).
``check_case(case)`` renders it and returns what failed:

- no exception except the documented ValueErrors (``DOCUMENTED_ERRORS``), and those only
  where the input calls for them;
- no NaN or Inf in any stage; final colour and depths within [0, 1];
- Fresnel weight within [0, 1] (and 0 off the water);
- reflection symmetric about the plane: the mirror applied twice is the identity, a point at
  height d above the plane lands d below it;
- watertight coverage of the case's own clip-space water grid (no pixel twice across a shared
  edge, no gap inside its outline; where 24.8 snapping folds edge-on slivers onto each other,
  as a GPU's would, the pixels are counted in ``CaseResult.folded``), clip complementarity of the case's terrain against its water plane (Vulkan's
  criterion: p and -p cover the unclipped pixels exactly once), and the same on a planar grid
  with zero-width and sliver columns crossing w = 0 and on a soup of degenerate triangles;
- barycentrics of covered pixels, in every pass of the frame and every raster check, finite and
  within [-eps, 1 + eps] (``BARY_EPS``, the bound the rasterizer guarantees by construction);
  raster statistics that add up.

Failures of a check named in ``KNOWN_ISSUES`` are core bugs with a strict-xfail test and a
proposed fix (docs/stability.md); they are counted apart so the long run stays usable while
the fix is pending.

``precision(frame, scene, time)`` is the float64 study: the water shader's formulas and the
rasterizer's barycentrics and depth evaluated in float64 from the same per-pixel inputs,
compared with the float32 stages (a report, never a golden: numpy float64 is fine here).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field

import numpy as np

from .. import linalg
from ..passes import camera_matrices, fragments, water_plane_world
from ..raster import rasterize
from ..raster.clip import MAX_POLY, clip_polygon, fixed_planes
from ..raster.rasterize import BARY_EPS as RASTER_BARY_EPS
from ..pipeline import override_section, render
from ..scene import default_scene
from ..scene.model import Camera, Material, Scene
from ..scene.terrain import height_at
from ..texture import Texture, sample

# The ValueErrors a valid-looking stress input may legitimately end with, by reason.
DOCUMENTED_ERRORS = {
    "up_parallel": re.compile(r"^scene\.camera\.up: expected a vector not parallel to target - eye, got "),
}
# Checks that fail because of a core bug (strict-xfail test + proposed fix in docs/stability.md).
KNOWN_ISSUES: dict[str, str] = {}  # none open: the five found so far are fixed (docs/stability.md)
# Every covered pixel's b0, b1 and 1 - b0 - b1 must lie in [-BARY_EPS, 1 + BARY_EPS] (about 0.0101;
# raster.rasterize guarantees it for any input, docs/stability.md "Bounded barycentrics").
BARY_EPS = RASTER_BARY_EPS

WATER_H = 2.0  # the default scene's water height (unit scale)
CAMERAS = ("anywhere", "on_plane", "above_eps", "below_eps", "down", "up", "parallel", "inside_terrain")
TEXTURE_KINDS = ("default", "1x1", "npot", "flat_zero", "cancel")
NPOT_SIZES = ((1, 7), (5, 1), (3, 3), (17, 9), (33, 65), (100, 37))


# ------------------------------------------------------------------------------------ cases


class RandomPicker:
    """The picker interface over a numpy Generator (``make_case`` draws through it)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def choice(self, options):
        return options[int(self.rng.integers(len(options)))]

    def uniform(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def integer(self, lo: int, hi: int) -> int:
        return int(self.rng.integers(lo, hi + 1))


@dataclass(frozen=True)
class Case:
    """One stress frame: the default pond scaled by ``scale`` with ``settings`` applied.

    ``settings`` are fields of the scene model by the names ``render()`` takes as overrides
    (``eye``, ``near``, ``size``, ``refract_power``, ``direction`` of the light, the water's
    ``material``, ...; ``pipeline.override_section`` says whose each is), in world coordinates
    that are final (already scaled). They are not checked when the scene is built: ``render``
    checks them as it checks any scene (``scene.validate.check_scene``), which is what a stress
    case tests. The other fields say what the stress tool makes itself: the camera's kind, the
    textures, the expected error.
    """

    index: int
    camera: str  # the kind of camera placement (CAMERAS), "demo" for the default one
    scale: float
    time: float
    settings: dict = field(default_factory=dict, hash=False)
    wave_maps: str = "default"  # TEXTURE_KINDS
    material_maps: str = "default"  # "default", "1x1", "npot"
    bias_map: bool = False
    texture_seed: int = 0
    expect_error: str | None = None  # a key of DOCUMENTED_ERRORS the input must raise

    def describe(self) -> str:
        return (f"case {self.index}: camera={self.camera} scale={_show(self.scale)} time={_show(self.time)} "
                + " ".join(f"{k}={_show(v)}" for k, v in self.settings.items())
                + f" textures={self.wave_maps}/{self.material_maps}" + (" bias_map" if self.bias_map else ""))


def _show(v) -> str:
    """A setting as ``describe`` prints it: numbers to 6 digits, vectors in parentheses, the
    fields of a settings object that differ from its defaults."""
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, tuple):
        return "(" + ", ".join(_show(x) for x in v) + ")"
    if dataclasses.is_dataclass(v):
        own = type(v)()
        return "{" + ", ".join(f"{f.name}={_show(getattr(v, f.name))}" for f in dataclasses.fields(v)
                               if getattr(v, f.name) != getattr(own, f.name)) + "}"
    return str(v)


def _extreme(pick, lo: float, hi: float, typical: float) -> float:
    """An endpoint, a typical value, or anywhere in between (log-uniform when lo >= 0)."""
    kind = pick.choice(("lo", "hi", "typical", "uniform", "log"))
    if kind == "lo":
        return lo
    if kind == "hi":
        return hi
    if kind == "typical":
        return typical
    if kind == "log" and lo >= 0.0:
        return float(10.0 ** pick.uniform(math.log10(max(lo, hi * 1e-6)), math.log10(hi)))
    return pick.uniform(lo, hi)


def _unit_terrain_height(x: float, z: float) -> float:
    base = default_scene()
    return float(height_at(base.terrain_height, base.terrain_extent, x, z))


def _camera(pick, scale: float):
    """(kind, eye, target, up, expect_error) in scaled world coordinates."""
    kind = pick.choice(CAMERAS)
    h = WATER_H * scale
    eps = pick.choice((1e-6, 1e-6 * max(1.0, abs(h))))
    up = (0.0, 1.0, 0.0)
    expect = None
    ex, ez = pick.uniform(-60.0, 60.0) * scale, pick.uniform(-60.0, 60.0) * scale
    if kind == "anywhere":
        ex, ez = pick.uniform(-300.0, 300.0) * scale, pick.uniform(-300.0, 300.0) * scale
        eye = (ex, pick.uniform(-30.0, 100.0) * scale, ez)
    elif kind == "inside_terrain":
        r, a = pick.uniform(70.0, 125.0), pick.uniform(0.0, 2.0 * math.pi)
        x, z = r * math.cos(a), r * math.sin(a)
        below = pick.choice((1e-6, 0.01, 1.0, 5.0))
        eye = (x * scale, (_unit_terrain_height(x, z) - below) * scale, z * scale)
    elif kind in ("on_plane", "above_eps", "below_eps"):
        eye = (ex, h + {"on_plane": 0.0, "above_eps": eps, "below_eps": -eps}[kind], ez)
    elif kind == "parallel":
        eye = (ex, h + pick.choice((0.0, eps, -eps, pick.uniform(-5.0, 30.0) * scale)), ez)
    else:  # down / up
        eye = (ex, h + pick.uniform(-5.0, 40.0) * scale, ez)
    if kind in ("down", "up"):
        d = pick.uniform(0.5, 50.0) * scale * (-1.0 if kind == "down" else 1.0)
        tilt = pick.choice((0.0, 1e-6, 1e-3))
        target = (eye[0] + tilt * abs(d), eye[1] + d, eye[2])
        up = pick.choice(((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0)))
        if tilt == 0.0 and up == (0.0, 1.0, 0.0):
            expect = "up_parallel"
    elif kind == "parallel":
        target = (pick.uniform(-100.0, 100.0) * scale, eye[1], pick.uniform(-100.0, 100.0) * scale)
    else:
        aim = pick.choice(("random", "water", "down45"))
        if aim == "water":
            target = (pick.uniform(-60.0, 60.0) * scale, h, pick.uniform(-60.0, 60.0) * scale)
        elif aim == "down45":
            target = (eye[0] + 10.0 * scale, eye[1] - 10.0 * scale, eye[2] + 3.0 * scale)
        else:
            target = tuple(pick.uniform(-150.0, 150.0) * scale for _ in range(3))
        if all(t == e for t, e in zip(target, eye)):
            target = (eye[0] + scale, eye[1], eye[2])
    return kind, eye, target, up, expect


def make_case(pick, index: int = 0) -> Case:
    """Draw one stress case through ``pick`` (``RandomPicker`` or a hypothesis picker)."""
    scale = pick.choice((1.0, 1e-3, 1e5, None))
    if scale is None:
        scale = float(10.0 ** pick.uniform(-3.0, 5.0))
    kind, eye, target, up, expect = _camera(pick, scale)
    if pick.choice(("demo", "random")) == "demo":
        near, far = 1.0 * scale, 15000.0 * scale
    else:
        near = scale * 10.0 ** pick.uniform(-3.0, 1.0)
        far = near * 10.0 ** pick.choice((7.0, pick.uniform(0.3, 7.0)))
    small = pick.choice((True, False, False, False))
    side = (lambda: pick.integer(1, 9)) if small else (lambda: pick.integer(24, 96))
    size = (side(), side())
    map_size = pick.choice((None, "own"))
    if map_size == "own":
        map_size = (pick.integer(1, 96), pick.integer(1, 96))
    light = pick.choice(((0.0, -1.0, -3.0), (0.0, -1.0, 0.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0), None))
    if light is None:
        light = tuple(pick.uniform(-1.0, 1.0) for _ in range(3))
        if not any(light):
            light = (0.0, -1.0, 0.0)
    settings = {
        "eye": eye, "target": target, "up": up,
        "fov_y": pick.choice((math.pi / 4, 1e-3, 3.1, pick.uniform(0.05, 3.0))),
        "near": near, "far": far, "size": size, "map_size": map_size,
    }
    time = pick.choice((0.0, 1e7, -1e7, pick.uniform(-1e7, 1e7), pick.uniform(0.0, 10.0)))
    settings.update({  # the order of the draws is the order of the long run's streams: keep it
        "ripple_scale": (_extreme(pick, 0.0, 1.0, 0.06), _extreme(pick, 0.0, 1.0, 0.03)),
        "refract_power": _extreme(pick, 0.0, 1000.0, 2.0),
        "refract_bias": _extreme(pick, -10.0, 10.0, 0.1),
        "material": Material(spec_power=_extreme(pick, 0.0, 1e4, 200.0)),
        "direction": light,
        "murk": pick.choice((0.0, 1.0, pick.uniform(0.0, 1.0))),
        "depth_falloff": pick.choice((0.0, 0.0, pick.uniform(0.0, 10.0) / scale)),
        "distance_falloff": pick.choice((0.0, 0.0, pick.uniform(0.0, 10.0) / scale)),
        "profile": pick.choice(("paper", "luna-demo")),
        "depth": pick.choice(("d3d", "gl")),
        "clip_method": pick.choice(("user-plane", "oblique")),
        "clip_offset": pick.choice((0.0, 0.0, pick.uniform(-1.0, 1.0) * scale)),
        "map_filter": pick.choice(("nearest", "bilinear", "trilinear")),
        "wave_filter": pick.choice(("nearest", "bilinear", "trilinear")),
        "skip": pick.choice((True, False)),
        "supersample": pick.choice((1, 1, 1, 2)),
        "precision": pick.choice(("float32", "float32", "float32", "float64")),
    })
    return Case(
        index=index, camera=kind, scale=scale, time=time, settings=settings,
        wave_maps=pick.choice(TEXTURE_KINDS),
        material_maps=pick.choice(("default", "1x1", "npot")),
        bias_map=pick.choice((False, False, True)),
        texture_seed=pick.integer(0, 2**31 - 1),
        expect_error=expect,
    )


def demo_case(**changes) -> Case:
    """The default pond as a Case (scale 1, the demo camera and parameters, 64x64), with
    ``changes`` applied, each a field of ``Case`` or a setting: the base of the targeted tests."""
    own = {f.name for f in dataclasses.fields(Case)}
    settings = {"size": (64, 64), **{k: v for k, v in changes.items() if k not in own}}
    return Case(**{"index": 0, "camera": "demo", "scale": 1.0, "time": 0.0,
                   **{k: v for k, v in changes.items() if k in own}, "settings": settings})


def random_case(seed: int, index: int) -> Case:
    """Case ``index`` of the long run with seed ``seed`` (each case its own stream)."""
    return make_case(RandomPicker(np.random.default_rng([seed, index])), index)


# ------------------------------------------------------------------------------------ scenes


def _random_texture(rng, size, channels=3, name="stress") -> Texture:
    w, h = size
    return Texture(rng.uniform(0.0, 1.0, (h, w, channels)).astype(np.float32), mipmaps=True, name=name)


def _wave_maps(kind: str, rng):
    if kind == "default":
        return None, None
    if kind == "flat_zero":  # 2·0.5 - 1 = 0: a zero normal
        z = Texture(np.full((3, 5, 3), 0.5, np.float32), name="zero")
        return z, z
    size = (1, 1) if kind == "1x1" else NPOT_SIZES[int(rng.integers(len(NPOT_SIZES)))]
    a = rng.uniform(0.0, 1.0, (size[1], size[0], 3)).astype(np.float32)
    b = (np.float32(1.0) - a) if kind == "cancel" else rng.uniform(0.0, 1.0, a.shape).astype(np.float32)
    return Texture(a, name="wave0"), Texture(b, name="wave1")


def scale_mesh(mesh, s: float):
    """A new Mesh with world positions scaled by ``s`` (the cached arrays stay untouched)."""
    return dataclasses.replace(mesh, positions=(mesh.positions.astype(np.float64) * s).astype(np.float32),
                               attributes=dict(mesh.attributes))


def build_scene(case: Case) -> Scene:
    """The default pond scaled by ``case.scale``, with the case's textures and settings."""
    base = default_scene()
    s = case.scale
    rng = np.random.default_rng(case.texture_seed)
    w0, w1 = _wave_maps(case.wave_maps, rng)
    water = dataclasses.replace(
        base.water, height=base.water.height * s, spacing=base.water.spacing * s, impurity_color=(0.1, 0.3, 0.2),
        wave_map0=w0 if w0 is not None else base.water.wave_map0,
        wave_map1=w1 if w1 is not None else base.water.wave_map1,
        bias_map=_random_texture(rng, NPOT_SIZES[int(rng.integers(len(NPOT_SIZES)))], 1) if case.bias_map else None,
        bias_map_scale=float(rng.uniform(-2.0, 2.0)),
    )
    textures = dict(base.textures)
    if case.material_maps != "default":
        for name in ("sand", "grass", "rock", "stone", "clouds"):
            size = (1, 1) if case.material_maps == "1x1" else NPOT_SIZES[int(rng.integers(len(NPOT_SIZES)))]
            textures[name] = _random_texture(rng, size, 1 if name == "clouds" else 3, name)
    sections = {"water": water, "camera": base.camera, "light": base.light, "render": base.render}
    changes: dict[str, dict] = {}
    for key, value in case.settings.items():
        changes.setdefault(override_section(key), {})[key] = value
    return dataclasses.replace(
        base,
        meshes=[scale_mesh(m, s) for m in base.meshes],
        textures=textures,
        **{name: dataclasses.replace(part, **changes.get(name, {})) for name, part in sections.items()},
        terrain_height=(base.terrain_height.astype(np.float64) * s).astype(np.float32),
        terrain_extent=tuple(v * s for v in base.terrain_extent),
    )


# ------------------------------------------------------------------------------------ checks


@dataclass
class CaseResult:
    case: Case
    failures: list[tuple[str, str]] = field(default_factory=list)  # (check name, message)
    metrics: dict[str, float] = field(default_factory=dict)  # precision study: stage -> max error
    error: str | None = None  # the documented ValueError raised, if any
    folded: int = 0  # pixels two snapped slivers fold onto (inherent to 24.8 snapping)
    water_pixels: int = 0

    def fail(self, check: str, message: str) -> None:
        self.failures.append((check, message))

    @property
    def new_failures(self) -> list[tuple[str, str]]:
        return [f for f in self.failures if f[0] not in KNOWN_ISSUES]

    @property
    def known_failures(self) -> list[tuple[str, str]]:
        return [f for f in self.failures if f[0] in KNOWN_ISSUES]


def _erode(mask: np.ndarray) -> np.ndarray:
    """3x3 erosion (outside the image counts as empty)."""
    p = np.pad(mask, 1, constant_values=False)
    h, w = mask.shape
    out = np.ones_like(mask)
    for dy in range(3):
        for dx in range(3):
            out &= p[dy:dy + h, dx:dx + w]
    return out


def _outcodes(clip: np.ndarray, size, depth: str) -> np.ndarray:
    """Per vertex: outside one of the fixed planes (near, far, guard band) of ``raster.clip``."""
    d = clip.astype(np.float64)
    fp = fixed_planes(size[0], size[1], depth)
    dist = ((d[:, None, 0] * fp[:, 0] + d[:, None, 1] * fp[:, 1]) + d[:, None, 2] * fp[:, 2]) + d[:, None, 3] * fp[:, 3]
    return (dist < 0.0).any(axis=1)


def _zero_w_hazard(clip: np.ndarray, tris: np.ndarray, size, depth: str) -> np.ndarray:
    """Triangles that reach a division by w = 0 in the rasterizer (check
    ``raster_zero_division``, a core bug now fixed): a vertex at (0, 0, 0, 0), inside every fixed plane, or
    coordinates spanning more than 1e15 (the canonical edge point rounds to the far end)."""
    d = clip.astype(np.float64)
    origin = ~_outcodes(clip, size, depth) & (d[:, 3] == 0.0)
    mag = np.abs(d).max(axis=1)
    m = mag[tris]
    spread = m.max(axis=1) > 1e15 * np.maximum(m.min(axis=1), 1e-300)
    return origin[tris].any(axis=1) | spread


def _cut_length_px(clip: np.ndarray, tris: np.ndarray, plane: np.ndarray, size) -> np.ndarray:
    """Screen length (pixels) of the cut ``plane`` makes across each triangle (inf: no cut),
    from the canonical edge points as ``raster.clip.edge_plane_point`` computes them."""
    d = clip.astype(np.float64)
    dist = ((d[:, 0] * plane[0] + d[:, 1] * plane[1]) + d[:, 2] * plane[2]) + d[:, 3] * plane[3]
    inside = dist[tris] >= 0.0
    n_in = inside.sum(axis=1)
    out = np.full(tris.shape[0], np.inf)
    sel = np.flatnonzero((n_in == 1) | (n_in == 2))
    if sel.size == 0:
        return out
    lone = np.argmax(inside[sel] == (n_in[sel] == 1)[:, None], axis=1)
    pts = []
    for step in (1, 2):
        a = d[tris[sel, lone]]
        b = d[tris[sel, (lone + step) % 3]]
        # lexicographic order of the endpoints, as the rasterizer steps from the smaller one
        swap = np.zeros(sel.size, bool)
        undecided = np.ones(sel.size, bool)
        for c in range(4):
            diff = undecided & (a[:, c] != b[:, c])
            swap |= diff & (b[:, c] < a[:, c])
            undecided &= ~diff
        a, b = np.where(swap[:, None], b, a), np.where(swap[:, None], a, b)
        da = ((plane[0] * a[:, 0] + plane[1] * a[:, 1]) + plane[2] * a[:, 2]) + plane[3] * a[:, 3]
        db = ((plane[0] * b[:, 0] + plane[1] * b[:, 1]) + plane[2] * b[:, 2]) + plane[3] * b[:, 3]
        q = a + (da / (da - db))[:, None] * (b - a)
        pts.append(np.stack([(q[:, 0] / q[:, 3] + 1.0) * 0.5 * size[0], (1.0 - q[:, 1] / q[:, 3]) * 0.5 * size[1]], 1))
    length = np.hypot(*(pts[0] - pts[1]).T)
    out[sel] = np.where(np.isfinite(length), length, np.inf)
    return out


def _double_pixels(clip: np.ndarray, tris: np.ndarray, size, depth: str) -> tuple[np.ndarray, np.ndarray]:
    """(covered, covered twice) masks, by halving the triangle set until each half is single."""
    vis, st = _fragments(clip, tris, size, depth, "none")
    covered = vis.tri_id >= 0
    if st.pixels_written == covered.sum() or tris.shape[0] < 2:
        return covered, np.zeros_like(covered)
    h = tris.shape[0] // 2
    ca, da = _double_pixels(clip, tris[:h], size, depth)
    cb, db = _double_pixels(clip, tris[h:], size, depth)
    return covered, da | db | (ca & cb)


def _covering(clip: np.ndarray, tris: np.ndarray, size, depth: str, pixels: np.ndarray) -> np.ndarray:
    """Indices into ``tris`` of the triangles that cover one of ``pixels`` (mask), by bisection."""
    vis, _ = _fragments(clip, tris, size, depth, "none")
    if not np.any((vis.tri_id >= 0) & pixels):
        return np.zeros(0, np.int64)
    if tris.shape[0] == 1:
        return np.zeros(1, np.int64)
    h = tris.shape[0] // 2
    return np.concatenate([_covering(clip, tris[:h], size, depth, pixels),
                           h + _covering(clip, tris[h:], size, depth, pixels)])


def _replay_polygon(clip: np.ndarray, tri: np.ndarray, size, depth: str):
    """The triangle's polygon as the rasterizer scans it: clipped against the fixed planes by
    ``raster.clip.clip_polygon`` itself, projected; (float, snapped 24.8) screen vertices, or
    None where nothing (or a vertex at w <= 0) is left."""
    poly = np.zeros((MAX_POLY, 4))
    poly[:3] = clip[tri]
    bary = np.zeros((MAX_POLY, 3))
    n = clip_polygon(fixed_planes(size[0], size[1], depth), 0, poly, bary, 3, np.empty_like(poly), np.empty_like(bary))
    q = poly[:n]
    if n < 3 or not np.all(q[:, 3] > 0.0):
        return None
    iw = 1.0 / q[:, 3]
    pts = np.stack([(q[:, 0] * iw + 1.0) * (0.5 * size[0]), (1.0 - q[:, 1] * iw) * (0.5 * size[1])], axis=1)
    return pts, np.rint(pts * 256.0)


def _fan_areas(pts: np.ndarray) -> np.ndarray:
    d = pts[1:] - pts[0]
    return d[:-1, 0] * d[1:, 1] - d[1:, 0] * d[:-1, 1]


def _snap_flipped(clip: np.ndarray, tri: np.ndarray, size, depth: str) -> bool:
    """Whether 24.8 snapping turned the triangle's screen winding around (or folded its
    clipped polygon): it is then front-facing in the snapped image though not in the float one."""
    poly = _replay_polygon(clip, tri, size, depth)
    if poly is None:
        return False
    fl, sn = _fan_areas(poly[0]).sum(), _fan_areas(poly[1])
    return bool((sn.sum() > 0) != (fl > 0) or np.any((sn != 0) & ((sn > 0) != (sn.sum() > 0))))


def _shared_edge_doubles(clip: np.ndarray, tris: np.ndarray, size, depth: str) -> tuple[int, int]:
    """(pixels covered twice across a shared edge, pixels covered twice otherwise).

    Two triangles that share an edge and keep the same winding after snapping lie on opposite
    sides of it: the top-left rule must give each pixel to exactly one (the watertight rule).
    Other overlaps come from snapping itself: an edge-on mesh is a band of slivers thinner
    than 1/256 px, which the 24.8 snapping folds (a sliver flips, or non-neighbours collapse
    onto one sub-pixel row); D3D11's rules make a GPU fold them the same way.
    Returns (shared-edge doubles, folds). Per triangle, so only called once a double-covered
    pixel has been seen.
    """
    cover: dict[int, list[int]] = {}
    winding = np.zeros(tris.shape[0], np.int8)
    for t in range(tris.shape[0]):
        one = tris[t:t + 1]
        v_cw, s_cw = _fragments(clip, one, size, depth, "ccw")  # keeps the clockwise ones
        v_ccw, s_ccw = _fragments(clip, one, size, depth, "cw")
        if s_cw.pixels_written + s_ccw.pixels_written == 0:
            continue
        winding[t] = 1 if s_cw.pixels_written else -1
        vis = v_cw if s_cw.pixels_written else v_ccw
        for q in np.flatnonzero(vis.tri_id.ravel() >= 0):
            cover.setdefault(int(q), []).append(t)
    edge = other = 0
    for ts in cover.values():
        if len(ts) < 2:
            continue
        pairs = [(i, j) for k, i in enumerate(ts) for j in ts[k + 1:]
                 if winding[i] == winding[j] and len(set(tris[i]) & set(tris[j])) == 2]
        if not pairs:
            other += 1
            continue
        edge += 1
    return edge, other


def _fragments(clip, tris, size, depth, cull, plane=None):
    return rasterize(clip, tris, size, depth=depth, cull=cull, depth_test="always", clip_planes=plane)


def _complementary(clip, tris, size, depth, cull, plane, full=None) -> tuple[bool, str]:
    """Vulkan's criterion for ``tris``: p and -p together cover the unclipped fragments exactly."""
    if tris.shape[0] == 0:
        return True, ""
    full, sf = full or _fragments(clip, tris, size, depth, cull)
    a, sa = _fragments(clip, tris, size, depth, cull, plane)
    b, sb = _fragments(clip, tris, size, depth, cull, -plane)
    ok = sa.pixels_written + sb.pixels_written == sf.pixels_written and np.all(
        ((a.tri_id >= 0) | (b.tri_id >= 0)) == (full.tri_id >= 0))
    return bool(ok), f"p and -p cover {sa.pixels_written} + {sb.pixels_written} fragments of {sf.pixels_written}"


def check_visibility(res: CaseResult, name: str, vis) -> None:
    """A visibility buffer's invariants: barycentrics and depth finite, depth in [0, 1], and at
    every drawn pixel b0, b1 and 1 - b0 - b1 within [-BARY_EPS, 1 + BARY_EPS]."""
    covered = vis.tri_id >= 0
    finite = np.isfinite(vis.bary).all(axis=2) & np.isfinite(vis.depth)
    if not finite.all():
        res.fail("raster_finite", f"{name}: {np.count_nonzero(~finite)} pixels with non-finite barycentrics or depth")
    if vis.depth.size and (vis.depth.min() < 0.0 or vis.depth.max() > 1.0):
        res.fail("raster_depth", f"{name}: depth outside [0, 1]")
    if covered.any():
        b = vis.bary.astype(np.float64)
        b = np.concatenate([b, 1.0 - b.sum(axis=2, keepdims=True)], axis=2)
        off = np.maximum(-b.min(axis=2), b.max(axis=2) - 1.0)
        off[~covered | ~finite] = 0.0
        if off.max() > BARY_EPS:
            y, x = np.unravel_index(np.argmax(off), off.shape)
            res.fail("bary_range", f"{name}: a barycentric is {off.max():.3g} outside [0, 1] at ({x}, {y}), "
                                   f"more than BARY_EPS = {BARY_EPS:.4g}")


def check_raster(res: CaseResult, name: str, clip, tris, size, *, depth="d3d", cull="none",
                 outline=None, plane=None, single=False) -> None:
    """Raster invariants of one clip-space triangle set drawn with depth test "always".

    single: no pixel is covered twice across a shared edge (a planar mesh; overlaps that
    snapping folds in are counted in ``res.folded``, ``_shared_edge_doubles``); outline: triangles of
    the mesh's outline whose coverage, eroded by one pixel, the mesh must cover (no gap);
    plane: clip complementarity with ``plane`` and ``-plane``. Failures explained by a known
    core issue get its name (``KNOWN_ISSUES``); anything else is a new failure.
    """
    size = tuple(size)
    hazard = _zero_w_hazard(clip, tris, size, depth)
    if hazard.any():
        try:
            _fragments(clip, tris[hazard], size, depth, cull, plane)
        except Exception as e:  # noqa: BLE001
            res.fail("raster_zero_division", f"{name}: {hazard.sum()} triangles with w = 0 or a 1e15 "
                                             f"coordinate spread: {type(e).__name__}")
        tris = tris[~hazard]
    try:
        vis, st = _fragments(clip, tris, size, depth, cull)
        covered = vis.tri_id >= 0
        if st.drawn + st.rejected + st.culled + st.degenerate + st.discarded_nonfinite != st.triangles:
            res.fail("raster_stats", f"{name}: triangle counts do not add up: {st}")
        check_visibility(res, name, vis)
        if single and st.pixels_written != covered.sum():
            _, twice = _double_pixels(clip, tris, size, depth)
            near = tris[_covering(clip, tris, size, depth, twice)]
            edge, folded = _shared_edge_doubles(clip, near, size, depth)
            if edge:
                res.fail("watertight", f"{name}: {edge} pixels covered twice across a shared edge")
            res.folded += folded
        if outline is not None:
            ref, _ = _fragments(clip, outline, size, depth, "none")
            gaps = _erode(ref.tri_id >= 0) & ~covered
            if gaps.any():
                y, x = np.argwhere(gaps)[0]
                res.fail("watertight", f"{name}: {gaps.sum()} uncovered pixels inside the outline, e.g. ({x}, {y})")
        if plane is not None:
            plane = np.asarray(plane, np.float64)
            ok, msg = _complementary(clip, tris, size, depth, cull, plane, full=(vis, st))
            if not ok:
                fixed = _outcodes(clip, size, depth)[tris].any(axis=1)
                with np.errstate(all="ignore"):
                    zero_cut = ~fixed & (_cut_length_px(clip, tris, plane, size) < 2.0 / 256.0)
                for check, sel in (("complementary", ~fixed & ~zero_cut), ("complementary_clipped", fixed),
                                   ("complementary_zero_cut", zero_cut)):
                    ok, msg = _complementary(clip, tris[sel], size, depth, cull, plane)
                    if not ok:
                        res.fail(check, f"{name}: {msg}")
    except Exception as e:  # noqa: BLE001 - a crash is a finding
        res.fail("exception", f"{name}: rasterize raised {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")


def _grid_triangles(nx: int, nz: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(nz - 1))
    a = (j * nx + i).ravel()
    tris = np.concatenate([np.stack([a, a + nx, a + nx + 1], 1), np.stack([a, a + nx + 1, a + 1], 1)]).astype(np.int32)
    c = [0, nx - 1, nx * nz - 1, nx * (nz - 1)]
    outline = np.array([[c[0], c[3], c[2]], [c[0], c[2], c[1]]], np.int32)
    return tris, outline


def resolved_plane(world: np.ndarray, eye, distance: float) -> bool:
    """Whether a planar mesh ``distance`` away from the eye stays planar as seen from it in
    float32: the rounding of its positions (relative 2^-24) must be well below that distance.
    Otherwise (a plane through, or 1e-6 from, the eye of a large world) the projection of the
    rounded mesh is a band whose shape the rounding decides, and its outline is no reference."""
    eye = np.asarray(eye, np.float64)
    w = np.asarray(world, np.float64)
    reach = np.abs(w).max() + np.abs(eye).max() + np.sqrt(((w - eye) ** 2).sum(axis=1)).max()
    return 2.0**-24 * reach < 1e-3 * distance


def stress_grid(camera: Camera, vp: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A planar world-space grid straddling the eye plane (w = 0): columns of zero width and
    1e-7 slivers among ordinary ones; clip positions (float32), triangles, outline (None
    where float32 cannot resolve the grid's plane from the eye, ``resolved_plane``)."""
    eye = np.asarray(camera.eye, np.float64)
    fwd = linalg.normalize(np.subtract(camera.target, camera.eye, dtype=np.float64))
    ext = camera.near * 10.0 ** rng.uniform(0.0, 3.0)
    u = linalg.normalize(fwd + 0.3 * rng.normal(size=3))  # mostly along the view: crosses w = 0
    v = rng.normal(size=3)
    v = linalg.normalize(v - linalg.dot3(v, u) * u)
    offset = ext * rng.choice([1e-7, 1e-3, 0.3])  # of the plane from the eye
    centre = eye + fwd * ext * rng.uniform(-0.5, 0.5) + linalg.cross(u, v) * offset
    n = 9
    cols = np.sort(rng.uniform(-1.0, 1.0, n))
    cols[[0, -1]] = -1.0, 1.0
    cols[2] = cols[3]  # zero-width column: degenerate triangles
    cols[5] = cols[6] - 1e-7  # sliver column
    rows = np.linspace(-1.0, 1.0, n)
    gx, gz = np.meshgrid(cols, rows)
    world = centre + ext * (gx.ravel()[:, None] * u + gz.ravel()[:, None] * v)
    tris, outline = _grid_triangles(n, n)
    return linalg.transform_points(world, vp).astype(np.float32), tris, (
        outline if resolved_plane(world, eye, offset) else None)


def stress_soup(rng) -> tuple[np.ndarray, np.ndarray]:
    """Clip-space triangles that break naive rasterizers: repeated and collinear vertices,
    slivers, w exactly 0, w = +-1e-30, w < 0 (behind the eye), coordinates near float32 max."""
    tris = []

    def rnd():
        w = rng.choice([1.0, 0.0, 1e-30, -1e-30, -1.0, 1e-7, 3.0])
        return [rng.uniform(-1.5, 1.5) * max(abs(w), 1.0), rng.uniform(-1.5, 1.5) * max(abs(w), 1.0),
                rng.uniform(0.0, 1.0) * w, w]

    for _ in range(24):
        a, b = rnd(), rnd()
        kind = rng.integers(5)
        if kind == 0:
            c = list(a)  # repeated vertex
        elif kind == 1:
            t = rng.uniform(0.0, 1.0)
            c = [a[k] + t * (b[k] - a[k]) for k in range(4)]  # collinear in clip space
        elif kind == 2:
            t = rng.uniform(0.0, 1.0)
            c = [a[k] + t * (b[k] - a[k]) + (1e-7 if k == 1 else 0.0) for k in range(4)]  # sliver
        elif kind == 3:
            c = [rng.uniform(-1, 1) * 3e38, rng.uniform(-1, 1) * 3e38, 0.5 * 3e38, 3e38]
        else:
            c = rnd()
        tris.append([a, b, c])
    clip = np.asarray(tris, np.float64).reshape(-1, 4).astype(np.float32)
    return clip, np.arange(clip.shape[0], dtype=np.int32).reshape(-1, 3)


def check_case(case: Case, precision_study: bool = False) -> CaseResult:
    """Render ``case`` and check every invariant (module docstring); never raises."""
    res = CaseResult(case)
    try:
        scene = build_scene(case)
        try:
            frame = render(scene, time=case.time)
        except ValueError as e:
            pattern = DOCUMENTED_ERRORS.get(case.expect_error)
            if pattern is not None and pattern.match(str(e)):
                res.error = case.expect_error
                return res
            res.fail("exception", f"ValueError: {e}")
            return res
        if case.expect_error is not None:
            res.fail("exception", f"expected the documented error {case.expect_error!r}, got a frame")
        res.water_pixels = frame.stats["water_pixels"]
        _check_frame(res, scene, frame)
        _check_geometry(res, scene, frame)
        if precision_study:
            res.metrics = precision(frame, scene, case.time)
    except Exception as e:  # noqa: BLE001 - every exception is a finding here
        res.fail("exception", f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
    return res


def _check_frame(res: CaseResult, scene: Scene, frame) -> None:
    w, h = scene.render.size
    for name, arr in frame.stages.items():
        if not np.all(np.isfinite(arr)):
            res.fail("finite", f"stage {name}: {np.count_nonzero(~np.isfinite(arr))} non-finite values")
    if frame.final.shape != (h, w, 3):
        res.fail("shape", f"final has shape {frame.final.shape}")
    for name in ("final", "depth", "refraction_depth", "reflection_depth", "water_mask", "fresnel"):
        a = frame.stages[name]
        if a.size and (a.min() < 0.0 or a.max() > 1.0):
            res.fail("range", f"stage {name} outside [0, 1]: [{a.min():.6g}, {a.max():.6g}]")
    for name, ps in frame.passes.items():  # every buffer the frame was shaded from
        check_visibility(res, f"{name} pass", ps.vis)
    mask = frame.stages["water_mask"] > 0
    if np.any(frame.stages["fresnel"][~mask] != 0.0):
        res.fail("range", "fresnel is non-zero off the water")
    if mask.any() and not scene.camera.eye[1] > scene.water.height - abs(scene.water.height) * 1e-6 - 1e-30:
        # from below, only a sliver that snapping turned front-facing may show (as on a GPU)
        main = frame.passes["main"]
        water = next(m for m in scene.meshes if m.material == "water")
        ids = main.vis.tri_id[main.vis.tri_id >= main.offsets[water.name]] - main.offsets[water.name]
        size = (main.vis.width, main.vis.height)
        flipped = [_snap_flipped(main.clip[water.name], water.indices[t], size, scene.render.depth) for t in ids]
        res.folded += sum(flipped)
        if not all(flipped):
            res.fail("culling", f"{len(flipped) - sum(flipped)} water pixels seen from below the plane")


def _check_geometry(res: CaseResult, scene: Scene, frame) -> None:
    case = res.case
    rs = scene.render
    h = scene.water.height
    # Reflection symmetric about the plane (the matrix the pipeline uses).
    plane_w = water_plane_world(scene, rs.clip_offset)
    m = linalg.reflection(plane_w)
    hp = h + rs.clip_offset
    tol = 1e-12 * (1.0 + abs(hp))
    if np.abs(linalg.mul(m, m) - np.eye(4)).max() > 4 * tol:
        res.fail("mirror", f"mirror twice is not the identity: {np.abs(linalg.mul(m, m) - np.eye(4)).max():.3g}")
    d = np.array([0.0, 1e-6, 1.0, 1e3]) * case.scale
    eye = scene.camera.eye
    pts = np.stack([np.full(4, eye[0]), hp + d, np.full(4, eye[2])], axis=1)
    q = linalg.transform_points(pts, m)
    err = np.abs((q[:, 1] - hp) + d).max()
    if err > 4e-16 * (abs(hp) + d.max()) + tol or np.abs(q[:, [0, 2]] - pts[:, [0, 2]]).max() > tol * (1 + abs(eye[0]) + abs(eye[2])):
        res.fail("mirror", f"a point d above the plane does not land d below it (error {err:.3g})")

    main = frame.passes["main"]
    size = (main.vis.width, main.vis.height)  # the output size times the supersampling
    map_size = tuple(rs.map_size or rs.size)
    view, proj = camera_matrices(scene, size)
    vp = linalg.mul(view, proj)
    water = next(mm for mm in scene.meshes if mm.material == "water")
    if water.name in main.clip:
        nx, nz = scene.water.grid
        _, outline = _grid_triangles(nx, nz)
        above = abs(eye[1] - float(water.positions[0, 1]))
        check_raster(res, "water grid", main.clip[water.name], water.indices, size, depth=rs.depth,
                     outline=outline if resolved_plane(water.positions, eye, above) else None, single=True)
    terrain = next(mm for mm in scene.meshes if mm.name == "terrain")
    _, map_proj = camera_matrices(scene, map_size)
    map_vp = linalg.mul(view, map_proj)
    clip = linalg.transform_points(terrain.positions, map_vp).astype(np.float32)
    check_raster(res, "terrain/refraction plane", clip, terrain.indices, map_size, depth=rs.depth,
                 cull=terrain.cull, plane=linalg.transform_plane(plane_w, map_vp))
    rng = np.random.default_rng([case.texture_seed, 7])
    g_clip, g_tris, g_outline = stress_grid(scene.camera, vp, rng)
    plane_c = linalg.transform_plane(plane_w, vp)
    check_raster(res, "sliver grid across w=0", g_clip, g_tris, size, depth=rs.depth, outline=g_outline,
                 single=True, plane=plane_c)
    s_clip, s_tris = stress_soup(rng)
    rp = rng.normal(size=4)
    check_raster(res, "degenerate soup", s_clip, s_tris, size, depth=rs.depth, plane=rp / np.sqrt(linalg.dot3(rp, rp)))


# ------------------------------------------------------------------------------------ precision


def _bary64(clip64: np.ndarray, tris: np.ndarray, pix: np.ndarray, size) -> np.ndarray:
    """float64 perspective-correct barycentrics (P, 3) of the pixel centres in their original
    triangles: b_i = L_i / sum L (2D homogeneous rasterization, as raster.interpolate docs)."""
    w, h = size
    py, px = np.divmod(pix, w)
    xn = (px + 0.5) * (2.0 / w) - 1.0
    yn = 1.0 - (py + 0.5) * (2.0 / h)
    p = [clip64[tris[:, k]] for k in range(3)]
    x = [q[:, 0] for q in p]
    y = [q[:, 1] for q in p]
    ww = [q[:, 3] for q in p]
    L = []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        a = y[j] * ww[k] - y[k] * ww[j]
        b = x[k] * ww[j] - x[j] * ww[k]
        c = x[j] * y[k] - x[k] * y[j]
        L.append(a * xn + b * yn + c)
    L = np.stack(L, axis=1)
    return L / L.sum(axis=1, keepdims=True)


def _bilinear64(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """float64 bilinear lookup with clamp addressing (the texture conventions of softpond.texture)."""
    h, w = img.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = uv[:, 1] * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    a, b = (x - x0)[:, None], (y - y0)[:, None]
    i0 = np.clip(x0, 0, w - 1).astype(np.int64)
    i1 = np.clip(x0 + 1, 0, w - 1).astype(np.int64)
    j0 = np.clip(y0, 0, h - 1).astype(np.int64)
    j1 = np.clip(y0 + 1, 0, h - 1).astype(np.int64)
    t = img.astype(np.float64)
    return (1 - b) * ((1 - a) * t[j0, i0] + a * t[j0, i1]) + b * ((1 - a) * t[j1, i0] + a * t[j1, i1])


def _tangent(v):
    return np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)


def _unit(v):
    n = np.sqrt((v * v).sum(axis=1, keepdims=True))
    return v / np.maximum(n, 1e-300)


PRECISION_STAGES = ("bary", "depth", "view_depth_rel", "position_rel", "projected_uv_px", "wave_normal",
                    "wave_uv_texels", "wave_uv_texels_unwrapped", "perturbation", "fresnel", "specular", "reflect_color",
                    "refract_color", "final")
WELL = "|well"  # suffix of the metrics over well-conditioned pixels only (see ``precision``)


def precision(frame, scene: Scene, time: float) -> dict[str, float]:
    """Largest |float32 - float64| per stage over the frame's water pixels (``PRECISION_STAGES``).

    The float64 side starts from the same inputs as the pipeline (mesh positions, the float32
    stages it feeds forward: wave_normal, the maps) and evaluates the formulas of
    ``water.shade_water`` and the rasterizer in float64: barycentrics and window depth from
    float64 clip positions (``bary``, ``depth``), the view depth that the stored depth encodes
    relative to the true one (``view_depth_rel``), the interpolated world position relative to
    its distance from the eye (``position_rel``, what ``to_eye`` is made of), the projected
    uv against the pixel centre it must equal (``projected_uv_px``, pixels), the wave-map
    coordinates (``wave_uv_texels``; ``wave_uv_texels_unwrapped``: the same had the offsets
    been computed as float32(velocity) * float32(t), without the float64 wrap), then every
    shader stage. Map lookups are compared only
    for bilinear map filtering. Each stage is also reported as ``<stage>|well``: only pixels
    whose centre lies inside its (unsnapped) triangle, and for the shader stages also away
    from the two places where the formulas themselves are ill-conditioned: normalize() of the
    averaged wave normal where the two maps (nearly) cancel, and the specular cut-off at
    L·n = 0 (both float32 and float64 are right there; they just round to different sides).
    Only float32 frames without supersampling are studied (empty dict otherwise).

    This oracle restates the water's formulas (the murk blend and step 8 among them) on
    purpose, from the scene's settings rather than ``shading.uniforms`` and the shader's own
    functions: an error in those would otherwise be its own reference. Everywhere else the
    technique's blends are written once (``shading.water.murk_mix``, ``final_mix``: the NumPy
    shader, its kernel and the physical reference all call them).

    The study follows the frame: the rasterizer's values (``_raster64``), the wave maps (steps
    1-2, ``_waves64``), the specular (3), the perturbation and the map lookups (5-6), the
    Fresnel weight (7) and the final colour (8), one function each on a ``_Study`` of the
    water's pixels.
    """
    main = frame.passes["main"]
    water = next(m for m in scene.meshes if m.material == "water")
    if water.name not in main.clip or scene.render.precision != "float32" or scene.render.supersample != 1:
        return {}
    frag = fragments(main, water)
    if frag.pixels.size == 0:
        return {}
    study = _Study.of(frame, scene, water, frag)
    pos64, dist, uv_true = _raster64(study, scene, water)
    normal = _waves64(study, scene, water, time)
    eye = np.asarray(scene.camera.eye, np.float64)
    to_eye, s, specular, terminator_ok = _specular64(study, scene, normal, eye, pos64)
    refl, refr = _maps64(study, scene, normal, uv_true)
    wt = _fresnel64(study, scene, normal, to_eye, pos64, dist)
    _final64(study, scene, refl, refr, wt, s, specular, terminator_ok)
    return study.out


@dataclass
class _Study:
    """The water's pixels of one frame as ``precision`` studies them: the fragments, their
    float64 barycentrics from float64 clip positions, which pixels' centres lie inside their
    triangle (``inside``) and which are also away from the formulas' ill-conditioned places
    (``well``, narrowed as the steps find them), and the errors so far (``out``)."""

    frag: object
    vis: object  # the main pass's visibility (its barycentrics and window depth)
    stages: dict
    size: tuple
    clip64: np.ndarray
    tris: np.ndarray
    b64: np.ndarray
    inside: np.ndarray
    well: np.ndarray
    out: dict = field(default_factory=dict)

    @staticmethod
    def of(frame, scene: Scene, water, frag) -> _Study:
        main = frame.passes["main"]
        size = (main.vis.width, main.vis.height)
        view, proj = camera_matrices(scene, size)
        clip64 = linalg.transform_points(water.positions, linalg.mul(view, proj))
        tris = water.indices[main.vis.tri_id.ravel()[frag.pixels] - main.offsets[water.name]]
        with np.errstate(all="ignore"):
            b64 = _bary64(clip64, tris, frag.pixels, size)
        inside = np.all((b64 >= -1e-3) & (b64 <= 1.0 + 1e-3), axis=1)
        return _Study(frag, main.vis, frame.stages, size, clip64, tris, b64, inside, inside.copy())

    def stage(self, name: str, channels: int) -> np.ndarray:
        """The float32 stage at the water's pixels, (n, channels) (1: (n,))."""
        a = self.stages[name]
        return (a.ravel() if channels == 1 else a.reshape(-1, channels))[self.frag.pixels]

    def put(self, name: str, err, cond=None) -> None:
        """The largest error of a stage (NaN counts as infinite), over every pixel and, as
        ``<name>|well``, over ``cond`` (default: the pixels inside their triangle)."""
        err = np.asarray(err, np.float64)
        err = err.max(axis=1) if err.ndim == 2 else err
        err = np.where(np.isnan(err), np.inf, err)
        self.out[name] = float(err.max())
        sel = self.inside if cond is None else cond
        if sel.any():
            self.out[name + WELL] = float(err[sel].max())

    def interp(self, attr) -> np.ndarray:
        """A vertex attribute interpolated in float64 with the float64 barycentrics."""
        a, b, t = np.asarray(attr, np.float64), self.b64, self.tris
        return (b[:, 0:1] * a[t[:, 0]] + b[:, 1:2] * a[t[:, 1]]) + b[:, 2:3] * a[t[:, 2]]


def _raster64(study: _Study, scene: Scene, water):
    """The rasterizer's values against float64: barycentrics, window depth, the view depth the
    stored depth encodes, the interpolated position, the projected uv; returns the float64
    position, its distance from the eye and the pixel centres' uv."""
    rs, cam, pix = scene.render, scene.camera, study.frag.pixels
    with np.errstate(all="ignore"):
        study.put("bary", np.abs(study.vis.bary.reshape(-1, 2)[pix] - study.b64[:, :2]))
        c = study.interp(study.clip64)
        z = c[:, 2] / c[:, 3]
        z = 0.5 * z + 0.5 if rs.depth == "gl" else z
        d32 = study.vis.depth.ravel()[pix].astype(np.float64)
        study.put("depth", np.abs(d32 - z))
        n, f = cam.near, cam.far
        zn = d32 if rs.depth == "d3d" else 2.0 * d32 - 1.0
        a_, b_ = (f / (f - n), -n * f / (f - n)) if rs.depth == "d3d" else ((f + n) / (f - n), -2.0 * n * f / (f - n))
        study.put("view_depth_rel", np.abs(b_ / (zn - a_) - c[:, 3]) / c[:, 3])  # z_ndc = a + b / w
    pos64 = study.interp(water.positions)
    eye = np.asarray(cam.eye, np.float64)
    dist = np.sqrt(((eye - pos64) ** 2).sum(axis=1))
    study.put("position_rel", np.sqrt(((study.frag.position - pos64) ** 2).sum(axis=1)) / dist)
    w, h = study.size
    py, px = np.divmod(pix, w)
    uv_true = np.stack([(px + 0.5) / w, (py + 0.5) / h], axis=1)
    study.put("projected_uv_px", np.abs(study.stage("projected_uv", 2) - uv_true) * np.array([w, h]))
    return pos64, dist, uv_true


def _waves64(study: _Study, scene: Scene, water, time: float) -> np.ndarray:
    """Steps 1-2: the wave normal (the float32 samples, normalized in float64; ``well`` loses the
    pixels where the two maps nearly cancel) and the wave-map coordinates in float64 (with and
    without the offsets' float64 wrap); returns the frame's float32 normal in float64."""
    from ..scene.samplers import samplers
    from ..shading.water import wave_offsets

    wp, frag = scene.water, study.frag
    tex_scale = np.float32(wp.tex_scale)
    wave = samplers(scene.render)["wave_map0"]  # the scene's (its filter, address modes, LOD bias: scene.samplers)
    kw = dict(uv_dx=frag.dx["uv"] * tex_scale, uv_dy=frag.dy["uv"] * tex_scale)
    off0, off1 = wave_offsets(wp.wave_velocity0, wp.wave_velocity1, time)
    uv32 = frag.attributes["uv"] * tex_scale
    n0 = wave.sample(wp.wave_map0, uv32 + off0, **kw)[:, :3].astype(np.float64) * 2.0 - 1.0
    n1 = wave.sample(wp.wave_map1, uv32 + off1, **kw)[:, :3].astype(np.float64) * 2.0 - 1.0
    avg = 0.5 * (n0 + n1)
    nrm = np.sqrt((avg * avg).sum(axis=1, keepdims=True))
    normal = study.stage("wave_normal", 3).astype(np.float64)
    study.well &= nrm[:, 0] >= 1e-3  # normalize() of a (nearly) zero vector: any direction is right
    study.put("wave_normal", np.abs(normal - avg / np.maximum(nrm, 1e-300)), study.well)
    uv64 = study.interp(water.attributes["uv"]) * wp.tex_scale
    texels, unwrapped = np.zeros(frag.pixels.size), np.zeros(frag.pixels.size)
    for vel, o32, tex in ((wp.wave_velocity0, off0, wp.wave_map0), (wp.wave_velocity1, off1, wp.wave_map1)):
        o64 = np.fmod(np.asarray(vel, np.float64) * time, 1.0)
        # what the offset would be without wrapping in float64 first: float32(v) * float32(t)
        naive = np.fmod(np.asarray(vel, np.float32) * np.float32(time), np.float32(1.0))
        for o, acc in ((o32, texels), (naive, unwrapped)):
            d = (uv32.astype(np.float64) + o.astype(np.float64)) - (uv64 + o64)
            d = d - np.round(d)  # the maps wrap
            np.maximum(acc, (np.abs(d) * np.array([tex.width, tex.height])).max(axis=1), out=acc)
    study.put("wave_uv_texels", texels)
    study.put("wave_uv_texels_unwrapped", unwrapped)
    return normal


def _specular64(study: _Study, scene: Scene, normal, eye, pos64):
    """Step 3 in float64 from the float32 normal; returns the to-eye vector, s = max(L.n, 0),
    the specular and the pixels away from its cut-off at L.n = 0 (a step)."""
    wp = scene.water
    to_eye = _unit(_tangent(eye - pos64))
    light_vec = _unit(_tangent(-np.asarray(scene.light.direction, np.float64)[None, :]))
    ln = (light_vec * normal).sum(axis=1)
    s = np.maximum(ln, 0.0)
    r = 2.0 * ln[:, None] * normal - light_vec
    rdot = np.maximum((r * to_eye).sum(axis=1), 0.0)
    sp = wp.material.spec_power
    spec_t = np.where(s <= 0.0, 0.0, 1.0 if sp == 0 else rdot ** sp)
    specular = spec_t[:, None] * (np.asarray(wp.material.spec, np.float64) * np.asarray(scene.light.spec, np.float64))
    terminator_ok = study.well & (np.abs(ln) > 1e-4)  # the s <= 0 cut-off is a step
    study.put("specular", np.abs(study.stage("specular", 3) - specular), terminator_ok)
    return to_eye, s, specular, terminator_ok


def _maps64(study: _Study, scene: Scene, normal, uv_true):
    """Steps 5-6: the perturbation, and for bilinear maps both lookups in float64 (the murk
    blend on the refraction); other filters keep the frame's lookups (a texel flip is no
    precision loss). Returns the reflected and refracted colours."""
    wp, rs = scene.water, scene.render
    ripple = np.asarray(wp.ripple_scale, np.float64)
    perturb = np.stack([normal[:, 0] * ripple[0], normal[:, 2] * ripple[1] * (1.0 - np.abs(uv_true[:, 1]) ** 10)], axis=1)
    study.put("perturbation", np.abs(study.stage("perturbation", 2) - perturb), study.well)
    look = uv_true + perturb
    if rs.map_filter != "bilinear":
        return (study.stage("reflect_color", 3).astype(np.float64), study.stage("refract_color", 3).astype(np.float64))
    refl = _bilinear64(study.stages["reflection_map"], look)
    refr = _bilinear64(study.stages["refraction_map"], look)
    if wp.murk > 0.0:
        refr = (1.0 - wp.murk) * refr + wp.murk * np.asarray(wp.impurity_color, np.float64)
    study.put("reflect_color", np.abs(study.stage("reflect_color", 3) - refl), study.well)
    study.put("refract_color", np.abs(study.stage("refract_color", 3) - refr), study.well)
    return refl, refr


def _fresnel64(study: _Study, scene: Scene, normal, to_eye, pos64, dist) -> np.ndarray:
    """Step 7 in float64: the bias (and bias map), the power, the saturate, both fall-offs."""
    wp, frag = scene.water, study.frag
    bias = np.full(frag.pixels.shape, wp.refract_bias, np.float64)
    if wp.bias_map is not None:
        bias = bias + wp.bias_map_scale * sample(wp.bias_map, frag.attributes["uv"], filter="bilinear", address="clamp")[:, 0]
    cos_t = np.maximum((to_eye * normal).sum(axis=1), 0.0)
    p = wp.refract_power
    wt = np.clip(bias + (1.0 if p == 0 else cos_t ** p), 0.0, 1.0)
    if wp.depth_falloff > 0.0 and scene.terrain_height is not None:
        ground = height_at(scene.terrain_height, scene.terrain_extent, pos64[:, 0], pos64[:, 2])
        wt = wt / (1.0 + wp.depth_falloff * np.maximum(wp.height - ground, 0.0))
    if wp.distance_falloff > 0.0:
        wt = wt / (1.0 + wp.distance_falloff * dist)
    study.put("fresnel", np.abs(study.stage("fresnel", 1) - wt), study.well)
    return wt


def _final64(study: _Study, scene: Scene, refl, refr, wt, s, specular, terminator_ok) -> None:
    """Step 8 in float64: the Fresnel blend, the material and the light, saturated."""
    col = (1.0 - wt[:, None]) * refl + wt[:, None] * refr
    mtrl, light = scene.water.material, scene.light
    diffuse = np.asarray(mtrl.diffuse, np.float64) * col
    if scene.water.profile == "luna-demo":
        color = diffuse * np.asarray(light.diffuse) + specular
    else:
        color = (np.asarray(mtrl.ambient) * col * np.asarray(light.ambient)
                 + s[:, None] * diffuse * np.asarray(light.diffuse)) + specular
    study.put("final", np.abs(study.stage("final", 3) - np.clip(color, 0.0, 1.0)), terminator_ok)
