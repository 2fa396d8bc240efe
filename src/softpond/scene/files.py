"""Reading the files a scene names (the scene file, heightmaps, textures, bias maps), safely.

A path given by a user may name anything: a FIFO (``open`` for reading blocks until a writer
comes), a character device such as ``/dev/zero`` (reads never end), a folder, a file of
gigabytes. ``read_regular_file`` opens without blocking, refuses everything that is not a
regular file by what ``fstat`` says of the open descriptor (so a swap of the path between a
check and the open cannot slip a FIFO in), and reads at most ``limit`` bytes: the caller gets
the whole file or a ``SceneError`` naming it, never a hang or an unbounded read.
``decode_rgb`` turns the bytes of an 8-bit image (a texture file, or one embedded in a mesh
file) into RGB pixels, refusing a header that claims more than ``MAX_SIDE`` pixels per side
before any pixel is decoded.

``confined`` is the one rule for every path a file names (a scene file's keys, a sweep file's
``scene`` and path values, a glTF's buffer and image URIs, an OBJ's ``mtllib``, an MTL's
``map_Kd``): a relative path resolves inside the folder of the file that names it, symbolic
links resolved (``os.path.realpath``), so neither ``..`` nor a link can lead out of it; an
absolute path, ``~`` and any URI scheme (``file:``, ``http:``, ...) are refused, unless the
path lies in a folder the user allowed (``--allow-folder``, ``load_scene(..., allow=...)``;
docs/scenes.md, "Files a scene names"). A hostile asset then cannot make ``softpond render``
read, or ``softpond export`` ship, a file the user did not hand over.

``scene_reads`` keeps account of one load of a scene (``SceneReads``): the SHA-256 of every file
``read_regular_file`` read for it, by resolved path, so that a data set's item key covers the
content of each file its scene reads, not only the scene file (``tools.batch``); and the pixels
of the images it decoded, held to ``MAX_SCENE_TEXELS`` from each image's header before its
pixels are decoded (a texture bomb: hundreds of materials naming one small file of 8192²
blank pixels, or a dozen such images in a glTF). ``EncodedImage`` is an image a mesh file
names, kept encoded until a mesh that is drawn with it asks for its pixels, so an image that
nothing uses is never read or decoded.
"""

from __future__ import annotations

import contextvars
import hashlib
import io
import os
import re
import stat
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import SceneError
from .checks import MAX_SIDE, show_value

MAX_IMAGE_BYTES = 1 << 29  # an image file (compressed) of at most 8192² pixels, generously
# The pixels of all the images one scene decodes (each mesh part's texture counted, so a file
# that textures two parts counts twice): four images of the largest side, about 4 GiB as the
# float32 RGB mipmapped textures they become (16 bytes a texel), a quarter of the render's
# memory budget (validate.MAX_BUFFER_BYTES). Checked from each image's header, before decoding.
MAX_SCENE_TEXELS = 4 * MAX_SIDE * MAX_SIDE

_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:")  # a URI scheme: file:, http:, data: (where not read)
ALLOW_HINT = "--allow-folder DIR allows a folder; docs/scenes.md, \"Files a scene names\""


def allowed_folders(folders) -> tuple[Path, ...]:
    """The folders a user allowed (``--allow-folder``, ``allow=``), resolved (``realpath``);
    SceneError naming ``allow`` for one that is not an existing folder."""
    if isinstance(folders, (str, os.PathLike)):
        folders = (folders,)
    out = []
    for f in folders or ():
        if not isinstance(f, (str, os.PathLike)) or not os.fspath(f) or "\0" in os.fspath(f):
            raise SceneError(f"allow: expected a folder path, got {show_value(f, 200)}")
        real = Path(os.path.realpath(os.path.expanduser(os.fspath(f))))
        if not real.is_dir():
            raise SceneError(f"allow: {show_value(os.fspath(f), 200)} is not a folder")
        out.append(real)
    return tuple(out)


