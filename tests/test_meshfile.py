"""Mesh files in scene files ([[mesh]], scene/meshfile.py, scene/usermeshes.py): what they read,
the conversion to softpond's conventions, and hostile files (one SceneError line naming the file)."""

from __future__ import annotations

import base64
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softpond import linalg, resources
from softpond.scene import SceneError, load_scene
from softpond.scene import meshfile
from softpond.scene.mesh import face_normals
from softpond.scene.meshfile import place, read_mesh_file

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("pygltflib")

# One quad in the x-y plane of a right-handed file, counter-clockwise seen from +z (its front).
QUAD_POS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
QUAD_IDX = np.array([0, 1, 2, 0, 2, 3], np.uint16)
QUAD_UV = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)


def gltf_doc(pos=QUAD_POS, idx=QUAD_IDX, node=None, **accessor_changes) -> dict:
    """A .gltf document of one quad, its buffer a data: URI; ``accessor_changes`` edit the
    POSITION accessor (``count=...``) to make it lie."""
    blob = pos.tobytes() + idx.tobytes() + QUAD_UV.tobytes()
    n_pos, n_idx = len(pos.tobytes()), len(idx.tobytes())
    doc = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64,"
                     + base64.b64encode(blob).decode()}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": n_pos},
                        {"buffer": 0, "byteOffset": n_pos, "byteLength": n_idx},
                        {"buffer": 0, "byteOffset": n_pos + n_idx, "byteLength": len(QUAD_UV.tobytes())}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3", **accessor_changes},
                      {"bufferView": 1, "componentType": 5123, "count": len(idx), "type": "SCALAR"},
                      {"bufferView": 2, "componentType": 5126, "count": len(QUAD_UV), "type": "VEC2"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 2}, "indices": 1}]}],
        "nodes": [{"mesh": 0, **(node or {})}],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    }
    return doc


def write_gltf(tmp_path, doc, name="m.gltf") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def glb_bytes(doc: dict, binary: bytes) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def one_line_error(path, match: str) -> str:
    with pytest.raises(SceneError) as e:
        read_mesh_file(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    assert match in msg, msg
    return msg


# --------------------------------------------------------------------------- reading and converting


def test_a_right_handed_counter_clockwise_quad_becomes_a_clockwise_front_face(tmp_path):
    (part,) = read_mesh_file(write_gltf(tmp_path, gltf_doc()))
    pos, idx, normal, uv = place(part, linalg.identity(), "test")
    assert np.array_equal(pos, QUAD_POS * np.float32([1, 1, -1]))  # z negated
    # front (+z in the file) is -z in softpond; softpond's front rule: cross(p1-p0, p2-p0) points out
    fn = face_normals(pos, idx)
    assert (fn[:, 2] < 0).all() and np.allclose(normal, [0, 0, -1])
    assert np.array_equal(uv, QUAD_UV)  # glTF uv are softpond's orientation (v down)


def test_node_trs_matches_its_matrix_and_a_mirroring_node_keeps_front_faces(tmp_path):
    from softpond import detmath

    h = 0.3
    s, c = float(detmath.sin(h)), float(detmath.cos(h))
    trs = {"translation": [1.0, 2.0, 3.0], "rotation": [0.0, s, 0.0, c], "scale": [2.0, 1.0, 0.5]}
    (a,) = read_mesh_file(write_gltf(tmp_path, gltf_doc(node=trs), "trs.gltf"))
    # the same transform as a column-major matrix: T R S
    rot = np.array([[1 - 2 * s * s, 0, 2 * s * c], [0, 1, 0], [-2 * s * c, 0, 1 - 2 * s * s]])
    m = np.eye(4)
    m[:3, :3] = rot * np.array([2.0, 1.0, 0.5])
    m[:3, 3] = [1.0, 2.0, 3.0]
    (b,) = read_mesh_file(write_gltf(tmp_path, gltf_doc(node={"matrix": m.T.ravel().tolist()}), "mat.gltf"))
    pa, pb = (place(p, linalg.identity(), "t")[0] for p in (a, b))
    assert np.allclose(pa, pb, atol=1e-6)
    (mirror,) = read_mesh_file(write_gltf(tmp_path, gltf_doc(node={"scale": [-1.0, 1.0, 1.0]}), "mirror.gltf"))
    pos, idx, normal, _ = place(mirror, linalg.identity(), "t")
    fn = face_normals(pos, idx)  # a mirroring node reverses the winding (glTF): still out of the front
    assert ((fn * normal[idx[:, 0]].astype(np.float64)).sum(axis=1) > 0).all()


def test_obj_and_gltf_of_the_same_quad_load_the_same(tmp_path):
    obj = tmp_path / "q.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 -1/-1\n")
    (o,) = read_mesh_file(obj)
    (g,) = read_mesh_file(write_gltf(tmp_path, gltf_doc()))
    po, io_, _, uo = place(o, linalg.identity(), "o")
    pg, ig, _, ug = place(g, linalg.identity(), "g")
    assert np.array_equal(po, pg) and np.array_equal(io_, ig)
    assert np.array_equal(uo, ug)  # OBJ's v up is flipped to softpond's v down


