#!/usr/bin/env python
"""Write the example scenes under src/softpond/data/examples/ (shipped in the package) (their meshes and textures are made here, from NumPy).

    python scripts/make_examples.py [--check]

- ``examples/gltf_scene/``: a scene of its own (no terrain, no columns: ``[objects] terrain =
  false``): ``cove.glb``, a glTF 2.0 binary written with pygltflib, holds a sandy basin with
  grassy banks, a red boat (a node with a rotation quaternion and a non-uniform scale) and a
  wooden pier (a node whose children are the deck and the posts), with their base-colour
  textures embedded as PNG; the water is the [water] grid.
- ``examples/obj_scene/``: the default pond with a lighthouse from ``lighthouse.obj`` (quads, an
  octagonal cap fanned into triangles, negative indices, ``mtllib``/``usemtl`` with ``map_Kd``
  ``stripes.png``), placed twice: once textured, once smaller in the columns' stone.

The meshes are built in softpond's left-handed world with its clockwise front faces (with
``softpond.scene.mesh``'s builders) and written as a right-handed tool writes them: z negated,
windings reversed, v of OBJ's ``vt`` flipped (docs/conventions.md, "Mesh files"); loading them
back gives the built meshes. Everything is computed with +, -, *, / and softpond's deterministic
noise and trigonometry, so the files are the same on every machine up to the PNG encoder's
zlib; ``--check`` (and tests/test_meshfile.py) compares what the files decode to with what this
script builds: the text files byte for byte, the meshes and images value for value.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "src" / "softpond" / "data" / "examples"  # the checkout's: this script writes them


def _png(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG", compress_level=9)
    return buf.getvalue()


def _u8(a: np.ndarray) -> np.ndarray:
    return (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _mix(dark, light, t) -> np.ndarray:
    dark, light = np.asarray(dark, np.float64), np.asarray(light, np.float64)
    return dark + (light - dark) * t[..., None]


def _smooth(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# --------------------------------------------------------------------------- textures


def ground_texture(n: int = 256) -> np.ndarray:
    """Sand in the middle (the basin floor), grass towards the edges, mottled by fBm."""
    from softpond.scene.noise import fbm_image

    g = np.clip(fbm_image(n, n, 16, 11, 5) * 0.5 + 0.5, 0.0, 1.0)
    c = (np.arange(n, dtype=np.float64) + 0.5) * (2.0 / n) - 1.0
    r = np.sqrt(c[None, :] * c[None, :] + c[:, None] * c[:, None])
    sand = _mix((0.60, 0.53, 0.37), (0.84, 0.77, 0.58), g)
    grass = _mix((0.16, 0.30, 0.09), (0.40, 0.55, 0.21), g)
    return _u8(sand + (grass - sand) * _smooth(0.62, 0.72, r + 0.08 * g)[..., None])


def wood_texture(n: int = 128) -> np.ndarray:
    """Planks along u: 8 boards with dark seams and fBm grain."""
    from softpond.scene.noise import fbm_image

    g = np.clip(fbm_image(n, n, 8, 23, 4) * 0.5 + 0.5, 0.0, 1.0)
    v = (np.arange(n, dtype=np.float64) + 0.5) / n * 8.0
    seam = _smooth(0.0, 0.08, np.abs(v - np.floor(v + 0.5)))[:, None] * np.ones((1, n))
    wood = _mix((0.36, 0.23, 0.12), (0.62, 0.45, 0.27), g)
    return _u8(wood * (0.55 + 0.45 * seam)[..., None])


def stripes_texture(n: int = 64) -> np.ndarray:
    """Red and white bands along v (4 of each), for the lighthouse."""
    v = (np.arange(n) * 8) // n
    band = (v % 2 == 0).astype(np.float64)[:, None] * np.ones((1, n))
    return _u8(_mix((0.72, 0.12, 0.10), (0.93, 0.92, 0.88), band))


# --------------------------------------------------------------------------- meshes (softpond world)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An axis-aligned box: 24 vertices (flat normals), 12 triangles clockwise from outside."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    pos, nrm, uv, tris = [], [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a, b = [k for k in range(3) if k != axis]
            quad = []
            for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = np.where(np.arange(3) == axis, hi if sign > 0 else lo, 0.0)
                p[a] = hi[a] if du else lo[a]
                p[b] = hi[b] if dv else lo[b]
                quad.append(p)
                uv.append((du * (hi[a] - lo[a]) / 2.0, dv * (hi[b] - lo[b]) / 2.0))
            n = np.zeros(3)
            n[axis] = sign
            k = len(pos)
            pos += quad
            nrm += [n] * 4
            t = [(k, k + 1, k + 2), (k, k + 2, k + 3)]
            e1, e2 = quad[1] - quad[0], quad[2] - quad[0]
            cr = np.array([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]])
            if (cr * n).sum() < 0.0:  # clockwise from outside: cross(p1 - p0, p2 - p0) points out
                t = [(i, k2, j) for i, j, k2 in t]
            tris += t
    return np.array(pos), np.array(tris, np.int64), np.array(nrm), np.array(uv)


def _prism(sides, r0, r1, y0, y1):
    from softpond.scene.mesh import prism_mesh

    m = prism_mesh((0.0, 0.0), r0, y0, y1, sides=sides, top_radius=r1)
    return (m.positions.astype(np.float64), m.indices.astype(np.int64), m.attributes["normal"].astype(np.float64),
            m.attributes["uv"].astype(np.float64))


def _ground():
    from softpond.scene.mesh import grid_mesh
    from softpond.scene.noise import fbm_image

    n, half = 41, 80.0
    i = np.arange(n, dtype=np.float64) * (2.0 * half / (n - 1)) - half
    r = np.sqrt(i[None, :] * i[None, :] + i[:, None] * i[:, None])
    bumps = fbm_image(n, n, 8, 5, 3).astype(np.float64)
    heights = -3.0 + 7.5 * _smooth(34.0, 62.0, r) + 0.6 * bumps + 2.5 * _smooth(60.0, 80.0, r) * bumps
    m = grid_mesh(n, n, -half, -half, 2.0 * half / (n - 1), 2.0 * half / (n - 1), heights)
    return (m.positions.astype(np.float64), m.indices.astype(np.int64), m.attributes["normal"].astype(np.float64),
            m.attributes["uv"].astype(np.float64))


def _to_file(pos, tris, nrm):
    """softpond (left-handed, clockwise) -> a right-handed file (counter-clockwise)."""
    flip = np.array([1.0, 1.0, -1.0])
    return pos * flip, tris[:, [0, 2, 1]], nrm * flip


# --------------------------------------------------------------------------- glTF


def cove_glb() -> bytes:
    import pygltflib as g

    blob = bytearray()
    views, accessors = [], []

    def add(data: np.ndarray, kind: str, comp: int, target=None) -> int:
        while len(blob) % 4:
            blob.append(0)
        raw = np.ascontiguousarray(data).tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(raw), target=target))
        blob.extend(raw)
        if kind is None:
            return len(views) - 1
        acc = g.Accessor(bufferView=len(views) - 1, componentType=comp, count=int(data.shape[0]), type=kind)
        if kind == "VEC3" and comp == g.FLOAT:
            acc.min, acc.max = data.min(axis=0).tolist(), data.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    def primitive(pos, tris, nrm, uv, material):
        pos, tris, nrm = _to_file(pos, tris, nrm)
        return g.Primitive(
            attributes=g.Attributes(POSITION=add(pos.astype("<f4"), "VEC3", g.FLOAT, g.ARRAY_BUFFER),
                                    NORMAL=add(nrm.astype("<f4"), "VEC3", g.FLOAT, g.ARRAY_BUFFER),
                                    TEXCOORD_0=add(uv.astype("<f4"), "VEC2", g.FLOAT, g.ARRAY_BUFFER)),
            indices=add(tris.reshape(-1).astype("<u4"), "SCALAR", g.UNSIGNED_INT, g.ELEMENT_ARRAY_BUFFER),
            material=material)

    images = [g.Image(bufferView=add(np.frombuffer(_png(t), np.uint8), None, 0), mimeType="image/png")
              for t in (ground_texture(), wood_texture())]
    materials = [
        g.Material(name="ground", pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=0), baseColorFactor=[1.0, 1.0, 1.0, 1.0])),
        g.Material(name="wood", pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=1), baseColorFactor=[1.0, 1.0, 1.0, 1.0])),
        g.Material(name="paint", pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=1), baseColorFactor=[0.9, 0.25, 0.2, 1.0])),
    ]
    meshes = [
        g.Mesh(name="ground", primitives=[primitive(*_ground(), 0)]),
        g.Mesh(name="hull", primitives=[primitive(*_prism(16, 0.55, 1.0, -0.45, 0.7), 2)]),
        g.Mesh(name="deck", primitives=[primitive(*_box((-1.2, 1.1, -9.0), (1.2, 1.4, 9.0)), 1)]),
        g.Mesh(name="post", primitives=[primitive(*_prism(6, 0.22, 0.22, -4.0, 1.1), 1)]),
    ]
    # the boat: turned 100 degrees about y (a quaternion), stretched along its keel, in the water
    # (file coordinates: right-handed, so softpond's z is the negated file z)
    half = 100.0 * np.pi / 360.0
    from softpond import detmath

    boat = g.Node(name="boat", mesh=1, translation=[1.0, 0.0, -9.0], scale=[3.2, 1.0, 1.3],
                  rotation=[0.0, float(detmath.sin(half)), 0.0, float(detmath.cos(half))])
    posts = [g.Node(name=f"post{k}", mesh=3, translation=[x, 0.0, z])
             for k, (x, z) in enumerate((x, z) for z in (-8.0, -2.7, 2.7, 8.0) for x in (-1.0, 1.0))]
    pier = g.Node(name="pier", translation=[-14.0, 0.0, -26.0], children=[3] + [4 + k for k in range(len(posts))])
    nodes = [g.Node(name="ground", mesh=0), boat, pier, g.Node(name="deck", mesh=2), *posts]
    doc = g.GLTF2(
        asset=g.Asset(generator="softpond scripts/make_examples.py", version="2.0"),
        scene=0, scenes=[g.Scene(nodes=[0, 1, 2])], nodes=nodes, meshes=meshes, materials=materials,
        textures=[g.Texture(source=0), g.Texture(source=1)], images=images,
        buffers=[g.Buffer(byteLength=len(blob))], bufferViews=views, accessors=accessors,
    )
    doc.set_binary_blob(bytes(blob))
    return b"".join(doc.save_to_bytes())


GLTF_SCENE = """\
# A scene of its own: a cove from cove.glb (made by scripts/make_examples.py), the sky and the
# water; no procedural terrain, no columns. docs/scenes.md lists every key.
[objects]
terrain = false

