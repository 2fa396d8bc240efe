"""The stress suite, fast part (the long run is ``python scripts/stress.py --cases N --seed S``).

Every case goes through ``softpond.tools.stress.check_case``: no exception but the documented
ValueErrors, every stage finite, outputs in [0, 1], Fresnel weight in [0, 1], the mirror
symmetric about the plane, watertight and complementary rasterization of the case's own
clip-space triangles. Hypothesis draws cases from the same distribution as the long run; the
targeted tests pin each hostile input of the issue; the strict xfails are core bugs found by
the suite (docs/stability.md gives the reproductions and the proposed fixes).
"""

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import softpond
from softpond import linalg
from softpond.tools import stress
from softpond.passes import camera_matrices
from softpond.scene import Material
from softpond.raster import rasterize


@pytest.fixture(autouse=True, scope="module")
def one_numba_thread():
    """Tiny frames: thread start-up costs more than it saves (the bits do not depend on it)."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


class DataPicker:
    """``stress.make_case``'s picker over hypothesis draws (so failures shrink)."""

    def __init__(self, data):
        self.data = data

    def choice(self, options):
        return self.data.draw(st.sampled_from(options))

    def uniform(self, lo, hi):
        return self.data.draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))

    def integer(self, lo, hi):
        return self.data.draw(st.integers(lo, hi))


def assert_no_new_failures(res):
    assert not res.new_failures, "\n".join(f"[{c}] {m}" for c, m in res.new_failures) + "\n" + res.case.describe()


def check(**changes):
    res = stress.check_case(stress.demo_case(**changes))
    assert_no_new_failures(res)
    return res


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.data())
def test_hypothesis_cases_keep_every_invariant(data):
    case = stress.make_case(DataPicker(data))
    res = stress.check_case(case)
    assert_no_new_failures(res)
    assert (res.error is not None) == (case.expect_error is not None)


# ---------------------------------------------------------------------------- cameras

H = 2.0  # the default water height


@pytest.mark.parametrize("scale", [1.0, 1e5, 1e-3])
@pytest.mark.parametrize("name, eye, target, up, near, far, water", [
    ("exactly on the plane, looking along it", (0, H, -30), (0, H, 30), (0, 1, 0), 1.0, 15000.0, "none"),
    ("exactly on the plane, looking down", (0, H, -30), (0, 0, 0), (0, 1, 0), 1.0, 15000.0, "none"),
    ("1e-6 above, looking down", (0, H + 1e-6, -30), (0, 0, 0), (0, 1, 0), 1e-7, 1.0, "some"),
    ("1e-6 below, looking down", (0, H - 1e-6, -30), (0, 0, 0), (0, 1, 0), 1e-7, 1.0, "none"),
    ("straight down", (0, 30, 0), (0, 0, 0), (0, 0, 1), 1.0, 15000.0, "most"),
    ("straight up from above", (0, 10, 0), (0, 50, 0), (1, 0, 0), 1.0, 15000.0, "none"),
    ("straight up from below", (0, -1, 0), (0, 50, 0), (0, 0, 1), 1.0, 15000.0, "none"),
    ("parallel to the water", (0, 5, -30), (0, 5, 30), (0, 1, 0), 1.0, 15000.0, "some"),
    ("inside the terrain", (100, 2, 5), (0, 0, 0), (0, 1, 0), 1.0, 15000.0, "any"),
])
def test_camera_placements(scale, name, eye, target, up, near, far, water):
    """The whole configuration scales with the scene (so 1e-6 is relative to a unit scene)."""
    sc = lambda v: tuple(x * scale for x in v)  # noqa: E731
    res = check(camera=name, scale=scale, eye=sc(eye), target=sc(target), up=up, near=near * scale, far=far * scale)
    px = res.water_pixels
    assert {"none": px == 0, "some": px > 0, "most": px > 0.5 * 64 * 64, "any": True}[water], (name, px)


@pytest.mark.parametrize("offset", [0.0, 1e-6, -1e-6])
def test_absolute_epsilon_off_the_plane_of_a_large_world(offset):
    """1e-6 world units next to a plane at y = 2e5: below float32 resolution of the eye there."""
    s = 1e5
    check(scale=s, eye=(0.0, H * s + offset, -30.0 * s), target=(0.0, 0.0, 0.0), near=1e-3, far=1e7)


