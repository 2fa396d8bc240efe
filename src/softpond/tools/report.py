"""HTML reports (``--html REPORT.html``) for ``softpond compare``, ``golden check`` and ``bench``.

docs/porting.md (its first section, on `softpond compare`): people judge images by looking at them. Each report is one
self-contained file: every image is embedded as a base64 PNG data URI (no network, it opens from
a file), thumbnails scaled down to at most ``MAX_WIDTH`` pixels wide. Per stage it shows the
reference, the test and a diff heat map side by side, and a toggle between reference and test
made of radio buttons and the CSS ``:checked`` selector (it works without JavaScript); a small
inline script adds a swipe slider and records, on ``<body>``, how many images decoded
(``data-images-decoded``, images with ``naturalWidth > 0``, against ``data-images-total``), which
tests/test_report.py reads back from headless Chromium (``headless``). The tables are plain
HTML and read the same without JavaScript.

Everything here is a pure function from a report dict and images to a string, except
``write_report`` (atomic, ``image.atomic_write_bytes``) and ``headless`` (runs a browser).
Nothing here is on a path whose bits matter.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
import shutil
import subprocess
import zlib
from pathlib import Path

import numpy as np

MAX_WIDTH = 512  # the widest embedded image, in pixels
ROW_WIDTH = 256  # the side-by-side thumbnails
BROWSERS = ("chromium", "chromium-browser", "google-chrome")

CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.2em;background:#fafafa;color:#222}
h1{font-size:1.4em;margin:.2em 0}h2{font-size:1.1em;margin:.8em 0 .3em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}
.pass{color:#176317}.fail{color:#b00020;font-weight:bold}.info{color:#666}
#summary{font-size:1.2em;padding:.4em .6em;border-radius:4px;display:inline-block}
#summary.pass{background:#dff3df}#summary.fail{background:#fde0e0}
.row{display:flex;gap:8px;flex-wrap:wrap;align-items:flex-start}
figure{margin:0}figcaption{font-size:12px;color:#555}
img{image-rendering:pixelated;border:1px solid #999;background:#333}
section.stage{border-top:1px solid #ddd;margin-top:.8em}
.toggle{margin-top:6px}.toggle input{margin-left:.6em}.toggle .stack{position:relative;display:block;width:fit-content;margin-top:4px}
.toggle .stack .b{display:none}
.toggle input.tb:checked~.stack .b{display:block}.toggle input.tb:checked~.stack .a{display:none}
.toggle .swipe{display:none;width:300px}
.js .toggle .swipe{display:inline-block}
.toggle .stack.swiping .a{display:block}
.toggle .stack.swiping .b{display:block;position:absolute;left:0;top:0}
"""

# Sets data-images-decoded on <body> once the page has loaded, and wires the swipe sliders.
SCRIPT = """
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++;
  document.body.setAttribute('data-images-decoded', String(ok));
  document.body.setAttribute('data-images-total', String(imgs.length));
  document.body.classList.add('js');
  document.querySelectorAll('.toggle').forEach(function (t) {
    var r = t.querySelector('.swipe'), s = t.querySelector('.stack'), b = s.querySelector('.b');
    if (!r || !b) return;
    r.addEventListener('input', function () {
      s.classList.add('swiping');
      b.style.clipPath = 'inset(0 0 0 ' + r.value + '%)';
    });
  });
});
"""


# --------------------------------------------------------------------------- images


def heatmap_rgb(heat: np.ndarray, tolerance: int) -> np.ndarray:
    """Heat-map colours of a per-pixel difference in 1/255 (NaN: outside the domain, -1: masked).

    black 0; blue up to the tolerance; orange to red beyond it (red from 32/255); grey masked,
    dark grey outside the stage's domain.
    """
    h = np.asarray(heat, dtype=np.float64)
    out = np.zeros(h.shape + (3,), np.uint8)
    outside, masked = np.isnan(h), h < 0
    v = np.where(outside | masked, 0.0, h)
    tol = max(float(tolerance), 1e-9)
    low = (v > 0) & (v <= tol + 1e-6)
    high = v > tol + 1e-6
    out[low] = np.stack([np.zeros(low.sum()), np.zeros(low.sum()), 96 + 159 * np.minimum(v[low] / tol, 1.0)], 1).astype(np.uint8)
    f = np.clip((v[high] - tol) / max(32.0 - tol, 1.0), 0.0, 1.0)
    out[high] = np.stack([np.full(high.sum(), 255.0), 200.0 * (1.0 - f), np.zeros(high.sum())], 1).astype(np.uint8)
    out[masked] = (110, 110, 110)
    out[outside] = (30, 30, 30)
    return out


