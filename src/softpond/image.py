"""Images out: float -> UNORM8 as a GPU writes it, atomic PNG/NPY/EXR files, stage previews.

UNORM conversion (D3D11/Vulkan; docs/reference.md, "Rasterization and sampling rules"):
clamp to [0, 1], multiply by 255, add 0.5, truncate. Colours are stored as they are computed (linear values, no sRGB encoding), as the
demo's D3D9 render targets did.

Nothing is half-written: every file goes to a temporary name in the same folder first, is
fsynced and renamed over the target (``outputs.write_file``), so an interrupted write leaves the
old file or none; sets of files (a stage folder) are switched as a whole (``outputs.AtomicSet``,
docs/reproducibility.md).
"""

from __future__ import annotations

import io

import numpy as np
from . import threads
from .jit import njit, prange
from .shading import formulas
from PIL import Image, ImageDraw

_F0, _F1, _HALF, _F255 = np.float32(0.0), np.float32(1.0), np.float32(0.5), np.float32(255.0)


def to_unorm8(x: np.ndarray) -> np.ndarray:
    """float -> uint8: clamp to [0, 1], ×255, +0.5, truncate (NaN -> 0)."""
    x = np.array(x, dtype=np.float32)  # a copy, updated in place:
    np.fmax(x, np.float32(0.0), out=x)  # min(max(x, 0), 1) * 255 + 0.5; fmax takes NaN to 0
    np.minimum(x, np.float32(1.0), out=x)
    x *= np.float32(255.0)
    x += np.float32(0.5)
    return x.astype(np.uint8)


@njit(parallel=True)
def _unorm8_kernel(x):
    rows = x.shape[0]
    for i in prange(rows):
        for j in range(x.shape[1]):
            for c in range(x.shape[2]):
                v = x[i, j, c]
                v = v if v >= _F0 else _F0  # np.fmax(v, 0): NaN and below 0 to 0
                v = v if v < _F1 else _F1  # np.minimum(v, 1)
                q = np.uint8(v * _F255 + _HALF)  # truncation, as astype(uint8)
                x[i, j, c] = np.float32(q) / _F255


@njit(parallel=True)
def _saturate_kernel(flat):
    step = 1 << 14
    for c in prange((flat.shape[0] + step - 1) // step):
        for i in range(c * step, min(flat.shape[0], c * step + step)):
            flat[i] = formulas.saturate(flat[i])


def saturate_in_place(x: np.ndarray) -> np.ndarray:
    """``x`` (a C-contiguous float32 or float64 array) clamped to [0, 1] in place and
    returned, by ``formulas.saturate`` (NaN kept), on all threads: the frame's final colour,
    one pass instead of NumPy's two over the whole frame."""
    if not (isinstance(x, np.ndarray) and x.dtype in (np.float32, np.float64) and x.flags.c_contiguous):
        raise ValueError(f"saturate_in_place takes a C-contiguous float array, got {getattr(x, 'dtype', x)!r}")
    with threads.sized("texels", x.size):
        _saturate_kernel(x.reshape(-1))
    return x


def quantize_unorm8(x: np.ndarray) -> np.ndarray:
    """``x`` (H, W, C) float32 as an 8-bit UNORM target stores it, in place and returned:
    ``to_unorm8(x) / 255`` in float32 (the same operations in one pass, no temporaries)."""
    if not (isinstance(x, np.ndarray) and x.dtype == np.float32 and x.ndim == 3):
        raise ValueError(f"quantize_unorm8 takes an (H, W, C) float32 array, got {getattr(x, 'shape', x)!r}")
    _unorm8_kernel(x)
    return x


def atomic_write_bytes(path, data: bytes) -> None:
    """Write a file atomically and durably (``outputs.write_file``: temporary, fsync, rename)."""
    from .outputs import write_file

    write_file(path, data)


# zlib levels: Pillow's default (6) for files kept in the repository (docs, goldens); FAST_PNG
# (1) where the write is on the clock, e.g. ``softpond render``: a 512 x 512 frame takes about a
# quarter of the time (~20 ms instead of ~80) for a file ~10% larger. The pixels are the same at
# any level (what the goldens hash is the decoded pixels, docs/reproducibility.md).
DEFAULT_PNG = -1
FAST_PNG = 1


def png_bytes(rgb8: np.ndarray, compress_level: int = DEFAULT_PNG) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb8).save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def write_png(path, image: np.ndarray, compress_level: int = DEFAULT_PNG) -> None:
    """Write a float image (H, W), (H, W, 3) or a uint8 one as PNG, atomically
    (``compress_level``: the zlib level, see ``FAST_PNG``)."""
    arr = image if image.dtype == np.uint8 else to_unorm8(image)
    atomic_write_bytes(path, png_bytes(arr, compress_level))