[[mesh]]
file = "cove.glb"

[water]
height = 0.0
refract_bias = 0.3

[camera]
eye = [-18.0, 6.0, -14.0]
target = [-5.0, 0.0, 14.0]

[light]
direction = [-0.4, -1.0, 0.9]
"""


# --------------------------------------------------------------------------- OBJ


def lighthouse_obj() -> str:
    """A tapered octagonal tower, quads on the sides, an octagon cap (one polygon)."""
    from softpond import detmath

    sides, r0, r1, h = 8, 1.6, 1.1, 12.0
    k = np.arange(sides + 1, dtype=np.float64)
    theta = k * (2.0 * np.pi / sides)
    c, s = detmath.cos(theta), detmath.sin(theta)
    c[-1], s[-1] = c[0], s[0]
    lines = ["# softpond example: a lighthouse (scripts/make_examples.py); right-handed, counter-clockwise",
             "mtllib lighthouse.mtl", "o lighthouse"]
    fmt = "{:.6f}".format
    for y, r in ((0.0, r0), (h, r1)):  # file z = -softpond z
        lines += [f"v {fmt(r * c[j])} {fmt(y)} {fmt(-r * s[j])}" for j in range(sides)]
    for y, r in ((0.0, r0), (h, r1)):
        lines += [f"vt {fmt(j / sides)} {fmt(1.0 - (h - y) / h)}" for j in range(sides + 1)]
    for j in range(sides + 1):
        lines += [f"vt {fmt(0.5 + 0.5 * c[j])} {fmt(0.5 + 0.5 * s[j])}"]
    slope = (r0 - r1) / h
    for j in range(sides):  # flat side normals, the quad's middle direction
        a = (theta[j] + theta[j + 1]) * 0.5
        ca, sa = float(detmath.cos(a)), float(detmath.sin(a))
        n = np.array([ca, slope, -sa]) / np.sqrt(ca * ca + slope * slope + sa * sa)
        lines.append(f"vn {fmt(n[0])} {fmt(n[1])} {fmt(n[2])}")
    lines.append("vn 0.000000 1.000000 0.000000")
    lines.append("usemtl stripes")
    for j in range(sides):  # counter-clockwise from outside in the right-handed file
        b0, b1, t0, t1 = 1 + j, 1 + (j + 1) % sides, 1 + sides + j, 1 + sides + (j + 1) % sides
        u0, u1 = 1 + j, 2 + j
        n = 1 + j
        lines.append(f"f {b0}/{u0}/{n} {b1}/{u1}/{n} {t1}/{sides + 1 + u1}/{n} {t0}/{sides + 1 + u0}/{n}")
    refs = [f"{-sides + j}/{-(sides + 1) + j}/-1" for j in range(sides)]  # negative: the last 8 v, 9 vt, 1 vn
    lines.append("f " + " ".join(refs))
    return "\n".join(lines) + "\n"


LIGHTHOUSE_MTL = """\
# softpond example: the lighthouse's material (scripts/make_examples.py)
newmtl stripes
Kd 1.0 1.0 1.0
map_Kd stripes.png
"""

OBJ_SCENE = """\
# The default pond with a lighthouse from lighthouse.obj (made by scripts/make_examples.py),
# standing in the water twice: textured by its own map_Kd, and smaller in the columns' stone.
# docs/scenes.md lists every key.
[[mesh]]
file = "lighthouse.obj"
scale = 1.4
translate = [-12.0, -3.0, -8.0]
rotate_y_deg = 22.5

