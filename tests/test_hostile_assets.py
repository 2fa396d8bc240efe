"""Hostile assets and the messages about them (issue 24): every file a scene names stays in the
folder of the file that names it, glTF size is capped before pygltflib parses, and the errors of
paths, keys and full disks are one escaped line naming what they are about.

Through the real command line (``cli.main`` in process; real subprocesses for the kills), as a
hostile user would: a glTF whose buffer climbs out of its folder (and ``export`` that would ship
it), absolute, ``~``, ``file:`` URIs and symbolic links out, an OBJ's ``mtllib`` and ``map_Kd``,
a sweep file's paths; 5000 nodes, 300 instances, 9000 accessors; a newline and an ESC byte in a
sweep key, a newline in ``-o``; ENOSPC in ``--stages``; ``render("x.toml")``; a data set whose
``images/`` is a link; a kill between ``--stages`` and ``-o``; the manifest's status line.
"""

from __future__ import annotations

import base64
import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import softpond
from softpond.cli import main as cli_main
from softpond.scene import SceneError, load_scene
from softpond.scene import meshfile
from softpond.tools import batch

pytest.importorskip("pygltflib")

ENV = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1])}
for _k in ("SOFTPOND_FAULT_AT", "SOFTPOND_FAULT_TRACE", "SOFTPOND_NO_EXCHANGE"):
    ENV.pop(_k, None)

POS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], np.float32)
IDX = np.array([0, 1, 2], np.uint16)
UV = np.array([[0, 1], [1, 1], [1, 0]], np.float32)  # the bytes of the "secret": valid uv floats


def data_uri(blob: bytes) -> str:
    return "data:application/octet-stream;base64," + base64.b64encode(blob).decode()


def triangle_gltf(uv_uri: str | None = None, image_uri: str | None = None, nodes: int = 1) -> dict:
    """One triangle; its uv from ``uv_uri`` (a second buffer) when given, its base-colour texture
    from ``image_uri`` when given; ``nodes`` nodes, each an instance of the mesh."""
    blob = POS.tobytes() + IDX.tobytes() + b"\0\0"
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": len(blob), "uri": data_uri(blob)}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                        {"buffer": 0, "byteOffset": 36, "byteLength": 6}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"},
                      {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "nodes": [{"mesh": 0, "translation": [float(i), 0.0, 0.0]} for i in range(nodes)],
        "scenes": [{"nodes": list(range(nodes))}],
        "scene": 0,
    }
    if uv_uri is not None:
        doc["buffers"].append({"byteLength": UV.nbytes, "uri": uv_uri})
        doc["bufferViews"].append({"buffer": 1, "byteOffset": 0, "byteLength": UV.nbytes})
        doc["accessors"].append({"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC2"})
        doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"] = 2
    if image_uri is not None:
        doc["images"] = [{"uri": image_uri}]
        doc["textures"] = [{"source": 0}]
        doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
        doc["meshes"][0]["primitives"][0]["material"] = 0
    return doc


@pytest.fixture
def tree(tmp_path):
    """tmp/private/ (files nobody handed over) and tmp/a/b/ (where the scene and its assets are)."""
    private = tmp_path / "private"
    private.mkdir()
    (private / "secret.txt").write_bytes(UV.tobytes())
    Image.new("RGB", (2, 2), (0, 255, 0)).save(private / "green.png")
    Image.new("L", (4, 4), 128).save(private / "gray.png")
    (private / "lib.mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {private / 'green.png'}\n")
    scene_dir = tmp_path / "a" / "b"
    scene_dir.mkdir(parents=True)
    return tmp_path, private, scene_dir


def scene_with_mesh(scene_dir: Path, name: str, extra: str = "") -> Path:
    p = scene_dir / "scene.toml"
    p.write_text(f'[render]\nsize = [16, 16]\n\n[[mesh]]\nfile = "{name}"\ntranslate = [0, 5, 0]\n{extra}')
    return p


def run(argv, capsys):
    capsys.readouterr()
    try:
        code = cli_main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    cap = capsys.readouterr()
    return code, cap.err.strip().splitlines()


