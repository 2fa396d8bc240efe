"""HTML reports (--html) of compare, golden check and bench, opened in a real headless Chromium.

Every image must decode (naturalWidth > 0, counted by the report's own inline script and read
back with --dump-dom), the pass/fail summary must match the JSON (or the exit code), and a
screenshot of each report is saved under the test's temporary folder (CI keeps it as an
artifact). Without Chromium the browser tests skip, except under CI=true where they fail.
The reports are made by scripts/report_screenshots.py's functions, the code path of the
README's screenshots.
"""

from __future__ import annotations

import base64
import html.parser
import importlib.util
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from softpond.tools import bench, golden, report

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("report_screenshots", ROOT / "scripts" / "report_screenshots.py")
shots = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(shots)


@pytest.fixture(scope="module")
def browser():
    b = report.find_browser()
    if b is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true and no chromium on PATH: .ci/run installs Debian's chromium")
        pytest.skip("no chromium on PATH (apt-get install chromium)")
    return b


@pytest.fixture(scope="module")
def compare_reports(tmp_path_factory):
    return shots.compare_reports(tmp_path_factory.mktemp("compare"))


def _body(dom: str) -> dict:
    tag = re.search(r"<body([^>]*)>", dom).group(1)
    return dict(re.findall(r'data-([\w-]+)="([^"]*)"', tag))


def _summary(dom: str) -> dict:
    tag = re.search(r'<p id="summary"([^>]*)>', dom).group(1)
    return dict(re.findall(r'data-([\w-]+)="([^"]*)"', tag))


def _open(browser, page: Path, shot: Path) -> str:
    dom = report.headless(page, shot, browser=browser)
    body = _body(dom)
    total = int(body["images-total"])
    assert total > 0 and int(body["images-decoded"]) == total, body  # every image decoded
    with Image.open(shot) as im:  # the screenshot is a page, not a blank window
        a = np.asarray(im.convert("RGB"))
        assert im.size == (1200, 900) and a.std() > 5.0
    return dom


def _data_uris(text: str) -> list[str]:
    return re.findall(r'<img[^>]*\ssrc="([^"]*)"', text)


# ---------------------------------------------------------------------------- compare


def test_compare_reports_in_chromium(browser, compare_reports, tmp_path):
    for label, (page, rep, code) in compare_reports.items():
        assert code == (0 if label == "pass" else 1) and rep["passed"] == (label == "pass")
        dom = _open(browser, page, tmp_path / f"compare_{label}.png")
        assert _summary(dom)["passed"] == ("true" if rep["passed"] else "false")
        shown = dict(re.findall(r'data-stage="([^"]+)" data-result="(pass|fail)"', dom))
        assert shown == {n: "pass" if r["passed"] else "fail" for n, r in rep["stages"].items()}
        failing = [n for n, r in rep["stages"].items() if r["gated"] and not r["passed"]]
        assert _body(dom)["failed-stages"] == ",".join(failing)
        assert failing == ([] if label == "pass" else [shots.BROKEN_STAGE])
        # it opens on the first stage beyond tolerance in pipeline order (diagnose.first_failing)
        ff = rep["first_failing"]
        assert _body(dom)["first-failing"] == ("" if ff is None else ff["stage"])
        if label != "pass":
            assert ff["stage"] == shots.BROKEN_STAGE
            assert dom.index('id="first-failing"') < dom.index(f'id="stage-{shots.BROKEN_STAGE}"') < dom.index(
                "<h2>Metrics</h2>")


