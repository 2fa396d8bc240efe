"""What commands need ships in the package (softpond/resources.py): the spec, the examples, the
goldens and the ports are found through importlib.resources, the same in a checkout and in an
installed wheel (.ci/installed checks the wheel itself, from an empty folder)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from softpond import resources
from softpond.cli import main as cli_main
from softpond.tools import export, golden
from softpond.tools import shipped as shipped_mod

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}  # this checkout's softpond in the subprocesses


def test_nothing_in_the_package_reaches_out_of_it_through_file_parents():
    # the bug: paths built from __file__ that climb above the package's folder (src/,
    # site-packages), into a source tree an install lacks
    bad = []
    for p in sorted((ROOT / "src/softpond").rglob("*.py")):
        depth = len(p.relative_to(ROOT / "src").parts)  # parents[depth - 1] is src/ (site-packages)
        for n, line in enumerate(p.read_text().splitlines(), 1):
            for k in re.findall(r"__file__\)[^#\n]*?\.parents\[(\d+)\]", line):
                if int(k) >= depth:
                    bad.append(f"{p.relative_to(ROOT)}:{n}")
    assert not bad, bad


def test_package_data_covers_every_data_file():
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["softpond"]
    assert "data/**/*" in conf and "data/*.md" in conf
    assert resources.spec_path().is_file() and (resources.golden_dir() / "manifest.json").is_file()
    assert all(resources.port_script(n).is_file() for n in resources.PORTS)
    assert all(resources.example_path(n).is_file() for n in resources.EXAMPLES)


def test_a_kit_readme_carries_the_whole_spec():
    spec = resources.spec_path().read_text()
    text = export.spec_for_kit()
    assert len(text.splitlines()) == len(spec.splitlines())
    assert all(a == b or a == "#" + b for a, b in zip(text.splitlines(), spec.splitlines()))


def test_example_names_resolve_and_a_wrong_one_is_one_line(capsys):
    assert resources.scene_arg("example:gltf_scene") == str(resources.example_path("gltf_scene"))
    assert resources.scene_arg("x/scene.toml") == "x/scene.toml" and resources.scene_arg(None) is None
    assert cli_main(["render", "example:nope", "-o", "x.png"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "example:nope" in err and "gltf_scene" in err


def test_the_golden_cases_scenes_are_the_shipped_examples():
    for case in golden.CASES:
        if case.scene is not None:
            assert (resources.data_dir() / case.scene).is_file(), case.name


def test_examples_are_copied_out_whole_and_not_over_a_folder(tmp_path, capsys):
    assert cli_main(["examples", str(tmp_path / "ex"), "-q"]) == 0
    shipped = sorted(p.relative_to(resources.examples_dir()) for p in resources.examples_dir().rglob("*") if p.is_file())
    copied = sorted(p.relative_to(tmp_path / "ex") for p in (tmp_path / "ex").rglob("*")
                    if p.is_file() and p.name != shipped_mod.EXAMPLES_MARKER)
    assert copied == shipped and all((tmp_path / "ex" / p).read_bytes() == (resources.examples_dir() / p).read_bytes()
                                     for p in shipped)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    assert cli_main(["examples", str(tmp_path / "mine")]) == 2
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    assert cli_main(["examples"]) == 0
    assert "example:animation" in capsys.readouterr().out


def _examples(*args):
    return subprocess.run([sys.executable, "-m", "softpond", "examples", *map(str, args)], capture_output=True,
                          text=True, env=ENV, timeout=600)


def test_examples_accept_their_own_folder_and_refuse_it_once_edited(tmp_path):
    """A second `softpond examples DIR` refused the folder the first made (issue 36): a folder
    it made and nobody changed is replaced whole; once a file in it is edited or added, it is
    refused, naming the file and what to do, and left as it was."""
    ex = tmp_path / "ex"
    assert _examples(ex, "-q").returncode == 0
    first = {p.relative_to(ex): p.read_bytes() for p in ex.rglob("*") if p.is_file()}
    (ex / "gltf_scene" / "scene.toml").unlink()  # a file the marker lists, gone: not replaced either
    p = _examples(ex)
    assert p.returncode == 2 and "gltf_scene/scene.toml" in p.stderr and "name a new folder" in p.stderr, p.stderr
    (ex / "gltf_scene" / "scene.toml").write_bytes(first[Path("gltf_scene/scene.toml")])
    p = _examples(ex, "-q")  # unchanged again: replaced, the same files
    assert p.returncode == 0, p.stderr
    assert {q.relative_to(ex): q.read_bytes() for q in ex.rglob("*") if q.is_file()} == first
    assert not [q for q in tmp_path.iterdir() if q.name.endswith(".tmp")]
    scene = ex / "obj_scene" / "scene.toml"
    scene.write_text(scene.read_text() + "\n# my edit\n")
    (ex / "notes.txt").write_text("mine")
    p = _examples(ex)
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1 and "DIR:" in err[0], p.stderr
    assert "notes.txt" in err[0] and "obj_scene/scene.toml" in err[0] and "name a new folder" in err[0]
    assert "# my edit" in scene.read_text() and (ex / "notes.txt").read_text() == "mine"


def test_port_prints_its_script_and_runs_it(tmp_path):
    out = subprocess.run([sys.executable, "-m", "softpond", "port", "wgpu"], capture_output=True, text=True, check=True, env=ENV)
    assert Path(out.stdout.strip()) == resources.port_script("wgpu")
    bad = subprocess.run([sys.executable, "-m", "softpond", "port", "gl", str(tmp_path / "no_kit"), str(tmp_path / "o")],
                         capture_output=True, text=True, env=ENV)
    assert bad.returncode != 0  # the port's own exit code, for a kit that is not there


@pytest.mark.parametrize("name, package", [("gl", "moderngl"), ("wgpu", "wgpu")])
def test_a_port_without_its_package_says_what_to_install(tmp_path, name, package):
    """`softpond port NAME KIT OUT` where the port's package cannot be imported: the port's exit
    code for no device (3) and the extra to install, no traceback; the GL port run directly too."""
    scene, t, label = export.resolve_case("default", size=(40, 30))
    export.write_kit(scene, t, tmp_path / "kit", label=label)
    (tmp_path / "shim").mkdir()
    (tmp_path / "shim" / "sitecustomize.py").write_text(f"import sys\nsys.modules[{package!r}] = None  # no {package}\n")
    env = {**ENV, "PYTHONPATH": f"{tmp_path / 'shim'}{os.pathsep}{ENV['PYTHONPATH']}"}
    runs = [[sys.executable, "-m", "softpond", "port", name]]
    if name == "gl":
        runs.append([sys.executable, str(resources.port_script("gl"))])
    for head in runs:
        p = subprocess.run([*head, str(tmp_path / "kit"), str(tmp_path / "out")], capture_output=True, text=True,
                           env=env)
        assert p.returncode == 3 and "Traceback" not in p.stderr, p.stderr
        hint = f"pip install 'softpond[{name}]'" if "softpond" in head else f"pip install {package}"
        assert hint in p.stderr, p.stderr
        assert not (tmp_path / "out").exists()


def test_golden_update_does_not_rewrite_an_installs_goldens(monkeypatch, capsys):
    before = (resources.golden_dir() / "manifest.json").read_bytes()
    monkeypatch.setattr(resources, "source_tree", lambda: None)  # as from site-packages
    assert cli_main(["golden", "update", "murk"]) == 2
    assert "installed softpond" in capsys.readouterr().err
    assert (resources.golden_dir() / "manifest.json").read_bytes() == before


def test_this_checkout_is_a_source_tree():
    assert resources.source_tree() == ROOT


@pytest.mark.parametrize("kind", ["gltf_scene", "obj_scene"])
def test_a_copied_example_renders_where_it_was_copied(kind, tmp_path):
    assert cli_main(["examples", str(tmp_path / "ex"), "-q"]) == 0
    assert cli_main(["render", str(tmp_path / "ex" / kind / "scene.toml"), "--size", "32x24", "-q",
                     "-o", str(tmp_path / "x.png")]) == 0


def test_a_sweep_file_may_name_a_shipped_example(tmp_path, capsys):
    sweep = tmp_path / "s.toml"
    sweep.write_text('scene = "example:obj_scene"\n[sweep.params]\ntime = [0.0, 1.0]\nsize = ["32x24"]\n')
    assert cli_main(["sweep", str(sweep), "-o", str(tmp_path / "out"), "--dry-run"]) == 0
    assert "2 items" in capsys.readouterr().out
    sweep.write_text('scene = "example:nope"\n[sweep.params]\ntime = [0.0]\n')
    assert cli_main(["sweep", str(sweep), "-o", str(tmp_path / "out"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(sweep) in err and "scene: example:nope" in err, err
    assert cli_main(["sweep", "example:sweep", "-o", str(tmp_path / "out"), "--dry-run"]) == 0