def one_line(code, err, *needles, rc=2):
    assert code == rc, err
    lines = [ln for ln in err if ln.startswith("softpond: error: ")]
    assert len(lines) == 1 and not any("Traceback" in ln for ln in err), err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert all(c.isprintable() for c in lines[0]), repr(lines[0])
    return lines[0]


# ---------------------------------------------------------------------------- confinement


@pytest.mark.parametrize("uri, why", [
    ("../../private/secret.txt", "leads out of the folder"),
    ("%2e%2e/%2e%2e/private/secret.txt", "leads out of the folder"),  # percent-encoded dots
    ("ABSOLUTE", "an absolute path"),
    ("file:///ABSOLUTE", "a URI"),
    ("/proc/self/environ", "an absolute path"),
    ("../../../../../../../../etc/passwd", "leads out of the folder"),
])
def test_a_gltf_buffer_outside_its_folder_is_refused_by_render_and_export(tree, capsys, uri, why):
    tmp, private, scene_dir = tree
    uri = uri.replace("ABSOLUTE", str(private / "secret.txt").lstrip("/") if uri.startswith("file:")
                      else str(private / "secret.txt"))
    (scene_dir / "boat.gltf").write_text(json.dumps(triangle_gltf(uv_uri=uri)))
    scene = scene_with_mesh(scene_dir, "boat.gltf")
    line = one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys),
                    str(scene), "[[mesh]] 1 file", "boat.gltf", "buffers[1].uri", why)
    assert ("--allow-folder" in line) != (why == "a URI")  # a URI is never read; a folder can be allowed
    assert not (tmp / "out.png").exists()
    one_line(*run(["export", scene, tmp / "kit"], capsys), "buffers[1].uri", why)
    assert not (tmp / "kit").exists()  # nothing shipped


def test_the_same_asset_renders_when_its_folder_is_allowed(tree, capsys):
    tmp, private, scene_dir = tree
    (scene_dir / "boat.gltf").write_text(json.dumps(triangle_gltf(uv_uri="../../private/secret.txt")))
    scene = scene_with_mesh(scene_dir, "boat.gltf")
    with pytest.raises(SceneError, match="leads out of the folder"):
        load_scene(scene)
    s = load_scene(scene, allow=[private])  # the Python setting
    mesh = next(m for m in s.meshes if m.name == "boat")
    assert np.array_equal(mesh.attributes["uv"], UV)
    code, err = run(["render", scene, "-q", "-o", tmp / "out.png", "--allow-folder", private], capsys)
    assert code == 0, err
    assert (tmp / "out.png").is_file()
    one_line(*run(["render", scene, "-q", "-o", tmp / "o2.png", "--allow-folder", tmp / "nope"], capsys),
             "--allow-folder", "nope", "is not a folder")


def test_a_gltf_image_in_the_home_folder_or_through_a_link_is_refused(tree, capsys, monkeypatch):
    tmp, private, scene_dir = tree
    home = tmp / "home"
    (home / ".probe").mkdir(parents=True)
    Image.new("RGB", (2, 2), (0, 255, 0)).save(home / ".probe" / "green.png")
    monkeypatch.setenv("HOME", str(home))
    (scene_dir / "boat.gltf").write_text(json.dumps(triangle_gltf(image_uri="~/.probe/green.png")))
    scene = scene_with_mesh(scene_dir, "boat.gltf")
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), "images[0]", "home-folder path (~)")
    (scene_dir / "green.png").symlink_to(private / "green.png")  # a link inside the folder, pointing out
    (scene_dir / "boat.gltf").write_text(json.dumps(triangle_gltf(image_uri="green.png")))
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), "images[0]", "symbolic link")
    assert not (tmp / "out.png").exists()


def test_an_obj_mtllib_and_map_kd_outside_the_folder_are_refused(tree, capsys):
    tmp, private, scene_dir = tree
    obj = "mtllib ../../private/lib.mtl\nusemtl m\nv 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n"
    (scene_dir / "boat.obj").write_text(obj)
    scene = scene_with_mesh(scene_dir, "boat.obj")
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), "boat.obj", "line 1: mtllib",
             "leads out of the folder")
    # the library beside the OBJ, its texture absolute
    (scene_dir / "lib.mtl").write_text((private / "lib.mtl").read_text())
    (scene_dir / "boat.obj").write_text(obj.replace("../../private/lib.mtl", "lib.mtl"))
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), "lib.mtl", "map_Kd",
             "an absolute path")
    assert not (tmp / "out.png").exists()


