#!/usr/bin/env python
"""Two differences between the GL port and softpond, measured one at a time (docs/porting.md).

1. Texture LOD. softpond takes the LOD of the wave maps from analytic per-pixel derivatives;
   a GPU from differences across its 2x2 pixel quads. For a golden case (default
   ``camera_just_above``, the grazing extreme) this renders the water once more in GL with a
   shader that returns ``textureQueryLod`` (GLSL 4.00) and ``dFdx``/``dFdy`` of the wave map
   coordinates, and compares them with softpond's at the same pixels.
2. The fill rule's tie. Two triangles share a horizontal edge, two others a vertical one, each
   edge exactly through a row (column) of pixel centres; softpond (D3D's top-left rule) and the
   GL context say which triangle gets those pixels.

    python scripts/port_details.py [--case CASE] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from softpond import resources  # noqa: E402
from softpond.tools import export  # noqa: E402
from softpond.passes import fragments  # noqa: E402
from softpond.pipeline import render  # noqa: E402
from softpond.raster import Visibility, draw  # noqa: E402
from softpond.texture import compute_lod  # noqa: E402


def load_port():
    spec = importlib.util.spec_from_file_location("softpond_gl_port", resources.port_script("gl"))
    port = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(port)
    return port


LOD_FRAG = """#version 400
uniform sampler2D u_wave_map0;
uniform float u_tex_scale;
in vec3 v_world; in vec2 v_uv; in vec4 v_clip;
layout(location = 0) out vec4 o_lod;
layout(location = 1) out vec4 o_grad;
void main() {
    vec2 uv = v_uv * u_tex_scale;
    o_lod = vec4(textureQueryLod(u_wave_map0, uv), 1.0, 1.0);
    o_grad = vec4(dFdx(uv), dFdy(uv));
}
"""


def lod_difference(case: str, work: Path, port) -> dict:
    import moderngl

    scene, t, label = export.resolve_case(case)
    frame = render(scene, time=t)
    kit = work / "kit"
    export.write_kit(scene, t, kit, label=label, frame=frame)
    water = next(m for m in scene.meshes if m.material == "water")
    frag = fragments(frame.passes["main"], water)
    ts = np.float32(scene.water.tex_scale)
    lod_sp = compute_lod(scene.water.wave_map0, frag.dx["uv"] * ts, frag.dy["uv"] * ts)
    w, h = scene.render.size
    ys, xs = frag.pixels // w, frag.pixels % w

    ctx = port.create_context()
    r = port.Renderer(ctx, port.Kit(kit))
    main = next(p for p in r.m["passes"] if p["name"] == "main")
    vs = port.shader_source("water.vert", ["D3D_CLIP_Z"] if r.d3d_z else [], port.HERE).replace("#version 330", "#version 400", 1)
    prog = ctx.program(vertex_shader=vs, fragment_shader=LOD_FRAG)
    prog["u_tex_scale"].value = float(ts)
    port.upload_matrix(prog, "u_world_to_clip", main["world_to_clip"])
    targets = [ctx.texture((w, h), 4, dtype="f4") for _ in range(2)]
    depth = ctx.depth_texture((w, h))
    fbo = ctx.framebuffer(targets, depth)
    fbo.use()
    fbo.clear(0, 0, 0, 0)
    # the scene first, so that the water's visible pixels are the ones softpond shades
    r._begin(fbo, main)
    r._draw_meshes(main, lambda mat: mat != "water")
    fbo.use()
    ctx.enable(moderngl.DEPTH_TEST)
    r._cull("ccw")
    r._textures_for(prog, "water")  # after the scene, which bound its own textures to the same units
    r.vertex_array(prog, water.name, None).render()
    lod = port.read_texture(targets[0], "float32")
    grad = port.read_texture(targets[1], "float32")
    seen = lod[ys, xs, 2] > 0
    d = lod[ys, xs, 0][seen] - lod_sp[seen]
    gl_dy = np.hypot(grad[ys, xs, 2], grad[ys, xs, 3])[seen]
    sp_dy = np.hypot(frag.dy["uv"][:, 0] * ts, frag.dy["uv"][:, 1] * ts)[seen]
    gl_dx = np.hypot(grad[ys, xs, 0], grad[ys, xs, 1])[seen]
    sp_dx = np.hypot(frag.dx["uv"][:, 0] * ts, frag.dx["uv"][:, 1] * ts)[seen]
    pct = (1, 5, 50, 95, 99)
    return dict(
        case=case, renderer=ctx.info["GL_RENDERER"], pixels=int(seen.sum()),
        lod_difference_percentiles=dict(zip(map(str, pct), np.percentile(d, pct).round(4).tolist())),
        lod_difference_max_abs=float(np.abs(d).max()),
        softpond_lod_percentiles=dict(zip(map(str, pct), np.percentile(lod_sp[seen], pct).round(3).tolist())),
        dx_length_ratio_percentiles=dict(zip(map(str, pct), np.percentile(gl_dx / sp_dx, pct).round(3).tolist())),
        dy_length_ratio_percentiles=dict(zip(map(str, pct), np.percentile(gl_dy / sp_dy, pct).round(3).tolist())),
    )


TIE_VS = """#version 330
in vec4 in_clip;
void main() { gl_Position = in_clip; }
"""
TIE_FS = """#version 330
uniform float u_id;
out vec4 o;
void main() { o = vec4(u_id / 255.0, 0.0, 0.0, 1.0); }
"""


def _ndc(X, Y, size):
    """Screen (X, Y) in D3D pixels (y down) -> clip (x, y, 0.5, 1)."""
    return [X / (size / 2) - 1.0, 1.0 - Y / (size / 2), 0.5, 1.0]


def tie_rule(port) -> dict:
    import moderngl

    n = 16
    # clockwise on the y-down screen (front faces); shared edges exactly on pixel centres
    pairs = {
        "horizontal edge (Y = 8.5)": ([(2.25, 8.5), (8.0, 2.25), (13.75, 8.5)], [(2.25, 8.5), (13.75, 8.5), (8.0, 13.75)],
                                      "above", "below", lambda tri: tri[8, 3:13]),
        "vertical edge (X = 8.5)": ([(8.5, 2.25), (8.5, 13.75), (2.25, 8.0)], [(8.5, 2.25), (13.75, 8.0), (8.5, 13.75)],
                                    "left", "right", lambda tri: tri[3:13, 8]),
    }
    ctx = port.create_context()
    prog = ctx.program(vertex_shader=TIE_VS, fragment_shader=TIE_FS)
    out = {}
    for name, (a, b, na, nb, tie) in pairs.items():
        clip = np.array([_ndc(X, Y, n) for X, Y in a + b], np.float32)
        vis = Visibility.empty(n, n)
        draw(vis, clip, np.array([[0, 1, 2], [3, 4, 5]], np.int32), cull="ccw", depth="d3d")
        sp = tie(vis.tri_id)
        who = {0: na, 1: nb, -1: "nobody"}
        out[name] = dict(softpond=sorted({who[int(v)] for v in sp}), pixels=int(sp.size))
        # GL as ports/gl renders (GL's own orientation, rows flipped on read-back), and with y
        # flipped in the projection instead (rows then come back top-down as they are)
        for variant, flip in (("gl", False), ("gl_y_flipped_projection", True)):
            tex = ctx.texture((n, n), 4)
            fbo = ctx.framebuffer([tex])
            fbo.use()
            fbo.clear(0, 0, 0, 0)
            ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
            for k, tri in enumerate((a, b)):
                c = np.array([_ndc(X, Y, n) for X, Y in tri], np.float32)
                if flip:
                    c[:, 1] = -c[:, 1]
                vao = ctx.vertex_array(prog, [(ctx.buffer(c.tobytes()), "4f", "in_clip")])
                prog["u_id"].value = float(k + 1)
                vao.render()
            got = tie(port.read_texture(tex, "unorm8", flip_rows=not flip)[..., 0].astype(np.int32) - 1)
            out[name][variant] = sorted({who[int(v)] for v in got})
            out[name][variant + "_same"] = bool(np.array_equal(sp, got))
    out["renderer"] = ctx.info["GL_RENDERER"]
    return out


def main(argv=None) -> int:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="camera_just_above", help="golden case for the LOD comparison")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    port = load_port()
    with tempfile.TemporaryDirectory(prefix="port-details-") as tmp:
        lod = lod_difference(args.case, Path(tmp), port)
    tie = tie_rule(port)
    print(f"1. wave-map LOD, {lod['case']}, {lod['pixels']} water pixels, {lod['renderer']}:")
    print(f"   softpond LOD percentiles (1/5/50/95/99): {lod['softpond_lod_percentiles']}")
    print(f"   GL - softpond LOD percentiles: {lod['lod_difference_percentiles']}, max |d| {lod['lod_difference_max_abs']:.3f}")
    print(f"   |d uv/dx| GL / softpond: {lod['dx_length_ratio_percentiles']}")
    print(f"   |d uv/dy| GL / softpond: {lod['dy_length_ratio_percentiles']}")
    print(f"2. fill-rule ties ({tie['renderer']}):")
    for k, v in tie.items():
        if k != "renderer":
            print(f"   {k}: {v['pixels']} centres on the edge go to softpond: {', '.join(v['softpond'])}; "
                  f"GL as ports/gl renders: {', '.join(v['gl'])} ({'same' if v['gl_same'] else 'different'}); "
                  f"GL with y flipped in the projection: {', '.join(v['gl_y_flipped_projection'])} "
                  f"({'same' if v['gl_y_flipped_projection_same'] else 'different'})")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(lod=lod, tie=tie), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
