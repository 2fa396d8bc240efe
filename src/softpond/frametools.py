"""A frame in a Python session or a notebook: save a stage, compare two frames, show a frame.

``Frame.save(stage, path)`` (``save_stage``) writes one stage as the command line writes it:
``.png`` its picture (``final`` and the other colour stages as the 8-bit values
``softpond render -o`` writes; the others as the preview docs/stages.md describes), ``.npy``
its float32 values, ``.exr`` an OpenEXR file with the stage's channel names (``softpond[exr]``);
atomically (``outputs.write_file``), the path checked first (``outputs.file_target``).

``compare_frames(a, b)`` is ``softpond compare`` on two frames in memory: every stage both
have, through the same metric function (``tools.compare.compare_arrays``), profile and domains
(the water stages count the water pixels of frame ``a``, the reference, ``scene`` the others:
``b``'s own water mask never moves them), in the same report form (``tools.compare.format_report`` prints it). The one thing it lacks is the edge
mask, which needs a port kit's triangle buffers: it compares as ``softpond compare
--no-edge-mask`` does.

In Jupyter a ``Frame`` shows its final image and a strip of every stage it kept
(``Frame._repr_png_``, ``Frame._repr_html_``: ``frame_png``, ``frame_html``).
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import numpy as np

SAVE_SUFFIXES = (".png", ".npy", ".exr")
STRIP_TILE = 128  # pixels per stage in a notebook's stage strip


def frame_stage(frame, stage: str) -> np.ndarray:
    if not isinstance(stage, str) or stage not in frame.stages:
        from .scene.checks import show_value

        raise ValueError(f"stage {show_value(stage, 40)}: not in this frame (it has {', '.join(frame.stages)}; "
                         "render(stages='all') keeps every one)")
    return frame.stages[stage]


def stage_bytes(name: str, arr: np.ndarray, suffix: str, preview: np.ndarray | None = None) -> bytes:
    """The bytes of a stage's file of type ``suffix`` (``.png``, ``.npy``, ``.exr``), as
    ``softpond render --stages`` writes them (``stage_files``); ``preview``: the stage's 8-bit
    preview when the caller has made it already (``image.stage_preview``)."""
    from .image import FAST_PNG, exr_bytes, npy_bytes, png_bytes, stage_preview

    if suffix == ".png":
        return png_bytes(stage_preview(name, arr) if preview is None else preview, FAST_PNG)
    if suffix == ".npy":
        return npy_bytes(arr)
    return exr_bytes(name, arr)  # the stage's channel names (image.exr_channel_names)


def is_stage_folder(folder) -> bool:
    """A folder ``render --stages`` wrote (``stage_files``): only ``*.png``/``*.npy``/``*.exr``
    files and the temporaries of a killed write, with its ``contact_sheet.png``. ``render``
    replaces such a folder as a whole; ``compare`` takes it for a REFERENCE (no kit needed)."""
    from .outputs import is_temporary

    folder = Path(folder)
    try:
        ok = all(e.is_file() and not e.is_symlink() and (e.suffix in (".png", ".npy", ".exr") or is_temporary(e.name))
                 for e in folder.iterdir())
    except OSError:
        return False
    return ok and (folder / "contact_sheet.png").is_file()


def stage_files(frame, fmt: str = "npy"):
    """(file name, bytes) of a stage folder, as ``render --stages`` writes it: per stage its PNG
    preview and its float files (``fmt``: npy, exr or both), then ``contact_sheet.png``."""
    from .image import FAST_PNG, contact_sheet, png_bytes, stage_preview

    previews = {}
    for name, arr in frame.stages.items():
        previews[name] = stage_preview(name, arr)
        yield f"{name}.png", stage_bytes(name, arr, ".png", previews[name])
        for suffix in (".npy", ".exr"):
            if fmt in (suffix[1:], "both"):
                yield f"{name}{suffix}", stage_bytes(name, arr, suffix)
    yield "contact_sheet.png", png_bytes(contact_sheet(previews), FAST_PNG)


def save_stage(frame, stage: str, path) -> Path:
    """Write ``frame[stage]`` to ``path`` by its suffix (module docstring); the path written.
    ValueError naming the stage, the suffix or the path before anything is written."""
    from .outputs import file_target, write_file

    arr = frame_stage(frame, stage)
    suffix = Path(path).suffix.lower()
    if suffix not in SAVE_SUFFIXES:
        raise ValueError(f"path {str(path)!r}: expected a name ending in {', '.join(SAVE_SUFFIXES)}")
    if suffix == ".exr":
        from .image import _openexr

        _openexr()  # the optional extra, before any work
    target = file_target(path, "path")
    write_file(target, stage_bytes(stage, arr, suffix))
    return target




def frame_png(frame) -> bytes:
    """The final image as PNG bytes: the pixels ``softpond render -o`` writes."""
    from .image import png_bytes, to_unorm8

    return png_bytes(to_unorm8(frame.final))


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def frame_repr(frame) -> str:
    """``repr(frame)``: one short line (its size, its stages, how long it took), not the arrays:
    a frame's default dataclass repr printed every stage's values, tens of thousands of
    characters for one ``frame`` typed at a prompt."""
    final = getattr(frame, "final", None)
    h, w = np.shape(final)[:2] if np.ndim(final) >= 2 else (0, 0)
    names = list(getattr(frame, "stages", {}) or {})
    shown = ", ".join(names) if len(names) <= 4 else f"{', '.join(names[:2])}, ..., {names[-1]}"
    ms = (getattr(frame, "stats", {}) or {}).get("ms", {}).get("total")
    return (f"<softpond Frame {w}x{h}, {len(names)} stage{'s' if len(names) != 1 else ''}"
            + (f" ({shown})" if names else "") + ("" if ms is None else f", rendered in {ms:.0f} ms") + ">")


def strip_picture(name: str, arr) -> np.ndarray:
    """A stage's picture for the notebook strip: its preview (``image.stage_preview``) when it
    is a picture's shape, else the first 3 channels of a stage with more (an array one adds to
    ``frame.stages`` may have any number; a deeper array's trailing axes count as channels),
    a black pixel for what has no (H, W); never an error for a stage the frame holds."""
    from .image import stage_preview

    a = np.asarray(arr)
    if a.ndim == 3 and a.shape[2] > 3:
        a = a[..., :3]
    elif a.ndim > 3:
        a = a.reshape(a.shape[:2] + (-1,))[..., :3]
    if a.ndim < 2 or a.size == 0:
        return np.zeros((1, 1, 3), np.uint8)
    return stage_preview(name, a)


# Stages too faint to see as they are: the strip scales them by 1 / their largest value (the
# specular term is below 1/255 on nearly every water pixel, a black tile), and shrinks them
# keeping each block's brightest pixel, so that its few bright highlights are not dropped.
STRIP_SCALED = ("specular",)
THUMB_BORDER = "border:1px solid #999"  # every picture framed: white map areas meet a white page


def strip_tile(name: str, arr) -> tuple[np.ndarray, str]:
    """A stage's picture in the notebook strip, at most ``STRIP_TILE`` pixels a side (every
    step-th pixel, as the contact sheet), and the note shown under it: "" or, for a stage of
    ``STRIP_SCALED``, how it was scaled (``x1/M``, M its largest value) and shrunk."""
    a, note = np.asarray(arr), ""
    if name in STRIP_SCALED and a.size and np.isfinite(a).all() and float(a.max()) > 0.0:
        top = float(a.max())
        a, note = a / np.float32(top), f"x1/{top:.3g} (its max)"
    pic = strip_picture(name, a)
    ph, pw = pic.shape[:2]
    step = max(1, -(-max(ph, pw) // STRIP_TILE))
    if note and step > 1:  # the brightest of each step x step block
        hh, ww = -(-ph // step) * step, -(-pw // step) * step
        padded = np.zeros((hh, ww) + pic.shape[2:], pic.dtype)
        padded[:ph, :pw] = pic
        pic = padded.reshape(hh // step, step, ww // step, step, -1).max(axis=(1, 3))
        note += f", brightest of each {step}x{step}"
    else:
        pic = pic[::step, ::step]
    return np.ascontiguousarray(pic), note


def frame_html(frame) -> str:
    """The final image, then a strip of every kept stage's preview (``strip_tile``: at most
    ``STRIP_TILE`` pixels each, a faint stage scaled and said so, named), each framed, as one
    HTML fragment with the images inline."""
    from .image import png_bytes

    h, w = frame.final.shape[:2]
    stats = frame.stats
    about = f"{w} x {h}"
    if "ms" in stats:
        about += f", {stats['ms']['total']:.0f} ms"
    if stats.get("skipped"):
        about += f", skipped: {len(stats['skipped'])}"
    cells = []
    for name, arr in frame.stages.items():
        pic, note = strip_tile(name, arr)
        shown = f'<div style="font:10px monospace;color:#666">{html.escape(note)}</div>' if note else ""
        cells.append(f'<figure style="display:inline-block;margin:2px;text-align:center">'
                     f'<img src="{_data_uri(png_bytes(pic))}" '
                     f'style="image-rendering:pixelated;{THUMB_BORDER}" title="{html.escape(name)}">'
                     f'{shown}<figcaption style="font:11px monospace">{html.escape(name)}</figcaption></figure>')
    return (f'<div class="softpond-frame"><img src="{_data_uri(frame_png(frame))}" alt="final" '
            f'style="{THUMB_BORDER}">'
            f'<div style="font:12px monospace">softpond Frame: {html.escape(about)}</div>'
            f'<div style="white-space:nowrap;overflow-x:auto">{"".join(cells)}</div></div>')
