#!/usr/bin/env python
"""Benchmark one textured, lit, depth-tested pass: softpond against Mesa llvmpipe.

A height-field grid (129x129 vertices = 32,768 triangles, or 257x257 = 131,072) seen by a
perspective camera, with one mipmapped texture sampled trilinearly and per-pixel diffuse
lighting, rendered into 512^2 and 1024^2 targets. softpond runs it two ways: with its
primitives, one full pass each (transform -> rasterize -> interpolate (+ derivatives) -> sample ->
NumPy shading, the step-by-step API), and as ``render`` draws a pass (``passes.rasterize_pass``,
then ``passes.shade_pass``: the mesh as a ``textured`` material, shaded by its compiled kernel,
the default ``shading``). llvmpipe runs the same draw through moderngl
(EGL surfaceless) into an FBO, timed to glFinish (no read-back, which favours llvmpipe).

Times are medians of ``--repeats`` runs after ``--warmup`` runs; numba compile time (the first
call in a fresh process without a cache) is reported separately. Both run in the same process,
side by side, because absolute times on shared machines drift.

    python scripts/bench_raster.py [--repeats 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from softpond import linalg  # noqa: E402
from softpond.raster import Visibility, bary_derivatives, draw, interpolate, interpolate_derivatives, pixels_of  # noqa: E402
from softpond.texture import Texture, sample  # noqa: E402

LIGHT = np.array([0.0, -1.0, -3.0]) / np.sqrt(10.0)


def heightfield(n: int):
    """An n x n grid over [-64, 64]^2 with gentle hills; positions, normals, uvs, indices."""
    u = np.linspace(-64.0, 64.0, n)
    x, z = np.meshgrid(u, u)
    y = 6.0 * np.sin(x * 0.11) * np.cos(z * 0.07) + 3.0 * np.sin(0.05 * (x + z))
    pos = np.stack([x, y, z], -1).reshape(-1, 3)
    gx, gz = np.gradient(y, u, u, axis=(1, 0))
    nrm = np.stack([-gx, np.ones_like(gx), -gz], -1).reshape(-1, 3)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    uv = np.stack([(x + 64) / 128 * 8, (z + 64) / 128 * 8], -1).reshape(-1, 2)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([a, c, d], 1), np.stack([a, d, b], 1)]).astype(np.int32)
    return pos.astype(np.float32), nrm.astype(np.float32), uv.astype(np.float32), tris


def texture_data(size: int = 256) -> np.ndarray:
    rng = np.random.default_rng(1)
    t = rng.uniform(0.3, 1.0, (size, size, 3)).astype(np.float32)
    return t


def camera(size):
    view = linalg.look_at_lh((-70.0, 45.0, -70.0), (0.0, 0.0, 0.0))
    proj = linalg.perspective_fov_lh(np.pi / 4, size[0] / size[1], 1.0, 1000.0)
    return linalg.mul(view, proj)


class SoftpondPass:
    def __init__(self, mesh, tex, size):
        self.pos, self.nrm, self.uv, self.tris = mesh
        self.tex = Texture(tex)
        self.size = size
        self.mvp = camera(size)
        self.attr = np.concatenate([self.nrm, self.uv], axis=1)

    def __call__(self):
        clip = linalg.transform_points(self.pos, self.mvp).astype(np.float32)
        vis = Visibility.empty(*self.size)
        draw(vis, clip, self.tris, cull="ccw")
        pix = pixels_of(vis)
        a = interpolate(vis, self.attr, self.tris, pix)
        db = bary_derivatives(vis, clip, self.tris, pix)
        dx, dy = interpolate_derivatives(vis, self.uv, self.tris, pix, db)
        col = sample(self.tex, a[:, 3:5], filter="trilinear", address="wrap", uv_dx=dx, uv_dy=dy)
        n = a[:, :3]
        inv = np.float32(1.0) / np.sqrt((n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1]) + n[:, 2] * n[:, 2])
        L = (-LIGHT).astype(np.float32)
        ndl = np.maximum(((n[:, 0] * L[0] + n[:, 1] * L[1]) + n[:, 2] * L[2]) * inv, np.float32(0))
        out = np.ones((self.size[1] * self.size[0], 3), np.float32)
        out[pix] = col * (np.float32(0.3) + ndl)[:, None]
        return out


class CompiledPass:
    """The same pass as ``render`` draws one: the grid as a ``textured`` mesh (trilinear,
    wrapped; ``materials._lit`` with ambient x k_a = 0.3 and diffuse 1, the shader below),
    rasterized by ``passes.rasterize_pass`` and shaded by ``passes.shade_pass``, which runs the
    mesh's compiled kernel (checked: ``shaded_by``)."""

    def __init__(self, mesh, tex, size):
        from dataclasses import replace

        from softpond.framesetup import frame_setup
        from softpond.passes import rasterize_pass, shade_pass
        from softpond.shading import materials
        from softpond.scene.default import default_scene
        from softpond.scene.model import Mesh

        pos, nrm, uv, tris = mesh
        frozen = [np.array(a) for a in (pos, tris, nrm, uv)]
        for a in frozen:
            a.flags.writeable = False  # as a scene's meshes: their tables are kept between passes
        self.mesh = Mesh("grid", frozen[0], frozen[1], {"uv": frozen[3], "normal": frozen[2]}, "textured",
                         cull="ccw", texture="bench")
        base = default_scene()
        ambient = float(np.float32(0.3) / materials.TEXTURED_AMBIENT)
        self.scene = replace(base, light=replace(base.light, direction=tuple(LIGHT), ambient=(ambient,) * 3,
                                                 diffuse=(1.0, 1.0, 1.0)),
                             textures={**base.textures, "bench": Texture(tex, name="bench")})
        self.size = size
        self.setup = frame_setup(self.scene, 0.0, size=tuple(size))  # the records the shader reads
        self.mvp = camera(size)
        self._draw, self._shade = rasterize_pass, shade_pass

    def __call__(self):
        result = self._draw("grid", [self.mesh], self.mvp, self.size, depth="d3d")
        out = self._shade(result, [self.mesh], self.setup)
        if result.shaded_by.get("grid") != "compiled":
            raise RuntimeError(f"the grid was shaded by {result.shaded_by.get('grid')!r}, not the compiled kernel")
        return out