def test_straight_down_with_a_parallel_up_vector_is_the_documented_error():
    res = stress.check_case(stress.demo_case(eye=(0.0, 30.0, 0.0), target=(0.0, 0.0, 0.0), expect_error="up_parallel"))
    assert res.error == "up_parallel" and not res.failures
    # the same input, not expected to fail, is reported
    res = stress.check_case(stress.demo_case(eye=(0.0, 30.0, 0.0), target=(0.0, 0.0, 0.0)))
    assert [c for c, _ in res.failures] == ["exception"]


def test_nearly_straight_down_renders():
    check(eye=(0.0, 30.0, 0.0), target=(1e-6 * 30.0, 0.0, 0.0))


# ---------------------------------------------------------------------------- parameters


@pytest.mark.parametrize("changes", [
    dict(ripple_scale=(0.0, 0.0)), dict(ripple_scale=(1.0, 1.0)),
    dict(refract_power=0.0), dict(refract_power=1000.0),
    dict(refract_bias=-10.0), dict(refract_bias=10.0),
    dict(material=Material(spec_power=0.0)), dict(material=Material(spec_power=1e4)),
    dict(time=1e7), dict(time=-1e7),
    dict(ripple_scale=(1.0, 1.0), refract_power=1000.0, refract_bias=-10.0, material=Material(spec_power=1e4),
         time=1e7),
])
def test_extreme_parameters(changes):
    check(**changes)


def test_extreme_parameters_give_the_limits_of_the_formulas():
    def frame(**changes):
        return softpond.render(stress.build_scene(stress.demo_case(**changes)), time=changes.get("time", 0.0))

    for bias, want in ((10.0, 1.0), (-10.0, 0.0)):
        f = frame(refract_bias=bias)
        mask = f["water_mask"] > 0
        assert mask.sum() > 100
        np.testing.assert_array_equal(f["fresnel"][mask], want)
    f = frame(refract_power=0.0)  # pow(c, 0) = 1, even at c = 0: saturate(0.1 + 1)
    np.testing.assert_array_equal(f["fresnel"][f["water_mask"] > 0], 1.0)
    f = frame(ripple_scale=(0.0, 0.0))
    np.testing.assert_array_equal(f["perturbation"], 0.0)
    a, b = frame(time=1e7), frame(time=1e7 + 100.0)  # the maps repeat every 100 s, even at 1e7 s
    np.testing.assert_allclose(a["wave_normal"], b["wave_normal"], atol=1e-5)


@pytest.mark.parametrize("scale", [1e-3, 1e5])
def test_world_scale_does_not_change_what_is_seen(scale):
    base = stress.demo_case()
    cam = stress.build_scene(base).camera
    scaled = stress.demo_case(scale=scale, eye=tuple(v * scale for v in cam.eye),
                              target=tuple(v * scale for v in cam.target), near=cam.near * scale, far=cam.far * scale)
    assert_no_new_failures(stress.check_case(scaled))
    f1 = softpond.render(stress.build_scene(base))
    fs = softpond.render(stress.build_scene(scaled))
    assert f1["water_mask"].sum() > 500
    assert np.mean(f1["water_mask"] != fs["water_mask"]) < 0.01
    both = (f1["depth"] < 1) & (fs["depth"] < 1)
    assert np.abs(f1["depth"][both] - fs["depth"][both]).max() < 1e-4


@pytest.mark.parametrize("depth", ["d3d", "gl"])
def test_near_far_ratio_of_1e7(depth):
    res = check(near=1e-3, far=1e4, depth=depth)
    assert res.water_pixels > 0


@pytest.mark.parametrize("size, map_size, wave_maps, material_maps, map_filter", [
    ((1, 1), (1, 1), "1x1", "1x1", "bilinear"),
    ((7, 3), None, "npot", "npot", "nearest"),
    ((64, 64), (5, 3), "flat_zero", "default", "trilinear"),
    ((33, 17), (64, 64), "cancel", "1x1", "bilinear"),
    ((48, 48), (1, 1), "npot", "npot", "trilinear"),
])
def test_tiny_and_odd_sized_targets_and_textures(size, map_size, wave_maps, material_maps, map_filter):
    check(size=size, map_size=map_size, wave_maps=wave_maps, material_maps=material_maps, map_filter=map_filter,
          bias_map=True)


def test_zero_wave_normal_stays_zero_and_finite():
    f = softpond.render(stress.build_scene(stress.demo_case(wave_maps="flat_zero")))
    mask = f["water_mask"] > 0
    np.testing.assert_array_equal(f["wave_normal"][mask], 0.0)
    np.testing.assert_allclose(f["fresnel"][mask], 0.1, rtol=1e-6)  # bias + pow(0, 2)


