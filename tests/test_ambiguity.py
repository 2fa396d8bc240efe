"""Conforming nearest lookups (spec.md, "Conforming nearest lookups"; softpond.shading.ambiguity):
the kit of a case with point-sampled wave maps marks the pixels where a lookup lies within 2^-8
texel of a texel boundary and carries the stages as the other texel makes them; compare accepts
either value there ("ambiguous, accepted"), and only there."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from softpond.framesetup import setup_of
from softpond.pipeline import render
from softpond.image import to_unorm8, write_npy
from softpond.shading import ambiguity
from softpond.tools import compare, export

@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    scene, t, label = export.resolve_case("wave_nearest")  # at its golden size: the share is the case's
    out = tmp_path_factory.mktemp("ambiguity") / "kit"
    export.write_kit(scene, t, out, label=label)
    return out, scene, t


def _port(kit_dir, dest, replace=None):
    """The kit's stages as a port's output; ``replace``: stage -> (pixels (H, W) bool, values)
    written there instead."""
    (dest / "stages").mkdir(parents=True)
    m = export.load_manifest(kit_dir)
    for n, info in m["stages"].items():
        a = np.load(kit_dir / info["npy"])
        if replace and n in replace:
            where, values = replace[n]
            a[where] = values[where]
        write_npy(dest / "stages" / f"{n}.npy", a)
    return dest


def test_neighbour_moves_only_lookups_near_a_boundary():
    w = 4
    u = np.array([2 + 2.0 ** -10, 2 - 2.0 ** -10, 2 + 2.0 ** -7, 2.5], np.float64) / w
    coord = np.stack([u, np.full(4, 0.5 / w)], axis=1).astype(np.float32)
    moved, amb = ambiguity.neighbour(coord, w, w)
    assert amb.tolist() == [True, True, False, False]
    assert np.floor(moved[:, 0] * w).tolist() == [1, 2, 2, 2]  # across the boundary at 2, or where it was
    assert (moved[:, 1] == coord[:, 1]).all()
    assert ambiguity.neighbour(coord, w, w, bits=None)[1].all()


def test_a_marked_pixel_is_ambiguous_only_where_the_alternative_can_decide():
    """Of the marked pixels, those whose two conforming answers agree within the tolerance are
    not ambiguous (either passes); a port's value is judged against the nearer answer."""
    prof = compare.PROFILES["gpu-8bit"]
    tol = prof.tolerance
    steps = np.full((4, 8, 3), 100)
    alt = steps.copy()
    alt[0, :4] += 1  # four marked pixels one step from the reference: not ambiguous
    alt[1, :2] += 10  # two far apart: ambiguous
    alt[2, 0] += tol  # the tolerance apart, and the port one step further: passes through it alone
    marked = np.zeros((4, 8), bool)
    marked[0, :4] = marked[1, :2] = marked[2, 0] = True
    test = alt.copy()  # a port that read the other texel wherever one is conforming
    test[2, 0] += 1
    ref, alt, test = ((a / 255).astype(np.float32) for a in (steps, alt, test))
    res, _ = compare.compare_arrays("final", ref, test, prof, alternative=(marked, alt), flip=False)
    assert (res.ambiguous_pixels, res.ambiguous_accepted) == (3, 3)
    assert res.max_abs == pytest.approx(1 / 255)  # every pixel within a step of a conforming answer
    assert res.share_within_2 == res.share_within_2_unambiguous == 1.0 and res.passed
    # the reference itself: only the answers' own distance makes a pixel ambiguous
    res, _ = compare.compare_arrays("final", ref, ref, prof, alternative=(marked, alt), flip=False)
    assert (res.ambiguous_pixels, res.ambiguous_accepted) == (2, 0)


