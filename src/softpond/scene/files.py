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
"""

from __future__ import annotations

import io
import os
import re
import stat
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import SceneError
from .checks import MAX_SIDE, show_value

MAX_IMAGE_BYTES = 1 << 29  # an image file (compressed) of at most 8192² pixels, generously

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


def confined(ref, base, where: str, allow: tuple[Path, ...] = ()) -> Path:
    """The file that ``ref`` names, read by a file in the folder ``base`` (module docstring):
    its resolved path, inside ``base`` (resolved) or an ``allow``-ed folder (``allowed_folders``);
    otherwise a one-line SceneError prefixed by ``where`` (the naming file and key)."""
    if not isinstance(ref, str) or not ref or "\0" in ref:
        raise SceneError(f"{where}: expected a file path, got {show_value(ref)}")
    home = Path(os.path.realpath(base))
    if _SCHEME.match(ref):
        raise SceneError(f"{where}: {show_value(ref, 200)}: a URI ({ref.split(':', 1)[0][:20]}:), not a path: only "
                         f"paths relative to the folder of the file that names it are read")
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
                     f"outside {show_value(str(home), 200)}: refused ({ALLOW_HINT})")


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
        return b"".join(chunks)
    except OSError as e:
        raise SceneError(f"{path}: cannot read the {what} file ({e.strerror or type(e).__name__})") from None
    finally:
        os.close(fd)


def decode_rgb(data: bytes, path, what: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit gray/RGB(A)/palette image's bytes; SceneError naming
    ``path`` (the file, or the file and the part of it the image is) and ``what`` it is. The
    size in the header is checked before any pixel is decoded, so a huge (or lying) header is
    refused without allocating."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the size is checked below
            with Image.open(io.BytesIO(data)) as im:
                mode = im.mode
                if max(im.size) > MAX_SIDE:
                    raise SceneError(f"{path}: {what} must be at most {MAX_SIDE} pixels per side, "
                                     f"got {im.size[0]}x{im.size[1]}")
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
