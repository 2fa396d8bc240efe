"""`softpond compare` against hostile input (issue 12, finding 2).

The contract (docs/porting.md, "Exit codes"): 0 every deciding stage passes; 1 the port's output
fails, and any non-finite value in a compared stage is such a failure, in every profile and
every region of the stage; 2 an input could not be compared, with its path and the reason on one
line. Every test runs the real CLI (`cli.main`, and real subprocesses for the exit codes).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from softpond.tools import compare, export
from softpond.cli import main as cli_main
from softpond.image import write_npy

SIZE = (48, 36)


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    scene, t, label = export.resolve_case("default", time=0.5, size=SIZE)
    out = tmp_path_factory.mktemp("hostile") / "kit"
    export.write_kit(scene, t, out, label=label)
    return out


def _port(kit, dest, names=None):
    """A port output that is a faithful copy of the kit's stages (all of them by default)."""
    (dest / "stages").mkdir(parents=True, exist_ok=True)
    m = export.load_manifest(kit)
    for n in names or m["stages"]:
        shutil.copy(kit / m["stages"][n]["npy"], dest / "stages" / f"{n}.npy")
    return dest


def _cli(capsys, *args):
    capsys.readouterr()
    rc = cli_main(["compare", *map(str, args), "--no-flip"])
    out, err = capsys.readouterr()
    return rc, out, err


def _strict_json(text):
    """json.loads that refuses NaN / Infinity (not JSON, though Python writes them by default)."""
    def bad(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=bad)


def _one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("softpond: error: "), err
    assert "Traceback" not in err
    return lines[0]


# ---------------------------------------------------------------------------- non-finite output


@pytest.mark.parametrize("value", [np.nan, -np.inf, np.inf])
@pytest.mark.parametrize("profile", ["gpu-8bit", "exact"])
def test_a_non_finite_image_never_passes(tmp_path, capsys, value, profile):
    """The issue's first case: an all-NaN / -inf image against black passed under gpu-8bit (the
    quantization takes them to 0); +inf under exact crashed in PSNR."""
    black = tmp_path / "final.npy"
    write_npy(black, np.zeros((8, 10, 3), np.float32))
    test = tmp_path / "port_final.npy"
    write_npy(test, np.full((8, 10, 3), value, np.float32))
    rc, out, err = _cli(capsys, black, test, "--profile", profile)
    assert rc == 1, (out, err)
    assert "80 pixels non-finite" in out and "result: FAIL" in out


@pytest.mark.parametrize("profile", ["gpu-8bit", "exact"])
def test_non_finite_in_a_stage_that_does_not_decide_still_fails(kit, tmp_path, capsys, profile):
    """NaN in wave_normal (reported, not deciding under gpu-8bit) exited 2 with 'math domain
    error'; a non-finite value fails whichever kind the stage is. The JSON stays JSON."""
    test = _port(kit, tmp_path / "t")
    wn = np.load(test / "stages/wave_normal.npy")
    water = np.load(kit / "stages/water_mask.npy") > 0
    counted = water & ~compare.kit_masks(kit)["wave_normal"]
    wn[tuple(np.argwhere(counted)[0])][1] = np.nan  # one among the stage's counted pixels
    wn[tuple(np.argwhere(~water)[0])] = np.inf  # one outside it
    write_npy(test / "stages/wave_normal.npy", wn)
    rc, out, err = _cli(capsys, kit, test, "--profile", profile)
    assert rc == 1, (out, err)
    assert "wave_normal" in out and "2 pixels non-finite" in out
    rc, out, err = _cli(capsys, kit, test, "--profile", profile, "--json")
    assert rc == 1
    rep = _strict_json(out)
    r = rep["stages"]["wave_normal"]
    assert not rep["passed"] and not r["passed"] and r["gated"] and r["nonfinite_pixels"] == 2
    assert r["psnr"] == "-inf" and r["max_abs"] == "inf"