def test_the_ambiguity_stays_under_3_percent_of_every_stage(kit, tmp_path):
    """issue 37's limit, over each stage's counted pixels: the marked pixels where a conforming
    GPU's answer (the kit's alternative) lies beyond the tolerance of softpond's; the band of
    2^-8 texel alone marks 3.03% of wave_nearest's."""
    out, *_ = kit
    m = export.load_manifest(out)
    rep = compare.run(out, _port(out, tmp_path / "same"), flip=False)
    tol = compare.PROFILES["gpu-8bit"].tolerance
    refs = {n: (out / m["stages"][n]["npy"], np.load(out / m["stages"][n]["npy"]), False) for n in m["stages"]}
    domains = compare.water_domains(np.load(out / m["stages"]["water_mask"]["npy"]) > 0)
    masks = compare.kit_masks(out, m)
    for name, (marked, alt) in compare.kit_alternatives(out, m, refs).items():
        r, ref = rep["stages"][name], refs[name][1]
        if r["kind"] == "color":
            alt, ref = to_unorm8(alt).astype(np.float64) / 255, to_unorm8(ref).astype(np.float64) / 255
        apart = np.abs(alt - ref).reshape(*ref.shape[:2], -1).max(axis=2) * 255 > tol + 1e-6
        counted = domains.get(name, True) & ~masks.get(name, np.zeros(marked.shape, bool))
        assert r["ambiguous_pixels"] == (marked & apart & counted).sum(), name
        assert r["ambiguous_pixels"] < 0.03 * r["counted_pixels"], (name, r["ambiguous_pixels"], r["counted_pixels"])
    assert rep["stages"]["wave_normal"]["ambiguous_pixels"] > 0.02 * rep["stages"]["wave_normal"]["counted_pixels"]


def test_the_kit_marks_what_the_precision_allows_and_carries_the_other_texels_stages(kit):
    out, *_ = kit
    m = export.load_manifest(out)
    entry = m["ambiguity"]
    assert entry["coordinate_bits"] == ambiguity.SUBTEXEL_BITS == 8
    marked = np.load(out / entry["mask"]) > 0
    water = np.load(out / m["stages"]["water_mask"]["npy"]) > 0
    assert marked.any() and not (marked & ~water).any()
    assert {"wave_normal", "fresnel", "final"} <= set(entry["stages"]) and "projected_uv" not in entry["stages"]
    refs = {n: (out / m["stages"][n]["npy"], np.load(out / m["stages"][n]["npy"]), False) for n in m["stages"]}
    domains = compare.water_domains(water)
    masks = compare.kit_masks(out, m)
    # The share over the pixels the agreement counts (the water outside the edge mask): four
    # nearest coordinates a pixel (two maps, u and v), each ambiguous within 2^-8 texel of either
    # side of a boundary, mark 1 - (1 - 2^-7)^4 = 3.09% of evenly spread lookups, whatever 3% a
    # limit says (docs/porting.md, "What still differs, and why"); within 4 sigma of it here.
    counted_water = water & ~masks["wave_normal"]
    expected = 1 - (1 - 2.0 ** (1 - ambiguity.SUBTEXEL_BITS)) ** 4
    share = (marked & counted_water).sum() / counted_water.sum()
    assert abs(share - expected) < 4 * np.sqrt(expected * (1 - expected) / counted_water.sum()), share
    for name, (amb, alt) in compare.kit_alternatives(out, m, refs).items():
        counted = domains.get(name, np.ones(amb.shape, bool)) & ~masks.get(name, np.zeros(amb.shape, bool))
        assert 0 < (amb & counted).sum() <= (marked & counted).sum(), name  # where the other texel changes it
        assert (alt[~amb] == refs[name][1][~amb]).all(), name  # the alternative only where marked


