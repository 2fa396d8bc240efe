"""Float stages as OpenEXR: `softpond render --stages DIR --format exr|npy|both` (image.exr_bytes).

The EXR files must hold every float32 bit of the stage (NaN payloads, -0, denormals included),
read back by the OpenEXR package's own reader with the stage table's channel names."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from softpond.image import exr_bytes, exr_channel_names, read_exr
from softpond.stages import BY_NAME, STAGES

OpenEXR = pytest.importorskip("OpenEXR")
SIZE = "96x72"


def _softpond(*args, code=None):
    code = code or "import sys; from softpond.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exr")
    proc = _softpond("render", "-q", "--size", SIZE, "-o", str(tmp / "p.png"), "--stages", str(tmp / "st"),
                     "--format", "both")
    assert proc.returncode == 0, proc.stderr
    return tmp / "st"


def test_every_stage_round_trips_bit_for_bit_with_the_stage_tables_channels(both):
    for stage in STAGES:
        npy = np.load(both / f"{stage.name}.npy")
        with OpenEXR.File(str(both / f"{stage.name}.exr"), separate_channels=True) as f:  # a standard reader
            header = dict(f.header())
            chans = {k: np.array(v.pixels) for k, v in f.channels().items()}
        want = ("R", "G", "B") if stage.channels == ("r", "g", "b") else (stage.channels or ("Y",))
        assert set(chans) == set(want) and header["softpond_stage"] == stage.name, (stage.name, list(chans))
        planes = npy[..., None] if npy.ndim == 2 else npy
        for k, c in enumerate(want):
            assert chans[c].dtype == np.float32
            assert np.array_equal(chans[c].view(np.uint32), np.ascontiguousarray(planes[..., k]).view(np.uint32)), c
        back = read_exr(both / f"{stage.name}.exr")
        assert back.shape == npy.shape and np.array_equal(back.view(np.uint32), npy.view(np.uint32))


def test_special_values_keep_their_bits(tmp_path):
    bits = np.array([0x7FC12345, 0xFFA00001, 0x80000000, 0x00000001, 0x7F800000, 0xFF800000, 0x3F800000,
                     0x007FFFFF], np.uint32)
    a = np.tile(bits, 6).reshape(4, 4, 3).view(np.float32)
    for name, arr in (("final", a), ("depth", a[..., 0]), ("projected_uv", a[..., :2]), ("not_a_stage", a)):
        p = tmp_path / f"{name}.exr"
        p.write_bytes(exr_bytes(name, np.ascontiguousarray(arr)))
        back = read_exr(p)
        assert np.array_equal(back.view(np.uint32), np.ascontiguousarray(arr).view(np.uint32)), name
    assert exr_channel_names("not_a_stage", 2) == ("c0", "c1") and exr_channel_names("wave_normal", 3) == ("x", "y", "z")
    assert exr_channel_names("fresnel", 1) == ("Y",) and BY_NAME["fresnel"].channels == ()


def test_exr_only_writes_no_npy_and_the_folder_can_be_rendered_again(tmp_path):
    for fmt in ("exr", "exr", "npy"):  # the second run replaces a folder of .exr files as a stage folder
        proc = _softpond("render", "-q", "--size", "48x36", "-o", str(tmp_path / "p.png"), "--stages",
                         str(tmp_path / "st"), "--format", fmt)
        assert proc.returncode == 0, proc.stderr
        names = {p.suffix for p in (tmp_path / "st").iterdir()}
        assert names == {".png", f".{fmt}"}, names


def test_bad_format_arguments_are_refused_before_any_work(tmp_path):
    out = tmp_path / "p.png"
    proc = _softpond("render", "-o", str(out), "--format", "exr")
    assert proc.returncode == 2 and "--format exr: only with --stages" in proc.stderr and not out.exists()
    # openexr not installed: the import fails for real in this process (sys.modules entry None)
    code = ("import sys; sys.modules['OpenEXR'] = None; from softpond.cli import main; "
            "sys.exit(main(sys.argv[1:]))")
    proc = _softpond("render", "-o", str(out), "--stages", str(tmp_path / "st"), "--format", "both", code=code)
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1 and "softpond[exr]" in err[0], proc.stderr
    assert not out.exists() and not (tmp_path / "st").exists()


def test_a_file_that_is_not_exr_is_a_clear_error(tmp_path):
    p = tmp_path / "x.exr"
    p.write_bytes(b"not an exr")
    with pytest.raises(ValueError, match="x.exr: not a readable OpenEXR file"):
        read_exr(p)
    with pytest.raises(ValueError, match="float32"):
        exr_bytes("final", np.zeros((2, 2, 3), np.float64))