@pytest.mark.parametrize("table, key, value, image", [
    ("terrain", "heightmap", "../../private/gray.png", "gray.png"),
    ("terrain.textures", "sand", "ABS", "green.png"),
    ("water", "bias_map", "~/gray.png", "gray.png"),
])
def test_a_scene_files_own_paths_are_confined(tree, capsys, monkeypatch, table, key, value, image):
    tmp, private, scene_dir = tree
    monkeypatch.setenv("HOME", str(private))
    value = str(private / image) if value == "ABS" else value
    scene = scene_dir / "scene.toml"
    scene.write_text(f'[{table}]\n{key} = "{value}"\n')
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), str(scene), f"[{table}] {key}",
             "refused")
    # a path typed with --set is the user's own, read where it points
    assert load_scene(None, [f"{table}.{key}={private / image}"])
    assert load_scene(scene, allow=[private])  # the folder allowed: the same key is read


def test_a_mesh_file_named_by_an_absolute_path_is_refused(tree, capsys):
    tmp, private, scene_dir = tree
    (private / "boat.gltf").write_text(json.dumps(triangle_gltf()))
    scene = scene_with_mesh(scene_dir, str(private / "boat.gltf"))
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), "[[mesh]] 1 file", "an absolute path")


def test_a_sweep_files_scene_and_paths_are_confined(tree, capsys):
    tmp, private, scene_dir = tree
    (private / "scene.toml").write_text("")
    sweep = scene_dir / "sweep.toml"
    sweep.write_text('scene = "../../private/scene.toml"\noutput = "ds"\n[sweep.params]\ntime = [0.0]\n')
    one_line(*run(["sweep", sweep, "--dry-run"], capsys), "sweep.toml: scene", "leads out of the folder")
    sweep.write_text('output = "ds"\n[sweep.params]\n"terrain.heightmap" = ["../../private/gray.png"]\n')
    one_line(*run(["sweep", sweep, "--dry-run"], capsys), "[sweep.params] terrain.heightmap: value 0",
             "leads out of the folder")
    code, err = run(["sweep", sweep, "--dry-run", "--allow-folder", private], capsys)
    assert code == 0, err


def _tree_bytes(folder: Path) -> dict[str, bytes]:
    return {str(f.relative_to(folder)): f.read_bytes() for f in sorted(folder.rglob("*")) if f.is_file()}


@pytest.mark.parametrize("output, why", [
    ("../../victim", "leads out of the folder"),
    ("ABSOLUTE", "an absolute path"),
    ("~/victim", "a home-folder path (~)"),
    ("link", "leads out of the folder"),  # a link inside the folder, pointing at the data set
    ("file:///victim", "a URI"),
])
def test_a_sweep_files_output_is_confined_to_its_folder(tree, capsys, monkeypatch, output, why):
    """A downloaded sweep file with output = "<an existing data set>" replaced the user's images,
    items and manifest. Refused in one line naming the file and the key, exit 2, before any work
    (--allow-folder, which allows reading, does not change it); -o on the command line is the
    user's own choice."""
    tmp, private, scene_dir = tree
    victim = tmp / "victim"
    code, err = run(["render", "--frames", "0:1:1", "--size", "8x8", "--workers", "0", "-q", "-o", victim], capsys)
    assert code == 0, err
    before = _tree_bytes(victim)
    monkeypatch.setenv("HOME", str(tmp))
    (scene_dir / "link").symlink_to(victim)
    output = str(victim) if output == "ABSOLUTE" else output
    sweep = scene_dir / "sweep.toml"
    sweep.write_text(f'output = "{output}"\n[sweep.params]\ntime = [0.5]\nsize = ["8x8"]\n')
    for extra in ([], ["--allow-folder", tmp]):
        line = one_line(*run(["sweep", sweep, "--workers", "0", *extra], capsys), f"{sweep}: output", why)
        assert ("-o FOLDER" in line) != (why == "a URI") and "--allow-folder" not in line  # a URI is no folder
    assert _tree_bytes(victim) == before  # not a byte of the data set changed
    assert sorted(os.listdir(scene_dir)) == ["link", "sweep.toml"]
    code, err = run(["sweep", sweep, "--workers", "0", "-q", "-o", tmp / "mine"], capsys)
    assert code == 0, err
    assert len(os.listdir(tmp / "mine" / "images")) == 1