def as_rgb8(arr: np.ndarray, name: str = "") -> np.ndarray:
    """An image to show: uint8 as it is (grey and two channels made RGB), a float stage through
    its preview (``image.stage_preview``, the encoding of its row of ``stages.STAGES``)."""
    from ..image import stage_preview

    a = np.asarray(arr)
    if a.dtype != np.uint8:
        return stage_preview(name, np.nan_to_num(a.astype(np.float32), nan=0.0, posinf=1.0, neginf=0.0))
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    elif a.shape[2] == 2:
        a = np.concatenate([a, np.zeros(a.shape[:2] + (1,), np.uint8)], axis=2)
    return np.ascontiguousarray(a[..., :3])


def png_data_uri(rgb8: np.ndarray, max_width: int = MAX_WIDTH) -> str:
    """A base64 PNG data URI of an RGB uint8 image, scaled down (box filter) to at most
    ``max_width`` pixels wide."""
    from PIL import Image

    im = Image.fromarray(np.ascontiguousarray(rgb8, dtype=np.uint8))
    if im.width > max_width:
        im = im.resize((max_width, max(1, round(im.height * max_width / im.width))), Image.BOX)
    buf = io.BytesIO()
    im.save(buf, format="PNG", optimize=False, compress_level=9)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def png_bytes_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _img(uri: str, alt: str, cls: str = "", width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    c = f' class="{cls}"' if cls else ""
    return f'<img{c} alt="{html.escape(alt)}" src="{uri}"{w}>'


def _figure(uri: str, caption: str, width: int) -> str:
    return f"<figure>{_img(uri, caption, width=width)}<figcaption>{html.escape(caption)}</figcaption></figure>"


def _disp_width(rgb8: np.ndarray, limit: int) -> int:
    """Display width: small stages enlarged (pixelated) up to ``limit``."""
    w = rgb8.shape[1]
    return limit if w < limit else min(w, limit)


def toggle(key: str, a_uri: str, b_uri: str, a_label: str, b_label: str, width: int) -> str:
    """Reference/test toggle: two radio buttons and CSS ``:checked`` (no JavaScript needed); the
    inline script adds a swipe slider on top."""
    k = html.escape(key)
    return (f'<div class="toggle"><b>toggle</b>'
            f'<input type="radio" class="ta" name="t-{k}" id="t-{k}-a" checked><label for="t-{k}-a">{html.escape(a_label)}</label>'
            f'<input type="radio" class="tb" name="t-{k}" id="t-{k}-b"><label for="t-{k}-b">{html.escape(b_label)}</label>'
            f' <input type="range" class="swipe" min="0" max="100" value="50" title="swipe">'
            f'<div class="stack">{_img(a_uri, a_label, "a", width)}{_img(b_uri, b_label, "b", width)}</div></div>')


def stage_images(key: str, ref: np.ndarray, test: np.ndarray | None, diff: np.ndarray | None,
                 labels=("reference", "test", "diff")) -> str:
    """The side-by-side row (reference | test | diff) and the toggle of one stage (RGB uint8)."""
    w = _disp_width(ref, ROW_WIDTH)
    ru = png_data_uri(ref, ROW_WIDTH)
    parts = [_figure(ru, labels[0], w)]
    if test is not None:
        parts.append(_figure(png_data_uri(test, ROW_WIDTH), labels[1], w))
    if diff is not None:
        parts.append(_figure(png_data_uri(diff, ROW_WIDTH), labels[2], w))
    out = f'<div class="row">{"".join(parts)}</div>'
    if test is not None:
        big = _disp_width(ref, MAX_WIDTH)
        out += toggle(key, png_data_uri(ref), png_data_uri(test), labels[0], labels[1], big)
    return out


# --------------------------------------------------------------------------- page


def page(title: str, passed: bool | None, summary: str, body: str, attrs: dict | None = None) -> str:
    """One HTML document: the summary paragraph ``#summary`` carries ``data-passed`` (what the
    tests compare with the JSON), ``<body>`` the report's kind and the decoded-image count."""
    verdict = "" if passed is None else ("pass" if passed else "fail")
    extra = "".join(f' data-{k}="{html.escape(str(v))}"' for k, v in (attrs or {}).items())
    passed_attr = "" if passed is None else f' data-passed="{"true" if passed else "false"}"'
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{CSS}</style></head>\n<body{extra}>\n<h1>{html.escape(title)}</h1>\n"
            f'<p id="summary" class="{verdict}"{passed_attr}>{html.escape(summary)}</p>\n{body}\n'
            f"<script>{SCRIPT}</script>\n</body></html>\n")


