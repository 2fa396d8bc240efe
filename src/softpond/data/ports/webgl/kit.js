// The page contract of `softpond port webgl` (docs/porting.md, "The WebGL port"): how a page
// reads a port kit over HTTP and hands its stages back. Any page may import this module from
// /softpond/kit.js (the harness serves it beside the page); ports/webgl imports it as ./kit.js.
//
//   the address:  PAGE?kit=/kit/&result=/result/TOKEN/[&name=value...]   (the harness's)
//   the kit:      GET  {kit}manifest.json, {kit}meshes.bin, {kit}textures.bin, any file the manifest names
//   a stage:      POST {result}stage/NAME?dtype=uint8|float32&shape=H,W[,C]   body: the raw little-endian
//                 values, rows top-down (row 0 is the picture's top), C order
//   the end:      POST {result}done    body: JSON, written into OUT/port.json (e.g. the renderer)
//   a failure:    POST {result}error   body: JSON {"message": "...", "kind": "error"|"refused"|"no-context",
//                                              "detail": "..."}
//
// The harness writes the stages only after `done` (post it once every stage's POST has been
// answered: the functions below return when it is); `error`, an uncaught exception, a crash or
// no `done` within its --timeout end the run with a non-zero exit and nothing written.

const query = new URLSearchParams(location.search);

/** The kit's folder as a URL (the `kit` parameter; /kit/ by default). */
export const kitBase = new URL(query.get("kit") ?? "/kit/", location.href);

/** A parameter of the page's address (`softpond port webgl ... --param NAME=VALUE`), or `fallback`. */
export function param(name, fallback = null) {
  return query.has(name) ? query.get(name) : fallback;
}

/** An error the page reports with its kind: "refused" (exit 2), "no-context" (exit 3). */
export class PortError extends Error {
  constructor(message, kind = "error") {
    super(message);
    this.kind = kind;
  }
}

function resultUrl(path) {
  const base = query.get("result");
  if (base === null) {
    throw new PortError("no result= in the page's address: run the page with `softpond port webgl KIT OUT --page ...`");
  }
  return new URL(path, new URL(base, location.href));
}

async function post(path, body, type) {
  const r = await fetch(resultUrl(path), { method: "POST", body, headers: { "Content-Type": type } });
  if (!r.ok) {
    throw new PortError(`POST ${path}: ${r.status} ${await r.text()}`);
  }
}

/** The bytes of a file of the kit (`rel` relative to the kit's folder). */
export async function fetchBytes(rel) {
  const url = new URL(rel, kitBase);
  const r = await fetch(url);
  if (!r.ok) {
    throw new PortError(`GET ${url.pathname}: ${r.status} ${r.statusText}`, "refused");
  }
  return r.arrayBuffer();
}

const TYPED = { "<f4": Float32Array, "<i4": Int32Array, "<u4": Uint32Array, "|u1": Uint8Array, "<f8": Float64Array };

/** The SPKBIN01 container (the kit's meshes.bin and textures.bin): 8 bytes magic, a uint32 header
 *  length n, n bytes of JSON {"arrays": [{name, dtype, shape, offset, nbytes}]}, then the arrays,
 *  each at 12 + n + offset (16-byte aligned). Returns a Map name -> {data: TypedArray, shape}. */
export function readContainer(buffer, what) {
  const magic = new TextDecoder().decode(new Uint8Array(buffer, 0, 8));
  if (magic !== "SPKBIN01") {
    throw new PortError(`${what}: not a softpond container (magic ${JSON.stringify(magic)})`, "refused");
  }
  const n = new DataView(buffer).getUint32(8, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 12, n)));
  const arrays = new Map();
  for (const e of header.arrays) {
    const T = TYPED[e.dtype];
    if (T === undefined) {
      throw new PortError(`${what}: ${e.name}: dtype ${e.dtype} is not one this page reads`, "refused");
    }
    arrays.set(e.name, { data: new T(buffer, 12 + n + e.offset, e.nbytes / T.BYTES_PER_ELEMENT), shape: e.shape });
  }
  return arrays;
}

/** The kit: its manifest and the arrays of its two containers. `kit.array("textures.bin#sand/mip0")`
 *  (the manifest's `bin` entries) is an array by its container reference. */
export async function loadKit() {
  const manifest = JSON.parse(new TextDecoder().decode(await fetchBytes("manifest.json")));
  if (manifest.format !== "softpond-port-kit" || manifest.version !== 1) {
    throw new PortError("manifest.json: not a version-1 softpond port kit (format/version)", "refused");
  }
  const containers = {};
  for (const name of ["meshes.bin", "textures.bin"]) {
    containers[name] = readContainer(await fetchBytes(name), name);
  }
  return {
    manifest,
    array(ref) {
      const [file, name] = ref.split("#");
      const a = containers[file]?.get(name);
      if (a === undefined) {
        throw new PortError(`${ref}: not in the kit`, "refused");
      }
      return a;
    },
  };
}

/** Hand one stage back: `data` a Uint8Array (8-bit values) or Float32Array, `shape` [H, W] or
 *  [H, W, C], rows top-down. The harness writes OUT/stages/NAME.npy (and a PNG preview). */
export async function sendStage(name, data, shape) {
  const dtype = data instanceof Uint8Array ? "uint8" : data instanceof Float32Array ? "float32" : null;
  if (dtype === null) {
    throw new PortError(`stage ${name}: send a Uint8Array or a Float32Array, not ${data?.constructor?.name}`);
  }
  const q = new URLSearchParams({ dtype, shape: shape.join(",") });
  await post(`stage/${encodeURIComponent(name)}?${q}`, data, "application/octet-stream");
}

/** Every stage is sent: the harness writes them, with `info` in OUT/port.json, and exits 0. */
export async function done(info = {}) {
  await post("done", JSON.stringify(info), "application/json");
}

/** The page failed: the harness exits non-zero with `message` (kind "refused": 2, "no-context": 3,
 *  else 1); `detail` (a stack) goes to its stderr. */
export async function fail(message, kind = "error", detail = "") {
  await post("error", JSON.stringify({ message, kind, detail }), "application/json");
}

/** Run a page's `main()` (which sends its stages), then `done(info)` with what it returns; an
 *  exception becomes `fail` with its message and kind. */
export async function run(main) {
  try {
    await done((await main()) ?? {});
  } catch (e) {
    await fail(String(e?.message ?? e), e?.kind ?? "error", String(e?.stack ?? ""));
  }
}
