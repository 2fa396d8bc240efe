// ports/webgl: a reference WebGL 2 port of softpond (GLSL ES 3.00), written from the port
// specification (spec.md, also at the end of every kit's README.md) and the kit's conventions.
// index.html runs render(); `softpond port webgl KIT OUT` serves the kit and this folder and
// runs the page in headless Chromium. README.md beside this file has the conventions table.
//
// From the kit's conventions (D3D, as the paper) to WebGL 2:
// - matrices: the kit's row-vector M uploaded row by row into a column-major mat4 (no
//   transpose): GLSL holds transpose(M), and transpose(M) * vec4(p, 1) is [p, 1] . M;
// - clip-space z: z' = 2z - w in the vertex shader (WebGL 2 core has no clip control); y is
//   negated there too, so the target's rows are the kit's, top row first (window.glsl): no row
//   flip on read-back, the maps sampled at (u, v), the kit's scissor as it is, and D3D9's
//   clockwise front faces are gl.CCW;
// - the clip plane: gl_ClipDistance[0] through WEBGL_clip_cull_distance where the browser has it,
//   otherwise (or with ?clip=discard) a discard where the interpolated distance is negative;
// - textures: RGB32F / R32F with every level from the kit (never generateMipmap), filtered
//   (OES_texture_float_linear is required); a WebGL sampler object per texture: wrap REPEAT,
//   clamp CLAMP_TO_EDGE, mirror MIRRORED_REPEAT; WebGL has no border colour: the wave maps with a
//   border axis are filtered by water.frag itself (WAVE_BORDER), border elsewhere is refused;
// - the LOD: the spec's lambda from dFdx/dFdy, sampled with textureLod (lod.glsl);
// - the water's attributes (world position, uv, clip position) at the pixel's centre, computed
//   where the ray through it meets the water plane (water.frag, WATER_AT_PIXEL), not
//   interpolated: SwiftShader snaps vertices to 1/16 pixel, so what it interpolates belongs to a
//   point up to 1/32 pixel away, and point-sampled wave maps pick the neighbouring texel there
//   (--param water=interpolated shows it: wave_nearest fails);
// - targets: RGBA8 maps and frame, DEPTH_COMPONENT32F, cleared to white and 1; the depths and
//   the water's intermediate stages through RGBA32F targets (EXT_color_buffer_float; without
//   it they are not written, and port.json says so), read back with readPixels.

import { loadKit, param, PortError, sendStage } from "./kit.js";

export const FILTERS = ["nearest", "bilinear", "trilinear"]; // softpond's (texture/sampler.py)
const ADDRESS = { wrap: "REPEAT", clamp: "CLAMP_TO_EDGE", mirror: "MIRRORED_REPEAT" }; // "border": water.frag's own
// WebGL 2 has no border colour: water.frag filters these textures itself where their address has
// `border` (WAVE_BORDER); `border` anywhere else is refused. Its mode and filter numbers:
const BORDER_EMULATED = ["wave_map0", "wave_map1"];
const WAVE_MODES = { wrap: 0, clamp: 1, mirror: 2, border: 3 };
const WAVE_FILTERS = { nearest: 0, bilinear: 1, trilinear: 2 };
const ATTRIBUTES = { in_position: "positions", in_normal: "normal", in_uv: "uv", in_direction: "direction" };
const DEBUG_OUTPUTS = 5; // water.frag's outputs 1-5
const SCRATCH_UNIT = 15; // textures are made on this unit, so that making one never replaces a bound one

/** The texture units of each material: [uniform, kit texture]; `textured` samples its mesh's own. */
export function materialTextures(material, texture = null) {
  return {
    terrain: [["u_sand", "sand"], ["u_grass", "grass"], ["u_rock", "rock"]],
    column: [["u_stone", "stone"]],
    textured: [["u_stone", texture]],
    sky: [["u_clouds", "clouds"]],
    water: [["u_wave_map0", "wave_map0"], ["u_wave_map1", "wave_map1"], ["u_bias_map", "bias_map"],
            ["u_terrain_height", "terrain_height"]],
  }[material];
}

// ------------------------------------------------------------------------- the kit, checked

function refuse(message) {
  return new PortError(message, "refused");
}

/** The kit's sampler of texture `name` (`textures.<name>.sampler`) as WebGL state, or a refusal
 *  naming the manifest key. */
export function samplerState(m, name) {
  const info = m.textures?.[name];
  if (info === undefined) {
    throw refuse(`textures.${name}: missing from the kit's manifest`);
  }
  return glSampler(info.sampler ?? {}, `textures.${name}.sampler`, (info.levels ?? []).length,
                   BORDER_EMULATED.includes(name));
}

/** The address modes (u, v) of a sampler's `address`: one mode, or a pair. */
function addressPair(s) {
  return Array.isArray(s.address) ? s.address : [s.address ?? "wrap", s.address ?? "wrap"];
}

