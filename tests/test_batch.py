"""Sweeps, animations and where they run (issue 16, parts 2-4; docs/scale.md).

- every check before any render: a bad key or value in the last item of a sweep ends with one
  line and exit 2, nothing written; ``--frames`` and the executor flags likewise;
- a manifest's hash is the hash of the same item rendered alone by ``softpond render`` (its
  ``command`` column), and the same on a local pool, in this process and on a Dask
  ``LocalCluster`` (on the loopback interface);
- a sweep killed by SIGKILL (at each step of an item's writing, and at a random moment on a
  pool) and run again finishes with no complete item rendered twice and no invalid file or
  temporary left, and leaves no worker process behind;
- camera paths: the keyframes exactly, the interpolation, the checks; an animation of 3 frames
  on a LocalCluster with its animated PNG.
"""

from __future__ import annotations

import csv
import json
import os
import random
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import softpond
from softpond import resources
from softpond.cli import main as cli_main
from softpond.cliargs import parse_frames
from softpond.scene import SceneError, load_scene
from softpond.scene.camera_path import CameraPath, place_camera
from softpond.tools import batch

ENV = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1])}
for _k in ("SOFTPOND_FAULT_AT", "SOFTPOND_FAULT_TRACE", "SOFTPOND_NO_EXCHANGE"):
    ENV.pop(_k, None)

CAMERA_PATH = """
[camera_path]
times = [0, 1, 2]
eye = [[-46, 21, -52], [-30, 15, -60], [-10, 25, -55]]
target = [[8, 0, 10], [8, 0, 10], [0, 2, 12]]
"""

# 8 items at 48 x 40: a scene file with a camera path, a scene key, time (sizes: a second one)
SWEEP = """
scene = "scene.toml"
output = "ds"
[sweep]
mode = "product"
[sweep.params]
"water.refract_bias" = [-0.25, 0.5]
time = [0.0, 1.5]
size = ["48x40", [40, 48]]
"""


def write_sweep(folder: Path, text: str = SWEEP, scene: str = CAMERA_PATH) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.toml").write_text(scene)
    (folder / "sweep.toml").write_text(text)
    return folder / "sweep.toml"


def manifest(folder: Path) -> list[dict]:
    status, rows = batch.read_manifest(folder / "manifest.csv")
    assert status["items"] == len(rows), status
    return rows


def records(folder: Path) -> dict[str, bytes]:
    d = folder / "items"
    return {p.name: p.read_bytes() for p in sorted(d.glob("*.json"))} if d.is_dir() else {}


def debris(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob(".*") if p.name.endswith(".tmp"))


def one_line_error(capsys, argv, needle) -> str:
    code = cli_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("softpond: error: ") and needle in err[0], err[0]
    return err[0]