[[mesh]]
file = "lighthouse.obj"
name = "beacon"
material = "column"
scale = [0.6, 0.9, 0.6]
translate = [14.0, -2.0, 2.0]

[camera]
eye = [-46.0, 18.0, -50.0]
target = [0.0, 2.0, 4.0]
"""


def files() -> dict[str, bytes]:
    """Every example file, by its path under examples/."""
    return {
        "gltf_scene/scene.toml": GLTF_SCENE.encode(),
        "gltf_scene/cove.glb": cove_glb(),
        "obj_scene/scene.toml": OBJ_SCENE.encode(),
        "obj_scene/lighthouse.obj": lighthouse_obj().encode(),
        "obj_scene/lighthouse.mtl": LIGHTHOUSE_MTL.encode(),
        "obj_scene/stripes.png": _png(stripes_texture()),
    }


def _same_part(x, y) -> bool:
    """Whether two mesh file parts (``meshfile.Part``) are the same: arrays, colour, and the
    base-colour texture's decoded pixels (a part keeps it encoded)."""
    def pixels(part):
        return None if part.image is None else part.image.pixels()

    return (all(np.array_equal(getattr(x, f), getattr(y, f)) for f in ("positions", "indices", "normal", "uv", "matrix"))
            and np.array_equal(pixels(x), pixels(y)) and x.color == y.color)


