"""Conforming sub-pixel precision (softpond.tools.subpixel, docs/porting.md "The edge mask"): the kit
marks the pixels whose colour moves by more than an 8-bit step when a pass's image moves by up
to 1/32 pixel (vertices snapped to 1/16, Vulkan's minimum), compare leaves them out as it leaves
out an edge, and a GPU that snaps so (SwiftShader: ports/webgl's reflection_map of
stress_odd_size, 99.39% within 2/255 before) passes at 100% outside the mask."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from softpond.framesetup import setup_of
from softpond.image import write_npy
from softpond.pipeline import render
from softpond.tools import compare, export, subpixel


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    scene, t, label = export.resolve_case("stress_odd_size")
    out = tmp_path_factory.mktemp("subpixel") / "kit"
    export.write_kit(scene, t, out, label=label)
    return out, scene, t


def test_the_shift_moves_the_image_and_leaves_the_views_plans(kit):
    _, scene, t = kit
    setup = setup_of(scene, t, {}, stages=True, caller="test", left_out=None)
    before = {n: p.matrix.copy() for n, p in setup.plans.items()}
    moved = subpixel.shifted(setup, 0.5, 0.0)
    assert all((setup.plans[n].matrix == before[n]).all() for n in before)
    p = np.array([3.0, 2.5, 1.0, 1.0])
    for name, plan in setup.plans.items():
        a, b = p @ plan.matrix, p @ moved.plans[name].matrix
        w = plan.size[0]
        assert (b[0] / b[3] - a[0] / a[3]) * w / 2 == pytest.approx(0.5) and b[1] / b[3] == pytest.approx(a[1] / a[3])
        if plan.clip_plane is not None:  # the same world point on the same side of the same plane
            assert np.dot(moved.plans[name].clip_plane, b) == pytest.approx(np.dot(plan.clip_plane, a))


def test_a_port_that_snaps_to_a_sixteenth_passes_outside_the_mask_and_not_without_it(kit, tmp_path):
    out, scene, t = kit
    m = export.load_manifest(out)
    entry = {p["name"]: p for p in m["passes"]}["reflection"]
    assert entry["subpixel_bits"] == subpixel.SUBPIXEL_BITS == 4
    marked = np.load(out / entry["subpixel_mask"]) > 0
    assert 0 < marked.mean() < 0.2
    # a conforming GPU's answer: the frame as seen from a corner of the 1/32-pixel box
    setup = setup_of(scene, t, {}, stages=True, caller="test", left_out=None)
    r = subpixel.reach()
    other = render(subpixel.shifted(setup, r, -r))
    (tmp_path / "port" / "stages").mkdir(parents=True)
    for name in m["stages"]:
        write_npy(tmp_path / "port" / "stages" / f"{name}.npy", np.asarray(other.stages[name], np.float32))
    rep = compare.run(out, tmp_path / "port", flip=False)
    assert rep["passed"] and rep["stages"]["reflection_map"]["share_within_2"] == 1.0
    bare = tmp_path / "bare"  # the same kit without the marks: the moved pixels are counted
    shutil.copytree(out, bare)
    for p in m["passes"]:
        p.pop("subpixel_mask", None)
    (bare / "manifest.json").write_text(json.dumps(m))
    rep = compare.run(bare, tmp_path / "port", flip=False)
    assert rep["stages"]["reflection_map"]["share_within_2"] < 1.0


def test_a_mask_of_the_wrong_shape_is_refused(kit, tmp_path):
    out, *_ = kit
    bad = tmp_path / "kit"
    shutil.copytree(out, bad)
    m = export.load_manifest(bad)
    rel = {p["name"]: p for p in m["passes"]}["reflection"]["subpixel_mask"]
    write_npy(bad / rel, np.zeros((3, 4), np.uint8))
    with pytest.raises(compare.CompareError, match="subpixel_mask.npy"):
        compare.kit_masks(bad, m)
