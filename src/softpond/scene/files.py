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
"""

from __future__ import annotations

import io
import os
import stat
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from . import SceneError
from .checks import MAX_SIDE

MAX_IMAGE_BYTES = 1 << 29  # an image file (compressed) of at most 8192² pixels, generously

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
