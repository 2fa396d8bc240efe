"""Mesh files a scene file places (``[[mesh]]``): glTF 2.0 (``.gltf``, ``.glb``) and Wavefront OBJ.

glTF documents are parsed by pygltflib (the optional extra ``softpond[gltf]``); this module
reads their bytes itself, holding every number the document claims to what is really there
*before* anything is allocated: an accessor's count against ``MAX_MESH_VERTICES`` /
``MAX_MESH_TRIANGLES`` and, times its element size and stride, against its buffer view, the
view against its buffer, the buffer against the bytes of the ``.glb`` chunk, the ``data:`` URI
or the ``.bin`` file (relative to the ``.gltf``), a ``.glb``'s chunk lengths against the file.
Before pygltflib sees the JSON (it builds an object per node, accessor, ... at about 0.65 ms
each), ``prescan`` parses it with ``json.loads`` and holds its size (``MAX_GLTF_JSON_BYTES``),
its objects (``MAX_GLTF_OBJECTS``), nodes (``MAX_GLTF_NODES``) and the parts its instances add
(``MAX_PARTS``: each node with a mesh becomes a mesh of the scene per primitive) to limits.
Every file a mesh file names (a glTF buffer or image URI, an OBJ ``mtllib``, an MTL ``map_Kd``)
lies in its folder (``files.confined``); ``data:`` URIs at most ``MAX_DATA_URI_CHARS``. Images
are not decoded here: a part carries its base-colour texture as a ``files.EncodedImage``, and
``usermeshes.build`` decodes it only for a mesh drawn with it (so an MTL's unused materials,
or a glTF's unused images, cost nothing; the scene's pixels are capped, ``files.MAX_SCENE_TEXELS``).
Then indices against the vertex count, positions, normals and uv against NaN and infinity.
OBJ files are read by the small reader below (``v``, ``vt``, ``vn``, ``f``; polygons fanned
into triangles; negative indices; ``mtllib``/``usemtl`` with ``Kd`` and ``map_Kd``), under the
same limits. Any problem is one ``SceneError`` line naming the file.

What a file gives (docs/scenes.md, "Mesh files"): per glTF primitive, or per OBJ ``usemtl``
group, a ``Part``: positions, triangles, normals and uv if the file has them, the base-colour
texture (glTF ``baseColorTexture``, PNG or JPEG; OBJ ``map_Kd``) and the base-colour factor
(``baseColorFactor``'s RGB; ``Kd``). glTF node transforms (``matrix``, or ``translation``,
``rotation``, ``scale``) are composed in float64 with +, -, *, / and one sqrt (the quaternion
is normalized), so the bits are machine independent.

Both formats are right-handed with counter-clockwise front faces (the glTF specification; OBJ
by the common convention of the tools that write it); softpond is left-handed with clockwise
front faces (docs/conventions.md). ``place`` converts: z is negated (the file's ``(x, y, z)``
is softpond's ``(x, y, -z)``), then the scene entry's scale, rotation about y and translation
are applied, and the winding of every triangle is reversed whenever the whole transform has a
negative determinant (the z flip alone has one), which keeps "cross(p1 - p0, p2 - p0) points
out of the front face" true. Texture coordinates: glTF's (0, 0) is the top-left of the image,
as softpond's; OBJ's ``vt`` has v up, so softpond's v is ``1 - v``.
"""

from __future__ import annotations

import base64
import binascii
import json
import struct
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from .. import linalg
from .errors import SceneError
from .checks import MAX_MAGNITUDE, show_value
from .files import MAX_IMAGE_BYTES, EncodedImage, confined, read_regular_file

MAX_MESH_VERTICES = 1 << 24  # per file, over all its parts (16 M)
MAX_MESH_TRIANGLES = 1 << 24
MAX_MESH_BYTES = 1 << 30  # a mesh file, or a buffer file it names
MESH_SUFFIXES = (".gltf", ".glb", ".obj")
MAX_GLTF_JSON_BYTES = 1 << 26  # a glTF's JSON (a .gltf, or a .glb's JSON chunk), embedded data: URIs included
MAX_DATA_URI_CHARS = 1 << 26  # one data: URI (base64: 3/4 of it in bytes)
MAX_GLTF_OBJECTS = 8192  # nodes, meshes, primitives, accessors, ... together: pygltflib's cost is per object
MAX_GLTF_NODES = 4096
MAX_PARTS = 256  # the meshes one file may add (glTF: nodes with a mesh x its primitives; OBJ: usemtl groups)
# The file's (x, y, z) is softpond's (x, y, -z) (row vectors: p . HANDEDNESS).
HANDEDNESS = np.diag([1.0, 1.0, -1.0, 1.0])