def test_compare_report_is_self_contained_and_small(compare_reports):
    page, rep, _ = compare_reports["fail"]
    text = page.read_text()
    assert not re.search(r'(src|href)="(https?:)?//', text)  # nothing fetched from a network
    uris = _data_uris(text)
    # per stage: reference, test, diff side by side, and the toggle's reference and test
    assert len(uris) == 5 * len(rep["stages"]) - 3 * len(rep["missing"])
    for uri in uris:
        assert uri.startswith("data:image/png;base64,")
        with Image.open(io.BytesIO(base64.b64decode(uri.split(",", 1)[1]))) as im:
            assert 0 < im.width <= report.MAX_WIDTH
    # the broken stage's diff shows it: most of its heat map is orange-red (beyond the tolerance)
    sec = text[text.index('id="stage-reflection_map"'):]
    diff = _data_uris(sec)[2]
    with Image.open(io.BytesIO(base64.b64decode(diff.split(",", 1)[1]))) as im:
        a = np.asarray(im.convert("RGB")).astype(int)
    assert np.mean((a[..., 0] == 255) & (a[..., 2] == 0) & (a[..., 1] <= 200)) > 0.3


class _Static(html.parser.HTMLParser):
    """The page as a browser without JavaScript sees it: text outside <script>, the inputs."""

    def __init__(self):
        super().__init__()
        self.text, self.inputs, self.tables, self._script = [], [], 0, False

    def handle_starttag(self, tag, attrs):
        self._script |= tag == "script"
        self.tables += tag == "table"
        if tag == "input":
            self.inputs.append(dict(attrs))

    def handle_endtag(self, tag):
        if tag == "script":
            self._script = False

    def handle_data(self, data):
        if not self._script:
            self.text.append(data)


def test_tables_and_toggle_work_without_javascript(compare_reports):
    page, rep, _ = compare_reports["fail"]
    text = page.read_text()
    p = _Static()
    p.feed(text)
    static = " ".join(p.text)
    # thresholds, metrics, the first failing stage's troubleshooting row, the (empty) probe table
    assert p.tables == 4 and "FAIL: " in static and "reflection_map" in static and "3/255" in static
    for name, r in rep["stages"].items():
        assert name in static
    # each toggle: two radio buttons of one group, the reference checked; the CSS :checked rule
    radios = [i for i in p.inputs if i.get("type") == "radio"]
    assert len(radios) == 2 * len(rep["stages"]) and sum("checked" in i for i in radios) == len(rep["stages"])
    assert "input.tb:checked~.stack .b{display:block}" in text


def test_click_to_probe_shows_every_stage_at_the_pixel_in_chromium(browser, compare_reports, tmp_path):
    """The failing report's probe, driven by #probe=X,Y (what a click on an image does): each
    stage's row holds the reference's and the test's values at that pixel, as the arrays do."""
    from softpond.tools import export

    page, rep, _ = compare_reports["fail"]
    kit, port = page.parent / "kit", page.parent / "port_fail"
    x, y = 37, 101
    dom = report.headless(page, browser=browser, fragment=f"probe={x},{y}")
    box = re.search(r'<div id="probe"([^>]*)>', dom).group(1)
    assert 'data-x="37"' in box and 'data-y="101"' in box
    rows = dict(re.findall(r'<tr data-stage="([\w]+)">(.*?)</tr>', dom))
    assert set(rows) == set(rep["stages"])
    m = export.load_manifest(kit)
    for name in ("wave_normal", "fresnel", "reflection_map", "final"):
        cells = re.findall(r"<td[^>]*>(.*?)</td>", rows[name])
        ref = np.atleast_1d(np.load(kit / m["stages"][name]["npy"])[y, x])
        assert cells[1] == f"{x},{y}"
        shown = [float(v) for v in cells[2].split(", ")]
        np.testing.assert_allclose(shown, ref, rtol=1e-6, atol=1e-9)
        f = port / "stages" / f"{name}.npy"
        test = np.atleast_1d(np.load(f)[y, x]) if f.exists() else \
            np.asarray(Image.open(port / "stages" / f"{name}.png").convert("RGB"))[y, x] / 255.0
        np.testing.assert_allclose([float(v) for v in cells[3].split(", ")], test, rtol=1e-6, atol=1e-9)
    assert f"--probe {x},{y}" in dom