def test_non_finite_outside_the_counted_pixels_fails(kit, tmp_path, capsys):
    """`scene` counts the pixels outside the water and `final` skips the edge mask: NaN only in
    the uncounted pixels is still a broken output."""
    water = np.load(kit / "stages/water_mask.npy") > 0
    assert water.any() and (~water).any()
    test = _port(kit, tmp_path / "scene")
    sc = np.load(test / "stages/scene.npy")
    sc[water] = np.nan
    write_npy(test / "stages/scene.npy", sc)
    rep = compare.run(kit, test, flip=False)
    assert rep["stages"]["scene"]["domain_pixels"] == int((~water).sum())
    assert not rep["passed"] and rep["stages"]["scene"]["nonfinite_pixels"] == int(water.sum())
    rc, out, _ = _cli(capsys, kit, test)
    assert rc == 1 and f"{int(water.sum())} pixels non-finite" in out

    mask = compare.kit_masks(kit)["final"]
    assert mask.any()
    test = _port(kit, tmp_path / "final")
    fi = np.load(test / "stages/final.npy")
    fi[mask] = -np.inf
    write_npy(test / "stages/final.npy", fi)
    rep = compare.run(kit, test, flip=False)
    assert not rep["passed"] and rep["stages"]["final"]["nonfinite_pixels"] == int(mask.sum())


