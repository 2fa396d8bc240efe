// A three.js port of the Pond Water frame: three's own classes carry the kit's data, the shaders
// are softpond's reference ones (ports/webgl, served by the harness at /softpond/), so what this
// page shows is the three.js side of a port and the page contract (/softpond/kit.js):
// - meshes: a BufferGeometry per kit mesh, its attributes and index from the kit's meshes.bin;
// - textures: a DataTexture per kit texture with every mip level the kit has (RGBA float32:
//   three has no RGB float format), generateMipmaps off, the kit's filters and address modes;
// - the matrices: a Camera per pass whose projectionMatrix is the kit's world -> clip matrix
//   (Matrix4.fromArray of its 16 numbers, row by row, is transpose(M) in three's column-major
//   order: what the shader's M * p needs), handed to the shader as u_world_to_clip;
// - the passes: WebGLRenderTargets (RGBA8, depth) for the two maps and the main pass, cleared
//   to the kit's colour, the kit's scissor, read back with readRenderTargetPixels;
// - culling: the shaders negate y (their rows are the kit's), so three's front faces (CCW)
//   are D3D's: cull "ccw" is FrontSide, "cw" BackSide, "none" DoubleSide; LessDepth, and
//   three's sorting off so that the kit's draw order decides depth ties.
// It sends the four colour stages, the ones that decide under gpu-8bit.
import * as THREE from "three";
import { loadKit, run, sendStage } from "/softpond/kit.js";
import { checkKit, materialTextures, materialUniforms, matrix, programSources, resolve, samplerState } from "/softpond/port.js";

THREE.ColorManagement.enabled = false; // the kit's colours are linear values, used as they are
const WRAP = { REPEAT: THREE.RepeatWrapping, CLAMP_TO_EDGE: THREE.ClampToEdgeWrapping, MIRRORED_REPEAT: THREE.MirroredRepeatWrapping };
const SIDE = { ccw: THREE.FrontSide, cw: THREE.BackSide, none: THREE.DoubleSide };

function geometry(kit, name) {
  const g = new THREE.BufferGeometry();
  for (const [attr, key] of [["in_position", "positions"], ["in_normal", "normal"], ["in_uv", "uv"], ["in_direction", "direction"]]) {
    const a = kit.manifest.meshes[name].arrays[key];
    if (a) g.setAttribute(attr, new THREE.BufferAttribute(kit.array(a.bin).data, a.shape[1]));
  }
  const idx = kit.array(kit.manifest.meshes[name].arrays.indices.bin).data;
  g.setIndex(new THREE.BufferAttribute(new Uint32Array(idx.buffer, idx.byteOffset, idx.length), 1));
  return g;
}

function texture(kit, name) {
  const info = kit.manifest.textures[name];
  const st = samplerState(kit.manifest, name);
  const levels = info.levels.slice(0, st.levels).map((lv) => {
    const src = kit.array(lv.bin).data;
    if (info.channels === 1) return { data: src, width: lv.width, height: lv.height };
    const rgba = new Float32Array(lv.width * lv.height * 4).fill(1.0);
    for (let i = 0; i < lv.width * lv.height; i++) rgba.set(src.subarray(i * 3, i * 3 + 3), i * 4);
    return { data: rgba, width: lv.width, height: lv.height };
  });
  const t = new THREE.DataTexture(levels[0].data, levels[0].width, levels[0].height,
                                  info.channels === 1 ? THREE.RedFormat : THREE.RGBAFormat, THREE.FloatType);
  if (st.mips) t.mipmaps = levels;
  const filter = st.filter === "nearest" ? THREE.NearestFilter : THREE.LinearFilter;
  Object.assign(t, { generateMipmaps: false, flipY: false, unpackAlignment: 1, magFilter: filter,
                     minFilter: st.mips ? THREE.LinearMipmapLinearFilter : filter,
                     wrapS: WRAP[st.wrap[0]], wrapT: WRAP[st.wrap[1]], needsUpdate: true });
  return t;
}

function target(w, h, mapFilter = "bilinear") {
  const filter = mapFilter === "nearest" ? THREE.NearestFilter : THREE.LinearFilter;
  return new THREE.WebGLRenderTarget(w, h, {
    type: THREE.UnsignedByteType, depthBuffer: true, magFilter: filter, generateMipmaps: mapFilter === "trilinear",
    minFilter: mapFilter === "trilinear" ? THREE.LinearMipmapLinearFilter : filter,
  });
}

