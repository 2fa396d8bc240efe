"""A frame in Python and notebooks (issue 29): ``Frame.save``, ``softpond.compare_frames``, the display.

- ``Frame.save`` writes what the command line writes (the PNG ``render -o`` writes, the ``.npy``
  and ``.exr`` of ``--stages``), refuses a bad stage, suffix or path before writing, atomically;
- ``compare_frames(a, b)`` gives the metrics of ``softpond compare`` itself, run as a process on
  the same frames written to disk (a kit by ``softpond export``, the test by ``render --stages``);
- ``_repr_png_`` is the final image, ``_repr_html_`` holds it and every stage's preview.
"""

from __future__ import annotations

import base64
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import softpond
from softpond.image import read_exr
from softpond.tools.compare import _json_safe, format_report

SIZE = (40, 32)
ENV = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1])}


def softpond_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "softpond.cli", *map(str, args)], env=ENV, cwd=cwd,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def frames():
    return softpond.render(size=SIZE, time=1.0), softpond.render(size=SIZE, time=1.0, murk=0.5)


def test_save_writes_what_the_command_line_writes(frames, tmp_path):
    a, _ = frames
    r = softpond_cli("render", "--size", f"{SIZE[0]}x{SIZE[1]}", "--time", "1", "-q", "-o", tmp_path / "cli.png",
                     "--stages", tmp_path / "st", "--format", "both")
    assert r.returncode == 0, r.stderr
    assert a.save("final", tmp_path / "final.png") == (tmp_path / "final.png").resolve()
    assert np.array_equal(np.asarray(Image.open(tmp_path / "final.png")), np.asarray(Image.open(tmp_path / "cli.png")))
    for stage in ("fresnel", "wave_normal", "depth"):
        a.save(stage, tmp_path / f"{stage}.npy")
        assert (tmp_path / f"{stage}.npy").read_bytes() == (tmp_path / "st" / f"{stage}.npy").read_bytes()
        assert np.array_equal(np.load(tmp_path / f"{stage}.npy"), a[stage])
        a.save(stage, tmp_path / f"{stage}.PNG")  # the suffix in any case
        assert np.array_equal(np.asarray(Image.open(tmp_path / f"{stage}.PNG")),
                              np.asarray(Image.open(tmp_path / "st" / f"{stage}.png")))
        a.save(stage, tmp_path / f"{stage}.exr")
        assert np.array_equal(read_exr(tmp_path / f"{stage}.exr"), read_exr(tmp_path / "st" / f"{stage}.exr"))
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("stage, name, needle", [
    ("bogus", "x.png", "stage 'bogus': not in this frame"),
    ("final", "x.jpg", "expected a name ending in .png, .npy, .exr"),
    ("final", "missing/x.png", "path"),
])
def test_save_refuses_bad_input_before_writing(frames, tmp_path, stage, name, needle):
    with pytest.raises(ValueError, match=re.escape(needle)):
        frames[0].save(stage, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_save_refuses_a_stage_the_frame_did_not_keep(tmp_path):
    f = softpond.render(size=(8, 8), stages=None)
    with pytest.raises(ValueError, match="it has final; render.stages='all'. keeps every one"):
        f.save("fresnel", tmp_path / "f.npy")
    f.save("final", tmp_path / "f.npy")
    assert np.array_equal(np.load(tmp_path / "f.npy"), f.final)


@pytest.mark.parametrize("profile", ["exact", "gpu-8bit"])
def test_compare_frames_gives_softpond_compares_metrics(frames, tmp_path, profile):
    a, b = frames
    w, h = SIZE
    r = softpond_cli("export", "default", tmp_path / "kit", "--time", "1", "--size", f"{w}x{h}", "-q")
    assert r.returncode == 0, r.stderr
    (tmp_path / "b").mkdir()
    r = softpond_cli("render", "--size", f"{w}x{h}", "--time", "1", "--set", "water.murk=0.5", "-q",
                     "-o", tmp_path / "b.png", "--stages", tmp_path / "b" / "stages")
    assert r.returncode == 0, r.stderr
    r = softpond_cli("compare", tmp_path / "kit", tmp_path / "b", "--profile", profile, "--no-edge-mask", "--json")
    assert r.returncode == 1, r.stderr  # murk changes the final image beyond every profile
    cli = json.loads(r.stdout)
    report = softpond.compare_frames(a, b, profile)
    mine = json.loads(json.dumps(_json_safe(report)))  # as --json prints it
    assert mine["passed"] is False and mine["profile"] == cli["profile"]
    common = [n for n in cli["stages"] if n in mine["stages"]]
    assert {"final", "refract_color", "fresnel", "scene", "water_mask"} <= set(common)
    for n in common:
        assert mine["stages"][n] == cli["stages"][n], n
    assert "final" in format_report(report) and "FAIL" in format_report(report)


def test_compare_frames_of_a_frame_with_itself_and_its_checks(frames):
    a, b = frames
    same = softpond.compare_frames(a, a, "exact")
    assert same["passed"] and all(s["max_abs"] == 0.0 and s["psnr"] == float("inf") for s in same["stages"].values())
    one = softpond.compare_frames(a, b, stages=["final"])
    assert list(one["stages"]) == ["final"] and not one["passed"]
    with pytest.raises(ValueError, match="^profile: expected one of"):  # the argument's own name
        softpond.compare_frames(a, b, "loose")
    with pytest.raises(ValueError, match="stage 'nope'"):
        softpond.compare_frames(a, b, stages=["nope"])
    with pytest.raises(TypeError, match="compare_frames: b: expected a frame"):
        softpond.compare_frames(a, a.final)
    with pytest.raises(ValueError, match="shape"):
        softpond.compare_frames(a, softpond.render(size=(16, 16)), stages=["final"])


def test_a_frame_shows_itself_in_a_notebook(frames):
    a, _ = frames
    png = a._repr_png_()
    import io

    assert np.array_equal(np.asarray(Image.open(io.BytesIO(png))), softpond.image.to_unorm8(a.final))
    page = a._repr_html_()
    uris = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(uris) == 1 + len(a.stages)  # the final image, then one per stage
    assert base64.b64decode(uris[0]) == png
    for name in a.stages:
        assert f"<figcaption" in page and f">{name}</figcaption>" in page
    fresnel = np.asarray(Image.open(io.BytesIO(base64.b64decode(uris[1 + list(a.stages).index("fresnel")]))))
    assert np.array_equal(fresnel, softpond.image.stage_preview("fresnel", a["fresnel"]))  # small: kept whole


@pytest.mark.parametrize("tolerance", [float("nan"), 1.5, -1, 256, "3", True, float("inf")])
def test_compare_frames_refuses_a_tolerance_that_is_no_whole_step(frames, tolerance):
    """NaN said "cannot convert float NaN to integer"; 1.5 became 1 without a word (issue 36)."""
    a, b = frames
    with pytest.raises(ValueError, match=r"^tolerance: expected a whole number of 1/255 steps in 0\.\.255"):
        softpond.compare_frames(a, b, tolerance=tolerance)


def test_compare_frames_takes_whole_tolerances_of_any_number_type(frames):
    a, b = frames
    want = softpond.compare_frames(a, b, tolerance=2)
    for k in (2.0, np.int64(2), np.float32(2.0)):
        got = softpond.compare_frames(a, b, tolerance=k)
        assert got["profile"]["tolerance"] == 2 and got["stages"] == want["stages"]


def test_compare_frames_judges_b_where_a_says_and_never_where_b_says(frames):
    """A wrong frame whose own water mask covers everything: its scene (0.5 everywhere) is judged
    off a's water and fails; b's mask used to take scene's whole domain away (issue 36, 1)."""
    a, _ = frames
    wrong = softpond.Frame(final=a.final, stages={**a.stages, "scene": np.full_like(a["scene"], 0.5),
                                                   "water_mask": np.ones_like(a["water_mask"])})
    rep = softpond.compare_frames(a, wrong)
    water = a["water_mask"] > 0
    assert water.any() and (~water).any()
    scene = rep["stages"]["scene"]
    assert scene["domain_pixels"] == int((~water).sum()) and not scene["passed"] and not rep["passed"]
    for name in ("fresnel", "wave_normal"):  # the water stages: a's water pixels, not b's "everywhere"
        assert rep["stages"][name]["domain_pixels"] == int(water.sum())


def test_a_frames_repr_is_one_short_line(frames):
    a, _ = frames
    text = repr(a)
    assert len(text) < 200 and "\n" not in text, text
    assert text.startswith(f"<softpond Frame {SIZE[0]}x{SIZE[1]}, {len(a.stages)} stages") and "final" in text
    assert "array(" not in text and "ms" in text


def test_a_frame_with_a_stage_of_any_channel_count_shows_in_a_notebook(frames):
    """A 7-channel stage made _repr_html_ raise PIL's TypeError (issue 36): its first three
    channels show; other shapes a frame may hold show too, and nothing raises."""
    import io

    a, _ = frames
    h, w = a.final.shape[:2]
    seven = np.random.default_rng(1).random((h, w, 7)).astype(np.float32)
    extra = softpond.Frame(final=a.final, stages={**a.stages, "seven": seven, "four": seven[..., :4],
                                                   "deep": seven[..., :6].reshape(h, w, 2, 3),
                                                   "flat": seven[0, :, 0]}, stats=a.stats)
    page = extra._repr_html_()
    uris = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(uris) == 1 + len(extra.stages)
    shown = np.asarray(Image.open(io.BytesIO(base64.b64decode(uris[1 + list(extra.stages).index("seven")]))))
    assert np.array_equal(shown, softpond.image.stage_preview("seven", seven[..., :3]))
