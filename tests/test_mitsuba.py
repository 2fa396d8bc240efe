"""softpond's physical water against Mitsuba 3, an independent renderer (docs/physics.md,
"What is verified (tests/test_physical.py)"): on flat water (``normal_scale=0``), per water pixel, from
above the water and from below it,

- the refraction weight 1 - R against ``mi.fresnel``,
- the reflected and refracted directions against ``mi.reflect`` and ``mi.refract``,
- both lobes' weights against a sample of Mitsuba's ``dielectric`` BSDF, softpond's refracted
  term converted to Mitsuba's radiance convention (``transmitted_radiance_scale``: Mitsuba
  scales the radiance crossing the surface by 1/n², n² from below; softpond does not),

each within ``TOL``, except within ``NEAR_CRITICAL`` of the critical angle from below, where
Mitsuba's float32 cos θt = √(1 − η² sin² θi) cancels to a few digits (2e-5 off at 1e-4 from
it; softpond's float64 is checked against the formula in tests/test_physical.py): there within
``TOL_NEAR_CRITICAL``. Mitsuba's ``scalar_rgb`` variant (the ``mitsuba`` extra, in the ``test``
extra too) needs no LLVM or GPU. Skipped where mitsuba is missing, except under CI=true, where
``test_ci_has_mitsuba`` fails instead.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from softpond.physical import WATER_IOR, render_physical, transmitted_radiance_scale
from softpond.scene import default_scene

try:
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    REASON = None
except Exception as e:  # not installed, or the variant does not load on this machine
    mi, REASON = None, f"{type(e).__name__}: {e}"

needs_mitsuba = pytest.mark.skipif(REASON is not None, reason=f"mitsuba scalar_rgb unavailable: {REASON}")

TOL = 1e-5  # Mitsuba's scalar_rgb variant computes in float32; softpond's rays are float64
NEAR_CRITICAL, TOL_NEAR_CRITICAL = 1e-3, 1e-4  # |cos θi - cos θc| below which float32 cancels
COS_CRITICAL = math.sqrt(1.0 - 1.0 / WATER_IOR ** 2)  # from below: sin θc = 1 / n
SIZE = (48, 36)
VIEWS = {
    "above": {},  # the default camera, 21 units over the water
    # 1.5 under it, looking up at 45°: the near water refracts, the far is beyond the critical angle
    "below": {"eye": (0.0, 0.5, 0.0), "target": (3.0, 4.0, 3.0)},
}


def test_ci_has_mitsuba():
    """In CI the cross-check must run: a missing mitsuba is a failure there, not a skip."""
    if os.environ.get("CI", "").lower() != "true":
        pytest.skip("not in CI (CI=true): the Mitsuba cross-check skips where mitsuba is missing")
    assert REASON is None, f"CI must install mitsuba (the test extra, pip install 'softpond[mitsuba]'): {REASON}"


@pytest.fixture(scope="module", params=sorted(VIEWS))
def flat(request):
    """(view, the physical frame on flat water, per water pixel the unit view direction)."""
    frame = render_physical(size=SIZE, normal_scale=0.0, **VIEWS[request.param])
    rays = frame.rays
    d = rays["points"] - np.asarray(VIEWS[request.param].get("eye", default_scene().camera.eye), np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert rays["pixels"].size > 200 and frame.stats["physical"]["camera_below_water"] == (request.param == "below")
    return request.param, frame, d


def _vec(v) -> np.ndarray:
    return np.array([v[0], v[1], v[2]], np.float64)


UP = (0.0, 1.0, 0.0)


def _near_critical(view: str, d: np.ndarray) -> bool:
    return view == "below" and abs(abs(float(d[1])) - COS_CRITICAL) < NEAR_CRITICAL


def _mitsuba_pixel(d: np.ndarray) -> dict:
    """Mitsuba's answers for one camera ray ``d`` meeting the flat water (normal +y, water
    below it, index WATER_IOR; air above)."""
    up = mi.Vector3f(*UP)
    wi = mi.Vector3f(*(-d))  # Mitsuba's wi points away from the surface, towards the camera
    f, cos_t, _, eta_ti = mi.fresnel(float(-d[1]), WATER_IOR)
    out = {"R": float(f), "reflect": _vec(mi.reflect(wi, up)), "refract": _vec(mi.refract(wi, up, cos_t, eta_ti))}
    # both lobes through the dielectric BSDF itself: sample1 below R picks the reflection
    bsdf = mi.load_dict({"type": "dielectric", "int_ior": WATER_IOR, "ext_ior": 1.0})
    si = mi.SurfaceInteraction3f()
    si.sh_frame = mi.Frame3f(up)
    si.wi = si.sh_frame.to_local(wi)
    ctx = mi.BSDFContext()  # TransportMode.Radiance, the default
    for lobe, u in (("reflect", 0.0), ("refract", 1.0 - 1e-7)):
        bs, weight = bsdf.sample(ctx, si, u, mi.Point2f(0.5, 0.5))
        out[f"{lobe}_lobe"] = float(bs.pdf) * float(weight[0])  # the lobe's share of the radiance
        out[f"{lobe}_wo"] = _vec(si.sh_frame.to_world(bs.wo))
    return out


@needs_mitsuba
def test_fresnel_and_directions_match_mitsuba_per_pixel(flat):
    view, frame, dirs_in = flat
    rays = frame.rays
    weight = frame["physical_fresnel"].reshape(-1)[rays["pixels"]]
    worst = {"1-R": 0.0, "reflect": 0.0, "refract": 0.0}
    tir = near = 0
    for p in range(dirs_in.shape[0]):
        m = _mitsuba_pixel(dirs_in[p])
        off = max(abs((1.0 - rays["reflectance"][p]) - (1.0 - m["R"])), abs(float(weight[p]) - (1.0 - m["R"])))
        if _near_critical(view, dirs_in[p]):
            assert off < TOL_NEAR_CRITICAL, (view, p, off)
            near += 1
        else:
            worst["1-R"] = max(worst["1-R"], off)
        worst["reflect"] = max(worst["reflect"], np.abs(rays["dirs"][p, 0] - m["reflect"]).max(),
                               np.abs(rays["dirs"][p, 0] - m["reflect_wo"]).max())
        if rays["hit"][p, 1] == -2:  # total internal reflection: no refracted ray in either
            assert m["R"] == 1.0 and view == "below", p
            tir += 1
            continue
        worst["refract"] = max(worst["refract"], np.abs(rays["dirs"][p, 1] - m["refract"]).max(),
                               np.abs(rays["dirs"][p, 1] - m["refract_wo"]).max())
    assert all(v < TOL for v in worst.values()), (view, worst)
    assert near < dirs_in.shape[0] // 50  # the exception is a sliver of pixels
    if view == "below":  # the far water, beyond the critical angle, is a mirror from below
        assert 100 < tir < dirs_in.shape[0] - 100 and tir == frame.stats["physical"]["total_internal_reflection"]


@needs_mitsuba
def test_both_lobes_match_mitsuba_with_the_radiance_convention_converted(flat):
    """Mitsuba's refracted lobe carries (1 - R) / n² from above and (1 - R) n² from below;
    softpond's carries 1 - R: ``transmitted_radiance_scale`` is the difference, nothing else."""
    view, frame, dirs_in = flat
    rays = frame.rays
    n_eye, n_far = (WATER_IOR, 1.0) if view == "below" else (1.0, WATER_IOR)
    scale = transmitted_radiance_scale(n_eye, n_far)
    assert math.isclose(scale, WATER_IOR ** 2 if view == "below" else 1.0 / WATER_IOR ** 2)
    worst_r = worst_t = unconverted = 0.0
    for p in range(0, dirs_in.shape[0], 3):
        m = _mitsuba_pixel(dirs_in[p])
        r = rays["reflectance"][p]
        if rays["hit"][p, 1] == -2 or _near_critical(view, dirs_in[p]):
            assert abs(r - m["reflect_lobe"]) < TOL_NEAR_CRITICAL
            continue
        worst_r = max(worst_r, abs(r - m["reflect_lobe"]))
        worst_t = max(worst_t, abs((1.0 - r) * scale - m["refract_lobe"]))
        unconverted = max(unconverted, abs((1.0 - r) - m["refract_lobe"]))
    assert worst_r < TOL and worst_t < TOL, (view, worst_r, worst_t)
    assert unconverted > 0.2  # the convention is real: without the conversion they differ