function glSampler(s, key, nlevels, borderEmulated = false) {
  if (!FILTERS.includes(s.filter)) {
    throw refuse(`${key}.filter: ${JSON.stringify(s.filter)} is not one of ${FILTERS.join(", ")}`);
  }
  const pair = addressPair(s);
  if (pair.length !== 2) {
    throw refuse(`${key}.address: ${JSON.stringify(s.address)} is not a mode or a [u, v] pair of modes`);
  }
  pair.forEach((mode, i) => {
    if (mode === "border" && !borderEmulated) {
      throw refuse(`${key}.address: 'border' (${"uv"[i]}) has no WebGL equivalent (WebGL 2 has no border colour; ` +
                   `this port emulates it for ${BORDER_EMULATED.join(", ")} only); use wrap, clamp or mirror`);
    }
    if (!(mode in ADDRESS) && mode !== "border") {
      throw refuse(`${key}.address: ${JSON.stringify(mode)} (${"uv"[i]}) is not one of border, clamp, mirror, wrap`);
    }
  });
  const bias = s.lod_bias ?? 0.0;
  if (typeof bias !== "number" || !Number.isFinite(bias)) {
    throw refuse(`${key}.lod_bias: ${JSON.stringify(bias)} is not a finite number`);
  }
  const border = s.border_color ?? [0.0, 0.0, 0.0, 0.0];
  if (pair.includes("border") && !(Array.isArray(border) && border.length === 4 && border.every(Number.isFinite))) {
    throw refuse(`${key}.border_color: ${JSON.stringify(border)} is not 4 finite numbers`);
  }
  const mips = s.filter === "trilinear" && nlevels > 1;
  // a border axis (filtered by water.frag, which does not use this sampler) gets CLAMP_TO_EDGE
  return { filter: s.filter, mips, levels: mips ? nlevels : 1, wrap: pair.map((mode) => ADDRESS[mode] ?? "CLAMP_TO_EDGE"),
           border: pair.includes("border"), modes: pair, borderColor: border, lodBias: bias };
}

/** The wave maps' sampler, when water.frag filters them itself (a `border` axis): the uniforms of
 *  WAVE_BORDER; null otherwise. Both maps must then share one sampler. */
export function waveBorder(m) {
  const [s0, s1] = BORDER_EMULATED.map((t) => (t in m.textures ? samplerState(m, t) : null));
  if (!(s0?.border || s1?.border)) return null;
  const same = (a, b) => ["filter", "modes", "borderColor", "levels", "lodBias"].every((k) => JSON.stringify(a[k]) === JSON.stringify(b[k]));
  if (s0 === null || s1 === null || !same(s0, s1)) {
    throw refuse("textures.wave_map1.sampler: with a border axis this port needs it to be wave_map0's");
  }
  return { u_wave_address: s0.modes.map((mode) => WAVE_MODES[mode]), u_wave_filter: WAVE_FILTERS[s0.filter],
           u_wave_border: s0.borderColor, u_wave_levels: s0.levels };
}

/** The one LOD bias of a material's trilinear textures (the shaders take one; nearest and
 *  bilinear lookups have no LOD, so no bias). */
function materialBias(m, material, texture) {
  const biases = new Set(materialTextures(material, texture)
    .filter(([, t]) => t in m.textures && samplerState(m, t).filter === "trilinear")
    .map(([, t]) => samplerState(m, t).lodBias));
  if (biases.size > 1) {
    throw refuse(`textures.*.sampler.lod_bias: the ${material} material's textures have different biases ` +
                 `(${[...biases].join(", ")}); this port's shaders take one per material`);
  }
  return biases.size ? [...biases][0] : 0.0;
}

/** Everything this port refuses, before any WebGL work: a PortError of kind "refused" (exit 2). */
export function checkKit(m) {
  for (const key of ["size", "clip_z", "passes", "meshes", "textures", "materials", "water"]) {
    if (!(key in m)) throw refuse(`manifest.json: key ${JSON.stringify(key)} missing`);
  }
  if (!["d3d", "gl"].includes(m.clip_z)) {
    throw refuse(`clip_z: ${JSON.stringify(m.clip_z)} is not one of d3d, gl`);
  }
  const names = m.passes.map((p) => p.name).join(",");
  if (names !== "refraction,reflection,main") {
    throw refuse(`passes: expected refraction, reflection, main; got ${names}`);
  }
  for (const name of Object.keys(m.textures)) samplerState(m, name);
  waveBorder(m);
  const w = m.water;
  if (!FILTERS.includes(w.map_filter)) {
    throw refuse(`water.map_filter: ${JSON.stringify(w.map_filter)} is not one of ${FILTERS.join(", ")}`);
  }
  for (const [name, s] of Object.entries(m.map_samplers ?? {})) {
    const st = glSampler(s, `map_samplers.${name}`, 1);
    if (st.wrap.some((x) => x !== "CLAMP_TO_EDGE") || st.filter !== w.map_filter) {
      throw refuse(`map_samplers.${name}: ${s.filter}/${s.address}: this port samples its maps with ` +
                   "water.map_filter and clamp only");
    }
  }
  if (!["paper", "luna-demo"].includes(w.profile)) {
    throw refuse(`water.profile: ${JSON.stringify(w.profile)} is not one of paper, luna-demo`);
  }
  for (const p of m.passes) {
    for (const e of p.meshes) {
      if (!(e.material in PROGRAMS)) {
        throw refuse(`passes.${p.name}.meshes.${e.name}.material: ${JSON.stringify(e.material)} has no shader here`);
      }
      if (e.material === "textured" && !(e.texture in m.textures)) {
        throw refuse(`passes.${p.name}.meshes.${e.name}.texture: ${JSON.stringify(e.texture)} is not a texture of ` +
                     "the kit (a textured mesh samples its own)");
      }
      if (!(e.name in m.meshes)) throw refuse(`passes.${p.name}.meshes.${e.name}: not in the kit's meshes`);
      materialBias(m, e.material, e.texture);
    }
  }
}