def test_an_obj_without_texture_coordinates_has_zero_uv_of_two_columns(tmp_path):
    """A file with no ``vt`` line gave uv of shape (N, 1) (a scalar broadcast against the mask),
    so the textured kernel read its second uv column past the attribute table, and the frame
    depended on whatever lay there (the reference then failed with a KeyError)."""
    obj = tmp_path / "q.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    (part,) = read_mesh_file(obj)
    assert part.uv.shape == (4, 2) and not part.uv.any()
    assert place(part, linalg.identity(), "q")[3].shape == (4, 2)


def test_the_examples_are_what_the_script_makes():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import make_examples
    finally:
        sys.path.pop(0)
    assert make_examples.stale() == []


def test_the_gltf_example_shows_its_meshes_and_their_reflections():
    from softpond import render

    scene = load_scene(resources.example_path("gltf_scene"))
    names = [m.name for m in scene.meshes]
    assert "terrain" not in names and "columns" not in names and names[-2:] == ["sky", "water"]
    assert all(m.material == "textured" and m.texture in scene.textures for m in scene.meshes[:-2])
    frame = render(scene, time=1.0, size=(160, 120))
    for pass_name in ("main", "reflection"):
        result = frame.passes[pass_name]
        ids = result.vis.tri_id
        boat = next(m for m in scene.meshes if "hull" in m.name or m.name.startswith("cove.1"))
        lo = result.offsets[boat.name]
        assert ((ids >= lo) & (ids < lo + len(boat.indices))).any(), pass_name  # the boat, and its mirror image


# --------------------------------------------------------------------------- hostile files


def test_billions_of_claimed_vertices_are_refused_before_reading(tmp_path):
    one_line_error(write_gltf(tmp_path, gltf_doc(count=4_000_000_000)), "count")


def test_a_count_its_buffer_view_cannot_hold_is_refused(tmp_path):
    one_line_error(write_gltf(tmp_path, gltf_doc(count=1000)), "needs")


def test_an_index_out_of_range_is_refused(tmp_path):
    one_line_error(write_gltf(tmp_path, gltf_doc(idx=np.array([0, 1, 9, 0, 2, 3], np.uint16))), "out of range")


def test_a_nan_position_is_refused(tmp_path):
    pos = QUAD_POS.copy()
    pos[2, 1] = np.nan
    one_line_error(write_gltf(tmp_path, gltf_doc(pos=pos)), "NaN")


def test_a_missing_buffer_file_is_refused(tmp_path):
    doc = gltf_doc()
    doc["buffers"][0]["uri"] = "missing.bin"
    msg = one_line_error(write_gltf(tmp_path, doc), "not found")
    assert "missing.bin" in msg


def test_a_data_uri_that_is_not_base64_is_refused(tmp_path):
    doc = gltf_doc()
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64,@@not base64@@"
    one_line_error(write_gltf(tmp_path, doc), "base64")


def test_a_node_cycle_is_refused(tmp_path):
    doc = gltf_doc(node={"children": [1]})
    doc["nodes"].append({"children": [0]})
    one_line_error(write_gltf(tmp_path, doc), "reached twice")