# ---------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("seed", range(6))
def test_degenerate_geometry_keeps_the_raster_invariants(seed):
    case = stress.demo_case(texture_seed=seed, near=10.0 ** -(seed % 3))
    scene = stress.build_scene(case)
    view, proj = camera_matrices(scene, scene.render.size)
    vp = linalg.mul(view, proj)
    rng = np.random.default_rng(seed)
    res = stress.CaseResult(case)
    clip, tris, outline = stress.stress_grid(scene.camera, vp, rng)
    assert np.any(clip[:, 3] < 0) and np.any(clip[:, 3] > 0)  # it straddles w = 0
    plane = linalg.transform_plane((0.0, -1.0, 0.0, H), vp)
    stress.check_raster(res, "grid", clip, tris, scene.render.size, outline=outline, single=True, plane=plane)
    soup, soup_tris = stress.stress_soup(rng)
    stress.check_raster(res, "soup", soup, soup_tris, scene.render.size, plane=plane)
    assert_no_new_failures(res)


def test_shared_edge_doubles_tell_a_crack_from_a_fold():
    # two triangles on the same side of their shared edge 0-1, same winding: a real overlap
    pos = np.array([[-0.5, -0.5, 0.5, 1], [0.5, -0.5, 0.5, 1], [0.0, 0.5, 0.5, 1], [0.1, 0.4, 0.5, 1]], np.float32)
    bad = np.array([[0, 1, 2], [0, 1, 3]], np.int32)
    edge, other = stress._shared_edge_doubles(pos, bad, (32, 32), "d3d")
    assert edge > 0 and other == 0
    good = np.array([[0, 1, 2], [1, 0, 3]], np.int32)  # opposite windings: a fold, not a crack
    assert stress._shared_edge_doubles(pos, good, (32, 32), "d3d")[0] == 0
    res = stress.CaseResult(stress.demo_case())
    stress.check_raster(res, "overlap", pos, bad, (32, 32), single=True)
    assert [c for c, _ in res.failures] == ["watertight"]


def test_mirror_check_catches_a_wrong_matrix(monkeypatch):
    monkeypatch.setattr(stress.linalg, "reflection", lambda plane: np.diag([1.0, -1.0, 1.0, 1.0]))
    res = stress.check_case(stress.demo_case())
    assert "mirror" in [c for c, _ in res.failures]


# ---------------------------------------------------------------------------- precision study


def test_float64_reference_agrees_with_the_pipeline_at_the_demo_scene():
    case = stress.demo_case()
    scene = stress.build_scene(case)
    frame = softpond.render(scene)
    m = stress.precision(frame, scene, 0.0)
    assert set(stress.PRECISION_STAGES) <= set(m)
    limits = dict(bary=1e-4, depth=1e-6, view_depth_rel=1e-4, position_rel=1e-5, projected_uv_px=1e-3,
                  wave_normal=1e-6, wave_uv_texels=1e-3, perturbation=1e-6, fresnel=1e-5, specular=1e-4,
                  reflect_color=1e-5, refract_color=1e-5, final=1e-4)
    for stage, limit in limits.items():
        assert m[stage + stress.WELL] < limit, (stage, m[stage + stress.WELL])
    # and it sees an error when there is one
    frame.stages["fresnel"] = frame.stages["fresnel"] + np.float32(0.01) * frame.stages["water_mask"]
    assert stress.precision(frame, scene, 0.0)["fresnel"] >= 0.0099


# ---------------------------------------------------------------------------- the long-run script