// ------------------------------------------------------------------------- shaders

// Per material: vertex and fragment shader, the attributes the vertex shader reads, the libraries.
const PROGRAMS = {
  terrain: { vs: "scene.vert", fs: "terrain.frag", defines: ["HAS_NORMAL", "HAS_UV"], libs: ["common.glsl", "lit.glsl", "lod.glsl"] },
  column: { vs: "scene.vert", fs: "column.frag", defines: ["HAS_NORMAL", "HAS_UV"], libs: ["common.glsl", "lit.glsl", "lod.glsl"] },
  textured: { vs: "scene.vert", fs: "column.frag", defines: ["HAS_NORMAL", "HAS_UV"], libs: ["common.glsl", "lit.glsl", "lod.glsl"] },
  sky: { vs: "scene.vert", fs: "sky.frag", defines: ["HAS_DIRECTION"], libs: ["common.glsl"] },
  water: { vs: "water.vert", fs: "water.frag", defines: [], libs: ["common.glsl", "lod.glsl"] },
  depth: { vs: "fullscreen.vert", fs: "depth.frag", defines: [], libs: [] },
};

const sources = new Map();

async function shaderFile(name) {
  if (!sources.has(name)) {
    const url = new URL(name, import.meta.url);
    const r = await fetch(url);
    if (!r.ok) throw new PortError(`GET ${url.pathname}: ${r.status}`);
    sources.set(name, await r.text());
  }
  return sources.get(name);
}

/** The GLSL ES 3.00 sources of `material` without the `#version` line (three.js's
 *  RawShaderMaterial adds its own): the extension the clip distance needs, highp everywhere
 *  (mediump would be 16-bit on mobile GPUs: docs/porting.md), the defines, the libraries. */
export async function programSources(m, material, { clip = "discard", debugOutputs = false, waterAtPixel = false } = {}) {
  const p = PROGRAMS[material];
  const defines = [...p.defines];
  if (m.clip_z === "d3d") defines.push("D3D_CLIP_Z");
  if (material !== "water" && material !== "depth") defines.push(clip === "distance" ? "CLIP_DISTANCE" : "CLIP_DISCARD");
  if (material === "water") {
    const w = m.water;
    if (w.map_filter === "trilinear") defines.push("MAP_TRILINEAR");
    if (w.profile === "luna-demo") defines.push("LUNA_DEMO");
    if (w.bias_map) defines.push("BIAS_MAP");
    // the depth fall-off needs a terrain: without a height field it is not applied (spec.md)
    if (w.depth_falloff > 0.0 && "terrain_height" in m.textures) defines.push("DEPTH_FALLOFF");
    if (debugOutputs) defines.push("DEBUG_OUTPUTS");
    if (waterAtPixel) defines.push("WATER_AT_PIXEL");
    if (waveBorder(m) !== null) defines.push("WAVE_BORDER");
  }
  const head = "precision highp float;\nprecision highp int;\nprecision highp sampler2D;\n" +
    defines.map((d) => `#define ${d}\n`).join("");
  const vlibs = p.vs === "fullscreen.vert" ? [] : ["window.glsl"];
  const ext = defines.includes("CLIP_DISTANCE") ? "#extension GL_ANGLE_clip_cull_distance : require\n" : "";
  const vs = ext + head + (await Promise.all([...vlibs, p.vs].map(shaderFile))).join("\n");
  const fs = head + (await Promise.all([...p.libs, p.fs].map(shaderFile))).join("\n");
  return { vs, fs };
}