@dataclass
class Part:
    """One drawable piece of a mesh file, in the file's own right-handed space (its node
    transform in ``matrix``, row vectors); counter-clockwise front faces.

    ``positions`` (N, 3), ``normal`` (N, 3) or None, ``uv`` (N, 2) or None (softpond's
    orientation: v down), all float64; ``indices`` (M, 3) int64; ``image`` the base-colour
    texture, still encoded (``files.EncodedImage``: ``image.pixels()`` decodes it), or None;
    ``color`` the base-colour factor (RGB); ``material`` the file's name of the part's material
    (OBJ: the ``usemtl`` name; glTF: the material's ``name``, else ``materials[k]``), None for a
    part without one: a ``[[mesh]]`` table's ``color`` table is keyed by it.
    """

    label: str  # where in the file, for messages: "meshes[0].primitives[1]", "usemtl wood"
    positions: np.ndarray
    indices: np.ndarray
    normal: np.ndarray | None = None
    uv: np.ndarray | None = None
    image: EncodedImage | None = None
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    matrix: np.ndarray = field(default_factory=linalg.identity)
    material: str | None = None


def read_mesh_file(path, allow=()) -> list[Part]:
    """The parts of the glTF or OBJ file at ``path`` (by its suffix); SceneError naming it.
    The files it names lie in its folder or an ``allow``-ed one (``files.confined``)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise SceneError(f"{path}: a mesh file must be .gltf, .glb or .obj, got {show_value(path.suffix or path.name)}")
    if suffix == ".obj":
        return read_obj(path, allow)
    return read_gltf(path, allow)


# --------------------------------------------------------------------------- placing a part


def _det3(m) -> float:
    return linalg.dot3(m[0, :3], linalg.cross(m[1, :3], m[2, :3]))


def _unit_rows(v: np.ndarray) -> np.ndarray:
    n = np.sqrt((v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]) + v[:, 2] * v[:, 2])
    return v / np.where(n > 0.0, n, 1.0)[:, None]


def place(part: Part, placement: np.ndarray, src: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``part`` in softpond's world: (positions (N, 3) float32, indices (M, 3) int32 clockwise,
    normals (N, 3) float32, uv (N, 2) float32). ``placement`` is the scene entry's transform
    (row vectors, after the handedness flip). Normals go through the inverse transpose and are
    renormalized; a part without normals gets area-weighted vertex normals of its placed
    triangles; a part without uv gets uv (0, 0). ``src`` names the file in errors."""
    from .mesh import vertex_normals

    m = linalg.mul(linalg.mul(part.matrix, HANDEDNESS), placement)
    pos = linalg.transform_points(part.positions, m)[:, :3]
    if not (np.isfinite(pos).all() and np.abs(pos).max(initial=0.0) <= MAX_MAGNITUDE):
        raise SceneError(f"{src}: {part.label}: placed positions are not finite numbers of magnitude at most "
                         f"{MAX_MAGNITUDE:g}")
    det = _det3(m)
    if not (np.isfinite(det) and det != 0.0):
        raise SceneError(f"{src}: {part.label}: its transform is singular (determinant {det!r})")
    idx = part.indices[:, [0, 2, 1]] if det < 0.0 else part.indices
    idx = np.ascontiguousarray(idx, dtype=np.int32)
    pos32 = pos.astype(np.float32)
    if part.normal is None:
        normal = vertex_normals(pos32, idx)
    else:
        normal = _unit_rows(linalg.transform_vectors(part.normal, linalg.inverse_transpose(m))).astype(np.float32)
    uv = np.zeros((len(pos32), 2), np.float32) if part.uv is None else part.uv.astype(np.float32)
    return pos32, idx, normal, uv


def placement_matrix(scale, rotate_y_deg: float, translate) -> np.ndarray:
    """The scene entry's transform, row vectors: scale, then rotate about +y by ``rotate_y_deg``
    degrees (``linalg.rotation_y``, D3DXMatrixRotationY: deterministic sin and cos), then
    translate."""
    s = (scale,) * 3 if np.ndim(scale) == 0 else tuple(scale)
    r = linalg.rotation_y(float(rotate_y_deg) * (np.pi / 180.0))
    return linalg.chain(linalg.scaling(*s), r, linalg.translation(*translate))


# --------------------------------------------------------------------------- shared checks


def _finite(a: np.ndarray, path, what: str) -> np.ndarray:
    if not np.isfinite(a).all():
        raise SceneError(f"{path}: {what}: NaN or infinite values")
    if np.abs(a).max(initial=0.0) > MAX_MAGNITUDE:
        raise SceneError(f"{path}: {what}: values of magnitude over {MAX_MAGNITUDE:g}")
    return a


def _check_indices(idx: np.ndarray, n: int, path, what: str) -> None:
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        bad = int(idx.max()) if idx.max() >= n else int(idx.min())
        raise SceneError(f"{path}: {what}: index {bad} out of range for {n} vertices")


# --------------------------------------------------------------------------- glTF

_GLB_MAGIC = b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
# componentType -> (dtype, bytes)
_COMPONENTS = {5120: ("i1", 1), 5121: ("u1", 1), 5122: ("<i2", 2), 5123: ("<u2", 2), 5125: ("<u4", 4),
               5126: ("<f4", 4)}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_NORMALIZED_MAX = {5121: 255.0, 5123: 65535.0}  # normalized unsigned uv