def test_float64_beyond_float32_is_non_finite(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    fi = np.load(test / "stages/final.npy").astype(np.float64)
    fi[0, :5] = 1e300  # finite as float64, inf as the float32 a GPU stage is
    write_npy(test / "stages/final.npy", fi)
    rc, out, _ = _cli(capsys, kit, test)
    assert rc == 1 and "5 pixels non-finite" in out


def test_a_faithful_port_passes_and_identical_psnr_is_inf(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    for profile in ("gpu-8bit", "exact"):
        rc, out, err = _cli(capsys, kit, test, "--profile", profile)
        assert rc == 0, (out, err)
        assert "result: PASS" in out and " inf " in out
    rc, out, _ = _cli(capsys, kit, test, "--json")
    rep = _strict_json(out)
    assert rc == 0 and rep["stages"]["final"]["psnr"] == "inf" and rep["stages"]["final"]["nonfinite_pixels"] == 0


def test_a_non_finite_reference_is_bad_input(tmp_path, capsys):
    ref = tmp_path / "ref.npy"
    write_npy(ref, np.full((4, 4, 3), np.nan, np.float32))
    test = tmp_path / "test.npy"
    write_npy(test, np.zeros((4, 4, 3), np.float32))
    rc, _, err = _cli(capsys, ref, test)
    assert rc == 2 and str(ref) in _one_error_line(err) and "non-finite" in err


# ---------------------------------------------------------------------------- unreadable input


def _npy_bytes(a):
    import io

    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


BAD_ARRAYS = {
    "empty": (np.zeros((0,), np.float32), "shape"),
    "0-D": (np.float32(0.5), "shape"),
    "1-D": (np.zeros(12, np.float32), "shape"),
    "0x0": (np.zeros((0, 0), np.float32), "shape"),
    "4-D": (np.zeros((1, 36, 48, 3), np.float32), "shape"),
    "no channels": (np.zeros((36, 48, 0), np.float32), "shape"),
    "5 channels": (np.zeros((36, 48, 5), np.float32), "shape"),
    "complex": (np.zeros((36, 48, 3), np.complex64), "dtype"),
    "bool": (np.zeros((36, 48, 3), bool), "dtype"),
    "structured": (np.zeros((36, 48), dtype=[("r", "f4"), ("g", "f4")]), "dtype"),
    "strings": (np.full((36, 48, 3), "x"), "dtype"),
    "int64 beyond 0..255": (np.full((36, 48, 3), 300, np.int64), "0..255"),
    "negative int": (np.full((36, 48, 3), -1, np.int16), "0..255"),
    "pickled objects": (np.full((36, 48, 3), None, dtype=object), "pickle"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARRAYS))
def test_an_array_that_is_not_an_image_is_exit_2_with_its_path(kit, tmp_path, capsys, case):
    arr, word = BAD_ARRAYS[case]
    test = _port(kit, tmp_path / "t")
    bad = test / "stages/final.npy"
    bad.write_bytes(_npy_bytes(arr))
    rc, out, err = _cli(capsys, kit, test)
    line = _one_error_line(err)
    assert rc == 2 and str(bad) in line and word in line, line
    assert out == ""  # nothing compared, no report: the error comes before any work


def test_int_arrays_within_0_255_are_8_bit_values(kit, tmp_path, capsys):
    from softpond.image import to_unorm8

    test = _port(kit, tmp_path / "t")
    write_npy(test / "stages/final.npy", to_unorm8(np.load(kit / "stages/final.npy")).astype(np.int64))
    rc, out, err = _cli(capsys, kit, test, "--profile", "exact")
    assert rc == 0, (out, err)


def test_truncated_npy_on_either_side_names_the_file(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    raw = (test / "stages/final.npy").read_bytes()
    (test / "stages/final.npy").write_bytes(raw[:-7])
    rc, _, err = _cli(capsys, kit, test)
    assert rc == 2 and str(test / "stages/final.npy") in _one_error_line(err) and "truncated" in err
    # the same in the reference kit
    kit2 = tmp_path / "kit2"
    shutil.copytree(kit, kit2)
    ref_file = kit2 / export.load_manifest(kit2)["stages"]["scene"]["npy"]
    ref_file.write_bytes(ref_file.read_bytes()[:100])
    rc, _, err = _cli(capsys, kit2, _port(kit, tmp_path / "t2"))
    assert rc == 2 and str(ref_file) in _one_error_line(err)
    # a truncated triangle-id buffer (read for the edge mask) and an empty file
    kit3 = tmp_path / "kit3"
    shutil.copytree(kit, kit3)
    tri = kit3 / export.load_manifest(kit3)["passes"][-1]["tri_id"]
    tri.write_bytes(b"")
    rc, _, err = _cli(capsys, kit3, _port(kit, tmp_path / "t3"))
    assert rc == 2 and str(tri) in _one_error_line(err)


def test_a_header_promising_more_than_the_file_holds_is_not_allocated(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    bomb = test / "stages/final.npy"
    with open(bomb, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": (100000, 100000, 3)})
        f.write(b"\0" * 64)
    rc, _, err = _cli(capsys, kit, test)
    assert rc == 2 and str(bomb) in _one_error_line(err) and "truncated" in err


def test_a_png_that_is_not_a_png_and_a_directory_for_a_file(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t", ["final", "scene", "refraction_map", "reflection_map"])
    (test / "stages/final.npy").unlink()
    (test / "stages/final.png").write_bytes(b"\x89PNG\r\n\x1a\n but then nothing of a PNG")
    rc, _, err = _cli(capsys, kit, test)
    assert rc == 2 and str(test / "stages/final.png") in _one_error_line(err)
    (test / "stages/final.png").unlink()
    (test / "stages/final.npy").mkdir()
    rc, _, err = _cli(capsys, kit, test)
    assert rc == 2 and str(test / "stages/final.npy") in _one_error_line(err) and "directory" in err
    # images: a directory where the image should be, a .npy named .png
    rc, _, err = _cli(capsys, kit / "stages/final.png", tmp_path)
    assert rc == 2
    fake = tmp_path / "fake.png"
    shutil.copy(kit / "stages/final.npy", fake)
    rc, _, err = _cli(capsys, kit / "stages/final.png", fake)
    assert rc == 2 and str(fake) in _one_error_line(err)


def test_shape_mismatch_is_exit_2_with_both_shapes(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    fi = np.load(test / "stages/final.npy")
    write_npy(test / "stages/final.npy", fi[:-1])
    rc, out, err = _cli(capsys, kit, test)
    line = _one_error_line(err)
    assert rc == 2 and str(test / "stages/final.npy") in line
    assert "[35, 48, 3]" in line and "[36, 48, 3]" in line
    write_npy(test / "stages/final.npy", fi[..., :2])
    rc, _, err = _cli(capsys, kit, test)
    assert rc == 2 and "[36, 48, 2]" in err
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    write_npy(a, fi)
    write_npy(b, fi.transpose(1, 0, 2))
    rc, _, err = _cli(capsys, a, b)
    assert rc == 2 and str(b) in _one_error_line(err) and "[48, 36, 3]" in err


# ---------------------------------------------------------------------------- what is compared


def test_a_missing_deciding_stage_fails(kit, tmp_path, capsys):
    """Only the intermediate stages and final: scene and the maps decide under gpu-8bit and are
    missing, so the port's output is incomplete (exit 1). Naming the stages is how a port in
    progress compares fewer."""
    names = ["final", "wave_normal", "fresnel"]
    test = _port(kit, tmp_path / "t", names)
    rc, out, _ = _cli(capsys, kit, test)
    assert rc == 1 and "scene" in out and "not in TEST" in out and "result: FAIL" in out
    rep = compare.run(kit, test, flip=False)
    assert not rep["stages"]["scene"]["passed"] and rep["stages"]["scene"]["gated"]
    assert "specular" in rep["missing"] and "specular" not in rep["stages"]  # reported, not deciding
    rc, out, _ = _cli(capsys, kit, test, "--stages", ",".join(names))
    assert rc == 0, out
    # under exact every stage decides: a missing intermediate fails too
    rc, _, _ = _cli(capsys, kit, _port(kit, tmp_path / "nearly", [n for n in export.load_manifest(kit)["stages"]
                                                               if n != "specular"]), "--profile", "exact")
    assert rc == 1


def test_a_png_preview_cannot_decide_an_intermediate_stage(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    (test / "stages/wave_normal.npy").unlink()
    shutil.copy(kit / "stages/wave_normal.png", test / "stages/wave_normal.png")
    assert _cli(capsys, kit, test)[0] == 0  # gpu-8bit: wave_normal is reported, not deciding
    rc, out, _ = _cli(capsys, kit, test, "--profile", "exact")
    assert rc == 1 and "wave_normal" in out and "write .npy" in out


def test_the_reference_is_not_its_own_test(kit, tmp_path, capsys):
    for test in (kit, kit / "stages", kit / "." / "stages" / ".."):
        rc, out, err = _cli(capsys, kit, test)
        assert rc == 2 and "REFERENCE" in _one_error_line(err), (test, out)
    link = tmp_path / "link"
    link.symlink_to(kit)
    assert _cli(capsys, kit, link)[0] == 2
    assert _cli(capsys, kit / "stages/final.png", kit / "stages/final.png")[0] == 2


def test_bad_options_are_exit_2_before_any_work(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    for args in (["--stages", ","], ["--stages", ""], ["--stages", "wave_normal"], ["--tolerance", "-1"],
                 ["--tolerance", "256"], ["--heatmap", str(kit / "manifest.json")],
                 ["--heatmap", str(kit / "manifest.json" / "diff")]):
        rc, out, err = _cli(capsys, kit, test, *args)
        assert rc == 2 and out == "", (args, out)
        _one_error_line(err)
    assert not (kit / "manifest.json_diff").exists()
    rc, _, err = _cli(capsys, kit / "stages/final.npy", test / "stages/final.npy", "--heatmap", str(tmp_path))
    assert rc == 2 and "--heatmap" in err


def test_a_malformed_manifest_is_exit_2(kit, tmp_path, capsys):
    test = _port(kit, tmp_path / "t")
    for name, edit in (("list", lambda m: []), ("no npy", lambda m: {**m, "stages": {**m["stages"], "final": {}}}),
                       ("bad tri ids", None)):
        k = tmp_path / f"kit_{name.replace(' ', '_')}"
        shutil.copytree(kit, k)
        m = export.load_manifest(k)
        if edit is None:
            tri = k / m["passes"][-1]["tri_id"]
            write_npy(tri, np.load(tri) + 10**6)
        else:
            (k / "manifest.json").write_text(json.dumps(edit(m)))
        rc, _, err = _cli(capsys, k, test)
        assert rc == 2, (name, err)
        _one_error_line(err)


# ---------------------------------------------------------------------------- real processes


def test_exit_codes_of_the_real_command_from_another_directory(kit, tmp_path):
    """`softpond compare KIT PORT_OUT` as the kit's README says, with relative paths from the
    folder that holds both, in a real process: 0, 1 for a NaN, 2 for a truncated file."""
    work = tmp_path / "work"
    shutil.copytree(kit, work / "default")
    port = _port(kit, work / "port_out")

    def run():
        return subprocess.run([sys.executable, "-m", "softpond.cli", "compare", "default", "port_out", "--no-flip"],
                              cwd=work, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "error"})

    p = run()
    assert p.returncode == 0, p.stdout + p.stderr
    fi = np.load(port / "stages/final.npy")
    fi[0, 0, 0] = np.nan
    write_npy(port / "stages/final.npy", fi)
    p = run()
    assert p.returncode == 1 and "1 pixels non-finite" in p.stdout, p.stdout + p.stderr
    (port / "stages/final.npy").write_bytes((port / "stages/final.npy").read_bytes()[:-1])
    p = run()
    assert p.returncode == 2 and p.stdout == "" and "Traceback" not in p.stderr
    assert "port_out/stages/final.npy" in p.stderr and len(p.stderr.strip().splitlines()) == 1


# ---------------------------------------------------------------------------- issue 24: every pixel bounded


@pytest.mark.parametrize("value, passes", [(1e30, False), (-3.0, False), (1.0, True), (0.0, True)])
def test_masked_pixels_are_bounded_and_reported(kit, tmp_path, capsys, value, passes):
    """What the edge mask hides need not match, but a value no colour can have (1e30, -3) fails
    the stage; an in-range one (1.0, 0.0) passes, and the report shows how many the mask hid and
    the worst of them."""
    test = _port(kit, tmp_path / "t")
    mask = compare.kit_masks(kit)["final"]
    assert mask.any()
    fi = np.load(test / "stages/final.npy")
    fi[mask] = value
    write_npy(test / "stages/final.npy", fi)
    rc, out, err = _cli(capsys, kit, test)
    assert rc == (0 if passes else 1), out + err
    rep = _strict_json(_cli(capsys, kit, test, "--json")[1])
    r = rep["stages"]["final"]
    assert r["masked_pixels"] == int(mask.sum())  # final's domain is every pixel
    assert r["masked_max_abs"] > 0.0 and r["masked_beyond"] > 0
    line = [ln for ln in out.splitlines() if ln.startswith("masked (not judged) final")]
    assert line and f"{r['masked_max_abs'] * 255:.1f}/255" in line[0], out
    if not passes:
        assert r["outside_range_pixels"] == int(mask.sum()) and "outside the stage's values" in out


def test_a_value_outside_the_range_fails_a_stage_that_only_reports(kit, tmp_path, capsys):
    """fresnel is a [0, 1] stage that does not decide; 7.0 outside the water (not compared, not
    masked) still fails it, as a non-finite value does."""
    test = _port(kit, tmp_path / "t")
    fr = np.load(test / "stages/fresnel.npy")
    water = np.load(kit / export.load_manifest(kit)["stages"]["water_mask"]["npy"]) > 0
    assert (~water).any()
    fr[~water] = 7.0
    write_npy(test / "stages/fresnel.npy", fr)
    rc, out, _ = _cli(capsys, kit, test)
    assert rc == 1 and "fresnel" in out and "outside the stage's values" in out, out


@pytest.mark.parametrize("how", ["symlink", "hardlink"])
def test_a_test_file_that_resolves_to_any_kit_file_is_refused(kit, tmp_path, capsys, how):
    """stages/*.png linked to the kit's own PNG previews (not the .npy the stage is read from)."""
    m = export.load_manifest(kit)
    test = tmp_path / "t"
    (test / "stages").mkdir(parents=True)
    for n in m["stages"]:
        src = kit / m["stages"][n]["npy"].replace(".npy", ".png")
        assert src.is_file(), src
        dst = test / "stages" / f"{n}.png"
        dst.symlink_to(src) if how == "symlink" else os.link(src, dst)
    rc, out, err = _cli(capsys, kit, test)
    assert rc == 2, out + err
    assert "is a file of the REFERENCE kit" in _one_error_line(err)


# ---------------------------------------------------------------------------- issue 36


def _softpond(*args, cwd=None, env=None, limit_mb=None):
    """``softpond ARGS`` in a real process (under an address-space limit of ``limit_mb``)."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (limit_mb << 20, limit_mb << 20))

    return subprocess.run([sys.executable, "-m", "softpond", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env={**os.environ, **(env or {})}, preexec_fn=limit if limit_mb else None,
                          timeout=600)


def test_a_ports_own_water_mask_never_sets_where_its_stages_are_judged(kit, tmp_path):
    """The issue's most severe attack: `scene` = 0.5 everywhere with `water_mask` = 1 passed
    (`scene` had no pixels left to judge). The domains are the kit's: it fails, and the water
    stages of a port that says "no water" are judged at the kit's water pixels."""
    water = np.load(kit / "stages/water_mask.npy") > 0
    test = _port(kit, tmp_path / "everywhere")
    write_npy(test / "stages/scene.npy", np.full_like(np.load(kit / "stages/scene.npy"), 0.5))
    write_npy(test / "stages/water_mask.npy", np.ones(water.shape, np.float32))
    p = _softpond("compare", kit, test, "--no-flip", "--json")
    assert p.returncode == 1, p.stdout + p.stderr
    rep = _strict_json(p.stdout)
    assert not rep["passed"] and not rep["stages"]["scene"]["passed"]
    assert rep["stages"]["scene"]["domain_pixels"] == int((~water).sum()) > 0
    assert rep["stages"]["water_mask"]["domain_pixels"] == water.size  # judged (reported) everywhere
    test = _port(kit, tmp_path / "nowhere")
    write_npy(test / "stages/water_mask.npy", np.zeros(water.shape, np.float32))
    write_npy(test / "stages/fresnel.npy", np.zeros(water.shape, np.float32))
    rep = compare.run(kit, test, flip=False, gate_all=True)
    assert rep["stages"]["fresnel"]["domain_pixels"] == int(water.sum()) > 0 and not rep["stages"]["fresnel"]["passed"]


def test_a_test_npy_is_not_read_before_its_header_agrees_with_the_reference(kit, tmp_path):
    """A 4 KB sparse file whose header claims gigabytes took 7.9 GB (and, under a memory limit,
    a traceback with exit 1 and no JSON): its shape is refused from the header, exit 2, one line,
    and the JSON with --json, in a process that may not map more than 1.5 GB."""
    test = _port(kit, tmp_path / "t")
    bomb = test / "stages/final.npy"
    shape = (20000, 20000, 3)  # 4.8 GB of float32 that the file claims to hold, sparse
    with open(bomb, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": shape})
        f.truncate(f.tell() + int(np.prod(shape)) * 4)
    assert bomb.stat().st_size > 4 << 30 and bomb.stat().st_blocks * 512 < 1 << 20
    for extra in ([], ["--json"]):
        p = _softpond("compare", kit, test, "--no-flip", *extra, limit_mb=1500)
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-2000:]
        line = _one_error_line(p.stderr)
        assert str(bomb) in line and "[20000, 20000, 3] differs from the reference's [36, 48, 3]" in line
        if extra:
            rep = _strict_json(p.stdout)
            assert rep["exit_code"] == 2 and str(bomb) in rep["error"] and not rep["passed"]
        else:
            assert p.stdout == ""


def test_two_images_check_the_test_header_first_too(tmp_path):
    ref = tmp_path / "ref.npy"
    write_npy(ref, np.zeros((8, 10, 3), np.float32))
    bomb = tmp_path / "test.npy"
    with open(bomb, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (30000, 30000)})
        f.truncate(f.tell() + 30000 * 30000 * 8)
    p = _softpond("compare", ref, bomb, limit_mb=1500)
    assert p.returncode == 2 and "[30000, 30000] differs from the reference's [8, 10, 3]" in _one_error_line(p.stderr)


@pytest.mark.parametrize("args", [
    ["--profile", "lenient"], ["--tolerance", "x"], ["--bogus"], [], ["--json-please"], ["--stages"],
])
def test_every_usage_error_under_json_prints_the_json_object(kit, tmp_path, capsys, args):
    """docs/porting.md promises a JSON object with exit 2 under --json; argparse's usage errors
    printed nothing on stdout. `--js` is argparse's abbreviation of --json: JSON too. In this
    process, through ``cli.main`` (the command's own parser and its exit 2); the next test runs
    one in a real process."""
    positional = [] if args == [] else [kit, _port(kit, tmp_path / "t", ["final"])]

    def usage_error(*argv):
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            cli_main(["compare", *map(str, argv)])
        out, err = capsys.readouterr()
        return e.value.code, out, err

    for flag in ("--json", "--js"):
        code, out, err = usage_error(*positional, flag, *args)
        assert code == 2, (args, out, err)
        rep = _strict_json(out)
        assert rep["exit_code"] == 2 and rep["passed"] is False and rep["error"], rep
        assert rep["error"] in err and "usage: softpond" in err  # the same error, as argparse says it
    code, out, err = usage_error(*positional, *args)  # without --json: stdout stays empty
    assert code == 2 and out == ""


def test_a_usage_error_under_json_in_a_real_process(kit, tmp_path):
    """The process itself exits 2 with the JSON object on stdout (``python -m softpond``)."""
    p = _softpond("compare", kit, _port(kit, tmp_path / "t", ["final"]), "--json", "--bogus")
    assert p.returncode == 2, (p.stdout, p.stderr)
    rep = _strict_json(p.stdout)
    assert rep["exit_code"] == 2 and rep["passed"] is False and "--bogus" in rep["error"], rep
    assert rep["error"] in p.stderr and "usage: softpond" in p.stderr


def test_a_file_that_is_no_npy_is_named_as_such_not_as_pickled_objects(kit, tmp_path):
    test = _port(kit, tmp_path / "t")
    junk = test / "stages/final.npy"
    junk.write_bytes(b"GIF89a this is not an array at all")
    p = _softpond("compare", kit, test, "--no-flip")
    line = _one_error_line(p.stderr)
    assert p.returncode == 2 and str(junk) in line and "not a .npy file" in line and "pickle" not in line, line


def _dead_pid():
    """The PID of a process that has ended (and was reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_killed_runs_temporaries_go_at_the_next_write_into_their_folder(kit, tmp_path):
    """`compare --html r.html` killed while writing left `.r.html.PID-*.tmp` for ever; the next
    write into the folder (another report's) removes it, and a heat-map folder's debris goes
    with the next --heatmap into it. A live process's temporary stays."""
    test = _port(kit, tmp_path / "port")
    work = tmp_path / "reports"
    work.mkdir()
    p = _softpond("compare", kit, test, "--no-flip", "--html", work / "r.html", env={"SOFTPOND_FAULT_AT": "0"})
    assert p.returncode == -9, p.stderr  # SIGKILLed at its first write step: the report's temporary
    left = [e.name for e in work.iterdir()]
    assert len(left) == 1 and left[0].startswith(".r.html.") and left[0].endswith(".tmp"), left
    live = work / f".other.html.{os.getpid()}-abcd1234.tmp"  # this test's process: alive
    live.write_text("in progress")
    p = _softpond("compare", kit, test, "--no-flip", "--html", work / "second.html")
    assert p.returncode == 0, p.stderr
    assert sorted(e.name for e in work.iterdir()) == sorted(["second.html", live.name])
    heat = tmp_path / "heat"
    heat.mkdir()
    planted = heat / f".final_diff.png.{_dead_pid()}-x1y2z3w4.tmp"
    planted.write_bytes(b"half a png")
    p = _softpond("compare", kit, test, "--no-flip", "--heatmap", heat)
    assert p.returncode == 0 and not planted.exists() and (heat / "final_diff.png").is_file(), p.stderr
