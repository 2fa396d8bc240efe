"""The same frame through softpond and through the reference GL port (Mesa llvmpipe, or a GPU).

The frame is exported as a port kit (``softpond.export``), rendered by ``ports/gl/render.py``
(moderngl, EGL) with ``read_back=False`` so that only the passes are timed (GPU time from GL
timer queries per pass; the frame's wall time around it), and by ``softpond.render``; both in
this process, alternately, median of ``repeats`` after a warm-up. The GL side is labelled by
the renderer the context reports (``gl_label``), not assumed to be llvmpipe. Stages compared: the refraction map pass, the reflection map pass,
and the main pass with the water (softpond: main raster + main shading + water shader).

The GL port is package data (``softpond.resources``: softpond/data/ports/gl), a standalone
script loaded from its file; ``SOFTPOND_GL_PORT`` (the path of a render.py) names another.
"""

from __future__ import annotations

import importlib.util
import os
import statistics
import tempfile
import time
from pathlib import Path


def load_port():
    from ..resources import port_script

    path = Path(os.environ.get("SOFTPOND_GL_PORT") or port_script("gl"))
    if not path.is_file():
        raise ImportError(f"no GL port at {path} (SOFTPOND_GL_PORT names the port's render.py)")
    spec = importlib.util.spec_from_file_location("softpond_gl_port", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def gl_label(renderer: str) -> str:
    """A short name for a GL_RENDERER string: "llvmpipe" for Mesa's, else its first words."""
    if "llvmpipe" in renderer.lower():
        return "llvmpipe"
    short = renderer.split("/")[0].split("(")[0].strip()
    return short or "GL"


def compare_frame(scene, size: int, repeats: int, time_s: float = 0.0) -> dict:
    from .export import write_kit
    from ..pipeline import apply_overrides, render

    port = load_port()
    scene = apply_overrides(scene, size=(size, size))
    ctx = port.create_context()
    with tempfile.TemporaryDirectory() as tmp:
        write_kit(scene, time_s, Path(tmp) / "kit", label="bench")
        renderer = port.Renderer(ctx, port.Kit(Path(tmp) / "kit"))
        renderer.render(read_back=False)  # warm-up: compiles the shaders, uploads the meshes
        render(scene, time=time_s, stages=None)  # a plain render: what final needs, as the GL port draws
        gl, sp = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            gl.append(dict(renderer.render(read_back=False), total=None))
            gl[-1]["total"] = time.perf_counter() - t0
            frame = render(scene, time=time_s, stages=None)
            ms = frame.stats["ms_by_step"]
            sp.append({"refraction_map": ms.get("refraction_map", 0.0) / 1e3,
                       "reflection_map": ms.get("reflection_map", 0.0) / 1e3,
                       "main": (ms["main_raster"] + ms["main_shade"] + ms["water_shader"]) / 1e3,
                       "total": ms["total"] / 1e3})
        renderer.release()
    med = lambda rows, k: statistics.median(r[k] for r in rows) * 1e3  # noqa: E731
    renderer_name = ctx.info.get("GL_RENDERER", "?")
    ctx.release()
    label = gl_label(renderer_name)
    stages = []
    for k, name in (("refraction_map", "refraction map pass"), ("reflection_map", "reflection map pass"),
                    ("main", "main pass + water")):
        a, b = med(sp, k), med(gl, k)
        # "llvmpipe_ms" kept for readers of older bench.json files: the GL side whatever its renderer
        stages.append({"stage": name, "softpond_ms": round(a, 2), "gl_ms": round(b, 2), "llvmpipe_ms": round(b, 2),
                       "ratio": round(a / b, 2)})
    a, b = med(sp, "total"), med(gl, "total")
    return {"renderer": renderer_name, "gl_label": label, "size": size, "repeats": repeats, "stages": stages,
            "softpond_ms": round(a, 2), "gl_ms": round(b, 2), "llvmpipe_ms": round(b, 2), "frame_ratio": round(a / b, 2)}
