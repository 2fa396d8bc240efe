"""The WebGL port (ports/webgl) and its harness (``softpond port webgl``, tools/webport.py,
pageserver.py, chromium.py) in Debian's headless Chromium: the port agrees with softpond on small
kits, refuses what it cannot map; the server serves nothing outside its roots; a page that throws,
hangs, sends nothing or is interrupted ends with a non-zero exit within the timeout and leaves no
process and no file behind; the three.js example in docs/ passes ``softpond compare``.

Every run is a real ``softpond port webgl`` process with its own TMPDIR, so that the processes it
started (the keeper, Chromium and its children, which all carry that folder in their command
line or environment) can be found and counted afterwards. Skipped only when Chromium is missing
(and the three.js test when three.js is); under CI=true both are failures instead.
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from softpond.tools import compare, export
from softpond.tools.chromium import find_browser
from softpond.tools.pageserver import PageServer

ROOT = Path(__file__).resolve().parents[1]
IN_CI = os.environ.get("CI", "").lower() == "true"
BROWSER = find_browser()
needs_browser = pytest.mark.skipif(BROWSER is None and not IN_CI, reason="no Chromium on PATH (apt-get install chromium)")
COLOUR = ["final", "reflection_map", "refraction_map", "scene"]


def test_ci_has_chromium():
    if not IN_CI:
        pytest.skip("not in CI (CI=true): the browser tests skip where chromium is missing")
    assert BROWSER is not None, "CI must install Debian's chromium (.ci/run)"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("webgl_port")


@pytest.fixture(scope="module")
def small_kit(work):
    """Small kits (the golden cases' scenes at 64 x 48), each exported once."""
    made = {}

    def get(case, size=(64, 48)):
        if (case, size) not in made:
            scene, t, label = export.resolve_case(case, size=size)
            made[case, size] = work / f"{case}_{size[0]}x{size[1]}"
            export.write_kit(scene, t, made[case, size], label=label)
        return made[case, size]

    return get


def ours(tag: Path) -> list[str]:
    """Every live process whose command line or environment names ``tag`` (zombies have neither)."""
    found, needle = [], str(tag).encode()
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes()
            env = Path(f"/proc/{d}/environ").read_bytes()
        except OSError:
            continue
        if needle in cmd or needle in env:
            line = cmd.replace(b"\0", b" ")[:160].decode(errors="replace")
            found.append(f"{d}: {line}")
    return found


SHORT_TMP = {}  # tag -> the browsers' short TMPDIR folders (/tmp/spc-*, chromium.Browser) before the run


def _short_tmp() -> set[Path]:
    return set(Path("/tmp").glob("spc-*"))


def none_left(tag: Path, wait: float = 0.0) -> list[str]:
    """The processes of ``tag`` still alive after up to ``wait`` seconds, and the files left: in
    ``tag``, and browser TMPDIR folders that were not there before the run."""
    end = time.monotonic() + wait
    while True:
        left = ours(tag)
        if not left or time.monotonic() >= end:
            break
        time.sleep(0.2)
    left += [f"file left: {p}" for p in tag.rglob("*")]
    left += [f"folder left: {p}" for p in _short_tmp() - SHORT_TMP.get(tag, set())]
    return left


def start(tmp: Path, *args, **kw) -> tuple[subprocess.Popen, Path]:
    """``softpond port webgl ARGS`` as a process with TMPDIR=tmp/t (the tag of what it starts)."""
    tag = tmp / "t"
    tag.mkdir(parents=True, exist_ok=True)
    SHORT_TMP[tag] = _short_tmp()
    env = {**os.environ, "TMPDIR": str(tag)}
    proc = subprocess.Popen([sys.executable, "-m", "softpond", "port", "webgl", *map(str, args)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    return proc, tag


def port(tmp: Path, *args, timeout: float = 240.0):
    proc, tag = start(tmp, *args)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err), tag, time.monotonic() - t0


def last_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert lines and lines[-1].startswith("softpond port webgl: "), proc.stderr
    return lines[-1]


def page(folder: Path, script: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "index.html").write_text(f'<!doctype html>\n<script type="module">\n{script}\n</script>\n')
    return folder


# --------------------------------------------------------------------------- the reference port


@needs_browser
def test_the_webgl_port_renders_a_small_kit_that_compare_passes(small_kit, tmp_path):
    kit = small_kit("fig5_perturbed")
    proc, tag, _ = port(tmp_path, kit, tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    rep = compare.run(kit, tmp_path / "out", "gpu-8bit")
    assert rep["passed"], compare.format_report(rep)
    assert set(rep["stages"]) == set(export.STAGE_INFO) and not rep["missing"]
    for name, r in rep["stages"].items():
        if r["counted_pixels"]:
            assert r["share_within_2"] >= 0.99, (name, r["share_within_2"])
    info = json.loads((tmp_path / "out" / "port.json").read_text())
    assert "SwiftShader" in info["renderer"] and info["renderer"] in proc.stderr
    assert info["clip"] == "WEBGL_clip_cull_distance" and info["float_targets"] is True
    assert info["stages"] == sorted(export.STAGE_INFO) and info["case"] == "fig5_perturbed"
    assert np.load(tmp_path / "out" / "stages" / "scene.npy").dtype == np.uint8
    assert rep["stages"]["water_mask"]["max_abs"] == 0  # the same coverage outside the edge mask
    assert not none_left(tag)


@needs_browser
def test_clip_by_discard_and_no_float_targets_write_the_colour_stages_that_pass(small_kit, tmp_path):
    """The paths of a browser without WEBGL_clip_cull_distance and EXT_color_buffer_float."""
    kit = small_kit("fig3_clipped")
    proc, tag, _ = port(tmp_path, kit, tmp_path / "out", "--param", "clip=discard", "--param", "float_targets=off")
    assert proc.returncode == 0, proc.stderr
    info = json.loads((tmp_path / "out" / "port.json").read_text())
    assert info["clip"] == "discard" and info["float_targets"] is False and info["stages"] == COLOUR
    assert "note: no float targets (float_targets=off)" in proc.stderr
    rep = compare.run(kit, tmp_path / "out", "gpu-8bit")
    assert rep["passed"], compare.format_report(rep)
    assert sorted(os.listdir(tmp_path / "out" / "stages")) == sorted(f"{s}.{e}" for s in COLOUR for e in ("npy", "png"))
    assert not none_left(tag)


@needs_browser
def test_a_kit_the_port_cannot_map_is_refused_with_the_key_named(small_kit, tmp_path):
    kit = tmp_path / "kit"
    shutil.copytree(small_kit("fig5_perturbed"), kit)
    m = json.loads((kit / "manifest.json").read_text())
    m["textures"]["sand"]["sampler"]["address"] = ["wrap", "border"]
    (kit / "manifest.json").write_text(json.dumps(m))
    proc, tag, _ = port(tmp_path, kit, tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    assert "textures.sand.sampler.address: 'border' (v) has no WebGL equivalent" in last_line(proc)
    assert not (tmp_path / "out").exists() and not none_left(tag)


@needs_browser
def test_the_wave_maps_border_and_mirror_addressing_is_filtered_by_the_shader(tmp_path):
    """WebGL 2 has no border colour: water.frag addresses and filters the wave maps itself where
    their address has `border`, per axis (here mirror along u, border along v, beyond a repeat)."""
    from softpond.pipeline import apply_overrides
    from softpond.scene.model import RenderSettings

    if "wave_address" not in RenderSettings.__dataclass_fields__:
        pytest.skip("this softpond has no wave_address setting")
    scene, t, _ = export.resolve_case("fig5_perturbed", size=(64, 48))
    kit = tmp_path / "kit"
    export.write_kit(apply_overrides(scene, wave_address=["mirror", "border"], wave_border_color=[0.5, 0.5, 1.0, 1.0],
                                     tex_scale=1.5), t, kit, label="border")
    proc, tag, _ = port(tmp_path, kit, tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    rep = compare.run(kit, tmp_path / "out", "gpu-8bit", gate_all=True)
    assert rep["passed"], compare.format_report(rep)
    assert rep["stages"]["wave_normal"]["share_within_2"] == 1.0, compare.format_report(rep)
    assert not none_left(tag)


# --------------------------------------------------------------------------- the server


def _get(server: PageServer, path: str, method: str = "GET", body: bytes | None = None) -> tuple[int, bytes]:
    host, port_ = server.url.removeprefix("http://").split(":")
    c = http.client.HTTPConnection(host, int(port_), timeout=10)
    c.putrequest(method, path, skip_host=False, skip_accept_encoding=True)  # the path exactly as given
    if body is not None:
        c.putheader("Content-Length", str(len(body)))
    c.endheaders(body)
    r = c.getresponse()
    return r.status, r.read()


def test_the_server_serves_only_files_inside_its_roots(tmp_path):
    kit, pg, outside = tmp_path / "kit", tmp_path / "page", tmp_path / "outside"
    for d in (kit / "sub", pg, outside):
        d.mkdir(parents=True)
    (kit / "a.txt").write_text("kit file")
    (kit / "sub" / "b.txt").write_text("nested")
    (pg / "index.html").write_text("page")
    (outside / "secret.txt").write_text("secret")
    (kit / "out_link.txt").symlink_to(outside / "secret.txt")
    (kit / "out_dir").symlink_to(outside)
    (kit / "in_link.txt").symlink_to(kit / "a.txt")
    with PageServer({"kit": kit, "page": pg}) as s:
        assert _get(s, "/kit/a.txt") == (200, b"kit file")
        assert _get(s, "/kit/sub/b.txt") == (200, b"nested")
        assert _get(s, "/kit/in_link.txt") == (200, b"kit file")  # a link that stays inside
        assert _get(s, "/page/index.html") == (200, b"page")
        assert _get(s, "/kit/a.txt", "HEAD")[0] == 200
        refused = ["/kit/../outside/secret.txt", "/kit/%2e%2e/outside/secret.txt", "/kit/..%2foutside%2fsecret.txt",
                   "/kit/sub/../../outside/secret.txt", "/page/../kit/a.txt", "/kit/out_link.txt",
                   "/kit/out_dir/secret.txt", f"/kit/{outside}/secret.txt", f"/kit/%2f{str(outside)[1:]}/secret.txt",
                   f"//{outside}/secret.txt", f"{outside}/secret.txt", "/etc/passwd", "/kit//etc/passwd",
                   "/kit/%2fetc%2fpasswd", "/kit/..\\outside\\secret.txt", "/kit/a.txt%00.png", "/kit/", "/kit",
                   "/kit/sub", "/result/x", "/softpond/kit.js", "/kit/%ff"]
        for path in refused:
            status, body = _get(s, path)
            assert status == 404 and b"secret" not in body, path
        assert s.events.empty()  # nothing of the above reached the run


def test_the_server_takes_posts_only_under_the_runs_token(tmp_path):
    (tmp_path / "kit").mkdir()
    with PageServer({"kit": tmp_path / "kit"}) as s:
        assert _get(s, "/result/not-the-token/done", "POST", b"{}")[0] == 403
        assert s.events.empty()
        data = np.arange(6, dtype="<f4").reshape(2, 3)
        ok = _get(s, f"{s.result_path}stage/fresnel?dtype=float32&shape=2,3", "POST", data.tobytes())
        assert ok[0] == 204
        ev = s.events.get_nowait()
        assert ev.kind == "stage" and ev.name == "fresnel"
        np.testing.assert_array_equal(ev.array, data)
        for query, why in [("stage/fresnel?dtype=float32&shape=2,2", b"24 bytes"),
                           ("stage/nonsense?dtype=float32&shape=2,3", b"not one of softpond's stages"),
                           ("stage/fresnel?dtype=float64&shape=3", b"dtype")]:
            status, body = _get(s, s.result_path + query, "POST", data.tobytes())
            assert status == 400 and why in body, (query, body)
            assert s.events.get_nowait().kind == "error"  # a page that ignores the answer fails all the same


# --------------------------------------------------------------------------- pages that fail


@needs_browser
@pytest.mark.parametrize("script, code, message", [
    ('throw new Error("boom from the page");', 1, "the page threw: Error: boom from the page"),
    ('import { run } from "/softpond/kit.js"; run(async () => {});', 1, "the page sent 'done' but no stage"),
    ('import { fail } from "/softpond/kit.js"; fail("textures.x: not mapped", "refused");', 2,
     "the page failed: textures.x: not mapped"),
    ('import { sendStage } from "/softpond/kit.js"; sendStage("final", new Uint8Array(5), [2, 2, 3]).catch(() => {});', 1,
     "stage final: 5 bytes, its shape (2, 2, 3) of uint8 is 12"),
])
def test_a_page_that_fails_ends_at_once_with_its_reason(small_kit, tmp_path, script, code, message):
    proc, tag, seconds = port(tmp_path, small_kit("fig5_perturbed"), tmp_path / "out", "--page",
                              page(tmp_path / "page", script), "--timeout", "60")
    assert proc.returncode == code and message in last_line(proc), proc.stderr
    assert seconds < 40, seconds  # not the timeout: the failure itself ends the run
    assert not (tmp_path / "out").exists() and not none_left(tag)


@needs_browser
@pytest.mark.parametrize("script", ["for (;;) {}", "// returns nothing: no stage, no done"])
def test_a_page_that_hangs_or_returns_nothing_ends_at_the_timeout(small_kit, tmp_path, script):
    # --timeout 3: what is tested is that the run ends at its bound, with this line, whatever
    # the bound (it was 8 s, twice: the suite's time spent waiting)
    proc, tag, seconds = port(tmp_path, small_kit("fig5_perturbed"), tmp_path / "out", "--page",
                              page(tmp_path / "page", script), "--timeout", "3")
    assert proc.returncode == 1, proc.stderr
    assert "the page sent no 'done' within --timeout 3 s (stages received: none)" in last_line(proc)
    assert 3 <= seconds < 3 + 20, seconds
    assert not (tmp_path / "out").exists() and not none_left(tag)


@needs_browser
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGKILL, -9)])
def test_a_signal_to_the_driver_leaves_no_process(small_kit, tmp_path, sig, code):
    """SIGINT (Ctrl-C) and SIGTERM: the driver stops the browser on its way out; SIGKILL (what
    port-check's --timeout sends): the keeper sees its pipe close and stops it."""
    proc, tag = start(tmp_path, small_kit("fig5_perturbed"), tmp_path / "out", "--page",
                      page(tmp_path / "page", "for (;;) {}"), "--timeout", "120")
    end = time.monotonic() + 60
    while not any("chromium" in p for p in ours(tag)) and time.monotonic() < end:
        time.sleep(0.2)
    assert any("chromium" in p for p in ours(tag)), "the browser never started"
    time.sleep(1.0)
    t0 = time.monotonic()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err
    if sig != signal.SIGKILL:
        assert f"interrupted ({signal.Signals(sig).name})" in err.strip().splitlines()[-1], err
        assert time.monotonic() - t0 < 15
    assert not none_left(tag, wait=20), none_left(tag)
    assert not (tmp_path / "out").exists()


@needs_browser
def test_port_check_turns_a_failing_page_into_an_error_and_kills_a_hanging_one(tmp_path):
    """A page that throws is an <error> at once; one that hangs past port-check's own --timeout
    (shorter than the driver's) is killed by port-check, and the keeper stops its browser."""
    tag = tmp_path / "t"
    tag.mkdir()
    SHORT_TMP[tag] = _short_tmp()
    env = {**os.environ, "TMPDIR": str(tag)}
    results = {}
    for name, script, timeout in (("throws", 'throw new Error("boom");', "120"), ("hangs", "for (;;) {}", "12")):
        pg = page(tmp_path / name, script)
        cmd = [sys.executable, "-m", "softpond", "port-check", "-o", str(tmp_path / f"pc_{name}"), "--kits",
               str(tmp_path / "kits"), "--cases", "fig5_clean", "--timeout", timeout, "-q", "--",
               sys.executable, "-m", "softpond", "port", "webgl", "--page", str(pg), "--timeout", "300"]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
        assert proc.returncode == 1, proc.stderr
        results[name] = (tmp_path / f"pc_{name}" / "junit.xml").read_text()
    assert '<error message="the port exited 1: softpond port webgl: error: the page threw: Error: boom' in results["throws"]
    assert '<error message="the port ran past --timeout 12 s' in results["hangs"]
    assert not none_left(tag, wait=20), none_left(tag)


# --------------------------------------------------------------------------- bad input


def test_bad_input_is_refused_before_any_work(tmp_path, small_kit):
    kit = small_kit("fig5_perturbed")
    cases = [
        ([tmp_path / "nokit", tmp_path / "out"], 2, "KIT: "),
        ([kit, tmp_path / "out", "--page", tmp_path / "nopage"], 2, "--page: "),
        ([kit, tmp_path / "out", "--page", tmp_path], 2, "has no index.html"),
        ([kit, tmp_path / "out", "--param", "result=x"], 2, "--param: 'result=x'"),
        ([kit, tmp_path / "out", "--param", "novalue"], 2, "--param: 'novalue'"),
        ([kit, tmp_path / "out", "--timeout", "0"], 2, "--timeout: "),
        ([kit, tmp_path / "out", "--angle", "a;b"], 2, "--angle: "),
        ([kit, kit / "manifest.json"], 2, "OUT: "),
        ([kit, tmp_path / "out", "--browser", tmp_path / "no-such-chromium"], 3, "the browser could not be started"),
    ]
    for args, code, text in cases:
        proc, tag, _ = port(tmp_path / "run", *args, timeout=120)
        assert proc.returncode == code and text in last_line(proc), (args, proc.stderr)
        assert not (tmp_path / "out").exists() and not none_left(tag)


def test_softpond_port_webgl_prints_its_page(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "softpond", "port", "webgl"], capture_output=True, text=True, check=True)
    assert proc.stdout.strip().endswith("ports/webgl/index.html") and Path(proc.stdout.strip()).is_file()


# --------------------------------------------------------------------------- the three.js example


def _three() -> Path | None:
    """three.js's package folder: $SOFTPOND_THREE, or a node_modules/three in the repository."""
    for p in (os.environ.get("SOFTPOND_THREE"), ROOT / "node_modules" / "three",
              ROOT / "docs" / "webgl_threejs" / "node_modules" / "three"):
        if p and (Path(p) / "build" / "three.module.js").is_file():
            return Path(p)
    return None


@needs_browser
def test_the_threejs_example_passes_compare(small_kit, tmp_path):
    three = _three()
    if three is None:
        if IN_CI:
            pytest.fail("CI=true and no three.js: .ci/run installs it with npm and sets SOFTPOND_THREE")
        pytest.skip("three.js not installed (npm install three; SOFTPOND_THREE=.../node_modules/three)")
    pg = tmp_path / "page"
    shutil.copytree(ROOT / "docs" / "webgl_threejs", pg, ignore=shutil.ignore_patterns("node_modules"))
    build = pg / "node_modules" / "three" / "build"  # served with the page: copied, not linked
    build.mkdir(parents=True)
    for f in (three / "build").glob("three.*.js"):
        shutil.copy(f, build / f.name)
    kit = small_kit("fig5_perturbed")
    proc, tag, _ = port(tmp_path, kit, tmp_path / "out", "--page", pg)
    assert proc.returncode == 0, proc.stderr
    info = json.loads((tmp_path / "out" / "port.json").read_text())
    assert info["port"].startswith("docs/webgl_threejs (three.js r") and info["stages"] == COLOUR
    rep = compare.run(kit, tmp_path / "out", "gpu-8bit")
    assert rep["passed"], compare.format_report(rep)
    assert not none_left(tag)
