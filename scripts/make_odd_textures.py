#!/usr/bin/env python
"""Write the odd-sized material textures of the ``odd_textures`` golden case.

``src/softpond/data/scenes/odd_textures/``: ``sand_37x23.png`` and ``stone_23x37.png``, 8-bit RGB,
each a tileable fBm blend of the default textures' two colours (``scene.noise.fbm_image``,
``scene.materialmaps``' palette) at a size that is no power of two, so that their mip chains
(37x23, 18x11, 9x5, 4x2, 2x1, 1x1) and their wrapped addressing are judged in every port.
Deterministic: rerunning rewrites the same pixels (each file written whole, a temporary renamed
over it). ``--check`` writes nothing and exits 1, naming the file, where a committed texture's
pixels are not what this script makes (``scripts/regenerate.py --check`` runs it).

    python scripts/make_odd_textures.py [--check]
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from softpond.outputs import write_file  # noqa: E402
from softpond.scene.noise import fbm_image  # noqa: E402

OUT = ROOT / "src" / "softpond" / "data" / "scenes" / "odd_textures"
TEXTURES = {  # file: (width, height, lattice cells, seed, dark, light), the default sand and stone colours
    "sand_37x23.png": (37, 23, 4, 101, (0.62, 0.55, 0.38), (0.86, 0.79, 0.60)),
    "stone_23x37.png": (23, 37, 3, 404, (0.45, 0.43, 0.40), (0.80, 0.78, 0.73)),
}


def texture(width, height, cells, seed, dark, light) -> np.ndarray:
    g = np.clip(fbm_image(width, height, cells, seed, 4) * 0.5 + 0.5, 0.0, 1.0)[..., None]
    dark, light = np.asarray(dark), np.asarray(light)
    return np.clip(np.rint((dark + (light - dark) * g) * 255.0), 0, 255).astype(np.uint8)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a texture is not what this script writes")
    args = ap.parse_args(argv)
    stale = []
    for name, spec in TEXTURES.items():
        pixels, path = texture(*spec), OUT / name
        if args.check:
            try:
                with Image.open(path) as im:
                    same = np.array_equal(np.asarray(im.convert("RGB")), pixels)
            except OSError:
                same = False
            if not same:
                stale.append(path)
            continue
        png = io.BytesIO()
        Image.fromarray(pixels, "RGB").save(png, format="PNG", optimize=True)
        write_file(path, png.getvalue())
        print(f"wrote {path}")
    for path in stale:
        print(f"{path.relative_to(ROOT)} is out of date: run python scripts/make_odd_textures.py", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