/** The uniforms a material's program takes from the kit, by name (numbers or arrays of them). */
export function materialUniforms(m, material, texture = null) {
  const mats = m.materials;
  const u = {
    u_to_light: mats.to_light, u_light_ambient: mats.light.ambient, u_light_diffuse: mats.light.diffuse,
  };
  if (material === "depth") return {};
  u.u_lod_bias = materialBias(m, material, texture);
  if (material === "terrain") {
    const t = mats.terrain;
    Object.assign(u, { u_tile: t.tile, u_ambient_k: t.ambient_k, u_water_height: mats.water_height, u_mud_tint: t.mud_tint });
  } else if (material === "column" || material === "textured") {
    Object.assign(u, { u_tile: mats[material].tile, u_ambient_k: mats[material].ambient_k });
  } else if (material === "sky") {
    const s = mats.sky;
    for (const k of ["zenith", "horizon", "haze", "cloud_color", "cloud_scale", "cloud_cover"]) u[`u_${k}`] = s[k];
  } else if (material === "water") {
    const w = m.water;
    const main = m.passes.find((p) => p.name === "main").target;
    Object.assign(u, {
      u_tex_scale: w.tex_scale, u_wave_offset0: w.wave_offset0, u_wave_offset1: w.wave_offset1, u_eye: w.eye,
      u_light_dir: w.light.direction, u_light_ambient: w.light.ambient, u_light_diffuse: w.light.diffuse,
      u_light_spec: w.light.spec, u_mtrl_ambient: w.material.ambient, u_mtrl_diffuse: w.material.diffuse,
      u_mtrl_spec: w.material.spec, u_spec_power: w.material.spec_power, u_refract_bias: w.refract_bias,
      u_refract_power: w.refract_power, u_ripple_scale: w.ripple_scale, u_murk: w.murk,
      u_impurity_color: w.impurity_color, u_bias_map_scale: w.bias_map_scale, u_depth_falloff: w.depth_falloff,
      u_distance_falloff: w.distance_falloff, u_water_height: w.height, u_terrain_extent: w.terrain_extent,
      u_map_lod_step: [1.0 / main.width, 1.0 / main.height], // the main target's (W, H): spec.md, Samplers
      ...(waveBorder(m) ?? {}),
    });
  }
  return u;
}

/** The water grid as a plane: null unless every vertex lies at y = water.height and its uv is an
 *  affine function of world x and z (softpond's flat grid); then the uniforms water.frag's
 *  WATER_AT_PIXEL takes: u_u_of_xz, u_v_of_xz (k0 + k1 x + k2 z, least squares in float64, each
 *  vertex within 1e-6 of it) and the main target's size. */
export function waterPlane(kit) {
  const m = kit.manifest;
  const mesh = Object.entries(m.meshes).find(([, e]) => e.material === "water");
  if (!mesh) return null;
  const pos = kit.array(mesh[1].arrays.positions.bin).data;
  const uv = kit.array(mesh[1].arrays.uv.bin).data;
  const h = m.water.height;
  const n = pos.length / 3;
  const S = [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
  const t = [[0, 0, 0], [0, 0, 0]];
  for (let i = 0; i < n; i++) {
    if (Math.abs(pos[i * 3 + 1] - h) > 1e-6 * (1 + Math.abs(h))) return null;
    const a = [1, pos[i * 3], pos[i * 3 + 2]];
    for (let r = 0; r < 3; r++) {
      for (let c = 0; c < 3; c++) S[r][c] += a[r] * a[c];
      t[0][r] += a[r] * uv[i * 2];
      t[1][r] += a[r] * uv[i * 2 + 1];
    }
  }
  const det3 = (M) => M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1]) - M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0]) +
    M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0]);
  const d = det3(S);
  if (!(Math.abs(d) > 0)) return null;
  const solve = (y) => [0, 1, 2].map((k) => det3(S.map((row, r) => row.map((v, c) => (c === k ? y[r] : v)))) / d); // Cramer
  const [ku, kv] = [solve(t[0]), solve(t[1])];
  for (let i = 0; i < n; i++) {
    const x = pos[i * 3], z = pos[i * 3 + 2];
    if (Math.abs(ku[0] + ku[1] * x + ku[2] * z - uv[i * 2]) > 1e-6 || Math.abs(kv[0] + kv[1] * x + kv[2] * z - uv[i * 2 + 1]) > 1e-6) {
      return null;
    }
  }
  const main = m.passes.find((p) => p.name === "main").target;
  return { u_u_of_xz: ku, u_v_of_xz: kv, u_target_size: [main.width, main.height] };
}

/** The kit's 4x4 matrix, row by row, as the 16 floats of a column-major mat4 (GLSL: transpose). */
export function matrix(rows) {
  return new Float32Array(rows.flat());
}

// ------------------------------------------------------------------------- WebGL helpers

function compile(gl, type, source, what) {
  const sh = gl.createShader(type);
  gl.shaderSource(sh, source);
  gl.compileShader(sh);
  if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) {
    throw new PortError(`${what}: ${gl.getShaderInfoLog(sh)}`);
  }
  return sh;
}

function link(gl, vs, fs, what) {
  const prog = gl.createProgram();
  gl.attachShader(prog, compile(gl, gl.VERTEX_SHADER, "#version 300 es\n" + vs, `${what} (vertex)`));
  gl.attachShader(prog, compile(gl, gl.FRAGMENT_SHADER, "#version 300 es\n" + fs, `${what} (fragment)`));
  Object.keys(ATTRIBUTES).forEach((name, i) => gl.bindAttribLocation(prog, i, name)); // one VAO per mesh serves all
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) {
    throw new PortError(`${what}: ${gl.getProgramInfoLog(prog)}`);
  }
  const uniforms = new Map();
  for (let i = 0; i < gl.getProgramParameter(prog, gl.ACTIVE_UNIFORMS); i++) {
    const info = gl.getActiveUniform(prog, i);
    uniforms.set(info.name, { loc: gl.getUniformLocation(prog, info.name), type: info.type });
  }
  return { prog, uniforms };
}