_MAX_BYTES = 1 << 53  # an offset or length no file reaches, but below float precision


def _pygltflib():
    try:
        import pygltflib
    except ImportError:
        return None
    return pygltflib


def split_glb(data: bytes, path) -> tuple[bytes, bytes | None]:
    """A ``.glb``'s JSON chunk and BIN chunk (None without one), every length checked against
    the file: the header's total length, each chunk's length against what follows it."""
    if len(data) < 20:
        raise SceneError(f"{path}: truncated .glb: {len(data)} bytes, less than a header and one chunk")
    magic, version, length = data[:4], *struct.unpack("<II", data[4:12])
    if magic != _GLB_MAGIC:
        raise SceneError(f"{path}: not a .glb file (magic {show_value(magic)})")
    if version != 2:
        raise SceneError(f"{path}: .glb version {version}, only glTF 2 is read")
    if length != len(data):
        raise SceneError(f"{path}: {'truncated ' if length > len(data) else ''}.glb: the header says {length} bytes, "
                         f"the file has {len(data)}")
    chunks, at = [], 12
    while at < length:
        if at + 8 > length:
            raise SceneError(f"{path}: truncated .glb: a chunk header at byte {at} runs past the end")
        n, kind = struct.unpack("<II", data[at:at + 8])
        if n > length - at - 8:
            raise SceneError(f"{path}: truncated .glb: chunk {len(chunks)} claims {n} bytes, "
                             f"{length - at - 8} are left")
        chunks.append((kind, data[at + 8:at + 8 + n]))
        at += 8 + n
    if not chunks or chunks[0][0] != _CHUNK_JSON:
        raise SceneError(f"{path}: .glb: the first chunk is not JSON")
    binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == _CHUNK_BIN else None
    return chunks[0][1], binary


def _int(v, path, what: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise SceneError(f"{path}: {what}: expected an integer in {lo}..{hi}, got {show_value(v)}")
    return v


def _numbers(v, n: int, path, what: str) -> np.ndarray:
    ok = isinstance(v, (list, tuple)) and len(v) == n and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    a = np.asarray(v, dtype=np.float64) if ok else None
    if a is None or not np.isfinite(a).all() or np.abs(a).max() > MAX_MAGNITUDE:
        raise SceneError(f"{path}: {what}: expected {n} finite numbers, got {show_value(v)}")
    return a


def _item(items, k, path, what: str):
    items = items or []
    k = _int(k, path, f"{what} index", 0, max(len(items) - 1, 0))
    if k >= len(items):
        raise SceneError(f"{path}: {what}[{k}]: the file has no {what}")
    return items[k]


def _data_uri(uri: str, path, what: str) -> bytes:
    if len(uri) > MAX_DATA_URI_CHARS:
        raise SceneError(f"{path}: {what}: a data: URI of {len(uri)} characters, more than {MAX_DATA_URI_CHARS}")
    head, sep, payload = uri.partition(",")
    if not sep or not head.endswith(";base64"):
        raise SceneError(f"{path}: {what}: a data: URI must be base64 (data:...;base64,...)")
    try:
        return base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError):
        raise SceneError(f"{path}: {what}: a data: URI that is not valid base64") from None


def _uri_path(uri: str, base: Path, path, what: str, allow=()) -> Path:
    """The file a glTF URI names: percent-decoded, then ``files.confined`` to the glTF's folder."""
    return confined(unquote(uri), base, f"{path}: {what}", allow)


