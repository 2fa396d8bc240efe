"""raster.buffers: render targets' blocks reused between frames, never while an array uses them."""

from __future__ import annotations

import gc
import resource

import numpy as np

from softpond import render
from softpond.raster import buffers


def test_a_block_is_reused_only_when_no_array_uses_it():
    buffers.release()
    a = buffers.empty((512, 512, 3), np.float32)
    view = a.reshape(-1, 3)[7:].T  # a view of a view: its base is the block's one array
    del a
    gc.collect()
    assert buffers.kept_bytes() == 0  # the view still uses the block
    b = buffers.empty((512, 512, 3), np.float32)
    assert not np.shares_memory(b, view)
    del view
    assert buffers.kept_bytes() == 512 * 512 * 3 * 4
    c = buffers.empty((512 * 512 * 3,), np.float32)
    assert buffers.kept_bytes() == 0 and not np.shares_memory(b, c)
    assert c.flags.writeable and c.flags.c_contiguous and c.shape == (512 * 512 * 3,)


def test_small_buffers_and_the_cap():
    buffers.release()
    small = buffers.empty((10, 10), np.float32)
    assert small.flags.owndata  # malloc's own: too small to keep
    big = [buffers.empty((buffers.KEEP_BYTES // 4 // 3 + 1,), np.float32) for _ in range(4)]
    del big
    assert 0 < buffers.kept_bytes() <= buffers.KEEP_BYTES
    buffers.release()
    assert buffers.kept_bytes() == 0


def test_a_kept_frame_keeps_its_bits_while_later_frames_render():
    """A caller that keeps a frame keeps its targets: later frames, which take free blocks,
    never write into them."""
    first = render(size=(256, 256), time=0.5)
    copies = {k: v.copy() for k, v in first.stages.items()}
    vis = {k: (p.vis.tri_id.copy(), p.vis.depth.copy()) for k, p in first.passes.items()}
    for t in (1.5, 2.5, 3.5):
        render(size=(256, 256), time=t)
        render(size=(256, 256), time=t, stages=None)
    for k, v in copies.items():
        assert np.array_equal(first.stages[k], v, equal_nan=True), k
    for k, (ids, depth) in vis.items():
        assert np.array_equal(first.passes[k].vis.tri_id, ids) and np.array_equal(first.passes[k].vis.depth, depth)


def test_later_frames_clear_without_page_faults():
    """The third frame of a size reuses the frames' targets before it: it faults almost no page
    in (without the reuse, 4,400 faults a frame at 512²: glibc maps fresh blocks of a few
    megabytes each time), and its bits are those of the first."""
    buffers.release()
    one = render(size=(512, 512), stages=None).final
    render(size=(512, 512), stages=None)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    again = render(size=(512, 512), stages=None).final
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    assert faults < 250, faults
    assert np.array_equal(again, one)


def test_frames_rendered_by_two_python_threads_at_once_keep_their_bits():
    """Two threads of one process render at once (a Dask worker's threads): each frame's blocks
    are its own, so every frame has the bits it has when rendered alone."""
    from concurrent.futures import ThreadPoolExecutor

    times = (0.25, 0.75, 1.25, 1.75)
    alone = {t: render(size=(192, 192), time=t, stages=None).final for t in times}
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(lambda t: (t, render(size=(192, 192), time=t, stages=None).final), times * 3))
    for t, final in together:
        assert np.array_equal(final, alone[t]), t
