"""``softpond port-lint`` (softpond/tools/portlint.py): the bugs llvmpipe and lavapipe cannot show,
found in a port's source. Each rule is broken on purpose in a small port of files, and the
shipped reference ports pass."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from softpond import resources
from softpond.cli import main as cli_main
from softpond.tools import portlint

ROOT = Path(__file__).resolve().parents[1]


def softpond(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    return subprocess.run([sys.executable, "-m", "softpond", *map(str, args)], capture_output=True, text=True,
                          env=env, cwd=cwd)


def port_of(tmp_path, files: dict[str, str]) -> Path:
    root = tmp_path / "port"
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def findings(root) -> list[tuple[str, int, str]]:
    return [(f.path, f.line, f.rule) for f in portlint.lint(portlint.read_sources(Path(root)))]


VERT = "#version 330\nuniform vec4 u_plane;\nvoid main() {\n    gl_ClipDistance[0] = dot(u_plane, gl_Position);\n}\n"


@pytest.mark.parametrize("name", sorted(resources.PORTS))
def test_the_shipped_ports_have_no_error(name, capsys):
    assert cli_main(["port-lint", name]) == 0
    err = capsys.readouterr().err
    assert ", 0 errors," in err and err.rstrip().endswith("passes")


def test_a_gl_port_that_never_enables_the_clip_distance_fails(tmp_path):
    """The shipped GL port with its glEnable(GL_CLIP_DISTANCE0) taken out: llvmpipe still clips
    (tests/test_gl_port.py), port-lint names the shader line that writes the distance."""
    port = tmp_path / "gl"
    shutil.copytree(resources.port_script("gl").parent, port, ignore=shutil.ignore_patterns("__pycache__"))
    src = (port / "render.py").read_text()
    enable = "            self.ctx.enable_direct(CLIP_DISTANCE0)\n"
    assert src.count(enable) == 1
    (port / "render.py").write_text(src.replace(enable, "            pass\n"))
    line = next(k for k, text in enumerate((port / "scene.vert").read_text().splitlines(), 1) if "gl_ClipDistance[0] =" in text)
    assert ("scene.vert", line, "clip-distance-enable") in findings(port)
    proc = softpond("port-lint", port, "--json")
    assert proc.returncode == 1, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["exit_code"] == 1 and rep["counts"]["error"] == 1
    assert [f["rule"] for f in rep["findings"] if f["severity"] == "error"] == ["clip-distance-enable"]


@pytest.mark.parametrize("host, enabled", [
    ("glEnable(GL_CLIP_DISTANCE0);\n", True),
    ("gl.enable(this.clipExt.CLIP_DISTANCE0_WEBGL);\n", True),
    ("ctx.enable_direct(0x3000)\n", True),
    ("// glEnable(GL_CLIP_DISTANCE0);\n", False),  # a comment enables nothing
    ("const GL_CLIP_DISTANCE0 = 0x3000;\n", False),  # naming it is not enabling it
])
def test_the_clip_distance_enable_is_looked_for_in_the_host_code(tmp_path, host, enabled):
    root = port_of(tmp_path, {"scene.vert": VERT, "main.c" if host.endswith(";\n") else "port.py": host})
    assert (("scene.vert", 4, "clip-distance-enable") in findings(root)) is not enabled


def test_each_rule_fires_on_code_and_never_on_a_comment(tmp_path):
    root = port_of(tmp_path, {
        "water.frag": "#version 450\nprecision mediump float;\n// dFdxFine(uv) in a comment\n"
                      "void main() { vec2 a = dFdxFine(uv); vec2 b = dFdx(uv); }\n",
        "water.wgsl": "enable f16;\n/* dpdxFine(uv) */\nfn f() { let d = dpdxCoarse(uv); let e = dpdy(uv); }\n",
        "page.js": "// precision lowp float;\nconst head = 'precision lowp float;\\n';\ngl.generateMipmap(gl.TEXTURE_2D);\n",
        "render.py": '"""glGenerateMipmap is never called (a docstring)."""\n# vkQueueSubmit in a comment\n'
                     "tex.build_mipmaps()  # portlint: allow gpu-mips\nvkQueueSubmit(queue)\n",
        "shade.hlsl": "half4 main() : SV_Target { return ddx_fine(uv).xyxy; }\n",
    })
    assert findings(root) == [
        ("page.js", 2, "half-precision"), ("page.js", 3, "gpu-mips"),
        ("render.py", 4, "sync-validation"),
        ("shade.hlsl", 1, "fine-derivatives"), ("shade.hlsl", 1, "half-precision"),
        ("water.frag", 2, "half-precision"), ("water.frag", 4, "derivative-precision"), ("water.frag", 4, "fine-derivatives"),
        ("water.wgsl", 1, "half-precision"), ("water.wgsl", 3, "derivative-precision"),
    ]


def test_warnings_and_notes_pass_unless_strict(tmp_path):
    root = port_of(tmp_path, {"lod.glsl": "float f() { return dFdx(u); }\n", "vk.c": "vkQueueSubmit(q, 1, &s, f);\n"})
    ok = softpond("port-lint", root)
    assert ok.returncode == 0 and "0 errors, 1 warnings, 1 notes: passes" in ok.stderr, ok.stderr
    strict = softpond("port-lint", root, "--strict")
    assert strict.returncode == 1 and "fails (--strict: warnings fail)" in strict.stderr, strict.stderr
    excluded = softpond("port-lint", root, "--strict", "--exclude", "*.glsl")
    assert excluded.returncode == 0 and "1 files (0 shaders)" in excluded.stderr, excluded.stderr


@pytest.mark.parametrize("make, expect", [
    (lambda d: d / "missing", "PORT_DIR: {d}/missing: no such folder"),
    (lambda d: (d / "a.txt").write_text("x") and d / "a.txt", "PORT_DIR: {d}/a.txt: not a folder"),
    (lambda d: (d / "empty").mkdir() or d / "empty", "no shader or host source in it"),
    (lambda d: (d / "bin").mkdir() or (d / "bin" / "x.frag").write_bytes(b"void main() {}\xff\xfe") and d / "bin",
     "{d}/bin/x.frag: not UTF-8 text"),
])
def test_bad_input_is_exit_2_naming_it_before_any_judgement(tmp_path, make, expect):
    target = make(tmp_path)
    proc = softpond("port-lint", target)
    assert proc.returncode == 2 and proc.stdout == "", proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("softpond: error: ") and expect.format(d=tmp_path) in lines[0]