/** Set a uniform if the program uses it (GLSL drops the unused ones). */
function setUniform(gl, program, name, value) {
  const u = program.uniforms.get(name);
  if (u === undefined) return;
  const v = typeof value === "number" ? [value] : Array.from(value);
  switch (u.type) {
    case gl.FLOAT: gl.uniform1f(u.loc, v[0]); break;
    case gl.FLOAT_VEC2: gl.uniform2fv(u.loc, v); break;
    case gl.FLOAT_VEC3: gl.uniform3fv(u.loc, v); break;
    case gl.FLOAT_VEC4: gl.uniform4fv(u.loc, v); break;
    case gl.FLOAT_MAT4: gl.uniformMatrix4fv(u.loc, false, value); break;
    case gl.SAMPLER_2D: case gl.INT: gl.uniform1i(u.loc, v[0]); break;
    case gl.INT_VEC2: gl.uniform2iv(u.loc, v); break;
    default: throw new PortError(`uniform ${name}: type 0x${u.type.toString(16)} not handled`);
  }
}

const FORMATS = { 1: ["R32F", "RED"], 2: ["RG32F", "RG"], 3: ["RGB32F", "RGB"], 4: ["RGBA32F", "RGBA"] };

/** The kit's texture `name`: every level it uses uploaded from the kit, and a sampler object. */
function kitTexture(gl, kit, name) {
  const info = kit.manifest.textures[name];
  const st = samplerState(kit.manifest, name);
  const [internal, format] = FORMATS[info.channels];
  const lv0 = info.levels[0];
  const tex = gl.createTexture();
  gl.activeTexture(gl.TEXTURE0 + SCRATCH_UNIT);
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texStorage2D(gl.TEXTURE_2D, st.levels, gl[internal], lv0.width, lv0.height);
  for (const lv of info.levels.slice(0, st.levels)) {
    const a = kit.array(lv.bin);
    gl.texSubImage2D(gl.TEXTURE_2D, lv.level, 0, 0, lv.width, lv.height, gl[format], gl.FLOAT, a.data);
  }
  const smp = gl.createSampler();
  const mag = st.filter === "nearest" ? gl.NEAREST : gl.LINEAR;
  gl.samplerParameteri(smp, gl.TEXTURE_MIN_FILTER, st.mips ? gl.LINEAR_MIPMAP_LINEAR : mag);
  gl.samplerParameteri(smp, gl.TEXTURE_MAG_FILTER, mag);
  gl.samplerParameteri(smp, gl.TEXTURE_WRAP_S, gl[st.wrap[0]]);
  gl.samplerParameteri(smp, gl.TEXTURE_WRAP_T, gl[st.wrap[1]]);
  gl.samplerParameterf(smp, gl.TEXTURE_MIN_LOD, 0.0);
  gl.samplerParameterf(smp, gl.TEXTURE_MAX_LOD, st.levels - 1); // nearest, bilinear: level 0 only
  return { tex, smp };
}

/** A colour texture to render into: RGBA8 or RGBA32F, `levels` mip levels. */
function colorTarget(gl, w, h, float, levels = 1) {
  const tex = gl.createTexture();
  gl.activeTexture(gl.TEXTURE0 + SCRATCH_UNIT);
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texStorage2D(gl.TEXTURE_2D, levels, float ? gl.RGBA32F : gl.RGBA8, w, h);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  return tex;
}

function depthTarget(gl, w, h) {
  const tex = gl.createTexture();
  gl.activeTexture(gl.TEXTURE0 + SCRATCH_UNIT);
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texStorage2D(gl.TEXTURE_2D, 1, gl.DEPTH_COMPONENT32F, w, h);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST); // float depth is not filterable
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  return tex;
}

function framebuffer(gl, colors, depth) {
  const fbo = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
  colors.forEach((t, i) => gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0 + i, gl.TEXTURE_2D, t, 0));
  if (depth) gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.TEXTURE_2D, depth, 0);
  const status = gl.checkFramebufferStatus(gl.FRAMEBUFFER);
  if (status !== gl.FRAMEBUFFER_COMPLETE) {
    throw new PortError(`framebuffer incomplete (0x${status.toString(16)})`, "no-context");
  }
  return fbo;
}

/** Attachment `index` of `fbo` as rows top-down (this port's rows are the kit's: window.glsl). */
function readPixels(gl, fbo, index, w, h, float) {
  gl.bindFramebuffer(gl.READ_FRAMEBUFFER, fbo);
  gl.readBuffer(gl.COLOR_ATTACHMENT0 + index);
  const out = float ? new Float32Array(w * h * 4) : new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, float ? gl.FLOAT : gl.UNSIGNED_BYTE, out);
  return out;
}

/** Channels [from, from + count) of an RGBA array, as a new array of the same type. */
function channels(rgba, from, count) {
  const n = rgba.length / 4;
  const out = new rgba.constructor(n * count);
  for (let i = 0; i < n; i++) {
    for (let c = 0; c < count; c++) out[i * count + c] = rgba[i * 4 + from + c];
  }
  return out;
}

/** The final frame at the kit's size: a main pass k times larger per axis (render.supersample)
 *  is box-filtered k x k, its 8-bit samples averaged (softpond averages the unsaturated float
 *  colours, then saturates: the two differ by the samples' rounding, and above 1). */