def test_a_data_uri_is_bounded(tree, capsys, monkeypatch):
    tmp, private, scene_dir = tree
    monkeypatch.setattr(meshfile, "MAX_DATA_URI_CHARS", 64)
    (scene_dir / "boat.gltf").write_text(json.dumps(triangle_gltf()))
    one_line(*run(["render", scene_with_mesh(scene_dir, "boat.gltf"), "-q", "-o", tmp / "out.png"], capsys),
             "buffers[0].uri", "data: URI of", "more than 64")


# ---------------------------------------------------------------------------- caps before parsing


@pytest.mark.parametrize("what, edit, needle", [
    ("nodes", lambda d: d.update(nodes=[{} for _ in range(5000)]), "5000 nodes, more than 4096"),
    ("instances", lambda d: d.update(nodes=[{"mesh": 0} for _ in range(300)], scenes=[{"nodes": list(range(300))}]),
     "place 300 mesh primitives, more than the 256"),
    ("objects", lambda d: d.update(accessors=d["accessors"] * 4500), "glTF objects"),
])
def test_gltf_counts_are_capped_before_pygltflib_parses(tree, capsys, monkeypatch, what, edit, needle):
    tmp, private, scene_dir = tree
    doc = triangle_gltf()
    edit(doc)
    (scene_dir / "boat.gltf").write_text(json.dumps(doc))
    import pygltflib

    def never(*a, **k):
        raise AssertionError("pygltflib parsed a document over the caps")

    monkeypatch.setattr(pygltflib.GLTF2, "from_json", staticmethod(never))
    t0 = time.perf_counter()
    one_line(*run(["render", scene_with_mesh(scene_dir, "boat.gltf"), "-q", "-o", tmp / "out.png"], capsys),
             "boat.gltf", needle)
    assert time.perf_counter() - t0 < 10.0


def test_gltf_json_size_is_capped(tree, capsys, monkeypatch):
    tmp, private, scene_dir = tree
    monkeypatch.setattr(meshfile, "MAX_GLTF_JSON_BYTES", 200)
    (scene_dir / "boat.gltf").write_text(json.dumps(triangle_gltf()))
    one_line(*run(["render", scene_with_mesh(scene_dir, "boat.gltf"), "-q", "-o", tmp / "out.png"], capsys),
             "boat.gltf", "617 bytes, more than the 200 allowed")


def test_the_meshes_all_tables_add_are_capped(tree, capsys):
    tmp, private, scene_dir = tree
    (scene_dir / "boat.gltf").write_text(json.dumps(triangle_gltf(nodes=200)))
    scene = scene_dir / "scene.toml"
    scene.write_text('[[mesh]]\nfile = "boat.gltf"\nname = "a"\n[[mesh]]\nfile = "boat.gltf"\nname = "b"\n')
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), "[[mesh]] 2 file", "more than 256 meshes")
    groups = "".join(f"newmtl m{i}\n" for i in range(300))
    (scene_dir / "lib.mtl").write_text(groups)
    faces = "".join(f"usemtl m{i}\nf 1 2 3\n" for i in range(300))
    (scene_dir / "many.obj").write_text(f"mtllib lib.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\n{faces}")
    one_line(*run(["render", scene_with_mesh(scene_dir, "many.obj"), "-q", "-o", tmp / "out.png"], capsys),
             "many.obj", "more than 256 usemtl groups")


# ---------------------------------------------------------------------------- texture bombs