class _Gltf:
    """One glTF document being read (``read_gltf``)."""

    def __init__(self, path: Path, doc, binary: bytes | None, allow=()):
        self.path, self.doc, self.binary, self.allow = path, doc, binary, allow
        self.base = path.parent
        self.buffers: dict[int, bytes] = {}
        self.images: dict[int, EncodedImage] = {}

    def buffer(self, k: int) -> bytes:
        if k in self.buffers:
            return self.buffers[k]
        p, what = self.path, f"buffers[{k}]"
        buf = _item(self.doc.buffers, k, p, "buffers")
        claimed = _int(buf.byteLength, p, f"{what}.byteLength", 1, MAX_MESH_BYTES)
        if buf.uri is None:
            if k != 0 or self.binary is None:
                raise SceneError(f"{p}: {what}: no uri, and {'not the .glb BIN chunk' if k else 'the file has no BIN chunk'}")
            data = self.binary
        elif not isinstance(buf.uri, str):
            raise SceneError(f"{p}: {what}.uri: expected a string, got {show_value(buf.uri)}")
        elif buf.uri.startswith("data:"):
            data = _data_uri(buf.uri, p, f"{what}.uri")
        else:
            f = _uri_path(buf.uri, self.base, p, f"{what}.uri", self.allow)
            try:
                data = read_regular_file(f, "glTF buffer", MAX_MESH_BYTES)
            except SceneError as e:
                raise SceneError(f"{p}: {what}: {e}") from None
        if len(data) < claimed:
            raise SceneError(f"{p}: {what}: byteLength says {claimed} bytes, its data has {len(data)}")
        self.buffers[k] = data
        return data

    def view_bytes(self, k: int, what: str) -> tuple[bytes, int, int, int | None]:
        """(buffer bytes, offset, length, byteStride) of buffer view ``k``, within its buffer."""
        p = self.path
        view = _item(self.doc.bufferViews, k, p, "bufferViews")
        vw = f"bufferViews[{k}]"
        b = _int(view.buffer, p, f"{vw}.buffer", 0, _MAX_BYTES)
        off = _int(view.byteOffset or 0, p, f"{vw}.byteOffset", 0, _MAX_BYTES)
        n = _int(view.byteLength, p, f"{vw}.byteLength", 1, _MAX_BYTES)
        stride = None if view.byteStride is None else _int(view.byteStride, p, f"{vw}.byteStride", 4, 252)
        data = self.buffer(b)
        claimed = self.doc.buffers[b].byteLength
        if off + n > claimed:
            raise SceneError(f"{p}: {vw} (for {what}): bytes {off}..{off + n} lie past the end of buffers[{b}] "
                             f"({claimed} bytes)")
        return data, off, n, stride

    def accessor(self, k, what: str, types: tuple[str, ...], components: tuple[int, ...], limit: int) -> np.ndarray:
        """Accessor ``k`` as a float64 (count, width) array (int64 for integer components),
        after every claimed size was checked against the bytes behind it."""
        p = self.path
        acc = _item(self.doc.accessors, k, p, "accessors")
        aw = f"accessors[{k}] ({what})"
        count = _int(acc.count, p, f"{aw}.count", 1, limit)
        if acc.type not in types:
            raise SceneError(f"{p}: {aw}.type: expected {' or '.join(types)}, got {show_value(acc.type)}")
        if acc.componentType not in components:
            raise SceneError(f"{p}: {aw}.componentType: expected one of {list(components)}, "
                             f"got {show_value(acc.componentType)}")
        if acc.sparse is not None:
            raise SceneError(f"{p}: {aw}: sparse accessors are not read")
        if acc.bufferView is None:
            raise SceneError(f"{p}: {aw}: no bufferView")
        dtype, size = _COMPONENTS[acc.componentType]
        width = _WIDTHS[acc.type]
        elem = size * width
        data, view_off, view_len, stride = self.view_bytes(acc.bufferView, what)
        stride = elem if stride is None else stride
        if stride < elem or stride % size:
            raise SceneError(f"{p}: bufferViews[{acc.bufferView}].byteStride {stride}: too small or misaligned "
                             f"for {aw} ({elem}-byte elements)")
        off = _int(acc.byteOffset or 0, p, f"{aw}.byteOffset", 0, _MAX_BYTES)
        need = off + stride * (count - 1) + elem
        if need > view_len:
            raise SceneError(f"{p}: {aw}: count {count} of {acc.type} needs {need} bytes, "
                             f"bufferViews[{acc.bufferView}] has {view_len}")
        raw = np.ndarray((count, width), dtype=np.dtype(dtype), buffer=data, offset=view_off + off,
                         strides=(stride, size))
        out = raw.astype(np.int64 if dtype != "<f4" else np.float64)
        if dtype == "<f4":
            return _finite(out, p, aw)
        if acc.normalized and acc.componentType in _NORMALIZED_MAX:
            return out.astype(np.float64) / _NORMALIZED_MAX[acc.componentType]
        return out

    def image(self, k: int, what: str) -> EncodedImage:
        """Image ``k``, located and its bytes bounded, not decoded (``files.EncodedImage``); one
        object per image, however many primitives use it."""
        if k in self.images:
            return self.images[k]
        p = self.path
        img = _item(self.doc.images, k, p, "images")
        iw = f"images[{k}] ({what})"
        what = "base-colour texture"
        if img.bufferView is not None:
            data, off, n, _ = self.view_bytes(img.bufferView, iw)
            a = EncodedImage(f"{p}: {iw}", what, data=data[off:off + n])
        elif isinstance(img.uri, str) and img.uri.startswith("data:"):
            a = EncodedImage(f"{p}: {iw}", what, data=_data_uri(img.uri, p, f"{iw}.uri"))
        elif isinstance(img.uri, str):
            f = _uri_path(img.uri, self.base, p, f"{iw}.uri", self.allow)
            a = EncodedImage(f, what, path=f, outer=p)
        else:
            raise SceneError(f"{p}: {iw}: neither a uri nor a bufferView")
        self.images[k] = a
        return a


