"""The benchmark's bookkeeping: Pareto front, exponent fit, configurations, report."""

import numpy as np

from softpond.tools import bench


def test_pareto_front_marks_only_undominated_rows():
    rows = [{"ms": 10, "rmse": 0.1}, {"ms": 20, "rmse": 0.05}, {"ms": 25, "rmse": 0.2}, {"ms": 30, "rmse": 0.01},
            {"ms": 10, "rmse": 0.1}]
    bench.pareto_front(rows)
    assert [r["pareto"] for r in rows] == [True, True, False, True, True]


def test_fit_exponent_recovers_a_power_law():
    x = np.array([1e3, 1e4, 1e5, 1e6])
    assert abs(bench.fit_exponent(x, 3.0 * x**0.8) - 0.8) < 1e-9
    assert abs(bench.fit_exponent(x, 5.0 + 0 * x)) < 1e-9


def test_quality_configs_vary_every_knob_and_are_unique():
    cfgs = bench.quality_configs(quick=True, size=256)
    keys = {tuple(sorted(c.items())) for c in cfgs}
    assert len(keys) == len(cfgs)
    for knob in ("map_scale", "map_filter", "supersample", "terrain", "precision", "lod_bias"):
        assert len({c[knob] for c in cfgs}) > 1, knob
    assert min(c["map_scale"] for c in cfgs) == 0.125 and max(c["map_scale"] for c in cfgs) == 2.0


def test_resampled_heights_keep_the_field():
    from softpond.scene.terrain import procedural_heights

    h = procedural_heights()
    same = bench.resampled_heights(h.shape[0])
    np.testing.assert_allclose(same, h, atol=1e-5)
    assert bench.resampled_heights(65).shape == (65, 65)


def test_errors_of_identical_images_are_zero():
    a = np.random.default_rng(0).random((8, 8, 3)).astype(np.float32)
    e = bench._errors(a, a)
    assert e["rmse"] == 0 and e["max_abs"] == 0 and e["psnr"] == float("inf")
    e = bench._errors(a, a + np.float32(0.1))
    assert abs(e["rmse"] - 0.1) < 1e-6 and abs(e["psnr"] - 20.0) < 1e-4


def test_markdown_reports_every_section():
    row = {"map_scale": 1.0, "map_filter": "bilinear", "supersample": 1, "terrain": 129, "precision": "float32",
           "ms": 10.0, "rmse": 0.01, "max_abs": 0.1, "psnr": 40.0, "flip_mean": None, "pareto": True}
    result = {
        "machine": {"cpu": "cpu", "cores": 2, "numba_threads": 2, "python": "3", "numpy": "2", "numba": "0"},
        "quick": True, "size": 64, "repeats": 1, "first_frame_s": 1.0, "reference": {"ms": 100.0},
        "quality": [row], "pareto": [row],
        "skip": [{"view": "off-screen", "water_fraction": 0.0, "ms_skip_on": 2.0, "ms_skip_off": 8.0}],
        "scaling": {"by_resolution": [{"size": 64, "pixels": 4096, "ms": 1.0}], "pixels_exponent": 1.0,
                    "by_triangles": [{"terrain": 65, "triangles": 8192, "ms": 1.0}], "triangles_exponent": 0.5},
        "render_process": {"cold_s": 20.0, "warm_s": 1.5},
        "llvmpipe": [{"renderer": "llvmpipe", "size": 64, "repeats": 1, "softpond_ms": 30.0, "llvmpipe_ms": 10.0,
                      "frame_ratio": 3.0, "stages": [{"stage": "main", "softpond_ms": 3, "llvmpipe_ms": 1, "ratio": 3.0}]},
                     {"error": "no EGL", "size": 128}],
    }
    md = bench.markdown(result)
    for needle in ("10.0 *", "| off-screen | 0.0% | 2.0 | 8.0 | 0.25 |", "exponent in pixels: 1.0",
                   "1.5 s with numba's cache filled", "Against Mesa llvmpipe (the reference GL port), 64²",
                   "| **frame** | 30.0 | 10.0 | 3.0 |", "llvmpipe comparison: no EGL"):
        assert needle in md, needle