export function resolve(rgb8, w, h, k) {
  if (k === 1) return rgb8;
  const out = new Float32Array(w * h * 3);
  for (let y = 0; y < h; y++) {
    for (let x = 0; x < w; x++) {
      for (let c = 0; c < 3; c++) {
        let acc = 0.0;
        for (let dy = 0; dy < k; dy++) {
          for (let dx = 0; dx < k; dx++) acc += rgb8[((y * k + dy) * w * k + x * k + dx) * 3 + c] / 255.0;
        }
        out[(y * w + x) * 3 + c] = acc / (k * k);
      }
    }
  }
  return out;
}

// ------------------------------------------------------------------------- the renderer

class Renderer {
  constructor(gl, kit, { clip, floatTargets, clipExt, plane }) {
    Object.assign(this, { gl, kit, m: kit.manifest, clip, floatTargets, clipExt, plane });
    this.programs = new Map();
    this.textures = new Map();
    this.vaos = new Map();
  }

  async program(material) {
    if (!this.programs.has(material)) {
      const { vs, fs } = await programSources(this.m, material, { clip: this.clip, debugOutputs: this.floatTargets,
                                                                 waterAtPixel: this.plane !== null });
      const p = link(this.gl, vs, fs, material);
      this.gl.useProgram(p.prog);
      const uniforms = { ...materialUniforms(this.m, material), ...(material === "water" ? this.plane : {}) };
      for (const [name, value] of Object.entries(uniforms)) setUniform(this.gl, p, name, value);
      this.programs.set(material, p);
    }
    return this.programs.get(material);
  }

  texture(name) {
    if (!this.textures.has(name)) this.textures.set(name, kitTexture(this.gl, this.kit, name));
    return this.textures.get(name);
  }