def header_only_png(path: Path, side: int = 8192) -> Path:
    """A PNG whose header claims ``side`` x ``side`` pixels (1-bit palette: a blank one would
    compress to a few hundred KB) and whose pixel data is not valid: only its header can be
    read, so a scene that uses it renders only if nothing decoded it."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", side, side, 1, 3, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"PLTE", b"\0\0\0\xff\xff\xff")
                     + chunk(b"IDAT", b"not the pixels") + chunk(b"IEND", b""))
    return path


TRIANGLE_OBJ = "v 0 0 0\nv 1 0 0\nv 1 1 0\n"


@pytest.mark.parametrize("used, extra", [("small.png", ""), ("big.png", 'material = "column"\n')],
                         ids=["unused-materials", "column-material"])
def test_an_mtl_decodes_only_the_maps_a_drawn_mesh_uses(tree, capsys, used, extra):
    """200 materials naming one 8192² PNG: only the map of a group that is drawn textured is
    read and decoded (it was every map of every material: 16 of them took 93 s and 4 GB)."""
    tmp, private, scene_dir = tree
    header_only_png(scene_dir / "big.png")
    Image.new("RGB", (4, 4), (200, 30, 30)).save(scene_dir / "small.png")
    mtl = "".join(f"newmtl m{i}\nKd 1 1 1\nmap_Kd big.png\n" for i in range(200))
    (scene_dir / "bomb.mtl").write_text(mtl + f"newmtl used\nmap_Kd {used}\n")
    (scene_dir / "bomb.obj").write_text(f"mtllib bomb.mtl\n{TRIANGLE_OBJ}usemtl used\nf 1 2 3\n")
    t0 = time.perf_counter()
    code, err = run(["render", scene_with_mesh(scene_dir, "bomb.obj", extra), "-q", "-o", tmp / "out.png"], capsys)
    assert code == 0, err
    assert time.perf_counter() - t0 < 20.0 and (tmp / "out.png").is_file()


def _obj_groups(scene_dir: Path, n: int, image: str) -> str:
    """An OBJ of ``n`` usemtl groups, each a material whose map_Kd is ``image``: ``n`` textures."""
    (scene_dir / "lib.mtl").write_text("".join(f"newmtl m{i}\nmap_Kd {image}\n" for i in range(n)))
    faces = "".join(f"usemtl m{i}\nf 1 2 3\n" for i in range(n))
    (scene_dir / "groups.obj").write_text(f"mtllib lib.mtl\n{TRIANGLE_OBJ}{faces}")
    return "groups.obj"


def _gltf_images(scene_dir: Path, n: int) -> str:
    """A glTF of ``n`` primitives, each textured by its own data: URI image of 8192² pixels."""
    big = header_only_png(scene_dir / "big.png").read_bytes()
    doc = triangle_gltf()
    doc["images"] = [{"uri": "data:image/png;base64," + base64.b64encode(big).decode()} for _ in range(n)]
    doc["textures"] = [{"source": i} for i in range(n)]
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": i}}} for i in range(n)]
    doc["meshes"][0]["primitives"] = [{"attributes": {"POSITION": 0}, "indices": 1, "material": i} for i in range(n)]
    (scene_dir / "bomb.gltf").write_text(json.dumps(doc))
    return "bomb.gltf"


@pytest.mark.parametrize("case", ["gltf-data-uris", "obj-one-map-five-groups", "texture-key-five-groups"])
def test_textures_over_the_scene_limit_are_refused_before_any_is_decoded(tree, capsys, case):
    """A glTF with 12 data: URI images of 8192² (it died with ArrayMemoryError), five groups
    of an OBJ textured by one such file (each mesh its own texture), a [[mesh]] texture over five
    parts: over MAX_SCENE_TEXELS (four such images), counted from the headers, refused in one
    line naming the file and the limit, exit 2, before any pixel is decoded (the pixel data of
    these PNGs is not valid: a decode would be another error)."""
    tmp, private, scene_dir = tree
    header_only_png(scene_dir / "big.png")
    extra = ""
    if case == "gltf-data-uris":
        mesh, needles = _gltf_images(scene_dir, 12), ["bomb.gltf", "images[4]"]
    elif case == "obj-one-map-five-groups":
        mesh, needles = _obj_groups(scene_dir, 5, "big.png"), ["lib.mtl", "big.png", "map_Kd"]
    else:
        Image.new("RGB", (4, 4), (200, 30, 30)).save(scene_dir / "small.png")
        mesh, needles, extra = _obj_groups(scene_dir, 5, "small.png"), ["[[mesh]] 1 texture", "big.png"], \
            'texture = "big.png"\n'
    t0 = time.perf_counter()
    line = one_line(*run(["render", scene_with_mesh(scene_dir, mesh, extra), "-q", "-o", tmp / "out.png"], capsys),
                    *needles, "8192x8192", f"more than the {4 * 8192 * 8192}", "MAX_SCENE_TEXELS")
    assert "not a readable image" not in line
    assert time.perf_counter() - t0 < 10.0 and not (tmp / "out.png").exists()


def test_the_scene_limit_counts_every_image_the_scene_decodes(tree, capsys, monkeypatch):
    """Terrain textures, the bias map and mesh textures share one limit (a lower one here, as a
    user of the Python API could set files.MAX_SCENE_TEXELS); within it the scene renders."""
    from softpond.scene import files

    tmp, private, scene_dir = tree
    monkeypatch.setattr(files, "MAX_SCENE_TEXELS", 3 * 64 * 64, raising=False)
    for name in ("a", "b", "c", "d"):
        Image.new("RGB", (64, 64), (10, 200, 10)).save(scene_dir / f"{name}.png")
    Image.new("L", (64, 64), 128).save(scene_dir / "bias.png")
    scene = scene_dir / "scene.toml"
    scene.write_text('[render]\nsize = [16, 16]\n[terrain.textures]\nsand = "a.png"\ngrass = "b.png"\n'
                     '[water]\nbias_map = "bias.png"\n')
    code, err = run(["render", scene, "-q", "-o", tmp / "out.png"], capsys)
    assert code == 0, err
    scene.write_text(scene.read_text() + '[[mesh]]\nfile = "groups.obj"\n')
    _obj_groups(scene_dir, 1, "c.png")
    one_line(*run(["render", scene, "-q", "-o", tmp / "out.png"], capsys), "[[mesh]] 1 file", "c.png",
             f"more than the {3 * 64 * 64}")


# ---------------------------------------------------------------------------- messages


@pytest.mark.parametrize("key, shown", [("water.h\neight", "water.h\\neight"), ("water.\x1b[31mred", "\\x1b[31mred")])
def test_a_sweep_key_with_control_characters_is_shown_escaped_and_whole(tmp_path, capsys, key, shown):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'output = "ds"\n[sweep.params]\n{json.dumps(key)} = [1.0]\n')
    line = one_line(*run(["sweep", sweep, "--dry-run"], capsys), shown)
    assert "\x1b" not in line and "\n" not in line


def test_an_output_path_with_a_newline_is_named_escaped(tmp_path, capsys):
    line = one_line(*run(["render", "-q", "-o", f"{tmp_path}/bad\ndir/x.png"], capsys), "-o", "bad\\ndir")
    assert "x.png" in line


def test_render_of_a_path_or_a_wrong_type_is_a_type_error_naming_scene(tmp_path):
    for bad in ("x.toml", tmp_path / "x.toml", 5, {"camera": {}}):
        with pytest.raises(TypeError, match="render: scene must be a softpond.scene.Scene"):
            softpond.render(bad)
    with pytest.raises(TypeError, match="load_scene"):
        softpond.render("x.toml")


def test_enospc_in_stages_writes_nothing_and_names_the_file(tmp_path, capsys, monkeypatch):
    """A full disk while the stage set is written (os.write's ENOSPC, raised where it is raised):
    no PNG, no stage folder, one line naming the file being written."""
    from softpond import outputs

    real = outputs._write_fd
    calls = []

    def full(fd, data):
        calls.append(len(data))
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)

    monkeypatch.setattr(outputs, "_write_fd", full)
    line = one_line(*run(["render", "-q", "--size", "16x16", "-o", tmp_path / "out.png", "--stages",
                          tmp_path / "st"], capsys), "No space left on device", str(tmp_path / "st"))
    assert "[Errno" not in line
    assert not (tmp_path / "out.png").exists() and not (tmp_path / "st").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def _stage_run(tmp_path, fault=None, trace=False):
    env = dict(ENV)
    if fault is not None:
        env["SOFTPOND_FAULT_AT"] = str(fault)
    if trace:
        env["SOFTPOND_FAULT_TRACE"] = "1"
    return subprocess.run([sys.executable, "-m", "softpond", "render", "-q", "--size", "16x16", "--time", "1.5",
                           "-o", str(tmp_path / "out.png"), "--stages", str(tmp_path / "st")],
                          env=env, capture_output=True, text=True, timeout=300)


def test_a_kill_between_the_stage_set_and_the_png_never_leaves_a_new_png_with_old_stages(tmp_path):
    """``render -o out.png --stages st``: the set is switched first, -o last, so at every kill a
    new out.png has its new stages (the pair is not one step: new stages with the old PNG may be)."""
    first = subprocess.run([sys.executable, "-m", "softpond", "render", "-q", "--size", "16x16", "-o",
                            str(tmp_path / "out.png"), "--stages", str(tmp_path / "st")],
                           env=ENV, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    old_png, old_final = (tmp_path / "out.png").read_bytes(), np.load(tmp_path / "st" / "final.npy")
    steps = [ln.split(": ", 2)[2] for ln in _stage_run(tmp_path, trace=True).stderr.splitlines()
             if ln.startswith("softpond-fault:")]
    new_png, new_final = (tmp_path / "out.png").read_bytes(), np.load(tmp_path / "st" / "final.npy")
    assert new_png != old_png and not np.array_equal(new_final, old_final)
    picks = [i for i, s in enumerate(steps) if s in ("switch st", "write out.png", "rename out.png")]
    assert len(picks) == 3, steps
    for i in picks:
        # back to the old pair, then kill the new run at step i
        assert subprocess.run([sys.executable, "-m", "softpond", "render", "-q", "--size", "16x16", "-o",
                               str(tmp_path / "out.png"), "--stages", str(tmp_path / "st")],
                              env=ENV, capture_output=True, timeout=300).returncode == 0
        p = _stage_run(tmp_path, fault=i)
        assert p.returncode == -9, (steps[i], p.stderr)
        png_new = (tmp_path / "out.png").read_bytes() == new_png
        stages_new = np.array_equal(np.load(tmp_path / "st" / "final.npy"), new_final)
        assert stages_new or not png_new, f"killed at {steps[i]}: a new out.png with the old stages"


# ---------------------------------------------------------------------------- data sets


def test_a_data_set_whose_images_folder_is_a_link_is_refused(tmp_path, capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    ds = tmp_path / "ds"
    args = ["render", "--frames", "0:1:1", "--size", "8x8", "--workers", "0", "-q", "-o", ds]
    assert run(args, capsys)[0] == 0
    os.rename(ds / "images", tmp_path / "moved")
    (ds / "images").symlink_to(elsewhere)
    one_line(*run(args, capsys), "images", "symbolic link")
    assert list(elsewhere.iterdir()) == []  # nothing written through the link


def test_the_manifest_says_how_many_items_it_covers(tmp_path, capsys):
    ds = tmp_path / "ds"
    assert run(["render", "--frames", "0:1.5:0.5", "--size", "8x8", "--workers", "0", "-q", "-o", ds], capsys)[0] == 0
    first = (ds / "manifest.csv").read_text().splitlines()[0]
    assert first.startswith("# softpond-manifest/1 items=3 of=3 state=ended"), first
    status, rows = batch.read_manifest(ds / "manifest.csv")
    assert status["items"] == len(rows) == 3 and status["of"] == 3
    # a manifest written while the run goes says so, and how far it is
    items = [batch.make_item(i, {"time": t}, None, None, [], t, (8, 8), False) for i, t in enumerate((0.0, 0.5, 1.0))]
    d = batch.Dataset(ds, str(ds))
    recs = {it.index: d.record(it) for it in items[:2]}
    assert all(recs.values())
    d.write_manifest(items, recs, ["time"], ended=False)
    status, rows = batch.read_manifest(ds / "manifest.csv")
    assert (status["items"], status["of"], status["state"], len(rows)) == (2, 3, "running", 2)