VS = """
#version 330
uniform mat4 mvp;
in vec3 in_pos; in vec3 in_nrm; in vec2 in_uv;
out vec3 v_nrm; out vec2 v_uv;
void main() { v_nrm = in_nrm; v_uv = in_uv; gl_Position = mvp * vec4(in_pos, 1.0); }
"""
FS = """
#version 330
uniform sampler2D tex; uniform vec3 light;
in vec3 v_nrm; in vec2 v_uv; out vec4 color;
void main() {
    float ndl = max(dot(normalize(v_nrm), -light), 0.0);
    color = vec4(texture(tex, v_uv).rgb * (0.3 + ndl), 1.0);
}
"""


class LlvmpipePass:
    def __init__(self, ctx, mesh, tex, size):
        import moderngl

        self.ctx = ctx
        pos, nrm, uv, tris = mesh
        self.prog = ctx.program(vertex_shader=VS, fragment_shader=FS)
        # row-vector p·M is column-vector Mᵀ·p; moderngl writes column-major, so M's bytes as is
        self.prog["mvp"].write(camera(size).astype("f4").tobytes())
        self.prog["light"].value = tuple(LIGHT)
        vbo = ctx.buffer(np.concatenate([pos, nrm, uv], 1).astype("f4").tobytes())
        ibo = ctx.buffer(tris.astype("i4").tobytes())
        self.vao = ctx.vertex_array(self.prog, [(vbo, "3f 3f 2f", "in_pos", "in_nrm", "in_uv")], ibo)
        t = ctx.texture((tex.shape[1], tex.shape[0]), 3, tex.astype("f4").tobytes(), dtype="f4")
        t.build_mipmaps()
        t.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        self.tex = t
        self.fbo = ctx.framebuffer(ctx.texture(size, 4), ctx.depth_renderbuffer(size))
        self.size = size

    def __call__(self):
        import moderngl

        self.fbo.use()
        self.ctx.viewport = (0, 0, *self.size)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.front_face = "cw"  # GL's y-up window flips the D3D screen winding
        self.fbo.clear(1.0, 1.0, 1.0, 1.0, depth=1.0)
        self.tex.use(0)
        self.vao.render()
        self.ctx.finish()


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def llvmpipe_context():
    try:
        os.environ.setdefault("EGL_PLATFORM", "surfaceless")
        import moderngl

        ctx = moderngl.create_standalone_context(backend="egl")
        return ctx, ctx.info.get("GL_RENDERER", "?")
    except Exception as e:  # moderngl or EGL missing: report softpond alone
        return None, f"unavailable ({type(e).__name__}: {e})"