def npy_bytes(array: np.ndarray) -> bytes:
    """The ``.npy`` file of an array (C order, no pickle)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def write_npy(path, array: np.ndarray) -> None:
    atomic_write_bytes(path, npy_bytes(array))


# OpenEXR (optional extra ``softpond[exr]``): float stages for float image viewers (tev, Nuke,
# OpenImageIO's iv). docs/stages.md: a stage's channels are its row of ``stages.STAGES``.
EXR_ATTR_STAGE, EXR_ATTR_CHANNELS = "softpond_stage", "softpond_channels"


def exr_channel_names(name: str, depth: int) -> tuple[str, ...]:
    """The EXR channel names of a stage with ``depth`` channels: r, g, b as R, G, B (what every
    viewer shows as colour), a single channel as Y (shown grey), other channels by the stage
    table's names (x, y, z; u, v); a stage not in the table: R, G, B / Y / c0, c1, ..."""
    from .stages import BY_NAME

    stage = BY_NAME.get(name)
    names = stage.channels if stage is not None and stage.depth == depth else None
    if names is None:
        names = ("r", "g", "b") if depth == 3 else tuple(f"c{k}" for k in range(depth)) if depth > 1 else ()
    if not names:
        return ("Y",)
    return tuple(c.upper() if names == ("r", "g", "b") else c for c in names)


def _openexr():
    try:
        import OpenEXR
    except ImportError:
        raise ImportError("OpenEXR output needs the openexr package: pip install 'softpond[exr]'") from None
    return OpenEXR


def exr_bytes(name: str, array: np.ndarray) -> bytes:
    """A float32 stage as a scanline OpenEXR file (ZIP, lossless: every float32 bit kept, NaN
    payloads included), one FLOAT channel per stage channel (``exr_channel_names``); the stage's
    name and its channel order are header attributes."""
    import tempfile
    from pathlib import Path

    OpenEXR = _openexr()
    a = np.asarray(array)
    if a.dtype != np.float32 or a.ndim not in (2, 3):
        raise ValueError(f"{name}: EXR stages are float32 (H, W) or (H, W, C), got {a.dtype} {list(a.shape)}")
    planes = a[..., None] if a.ndim == 2 else a
    names = exr_channel_names(name, planes.shape[2])
    channels = {c: np.ascontiguousarray(planes[..., k]) for k, c in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              EXR_ATTR_STAGE: name, EXR_ATTR_CHANNELS: ",".join(names)}
    with tempfile.TemporaryDirectory() as tmp:  # the binding writes files, not buffers
        path = Path(tmp) / "stage.exr"
        with OpenEXR.File(header, channels) as f:
            f.write(str(path))
        return path.read_bytes()


def read_exr(path) -> np.ndarray:
    """A stage written by ``exr_bytes``: float32 (H, W) for one channel, else (H, W, C) in the
    stage's channel order. ValueError naming the file when it is not such an EXR."""
    OpenEXR = _openexr()
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            # copied inside: closing the file empties the binding's header and channel dicts
            header = dict(f.header())
            channels = {k: np.array(v.pixels, dtype=np.float32, copy=True) for k, v in f.channels().items()}
    except Exception as e:  # noqa: BLE001 - the binding raises RuntimeError and others
        raise ValueError(f"{path}: not a readable OpenEXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    order = str(header.get(EXR_ATTR_CHANNELS, "")).split(",")
    if set(order) != set(channels):
        raise ValueError(f"{path}: channels {sorted(channels)} do not match its {EXR_ATTR_CHANNELS} attribute {order}")
    planes = [channels[c] for c in order]
    return planes[0].copy() if len(planes) == 1 else np.stack(planes, axis=-1)


def stage_preview(name: str, arr: np.ndarray) -> np.ndarray:
    """A stage as an RGB uint8 picture, encoded as its row of ``softpond.stages.STAGES`` says
    (``Stage.preview``, described in ``stages.PREVIEWS`` and docs/stages.md); any other array
    as it is. One channel is grey, two are red and green."""
    from .stages import BY_NAME

    encoding = BY_NAME[name].preview if name in BY_NAME else "as is"
    a = np.asarray(arr, dtype=np.float32)
    if encoding == "depth":
        lo, hi = float(a.min()), float(a[a < 1.0].max()) if np.any(a < 1.0) else 1.0
        a = (a - lo) / max(hi - lo, 1e-12)
    elif encoding == "vector":
        a = np.where(np.any(a != 0, axis=-1, keepdims=True), 0.5 * a + 0.5, 0.0)
    elif encoding == "signed":
        scale = max(float(np.abs(a).max()), 1e-12)
        a = 0.5 + 0.5 * a / scale
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    elif a.shape[-1] == 2:
        a = np.concatenate([a, np.zeros(a.shape[:-1] + (1,), np.float32)], axis=-1)
    return to_unorm8(a)


def contact_sheet(previews: dict[str, np.ndarray], tile: int = 256, columns: int = 4) -> np.ndarray:
    """Tile named previews into one labelled sheet (uint8 RGB). Each preview keeps its aspect
    ratio: it is scaled (nearest) to fit a ``tile`` x ``tile`` cell and centred in it."""
    names = list(previews)
    rows = (len(names) + columns - 1) // columns
    label = 14
    sheet = Image.new("RGB", (columns * tile, rows * (tile + label)), (32, 32, 32))
    draw = ImageDraw.Draw(sheet)
    for k, name in enumerate(names):
        h, w = previews[name].shape[:2]
        scale = tile / max(w, h)
        fit = (max(1, round(w * scale)), max(1, round(h * scale)))
        img = Image.fromarray(previews[name]).resize(fit, Image.NEAREST)
        x, y = (k % columns) * tile, (k // columns) * (tile + label)
        sheet.paste(img, (x + (tile - fit[0]) // 2, y + label + (tile - fit[1]) // 2))
        draw.text((x + 3, y + 1), name, fill=(230, 230, 230))
    return np.asarray(sheet)