def _physics_result(flip):
    row = {"map_scale": 1.0, "map_filter": "bilinear", "supersample": 1, "terrain": 129, "precision": "float32",
           "lod_bias": 0.0, "ms": 10.0, "rmse": 0.01, "max_abs": 0.1, "psnr": 40.0, "flip_mean": flip, "pareto": True}
    skip = [{"view": v, "water_fraction": f, "ms_skip_on": on, "ms_skip_off": 9.0, "shading": "compiled"}
            for v, f, on in (("off-screen", 0.0, 2.0), ("~5%", 0.05, 3.0), ("~100%", 0.95, 8.0))]
    return {
        "machine": {"cpu": "cpu", "cores": 2, "numba_threads": 2, "python": "3", "numpy": "2", "numba": "0"},
        "quick": True, "size": 64, "repeats": 1, "first_frame_s": 1.0, "reference": {"ms": 100.0},
        "quality": [row], "pareto": [row], "skip": skip, "skip_target": bench.skip_target(skip),
        "scaling": {"by_resolution": [{"size": 64, "pixels": 4096, "ms": 1.0}], "pixels_exponent": 1.0,
                    "by_triangles": [{"terrain": 65, "triangles": 8192, "ms": 1.0}], "triangles_exponent": 0.5},
        "render_process": {"cold_s": 20.0, "warm_s": 1.5}, "llvmpipe": None,
        "flip_missing": None if flip is not None else bench.FLIP_MISSING,
        "physics": {"size": 64, "physical_frame_ms": 5.0, "rmse": 0.2, "max_abs": 0.5, "psnr": 14.0, "flip_mean": flip,
                    "components": {c: flip for c in ("reflect", "refract", "fresnel")},
                    "settings_vs_reference": {"rmse": 0.01, "flip_mean": flip}},
    }


def test_a_report_without_flip_says_flip_is_not_installed_and_how_to_install_it():
    """It printed "reflect -, refract -, fresnel -" and FLIP columns of "-" without a word why."""
    md = bench.markdown(_physics_result(None))
    assert md.count("FLIP is not installed (pip install 'softpond[flip]')") == 2, md  # the sweep's table, physics
    assert "reflect -" not in md
    with_flip = bench.markdown(_physics_result(0.25))
    assert "not installed" not in with_flip and "reflect 0.2500, refract 0.2500, fresnel 0.2500" in with_flip


def test_the_report_names_no_issue_numbers():
    """ "Issue 15's target ... not met" meant nothing to a user: the target is said in words."""
    md = bench.markdown(_physics_result(None))
    assert "issue" not in md.lower()
    assert "Skipping target (the map passes' cost follows the water on screen)" in md and "3.0 ms against" in md


def test_errors_and_flip_missing_without_flip_evaluator(monkeypatch):
    import sys

    a = np.zeros((4, 4, 3), np.float32)
    monkeypatch.setitem(sys.modules, "flip_evaluator", None)  # import flip_evaluator raises ImportError
    assert bench.flip_missing() == bench.FLIP_MISSING
    assert bench._errors(a, a)["flip_mean"] is None
    result = _physics_result(None)
    del result["flip_missing"]  # a bench.json from before: this Python's answer
    assert "FLIP is not installed" in bench.markdown(result)


def test_the_quick_options_help_states_what_it_does_not_a_time():
    """ "under 3 minutes on 2 cores" was 8 minutes on a loaded machine: the help says what is smaller."""
    from softpond.cli import build_parser

    sub = build_parser()._subparsers._group_actions[0].choices["bench"]
    text = " ".join(sub.format_help().split())
    assert "minute" not in text
    assert (f"{bench.SIZES[1]}² instead of {bench.SIZES[0]}², fewer configurations, {bench.REPEATS[1]} timed frames "
            f"each instead of {bench.REPEATS[0]}") in text