def test_click_to_probe_holds_a_256_kits_values(browser, tmp_path):
    """A 256 x 256 kit's report said "too large to embed" (its float32 values are 16 MiB, raw):
    they are embedded compressed, and a click (#probe=X,Y) shows the exact float32 values of
    the kit and of the port, also where the port differs (issue 39)."""
    from softpond.tools import export

    scene, t, label = export.resolve_case("default", size=(256, 256))
    kit = tmp_path / "kit"
    m = export.write_kit(scene, t, kit, label=label)
    port = tmp_path / "port" / "stages"
    port.mkdir(parents=True)
    raw = 0
    for n, info in m["stages"].items():
        a = np.load(kit / info["npy"])
        raw += 2 * a.astype(np.float32).nbytes
        if n == "fresnel":
            a = a + np.random.default_rng(3).normal(0, 0.01, a.shape).astype(np.float32) * (a != 0)
        np.save(port / f"{n}.npy", a)
    assert raw > report.PROBE_LIMIT  # what the report could not embed before
    page = tmp_path / "r.html"
    proc = shots.softpond("compare", str(kit), str(port.parent), "--no-flip", "--html", str(page))
    assert proc.returncode in (0, 1), proc.stderr
    text = page.read_text()
    assert 'id="probe-data"' in text and 'id="probe-none"' not in text
    water = np.load(kit / "stages/water_mask.npy") > 0
    ys, xs = np.nonzero(water)
    x, y = int(xs[len(xs) // 2]), int(ys[len(ys) // 2])
    dom = report.headless(page, browser=browser, fragment=f"probe={x},{y}")
    assert 'data-ready="true"' in re.search(r'<div id="probe"([^>]*)>', dom).group(1)
    rows = dict(re.findall(r'<tr data-stage="([\w]+)">(.*?)</tr>', dom))
    assert set(rows) == set(m["stages"])
    for name in ("fresnel", "wave_normal", "final", "scene"):
        cells = re.findall(r"<td[^>]*>(.*?)</td>", rows[name])
        for col, arr in ((2, np.load(kit / m["stages"][name]["npy"])), (3, np.load(port / f"{name}.npy"))):
            np.testing.assert_allclose([float(v) for v in cells[col].split(", ")], np.atleast_1d(arr[y, x]),
                                       rtol=1e-6, atol=1e-9)


def test_markup_in_names_is_escaped(tmp_path, browser):
    """A file named like markup must show as text, not run."""
    a = (np.arange(48 * 64 * 3).reshape(48, 64, 3) % 251).astype(np.uint8)
    folder = tmp_path / 'x"><img src=x onerror=alert(1)><script>alert(2)'
    folder.mkdir()
    Image.fromarray(a).save(folder / "ref.png")
    Image.fromarray(a[::-1].copy()).save(tmp_path / "test.png")
    page = tmp_path / "r.html"
    proc = shots.softpond("compare", str(folder / "ref.png"), str(tmp_path / "test.png"), "--html", str(page))
    assert proc.returncode == 1, proc.stderr
    text = page.read_text()
    # only the report's own script and images; the name shows as text
    assert text.count("<script>") == 1 and "<img src=x" not in text and "&lt;img src=x onerror=alert(1)&gt;" in text
    dom = _open(browser, page, tmp_path / "escaped.png")
    assert _summary(dom)["passed"] == "false"


def test_bad_html_path_is_refused_before_any_work(tmp_path, compare_reports):
    page, _, _ = compare_reports["pass"]
    kit = page.parent / "kit"
    for args, word in (
        (["compare", str(kit), str(page.parent / "port_pass"), "--html", str(tmp_path / "no" / "r.html")], "does not exist"),
        (["compare", str(kit), str(page.parent / "port_pass"), "--html", str(tmp_path / "r.txt")], ".html"),
        (["compare", str(kit), str(page.parent / "port_pass"), "--html", str(tmp_path)], ".html"),
        (["golden", "check", "default", "--html", str(tmp_path / "r.png")], ".html"),
        (["bench", "--quick", "--html", str(tmp_path / "missing" / "b.html")], "does not exist"),
    ):
        proc = shots.softpond(*args)
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1 and "--html" in err[0] and word in err[0], proc.stderr
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------------------- golden


def test_golden_reports_in_chromium(browser, tmp_path):
    case = "fig5_clean"
    broken = shots.broken_golden(Path(golden.DEFAULT_GOLDEN_DIR), tmp_path / "golden", case)
    for label, gdir in (("pass", golden.DEFAULT_GOLDEN_DIR), ("fail", broken)):
        page = tmp_path / f"golden_{label}.html"
        proc = shots.softpond("golden", "check", case, "default", "--golden-dir", str(gdir),
                              "--diff-dir", str(tmp_path / f"diff_{label}"), "--html", str(page))
        assert proc.returncode == (0 if label == "pass" else 1), proc.stdout + proc.stderr
        failed = re.findall(r"golden: (\S+): FAIL", proc.stdout)
        dom = _open(browser, page, tmp_path / f"golden_{label}.png")
        assert _summary(dom)["passed"] == ("true" if proc.returncode == 0 else "false")
        assert _body(dom)["failed-cases"] == ",".join(failed)
        shown = dict(re.findall(r'data-case="([^"]+)" data-result="(pass|fail)"', dom))
        assert shown == {case: "fail" if label == "fail" else "pass", "default": "pass"}
        if label == "fail":  # the broken stage's block means are shown beside the current ones
            assert f"{shots.BROKEN_STAGE}: 16 x 16 block means" in dom


# ---------------------------------------------------------------------------- bench


def _bench_result() -> dict:
    rows = [dict(map_scale=s, map_filter="bilinear", supersample=1, terrain=129, precision="float32", lod_bias=0.0,
                 ms=ms, rmse=e, max_abs=4 * e, psnr=20.0, flip_mean=None) for s, ms, e in
            ((0.5, 5.0, 0.02), (1.0, 8.0, 0.01), (2.0, 20.0, 0.012))]
    bench.pareto_front(rows)
    return {
        "machine": {"cpu": "cpu", "cores": 2, "numba_threads": 2, "python": "3", "numpy": "2", "numba": "0"},
        "quick": True, "size": 64, "repeats": 1, "first_frame_s": 1.0, "reference": {"ms": 100.0},
        "quality": rows, "pareto": [r for r in rows if r["pareto"]], "default_frame_ms": 8.0,
        "skip": [{"view": "off-screen", "water_fraction": 0.0, "ms_skip_on": 2.0, "ms_skip_off": 8.0}],
        "scaling": {"by_resolution": [{"size": 64, "pixels": 4096, "ms": 1.0}], "pixels_exponent": 1.0,
                    "by_triangles": [{"terrain": 65, "triangles": 8192, "ms": 1.0}], "triangles_exponent": 0.5},
        "render_process": {"cold_s": 20.0, "warm_s": 1.5},
        "llvmpipe": [{"renderer": "llvmpipe (LLVM 15)", "size": 64, "repeats": 1, "softpond_ms": 30.0,
                      "gl_ms": 10.0, "frame_ratio": 3.0,
                      "stages": [{"stage": "main", "softpond_ms": 3, "gl_ms": 1, "ratio": 3.0}]}],
    }


def test_bench_report_in_chromium(browser, tmp_path):
    pytest.importorskip("matplotlib")
    result = _bench_result()
    png = bench.pareto_png(result)
    page = tmp_path / "bench.html"
    report.write_report(page, report.bench_html(result, png))
    dom = _open(browser, page, tmp_path / "bench.png")
    body = _body(dom)
    assert body["report"] == "bench" and int(body["pareto"]) == 2 and int(body["images-total"]) == 1
    assert "llvmpipe (LLVM 15)" in dom and "<b>frame</b>" in dom and "Fitted exponent in pixels: 1.0" in dom
    assert dom.count('class="pass">*</b>') == 2  # the front marked in the table (5 ms and 8 ms)


def test_bench_progress_is_tqdm_and_quiet_off_a_terminal():
    """Off a terminal the bar writes nothing; the bar is tqdm's, not a hand-written one."""
    code = ("import sys; from softpond.tools import bench; b = bench.Progress(3, True); "
            "[b.step('x') for _ in range(3)]; b.close(); print(type(b.bar).__module__)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "" and proc.stdout.startswith("tqdm"), proc.stderr