def stale(root: Path = EXAMPLES) -> list[str]:
    """The example files whose content is not what this script makes: text byte for byte, PNGs
    by their pixels, mesh files by what ``softpond.scene.meshfile`` reads from them."""
    from softpond.scene.meshfile import read_mesh_file

    out = []
    for rel, data in files().items():
        path = root / rel
        if not path.is_file():
            out.append(rel)
        elif rel.endswith(".png"):
            if not np.array_equal(np.asarray(Image.open(path).convert("RGB")),
                                  np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))):
                out.append(rel)
        elif rel.endswith(".glb"):
            tmp = path.with_name(".check-" + path.name)
            tmp.write_bytes(data)
            try:
                a, b = read_mesh_file(path), read_mesh_file(tmp)
                same = len(a) == len(b) and all(_same_part(x, y) for x, y in zip(a, b))
            finally:
                tmp.unlink()
            if not same:
                out.append(rel)
        elif path.read_bytes() != data:
            out.append(rel)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a file is not what this script writes")
    args = ap.parse_args(argv)
    if args.check:
        bad = stale()
        for rel in bad:
            print(f"src/softpond/data/examples/{rel}: out of date (python scripts/make_examples.py)", file=sys.stderr)
        return 1 if bad else 0
    from softpond.outputs import write_file

    for rel, data in files().items():
        write_file(EXAMPLES / rel, data)
        print(f"wrote src/softpond/data/examples/{rel} ({len(data)} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