  vao(name) {
    const gl = this.gl;
    if (!this.vaos.has(name)) {
      const arrays = this.m.meshes[name].arrays;
      const vao = gl.createVertexArray();
      gl.bindVertexArray(vao);
      Object.values(ATTRIBUTES).forEach((key, loc) => {
        if (!(key in arrays)) return;
        const a = this.kit.array(arrays[key].bin);
        gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
        gl.bufferData(gl.ARRAY_BUFFER, a.data, gl.STATIC_DRAW);
        gl.enableVertexAttribArray(loc);
        gl.vertexAttribPointer(loc, a.shape[1], gl.FLOAT, false, 0, 0);
      });
      const idx = this.kit.array(arrays.indices.bin);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(idx.data.buffer, idx.data.byteOffset, idx.data.length),
                    gl.STATIC_DRAW);
      gl.bindVertexArray(null);
      this.vaos.set(name, { vao, count: idx.data.length });
    }
    return this.vaos.get(name);
  }

  /** softpond's cull names the winding removed as seen on screen; with y negated (window.glsl)
   *  D3D9's clockwise front faces are WebGL's CCW: `ccw` is BACK, `cw` (the reflection pass) FRONT. */
  cull(mode) {
    const gl = this.gl;
    gl.frontFace(gl.CCW);
    if (mode === "none") {
      gl.disable(gl.CULL_FACE);
      return;
    }
    gl.enable(gl.CULL_FACE);
    gl.cullFace(mode === "ccw" ? gl.BACK : gl.FRONT);
  }

  /** Clear the whole target (clears ignore the scissor: spec.md, Passes), then set the pass's state. */
  begin(fbo, p, drawBuffers) {
    const gl = this.gl;
    const { width: w, height: h } = p.target;
    gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
    gl.drawBuffers(drawBuffers);
    gl.viewport(0, 0, w, h);
    gl.disable(gl.SCISSOR_TEST);
    gl.clearBufferfv(gl.COLOR, 0, [...p.clear_color, 1.0]);
    gl.clearBufferfv(gl.DEPTH, 0, [p.clear_depth]);
    if (p.scissor !== null) {
      const [x0, y0, x1, y1] = p.scissor;
      gl.enable(gl.SCISSOR_TEST);
      gl.scissor(x0, y0, x1 - x0, y1 - y0); // the target's rows are the kit's (window.glsl)
    }
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.LESS);
    gl.depthMask(true);
    if (this.clipExt) {
      if (p.clip_plane !== null) gl.enable(this.clipExt.CLIP_DISTANCE0_WEBGL);
      else gl.disable(this.clipExt.CLIP_DISTANCE0_WEBGL);
    }
  }

  async draw(p, which, maps = null) {
    const gl = this.gl;
    for (const e of p.meshes) {
      if (!which(e.material)) continue;
      const prog = await this.program(e.material);
      gl.useProgram(prog.prog);
      setUniform(gl, prog, "u_world_to_clip", matrix(p.world_to_clip));
      // no plane: (0, 0, 0, 1), a distance of w > 0 wherever the point can be seen
      setUniform(gl, prog, "u_clip_plane", p.clip_plane ?? [0.0, 0.0, 0.0, 1.0]);
      if (e.material !== "water" && e.material !== "depth") {
        setUniform(gl, prog, "u_lod_bias", materialBias(this.m, e.material, e.texture));
      }
      materialTextures(e.material, e.texture).forEach(([uniform, name], unit) => {
        if (!(name in this.m.textures) || !prog.uniforms.has(uniform)) return;
        const t = this.texture(name);
        gl.activeTexture(gl.TEXTURE0 + unit);
        gl.bindTexture(gl.TEXTURE_2D, t.tex);
        gl.bindSampler(unit, t.smp);
        setUniform(gl, prog, uniform, unit);
      });
      if (maps !== null) {
        [["u_refract_map", maps.refraction], ["u_reflect_map", maps.reflection]].forEach(([uniform, tex], i) => {
          gl.activeTexture(gl.TEXTURE6 + i);
          gl.bindTexture(gl.TEXTURE_2D, tex);
          gl.bindSampler(6 + i, null); // the map's own texture parameters (mapTarget)
          setUniform(gl, prog, uniform, 6 + i);
        });
      }
      this.cull(e.cull);
      const { vao, count } = this.vao(e.name);
      gl.bindVertexArray(vao);
      gl.drawElements(gl.TRIANGLES, count, gl.UNSIGNED_INT, 0);
      gl.bindVertexArray(null);
    }
  }

  /** A map's colour target: RGBA8, sampled with map_filter and clamp (its own texture parameters);
   *  with trilinear, a mip chain that generateMipmap rebuilds after each pass. */
  mapTarget(w, h) {
    const gl = this.gl;
    const filter = this.m.water.map_filter;
    const levels = filter === "trilinear" ? Math.floor(Math.log2(Math.max(w, h))) + 1 : 1;
    const tex = colorTarget(gl, w, h, false, levels);
    const mag = filter === "nearest" ? gl.NEAREST : gl.LINEAR;
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, filter === "trilinear" ? gl.LINEAR_MIPMAP_LINEAR : mag);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, mag);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    return tex;
  }

  /** A depth texture as an (H, W) float array, through a float target (depth.frag). */
  async readDepth(depth, w, h) {
    const gl = this.gl;
    const copy = colorTarget(gl, w, h, true);
    const fbo = framebuffer(gl, [copy], null);
    gl.drawBuffers([gl.COLOR_ATTACHMENT0]);
    gl.viewport(0, 0, w, h);
    for (const cap of [gl.SCISSOR_TEST, gl.DEPTH_TEST, gl.CULL_FACE]) gl.disable(cap);
    if (this.clipExt) gl.disable(this.clipExt.CLIP_DISTANCE0_WEBGL);
    const prog = await this.program("depth");
    gl.useProgram(prog.prog);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, depth);
    gl.bindSampler(0, null);
    setUniform(gl, prog, "u_depth", 0);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    const out = channels(readPixels(gl, fbo, 0, w, h, true), 0, 1);
    gl.deleteFramebuffer(fbo);
    gl.deleteTexture(copy);
    return out;
  }

  /** A map pass (refraction or reflection): its colour texture, and its stages sent. */
  async mapPass(p) {
    const gl = this.gl;
    const { width: w, height: h } = p.target;
    const color = this.mapTarget(w, h);
    const depth = depthTarget(gl, w, h);
    const fbo = framebuffer(gl, [color], depth);
    this.begin(fbo, p, [gl.COLOR_ATTACHMENT0]);
    if (p.drawn) await this.draw(p, (mat) => mat !== "water"); // drawn: false: cleared, nothing drawn
    await sendStage(`${p.name}_map`, channels(readPixels(gl, fbo, 0, w, h, false), 0, 3), [h, w, 3]);
    if (this.floatTargets) await sendStage(`${p.name}_depth`, await this.readDepth(depth, w, h), [h, w]);
    if (this.m.water.map_filter === "trilinear") {
      gl.bindTexture(gl.TEXTURE_2D, color);
      gl.generateMipmap(gl.TEXTURE_2D); // 8-bit levels of the browser's filter (spec.md, Mips)
    }
    return color;
  }

  /** The main pass: the scene, then the water with its intermediate outputs; every stage sent. */
  async mainPass(p, maps) {
    const gl = this.gl;
    const { width: w, height: h } = p.target;
    const color = colorTarget(gl, w, h, false);
    const depth = depthTarget(gl, w, h);
    const debug = this.floatTargets ? Array.from({ length: DEBUG_OUTPUTS }, () => colorTarget(gl, w, h, true)) : [];
    const fbo = framebuffer(gl, [color, ...debug], depth);
    this.begin(fbo, p, [gl.COLOR_ATTACHMENT0]);
    await this.draw(p, (mat) => mat !== "water");
    await sendStage("scene", channels(readPixels(gl, fbo, 0, w, h, false), 0, 3), [h, w, 3]);
    gl.drawBuffers([color, ...debug].map((_, i) => gl.COLOR_ATTACHMENT0 + i));
    debug.forEach((_, i) => gl.clearBufferfv(gl.COLOR, i + 1, [0.0, 0.0, 0.0, 0.0])); // zero outside the water
    await this.draw(p, (mat) => mat === "water", maps);
    const [sw, sh] = this.m.size;
    const final = channels(readPixels(gl, fbo, 0, w, h, false), 0, 3);
    await sendStage("final", resolve(final, sw, sh, w / sw), [sh, sw, 3]);
    if (!this.floatTargets) return;
    await sendStage("depth", await this.readDepth(depth, w, h), [h, w]);
    const [wn, uvp, refr, refl, spec] = debug.map((_, i) => readPixels(gl, fbo, i + 1, w, h, true));
    await sendStage("water_mask", channels(refl, 3, 1), [h, w]);
    await sendStage("wave_normal", channels(wn, 0, 3), [h, w, 3]);
    await sendStage("projected_uv", channels(uvp, 0, 2), [h, w, 2]);
    await sendStage("perturbation", channels(uvp, 2, 2), [h, w, 2]);
    await sendStage("refract_color", channels(refr, 0, 3), [h, w, 3]);
    await sendStage("reflect_color", channels(refl, 0, 3), [h, w, 3]);
    await sendStage("fresnel", channels(refr, 3, 1), [h, w]);
    await sendStage("specular", channels(spec, 0, 3), [h, w, 3]);
  }

  async render() {
    const passes = Object.fromEntries(this.m.passes.map((p) => [p.name, p]));
    const maps = {};
    for (const name of ["refraction", "reflection"]) maps[name] = await this.mapPass(passes[name]);
    await this.mainPass(passes.main, maps);
    const err = this.gl.getError();
    if (err !== this.gl.NO_ERROR) throw new PortError(`WebGL error 0x${err.toString(16)} during the frame`);
  }
}