def _node_matrix(node, path, what: str) -> np.ndarray:
    """A node's local transform, row vectors: glTF's column-major ``matrix`` read row by row
    is its row-vector form; TRS is scale, then rotation, then translation."""
    if node.matrix is not None:
        return _numbers(node.matrix, 16, path, f"{what}.matrix").reshape(4, 4)
    m = linalg.identity()
    if node.scale is not None:
        m = linalg.scaling(*_numbers(node.scale, 3, path, f"{what}.scale"))
    if node.rotation is not None:
        x, y, z, w = _numbers(node.rotation, 4, path, f"{what}.rotation")
        n = np.sqrt(((x * x + y * y) + z * z) + w * w)
        if not n > 0.0:
            raise SceneError(f"{path}: {what}.rotation: a zero quaternion")
        x, y, z, w = x / n, y / n, z / n, w / n
        r = linalg.identity()  # the column-vector rotation matrix of (x, y, z, w), transposed
        r[0, 0], r[1, 0], r[2, 0] = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)
        r[0, 1], r[1, 1], r[2, 1] = 2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)
        r[0, 2], r[1, 2], r[2, 2] = 2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)
        m = linalg.mul(m, r)
    if node.translation is not None:
        m = linalg.mul(m, linalg.translation(*_numbers(node.translation, 3, path, f"{what}.translation")))
    return m


def _instances(g: _Gltf) -> list[tuple[int, int, np.ndarray]]:
    """(node index, mesh index, global matrix) of every node with a mesh in the document's scene (the
    ``scene`` one, else the first, else every root node), depth first; the node graph must be
    a forest (no node reached twice, so no cycle and no exponential instancing)."""
    p, doc = g.path, g.doc
    nodes = doc.nodes or []
    if doc.scenes:
        k = 0 if doc.scene is None else _int(doc.scene, p, "scene", 0, len(doc.scenes) - 1)
        roots = doc.scenes[k].nodes or []
    else:
        children = {c for n in nodes for c in (n.children or []) if isinstance(c, int)}
        roots = [i for i in range(len(nodes)) if i not in children]
    out, seen = [], set()
    stack = [(r, linalg.identity()) for r in reversed(list(roots))]
    while stack:
        k, parent = stack.pop()
        k = _int(k, p, "node index", 0, max(len(nodes) - 1, 0))
        if k >= len(nodes):
            raise SceneError(f"{p}: nodes[{k}]: the file has no nodes")
        if k in seen:
            raise SceneError(f"{p}: nodes[{k}]: reached twice (the node graph must be a tree)")
        seen.add(k)
        node = nodes[k]
        m = linalg.mul(_node_matrix(node, p, f"nodes[{k}]"), parent)
        if node.mesh is not None:
            out.append((k, _int(node.mesh, p, f"nodes[{k}].mesh", 0, _MAX_BYTES), m))
        stack.extend((c, m) for c in reversed(list(node.children or [])))
    return out


def _primitive_part(g: _Gltf, node_k: int, mesh_k: int, prim_k: int, prim, matrix) -> Part:
    p = g.path
    label = f"nodes[{node_k}] meshes[{mesh_k}].primitives[{prim_k}]"
    if prim.mode not in (None, 4):
        raise SceneError(f"{p}: {label}.mode: {show_value(prim.mode)}, only triangles (4) are read")
    attrs = prim.attributes
    if attrs is None or attrs.POSITION is None:
        raise SceneError(f"{p}: {label}: no POSITION attribute")
    pos = g.accessor(attrs.POSITION, f"{label} POSITION", ("VEC3",), (5126,), MAX_MESH_VERTICES)
    n = len(pos)
    normal = uv = None
    if attrs.NORMAL is not None:
        normal = g.accessor(attrs.NORMAL, f"{label} NORMAL", ("VEC3",), (5126,), MAX_MESH_VERTICES)
    if attrs.TEXCOORD_0 is not None:
        uv = g.accessor(attrs.TEXCOORD_0, f"{label} TEXCOORD_0", ("VEC2",), (5126, 5121, 5123), MAX_MESH_VERTICES)
    for name, a in (("NORMAL", normal), ("TEXCOORD_0", uv)):
        if a is not None and len(a) != n:
            raise SceneError(f"{p}: {label} {name}: {len(a)} values for {n} positions")
    if prim.indices is not None:
        idx = g.accessor(prim.indices, f"{label} indices", ("SCALAR",), (5121, 5123, 5125), 3 * MAX_MESH_TRIANGLES)
        idx = idx[:, 0]
        _check_indices(idx, n, p, f"{label} indices")
    else:
        idx = np.arange(n, dtype=np.int64)
    if len(idx) % 3:
        raise SceneError(f"{p}: {label}: {len(idx)} indices, not a whole number of triangles")
    color, image, material = (1.0, 1.0, 1.0), None, None
    if prim.material is not None:
        mat = _item(g.doc.materials, prim.material, p, "materials")
        material = mat.name if isinstance(mat.name, str) and mat.name else f"materials[{prim.material}]"
        pbr = mat.pbrMetallicRoughness
        mw = f"materials[{prim.material}].pbrMetallicRoughness"
        if pbr is not None and pbr.baseColorFactor not in (None, []):
            f = _numbers(pbr.baseColorFactor, 4, p, f"{mw}.baseColorFactor")
            if f.min() < 0.0:
                raise SceneError(f"{p}: {mw}.baseColorFactor: expected numbers >= 0, got {show_value(list(f))}")
            color = (float(f[0]), float(f[1]), float(f[2]))
        if pbr is not None and pbr.baseColorTexture is not None:
            info = pbr.baseColorTexture
            if info.texCoord not in (None, 0):
                raise SceneError(f"{p}: {mw}.baseColorTexture.texCoord: {show_value(info.texCoord)}, only 0 is read")
            tex = _item(g.doc.textures, info.index, p, "textures")
            if tex.source is None:
                raise SceneError(f"{p}: textures[{info.index}]: no source image")
            image = g.image(tex.source, f"{mw}.baseColorTexture")
    return Part(label, pos, idx.reshape(-1, 3), normal, uv, image, color, matrix, material)


