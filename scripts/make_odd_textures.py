#!/usr/bin/env python
"""Write the odd-sized material textures of the ``odd_textures`` golden case.

``src/softpond/data/scenes/odd_textures/``: ``sand_37x23.png`` and ``stone_23x37.png``, 8-bit RGB,
each a tileable fBm blend of the default textures' two colours (``scene.noise.fbm_image``,
``scene.materialmaps``' palette) at a size that is no power of two, so that their mip chains
(37x23, 18x11, 9x5, 4x2, 2x1, 1x1) and their wrapped addressing are judged in every port.
Deterministic: rerunning rewrites the same bytes.

    python scripts/make_odd_textures.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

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


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, spec in TEXTURES.items():
        Image.fromarray(texture(*spec), "RGB").save(OUT / name, optimize=True)
        print(f"wrote {OUT / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