def timed(fn, warmup: int, repeats: int) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def write_doc(path, result) -> None:
    from softpond.tools.docpage import replace_section

    m = result["machine"]
    lines = [
        "## One textured, lit, depth-tested pass (`scripts/bench_raster.py`)",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, numba threads {m['numba_threads']}; Python {m['python']}, "
        f"numpy {m['numpy']}, numba {m['numba']}; Mesa: {m['llvmpipe']}. Median of {result['repeats']} runs "
        f"after warm-up; first call in the process (numba cache load or compile): {result['first_call_s']} s.",
        "",
        "Two softpond columns: the pass as `render` draws it (compiled: rasterize, then the mesh's compiled "
        "shading kernel) and the same pass built from the primitives, one full pass each (the NumPy "
        "shading of the step-by-step API).",
        "",
        "| pass | triangles | target | compiled ms | primitives ms | llvmpipe ms | compiled / llvmpipe | primitives / llvmpipe |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]

    def cell(v):
        return "-" if v is None else v

    for p in result["passes"]:
        lines.append(f"| {p['name']} | {p['triangles']} | {p['size'][0]}x{p['size'][1]} | {p['compiled_ms']} | "
                     f"{p['softpond_ms']} | {cell(p['llvmpipe_ms'])} | {cell(p['compiled_ratio'])} | {cell(p['ratio'])} |")
    lines += ["", "Rerun: `python scripts/bench_raster.py --write-doc docs/performance.md`."]
    replace_section(path, "bench_raster", "\n".join(lines), title="Performance")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--write-doc", metavar="MD", help="also write the table into this page's bench_raster section")
    args = ap.parse_args(argv)

    import numba

    tex = texture_data()
    configs = [("grid129_512", 129, (512, 512)), ("grid129_1024", 129, (1024, 1024)), ("grid257_512", 257, (512, 512))]
    t0 = time.perf_counter()
    SoftpondPass(heightfield(17), tex, (64, 64))()  # first call: compiles (or loads the cache)
    CompiledPass(heightfield(17), tex, (64, 64))()
    compile_s = time.perf_counter() - t0
    ctx, renderer = llvmpipe_context()
    passes = []
    for name, n, size in configs:
        mesh = heightfield(n)
        sp = timed(SoftpondPass(mesh, tex, size), args.warmup, args.repeats)
        cp = timed(CompiledPass(mesh, tex, size), args.warmup, args.repeats)
        lp = timed(LlvmpipePass(ctx, mesh, tex, size), args.warmup, args.repeats) if ctx else None
        passes.append({
            "name": name, "triangles": int(mesh[3].shape[0]), "size": list(size),
            "softpond_ms": round(sp, 2), "compiled_ms": round(cp, 2), "llvmpipe_ms": None if lp is None else round(lp, 2),
            "ratio": None if lp is None else round(sp / lp, 2),
            "compiled_ratio": None if lp is None else round(cp / lp, 2),
        })
    result = {
        "machine": {"cpu": cpu_name(), "cores": os.cpu_count(),
                    "numba_threads": numba.get_num_threads(), "python": platform.python_version(),
                    "numpy": np.__version__, "numba": numba.__version__, "llvmpipe": renderer},
        "first_call_s": round(compile_s, 2),
        "repeats": args.repeats,
        "passes": passes,
    }
    if args.write_doc:
        write_doc(args.write_doc, result)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"first call (numba compile or cache load): {compile_s:.2f} s; renderer: {renderer}")
        print(f"{'pass':<14}{'tris':>8}{'size':>11}{'compiled ms':>13}{'primitives ms':>15}{'llvmpipe ms':>13}"
              f"{'ratio':>7}{'prim.':>7}")
        for p in passes:
            lp = "-" if p["llvmpipe_ms"] is None else f"{p['llvmpipe_ms']:.2f}"
            cr = "-" if p["compiled_ratio"] is None else f"{p['compiled_ratio']:.2f}"
            ra = "-" if p["ratio"] is None else f"{p['ratio']:.2f}"
            print(f"{p['name']:<14}{p['triangles']:>8}{'x'.join(map(str, p['size'])):>11}{p['compiled_ms']:>13.2f}"
                  f"{p['softpond_ms']:>15.2f}{lp:>13}{cr:>7}{ra:>7}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