def _table(head: list[str], rows: list[list[str]], left: int = 1, cls: str = "") -> str:
    """A table; cells are HTML already (escape before); the first ``left`` columns left-aligned."""
    h = "".join(f'<th class="l">{c}</th>' if i < left else f"<th>{c}</th>" for i, c in enumerate(head))
    body = "".join("<tr>" + "".join(f'<td class="l">{c}</td>' if i < left else f"<td>{c}</td>"
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    c = f' class="{cls}"' if cls else ""
    return f"<table{c}><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _num(x, fmt: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return html.escape(x)
    if isinstance(x, float) and not math.isfinite(x):
        return "inf" if x > 0 else ("-inf" if x < 0 else "nan")
    return format(x, fmt)


def write_report(path, text: str) -> None:
    """Write the report atomically (``image.atomic_write_bytes``)."""
    from ..image import atomic_write_bytes

    atomic_write_bytes(path, text.encode("utf-8"))


def check_html_target(path, option: str = "--html") -> Path:
    """Validate an ``--html`` path before any work (a ValueError naming the option otherwise)."""
    p = Path(path)
    if p.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"{option}: {path!r} must name an .html file")
    if p.is_dir():
        raise ValueError(f"{option}: {path} is a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{option}: {parent} does not exist (the report's folder must)")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{option}: {parent} is not writable")
    from ..outputs import remove_debris_in

    remove_debris_in(parent)  # the temporaries of killed runs' reports (dead PIDs) in that folder
    return p


# --------------------------------------------------------------------------- compare


def ambiguous_cell(r: dict) -> str:
    """A stage's "ambiguous, accepted" column (text and HTML): of its M pixels where a conforming
    other texel can decide (``compare._judge_alternatives``), N passed through that texel's value
    alone; "-" where there are none."""
    return f"{r['ambiguous_accepted']} of {r['ambiguous_pixels']}" if r.get("ambiguous_pixels") else "-"


def compare_html(report: dict, images: dict, values: str | None = None) -> str:
    """The report of ``softpond compare`` (``compare.run``'s dict) with per-stage images:
    ``images[name] = (reference RGB8, test RGB8 or None, diff heat map RGB8 or None)``;
    ``values``: ``probe_values``' JSON, which makes a click on a stage's image show every
    stage's reference and test value at that pixel (``PROBE_SCRIPT``)."""
    p = report["profile"]
    stages = report["stages"]
    failed = [n for n, r in stages.items() if r["gated"] and not r["passed"]]
    summary = (f"{'PASS' if report['passed'] else 'FAIL'}: {sum(not r['note'] for r in stages.values())} stages "
               f"compared, {sum(r['gated'] for r in stages.values())} decide"
               + (f"; failing: {', '.join(failed)}" if failed else ""))
    thresholds = _table(["profile", "tolerance", "max share beyond", "FLIP mean max", "FLIP p99 max", "edge mask",
                         "deciding kinds"],
                        [[html.escape(p["name"]), "exact" if p["exact"] else f"{p['tolerance']}/255",
                          f"{100 * p['max_share_beyond']:g}%", _num(p["flip_mean_max"]), _num(p["flip_p99_max"]),
                          "on" if report["edge_mask"] else "off", html.escape(", ".join(p["gate"]))]], cls="thresholds")
    rows = []
    for n, r in stages.items():
        if r["gated"]:
            verdict = f'<span class="{"pass" if r["passed"] else "fail"}">{"pass" if r["passed"] else "FAIL"}</span>'
        else:
            verdict = f'<span class="info">info: {"within" if r["passed"] else "beyond"}</span>'
        why = html.escape("; ".join(r["reasons"]) or r["note"])
        maxd = "-" if r["note"] else (f"{r['max_abs'] * 255:.1f}/255" if r["kind"] != "data" else f"{r['max_abs']:.2e}")
        rows.append([f'<a href="#stage-{html.escape(n)}">{html.escape(n)}</a>', html.escape(r["kind"]),
                     "yes" if r["gated"] else "no", str(r["counted_pixels"]), str(r["masked_pixels"]), maxd,
                     _num(r["rmse"], ".2e"), _num(r["psnr"], ".1f"), f"{100 * r['share_beyond']:.3f}%",
                     f"{100 * r['share_within_2']:.2f}%", _num(r["flip_mean"], ".4f"), _num(r["flip_p99"], ".4f"),
                     ambiguous_cell(r),
                     f'<span data-stage="{html.escape(n)}" data-result="{"pass" if r["passed"] else "fail"}">'
                     f"{verdict}</span>", why])
    metrics = _table(["stage", "kind", "decides", "pixels", "masked", "max |d|", "RMSE", "PSNR", "beyond k",
                      "within 2/255", "FLIP mean", "FLIP p99", "ambiguous, accepted", "result", "why"], rows,
                     cls="metrics")
    missing = (f"<p>Not in TEST (not compared): {html.escape(', '.join(report['missing']))}</p>"
               if report["missing"] else "")
    # what to look at first, above the tables: where the port first departs (diagnose.
    # first_departing) when the hints key on it, the first stage beyond tolerance (pipeline
    # order, diagnose.first_failing), then the failing stages, else the final frame
    ff, fd = report.get("first_failing"), report.get("first_departing")
    lead = [s for s in ((ff or {}).get("hints_for") or (fd or {}).get("stage"), (ff or {}).get("stage")) if s]
    first = list(dict.fromkeys(lead + failed)) or [n for n in ("final",) if n in images]
    order = [n for n in first if n in images] + [n for n in stages if n in images and n not in first]
    sections = []
    for n in order:
        r = stages[n]
        ref, test, diff = images[n]
        cls = "pass" if r["passed"] else ("fail" if r["gated"] else "info")
        sections.append(f'<section class="stage" id="stage-{html.escape(n)}" data-w="{ref.shape[1]}" '
                        f'data-h="{ref.shape[0]}"><h2>{html.escape(n)} '
                        f'<span class="{cls}">{cls if cls != "fail" else "FAIL"}</span></h2>'
                        f"{stage_images(n, ref, test, diff)}</section>")
    top, rest = "".join(sections[:len(first)]), "".join(sections[len(first):])
    legend = ("<p>Diff heat map: black identical; blue up to the tolerance; orange to red beyond it (red from "
              "32/255); grey the edge mask; dark grey outside the stage's domain.</p>")
    probe = probe_html(values, report)
    body = (f"{first_failing_html(ff, report['passed'], fd)}{probe}"
            f"<p>REFERENCE {html.escape(report['reference'])}<br>TEST {html.escape(report['test'])}</p>"
            f"{legend}{top}<h2>Thresholds</h2>{thresholds}<h2>Metrics</h2>{metrics}{missing}{rest}")
    return page("softpond compare", report["passed"], summary, body,
                {"report": "compare", "failed-stages": ",".join(failed), "first-failing": ff["stage"] if ff else "",
                 "first-departing": fd["stage"] if fd else ""})


def _troubleshooting_table(t: dict | None) -> str:
    """A troubleshooting row of docs/porting.md (``diagnose``'s fields) as a small table."""
    if t is None:
        return ""
    code = lambda text: html.escape(text).replace("`", "")  # noqa: E731 - the table's Markdown code marks
    rows = "".join(f"<tr><th class=\"l\">{k}</th><td class=\"l\">{code(v)}</td></tr>" for k, v in (
        ("pattern", t["pattern"]), ("symptom", t["symptom"]), ("look first at", t["look_first"]),
        ("then at", t["then"]), ("usual cause", t["cause"])))
    return f'<table class="troubleshooting">{rows}</table>'


def first_failing_html(ff: dict | None, passed: bool, fd: dict | None = None) -> str:
    """The block under the summary: the first stage beyond tolerance in pipeline order, where the
    port first departs (``diagnose.first_departing``) when that is another stage, and the
    troubleshooting row of docs/porting.md for the stage the hints key on (``diagnose``)."""
    keyed = ff.get("hints_for", ff["stage"]) if ff else (fd["stage"] if fd else None)
    departure = ""
    if fd and not (ff and fd["stage"] == ff["stage"]):
        how = ("decides" if fd["decides"] else "reported only") + (", within the profile" if fd["passed"] else "")
        departure = (f'<div id="first-departing" data-stage="{html.escape(fd["stage"])}"><h2>Where the port first '
                     f'departs, in pipeline order: <a href="#stage-{html.escape(fd["stage"])}">'
                     f'{html.escape(fd["stage"])}</a> <span class="fail">({html.escape(how)})</span></h2>'
                     f"<p>{html.escape(fd['reason'])}</p>"
                     + (_troubleshooting_table(fd["troubleshooting"]) if keyed == fd["stage"] else "") + "</div>")
    if not ff:
        return '<p id="first-failing" data-stage="">First stage beyond tolerance: none.</p>' + departure
    how = "decides" if ff["decides"] else ("reported only" + ("; the deciding stages pass" if passed else ""))
    here = f"<p>The port departs here: {html.escape(fd['reason'])}</p>" if fd and fd["stage"] == ff["stage"] else ""
    gap = ""
    if ff["not_compared_before"]:
        gap = (f"<p>Not in TEST, so not judged before it: {html.escape(', '.join(ff['not_compared_before']))}: "
               "write them to locate the bug.</p>")
    table = _troubleshooting_table(ff["troubleshooting"])
    if keyed != ff["stage"] and table:
        table = (f'<p>The hints are for where the port first departs: <a href="#first-departing">'
                 f'{html.escape(keyed)}</a>.</p>')
    block = (f'<div id="first-failing" data-stage="{html.escape(ff["stage"])}"><h2>First stage beyond tolerance, in '
             f'pipeline order: <a href="#stage-{html.escape(ff["stage"])}">{html.escape(ff["stage"])}</a> '
             f'<span class="{"fail" if ff["decides"] else "info"}">({html.escape(how)})</span></h2>'
             f"<p>{html.escape('; '.join(ff['reasons']))}</p>{here}{gap}{table}</div>")
    return departure + block if keyed != ff["stage"] else block + departure


PROBE_LIMIT = 8 << 20  # bytes of compressed values a report embeds for the click-to-probe, at most

# A click on any stage image: the pixel under the pointer, in that stage's own pixels, then each
# stage's reference and test values there (stages of other sizes at the same place in the frame,
# final at the output pixel). "#probe=X,Y" in the address does the same when the page loads
# (how tests/test_report.py drives it in headless Chromium). The values are float32 in byte
# planes, zlib-compressed (``probe_values``); a stage is inflated (the browser's
# DecompressionStream) at its first use, and #probe's data-ready says the rows are filled.
PROBE_SCRIPT = """
(function () {
  var el = document.getElementById('probe-data');
  if (!el) return;
  var data = JSON.parse(el.textContent), cache = {};
  function inflate(b64) {  // zlib -> 4 byte planes -> the float32 bits (little-endian)
    var bin = atob(b64), z = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) z[i] = bin.charCodeAt(i);
    var stream = new Blob([z]).stream().pipeThrough(new DecompressionStream('deflate'));
    return new Response(stream).arrayBuffer().then(function (buf) {
      var planes = new Uint8Array(buf), n = planes.length / 4, out = new Uint8Array(planes.length);
      for (var k = 0; k < 4; k++) for (var j = 0; j < n; j++) out[4 * j + k] = planes[k * n + j];
      return new Uint32Array(out.buffer);
    });
  }
  function values(name) {  // a promise of the stage's {ref, test} as Float32Arrays
    if (cache[name]) return cache[name];
    var s = data.stages[name];
    return (cache[name] = Promise.all([inflate(s.ref), s.test ? inflate(s.test) : null]).then(function (v) {
      var r = v[0], t = v[1];
      if (t && s.xor) for (var i = 0; i < t.length; i++) t[i] ^= r[i];  // stored as its bits XOR the reference's
      return {ref: new Float32Array(r.buffer), test: t ? new Float32Array(t.buffer) : null};
    }));
  }
  function fmt(v) { return v === null ? '-' : (Math.abs(v) < 1e-4 && v !== 0 ? v.toExponential(3) : v.toPrecision(7)); }
  function show(x, y, w, h) {
    var box = document.getElementById('probe');
    box.removeAttribute('data-ready');
    Promise.all(data.order.map(values)).then(function (all) {
      var rows = '';
      data.order.forEach(function (name, j) {
        var s = data.stages[name], r = all[j].ref, t = all[j].test;
        var sx = Math.min(s.w - 1, Math.floor((x + 0.5) * s.w / w)), sy = Math.min(s.h - 1, Math.floor((y + 0.5) * s.h / h));
        var o = (sy * s.w + sx) * s.c, rv = [], tv = [], d = 0;
        for (var k = 0; k < s.c; k++) {
          rv.push(fmt(r[o + k]));
          if (t) { tv.push(fmt(t[o + k])); d = Math.max(d, Math.abs(t[o + k] - r[o + k])); }
        }
        rows += '<tr data-stage="' + name + '"><td class="l">' + name + '</td><td>' + sx + ',' + sy + '</td><td class="l ref">' +
          rv.join(', ') + '</td><td class="l test">' + (t ? tv.join(', ') : '-') + '</td><td>' + (t ? fmt(d) + ' (' +
          (d * 255).toFixed(2) + '/255)' : '-') + '</td></tr>';
      });
      var px = Math.floor((x + 0.5) * data.main[0] / w), py = Math.floor((y + 0.5) * data.main[1] / h);
      document.getElementById('probe-rows').innerHTML = rows;
      var cmd = document.getElementById('probe-command');
      if (cmd && data.command) cmd.textContent = data.command.replace('X,Y', px + ',' + py);
      box.setAttribute('data-x', String(px)); box.setAttribute('data-y', String(py));
      box.style.display = 'block';
      box.setAttribute('data-ready', 'true');
    });
  }
  document.querySelectorAll('section.stage').forEach(function (sec) {
    var w = +sec.getAttribute('data-w'), h = +sec.getAttribute('data-h');
    sec.querySelectorAll('img').forEach(function (img) {
      img.style.cursor = 'crosshair';
      img.addEventListener('click', function (e) {
        show(Math.floor(e.offsetX * w / img.clientWidth), Math.floor(e.offsetY * h / img.clientHeight), w, h);
      });
    });
  });
  var m = /probe=(\\d+),(\\d+)/.exec(location.hash);
  if (m) show(+m[1], +m[2], data.main[0], data.main[1]);
})();
"""


def _planes(bits: np.ndarray) -> bytes:
    """float32 bits (little-endian uint32) as 4 byte planes (every value's lowest byte, then the
    next...), zlib-compressed: a stage's high bytes repeat, its zeros (the water stages off the
    water) vanish, so a 256 x 256 kit's values fit where its raw float32 would not."""
    planes = np.ascontiguousarray(bits.astype("<u4").view(np.uint8).reshape(-1, 4).T)
    return zlib.compress(planes.tobytes(), 6)


def probe_values(arrays: dict, command: str | None, limit: int = PROBE_LIMIT) -> str | None:
    """The stages' values for the click-to-probe, as JSON: per stage float32, channels last, in
    ``_planes``' form (the test's as its bits XOR the reference's where that is smaller: a port
    that agrees stores almost nothing); None when they would take more than ``limit`` bytes
    (the report then shows the command). ``command``: the ``--probe`` command line with
    ``X,Y`` (None: no probe for this reference, e.g. a stage folder)."""
    import json

    stages, total, main = {}, 0, None
    for name, (ref, test_arr, _) in arrays.items():
        pair = []
        for a in (ref, test_arr):
            if a is None:
                pair.append(None)
                continue
            a = np.asarray(a)
            a = a.astype(np.float32) / np.float32(255.0) if a.dtype == np.uint8 else a.astype(np.float32)
            a = a[..., None] if a.ndim == 2 else a
            pair.append(np.ascontiguousarray(a))
        r, t = pair
        if t is not None and t.shape != r.shape:  # a PNG preview of fewer channels: the reference's
            t = np.ascontiguousarray(t[..., :r.shape[2]]) if t.shape[:2] == r.shape[:2] else None
        rbits = r.view(np.uint32)
        rz = _planes(rbits)
        tz, xor = None, False
        if t is not None:
            plain, diff = _planes(t.view(np.uint32)), _planes(t.view(np.uint32) ^ rbits)
            tz, xor = (diff, True) if len(diff) < len(plain) else (plain, False)
        total += len(rz) + (0 if tz is None else len(tz))
        if total > limit:
            return None
        stages[name] = dict(w=r.shape[1], h=r.shape[0], c=r.shape[2], xor=xor,
                            ref=base64.b64encode(rz).decode("ascii"),
                            test=None if tz is None else base64.b64encode(tz).decode("ascii"))
        if name == "water_mask" or (main is None and name == "depth"):
            main = [r.shape[1], r.shape[0]]
    if not stages:
        return None
    if main is None:
        first = next(iter(stages.values()))
        main = [first["w"], first["h"]]
    return json.dumps(dict(order=list(stages), stages=stages, main=main, command=command,
                           encoding="float32 little-endian, 4 byte planes, zlib")).replace("</", "<\\/")


def probe_html(values: str | None, report: dict) -> str:
    """The click-to-probe box (filled by ``PROBE_SCRIPT``), or a line saying how to probe."""
    kit = report.get("reference_kind", "kit") == "kit"  # the probe re-renders a kit's case
    cmd = html.escape(f"softpond compare {report['reference']} {report['test']} --probe X,Y")
    if values is None:
        if not kit:
            return ""
        return (f'<p id="probe-none">Every value of one pixel, in the specification\'s order: <code>{cmd}</code> '
                "(the stages' values are too large to embed for a click here).</p>")
    whole = f'; the whole computation of that pixel: <code id="probe-command">{cmd}</code>' if kit else ""
    return (f'<p class="info">Click a pixel of any image below to see every stage\'s value there{whole}.</p>'
            '<div id="probe" style="display:none"><h2>Probe</h2><table class="probe"><thead><tr><th class="l">stage</th>'
            '<th>pixel</th><th class="l">reference</th><th class="l">test</th><th>max |d|</th></tr></thead>'
            '<tbody id="probe-rows"></tbody></table></div>'
            f'<script type="application/json" id="probe-data">{values}</script>'
            f"<script>{PROBE_SCRIPT}</script>")


def compare_images_for(report: dict, arrays: dict) -> dict:
    """Per-stage RGB8 images of ``compare.run(..., arrays=...)``'s raw arrays
    (``arrays[name] = (reference, test or None, heat or None)``)."""

    tol = max(int(report["profile"]["tolerance"]), 1)
    out = {}
    for name, (ref, test, heat) in arrays.items():
        out[name] = (as_rgb8(ref, name), None if test is None else as_rgb8(test, name),
                     None if heat is None else heatmap_rgb(heat, tol))
    return out


# --------------------------------------------------------------------------- golden


def golden_html(records: list[dict], golden_dir: str) -> str:
    """The report of ``softpond golden check``: ``records`` as ``golden.check(records=...)``
    fills them (name, description, ok, problems, differing stages with their block maps, the
    golden and current 8-bit images)."""
    failed = [r["name"] for r in records if not r["ok"]]
    summary = (f"{'PASS' if not failed else 'FAIL'}: {len(records) - len(failed)} of {len(records)} cases match"
               + (f"; differ: {', '.join(failed)}" if failed else ""))
    rows = []
    for r in records:
        st = "; ".join(html.escape(s if why is None else f"{s} ({why})") for s, why in r["stages"]) or "-"
        rows.append([f'<a href="#case-{html.escape(r["name"])}">{html.escape(r["name"])}</a>',
                     f'<span data-case="{html.escape(r["name"])}" data-result="{"pass" if r["ok"] else "fail"}" '
                     f'class="{"pass" if r["ok"] else "fail"}">{"match" if r["ok"] else "DIFFER"}</span>',
                     st, html.escape(r.get("final8", "") or "-"), html.escape("; ".join(r["problems"]) or "-"),
                     html.escape(r["description"])])
    table = _table(["case", "result", "stages that differ", "final image at 8 bits", "problems", "description"],
                   rows, left=6, cls="metrics")
    sections = []
    for r in records:
        cls = "pass" if r["ok"] else "fail"
        parts = [f'<section class="stage" id="case-{html.escape(r["name"])}"><h2>{html.escape(r["name"])} '
                 f'<span class="{cls}">{"match" if r["ok"] else "DIFFER"}</span></h2>']
        golden, current, diff = r.get("golden"), r.get("current"), r.get("diff")
        if current is not None:
            ref = golden if golden is not None else current
            parts.append(stage_images(f"{r['name']}-final", ref, current if golden is not None else None, diff,
                                      labels=("golden", "current", "8-bit |d|")))
        for s, (old, new, blocks) in r.get("stage_maps", {}).items():
            parts.append(f"<h3>{html.escape(s)}: 16 x 16 block means (golden, current) and their change</h3>")
            parts.append(stage_images(f"{r['name']}-{s}", old, new, blocks,
                                      labels=("golden blocks", "current blocks", "block |d|")))
        parts.append("</section>")
        sections.append("".join(parts))
    body = (f"<p>Golden folder {html.escape(str(golden_dir))}. A stage's golden is its float32 hash, a 16 x 16 "
            "thumbnail of block means and the final image at 8 bits (docs/reproducibility.md).</p>"
            f"{table}{''.join(sections)}")
    return page("softpond golden check", not failed, summary, body,
                {"report": "golden", "failed-cases": ",".join(failed)})


def block_rgb(thumb: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """A 16 x 16 block-mean thumbnail as RGB8: its first three channels scaled from [lo, hi]."""
    a = np.asarray(thumb, dtype=np.float64)
    a = a[..., None] if a.ndim == 2 else a
    a = (a - lo) / (hi - lo) if hi > lo else np.zeros_like(a)
    a = np.clip(np.nan_to_num(a, nan=0.0), 0.0, 1.0)
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    elif a.shape[2] == 2:
        a = np.concatenate([a, np.zeros(a.shape[:2] + (1,))], axis=2)
    return (a[..., :3] * 255.0 + 0.5).astype(np.uint8)


# --------------------------------------------------------------------------- bench


def bench_html(result: dict, pareto_png: bytes | None) -> str:
    """The report of ``softpond bench``: the Pareto plot (``pareto.png``, when matplotlib made
    it), the quality table with the Pareto front marked, skipping, scaling and llvmpipe."""
    m = result["machine"]
    rows = []
    for r in sorted(result["quality"], key=lambda r: r["ms"]):
        rows.append([f"{r['map_scale']}x", html.escape(str(r["map_filter"])), str(r["supersample"]), f"{r['terrain']}²",
                     html.escape(str(r["precision"])), _num(r.get("lod_bias", 0.0), "g"),
                     f"{r['ms']}" + (' <b class="pass">*</b>' if r["pareto"] else ""),
                     _num(r["rmse"], ".4f"), _num(r["max_abs"], ".3f"), _num(r["psnr"], ".1f"),
                     _num(r.get("flip_mean"), ".4f")])
    n_front = sum(r["pareto"] for r in result["quality"])
    quality = _table(["maps", "filter", "supersample", "terrain", "precision", "LOD bias", "ms", "RMSE", "max abs",
                      "PSNR dB", "FLIP mean"], rows, left=2, cls="quality")
    plot = (_img(png_bytes_uri(pareto_png), "Pareto plot: run time against error") if pareto_png
            else "<p>(no Pareto plot: matplotlib is not installed, <code>pip install softpond[plot]</code>)</p>")
    skip = _table(["view", "water share", "skip on ms", "skip off ms", "on/off"],
                  [[html.escape(s["view"]), f"{s['water_fraction']:.1%}", str(s["ms_skip_on"]), str(s["ms_skip_off"]),
                    f"{s['ms_skip_on'] / s['ms_skip_off']:.2f}"] for s in result["skip"]])
    sc = result["scaling"]
    scaling = (_table(["output", "ms"], [[f"{r['size']}²", str(r["ms"])] for r in sc["by_resolution"]])
               + f"<p>Fitted exponent in pixels: {sc['pixels_exponent']}.</p>"
               + _table(["terrain", "triangles", "ms"], [[f"{r['terrain']}²", str(r["triangles"]), str(r["ms"])]
                                                       for r in sc["by_triangles"]])
               + f"<p>Fitted exponent in terrain triangles: {sc['triangles_exponent']}.</p>")
    llvm_parts = []
    for llvm in result.get("llvmpipe") or []:
        if "error" in llvm:
            llvm_parts.append(f"<p>llvmpipe comparison at {llvm.get('size')}²: {html.escape(llvm['error'])}</p>")
            continue
        label = llvm.get("gl_label") or "llvmpipe"
        gl_ms = lambda r: r.get("gl_ms", r.get("llvmpipe_ms"))  # noqa: E731 - older bench.json files
        trs = [[html.escape(s["stage"]), str(s["softpond_ms"]), str(gl_ms(s)), str(s["ratio"])] for s in llvm["stages"]]
        trs.append(["<b>frame</b>", str(llvm["softpond_ms"]), str(gl_ms(llvm)), str(llvm["frame_ratio"])])
        llvm_parts.append(f"<h3>Against {html.escape(llvm['renderer'])}, {llvm['size']}²</h3>"
                          + _table(["stage", "softpond ms", f"{html.escape(label)} ms", "ratio"], trs, cls="llvmpipe"))
    llvm_html = "".join(llvm_parts) or "<p>llvmpipe comparison not run (--no-llvmpipe).</p>"
    summary = (f"{len(result['quality'])} configurations at {result['size']}², {n_front} on the Pareto front; "
               f"default frame {result.get('default_frame_ms', '-')} ms")
    body = (f"<p>Machine: {html.escape(m['cpu'])}, {m['cores']} cores (numba threads {m['numba_threads']}); "
            f"Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}. Median of {result['repeats']} frames; "
            f"reference (maps 2x, 4x4 supersampling, float64): {result['reference']['ms']} ms.</p>"
            f"<h2>Run time against error (* = Pareto front)</h2>{plot}{quality}"
            f"<h2>What skipping saves</h2>{skip}<h2>Scaling</h2>{scaling}<h2>llvmpipe</h2>{llvm_html}")
    return page("softpond bench", None, summary, body, {"report": "bench", "pareto": n_front,
                                                         "configurations": len(result["quality"])})


# --------------------------------------------------------------------------- browser


def find_browser() -> str | None:
    """A Chromium on PATH (Debian's ``chromium``), or None; nothing is ever downloaded."""
    for name in BROWSERS:
        p = shutil.which(name)
        if p:
            return p
    return None


def headless(report: Path, screenshot: Path | None = None, size=(1200, 900), timeout: float = 120.0,
             browser: str | None = None, fragment: str = "") -> str:
    """Open a report in headless Chromium: the DOM after the page's scripts ran (``--dump-dom``),
    and a screenshot PNG when asked; ``fragment``: the address's ``#...`` part (``probe=X,Y``).
    RuntimeError when no browser is installed or it fails."""
    browser = browser or find_browser()
    if browser is None:
        raise RuntimeError("no Chromium on PATH (Debian: apt-get install chromium)")
    url = Path(report).resolve().as_uri() + (f"#{fragment}" if fragment else "")
    base = [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--no-first-run", "--disable-extensions", "--hide-scrollbars", f"--window-size={size[0]},{size[1]}"]
    profile = Path(report).resolve().parent / ".chromium-profile"
    base.append(f"--user-data-dir={profile}")
    try:
        dom = subprocess.run(base + ["--virtual-time-budget=5000", "--dump-dom", url], capture_output=True,
                             text=True, timeout=timeout)
        if dom.returncode != 0 or not dom.stdout.strip():
            raise RuntimeError(f"{browser} --dump-dom {url}: exit {dom.returncode}: {dom.stderr.strip()[-400:]}")
        if screenshot is not None:
            shot = subprocess.run(base + [f"--screenshot={Path(screenshot).resolve()}", url], capture_output=True,
                                  text=True, timeout=timeout)
            if shot.returncode != 0 or not Path(screenshot).is_file():
                raise RuntimeError(f"{browser} --screenshot {url}: exit {shot.returncode}: {shot.stderr.strip()[-400:]}")
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    return dom.stdout