def prescan(text: bytes, path) -> str:
    """The glTF JSON as text, after ``json.loads`` showed it within the limits of the module
    docstring (size, objects, nodes, parts), before pygltflib spends time on each object."""
    if len(text) > MAX_GLTF_JSON_BYTES:
        raise SceneError(f"{path}: its glTF JSON is {len(text)} bytes, more than {MAX_GLTF_JSON_BYTES}")
    try:
        s = text.decode("utf-8")
        doc = json.loads(s)
    except RecursionError:
        raise SceneError(f"{path}: not a glTF document: nested deeper than the parser can follow") from None
    except ValueError as e:  # UnicodeDecodeError, JSONDecodeError
        raise SceneError(f"{path}: not a glTF document ({type(e).__name__}: "
                         f"{show_value(' '.join(str(e).split()), 80)})") from None
    if not isinstance(doc, dict):
        raise SceneError(f"{path}: not a glTF document (the JSON is not an object)")
    lists = {k: v for k, v in doc.items() if isinstance(v, list)}
    meshes = lists.get("meshes", [])
    prims = [len(m["primitives"]) if isinstance(m, dict) and isinstance(m.get("primitives"), list) else 0
             for m in meshes]
    objects = sum(len(v) for v in lists.values()) + sum(prims)
    if objects > MAX_GLTF_OBJECTS:
        raise SceneError(f"{path}: {objects} glTF objects (nodes, meshes, primitives, accessors, ...), "
                         f"more than {MAX_GLTF_OBJECTS}")
    nodes = lists.get("nodes", [])
    if len(nodes) > MAX_GLTF_NODES:
        raise SceneError(f"{path}: {len(nodes)} nodes, more than {MAX_GLTF_NODES}")
    parts = sum(prims[n["mesh"]] if isinstance(n.get("mesh"), int) and 0 <= n["mesh"] < len(prims) else 1
                for n in nodes if isinstance(n, dict) and "mesh" in n)
    if parts > MAX_PARTS:
        raise SceneError(f"{path}: its nodes place {parts} mesh primitives, more than the {MAX_PARTS} "
                         "meshes one file may add (each instance is a mesh of the scene)")
    return s


def read_gltf(path, allow=()) -> list[Part]:
    """The parts of a ``.gltf`` or ``.glb`` file (module docstring); SceneError naming it."""
    path = Path(path)
    gltf = _pygltflib()
    if gltf is None:
        raise SceneError(f"{path}: reading glTF needs pygltflib: pip install 'softpond[gltf]'")
    glb = path.suffix.lower() == ".glb"
    data = read_regular_file(path, "mesh", MAX_MESH_BYTES if glb else MAX_GLTF_JSON_BYTES)
    binary = None
    if glb:
        text, binary = split_glb(data, path)
    else:
        text = data
    text = prescan(text, path)
    try:
        doc = gltf.GLTF2.from_json(text, infer_missing=True)
    except RecursionError:
        raise SceneError(f"{path}: not a glTF document: nested deeper than the parser can follow") from None
    except Exception as e:  # noqa: BLE001 - pygltflib/dataclasses_json raise any kind on a bad document
        raise SceneError(f"{path}: not a glTF document ({type(e).__name__}: "
                         f"{show_value(' '.join(str(e).split()), 80)})") from None
    version = getattr(doc.asset, "version", None)
    if not isinstance(version, str) or not version.startswith("2."):
        raise SceneError(f"{path}: asset.version {show_value(version)}: only glTF 2.x is read")
    g = _Gltf(path, doc, binary, allow)
    instances = _instances(g)
    # Every claimed count first, summed over all instances: nothing is read beyond the limits.
    total_v = total_t = 0
    for _, mesh_k, _ in instances:
        mesh = _item(doc.meshes, mesh_k, path, "meshes")
        for prim in mesh.primitives or []:
            a = prim.attributes
            if a is not None and a.POSITION is not None:
                acc = _item(doc.accessors, a.POSITION, path, "accessors")
                total_v += _int(acc.count, path, f"accessors[{a.POSITION}].count", 1, MAX_MESH_VERTICES)
            k = prim.indices if prim.indices is not None else None
            if k is not None:
                acc = _item(doc.accessors, k, path, "accessors")
                total_t += _int(acc.count, path, f"accessors[{k}].count", 1, 3 * MAX_MESH_TRIANGLES) // 3
        if total_v > MAX_MESH_VERTICES or total_t > MAX_MESH_TRIANGLES:
            raise SceneError(f"{path}: more than {MAX_MESH_VERTICES} vertices or {MAX_MESH_TRIANGLES} triangles "
                             "in its scene")
    parts = [_primitive_part(g, node_k, mesh_k, j, prim, m)
             for node_k, mesh_k, m in instances for j, prim in enumerate(doc.meshes[mesh_k].primitives or [])]
    if not parts:
        raise SceneError(f"{path}: no mesh in the file's scene")
    return parts


