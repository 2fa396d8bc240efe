"""The README's report screenshots, made by the code path tests/test_report.py tests.

A port kit of the golden case fig5_perturbed (``softpond export``), a passing port's output (the
kit's stages as a port writes them: colour stages as 8-bit PNGs, the others as float32 .npy) and
a failing one (the same with the reflection map stored upside down, the classic port bug of a
render target's v axis, docs/porting.md); ``softpond compare --html`` on both (a real
subprocess, the command a user runs), each report opened in headless Chromium
(``softpond.tools.report.headless``) and screenshotted.

    python scripts/report_screenshots.py            # writes docs/img/reports/compare_pass.png, compare_fail.png
    python scripts/report_screenshots.py --out DIR  # elsewhere

Needs Debian's ``chromium`` on PATH (nothing is downloaded).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASE = "fig5_perturbed"
SIZE = (160, 120)
BROKEN_STAGE = "reflection_map"
WINDOW = (1200, 1000)


def make_kit(work: Path, case: str = CASE, size=SIZE) -> Path:
    """A port kit of a golden case at a small size (``export.write_kit``)."""
    from softpond.tools import export

    scene, t, label = export.resolve_case(case, size=size)
    kit = work / "kit"
    export.write_kit(scene, t, kit, label=label)
    return kit


def port_output(kit: Path, dest: Path, broken: str | None = None) -> Path:
    """A port's output folder from the kit's stages: colour stages as 8-bit PNGs (what an 8-bit
    target holds), the others as float32 .npy; ``broken`` names a stage stored upside down."""
    from softpond.image import to_unorm8, write_npy, write_png
    from softpond.stages import BY_NAME
    from softpond.tools import export

    manifest = export.load_manifest(kit)
    (dest / "stages").mkdir(parents=True, exist_ok=True)
    for name, entry in manifest["stages"].items():
        a = np.load(kit / entry["npy"])
        if name == broken:
            a = np.ascontiguousarray(a[::-1])
        if name in BY_NAME and BY_NAME[name].kind == "color":
            write_png(dest / "stages" / f"{name}.png", to_unorm8(a))
        else:
            write_npy(dest / "stages" / f"{name}.npy", a)
    return dest


def broken_golden(src: Path, dest: Path, case: str, stage: str = BROKEN_STAGE) -> Path:
    """A copy of a golden folder whose record of one case's stage is broken: its hash changed
    and its stored block means flipped upside down, so ``golden check`` fails on that stage."""
    shutil.copytree(src, dest)
    m = json.loads((dest / "manifest.json").read_text())
    entry = m["cases"][case]
    entry["stages"][stage]["sha256"] = "0" * 64
    thumbs = dest / entry["thumbnails"]
    with np.load(thumbs) as z:
        data = {k: z[k] for k in z.files}
    data[stage] = np.ascontiguousarray(data[stage][::-1])
    thumbs.unlink()
    np.savez_compressed(thumbs, **data)
    (dest / "manifest.json").write_text(json.dumps(m))
    return dest


def softpond(*args: str, cwd=None) -> subprocess.CompletedProcess:
    """The softpond command line in a subprocess (this interpreter's softpond)."""
    return subprocess.run([sys.executable, "-m", "softpond", *args], capture_output=True, text=True, cwd=cwd)


def compare_reports(work: Path) -> dict:
    """``softpond compare --html`` (and ``--json``) for a passing and a failing port ->
    {"pass"|"fail": (html path, JSON report, exit code)}."""
    kit = make_kit(work)
    out = {}
    for label, broken in (("pass", None), ("fail", BROKEN_STAGE)):
        test = port_output(kit, work / f"port_{label}", broken)
        html = work / f"compare_{label}.html"
        # run in the work folder with relative paths: the report shows "kit", not a temporary path
        proc = softpond("compare", kit.name, test.name, "--html", html.name, "--json", cwd=work)
        out[label] = (html, json.loads(proc.stdout), proc.returncode)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # a folder of its own: docs/img holds exactly what scripts/make_docs.py makes (tests/test_docs.py)
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "reports"),
                    help="folder of the screenshots (default docs/img/reports)")
    args = ap.parse_args(argv)
    from softpond.tools.report import find_browser, headless

    if find_browser() is None:
        print("report_screenshots: no chromium on PATH (apt-get install chromium)", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        reports = compare_reports(Path(tmp))
        for label, (html, rep, code) in reports.items():
            expect = 0 if label == "pass" else 1
            if code != expect or rep["passed"] != (label == "pass"):
                print(f"report_screenshots: the {label}ing port exited {code}", file=sys.stderr)
                return 1
            shot = out / f"compare_{label}.png"
            headless(html, Path(tmp) / shot.name, size=WINDOW)
            from softpond.image import atomic_write_bytes

            atomic_write_bytes(shot, (Path(tmp) / shot.name).read_bytes())
            print(f"report_screenshots: {shot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