/** What the browser offers this port, or a PortError of kind "no-context" (exit 3). */
export function openContext(canvas) {
  const gl = canvas.getContext("webgl2", { antialias: false, depth: false, stencil: false, alpha: false });
  if (!gl) throw new PortError("this browser gives no WebGL 2 context", "no-context");
  if (!gl.getExtension("OES_texture_float_linear")) {
    throw new PortError("OES_texture_float_linear missing: the kit's float32 textures cannot be filtered", "no-context");
  }
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  return {
    gl,
    renderer: info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER),
    vendor: info ? gl.getParameter(info.UNMASKED_VENDOR_WEBGL) : gl.getParameter(gl.VENDOR),
    version: gl.getParameter(gl.VERSION),
  };
}

/** The page's work: read the kit, render every stage, send them; returns port.json's fields.
 *  Parameters (`--param NAME=VALUE`): clip=auto|distance|discard, float_targets=auto|off,
 *  water=auto|interpolated (auto: the water's attributes at the pixel centre when its grid is a
 *  plane, water.frag's WATER_AT_PIXEL). */
export async function render() {
  const clipWanted = param("clip", "auto");
  const floatWanted = param("float_targets", "auto");
  const waterWanted = param("water", "auto");
  if (!["auto", "distance", "discard"].includes(clipWanted)) throw refuse(`clip: ${clipWanted} is not one of auto, distance, discard`);
  if (!["auto", "off"].includes(floatWanted)) throw refuse(`float_targets: ${floatWanted} is not one of auto, off`);
  if (!["auto", "interpolated"].includes(waterWanted)) throw refuse(`water: ${waterWanted} is not one of auto, interpolated`);
  const kit = await loadKit();
  checkKit(kit.manifest); // every refusal before any WebGL work
  const plane = waterWanted === "auto" ? waterPlane(kit) : null;
  const ctx = openContext(document.createElement("canvas"));
  const gl = ctx.gl;
  const clipExt = clipWanted === "discard" ? null : gl.getExtension("WEBGL_clip_cull_distance");
  if (clipWanted === "distance" && !clipExt) {
    throw new PortError("clip=distance: this browser has no WEBGL_clip_cull_distance", "no-context");
  }
  const floatTargets = floatWanted !== "off" && gl.getExtension("EXT_color_buffer_float") !== null;
  const need = floatTargets ? 1 + DEBUG_OUTPUTS : 1;
  if (gl.getParameter(gl.MAX_DRAW_BUFFERS) < need) {
    throw new PortError(`the water pass writes ${need} targets; MAX_DRAW_BUFFERS is ${gl.getParameter(gl.MAX_DRAW_BUFFERS)}`,
                        "no-context");
  }
  const renderer = new Renderer(gl, kit, { clip: clipExt ? "distance" : "discard", floatTargets, clipExt, plane });
  await renderer.render();
  const notes = [];
  if (plane === null && waterWanted === "auto") {
    notes.push("the water grid is not a plane with affine uv: its attributes are interpolated (water=interpolated)");
  }
  if (!floatTargets) {
    notes.push(`no float targets (${floatWanted === "off" ? "float_targets=off" : "EXT_color_buffer_float missing"}): ` +
               "the depths and the water's intermediate stages are not written; compare lists them as not in TEST");
  }
  return {
    port: "softpond ports/webgl (WebGL 2, GLSL ES 3.00)", renderer: ctx.renderer, vendor: ctx.vendor,
    gl_version: ctx.version, user_agent: navigator.userAgent, case: kit.manifest.case,
    clip: clipExt ? "WEBGL_clip_cull_distance" : "discard", float_targets: floatTargets,
    water: plane !== null ? "at-pixel" : "interpolated", notes,
  };
}