# --------------------------------------------------------------------------- OBJ


def _count_statements(data: bytes, keyword: bytes) -> int:
    """Lines of ``data`` that start with ``keyword`` and a blank (no copy of the file)."""
    n = 0
    for sep in (b" ", b"\t"):
        n += data.count(b"\n" + keyword + sep) + (1 if data.startswith(keyword + sep) else 0)
        n += data.count(b"\r" + keyword + sep) - data.count(b"\r\n" + keyword + sep)
    return n


def _floats(tokens: list[str], lo: int, hi: int, path, line: int, what: str) -> list[float]:
    if not lo <= len(tokens) <= hi:
        raise SceneError(f"{path}: line {line}: {what} needs {lo}..{hi} numbers, got {len(tokens)}")
    try:
        out = [float(t) for t in tokens]
    except ValueError:
        raise SceneError(f"{path}: line {line}: {what}: not a number in {show_value(' '.join(tokens), 60)}") from None
    if not all(abs(v) <= MAX_MAGNITUDE for v in out):  # also false for NaN
        raise SceneError(f"{path}: line {line}: {what}: NaN, infinite or over {MAX_MAGNITUDE:g}")
    return out


def _obj_index(tok: str, n: int, path, line: int, what: str) -> int:
    """A 1-based (or negative, relative) OBJ index into ``n`` items, as 0-based."""
    try:
        k = int(tok)
    except ValueError:
        raise SceneError(f"{path}: line {line}: face: {what} index {show_value(tok, 30)} is not an integer") from None
    if k == 0:
        raise SceneError(f"{path}: line {line}: face: {what} index 0 (OBJ indices start at 1)")
    j = k - 1 if k > 0 else n + k
    if not 0 <= j < n:
        raise SceneError(f"{path}: line {line}: face: {what} index {show_value(k, 30)} out of range "
                         f"({n} {what}s so far)")
    return j


def _read_mtl(path: Path, obj_path, allow=(), images=None) -> dict[str, tuple[tuple[float, float, float],
                                                                             EncodedImage | None]]:
    """material name -> (Kd, map_Kd image or None) of an MTL file. The images are located
    (``confined``), not read: ``images`` (resolved path -> EncodedImage) gives every material
    that names one file the same object, decoded once if a drawn part uses it."""
    images = {} if images is None else images
    try:
        data = read_regular_file(path, "OBJ material library", MAX_IMAGE_BYTES)
    except SceneError as e:
        raise SceneError(f"{obj_path}: mtllib: {e}") from None
    out, name = {}, None
    for i, raw in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
        tokens = raw.split("#", 1)[0].split()
        if not tokens:
            continue
        if tokens[0] == "newmtl" and len(tokens) >= 2:
            name = " ".join(tokens[1:])
            out[name] = ((1.0, 1.0, 1.0), None)
        elif tokens[0] == "Kd" and name is not None:
            kd = _floats(tokens[1:], 3, 3, path, i, "Kd")
            if min(kd) < 0.0:
                raise SceneError(f"{path}: line {i}: Kd: expected numbers >= 0")
            out[name] = ((kd[0], kd[1], kd[2]), out[name][1])
        elif tokens[0] == "map_Kd" and name is not None and len(tokens) >= 2:
            # options precede the file
            tex = confined(tokens[-1], path.parent, f"{obj_path}: mtllib {path.name}: line {i}: map_Kd", allow)
            if tex not in images:
                images[tex] = EncodedImage(tex, "map_Kd texture", path=tex, outer=path)
            out[name] = (out[name][0], images[tex])
    return out