def _within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def confined(ref, base, where: str, allow: tuple[Path, ...] = (), hint: str = ALLOW_HINT) -> Path:
    """The file that ``ref`` names, read by a file in the folder ``base`` (module docstring):
    its resolved path, inside ``base`` (resolved) or an ``allow``-ed folder (``allowed_folders``);
    otherwise a one-line SceneError prefixed by ``where`` (the naming file and key) that ends
    with ``hint`` (what the user can do: allow a folder, or, for a path written to, name it on
    the command line)."""
    if not isinstance(ref, str) or not ref or "\0" in ref:
        raise SceneError(f"{where}: expected a file path, got {show_value(ref)}")
    home = Path(os.path.realpath(base))
    if _SCHEME.match(ref):
        raise SceneError(f"{where}: {show_value(ref, 200)}: a URI ({ref.split(':', 1)[0][:20]}:), not a path: only "
                         f"paths relative to the folder of the file that names it are used")
    if ref.startswith("~"):
        target, why = Path(os.path.realpath(os.path.expanduser(ref))), "a home-folder path (~)"
    elif os.path.isabs(ref):
        target, why = Path(os.path.realpath(ref)), "an absolute path"
    else:
        target = Path(os.path.realpath(home / ref))
        if _within(target, home):
            return target
        why = "leads out of the folder of the file that names it (.. or a symbolic link)"
    if any(_within(target, a) for a in allow):
        return target
    raise SceneError(f"{where}: {show_value(ref, 200)}: {why}; it resolves to {show_value(str(target), 200)}, "
                     f"outside {show_value(str(home), 200)}: refused ({hint})")


class SceneReads:
    """What one load of a scene read (module docstring): ``files`` maps each file's resolved path
    to the SHA-256 of its bytes; ``texels`` counts the pixels of the images decoded so far."""

    def __init__(self):
        self.files: dict[str, str] = {}
        self.texels = 0

    def charge(self, width: int, height: int, path, what: str) -> None:
        """Count one more image of ``width`` x ``height`` pixels (from its header, before it is
        decoded); SceneError naming ``path`` and the limit when the scene's total would pass
        ``MAX_SCENE_TEXELS``."""
        total = self.texels + width * height
        if total > MAX_SCENE_TEXELS:
            raise SceneError(f"{path}: {what}: its {width}x{height} pixels bring the images this scene decodes to "
                             f"{total} pixels, more than the {MAX_SCENE_TEXELS} one scene may decode "
                             f"(MAX_SCENE_TEXELS; docs/scenes.md, \"Limits that involve several keys\")")
        self.texels = total


_READS: contextvars.ContextVar[SceneReads | None] = contextvars.ContextVar("softpond_scene_reads", default=None)


@contextmanager
def scene_reads():
    """The ``SceneReads`` of the scene being loaded in this thread: a fresh one, or the one of a
    load already under way (``load_scene`` opens one; a caller that wants the account of a load,
    ``tools.batch.check_items``, opens it around the call)."""
    current = _READS.get()
    if current is not None:
        yield current
        return
    current = SceneReads()
    token = _READS.set(current)
    try:
        yield current
    finally:
        _READS.reset(token)