def _script():
    path = Path(__file__).resolve().parents[1] / "scripts" / "stress.py"
    spec = importlib.util.spec_from_file_location("stress_script", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_script_last_line_and_exit_code(capsys):
    script = _script()
    assert script.main(["--cases", "4", "--seed", "3"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert re.fullmatch(r"stress: 4 cases, 0 failures", lines[-1])
    assert script.main(["--cases", "50", "--max-seconds", "1e-9"]) == 0  # bounded by time
    assert capsys.readouterr().out.strip().splitlines()[-1] == "stress: 0 cases, 0 failures"


def test_script_counts_a_failing_case(capsys, monkeypatch):
    script = _script()
    real = stress.check_case

    def broken(case, precision_study=False):
        res = real(case, precision_study)
        res.fail("finite", "injected")
        return res

    monkeypatch.setattr(script.stress, "check_case", broken)
    assert script.main(["--cases", "2"]) == 1
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1] == "stress: 2 cases, 2 failures"
    assert "reproduce: python scripts/stress.py --seed 0 --index 1" in out


# ---------------------------------------------------------------------------- core bugs found


def _draw(pos, tris, size, plane=None, **kw):
    return rasterize(np.asarray(pos, np.float32), np.asarray(tris, np.int32), size, depth_test="always",
                     clip_planes=plane, **kw)[1]


def test_sliver_barycentrics_stay_bounded():
    pts = np.array([[13.153698397919023, 18.0852916379512], [24.495655426201328, 0.9496603181128194],
                    [19.169947465860563, 8.995835237739476]])
    pos = np.stack([pts[:, 0] / 16 - 1, 1 - pts[:, 1] / 16, np.full(3, 0.5), np.ones(3)], 1)
    vis, st_ = rasterize(pos.astype(np.float32), np.array([[0, 1, 2]], np.int32), (32, 32), depth_test="always")
    assert st_.pixels_written == 1
    b = vis.bary[vis.tri_id >= 0][0].astype(np.float64)
    b = np.append(b, 1 - b.sum())
    assert b.min() >= -stress.BARY_EPS and b.max() <= 1 + stress.BARY_EPS, b


def test_the_grazing_sliver_of_issue_12_keeps_every_invariant():
    """Seed 424242, case 1955: eye on the water plane looking along it, fov 1e-3, near 0.005,
    7x1 output, oblique clipping. An edge-on water triangle across the near plane had
    barycentrics of 1.45e12 (perspective weights whose sum cancelled)."""
    res = stress.check_case(stress.random_case(424242, 1955))
    assert not res.failures, res.failures
    assert res.error is None


def test_barycentric_derivatives_stay_finite_where_a_planes_horizon_crosses_the_pixel():
    """Seed 7204, case 416 (a 52666-scaled world seen along the water, fov 1.41): water pixels next
    to a triangle crossing w = 0 edge-on had NaN/inf uv derivatives (the analytic derivative's S²
    underflowed, 0 · inf), and the sampler refused them: ``ValueError: uv_dy must be finite``."""
    res = stress.check_case(stress.random_case(7204, 416))
    assert res.error is None, res.error
    assert not res.failures, res.failures


def test_bounded_derivatives_keep_finite_values_and_clamp_the_rest():
    from softpond.raster.interpolate import DB_LIMIT, _bounded

    for v in (0.0, -0.0, 1e-30, -3.5, 1e19, -DB_LIMIT):
        assert np.float32(v).tobytes() == np.float32(_bounded(v)).tobytes()
    assert _bounded(float("nan")) == 0.0 and _bounded(float("inf")) == np.float32(DB_LIMIT)
    assert _bounded(-1e300) == np.float32(-DB_LIMIT)


def test_the_bound_keeps_exact_weights_across_a_clipped_polygons_inner_edges():
    """Seed 0, case 925 (a 1e5 world seen along the water, near-clipped grazing triangles): a
    centre just across the inner edge of a fan piece has a negative weight in that piece, but it
    is inside the original triangle, where the extrapolation is exact. Dropping the piece's
    negative weight there moved its barycentrics by 0.014; the float64 reference must still
    agree to float32 accuracy on every pixel inside its triangle."""
    case = stress.random_case(0, 925)
    scene = stress.build_scene(case)
    frame = softpond.render(scene, time=case.time)
    m = stress.precision(frame, scene, case.time)
    assert m["bary" + stress.WELL] < 1e-4, m["bary" + stress.WELL]


@pytest.mark.parametrize("b0, ok", [(-0.0100, True), (-0.0102, False), (1.0101, True), (1.0103, False)])
def test_bary_check_holds_the_rasterizer_to_its_bound(monkeypatch, b0, ok):
    """The check fails just past BARY_EPS (0.0101), wherever the weight is out of range."""
    assert 0.0101 < stress.BARY_EPS < 0.0102
    real = stress._fragments

    def shifted(*args, **kw):
        vis, st_ = real(*args, **kw)
        ys, xs = np.nonzero(vis.tri_id >= 0)
        vis.bary[ys[0], xs[0]] = (b0, 0.0)  # b2 = 1 - b0 lies within the bound when b0 does
        return vis, st_

    monkeypatch.setattr(stress, "_fragments", shifted)
    pos = np.array([[-0.5, -0.5, 0.5, 1], [0.5, -0.5, 0.5, 1], [0.0, 0.5, 0.5, 1]], np.float32)
    res = stress.CaseResult(stress.demo_case())
    stress.check_raster(res, "one", pos, np.array([[0, 1, 2]], np.int32), (16, 16))
    assert [c for c, _ in res.failures] == ([] if ok else ["bary_range"]), res.failures


def test_every_pass_of_the_frame_is_held_to_the_bound():
    """check_case checks the frame's own visibility buffers too, not only its re-rasterized
    geometry: a pass with a weight past the bound, or a NaN, is reported by name."""
    frame = softpond.render(stress.build_scene(stress.demo_case()))
    assert set(frame.passes) >= {"main"}
    res = stress.CaseResult(stress.demo_case())
    for name, ps in frame.passes.items():
        stress.check_visibility(res, name, ps.vis)
    assert not res.failures, res.failures
    vis = frame.passes["main"].vis
    ys, xs = np.nonzero(vis.tri_id >= 0)
    vis.bary[ys[0], xs[0]] = (1.02, 0.0)
    vis.bary[ys[1], xs[1]] = (np.nan, 0.0)
    stress.check_visibility(res, "main", vis)
    assert sorted(c for c, _ in res.failures) == ["bary_range", "raster_finite"], res.failures


def test_a_cut_thinner_than_a_subpixel_is_complementary():
    pos = [[-0.75, 0.75, 0.5, 1.0], [-0.625, -0.75, 0.5, 1.0], [0.75, 0.625, 0.5, 1.0]]  # 66 pixels
    plane = np.array([-1.0, 0.0, 0.0, 0.75 - 1e-5])  # shaves 1e-5 NDC off the right corner
    full, a, b = (_draw(pos, [[0, 1, 2]], (16, 16), p) for p in (None, plane, -plane))
    assert full.pixels_written == 66
    assert a.pixels_written + b.pixels_written == full.pixels_written


def test_a_near_clipped_triangle_is_complementary():
    pos = [[-0.92, 0.83, -0.2, 1.18], [-0.7, -0.71, 0.2, 0.54], [0.69, 0.0, 1.2, 1.37]]  # vertex 0: z < 0
    plane = np.array([0.63, 0.84, 0.7, -0.01])
    full, a, b = (_draw(pos, [[0, 1, 2]], (16, 16), p) for p in (None, plane, -plane))
    assert full.clipped == 1
    assert a.pixels_written + b.pixels_written == full.pixels_written


def test_a_vertex_at_the_clip_space_origin_does_not_crash():
    st_ = _draw([[0, 0, 0, 0], [0.5, 0, 0.5, 1], [0, 0.5, 0.5, 1]], [[0, 1, 2]], (16, 16))
    assert st_.triangles == 1


def test_a_user_cut_across_a_huge_coordinate_spread_does_not_crash():
    pos = [[-1, -0.1, 0.7, 1], [0.9, 1.3, 0.96, 1], [-2.8e19, 3.3e19, 5e19, 1e20]]
    st_ = _draw(pos, [[0, 1, 2]], (16, 16), np.array([-0.133, -0.584, 0.801, -0.096]))
    assert st_.triangles == 1


def test_neighbours_of_a_near_clipped_sliver_do_not_overlap():
    """Snapping crosses two edges of the second triangle's near-clipped polygon (a bow-tie):
    its flipped fan piece must be a hole, not skipped, or the other piece covers a pixel of the
    neighbour across their shared edge."""
    pos = [[-0.005293750204145908, 0.0040980069898068905, -0.15030214190483093, -0.1482822299003601],
           [-0.004905362147837877, 0.00520104868337512, 0.1338854879140854, 0.13586750626564026],
           [-0.004015619400888681, 0.002944021252915263, -0.14699110388755798, -0.14497163891792297],
           [-0.0036272313445806503, 0.0040470631793141365, 0.13719651103019714, 0.1391780972480774]]
    tris = [[0, 2, 3], [0, 3, 1]]  # share the edge 0-3, both clockwise, vertex 0 behind the eye
    vis, st_ = rasterize(np.asarray(pos, np.float32), np.asarray(tris, np.int32), (70, 53), depth="gl",
                         depth_test="always")
    assert st_.pixels_written == np.count_nonzero(vis.tri_id >= 0)


def test_every_known_issue_has_a_strict_xfail_here():
    text = Path(__file__).read_text()
    for name in stress.KNOWN_ISSUES:
        assert f"KNOWN_ISSUES {name}" in text, name


def test_case_settings_are_the_models_fields():
    """A stress case's settings are the scene model's fields by their override names, so a
    field renamed in the model cannot drift from the stress tool: an unknown name is refused."""
    case = stress.random_case(0, 1)
    scene = stress.build_scene(case)
    assert scene.camera.eye == case.settings["eye"] and scene.light.direction == case.settings["direction"]
    assert scene.water.material.spec_power == case.settings["material"].spec_power
    with pytest.raises(ValueError, match="light_dir"):
        stress.build_scene(stress.demo_case(light_dir=(0.0, -1.0, 0.0)))