def read_obj(path, allow=()) -> list[Part]:
    """The parts of a Wavefront OBJ file, one per ``usemtl`` group (module docstring).

    Read: ``v x y z`` (more numbers, a weight or a colour, are ignored), ``vt u [v [w]]``,
    ``vn x y z``, ``f`` with ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn`` references (1-based,
    negative counts back from the last), polygons fanned from their first vertex, ``mtllib``
    and ``usemtl`` (``Kd``, ``map_Kd``); every other statement is ignored. A face vertex's
    (v, vt, vn) triple becomes one softpond vertex. A group uses normals only when each of its
    face vertices has one (else they are computed), and uv where it has them ((0, 0) elsewhere).
    """
    path = Path(path)
    data = read_regular_file(path, "mesh", MAX_MESH_BYTES)
    nv = _count_statements(data, b"v")
    if nv > MAX_MESH_VERTICES:
        raise SceneError(f"{path}: {nv} vertices (v lines), more than {MAX_MESH_VERTICES}")
    nf = _count_statements(data, b"f")
    if nf > MAX_MESH_TRIANGLES:
        raise SceneError(f"{path}: {nf} faces, more than {MAX_MESH_TRIANGLES} triangles")
    v, vt, vn = array("d"), array("d"), array("d")
    materials: dict = {}
    images: dict = {}  # map_Kd files, by resolved path (_read_mtl)
    groups: dict[str, dict] = {}
    group = None
    triangles = 0

    def start(name):
        return groups.setdefault(name, dict(keys={}, tris=array("q"), refs=[], has_n=True))

    for i, raw in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
        tokens = raw.split("#", 1)[0].split()
        if not tokens:
            continue
        kw, args = tokens[0], tokens[1:]
        if kw == "v":
            v.extend(_floats(args, 3, 7, path, i, "v")[:3])
        elif kw == "vt":
            t = _floats(args, 1, 3, path, i, "vt")
            vt.extend((t[0], 1.0 - (t[1] if len(t) > 1 else 0.0)))
        elif kw == "vn":
            vn.extend(_floats(args, 3, 3, path, i, "vn"))
        elif kw == "mtllib" and args:
            lib = confined(" ".join(args), path.parent, f"{path}: line {i}: mtllib", allow)
            materials.update(_read_mtl(lib, path, allow, images))
        elif kw == "usemtl" and args:
            name = " ".join(args)
            if name not in materials:
                raise SceneError(f"{path}: line {i}: usemtl {show_value(name, 40)}: not in the material libraries")
            group = start(name)
            if len(groups) > MAX_PARTS:
                raise SceneError(f"{path}: line {i}: more than {MAX_PARTS} usemtl groups, the meshes one file may add")
        elif kw == "f":
            if len(args) < 3:
                raise SceneError(f"{path}: line {i}: a face needs at least 3 vertices, got {len(args)}")
            triangles += len(args) - 2
            if triangles > MAX_MESH_TRIANGLES:
                raise SceneError(f"{path}: more than {MAX_MESH_TRIANGLES} triangles")
            g = group if group is not None else start("")
            corner = []
            for ref in args:
                parts = ref.split("/")
                if len(parts) > 3 or not parts[0]:
                    raise SceneError(f"{path}: line {i}: face vertex {show_value(ref, 30)} is not v, v/vt, v//vn or v/vt/vn")
                a = _obj_index(parts[0], len(v) // 3, path, i, "vertex")
                b = _obj_index(parts[1], len(vt) // 2, path, i, "texture coordinate") if len(parts) > 1 and parts[1] else -1
                c = _obj_index(parts[2], len(vn) // 3, path, i, "normal") if len(parts) > 2 and parts[2] else -1
                g["has_n"] = g["has_n"] and c >= 0
                key = (a, b, c)
                if key not in g["keys"]:
                    g["keys"][key] = len(g["refs"])
                    g["refs"].append(key)
                corner.append(g["keys"][key])
            for k in range(1, len(corner) - 1):
                g["tris"].extend((corner[0], corner[k], corner[k + 1]))
    if not any(len(g["tris"]) for g in groups.values()):
        raise SceneError(f"{path}: no faces")
    pv, pt, pn = (np.frombuffer(a, np.float64) for a in (v, vt, vn))
    pv, pt, pn = pv.reshape(-1, 3), pt.reshape(-1, 2), pn.reshape(-1, 3)
    parts = []
    for name, g in groups.items():
        if not len(g["tris"]):
            continue
        refs = np.asarray(g["refs"], dtype=np.int64).reshape(-1, 3)
        # (N, 2) in every case: a file with no `vt` line gave (N, 1) here (the scalar 0.0 broadcast
        # against the (N, 1) mask), and the textured kernel then read a uv column past the table's
        uv = (np.where((refs[:, 1] >= 0)[:, None], pt[np.maximum(refs[:, 1], 0)], 0.0) if len(pt)
              else np.zeros((len(refs), 2)))
        normal = pn[refs[:, 2]] if g["has_n"] else None
        color, image = materials.get(name, ((1.0, 1.0, 1.0), None))
        parts.append(Part(f"usemtl {name}" if name else "faces", pv[refs[:, 0]], np.frombuffer(g["tris"], np.int64)
                          .reshape(-1, 3).copy(), normal, np.ascontiguousarray(uv, dtype=np.float64), image, color,
                          material=name or None))
    return parts