def charge_texels(width: int, height: int, path, what: str) -> None:
    """``SceneReads.charge`` of the scene being loaded (none outside a load: one image alone is
    held to ``MAX_SIDE`` per side)."""
    reads = _READS.get()
    if reads is not None:
        reads.charge(width, height, path, what)


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def read_regular_file(path, what: str, limit: int) -> bytes:
    """The bytes of the regular file ``path`` (at most ``limit`` of them); SceneError otherwise."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise SceneError(f"{path}: {what} file not found") from None
    except IsADirectoryError:
        raise SceneError(f"{path}: {what} must be a regular file, got a folder") from None
    except OSError as e:
        raise SceneError(f"{path}: cannot read the {what} file ({e.strerror or type(e).__name__})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
            raise SceneError(f"{path}: {what} must be a regular file, got {kind}")
        size = os.fstat(fd).st_size
        if size > limit:
            raise SceneError(f"{path}: {what} file is {size} bytes, more than the {limit} allowed")
        chunks, total = [], 0
        while True:  # the size can change while reading: the limit is enforced on what is read
            chunk = os.read(fd, min(1 << 20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise SceneError(f"{path}: {what} file is more than the {limit} bytes allowed")
        data = b"".join(chunks)
        reads = _READS.get()
        if reads is not None:
            reads.files[os.path.realpath(path)] = hashlib.sha256(data).hexdigest()
        return data
    except OSError as e:
        raise SceneError(f"{path}: cannot read the {what} file ({e.strerror or type(e).__name__})") from None
    finally:
        os.close(fd)


def image_size(data: bytes, path, what: str) -> tuple[int, int]:
    """(width, height) of an image's bytes, from its header alone (PIL reads no pixel before
    ``load``), held to ``MAX_SIDE``; SceneError naming ``path`` and ``what`` it is."""
    return _read_image(data, path, what, decode=False)


def decode_rgb(data: bytes, path, what: str, charge: bool = True) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit gray/RGB(A)/palette image's bytes; SceneError naming
    ``path`` (the file, or the file and the part of it the image is) and ``what`` it is. The
    size in the header is checked before any pixel is decoded, against ``MAX_SIDE`` and (unless
    the caller counted it already, ``charge=False``) the scene's ``MAX_SCENE_TEXELS``
    (``scene_reads``), so a huge (or lying) header is refused without allocating."""
    return _read_image(data, path, what, decode=True, charge=charge)


def _read_image(data: bytes, path, what: str, decode: bool, charge: bool = True):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the size is checked below
            with Image.open(io.BytesIO(data)) as im:
                mode = im.mode
                if max(im.size) > MAX_SIDE:
                    raise SceneError(f"{path}: {what} must be at most {MAX_SIDE} pixels per side, "
                                     f"got {im.size[0]}x{im.size[1]}")
                if not decode:
                    return im.size
                if charge:
                    charge_texels(im.size[0], im.size[1], path, what)
                im.load()
                a = np.asarray(im.convert("RGB")) if mode in ("L", "LA", "P", "RGB", "RGBA") else None
    except Image.DecompressionBombError:  # PIL refuses headers over ~179 Mpx before we can look
        raise SceneError(f"{path}: {what} must be at most {MAX_SIDE} pixels per side") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        if isinstance(e, SceneError):
            raise
        raise SceneError(f"{path}: {what} is not a readable image ({type(e).__name__})") from None
    if a is None:
        raise SceneError(f"{path}: {what} must be an 8-bit gray/RGB(A) image, got image mode {mode!r}")
    return a


class EncodedImage:
    """An 8-bit image a mesh file names (module docstring), not decoded yet: ``data``, its bytes
    (embedded in the mesh file), or ``path``, its file (read when first needed). ``label`` names
    it in messages (``decode_rgb``'s ``path``), after ``outer`` (the file that names it) when
    given. Its user counts it against the scene's pixels (``charge``, once per texture made of
    it), then takes its ``pixels`` (decoded once)."""

    def __init__(self, label, what: str, *, data: bytes | None = None, path: Path | None = None, outer=None):
        self.label, self.what, self.data, self.path, self.outer = label, what, data, path, outer
        self._pixels = None

    def _named(self, get):
        """``get()``, its SceneError prefixed by the file that names the image."""
        try:
            return get()
        except SceneError as e:
            if self.outer is None:
                raise
            raise SceneError(f"{self.outer}: {e}") from None

    def _bytes(self) -> bytes:
        if self.data is None:
            self.data = read_regular_file(self.path, self.what, MAX_IMAGE_BYTES)
        return self.data

    def charge(self) -> None:
        """Count one texture of this image against the scene's ``MAX_SCENE_TEXELS``, from its
        header (``image_size``): nothing is decoded."""
        def count():
            w, h = image_size(self._bytes(), self.label, self.what)
            charge_texels(w, h, self.label, self.what)

        self._named(count)

    def pixels(self) -> np.ndarray:
        """(H, W, 3) uint8, decoded the first time (the caller ``charge``-d each use)."""
        if self._pixels is None:
            self._pixels = self._named(lambda: decode_rgb(self._bytes(), self.label, self.what, charge=False))
        return self._pixels