def softpond_proc(args, fault=None):
    env = dict(ENV)
    if fault is not None:
        env["SOFTPOND_FAULT_AT"] = str(fault)
    return subprocess.Popen([sys.executable, "-m", "softpond.cli", *map(str, args)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def assert_valid_dataset(ds: Path, n: int) -> list[dict]:
    """Every item complete and listed, every image's pixels the hash of its record, nothing else."""
    rows = manifest(ds)
    assert [int(r["index"]) for r in rows] == list(range(n))
    for r in rows:
        rec = json.loads((ds / "items" / f"{r['name']}.json").read_text())
        assert batch.png_sha256(ds / r["image"]) == r["sha256"] == rec["sha256"]
    assert sorted(p.name for p in (ds / "images").iterdir()) == [f"{r['name']}.png" for r in rows]
    assert debris(ds) == [] and debris(ds.parent) == []
    return rows


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep rendered in this process: the hashes every other run must give."""
    sweep = write_sweep(tmp_path_factory.mktemp("reference"))
    assert cli_main(["sweep", str(sweep), "--workers", "0", "-q"]) == 0
    rows = assert_valid_dataset(sweep.parent / "ds", 8)
    return sweep, {r["name"]: r["sha256"] for r in rows}


# -- checks before any work ---------------------------------------------------------------------

@pytest.mark.parametrize("body, needle", [
    ('"water.refract_biass" = [0.1]', "[sweep.params] water.refract_biass: unknown key"),
    ('"water" = [0.1]', "water: unknown key"),
    ('"water.material" = [0.1]', "a table; sweep its keys"),
    ('"water.murk" = [0.5, 0.25, 2]', "water.murk: value 2 (2): expected a number in [0, 1]"),
    ('time = [0, "soon"]', "time: value 1 ('soon'): expected a finite number"),
    ('size = ["64x64", "64"]', 'size: value 1 (\'64\'): expected "WxH"'),
    ('"water.murk" = []', "expected a non-empty list"),
    # valid alone, invalid together: the last item's camera has its target on its eye
    ('"camera.eye" = [[1, 9, 3], [8, 0, 10]]', "item 1 (camera.eye=[8, 0, 10]): --set: [camera] eye"),
    # the memory budget of the last item
    ('size = ["64x64", "5000x5000"]\n"render.supersample" = [1, 4]', "item 3 (size=5000x5000, render.supersample=4)"),
])
def test_a_bad_sweep_key_or_value_fails_before_anything_renders(tmp_path, capsys, body, needle):
    sweep = write_sweep(tmp_path, f'output = "ds"\n[sweep.params]\n{body}\n', scene="")
    t0 = time.perf_counter()
    one_line_error(capsys, ["sweep", str(sweep), "--workers", "0"], needle)
    assert time.perf_counter() - t0 < 5.0  # nothing rendered (a render of the first items would show)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize("text, needle", [
    ('output = "ds"\nmode = "product"\n[sweep.params]\ntime = [0]', "unknown top-level key 'mode'"),
    ('output = "ds"\n[sweep]\nmode = "zip"\n[sweep.params]\ntime = [0]', "[sweep] mode: expected one of"),
    ('output = "ds"\n[sweep]\nmode = "list"\n[sweep.params]\ntime = [0, 1]\nsize = ["8x8"]',
     'size: mode = "list" needs lists of one length'),
    ('output = "ds"\n[sweep.params]\ntime = [0]\n"water.murk" = [0, 0.5]\n"water.refract_power" = ' + str(list(range(1000)))
     + '\n"water.refract_bias" = ' + str(list(range(1000))), "the product has 2000000 items"),
    ('[sweep.params]\ntime = [0]', "no data set folder"),
    ('output = "ds"\nscene = "missing.toml"\n[sweep.params]\ntime = [0]', "scene file not found"),
    ('output = "ds"\n[sweep.params\ntime = [0]', "malformed TOML"),
], ids=["top", "mode", "lengths", "product", "output", "scene", "toml"])
def test_a_bad_sweep_file_fails_with_one_line(tmp_path, capsys, text, needle):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(text)
    one_line_error(capsys, ["sweep", str(sweep), "--workers", "0"], needle)
    assert not (tmp_path / "ds").exists()


def test_a_folder_that_is_no_data_set_is_refused(tmp_path, capsys):
    sweep = write_sweep(tmp_path, SWEEP.replace('output = "ds"', 'output = "photos"'))
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "cat.jpg").write_bytes(b"mine")
    one_line_error(capsys, ["sweep", str(sweep), "--workers", "0"], "not a softpond data set folder")
    one_line_error(capsys, ["render", "--frames", "0:1:0.5", "-o", str(tmp_path / "photos")], "-o")
    assert os.listdir(tmp_path / "photos") == ["cat.jpg"]


@pytest.mark.parametrize("text", ["0:1", "0:1:0", "0:1:-1", "1:0:1", "a:b:c", "0:inf:1", "0:nan:1", "0:1e9:1",
                                  "1e20:1.00000000001e20:1"])
def test_frames_parsing_errors(text):
    import argparse

    with pytest.raises(argparse.ArgumentTypeError) as e:
        parse_frames(text)
    assert str(e.value).startswith("--frames: ") and text in str(e.value)


def test_frames_are_start_plus_i_step_below_stop():
    assert parse_frames("0:2:0.5") == (0.0, 0.5, 1.0, 1.5)
    assert parse_frames("1:1.25:1") == (1.0,)
    times = parse_frames("0:1:0.1")
    assert len(times) == 10 and times[3] == 0 + 3 * 0.1  # START + i * STEP, not a running sum


@pytest.mark.parametrize("argv, needle", [
    (["render", "--frames", "0:1:0.5", "--time", "1"], "--time: not with --frames"),
    (["render", "--frames", "0:1:0.5", "--stages", "st"], "--stages: not with --frames"),
    (["render", "--frames", "0:1:0.5", "-o", "x.png"], "-o names a folder"),
    (["render", "--frames", "0:1:0.5", "--animation", "{t}/a.gif"], "--animation"),
    (["render", "--workers", "2"], "--workers: only with --frames"),
    (["render", "--frames", "0:1:0.5", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
     "--workers: not with --scheduler"),
    (["render", "--frames", "0:1:0.5", "--scheduler", "127.0.0.1:8786"], "--scheduler: expected an address"),
    (["render", "--frames", "0:1:0.5", "--set", "water.murk=3"], "--set: [water] murk"),
])
def test_bad_frames_arguments_fail_before_any_work(tmp_path, capsys, argv, needle):
    argv = [a.format(t=tmp_path) for a in argv]
    if "-o" not in argv:
        argv += ["-o", str(tmp_path / "frames")]
    one_line_error(capsys, argv, needle)
    assert os.listdir(tmp_path) == []


def test_a_camera_path_error_names_the_frame(tmp_path, capsys):
    scene = tmp_path / "scene.toml"  # at t = 1 the eye is on the target
    scene.write_text("[camera_path]\ntimes = [0, 1]\neye = [[-46, 21, -52], [8, 0, 10]]\n")
    one_line_error(capsys, ["render", str(scene), "--frames", "0:2:0.5", "-o", str(tmp_path / "f")],
                   "frame 2 at t=1.0: camera_path at t=1.0: ")
    assert not (tmp_path / "f").exists()


def test_the_examples_check_and_list_mode_zips_the_lists(tmp_path, capsys):
    root = resources.examples_dir()
    assert cli_main(["sweep", str(root / "sweep" / "sweep.toml"), "-o", str(tmp_path / "ex"), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"64 items into {tmp_path / 'ex'}" and len(out) == 65
    assert not (tmp_path / "ex").exists()
    assert len(load_scene(root / "animation" / "flyover.toml").camera_path.times) == 5
    sweep = write_sweep(tmp_path, 'output = "ds"\n[sweep]\nmode = "list"\n[sweep.params]\ntime = [0, 1, 2]\n'
                                  '"water.murk" = [0.1, 0.2, 0.3]\n', scene="")
    assert cli_main(["sweep", str(sweep), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()[1:]
    assert [shlex.split(line)[1:] for line in lines] == [
        ["softpond", "render", "--set", f"water.murk={m}", "--time", f"{t:.1f}", "-o", f"{tmp_path}/ds/images/0000{i}.png"]
        for i, (t, m) in enumerate([(0, 0.1), (1, 0.2), (2, 0.3)])]


# -- camera paths -------------------------------------------------------------------------------

def test_a_camera_path_passes_through_its_keyframes_and_holds_at_the_ends(tmp_path):
    (tmp_path / "s.toml").write_text(CAMERA_PATH)
    scene = load_scene(tmp_path / "s.toml")
    path = scene.camera_path
    for t, eye, target in zip(path.times, path.eye, path.target):
        cam = place_camera(scene, t).camera
        assert cam.eye == eye and cam.target == target  # exactly, Catmull-Rom included
    assert place_camera(scene, -5.0).camera.eye == path.eye[0]
    assert place_camera(scene, 9.0).camera.eye == path.eye[-1]
    mid = place_camera(scene, 0.5).camera.eye
    assert mid != place_camera(scene, 0.0).camera.eye and all(np.isfinite(mid))
    linear = CameraPath((0.0, 2.0), eye=((0.0, 1.0, 2.0), (4.0, 5.0, 10.0)), interpolation="linear")
    assert linear.at(0.5) == ((1.0, 2.0, 4.0), None)
    # Catmull-Rom through three points on a line at even times is the line itself
    line = CameraPath((0.0, 1.0, 2.0), eye=((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (2.0, 2.0, 2.0)))
    assert line.at(0.25)[0] == pytest.approx((0.25, 0.25, 0.25), abs=1e-15)
    # render(scene, t) draws the camera of the path at t: the same bits as the camera set by hand
    at = place_camera(scene, 1.0).camera
    plain = load_scene(None, [f"camera.eye={list(at.eye)}", f"camera.target={list(at.target)}"])
    a = softpond.render(scene, time=1.0, stages=None, size=(32, 24)).final
    b = softpond.render(plain, time=1.0, stages=None, size=(32, 24)).final
    assert np.array_equal(a, b)


@pytest.mark.parametrize("table, needle", [
    ("times = [0, 1]\neye = [[0, 1, 2]]", "[camera_path] eye: expected 2 positions (one per time), got 1"),
    ("times = [1, 0]\neye = [[0, 1, 2], [1, 2, 3]]", "[camera_path] times: expected an increasing list"),
    ("times = [0, 1]", "[camera_path] times: expected eye or target beside it"),
    ("eye = [[0, 1, 2]]", "[camera_path] eye: only valid together with times"),
    ("times = [0]\neye = [[0, 1]]", "[camera_path] eye: expected a list of positions"),
    ("times = [0]\neye = [[0, 1, 2]]\ninterpolation = 'cubic'", "[camera_path] interpolation: expected one of"),
])
def test_bad_camera_paths_are_refused_naming_the_key(tmp_path, table, needle):
    p = tmp_path / "s.toml"
    p.write_text(f"[camera_path]\n{table}\n")
    with pytest.raises(SceneError) as e:
        load_scene(p)
    assert str(e.value).startswith(str(p)) and needle in str(e.value), str(e.value)


# -- hashes: softpond render, local pool, LocalCluster -------------------------------------------

def test_every_manifest_hash_is_softpond_render_of_the_item(reference, tmp_path):
    sweep, hashes = reference
    rows = manifest(sweep.parent / "ds")
    for r in rows:  # both sizes, both times, both biases, the camera path
        argv = shlex.split(r["command"])
        assert argv[:2] == ["softpond", "render"]
        out = tmp_path / f"{r['name']}.png"
        argv[argv.index("-o") + 1] = str(out)
        assert cli_main(argv[1:] + ["-q"]) == 0
        assert batch.png_sha256(out) == r["sha256"] == hashes[r["name"]]
    assert len(set(hashes.values())) == len(hashes)  # every parameter changes the picture


def test_a_rerun_renders_only_what_changed_or_broke(reference, tmp_path, capsys):
    sweep, hashes = reference
    ds = tmp_path / "ds"
    sweep2 = write_sweep(tmp_path, sweep.read_text())
    assert cli_main(["sweep", str(sweep2), "--workers", "0", "-q"]) == 0
    before = records(ds)
    (ds / "images" / "00002.png").write_bytes((ds / "images" / "00002.png").read_bytes()[:-20])  # truncated
    (ds / "images" / "00005.png").write_bytes((ds / "images" / "00000.png").read_bytes())  # another item's
    assert cli_main(["sweep", str(sweep2), "--workers", "0"]) == 0
    assert "8 items, 6 already complete" in capsys.readouterr().err
    after = records(ds)
    assert {k for k in after if after[k] != before[k]} == {"00002.json", "00005.json"}
    assert {r["name"]: r["sha256"] for r in assert_valid_dataset(ds, 8)} == hashes
    # the scene file changed: every item is another one
    (tmp_path / "scene.toml").write_text(CAMERA_PATH.replace("-10, 25, -55", "-12, 25, -55"))
    assert cli_main(["sweep", str(sweep2), "--workers", "0", "-q", "--dry-run"]) == 0
    assert cli_main(["sweep", str(sweep2), "--workers", "0"]) == 0
    assert "8 items, 0 already complete" in capsys.readouterr().err


def test_stages_of_each_item(tmp_path):
    sweep = write_sweep(tmp_path, 'output = "ds"\nstages = true\n[sweep.params]\n"water.murk" = [0.5]\nsize = ["24x16"]\n',
                        scene="")
    assert cli_main(["sweep", str(sweep), "--workers", "0", "-q"]) == 0
    rec = json.loads((tmp_path / "ds" / "items" / "00000.json").read_text())
    st = tmp_path / "ds" / "stages" / "00000"
    assert (st / "contact_sheet.png").is_file() and (st / "final.npy").is_file()
    from softpond.tools.golden import stage_hash

    assert stage_hash(np.load(st / "final.npy")) == rec["stage_sha256"]["final"]


def test_a_second_run_on_the_same_folder_and_workers_with_other_code_are_refused(tmp_path, capsys, monkeypatch):
    import fcntl

    sweep = write_sweep(tmp_path, 'output = "ds"\n[sweep.params]\n"water.murk" = [0.5]\nsize = ["16x16"]\n', scene="")
    (tmp_path / "ds").mkdir()
    with open(tmp_path / "ds" / batch.LOCK, "w") as held:  # as a run writing the folder holds it
        fcntl.flock(held, fcntl.LOCK_EX)
        one_line_error(capsys, ["sweep", str(sweep), "--workers", "0"], "another softpond run is writing")
    assert records(tmp_path / "ds") == {}
    # this process "runs other code" than the worker process it starts: refused, nothing kept
    monkeypatch.setattr(batch, "_FINGERPRINT", "0" * 64)
    assert cli_main(["sweep", str(sweep), "--workers", "1", "-q"]) == 1
    assert "runs other softpond code than this process" in capsys.readouterr().err
    assert records(tmp_path / "ds") == {} and debris(tmp_path) == []


def _kill_at(args, step: int) -> None:
    p = softpond_proc(args, fault=step)
    p.communicate(timeout=300)
    assert p.returncode == -signal.SIGKILL, p.returncode


@pytest.mark.parametrize("what", ["write image", "rename image", "write record", "rename record"])
def test_a_sweep_killed_at_each_step_of_an_item_finishes_on_rerun(reference, tmp_path, capsys, what):
    # in this process the steps are deterministic: dataset.json (write, rename), then per item
    # its image (write, rename) and its record (write, rename); kill during item 2
    sweep, hashes = reference
    sweep2 = write_sweep(tmp_path, sweep.read_text())
    step = 2 + 4 * 2 + ["write image", "rename image", "write record", "rename record"].index(what)
    _kill_at(["sweep", sweep2, "--workers", "0", "-q"], step)
    ds = tmp_path / "ds"
    done = records(ds)
    assert sorted(done) == ["00000.json", "00001.json"]  # killed before the record's rename: not complete
    assert len(debris(ds)) == 1  # the temporary of the write or rename it was killed in
    assert cli_main(["sweep", str(sweep2), "--workers", "0"]) == 0
    assert f"8 items, {len(done)} already complete" in capsys.readouterr().err
    after = records(ds)
    assert all(after[k] == v for k, v in done.items())  # not rendered again
    assert {r["name"]: r["sha256"] for r in assert_valid_dataset(ds, 8)} == hashes


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_a_sweep_on_a_local_pool_killed_at_a_random_moment_finishes_on_rerun(reference, tmp_path, capsys):
    sweep, hashes = reference
    sweep2 = write_sweep(tmp_path, sweep.read_text())
    ds = tmp_path / "ds"
    p = softpond_proc(["sweep", sweep2, "--workers", "2", "-q"])
    t0 = time.monotonic()
    while len(records(ds)) < 2 and p.poll() is None and time.monotonic() - t0 < 240:
        time.sleep(0.02)
    time.sleep(random.uniform(0.0, 0.15))
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=60)
    done = {k: v for k, v in records(ds).items()}
    workers = {int(json.loads(v)["worker"].rsplit(":", 1)[1]) for v in done.values()}
    t0 = time.monotonic()  # the workers see their parent gone and exit
    while any(_alive(pid) for pid in workers) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers)
    assert cli_main(["sweep", str(sweep2), "--workers", "0"]) == 0
    err = capsys.readouterr().err
    complete_before = int(err.split("items, ")[1].split(" already")[0])
    assert complete_before >= 2
    after = records(ds)
    assert sum(after[k] == v for k, v in done.items()) >= complete_before  # none of those rendered again
    assert {r["name"]: r["sha256"] for r in assert_valid_dataset(ds, 8)} == hashes
    assert len({json.loads(v)["run"] for v in after.values()}) <= 2


@pytest.fixture(scope="module")
def cluster():
    if os.environ.get("CI"):  # CI installs the test extra, which has it: a missing one fails there
        import distributed
    else:
        distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, env={"NUMBA_NUM_THREADS": "1"}) as c:
        yield c.scheduler_address


def test_a_sweep_on_a_local_cluster_has_the_same_hashes(reference, cluster, tmp_path):
    sweep, hashes = reference
    sweep2 = write_sweep(tmp_path, sweep.read_text())
    assert cli_main(["sweep", str(sweep2), "--scheduler", cluster, "-q"]) == 0
    rows = assert_valid_dataset(tmp_path / "ds", 8)
    assert {r["name"]: r["sha256"] for r in rows} == hashes
    assert len({r["worker"] for r in rows}) == 2  # both workers rendered


def test_an_animation_on_a_local_cluster_and_a_local_pool(cluster, tmp_path, capsys):
    from PIL import Image

    from softpond.tools.golden import pixel_hash

    scene = tmp_path / "scene.toml"
    scene.write_text(CAMERA_PATH)
    args = ["render", str(scene), "--frames", "0:1.5:0.5", "--size", "40x32", "-q"]
    assert cli_main(args + ["-o", str(tmp_path / "a"), "--scheduler", cluster,
                            "--animation", str(tmp_path / "a" / "anim.png")]) == 0
    p = softpond_proc(args + ["-o", tmp_path / "b", "--workers", "2"])
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    a, b = assert_valid_dataset(tmp_path / "a", 3), assert_valid_dataset(tmp_path / "b", 3)
    assert [r["sha256"] for r in a] == [r["sha256"] for r in b] and len({r["sha256"] for r in a}) == 3
    assert [float(r["time"]) for r in a] == [0.0, 0.5, 1.0]
    before = records(tmp_path / "b")  # the same frames again: all complete, none rendered
    assert cli_main(args[:-1] + ["-o", str(tmp_path / "b"), "--workers", "0"]) == 0
    assert "3 items, 3 already complete" in capsys.readouterr().err and records(tmp_path / "b") == before
    with Image.open(tmp_path / "a" / "anim.png") as im:
        assert im.n_frames == 3 and im.info["duration"] == 500
        for k, r in enumerate(a):
            im.seek(k)
            assert pixel_hash(np.asarray(im.convert("RGB"))) == r["sha256"]


def test_the_port_kit_and_the_ray_tracer_see_from_the_camera_path():
    """A scene file's camera path places the camera for everything that renders the scene at a
    time, not only render(): the port kit's case and the physical reference's rays."""
    from softpond.physical import render_physical
    from softpond.scene import load_scene
    from softpond.scene.camera_path import place_camera
    from softpond.tools.export import resolve_case

    flyover = resources.example_path("animation")
    scene, t, _ = resolve_case(str(flyover), time=3.0)
    loaded = load_scene(flyover)
    assert scene.camera.eye == place_camera(loaded, 3.0).camera.eye != loaded.camera.eye
    small = dict(size=(32, 24))
    moved = render_physical(place_camera(loaded, 3.0), time=3.0, **small)
    assert render_physical(loaded, time=3.0, **small).final.tobytes() == moved.final.tobytes()


# -- the files a scene reads: a resume renders again what they no longer match (issue 36) ---------

def _edit_mesh_file(folder: Path, which: str) -> Path:
    """Change one file the example mesh scene in ``folder`` reads, so that its pixels change:
    the OBJ (the lighthouse 1.5 x as tall), its MTL (another Kd), the MTL's texture PNG (another
    image of the same size) or the .glb (another baseColorFactor, the JSON chunk's length kept)."""
    from PIL import Image

    if which == "obj":
        p = folder / "lighthouse.obj"
        lines = []
        for ln in p.read_text().splitlines():
            if ln.startswith("v "):
                x, y, z = ln.split()[1:4]
                ln = f"v {x} {float(y) * 1.5!r} {z}"
            lines.append(ln)
        p.write_text("\n".join(lines) + "\n")
    elif which == "mtl":
        p = folder / "lighthouse.mtl"
        p.write_text(p.read_text().replace("Kd 1.0 1.0 1.0", "Kd 0.1 0.9 0.1"))
    elif which == "png":
        p = folder / "stripes.png"
        with Image.open(p) as im:
            size = im.size
        Image.new("RGB", size, (250, 10, 10)).save(p)
    else:
        p = folder / "cove.glb"
        data = p.read_bytes()
        old, new = b'"baseColorFactor":[1.0,1.0,1.0,1.0]', b'"baseColorFactor":[0.2,1.0,0.3,1.0]'
        assert data.count(old) >= 1
        p.write_bytes(data.replace(old, new, 1))
    return p


@pytest.mark.parametrize("which", ["obj", "mtl", "png", "glb"])
def test_a_rerun_renders_again_the_items_whose_mesh_files_changed(tmp_path, capsys, which):
    """An item's key covers the bytes of every file its scene reads (the mesh file, its MTL, the
    MTL's texture, a .glb): after an edit in place, a rerun renders the items again, says which
    file changed, and each new image is what its recorded command renders today."""
    import shutil

    example = "gltf_scene" if which == "glb" else "obj_scene"
    folder = tmp_path / "s"
    shutil.copytree(resources.examples_dir() / example, folder)
    sweep = folder / "sweep.toml"
    sweep.write_text('scene = "scene.toml"\noutput = "ds"\n[sweep.params]\ntime = [0.0, 1.0]\nsize = ["32x24"]\n')
    ds = folder / "ds"
    assert cli_main(["sweep", str(sweep), "--workers", "0", "-q"]) == 0
    before = {r["name"]: r["sha256"] for r in assert_valid_dataset(ds, 2)}
    edited = _edit_mesh_file(folder, which)
    capsys.readouterr()
    assert cli_main(["sweep", str(sweep), "--workers", "0"]) == 0
    err = capsys.readouterr().err
    assert "2 items, 0 already complete" in err, err
    assert "render again" in err and edited.name in err, err  # the file is named
    rows = assert_valid_dataset(ds, 2)
    for r in rows:  # the new pixels are what the item's command renders from today's files
        argv = shlex.split(r["command"])
        out = tmp_path / f"{r['name']}.png"
        argv[argv.index("-o") + 1] = str(out)
        assert cli_main(argv[1:] + ["-q"]) == 0
        assert batch.png_sha256(out) == r["sha256"] != before[r["name"]]
        rec = json.loads((ds / "items" / f"{r['name']}.json").read_text())
        assert str(edited.resolve()) in rec["inputs"]  # the record lists what the item read
    capsys.readouterr()
    assert cli_main(["sweep", str(sweep), "--workers", "0"]) == 0  # and now it is complete again
    assert "2 items, 2 already complete" in capsys.readouterr().err


def test_an_animation_renders_again_the_frames_whose_texture_changed(tmp_path, capsys):
    import shutil

    folder = tmp_path / "s"
    shutil.copytree(resources.examples_dir() / "obj_scene", folder)
    args = ["render", str(folder / "scene.toml"), "--frames", "0:1:0.5", "--size", "32x24", "-o", str(tmp_path / "f"),
            "--workers", "0"]
    assert cli_main(args + ["-q"]) == 0
    before = [r["sha256"] for r in assert_valid_dataset(tmp_path / "f", 2)]
    _edit_mesh_file(folder, "png")
    capsys.readouterr()
    assert cli_main(args) == 0
    err = capsys.readouterr().err
    assert "2 items, 0 already complete" in err and "stripes.png" in err, err
    after = [r["sha256"] for r in assert_valid_dataset(tmp_path / "f", 2)]
    assert all(a != b for a, b in zip(after, before))


def test_a_file_that_changes_after_the_check_fails_the_item_naming_it(tmp_path, capsys):
    """The worker hashes what it reads too: a file edited between the client's check and the
    render (or a worker that sees another copy at the same path) fails the item, naming the
    file, instead of recording pixels its key does not describe."""
    import shutil

    from softpond.tools import sweep as sweep_mod

    folder = tmp_path / "s"
    shutil.copytree(resources.examples_dir() / "obj_scene", folder)
    (folder / "sweep.toml").write_text('scene = "scene.toml"\noutput = "ds"\n[sweep.params]\nsize = ["32x24"]\n')
    items, keys, output, info = sweep_mod.load_sweep(folder / "sweep.toml")
    edited = _edit_mesh_file(folder, "mtl")  # after the items were checked and keyed
    dataset = batch.Dataset.check(output, "output")
    with pytest.raises(batch.ItemFailed) as e:
        batch.run(items, dataset, batch.InProcess(), keys, info=info)
    assert str(edited.resolve()) in str(e.value) and "changed" in str(e.value)
    assert records(folder / "ds") == {}