async function render() {
  const kit = await loadKit();
  const m = kit.manifest;
  checkKit(m);
  const renderer = new THREE.WebGLRenderer({ antialias: false });
  renderer.autoClear = false;
  renderer.sortObjects = false;
  const textures = new Map();
  const tex = (name) => textures.get(name) ?? textures.set(name, texture(kit, name)).get(name);
  const geometries = new Map();
  const geo = (name) => geometries.get(name) ?? geometries.set(name, geometry(kit, name)).get(name);
  const sources = new Map();

  async function pass(p, rt, which, maps = {}) {
    renderer.setRenderTarget(rt);
    const camera = new THREE.Camera();
    camera.projectionMatrix.fromArray(matrix(p.world_to_clip));
    const scene = new THREE.Scene();
    for (const e of p.meshes.filter((e) => which(e.material))) {
      if (!sources.has(e.material)) sources.set(e.material, await programSources(m, e.material, { clip: "discard" }));
      const { vs, fs } = sources.get(e.material);
      const uniforms = { u_world_to_clip: { value: camera.projectionMatrix },
                         u_clip_plane: { value: p.clip_plane ?? [0.0, 0.0, 0.0, 1.0] } };
      for (const [k, v] of Object.entries(materialUniforms(m, e.material, e.texture))) uniforms[k] = { value: v };
      for (const [u, t] of materialTextures(e.material, e.texture)) if (t in m.textures) uniforms[u] = { value: tex(t) };
      if (maps.refraction) Object.assign(uniforms, { u_refract_map: { value: maps.refraction.texture },
                                                     u_reflect_map: { value: maps.reflection.texture } });
      const material = new THREE.RawShaderMaterial({ glslVersion: THREE.GLSL3, vertexShader: vs, fragmentShader: fs,
                                                      uniforms, side: SIDE[e.cull], depthFunc: THREE.LessDepth });
      const mesh = new THREE.Mesh(geo(e.name), material);
      mesh.frustumCulled = false; // the kit's matrix is not three's camera: nothing is culled on the CPU
      scene.add(mesh);
    }
    renderer.render(scene, camera);
  }

  function clear(p, rt) { // the whole target (clears ignore the scissor), then the kit's scissor
    rt.scissorTest = false;
    renderer.setRenderTarget(rt);
    renderer.setClearColor(new THREE.Color(...p.clear_color), 1.0);
    renderer.clear(true, true, false);
    if (p.scissor !== null) {
      const [x0, y0, x1, y1] = p.scissor;
      rt.scissor.set(x0, y0, x1 - x0, y1 - y0); // the shaders' rows are the kit's
      rt.scissorTest = true;
      renderer.setRenderTarget(rt);
    }
  }

  function read(rt, name, sendAs = null) {
    const { width: w, height: h } = rt;
    const rgba = new Uint8Array(w * h * 4);
    renderer.readRenderTargetPixels(rt, 0, 0, w, h, rgba);
    const rgb = rgba.filter((_, i) => i % 4 !== 3);
    return sendAs ? sendAs(rgb) : sendStage(name, rgb, [h, w, 3]);
  }

  const passes = Object.fromEntries(m.passes.map((p) => [p.name, p]));
  const maps = {};
  for (const name of ["refraction", "reflection"]) {
    const p = passes[name];
    maps[name] = target(p.target.width, p.target.height, m.water.map_filter);
    clear(p, maps[name]);
    if (p.drawn) await pass(p, maps[name], (mat) => mat !== "water");
    await read(maps[name], `${name}_map`);
  }
  const main = passes.main;
  const rt = target(main.target.width, main.target.height);
  clear(main, rt);
  await pass(main, rt, (mat) => mat !== "water");
  await read(rt, "scene");
  await pass(main, rt, (mat) => mat === "water", maps);
  const [w, h] = m.size;
  await read(rt, "final", (rgb) => sendStage("final", resolve(rgb, w, h, main.target.width / w), [h, w, 3]));
  const gl = renderer.getContext();
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  return { port: `docs/webgl_threejs (three.js r${THREE.REVISION})`,
           renderer: info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER) };
}

run(render);
