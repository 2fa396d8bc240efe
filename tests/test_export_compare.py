"""`softpond export` (the port kit) and `softpond compare` (metrics, edge mask, profiles), no GL."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from softpond import linalg

from softpond.tools import compare, export
from softpond.cli import main as cli_main
from softpond.image import to_unorm8, write_npy, write_png
from softpond.shading.water import wave_offsets

SIZE = (96, 72)


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    """A kit of the golden case fig5_perturbed at t = 1.5 s, small, and the Frame it was made from."""
    from softpond import render

    scene, t, label = export.resolve_case("fig5_perturbed", time=1.5, size=SIZE)
    frame = render(scene, time=t)
    out = tmp_path_factory.mktemp("kit") / "kit"
    manifest = export.write_kit(scene, t, out, label=label, frame=frame)
    return out, manifest, scene, frame


def _copy_stages(kit_dir, dest, names=None, ext=".npy"):
    (dest / "stages").mkdir(parents=True, exist_ok=True)
    m = export.load_manifest(kit_dir)
    for n in names or m["stages"]:
        shutil.copy(kit_dir / m["stages"][n][ext.strip(".")], dest / "stages" / f"{n}{ext}")
    return dest


# ---------------------------------------------------------------------------- the kit


def test_kit_has_every_file_the_manifest_names(kit):
    out, m, scene, frame = kit
    assert (out / "README.md").is_file() and m["format"] == export.KIT_FORMAT
    assert m["size"] == list(SIZE) and m["time"] == 1.5
    named = []
    for mesh in m["meshes"].values():
        named += [a["npy"] for a in mesh["arrays"].values()]
    for tex in m["textures"].values():
        named += [f for lv in tex["levels"] for f in (lv["npy"], lv["png"])]
    for p in m["passes"]:
        named += [p["world_to_clip_npy"]] + [e["clip_positions"] for e in p["meshes"]] + ([p["tri_id"]] if p["tri_id"] else [])
    named += [f for s in m["stages"].values() for f in (s["npy"], s["png"])]
    missing = [f for f in named if not (out / f).is_file()]
    assert not missing
    assert set(m["stages"]) == set(frame.stages)
    readme = (out / "README.md").read_text()
    for word in ("manifest.json", "meshes.bin", "textures.bin", "tri_id.npy", "SPKBIN01", "row vectors", "2.0*c.z - c.w"):
        assert word in readme, word


def test_meshes_textures_and_stages_are_softponds_arrays(kit):
    out, m, scene, frame = kit
    packed = export.read_bin(out / "meshes.bin")
    for mesh in scene.meshes:
        np.testing.assert_array_equal(np.load(out / f"meshes/{mesh.name}/positions.npy"), mesh.positions)
        np.testing.assert_array_equal(packed[f"{mesh.name}/indices"], mesh.indices)
        for k, a in mesh.attributes.items():
            np.testing.assert_array_equal(packed[f"{mesh.name}/{k}"], a)
    tex_bin = export.read_bin(out / "textures.bin")
    for name, tex in [*scene.textures.items(), ("wave_map0", scene.water.wave_map0)]:
        assert len(m["textures"][name]["levels"]) == tex.nlevels
        for k, lv in enumerate(tex.levels):
            np.testing.assert_array_equal(np.load(out / f"textures/{name}/mip{k}.npy"), lv)
            np.testing.assert_array_equal(tex_bin[f"{name}/mip{k}"], lv)
    with Image.open(out / "textures/sand/mip3.png") as im:
        assert im.size == (32, 32)
    for name, arr in frame.stages.items():
        got = np.load(out / f"stages/{name}.npy")
        assert got.dtype == np.float32 and np.array_equal(got, arr), name
    assert m["textures"]["sand"]["sampler"]["filter"] == "trilinear"
    assert m["textures"]["sand"]["sampler"]["address"] == "wrap"
    assert m["textures"]["clouds"]["sampler"]["filter"] == "bilinear"


def test_container_round_trip_and_layout(tmp_path):
    arrays = {"a": np.arange(7, dtype=np.float32), "b/c": np.arange(12, dtype=np.int32).reshape(3, 4),
              "d": np.eye(4)}
    raw = export.bin_bytes(arrays)
    assert raw[:8] == b"SPKBIN01"
    n = int.from_bytes(raw[8:12], "little")
    assert (12 + n) % 16 == 0
    header = json.loads(raw[12:12 + n])
    assert [e["dtype"] for e in header["arrays"]] == ["<f4", "<i4", "<f8"]
    assert all(e["offset"] % 16 == 0 for e in header["arrays"])
    (tmp_path / "x.bin").write_bytes(raw)
    back = export.read_bin(tmp_path / "x.bin")
    for k, a in arrays.items():
        np.testing.assert_array_equal(back[k], a)
    (tmp_path / "y.bin").write_bytes(b"NOTMAGIC" + raw[8:])
    with pytest.raises(ValueError, match="not a softpond container"):
        export.read_bin(tmp_path / "y.bin")


def test_pass_matrices_follow_the_stated_conventions(kit):
    """[p, 1] . M gives softpond's clip positions, and through the D3D viewport (y down, centres
    at +0.5) every visible triangle covers the pixel whose id it owns."""
    out, m, scene, frame = kit
    for p in m["passes"]:
        M = np.array(p["world_to_clip"])
        np.testing.assert_array_equal(np.load(out / p["world_to_clip_npy"]), M)
        for e in p["meshes"]:
            mesh = next(x for x in scene.meshes if x.name == e["name"])
            clip = np.load(out / e["clip_positions"])
            np.testing.assert_array_equal(clip, linalg.transform_points(mesh.positions, M).astype(np.float32))
            if p["drawn"] and e["name"] in frame.passes[p["name"]].clip:
                np.testing.assert_array_equal(clip, frame.passes[p["name"]].clip[e["name"]])
    main = next(p for p in m["passes"] if p["name"] == "main")
    tri = np.load(out / main["tri_id"])
    w, h = main["target"]["width"], main["target"]["height"]
    ys, xs = np.nonzero(tri >= 0)
    pick = np.random.default_rng(1).choice(ys.size, 300, replace=False)
    bounds = {e["name"]: (e["id_offset"], e["id_offset"] + e["triangles"]) for e in main["meshes"]}
    checked = 0
    for y, x in zip(ys[pick], xs[pick]):
        t = tri[y, x]
        name = next(n for n, (a, b) in bounds.items() if a <= t < b)
        idx = np.load(out / m["meshes"][name]["arrays"]["indices"]["npy"])[t - bounds[name][0]]
        c = np.load(out / f"passes/main/clip/{name}.npy")[idx].astype(np.float64)
        if np.any(c[:, 3] <= 0):
            continue  # clipped by the near plane: its screen footprint is not the triangle's
        sx = (c[:, 0] / c[:, 3] + 1) * w / 2
        sy = (1 - c[:, 1] / c[:, 3]) * h / 2
        assert sx.min() - 1e-3 <= x + 0.5 <= sx.max() + 1e-3 and sy.min() - 1e-3 <= y + 0.5 <= sy.max() + 1e-3
        checked += 1
    assert checked > 200


def test_clip_planes_and_culls(kit):
    out, m, scene, frame = kit
    passes = {p["name"]: p for p in m["passes"]}
    terrain = next(x for x in scene.meshes if x.name == "terrain")
    above = terrain.positions[:, 1] > scene.water.height + 0.01
    below = terrain.positions[:, 1] < scene.water.height - 0.01
    for name in ("refraction", "reflection"):
        p = passes[name]
        assert p["clip_method"] == "user-plane" and p["clip_z"] == "d3d"
        clip = np.load(out / f"passes/{name}/clip/terrain.npy").astype(np.float64)
        d = clip @ np.array(p["clip_plane"])
        # refraction keeps what is below the water; the mirrored reflection what was above it
        kept, dropped = (below, above) if name == "refraction" else (above, below)
        assert np.all(d[kept & (clip[:, 3] > 0)] > 0) and np.all(d[dropped & (clip[:, 3] > 0)] < 0)
    assert passes["main"]["clip_plane"] is None
    culls = {p: {e["name"]: e["cull"] for e in passes[p]["meshes"]} for p in passes}
    assert culls["main"] == {"terrain": "ccw", "columns": "ccw", "sky": "none", "water": "ccw"}
    assert culls["refraction"] == {"terrain": "ccw", "columns": "ccw", "sky": "none"}
    assert culls["reflection"] == {"terrain": "cw", "columns": "cw", "sky": "none"}
    sc = m["render"]["map_scissor"]
    assert passes["refraction"]["scissor"] == sc and passes["main"]["scissor"] is None
    assert passes["main"]["viewport"] == [0, 0, *SIZE] and passes["main"]["clear_color"] == [1.0, 1.0, 1.0]


def test_water_uniforms_at_the_time(kit):
    out, m, scene, frame = kit
    w = m["water"]
    o0, o1 = wave_offsets(scene.water.wave_velocity0, scene.water.wave_velocity1, 1.5)
    assert w["wave_offset0"] == o0.tolist() and w["wave_offset1"] == o1.tolist()
    assert w["ripple_scale"] == list(scene.water.ripple_scale) and w["refract_power"] == scene.water.refract_power
    assert w["eye"] == list(scene.camera.eye) and w["profile"] == "paper"
    d = np.array(scene.light.direction, np.float64)
    np.testing.assert_allclose(m["materials"]["to_light"], -d / np.linalg.norm(d), rtol=1e-6)


def test_export_cli(tmp_path, capsys):
    assert cli_main(["export", "default", str(tmp_path / "k"), "--size", "40x30", "--time", "2", "-q"]) == 0
    m = export.load_manifest(tmp_path / "k")
    assert m["size"] == [40, 30] and m["time"] == 2.0
    assert cli_main(["export", "default", str(tmp_path / "k"), "--size", "40x30", "-q"]) == 0  # a kit is overwritten
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "keep.txt").write_text("mine")
    assert cli_main(["export", "default", str(tmp_path / "junk"), "-q"]) == 2
    assert "not empty" in capsys.readouterr().err and (tmp_path / "junk" / "keep.txt").read_text() == "mine"
    assert cli_main(["export", "no_such_case", str(tmp_path / "k2"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "no_such_case" in err and "golden cases:" in err
    assert cli_main(["export", str(tmp_path / "missing.toml"), str(tmp_path / "k3"), "-q"]) == 2
    toml = tmp_path / "s.toml"
    toml.write_text("[render]\nsize = [32, 24]\n[water]\nrefract_bias = 0.3\n")
    assert cli_main(["export", str(toml), str(tmp_path / "k4"), "--time", "0.5", "-q"]) == 0
    m = export.load_manifest(tmp_path / "k4")
    assert m["size"] == [32, 24] and m["water"]["refract_bias"] == 0.3


def test_every_golden_case_resolves():
    for name in export.golden_case_names():
        scene, t, label = export.resolve_case(name)
        assert label == name and np.isfinite(t)
    from softpond.tools import golden

    case = golden.select(["murk"])[0]
    scene, t, _ = export.resolve_case("murk")
    assert t == case.time and scene.water.murk == case.settings["murk"]


# ---------------------------------------------------------------------------- compare


def test_a_kit_agrees_with_itself_exactly(kit, tmp_path, capsys):
    out, *_ = kit
    test = _copy_stages(out, tmp_path / "same")
    assert cli_main(["compare", str(out), str(test), "--profile", "exact", "--no-flip"]) == 0
    text = capsys.readouterr().out
    assert "result: PASS" in text and "profile exact" in text
    shutil.copytree(out, tmp_path / "kit_copy")
    assert cli_main(["compare", str(out), str(tmp_path / "kit_copy"), "--no-flip"]) == 0  # a kit is a valid TEST too
    assert cli_main(["compare", str(out), str(out), "--no-flip"]) == 2  # but not the REFERENCE itself


def test_json_report(kit, tmp_path, capsys):
    out, m, *_ = kit
    test = _copy_stages(out, tmp_path / "same", [n for n in m["stages"] if n != "specular"])
    capsys.readouterr()
    assert cli_main(["compare", str(out), str(test), "--json", "--no-flip"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["passed"] and set(report["stages"]) == set(m["stages"]) - {"specular"}
    assert report["stages"]["final"]["max_abs"] == 0 and report["stages"]["final"]["psnr"] == "inf"
    assert report["stages"]["final"]["gated"] and not report["stages"]["wave_normal"]["gated"]
    assert report["missing"] == ["specular"] and report["profile"]["name"] == "gpu-8bit"  # reports only: not a failure


def _perturbed(kit_dir, dest, stage, fn):
    """Every stage of the kit, one of them changed by ``fn``."""
    test = _copy_stages(kit_dir, dest)
    a = np.load(test / "stages" / f"{stage}.npy")
    write_npy(test / "stages" / f"{stage}.npy", fn(a.copy()).astype(np.float32))
    return test


def test_tolerance_and_share_cap(kit, tmp_path):
    out, m, *_ = kit
    ref = np.load(out / "stages/final.npy")
    masks = compare.kit_masks(out)["final"]
    counted = ~masks
    # every pixel 2/255 brighter: within the tolerance, but not exact
    test = _perturbed(out, tmp_path / "a", "final", lambda a: a + 2.0 / 255)
    rep = compare.run(out, test, flip=False)
    r = rep["stages"]["final"]
    unsat = (to_unorm8(ref) <= 252).all(axis=-1)
    assert rep["passed"] and r["share_beyond"] == 0.0
    assert abs(r["share_within_2"] - 1.0) < 1e-9 and r["max_abs"] <= 2.0 / 255 + 1e-9
    assert not compare.run(out, test, "exact", flip=False)["passed"]
    # 4/255 on 2% of the counted, unsaturated pixels: beyond 3/255 on more than 0.5% -> fail
    ys, xs = np.nonzero(counted & unsat)
    sel = np.random.default_rng(0).choice(ys.size, int(0.02 * ys.size), replace=False)

    def bump(a, k):
        a[ys[sel], xs[sel]] += k / 255.0
        return a

    test = _perturbed(out, tmp_path / "b", "final", lambda a: bump(a, 4))
    r = compare.run(out, test, flip=False)["stages"]["final"]
    assert not r["passed"] and abs(r["share_beyond"] - sel.size / counted.sum()) < 1e-9
    assert cli_main(["compare", str(out), str(test), "--no-flip"]) == 1
    assert cli_main(["compare", str(out), str(test), "--no-flip", "--tolerance", "4"]) == 0
    # the same bump on masked pixels only does not count (kept in the colour range: a value
    # outside it fails wherever it is, compare.value_range)
    my, mx = np.nonzero(masks)
    test = _perturbed(out, tmp_path / "c", "final",
                      lambda a: (a.__setitem__((my, mx), np.minimum(a[my, mx] + 0.3, 1.0)), a)[1])
    assert compare.run(out, test, flip=False)["passed"]
    assert not compare.run(out, test, flip=False, edge=False)["passed"]


def test_a_wrongly_flipped_frame_fails(kit, tmp_path):
    out, *_ = kit
    test = _perturbed(out, tmp_path / "flip", "final", lambda a: a[::-1])
    assert cli_main(["compare", str(out), str(test), "--no-flip"]) == 1
    test = _perturbed(out, tmp_path / "v", "projected_uv", lambda a: np.stack([a[..., 0], 1 - a[..., 1]], -1) * (a != 0))
    rep = compare.run(out, test, flip=False, gate_all=True)
    assert not rep["passed"] and rep["stages"]["projected_uv"]["share_beyond"] > 0.9


def test_intermediate_stages_report_but_do_not_decide(kit, tmp_path):
    out, *_ = kit
    test = _copy_stages(out, tmp_path / "t", ["final", "wave_normal"])
    wn = np.load(test / "stages/wave_normal.npy")
    write_npy(test / "stages/wave_normal.npy", wn * 0.9)
    only = ["final", "wave_normal"]
    rep = compare.run(out, test, flip=False, stages=only)
    assert rep["passed"] and not rep["stages"]["wave_normal"]["passed"]
    assert not compare.run(out, test, flip=False, gate_all=True, stages=only)["passed"]
    assert not compare.run(out, test, "exact", flip=False, stages=only)["passed"]


def test_png_stages_compare_as_8_bit(kit, tmp_path):
    out, *_ = kit
    only = ["final", "refraction_map", "wave_normal"]
    test = _copy_stages(out, tmp_path / "png", only, ext=".png")
    rep = compare.run(out, test, "exact", flip=False, stages=only[:2])
    assert rep["passed"] and rep["stages"]["final"]["quantized"]
    rep = compare.run(out, test, flip=False, stages=only)
    assert rep["passed"] and rep["stages"]["wave_normal"]["note"]  # a preview is not the value: not compared
    rep = compare.run(out, test, "exact", flip=False, stages=only)  # where every stage decides, it cannot pass
    assert not rep["passed"] and not rep["stages"]["wave_normal"]["passed"]


def test_images_and_heatmap(kit, tmp_path):
    out, *_ = kit
    ref = out / "stages/final.png"
    a = np.asarray(Image.open(ref)).copy()
    a[5:9, 5:9] = 255 - a[5:9, 5:9]
    a[20, 20] = np.minimum(a[20, 20].astype(int) + 2, 255)
    write_png(tmp_path / "t.png", a)
    heat = tmp_path / "heat.png"
    assert cli_main(["compare", str(ref), str(tmp_path / "t.png"), "--heatmap", str(heat), "--no-flip"]) == 0  # 16 px < 0.5%
    h = np.asarray(Image.open(heat))
    assert h.shape == a.shape
    assert h[6, 6][0] == 255 and h[6, 6][2] == 0  # beyond: orange to red
    assert h[20, 20][2] > 0 and h[20, 20][0] == 0  # within: blue
    assert (h[40, 40] == 0).all()  # equal: black
    assert cli_main(["compare", str(ref), str(tmp_path / "t.png"), "--profile", "exact", "--no-flip"]) == 1
    rgb = compare.heatmap_rgb(np.array([[np.nan, -1.0, 0.0, 1.0, 40.0]]), 3)
    assert [tuple(c) for c in rgb[0]] == [(30, 30, 30), (110, 110, 110), (0, 0, 0), (0, 0, 149), (255, 0, 0)]


def test_bad_input_exits_2(kit, tmp_path, capsys):
    out, *_ = kit
    assert cli_main(["compare", str(out), str(tmp_path / "nothing")]) == 2
    assert cli_main(["compare", str(out), str(out / "stages/final.png")]) == 2
    (tmp_path / "empty").mkdir()
    assert cli_main(["compare", str(out), str(tmp_path / "empty")]) == 2
    assert cli_main(["compare", str(tmp_path / "empty"), str(out)]) == 2  # not a kit
    assert "manifest.json" in capsys.readouterr().err
    (tmp_path / "bad.png").write_bytes(b"not a png")
    assert cli_main(["compare", str(out / "stages/final.png"), str(tmp_path / "bad.png")]) == 2
    assert cli_main(["compare", str(out), str(out), "--stages", "final,nope"]) == 2
    with pytest.raises(SystemExit) as e:
        cli_main(["compare", str(out), str(out), "--profile", "lenient"])
    assert e.value.code == 2


def test_shape_mismatch_is_bad_input(kit, tmp_path):
    out, *_ = kit
    test = _perturbed(out, tmp_path / "s", "final", lambda a: a[:-1])
    with pytest.raises(compare.CompareError, match=r"final\.npy: shape \[71, 96, 3\] differs from the reference's \[72, 96, 3\]"):
        compare.run(out, test, flip=False)


def test_flip_metrics(kit, tmp_path):
    pytest.importorskip("flip_evaluator", reason="flip-evaluator (the optional 'flip' extra) is not installed")
    out, *_ = kit
    same = compare.run(out, _copy_stages(out, tmp_path / "same", ["final"]))["stages"]["final"]
    assert same["flip_mean"] == 0.0 and same["flip_p99"] == 0.0
    noisy = _perturbed(out, tmp_path / "n", "final",
                       lambda a: a + np.random.default_rng(0).normal(0, 0.08, a.shape).astype(np.float32))
    r = compare.run(out, noisy)["stages"]["final"]
    assert r["flip_mean"] > 0.05 and not r["passed"] and r["flip_p95"] <= r["flip_p99"]


# ---------------------------------------------------------------------------- edge mask


def _brute_mask(tri, tris):
    h, w = tri.shape
    out = np.zeros((h, w), bool)
    for y in range(h):
        for x in range(w):
            for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                yy, xx = y + dy, x + dx
                if 0 <= yy < h and 0 <= xx < w:
                    a, b = tri[y, x], tri[yy, xx]
                    if a != b and not (a >= 0 and b >= 0 and set(tris[a]) & set(tris[b])):
                        out[y, x] = True
    return out


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_edge_mask_matches_its_definition(data):
    n_tris = data.draw(st.integers(1, 6))
    tris = np.array(data.draw(st.lists(st.lists(st.integers(0, 7), min_size=3, max_size=3), min_size=n_tris,
                                       max_size=n_tris)))
    h, w = data.draw(st.integers(1, 7)), data.draw(st.integers(1, 7))
    tri = np.array(data.draw(st.lists(st.integers(-1, n_tris - 1), min_size=h * w, max_size=h * w))).reshape(h, w)
    got = compare.edge_mask(tri.astype(np.int32), tris)
    assert np.array_equal(got, _brute_mask(tri, tris))


def test_edge_mask_marks_silhouettes_not_smooth_seams():
    tris = np.array([[0, 1, 2], [1, 2, 3], [10, 11, 12]])  # 0 and 1 share an edge, 2 stands alone
    tri = np.full((6, 9), -1, np.int32)
    tri[:, :3], tri[:, 3:6], tri[:, 6:] = 0, 1, 2
    tri[0, :] = -1
    mask = compare.edge_mask(tri, tris)
    assert not mask[2:, 1:5].any()  # the shared edge between 0 and 1 is smooth
    assert mask[2:, 5:7].all() and not mask[2:, 4].any() and not mask[2:, 7].any()  # both sides of 1 | 2
    assert mask[1, :].all() and mask[0, :].all()  # next to the clear colour


def test_kit_masks_cover_the_water_lookups_of_map_edges(kit):
    out, m, scene, frame = kit
    masks = compare.kit_masks(out)
    assert set(masks) == set(m["stages"])
    def pass_mask(name, p):  # the pass's edge mask and the pixels sub-pixel snapping may move (tools.subpixel)
        mask = compare.edge_mask(frame.passes[name].vis.tri_id, compare._pass_triangles(out, m, p))
        if p.get("subpixel_mask"):
            mask |= np.load(out / p["subpixel_mask"]) > 0
        return mask

    main = pass_mask("main", m["passes"][2])
    assert np.array_equal(masks["scene"], main)
    water = frame["water_mask"] > 0
    extra = masks["final"] & ~main
    assert extra.any() and not (extra & ~water).any()  # only water pixels gain, from the maps' edges
    assert np.array_equal(masks["wave_normal"], main)
    # a water pixel gains exactly when its bilinear lookup touches a masked texel of a map
    look = frame["projected_uv"] + frame["perturbation"]
    mw, mh = m["map_size"]
    edges = [pass_mask(n, p) for n, p in (("refraction", m["passes"][0]), ("reflection", m["passes"][1]))]
    ys, xs = np.nonzero(water & ~main)
    for y, x in zip(ys[::7], xs[::7]):
        i0 = int(np.floor(look[y, x, 0] * mw - 0.5))
        j0 = int(np.floor(look[y, x, 1] * mh - 0.5))
        hit = any(e[min(max(j, 0), mh - 1), min(max(i, 0), mw - 1)] for e in edges
                  for i in (i0, i0 + 1) for j in (j0, j0 + 1))
        assert masks["final"][y, x] == hit


# ---------------------------------------------------------------------------- issue 39: two stage folders


def test_compare_two_stage_folders_of_softpond_without_port_hints(tmp_path):
    """`softpond compare` wanted a kit; a student comparing two `render --stages` folders after
    an intentional change (more murk) got an error, then port troubleshooting. Two stage folders
    compare stage by stage (no edge mask: no triangle ids), and the first stage that differs is
    named without a port's hints."""
    import os
    import subprocess
    import sys

    def softpond(*args):
        return subprocess.run([sys.executable, "-m", "softpond", *map(str, args)], capture_output=True, text=True,
                              cwd=tmp_path, env=dict(os.environ), timeout=600)

    for name, extra in (("a", []), ("again", []), ("murky", ["--set", "water.murk=0.6"])):
        p = softpond("render", "--size", "48x36", "--time", "1", "-q", "--stages", name, *extra)
        assert p.returncode == 0, p.stderr
    p = softpond("compare", "a", "again", "--no-flip")
    assert p.returncode == 0 and "result: PASS" in p.stdout and "edge mask off" in p.stdout, p.stdout + p.stderr
    p = softpond("compare", "a", "murky", "--no-flip", "--html", "r.html")
    assert p.returncode == 1, p.stdout + p.stderr
    head = p.stdout.splitlines()[1]
    assert head.startswith("first stage beyond tolerance (pipeline order): refract_color"), head
    assert "look first at" not in p.stdout and "usual cause" not in p.stdout
    page = (tmp_path / "r.html").read_text()
    assert 'class="troubleshooting"' not in page and "--probe X,Y" not in page
    rep = json.loads(softpond("compare", "a", "murky", "--no-flip", "--json").stdout)
    assert rep["reference_kind"] == "stage folder" and rep["edge_mask"] is False
    assert rep["first_failing"]["stage"] == "refract_color" and rep["first_failing"]["troubleshooting"] is None
    assert set(rep["stages"]) == set(compare.BY_NAME) and not rep["missing"]
    # a port's output against a stage folder keeps the hints; --probe needs a kit
    port = tmp_path / "port"
    shutil.copytree(tmp_path / "murky", port / "stages")
    rep = json.loads(softpond("compare", "a", "port", "--no-flip", "--json").stdout)
    assert rep["first_failing"]["troubleshooting"]["look_first"]
    p = softpond("compare", "a", "murky", "--probe", "1,1")
    assert p.returncode == 2 and "--probe: REFERENCE a is a stage folder" in p.stderr