def test_truncated_and_lying_glb_files_are_refused(tmp_path):
    doc = gltf_doc()
    blob = base64.b64decode(doc["buffers"][0].pop("uri").split(",", 1)[1])
    good = glb_bytes(doc, blob)
    ok = tmp_path / "ok.glb"
    ok.write_bytes(good)
    assert len(read_mesh_file(ok)) == 1
    cut = tmp_path / "cut.glb"
    cut.write_bytes(good[: len(good) // 2])
    one_line_error(cut, "truncated")
    lying = bytearray(good)
    js_len = struct.unpack("<I", good[12:16])[0]
    lying[20 + js_len:24 + js_len] = struct.pack("<I", 1 << 31)  # the BIN chunk claims 2 GiB
    lie = tmp_path / "lie.glb"
    lie.write_bytes(bytes(lying))
    one_line_error(lie, "claims")
    one_line_error(write_gltf(tmp_path, {"asset": {"version": "2.0"}, "accessors": 7}), "not a glTF document")


def test_a_fifo_as_mesh_file_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.obj"
    os.mkfifo(fifo)
    one_line_error(fifo, "FIFO")


@pytest.mark.parametrize("face, match", [("f 0 1 2", "index 0"), ("f 1 2 7", "out of range"),
                                         ("f 1 2 1000000000000", "out of range"), ("f 1 2", "at least 3")])
def test_bad_obj_faces_are_refused(tmp_path, face, match):
    p = tmp_path / "bad.obj"
    p.write_text(f"v 0 0 0\nv 1 0 0\nv 0 1 0\n{face}\n")
    one_line_error(p, match)


def test_an_obj_nan_vertex_is_refused(tmp_path):
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    one_line_error(p, "NaN")


def test_without_pygltflib_the_error_names_the_file_and_the_extra(tmp_path, monkeypatch):
    monkeypatch.setattr(meshfile, "_pygltflib", lambda: None)
    one_line_error(write_gltf(tmp_path, gltf_doc()), "softpond[gltf]")


def test_scene_file_errors_name_the_table_and_the_cli_exits_2(tmp_path):
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n")
    (tmp_path / "scene.toml").write_text('[[mesh]]\nfile = "good.obj"\n\n[[mesh]]\nfile = "bad.obj"\n')
    (tmp_path / "good.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SceneError, match=r"scene\.toml: \[\[mesh\]\] 2 file: .*bad\.obj: line 4"):
        load_scene(tmp_path / "scene.toml")
    (tmp_path / "dup.toml").write_text('[[mesh]]\nfile = "good.obj"\nname = "sky"\n')
    with pytest.raises(SceneError, match=r"\[\[mesh\]\] 1 name: 'sky' is taken"):
        load_scene(tmp_path / "dup.toml")
    (tmp_path / "key.toml").write_text('[[mesh]]\nfile = "good.obj"\nscale = 0\n')
    with pytest.raises(SceneError, match=r"\[\[mesh\]\] 1 scale: expected a number > 0"):
        load_scene(tmp_path / "key.toml")
    out = tmp_path / "x.png"
    r = subprocess.run([sys.executable, "-m", "softpond", "render", str(tmp_path / "scene.toml"), "-o", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bad.obj" in lines[0] and "index 0" in lines[0], r.stderr
    assert not out.exists()


def test_a_water_mesh_replaces_the_grid_and_must_lie_on_the_plane(tmp_path):
    # a 2 x 2 quad in the file's x-z plane, facing up (+y): counter-clockwise from above in the file
    (tmp_path / "pond.obj").write_text("v -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\nf 1 4 3 2\n")
    (tmp_path / "w.toml").write_text('[water]\nheight = 2.0\n\n[[mesh]]\nfile = "pond.obj"\nwater = true\n'
                                     'scale = 30\ntranslate = [0, 2, 0]\n')
    scene = load_scene(tmp_path / "w.toml")
    (water,) = [m for m in scene.meshes if m.material == "water"]
    assert water.name == "pond" and len(water.indices) == 2
    assert (water.positions[:, 1] == np.float32(2.0)).all() and water.attributes["uv"].min() == 0.0
    (tmp_path / "off.toml").write_text('[[mesh]]\nfile = "pond.obj"\nwater = true\n')  # at y = 0, water at 2
    with pytest.raises(SceneError, match="must lie on the water plane"):
        load_scene(tmp_path / "off.toml")
    # render() overrides that rebuild the grid cannot silently replace the file's water mesh
    import softpond

    for key, value in (("height", 3.0), ("grid", (8, 8)), ("spacing", 2.0)):
        with pytest.raises(ValueError, match=f"override {key} .*mesh 'pond' of the scene file"):
            softpond.render(scene, size=(16, 16), **{key: value})
    frame = softpond.render(scene, size=(16, 16), murk=0.2)  # the other water settings apply
    assert frame["water_mask"].sum() > 0
