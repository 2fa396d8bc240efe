"""Frame-sized buffers' memory, kept from one frame for the next (``empty``, ``copy``).

A frame makes about twenty buffers of a few megabytes: each pass's triangle ids, barycentrics,
depth and colour target (cleared by ``rasterize.filled``), its pixel lists and interpolated
attributes (``interpolate``), the water's mask and stages. Fresh from the allocator, a block
of that size is mapped anew each time (glibc's malloc maps large blocks and gives them back
when they are freed), so its first writes are page faults: 4,400 per frame at 512², which cost
this 2-core virtual machine 9 of the frame's 11 ms of clears (``scripts/ab_frames.py`` counts
them; docs/performance.md, "Page faults, repeated derivatives, one-level lookups"). Here a
block goes back to a free list when the last array on it is gone, and the next request of its
size takes it, its pages already mapped.

- Only softpond's own buffers are kept: malloc, and the program that imports softpond, keep
  their settings (a process-wide ``mallopt`` or ``MALLOC_MMAP_THRESHOLD_`` does the same for
  every allocation, but behind the program's back).
- A block is reused only when no array uses it: ``empty`` hands out an array made on the block
  (``np.frombuffer``), whose views all keep that one array alive (NumPy collapses a view's
  ``base`` no further than an array that does not own its memory), and a ``weakref.finalize``
  on it returns the block. A frame the caller keeps keeps its blocks.
- At most ``KEEP_BYTES`` of free blocks are kept (about a 1024² frame's); others are freed.
  ``release`` frees them all.
- Contents are not cleared: ``empty`` is ``np.empty``, and its callers write every element
  (``filled`` clears, ``copy`` copies).
"""

from __future__ import annotations

import threading
import weakref

import numpy as np

KEEP_BYTES = 256 * 2**20  # free blocks kept for later frames, at most
MIN_BYTES = 256 * 2**10  # smaller buffers come from malloc's heap, which reuses them anyway

_lock = threading.RLock()  # re-entrant: a finalizer may run while the lock is held
_free: dict[int, list[bytearray]] = {}
_kept = [0]  # bytes in _free


def empty(shape, dtype) -> np.ndarray:
    """``np.empty(shape, dtype)``, on a block of an earlier frame where one of its size is free."""
    dt = np.dtype(dtype)
    n = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
    if n < MIN_BYTES:
        return np.empty(shape, dt)
    with _lock:
        blocks = _free.get(n)
        block = blocks.pop() if blocks else None
        if block is not None:
            _kept[0] -= n
    if block is None:
        block = bytearray(n)
    owner = np.frombuffer(block, dtype=dt)
    weakref.finalize(owner, _give_back, block).atexit = False
    return owner.reshape(shape)


def copy(a: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of ``a`` made with ``empty``."""
    out = empty(a.shape, a.dtype)
    np.copyto(out, a)
    return out


def _give_back(block: bytearray) -> None:
    n = len(block)
    with _lock:
        if _kept[0] + n <= KEEP_BYTES:
            _free.setdefault(n, []).append(block)
            _kept[0] += n


def kept_bytes() -> int:
    """The bytes of free blocks kept now."""
    return _kept[0]


def release() -> None:
    """Free every kept block (the next frame's targets are mapped anew)."""
    with _lock:
        _free.clear()
        _kept[0] = 0
