"""Reading the files a scene names (the scene file, heightmaps, textures, bias maps), safely.

A path given by a user may name anything: a FIFO (``open`` for reading blocks until a writer
comes), a character device such as ``/dev/zero`` (reads never end), a folder, a file of
gigabytes. ``read_regular_file`` opens without blocking, refuses everything that is not a
regular file by what ``fstat`` says of the open descriptor (so a swap of the path between a
check and the open cannot slip a FIFO in), and reads at most ``limit`` bytes: the caller gets
the whole file or a ``SceneError`` naming it, never a hang or an unbounded read.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from . import SceneError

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