def test_the_agreement_outside_the_ambiguity_leaves_out_only_its_pixels(kit, tmp_path):
    """share_within_2_unambiguous (docs/porting.md's tables): a port that takes the other texel
    at every marked pixel is judged at its distance to the nearer conforming answer, 0 in every
    stage, also where the two answers are within the tolerance of each other (where the stage
    is not ambiguous in effect); one that is also wrong at an unmarked pixel is not 100% within
    2/255 outside the ambiguity."""
    out, *_ = kit
    m = export.load_manifest(out)
    refs = {n: (out / m["stages"][n]["npy"], np.load(out / m["stages"][n]["npy"]), False) for n in m["stages"]}
    alts = compare.kit_alternatives(out, m, refs)
    rep = compare.run(out, _port(out, tmp_path / "other", alts), flip=False)
    for name in alts:
        r = rep["stages"][name]
        assert r["max_abs"] == 0.0 and r["share_within_2"] == r["share_within_2_unambiguous"] == 1.0, name
    r = rep["stages"]["wave_normal"]
    assert r["ambiguous_pixels"] > 0.02 * r["counted_pixels"]
    amb, alt = alts["wave_normal"]
    masks = compare.kit_masks(out, m)
    water = np.load(out / m["stages"]["water_mask"]["npy"]) > 0
    clear = np.argwhere(water & ~amb & ~masks["wave_normal"])[0]
    wrong = alt.copy()
    wrong[tuple(clear)] = -refs["wave_normal"][1][tuple(clear)]
    one = np.zeros(amb.shape, bool)
    one[tuple(clear)] = True
    rep = compare.run(out, _port(out, tmp_path / "wrong", {**alts, "wave_normal": (amb | one, wrong)}), flip=False)
    r2 = rep["stages"]["wave_normal"]
    assert r2["share_within_2_unambiguous"] == pytest.approx(1.0 - 1.0 / (r2["counted_pixels"] - r2["ambiguous_pixels"]))


def test_a_port_that_reads_the_other_texel_where_marked_passes(kit, tmp_path):
    out, *_ = kit
    m = export.load_manifest(out)
    refs = {n: (out / m["stages"][n]["npy"], np.load(out / m["stages"][n]["npy"]), False) for n in m["stages"]}
    alts = compare.kit_alternatives(out, m, refs)
    port = _port(out, tmp_path / "other", {n: alts[n] for n in alts})
    rep = compare.run(out, port, flip=False, gate_all=True)
    assert rep["passed"], compare.format_report(rep)
    r = rep["stages"]["wave_normal"]
    assert r["ambiguous_accepted"] > 0 and r["share_beyond"] == 0.0 and r["max_abs"] <= 3 / 255 + 1e-6
    assert rep["stages"]["final"]["ambiguous_accepted"] > 0
    text = compare.format_report(rep)
    assert "ambiguous, accepted" in text.splitlines()[2]
    assert f"{r['ambiguous_accepted']} of {r['ambiguous_pixels']}" in next(
        line for line in text.splitlines() if line.startswith("wave_normal "))
    js = json.loads(json.dumps(compare._json_safe(rep)))
    assert js["stages"]["wave_normal"]["ambiguous_accepted"] == r["ambiguous_accepted"]
    from softpond.tools import report

    arrays = {}
    rep_html = compare.run(out, port, flip=False, arrays=arrays)
    page = report.compare_html(rep_html, report.compare_images_for(rep_html, arrays))
    assert "<th>ambiguous, accepted</th>" in page.replace(' class="l"', "")
    assert f"<td>{r['ambiguous_accepted']} of {r['ambiguous_pixels']}</td>" in page.replace(' class="l"', "")
    # the same port against the kit without its ambiguity: the other texels are judged as errors
    bare = tmp_path / "bare"
    shutil.copytree(out, bare)
    m.pop("ambiguity")
    (bare / "manifest.json").write_text(json.dumps(m))
    rep = compare.run(bare, port, flip=False, gate_all=True)
    assert not rep["passed"] and rep["stages"]["wave_normal"]["ambiguous_pixels"] == 0
    assert not rep["stages"]["wave_normal"]["passed"]


def test_the_other_texel_at_an_unmarked_pixel_fails(kit, tmp_path):
    out, scene, t = kit
    m = export.load_manifest(out)
    marked = np.load(out / m["ambiguity"]["mask"]) > 0
    water = np.load(out / m["stages"]["water_mask"]["npy"]) > 0
    setup = setup_of(scene, t, {}, stages=True, caller="test", left_out=None)
    with ambiguity.alternatives(setup.sizes.main, bits=None):  # every lookup across its nearer boundary
        forced = render(setup)
    unmarked = water & ~marked
    port = _port(out, tmp_path / "wrong", {n: (unmarked, np.asarray(forced.stages[n]))
                                             for n in m["ambiguity"]["stages"] if n != "final"})
    rep = compare.run(out, port, flip=False, gate_all=True)
    r = rep["stages"]["wave_normal"]
    assert not rep["passed"] and not r["passed"] and r["share_beyond"] > 0.005
    assert r["ambiguous_accepted"] == 0
