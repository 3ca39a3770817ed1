// meshprep's web viewer: a baked package (baked.glb + lapse.json) drawn through the room's
// windows with the seed system's shading equation, in plain WebGL 2. Nothing is fetched from
// outside the site's folder.
//
// The shader is the GLSL runtime's (meshprep/runtime/shaders.py, in GLSL ES: shaders.js): the step's shadow bit from
// its float word (floor(word / 2**bit) mod 2), Lambert toward the sun, the SH dot product of
// transfer and sky, times albedo/pi, 2**stops, clamped, sRGB; single-sided. A textured buffer
// gets the light per vertex and its atlas (an sRGB8 texture) per fragment.
//
// The navigator is runtime/navigator.py's state machine: the day in `period` seconds, two sky
// entries per shadow step, pause/resume, step, jump, automatic or manual exposure. A package
// with continuous shadows (_SHADOWTIME, bake --continuous-shadows) is drawn at the navigator's
// position between entries (constantsAt, as runtime/evaluate.py's constants_at): the sun on
// the great circle, sky and exposure blended, each vertex's shadow switching at its stored
// change time (bake/shadowtimes.py) — shadows sweep instead of jumping a step at a time.
// A soft sun's second bit-plane (_SHADOWSOFT, bake --sun-samples) makes each step's bit a
// visible share of the disc, 0, 1/3, 2/3 or 1 (bake/softsun.py). Bounced sunlight
// (_SUNBOUNCE, bake --bounced-sun): four basis values a vertex, weighted by the entry's
// sun_bounce_weights, times the sun's irradiance (bake/sunbounce.py).
//
// URL parameters: time=HH:MM (start there, paused), eye=X,Y,Z [m], exposure=STOPS (manual),
// offset=STOPS, window=NAME, size=WxH (per view), stereo=1, separation=M, period=S, play=1,
// heads=1 (eye positions from the server's /heads stream), sky=0 (no sky dome), shadows=map|baked|share
// (the sun's shadow per pixel from a depth map drawn from the sun, the default; the baked state
// per vertex, the seed's; or the map's share of the sun's disc drawn as grey, for inspection),
// shadowmap=N (the map's texels a side).
//
// The sun's shadow per pixel is the renderer's (meshprep/runtime/sunmap.py): the map drawn
// again whenever the sun moves, orthographic over the package's box (lightFrame, as
// light_frame there), read with percentage-closer soft shadows filtered to the sun's disc; the
// baked state where the map cannot tell.
//
// The sky dome is each entry's image (sky/*.png, written by meshprep web: the probe or the
// clear-sky model as the renderer draws it), stored as RGBE texels and decoded in the shader.

// the shaders and the packed data's constants, written by meshprep web from the one definition
// the renderer uses (meshprep/runtime/shaders.py)
import {
  BITS_PER_FLOAT, CODE_RANGE, VERTEX, FRAGMENT, TEXTURED_VERTEX, TEXTURED_FRAGMENT, SKY_VERTEX, SKY_FRAGMENT,
  FRAME_VERTEX, FRAME_FRAGMENT, PANEL_VERTEX, PANEL_FRAGMENT, MAP_SIZE, SUN_TAN,
  MAX_RADIUS, SHADOW_MODES, VERTEX_MAP, FRAGMENT_MAP, TEXTURED_VERTEX_MAP, TEXTURED_FRAGMENT_MAP,
} from "./shaders.js";

// the parts of a step a change is placed in: the largest power of two S with steps * S < 4096
export function subdivisions(steps) {
  let s = 1;
  while (steps * s * 2 < CODE_RANGE) s *= 2;
  return s;
}

export function slerp(a, b, u) {
  const c = Math.max(-1, Math.min(1, a[0] * b[0] + a[1] * b[1] + a[2] * b[2]));
  const om = Math.acos(c);
  const [wa, wb] = om < 1e-9 ? [1 - u, u] : [Math.sin((1 - u) * om) / Math.sin(om), Math.sin(u * om) / Math.sin(om)];
  const d = [0, 1, 2].map((i) => wa * a[i] + wb * b[i]);
  const n = Math.hypot(d[0], d[1], d[2]);
  return d.map((x) => x / n);
}

// the lapse at a float entry position: an entry-like object (the entry itself at a whole
// position) with `shadow_position`, the step position the shadows are drawn at
export function constantsAt(lapse, position) {
  const entries = lapse.entries;
  const p = Math.min(Math.max(position, 0), entries.length - 1);
  const k = Math.min(Math.floor(p), entries.length - 1), u = p - k;
  let e = entries[k];
  if (u > 0 && k + 1 < entries.length) {
    const a = entries[k], b = entries[k + 1];
    const mix = (x, y) => (Array.isArray(x) ? x.map((xi, i) => mix(xi, y[i])) : (1 - u) * x + u * y);
    e = { ...a, sun_direction_enu: slerp(a.sun_direction_enu, b.sun_direction_enu, u),
      sun_irradiance_rgb: mix(a.sun_irradiance_rgb, b.sun_irradiance_rgb), sky_sh_rgb: mix(a.sky_sh_rgb, b.sky_sh_rgb),
      exposure_stops: mix(a.exposure_stops, b.exposure_stops) };
    if (a.sun_bounce_weights && b.sun_bounce_weights) e.sun_bounce_weights = mix(a.sun_bounce_weights, b.sun_bounce_weights);
  }
  return { ...e, shadow_position: p / lapse.sky_per_step };
}

// -- the navigator -----------------------------------------------------------------------------

export function minutesOf(iso) {
  const t = iso.split("T")[1];
  return parseInt(t.slice(0, 2), 10) * 60 + parseInt(t.slice(3, 5), 10) + parseInt(t.slice(6, 8), 10) / 60;
}

export function parseHHMM(text) {
  const m = /^(\d{1,2}):(\d{2})$/.exec(String(text).trim());
  if (!m) throw new Error(`time ${JSON.stringify(text)}: give local time as HH:MM`);
  const h = parseInt(m[1], 10), mi = parseInt(m[2], 10);
  if (h > 23 || mi > 59) throw new Error(`time ${JSON.stringify(text)}: give local time as HH:MM (00:00 to 23:59)`);
  return 60 * h + mi;
}

export class Navigator {
  constructor(entries, { period = 30, loop = true, clock = () => performance.now() / 1000, continuous = false } = {}) {
    if (!entries.length) throw new Error("the lapse table has no entries");
    this.entries = entries;
    this.n = entries.length;
    this.period = period;
    this.loop = loop;
    this.clock = clock;
    this.minutes = entries.map((e) => minutesOf(e.time_local));
    this.position = 0;
    this.playing = false;
    this.t0 = null;
    this.manualStops = null;
    this.offsetStops = 0;
    this.continuous = continuous;  // jump to a time itself, not the nearest entry
  }
  sync() {
    if (!this.playing) return;
    const now = this.clock();
    this.position += (now - this.t0) * (this.n / this.period);
    this.t0 = now;
    if (this.position >= this.n) {
      if (this.loop) this.position %= this.n;
      else { this.position = this.n - 1; this.playing = false; }
    }
  }
  play() { this.sync(); if (!this.playing) { this.playing = true; this.t0 = this.clock(); } }
  pause() { this.sync(); this.playing = false; }
  toggle() { this.sync(); if (this.playing) this.pause(); else this.play(); }
  get index() { this.sync(); return Math.min(Math.floor(this.position), this.n - 1); }
  step(k = 1) {
    this.sync();
    let i = Math.floor(this.position) + k;
    i = this.loop ? ((i % this.n) + this.n) % this.n : Math.max(0, Math.min(this.n - 1, i));
    this.position = i;
    if (this.playing) this.t0 = this.clock();
  }
  indexOf(hhmm) {
    const target = parseHHMM(hhmm);
    let best = 0;
    for (let i = 1; i < this.n; i++) if (Math.abs(this.minutes[i] - target) < Math.abs(this.minutes[best] - target)) best = i;
    return best;
  }
  positionOf(hhmm) {  // the float entry position of a time (clamped to the table), as numpy.interp
    const target = parseHHMM(hhmm), m = this.minutes;
    if (target <= m[0]) return 0;
    for (let i = 1; i < this.n; i++) if (target <= m[i]) return i - 1 + (target - m[i - 1]) / (m[i] - m[i - 1]);
    return this.n - 1;
  }
  jump(hhmm) {
    this.sync();
    this.position = this.continuous ? this.positionOf(hhmm) : this.indexOf(hhmm);
    if (this.playing) this.t0 = this.clock();
  }
  jumpIndex(i) { this.sync(); this.position = Math.max(0, Math.min(this.n - 1, i)); if (this.playing) this.t0 = this.clock(); }
  nudgeExposure(d) { if (this.manualStops === null) this.offsetStops += d; else this.manualStops += d; }
  get entry() { return this.entries[this.index]; }
  get stops() { return this.manualStops !== null ? this.manualStops : this.entry.exposure_stops + this.offsetStops; }
}

// -- the off-axis projection (Kooima 2008), as meshprep.room.Window.off_axis_projection ------

function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function scale(a, s) { return [a[0] * s, a[1] * s, a[2] * s]; }
function add(a, b) { return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]; }
function norm(a) { return Math.sqrt(dot(a, a)); }

function offAxisParts(win, eye, near, far) {
  // row-major projection P and rotation M (rows: the window's right, up and normal)
  const o = win.origin, u = win.u, v = win.v;
  const pa = o, pb = [o[0] + u[0], o[1] + u[1], o[2] + u[2]], pc = [o[0] + v[0], o[1] + v[1], o[2] + v[2]];
  const vr = scale(u, 1 / norm(u)), vu = scale(v, 1 / norm(v)), vn = win.normal;
  const va = sub(pa, eye), vb = sub(pb, eye), vc = sub(pc, eye);
  const d = -dot(va, vn);
  if (!(d > 0)) throw new Error(`eye ${eye} is not on the room side of window ${win.name}`);
  const l = dot(vr, va) * near / d, r = dot(vr, vb) * near / d, b = dot(vu, va) * near / d, t = dot(vu, vc) * near / d;
  const P = [[2 * near / (r - l), 0, (r + l) / (r - l), 0], [0, 2 * near / (t - b), (t + b) / (t - b), 0],
    [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, -1, 0]];
  const M = [[vr[0], vr[1], vr[2], 0], [vu[0], vu[1], vu[2], 0], [vn[0], vn[1], vn[2], 0], [0, 0, 0, 1]];
  return { P, M };
}

function matmul(A, B) {
  return A.map((row) => [0, 1, 2, 3].map((j) => row[0] * B[0][j] + row[1] * B[1][j] + row[2] * B[2][j] + row[3] * B[3][j]));
}

function columnMajor(A) {
  const out = new Float32Array(16);
  for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) out[j * 4 + i] = A[i][j];
  return out;
}

function inverse(A) {  // 4x4, Gauss-Jordan with partial pivoting
  const m = A.map((row, i) => [...row, ...[0, 1, 2, 3].map((j) => (i === j ? 1 : 0))]);
  for (let c = 0; c < 4; c++) {
    let p = c;
    for (let r = c + 1; r < 4; r++) if (Math.abs(m[r][c]) > Math.abs(m[p][c])) p = r;
    [m[c], m[p]] = [m[p], m[c]];
    const d = m[c][c];
    for (let j = 0; j < 8; j++) m[c][j] /= d;
    for (let r = 0; r < 4; r++) if (r !== c) { const f = m[r][c]; for (let j = 0; j < 8; j++) m[r][j] -= f * m[c][j]; }
  }
  return m.map((row) => row.slice(4));
}

// -- the sun's map: its frame, as meshprep/runtime/sunmap.py's light_axes and light_frame ------

function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }

export function lightAxes(sun) {
  const s = scale(sun, 1 / norm(sun)), z = scale(s, -1);
  const up = Math.abs(s[2]) < 0.9 ? [0, 0, 1] : [1, 0, 0];
  let x = cross(up, z);
  x = scale(x, 1 / norm(x));
  return [x, cross(z, x), z];
}

// the map's frame over the box lo..hi (relative to the package's origin [m]): the matrix
// (column-major, origin-relative position -> clip space), a texel [m], the depth range [m]
export function lightFrame(sun, lo, hi, size) {
  const [x, y, z] = lightAxes(sun);
  const px = [], py = [], pz = [];
  for (let i = 0; i < 8; i++) {
    const c = [(i & 1 ? hi : lo)[0], (i & 2 ? hi : lo)[1], (i & 4 ? hi : lo)[2]];
    px.push(dot(c, x)); py.push(dot(c, y)); pz.push(dot(c, z));
  }
  const lo_ = (a) => Math.min(...a), hi_ = (a) => Math.max(...a);
  const cx = 0.5 * (lo_(px) + hi_(px)), cy = 0.5 * (lo_(py) + hi_(py));
  const half = 0.5 * Math.max(hi_(px) - lo_(px), hi_(py) - lo_(py), 1e-3) * (1 + 2 / size);
  const pad = 0.01 * (hi_(pz) - lo_(pz)) + 0.1;
  const z0 = lo_(pz) - pad, z1 = hi_(pz) + pad;
  const M = [[...scale(x, 1 / half), -cx / half], [...scale(y, 1 / half), -cy / half],
    [...scale(z, 2 / (z1 - z0)), -(z0 + z1) / (z1 - z0)], [0, 0, 0, 1]];
  return { matrix: columnMajor(M), texel: 2 * half / size, depthRange: z1 - z0 };
}

// the sky's NDC -> world direction matrix (eye at the origin), column-major
export function skyMatrix(win, eye, near = 0.05, far = 20000.0) {
  const { P, M } = offAxisParts(win, eye, near, far);
  return columnMajor(inverse(matmul(P, M)));
}

export function offAxis(win, eye, near = 0.05, far = 20000.0, origin = [0, 0, 0]) {
  // column-major 4x4 (WebGL's order) of projection * view * translate(origin)
  const { P, M } = offAxisParts(win, eye, near, far);
  const shift = sub(origin, eye);  // view: translate by -eye, then the model's origin back in
  const MV = M.map((row) => [row[0], row[1], row[2], row[0] * shift[0] + row[1] * shift[1] + row[2] * shift[2] + row[3]]);
  const out = new Float32Array(16);
  for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) {
    let s = 0;
    for (let k = 0; k < 4; k++) s += P[i][k] * MV[k][j];
    out[j * 4 + i] = s;
  }
  return out;
}

export function stereoEyes(win, eye, separation) {
  const right = scale(win.u, 1 / norm(win.u));
  return [sub(eye, scale(right, separation / 2)), [eye[0] + right[0] * separation / 2,
    eye[1] + right[1] * separation / 2, eye[2] + right[2] * separation / 2]];
}

// the eye stays inside the room box, a margin (scene.json's room.margin, 1 cm) from its faces:
// a window in a face of the box needs the eye in front of it
export function clampToRoom(eye, room) {
  const m = room.margin || 0;
  return eye.map((x, i) => Math.min(room.max[i] - m, Math.max(room.min[i] + m, x)));
}

// -- WebXR: the room as the user's space ---------------------------------------------------------

// the headset's "local-floor" space (x right, y up, -z forward, the floor at y = 0) placed in the
// room: its origin at the centre of the room box's floor, forward toward the first window (its
// normal reversed, level). Row-major 4x4 from XR to ENU coordinates.
export function xrAnchor(scene) {
  const n = scene.windows[0].normal, room = scene.room;
  let f = [-n[0], -n[1], 0];
  const l = Math.hypot(f[0], f[1]);
  f = l > 1e-6 ? [f[0] / l, f[1] / l, 0] : [0, 1, 0];  // a window in the ceiling or the floor: north
  const r = [f[1], -f[0], 0];
  const c = [(room.min[0] + room.max[0]) / 2, (room.min[1] + room.max[1]) / 2, room.min[2]];
  return [[r[0], 0, -f[0], c[0]], [r[1], 0, -f[1], c[1]], [0, 1, 0, c[2]], [0, 0, 0, 1]];
}

// an XR view's pose (`matrix`: the eye-to-XR-space transform, column-major, as XRRigidTransform
// gives it) in the room: its rotation R (rows: the eye's right, up and back axes in ENU, world to
// eye) and its position, clamped to the room box as the page's eye is
export function xrEye(anchor, matrix, room) {
  const X = (i, j) => matrix[j * 4 + i];
  const axis = (j) => [0, 1, 2].map((i) => anchor[i][0] * X(0, j) + anchor[i][1] * X(1, j) + anchor[i][2] * X(2, j));
  const p = [0, 1, 2].map((i) => anchor[i][0] * X(0, 3) + anchor[i][1] * X(1, 3) + anchor[i][2] * X(2, 3) + anchor[i][3]);
  return { R: [axis(0), axis(1), axis(2)], eye: clampToRoom(p, room) };
}

// row-major 4x4 of an XRView's projectionMatrix (column-major)
function rowMajor(m) { return [0, 1, 2, 3].map((i) => [0, 1, 2, 3].map((j) => m[j * 4 + i])); }

// the controllers: trigger (button 0) plays or pauses, squeeze (1) steps on, A/X (4) steps back,
// the thumbstick up or down (axis 3) changes the exposure by half a stop, its press (3) returns to
// the automatic exposure; each on the press, not while held
export function controllerActions(previous, gamepads) {
  const actions = [], now = [];
  gamepads.forEach((pad, k) => {
    const was = previous[k] || { buttons: [], stick: 0 };
    const pressed = pad.buttons.map((b) => !!(b && b.pressed));
    const stick = pad.axes && pad.axes.length > 3 ? (pad.axes[3] < -0.5 ? 1 : pad.axes[3] > 0.5 ? -1 : 0) : 0;
    const edge = (i) => pressed[i] && !was.buttons[i];
    if (edge(0)) actions.push("toggle");
    if (edge(1)) actions.push("step+");
    if (edge(4)) actions.push("step-");
    if (edge(3)) actions.push("auto");
    if (stick !== 0 && stick !== was.stick) actions.push(stick > 0 ? "brighter" : "darker");
    now.push({ buttons: pressed, stick });
  });
  return { actions, state: now };
}

// -- EXT_meshopt_compression: the codecs' bitstreams (the extension's Appendix A), decoded ----------

// mode 0, attributes (vertex codec version 0): `count` elements of `stride` bytes from `src`, a
// Uint8Array; each byte of an element a delta from the element before it (the tail's baseline for
// the first), zigzag-coded, in blocks of up to 256 elements, groups of 16, 0, 2, 4 or 8 bits a delta
export function decodeVertexBuffer(count, stride, src) {
  if (src[0] !== 0xa0) throw new Error(`not meshopt vertex data (header 0x${(src[0] || 0).toString(16)}, not 0xa0)`);
  if (!(Number.isInteger(stride) && stride >= 1 && stride <= 256) || !(Number.isInteger(count) && count >= 0)) {
    throw new Error(`meshopt vertex data: ${count} elements of ${stride} bytes (the codec takes 1 to 256 bytes)`);
  }
  const tail = Math.max(stride, 32);
  if (src.length < 1 + tail) throw new Error("meshopt vertex data: too short for its tail");
  const out = new Uint8Array(count * stride);
  const last = src.slice(src.length - stride);
  const blockMax = Math.min(Math.floor(8192 / stride) & ~15, 256);
  const deltas = new Uint8Array(256);
  let pos = 1;
  const need = (n) => { if (pos + n > src.length - tail) throw new Error("meshopt vertex data: truncated"); };
  for (let first = 0; first < count; first += blockMax) {
    const n = Math.min(count - first, blockMax), groups = Math.ceil(n / 16);
    for (let k = 0; k < stride; k++) {
      const header = pos;
      need(Math.ceil(groups / 4));
      pos += Math.ceil(groups / 4);
      for (let g = 0; g < groups; g++) {
        const mode = (src[header + (g >> 2)] >> ((g & 3) * 2)) & 3, at = g * 16;
        if (mode === 0) {
          deltas.fill(0, at, at + 16);
        } else if (mode === 3) {
          need(16);
          deltas.set(src.subarray(pos, pos + 16), at);
          pos += 16;
        } else {  // 2-bit (mode 1) or 4-bit (mode 2) codes, the first in the high bits; all ones: a byte follows
          const bits = mode === 1 ? 2 : 4, per = 8 / bits, ones = (1 << bits) - 1, packed = pos;
          need(2 * bits);
          pos += 2 * bits;
          for (let i = 0; i < 16; i++) {
            const d = (src[packed + Math.floor(i / per)] >> (8 - bits * (1 + (i % per)))) & ones;
            if (d === ones) { need(1); deltas[at + i] = src[pos++]; } else deltas[at + i] = d;
          }
        }
      }
      let v = last[k];
      for (let i = 0; i < n; i++) {
        const z = deltas[i];
        v = (v + ((z & 1) ? ~(z >> 1) : (z >> 1))) & 255;
        out[(first + i) * stride + k] = v;
      }
      last[k] = v;
    }
  }
  if (pos !== src.length - tail) throw new Error("meshopt vertex data: its length does not match its elements");
  return out;
}

// mode 1, triangles (index codec version 1): `count` indices, a triangle a code byte, with FIFOs of
// the 16 last edges and vertices, explicit indices as zigzag LEB128 deltas from the last one
export function decodeIndexBuffer(count, src) {
  if (src[0] !== 0xe1) throw new Error(`not meshopt triangle data (header 0x${(src[0] || 0).toString(16)}, not 0xe1)`);
  if (!Number.isInteger(count) || count < 0 || count % 3) throw new Error(`meshopt triangle data: ${count} indices`);
  if (src.length < 17 + count / 3) throw new Error("meshopt triangle data: too short");
  const out = new Uint32Array(count), aux = src.subarray(src.length - 16), end = src.length - 16;
  const edges = new Uint32Array(32), verts = new Uint32Array(16);
  let code = 1, data = 1 + count / 3, next = 0, last = 0, ef = 0, vf = 0;
  const edge = (x) => { const e = ((ef - 1 - x) & 15) * 2; return [edges[e], edges[e + 1]]; };
  const vertex = (y) => verts[(vf - 1 - y) & 15];
  const pushEdge = (a, b) => { edges[ef * 2] = a; edges[ef * 2 + 1] = b; ef = (ef + 1) & 15; };
  const pushVertex = (v) => { verts[vf] = v; vf = (vf + 1) & 15; };
  const byte = () => { if (data >= end) throw new Error("meshopt triangle data: truncated"); return src[data++]; };
  const explicit = () => {
    let v = 0, shift = 0, b;
    do { b = byte(); v += (b & 127) * 2 ** shift; shift += 7; } while (b & 128 && shift < 35);
    last = (last + ((v & 1) ? -Math.floor(v / 2) - 1 : Math.floor(v / 2))) >>> 0;
    return last;
  };
  for (let t = 0; t < count; t += 3) {
    const c0 = src[code++];
    let a, b, c;
    if (c0 < 0xf0) {  // a recent edge and a third vertex: the next, a recent one, last -+ 1 or explicit
      [a, b] = edge(c0 >> 4);
      const y = c0 & 15;
      if (y === 0) { c = next++; pushVertex(c); }
      else if (y < 0xd) c = vertex(y);
      else if (y < 0xf) { c = last = (y === 0xd ? last - 1 : last + 1) >>> 0; pushVertex(c); }
      else { c = explicit(); pushVertex(c); }
      pushEdge(c, b);
      pushEdge(a, c);
    } else {  // three vertices: through the table, or explicitly
      let z, w;
      if (c0 < 0xfe) {
        z = aux[c0 & 15] >> 4; w = aux[c0 & 15] & 15;
        a = next++;
        b = z === 0 ? next++ : vertex(z - 1);
        c = w === 0 ? next++ : vertex(w - 1);
      } else {
        const zw = byte();
        if (zw === 0) next = 0;
        z = zw >> 4; w = zw & 15;
        a = c0 === 0xfe ? next++ : explicit();
        b = z === 0 ? next++ : z < 0xf ? vertex(z - 1) : explicit();
        c = w === 0 ? next++ : w < 0xf ? vertex(w - 1) : explicit();
      }
      pushVertex(a);
      if (z === 0 || z === 0xf) pushVertex(b);
      if (w === 0 || w === 0xf) pushVertex(c);
      pushEdge(b, a);
      pushEdge(c, b);
      pushEdge(a, c);
    }
    out[t] = a; out[t + 1] = b; out[t + 2] = c;
  }
  if (data !== end) throw new Error("meshopt triangle data: its length does not match its triangles");
  return out;
}

// a bufferView's bytes: the BIN chunk's, or decoded where the view is EXT_meshopt_compression's
function viewBytes(doc, bin, index, name) {
  const view = doc.bufferViews[index], ext = (view.extensions || {}).EXT_meshopt_compression;
  if (!ext) return new Uint8Array(bin.buffer, bin.byteOffset + (view.byteOffset || 0), view.byteLength);
  if (ext.buffer !== 0) throw new Error(`${name}: bufferView ${index} is compressed in buffer ${ext.buffer}, not the GLB's`);
  if (ext.filter && ext.filter !== "NONE") throw new Error(`${name}: bufferView ${index} uses the meshopt filter ${ext.filter}, which this viewer does not decode`);
  const src = new Uint8Array(bin.buffer, bin.byteOffset + (ext.byteOffset || 0), ext.byteLength);
  try {
    if (ext.mode === "ATTRIBUTES") return decodeVertexBuffer(ext.count, ext.byteStride, src);
    if (ext.mode === "TRIANGLES") {
      const idx = decodeIndexBuffer(ext.count, src);
      if (ext.byteStride === 4) return new Uint8Array(idx.buffer);
      return new Uint8Array(Uint16Array.from(idx).buffer);
    }
  } catch (e) {
    throw new Error(`${name}: bufferView ${index}: ${e.message}`);
  }
  throw new Error(`${name}: bufferView ${index} uses the meshopt mode ${ext.mode}, which this viewer does not decode`);
}

// -- the GLB ------------------------------------------------------------------------------------

const COMPONENTS = { 5126: Float32Array, 5125: Uint32Array, 5123: Uint16Array, 5122: Int16Array, 5121: Uint8Array,
  5120: Int8Array };
const WIDTH = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 };
// what this viewer decodes of a compressed package (bake --compress)
const DECODED = ["EXT_meshopt_compression", "KHR_mesh_quantization"];

export function parseGLB(buffer, name = "baked.glb") {
  const dv = new DataView(buffer);
  if (buffer.byteLength < 20 || dv.getUint32(0, true) !== 0x46546c67) throw new Error(`${name}: not a glTF binary (GLB) file`);
  const total = dv.getUint32(8, true);
  if (total > buffer.byteLength) throw new Error(`${name}: truncated (${buffer.byteLength} of ${total} bytes)`);
  let offset = 12, doc = null, bin = null;
  while (offset + 8 <= total) {
    const length = dv.getUint32(offset, true), kind = dv.getUint32(offset + 4, true);
    if (kind === 0x4e4f534a) doc = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, offset + 8, length)));
    else if (kind === 0x004e4942) bin = new Uint8Array(buffer, offset + 8, length);
    offset += 8 + length;
  }
  if (!doc || !bin) throw new Error(`${name}: no JSON or no BIN chunk`);
  const unknown = (doc.extensionsRequired || []).filter((e) => !DECODED.includes(e));
  if (unknown.length) throw new Error(`${name}: needs ${unknown.join(", ")}, which this viewer does not decode`);
  const views = new Map();  // each bufferView decoded once
  const accessor = (i) => {
    const a = doc.accessors[i], view = doc.bufferViews[a.bufferView];
    const T = COMPONENTS[a.componentType], k = WIDTH[a.type];
    if (!T || !k) throw new Error(`${name}: accessor ${i} has component type ${a.componentType} ${a.type}`);
    if (!views.has(a.bufferView)) views.set(a.bufferView, viewBytes(doc, bin, a.bufferView, name));
    const bytes = views.get(a.bufferView);
    const stride = view.byteStride || T.BYTES_PER_ELEMENT * k;
    const start = bytes.byteOffset + (a.byteOffset || 0);
    if (a.count && (a.byteOffset || 0) + (a.count - 1) * stride + T.BYTES_PER_ELEMENT * k > bytes.byteLength) {
      throw new Error(`${name}: accessor ${i} runs past its bufferView`);
    }
    const out = new T(a.count * k);
    if (stride === T.BYTES_PER_ELEMENT * k && start % T.BYTES_PER_ELEMENT === 0) {
      out.set(new T(bytes.buffer, start, a.count * k));
    } else {
      const src = new DataView(bytes.buffer);
      const read = { 5126: "getFloat32", 5125: "getUint32", 5123: "getUint16", 5122: "getInt16", 5121: "getUint8",
        5120: "getInt8" }[a.componentType];
      for (let r = 0; r < a.count; r++) for (let c = 0; c < k; c++) {
        out[r * k + c] = src[read](start + r * stride + c * T.BYTES_PER_ELEMENT, true);
      }
    }
    if (a.normalized) {  // KHR_mesh_quantization's normalised integers, as floats
      const top = { 5122: 32767, 5120: 127, 5123: 65535, 5121: 255 }[a.componentType];
      const f = new Float32Array(out.length);
      for (let j = 0; j < out.length; j++) f[j] = Math.max(out[j] / top, -1);
      return { data: f, k, count: a.count };
    }
    return { data: out, k, count: a.count };
  };
  // a mesh's node: its translation and scale (a quantised POSITION's box), applied to its positions
  const meshNode = (mi) => (doc.nodes || []).find((nd) => nd.mesh === mi) || {};
  const placed = (pos, node) => {
    if (node.rotation || node.matrix) throw new Error(`${name}: mesh node ${node.name} is rotated; meshprep writes none`);
    const t = node.translation || [0, 0, 0], sc = node.scale || [1, 1, 1];
    if (!node.translation && !node.scale) return pos;
    const out = new Float32Array(pos.length);
    for (let j = 0; j < pos.length; j++) out[j] = t[j % 3] + sc[j % 3] * pos[j];
    return out;
  };
  const unit = (n) => {  // quantised normals renormalised, as meshprep's reader does
    for (let j = 0; j < n.length; j += 3) {
      const l = Math.hypot(n[j], n[j + 1], n[j + 2]) || 1;
      n[j] /= l; n[j + 1] /= l; n[j + 2] /= l;
    }
    return n;
  };
  const originNode = (doc.nodes || []).find((n) => n.name === "origin_enu");
  const origin = originNode && originNode.translation ? originNode.translation : [0, 0, 0];
  const buffers = [];
  for (const [mi, m] of (doc.meshes || []).entries()) {
    for (const prim of m.primitives) {
      const a = Object.assign({}, prim.attributes);
      // a textured primitive's albedo is _ALBEDO (glTF would multiply COLOR_0 into its texture)
      if (!("COLOR_0" in a) && "_ALBEDO" in a) a.COLOR_0 = a._ALBEDO;
      for (const key of ["POSITION", "NORMAL", "COLOR_0", "_SHADOWMASK", "_SHTRANSFER"]) {
        if (!(key in a)) throw new Error(`${name}: mesh ${m.name} lacks ${key}: not a baked package`);
      }
      const get = (key) => accessor(a[key]);
      const n = doc.accessors[a.POSITION].count;
      const transfer = new Float32Array(n * 12);
      ["_SHTRANSFER", "_SHTRANSFER1", "_SHTRANSFER2"].forEach((key, b) => {
        if (!(key in a)) return;
        const t = get(key);
        for (let r = 0; r < n; r++) for (let c = 0; c < t.k; c++) transfer[r * 12 + 4 * b + c] = t.data[r * t.k + c];
      });
      const mask = new Float32Array(n * 4);
      const m4 = get("_SHADOWMASK");
      for (let r = 0; r < n; r++) for (let c = 0; c < Math.min(4, m4.k); c++) mask[r * 4 + c] = m4.data[r * m4.k + c];
      let soft = null;  // a soft sun's second bit-plane (bake --sun-samples)
      if ("_SHADOWSOFT" in a) {
        const s4 = get("_SHADOWSOFT");
        soft = new Float32Array(n * 4);
        for (let r = 0; r < n; r++) for (let c = 0; c < Math.min(4, s4.k); c++) soft[r * 4 + c] = s4.data[r * s4.k + c];
      }
      let bounce = null;  // bounced sunlight's four basis values (bake --bounced-sun)
      if ("_SUNBOUNCE" in a) {
        const b4 = get("_SUNBOUNCE");
        bounce = new Float32Array(n * 4);
        for (let r = 0; r < n; r++) for (let c = 0; c < 4; c++) bounce[r * 4 + c] = b4.data[r * b4.k + c];
      }
      let times = null;
      if ("_SHADOWTIME" in a) {
        const t4 = get("_SHADOWTIME");
        times = new Float32Array(n * 4);
        for (let r = 0; r < n; r++) for (let c = 0; c < 4; c++) times[r * 4 + c] = t4.data[r * t4.k + c];
      }
      const albedo = get("COLOR_0");
      const rgb = new Float32Array(n * 3);
      for (let r = 0; r < n; r++) for (let c = 0; c < 3; c++) rgb[r * 3 + c] = albedo.data[r * albedo.k + c];
      let image = null;
      if (prim.material !== undefined && "TEXCOORD_0" in a) {
        const pbr = doc.materials[prim.material].pbrMetallicRoughness || {};
        if (pbr.baseColorTexture) {
          const img = doc.images[doc.textures[pbr.baseColorTexture.index].source];
          image = { bytes: viewBytes(doc, bin, img.bufferView, name),
            mime: img.mimeType, key: doc.textures[pbr.baseColorTexture.index].source,
            factor: (pbr.baseColorFactor || [1, 1, 1, 1]).slice(0, 3) };
        }
      }
      const normal = get("NORMAL");
      buffers.push({ name: m.name, indices: accessor(prim.indices).data, position: placed(get("POSITION").data, meshNode(mi)),
        normal: normal.data instanceof Float32Array && doc.accessors[a.NORMAL].normalized ? unit(normal.data) : normal.data, albedo: rgb, mask, transfer, times, soft, bounce,
        texcoord: image ? get("TEXCOORD_0").data : null, image });
    }
  }
  if (!buffers.length) throw new Error(`${name}: no meshes`);
  return { buffers, origin };
}

// -- drawing ----------------------------------------------------------------------------------

function program(gl, vs, fs) {
  const p = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("shader: " + gl.getShaderInfoLog(s));
    gl.attachShader(p, s);
  }
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error("program: " + gl.getProgramInfoLog(p));
  return p;
}

// an image as a texture, its bytes as they are (no flip, no colour conversion, no premultiplying),
// repeating; `internal` its format (SRGB8_ALPHA8: decoded from sRGB per texel), `filter` both filters;
// `mipmaps`: its mip chain built and read trilinearly (LINEAR_MIPMAP_LINEAR), as the renderer reads an atlas
function upload(gl, bitmap, internal, filter, mipmaps = false) {
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
  gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
  gl.pixelStorei(gl.UNPACK_COLORSPACE_CONVERSION_WEBGL, gl.NONE);
  gl.texImage2D(gl.TEXTURE_2D, 0, internal, gl.RGBA, gl.UNSIGNED_BYTE, bitmap);
  if (mipmaps) gl.generateMipmap(gl.TEXTURE_2D);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, mipmaps ? gl.LINEAR_MIPMAP_LINEAR : filter);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, filter);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.REPEAT);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.REPEAT);
  return tex;
}

// -- the renderer -------------------------------------------------------------------------------

export class Viewer {
  // options: shadows "map" (the default), "baked" or "share" (the map's share shown grey);
  // mapSize, the map's texels a side (at most the browser's largest texture)
  constructor(canvas, pkg, scene, lapse, options = {}) {
    const gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true, stencil: true });
    if (!gl) throw new Error("this browser has no WebGL 2");
    this.gl = gl;
    this.canvas = canvas;
    this.scene = scene;
    this.lapse = lapse;
    this.origin = pkg.origin;
    this.shadows = options.shadows || "map";
    if (!Object.prototype.hasOwnProperty.call(SHADOW_MODES, this.shadows)) {
      throw new Error(`shadows=${this.shadows}: one of ${Object.keys(SHADOW_MODES).join(", ")}`);
    }
    // the map's programs, or the seed's (the light per vertex, as few varyings as it had)
    const map = this.shadows !== "baked";
    this.plain = map ? program(gl, VERTEX_MAP, FRAGMENT_MAP) : program(gl, VERTEX, FRAGMENT);
    this.textured = map ? program(gl, TEXTURED_VERTEX_MAP, TEXTURED_FRAGMENT_MAP) : program(gl, TEXTURED_VERTEX, TEXTURED_FRAGMENT);
    this.draws = [];
    this.atlases = new Map();
    this.continuous = pkg.buffers.every((b) => b.times !== null);
    this.soft = pkg.buffers.every((b) => b.soft !== null);
    for (const b of pkg.buffers) this.draws.push(this.upload(b));
    if (this.shadows !== "baked") this.setupSunMap(pkg, options.mapSize);
    this.skyProgram = program(gl, SKY_VERTEX, SKY_FRAGMENT);
    this.skyVao = gl.createVertexArray();
    gl.bindVertexArray(this.skyVao);
    const quad = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, quad);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 3, -1, -1, 3]), gl.STATIC_DRAW);
    const loc = gl.getAttribLocation(this.skyProgram, "in_xy");
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, 2, gl.FLOAT, false, 0, 0);
    gl.bindVertexArray(null);
    this.skies = new Map();  // file name -> texture (loaded on demand)
  }

  async sky(name) {
    if (!name) return null;
    if (!this.skies.has(name)) {
      const r = await fetch(name);
      if (!r.ok) throw new Error(`${name}: ${r.status} ${r.statusText}`);
      const bitmap = await createImageBitmap(await r.blob(), { colorSpaceConversion: "none", premultiplyAlpha: "none" });
      this.skies.set(name, upload(this.gl, bitmap, this.gl.RGBA8, this.gl.NEAREST));  // RGBE: read exactly
    }
    return this.skies.get(name);
  }

  upload(b) {
    const gl = this.gl, prog = b.image ? this.textured : this.plain;
    const vao = gl.createVertexArray();
    gl.bindVertexArray(vao);
    const buffers = {};
    const attr = (name, data, k) => {
      const loc = gl.getAttribLocation(prog, name);
      if (loc < 0) return;
      const buf = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, k, gl.FLOAT, false, 0, 0);
      buffers[name] = buf;
    };
    const n = b.position.length / 3;
    const t = (k) => { const out = new Float32Array(n * 4); for (let r = 0; r < n; r++) for (let c = 0; c < 4; c++) out[r * 4 + c] = b.transfer[r * 12 + 4 * k + c]; return out; };
    attr("in_pos", b.position, 3);
    attr("in_normal", b.normal, 3);
    attr("in_albedo", b.albedo, 3);
    attr("in_mask", b.mask, 4);
    attr("in_t0", t(0), 4);
    attr("in_t1", t(1), 4);
    attr("in_t2", t(2), 4);
    attr("in_times", b.times || new Float32Array(n * 4), 4);
    attr("in_soft", b.soft || new Float32Array(n * 4), 4);
    attr("in_bounce", b.bounce || new Float32Array(n * 4), 4);
    if (b.image) attr("in_uv", b.texcoord, 2);
    const ibo = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ibo);
    const idx = b.indices instanceof Uint32Array ? b.indices : new Uint32Array(b.indices);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, idx, gl.STATIC_DRAW);
    gl.bindVertexArray(null);
    return { vao, count: idx.length, prog, image: b.image, ibo, positions: buffers.in_pos };
  }

  // the sun's depth map: a depth texture, its framebuffer, a position-only vertex array a
  // buffer, and the package's box (relative to its origin)
  setupSunMap(pkg, mapSize) {
    const gl = this.gl;
    const most = gl.getParameter(gl.MAX_TEXTURE_SIZE);
    this.mapSize = Math.min(mapSize || MAP_SIZE, most);
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const b of pkg.buffers) {
      const p = b.position;
      for (let i = 0; i < p.length; i += 3) {
        for (let k = 0; k < 3; k++) { if (p[i + k] < lo[k]) lo[k] = p[i + k]; if (p[i + k] > hi[k]) hi[k] = p[i + k]; }
      }
    }
    this.box = [lo, hi];
    this.shadowProgram = program(gl, FRAME_VERTEX, FRAME_FRAGMENT);  // positions through mvp: the map's matrix
    const loc = gl.getAttribLocation(this.shadowProgram, "in_pos");
    this.shadowDraws = this.draws.map((d) => {
      const vao = gl.createVertexArray();
      gl.bindVertexArray(vao);
      gl.bindBuffer(gl.ARRAY_BUFFER, d.positions);  // the drawing's own position buffer
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, d.ibo);
      gl.bindVertexArray(null);
      return { vao, count: d.count };
    });
    this.depth = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, this.depth);
    gl.texStorage2D(gl.TEXTURE_2D, 1, gl.DEPTH_COMPONENT32F, this.mapSize, this.mapSize);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    this.depthFbo = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.depthFbo);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.TEXTURE_2D, this.depth, 0);
    if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) {
      throw new Error("this browser cannot draw the sun's depth map (open the page with ?shadows=baked)");
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    this.mapKey = null;
  }

  // the map for the sun of `entry`, drawn again when the sun has moved; the framebuffer bound
  // before is bound again after
  sunMap(entry) {
    if (this.shadows === "baked") return;
    const sun = entry.sun_direction_enu.map(Math.fround);  // as the shader sees it (float32)
    const key = sun.join(",");
    if (key === this.mapKey) return;
    const gl = this.gl, bound = gl.getParameter(gl.FRAMEBUFFER_BINDING);
    const scissor = gl.isEnabled(gl.SCISSOR_TEST), viewport = gl.getParameter(gl.VIEWPORT);
    this.frame = lightFrame(sun, this.box[0], this.box[1], this.mapSize);
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.depthFbo);
    gl.disable(gl.SCISSOR_TEST);
    gl.viewport(0, 0, this.mapSize, this.mapSize);
    gl.clearDepth(1);
    gl.clear(gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.depthMask(true);
    gl.disable(gl.CULL_FACE);  // both sides: the package is open where cull cut it
    gl.useProgram(this.shadowProgram);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.shadowProgram, "mvp"), false, this.frame.matrix);
    for (const d of this.shadowDraws) {
      gl.bindVertexArray(d.vao);
      gl.drawElements(gl.TRIANGLES, d.count, gl.UNSIGNED_INT, 0);
    }
    gl.bindVertexArray(null);
    gl.bindFramebuffer(gl.FRAMEBUFFER, bound);
    gl.viewport(...viewport);
    if (scissor) gl.enable(gl.SCISSOR_TEST);
    this.mapKey = key;
  }

  mapUniforms(prog) {
    if (this.shadows === "baked") return;
    const gl = this.gl, u = (name) => gl.getUniformLocation(prog, name);
    gl.uniform1i(u("shadows"), SHADOW_MODES[this.shadows]);
    const f = this.frame;
    gl.activeTexture(gl.TEXTURE3);
    gl.bindTexture(gl.TEXTURE_2D, this.depth);
    gl.uniform1i(u("shadow_map"), 3);
    gl.uniformMatrix4fv(u("light_mvp"), false, f.matrix);
    gl.uniform1f(u("texel"), f.texel);
    gl.uniform1f(u("depth_range"), f.depthRange);
    gl.uniform1f(u("sun_tan"), SUN_TAN);
    gl.uniform1f(u("max_radius"), MAX_RADIUS);
    gl.uniform1f(u("map_size"), this.mapSize);
    gl.uniform1f(u("trust_baked"), 1);
  }

  async loadAtlases() {
    const gl = this.gl;
    for (const d of this.draws) {
      if (!d.image || this.atlases.has(d.image.key)) continue;
      const blob = new Blob([d.image.bytes], { type: d.image.mime });
      const bitmap = await createImageBitmap(blob, { colorSpaceConversion: "none", premultiplyAlpha: "none" });
      const most = gl.getParameter(gl.MAX_TEXTURE_SIZE);
      if (bitmap.width > most || bitmap.height > most) {
        throw new Error(`baked.glb: an atlas of ${bitmap.width} x ${bitmap.height} texels is larger than this ` +
          `browser's WebGL allows (${most}); cut or scale the atlas`);
      }
      this.atlases.set(d.image.key, upload(gl, bitmap, gl.SRGB8_ALPHA8, gl.LINEAR, true));  // decoded per texel, filtered, mipmapped
    }
  }

  uniforms(prog, entry, stops) {
    const gl = this.gl, step = entry.shadow_step;
    gl.uniform1i(gl.getUniformLocation(prog, "word"), Math.floor(step / BITS_PER_FLOAT));
    gl.uniform1f(gl.getUniformLocation(prog, "divisor"), Math.pow(2, step % BITS_PER_FLOAT));
    gl.uniform3fv(gl.getUniformLocation(prog, "sun_dir"), entry.sun_direction_enu);
    gl.uniform3fv(gl.getUniformLocation(prog, "sun_rgb"), entry.sun_irradiance_rgb);
    const sh = new Float32Array(27);
    entry.sky_sh_rgb.forEach((c, i) => sh.set(c, 3 * i));
    gl.uniform3fv(gl.getUniformLocation(prog, "sky_sh"), sh);
    gl.uniform1i(gl.getUniformLocation(prog, "n_sh"), entry.sky_sh_rgb.length);
    gl.uniform1f(gl.getUniformLocation(prog, "scale"), Math.pow(2, stops) / Math.PI);
    let parts = 0, t = step, nxt = step, f = 0;
    if (this.continuous && entry.shadow_position !== undefined) {
      const steps = this.lapse.shadow_steps, s = entry.shadow_position;
      parts = subdivisions(steps);
      t = Math.min(Math.floor(s), steps - 1);
      nxt = Math.min(t + 1, steps - 1);
      f = nxt > t ? s - t : 0;
      gl.uniform1i(gl.getUniformLocation(prog, "word"), Math.floor(t / BITS_PER_FLOAT));
      gl.uniform1f(gl.getUniformLocation(prog, "divisor"), Math.pow(2, t % BITS_PER_FLOAT));
    }
    gl.uniform1i(gl.getUniformLocation(prog, "word_next"), Math.floor(nxt / BITS_PER_FLOAT));
    gl.uniform1f(gl.getUniformLocation(prog, "divisor_next"), Math.pow(2, nxt % BITS_PER_FLOAT));
    gl.uniform1f(gl.getUniformLocation(prog, "step_f"), t);
    gl.uniform1f(gl.getUniformLocation(prog, "fraction"), f);
    gl.uniform1f(gl.getUniformLocation(prog, "parts"), parts);
    gl.uniform1f(gl.getUniformLocation(prog, "soft"), this.soft ? 1 : 0);
    gl.uniform4fv(gl.getUniformLocation(prog, "bounce_w"), entry.sun_bounce_weights || [0, 0, 0, 0]);
  }

  // views: [{window, eye}] side by side, each `size` [w, h], 4 px white gaps (as meshprep render)
  draw(views, size, entry, stops, sky = null) {
    const gl = this.gl, [w, h] = size, gap = 4;
    this.sunMap(entry);
    const width = views.length * w + (views.length - 1) * gap;
    if (this.canvas.width !== width || this.canvas.height !== h) { this.canvas.width = width; this.canvas.height = h; }
    gl.disable(gl.SCISSOR_TEST);
    gl.clearColor(1, 1, 1, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
    gl.enable(gl.SCISSOR_TEST);
    views.forEach((view, k) => {
      const x = k * (w + gap);
      gl.viewport(x, 0, w, h);
      gl.scissor(x, 0, w, h);
      gl.clearColor(0, 0, 0, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      this.drawScene(offAxis(view.window, view.eye, 0.05, 20000.0, this.origin), skyMatrix(view.window, view.eye),
        entry, stops, sky);
    });
    gl.bindVertexArray(null);
  }

  // the sky dome (`skyInv`: NDC -> world direction, column-major) and the model (`mvp`, column-major)
  drawScene(mvp, skyInv, entry, stops, sky) {
    const gl = this.gl;
    if (sky) {
      gl.disable(gl.DEPTH_TEST);
      gl.disable(gl.CULL_FACE);
      gl.useProgram(this.skyProgram);
      gl.uniformMatrix4fv(gl.getUniformLocation(this.skyProgram, "inv_rot_proj"), false, skyInv);
      gl.uniform1f(gl.getUniformLocation(this.skyProgram, "exposure"), Math.pow(2, stops));
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, sky);
      gl.uniform1i(gl.getUniformLocation(this.skyProgram, "probe"), 1);
      gl.bindVertexArray(this.skyVao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
    gl.enable(gl.DEPTH_TEST);
    gl.enable(gl.CULL_FACE);
    gl.frontFace(gl.CCW);
    for (const prog of [this.plain, this.textured]) {
      gl.useProgram(prog);
      this.uniforms(prog, entry, stops);
      this.mapUniforms(prog);
      gl.uniformMatrix4fv(gl.getUniformLocation(prog, "mvp"), false, mvp);
    }
    for (const d of this.draws) {
      gl.useProgram(d.prog);
      if (d.image) {
        gl.activeTexture(gl.TEXTURE0);
        gl.bindTexture(gl.TEXTURE_2D, this.atlases.get(d.image.key));
        gl.uniform1i(gl.getUniformLocation(d.prog, "atlas"), 0);
        gl.uniform3fv(gl.getUniformLocation(d.prog, "factor"), d.image.factor);
      }
      gl.bindVertexArray(d.vao);
      gl.drawElements(gl.TRIANGLES, d.count, gl.UNSIGNED_INT, 0);
    }
    gl.bindVertexArray(null);
  }

  // immersive: `views` [{viewport: [x, y, w, h], P (row-major 4x4), R (row-major 3x3, world to
  // eye), eye (ENU)}] into the bound framebuffer; the room's walls dark, the site seen through
  // the windows' rectangles only (a stencil of the window quads), as the package was culled for;
  // `panel` (or null) a textured quad in the room: the clock
  drawXR(views, entry, stops, sky, panel) {
    const gl = this.gl;
    if (!this.frameProgram) this.setupRoom();
    this.sunMap(entry);
    gl.disable(gl.SCISSOR_TEST);
    gl.clearColor(WALL[0], WALL[1], WALL[2], 1);
    gl.clearStencil(0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT | gl.STENCIL_BUFFER_BIT);
    for (const v of views) {
      const [x, y, w, h] = v.viewport;
      gl.viewport(x, y, w, h);
      gl.enable(gl.SCISSOR_TEST);
      gl.scissor(x, y, w, h);
      const V = [[...v.R[0], -dot(v.R[0], v.eye)], [...v.R[1], -dot(v.R[1], v.eye)], [...v.R[2], -dot(v.R[2], v.eye)],
        [0, 0, 0, 1]];
      const PV = matmul(v.P, V);
      const mvp = columnMajor(matmul(PV, [[1, 0, 0, this.origin[0]], [0, 1, 0, this.origin[1]], [0, 0, 1, this.origin[2]],
        [0, 0, 0, 1]]));
      const rot = [[...v.R[0], 0], [...v.R[1], 0], [...v.R[2], 0], [0, 0, 0, 1]];
      // the windows' rectangles into the stencil (no colour, no depth)
      gl.enable(gl.STENCIL_TEST);
      gl.stencilFunc(gl.ALWAYS, 1, 0xff);
      gl.stencilOp(gl.KEEP, gl.KEEP, gl.REPLACE);
      gl.colorMask(false, false, false, false);
      gl.depthMask(false);
      gl.disable(gl.DEPTH_TEST);
      gl.disable(gl.CULL_FACE);
      gl.useProgram(this.frameProgram);
      gl.uniformMatrix4fv(gl.getUniformLocation(this.frameProgram, "mvp"), false, mvp);
      gl.bindVertexArray(this.frameVao);
      gl.drawArrays(gl.TRIANGLES, 0, this.frameCount);
      gl.colorMask(true, true, true, true);
      gl.depthMask(true);
      // the sky and the model where a window is
      gl.stencilFunc(gl.EQUAL, 1, 0xff);
      gl.stencilOp(gl.KEEP, gl.KEEP, gl.KEEP);
      this.drawScene(mvp, columnMajor(inverse(matmul(v.P, rot))), entry, stops, sky);
      gl.disable(gl.STENCIL_TEST);
      if (panel) {
        gl.disable(gl.CULL_FACE);
        gl.enable(gl.DEPTH_TEST);
        gl.useProgram(this.panelProgram);
        gl.uniformMatrix4fv(gl.getUniformLocation(this.panelProgram, "mvp"), false, mvp);
        gl.activeTexture(gl.TEXTURE2);
        gl.bindTexture(gl.TEXTURE_2D, panel);
        gl.uniform1i(gl.getUniformLocation(this.panelProgram, "image"), 2);
        gl.bindVertexArray(this.panelVao);
        gl.drawArrays(gl.TRIANGLES, 0, 6);
      }
    }
    gl.disable(gl.SCISSOR_TEST);
    gl.bindVertexArray(null);
  }

  // the room's pieces for immersive mode: the windows' quads and the clock's panel (below the
  // first window, 1 cm into the room), relative to the package's origin
  setupRoom() {
    const gl = this.gl, o = this.origin, rel = (p) => [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
    const quad = (a, b, c, d) => [a, b, c, a, c, d].flatMap(rel);
    const corners = (w) => {
      const p0 = w.origin, pu = add(p0, w.u), puv = add(pu, w.v), pv = add(p0, w.v);
      return [p0, pu, puv, pv];
    };
    this.frameProgram = program(gl, FRAME_VERTEX, FRAME_FRAGMENT);
    const frame = new Float32Array(this.scene.windows.flatMap((w) => quad(...corners(w))));
    this.frameCount = frame.length / 3;
    this.frameVao = gl.createVertexArray();
    gl.bindVertexArray(this.frameVao);
    let buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, frame, gl.STATIC_DRAW);
    let loc = gl.getAttribLocation(this.frameProgram, "in_pos");
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
    const w = this.scene.windows[0], right = scale(w.u, 1 / norm(w.u)), up = scale(w.v, 1 / norm(w.v));
    const centre = add(add(w.origin, scale(w.u, 0.5)), add(scale(up, -0.12), scale(w.normal, 0.01)));
    const hw = 0.3, hh = 0.0375;  // a 0.6 m x 7.5 cm panel
    const at = (sx, sy) => add(centre, add(scale(right, sx * hw), scale(up, sy * hh)));
    const pos = quad(at(-1, -1), at(1, -1), at(1, 1), at(-1, 1));
    const uv = [0, 1, 1, 1, 1, 0, 0, 1, 1, 0, 0, 0];
    this.panelProgram = program(gl, PANEL_VERTEX, PANEL_FRAGMENT);
    this.panelVao = gl.createVertexArray();
    gl.bindVertexArray(this.panelVao);
    for (const [name, data, k] of [["in_pos", pos, 3], ["in_uv", uv, 2]]) {
      buf = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(data), gl.STATIC_DRAW);
      loc = gl.getAttribLocation(this.panelProgram, name);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, k, gl.FLOAT, false, 0, 0);
    }
    gl.bindVertexArray(null);
  }
}

// immersive mode's walls (dark grey); its two small programs (shaders.js: FRAME_*, the windows'
// quads into the stencil; PANEL_*, the clock's panel, a canvas texture shown as it is)
const WALL = [0.08, 0.08, 0.09];
// -- the page -----------------------------------------------------------------------------------

function fail(message) {
  const box = document.getElementById("error");
  if (box) { box.textContent = message; box.hidden = false; }
  window.meshprepError = message;
  document.body.dataset.state = "error";
}

async function fetchOk(name, kind) {
  let r;
  try { r = await fetch(name); } catch (e) { throw new Error(`${name}: could not be fetched (${e.message})`); }
  if (!r.ok) throw new Error(`${name}: ${r.status} ${r.statusText} — the site lacks it; write the site again with meshprep web`);
  return kind === "json" ? r.json().catch(() => { throw new Error(`${name}: not valid JSON`); }) : r.arrayBuffer();
}

function vec(text, n, what) {
  const v = String(text).split(",").map(Number);
  if (v.length !== n || v.some((x) => !Number.isFinite(x))) throw new Error(`${what} ${JSON.stringify(text)}: give ${n} numbers, comma-separated`);
  return v;
}

export async function start() {
  const t0 = performance.now();
  try {
    const q = new URLSearchParams(location.search);
    const [scene, lapse, glb] = await Promise.all([fetchOk("scene.json", "json"), fetchOk("lapse.json", "json"),
      fetchOk("baked.glb", "bin")]);
    if (!lapse.entries || !lapse.entries.length) throw new Error("lapse.json: no entries");
    const pkg = parseGLB(glb);
    const canvas = document.getElementById("view");
    let mapSize;
    if (q.has("shadowmap")) {
      mapSize = Number(q.get("shadowmap"));
      if (!Number.isInteger(mapSize) || mapSize < 16) {
        throw new Error(`shadowmap=${q.get("shadowmap")}: the map's texels a side, a whole number of at least 16`);
      }
    }
    const viewer = new Viewer(canvas, pkg, scene, lapse, { shadows: q.get("shadows") || "map", mapSize });
    await viewer.loadAtlases();
    const cfg = scene.navigator || {};
    const nav = new Navigator(lapse.entries, { period: parseFloat(q.get("period") || cfg.period_s || 30),
      loop: cfg.loop !== false, continuous: viewer.continuous });
    // what is drawn: the current entry, or with continuous shadows the position between entries
    const drawn = () => (viewer.continuous ? constantsAt(lapse, Math.min((nav.sync(), nav.position), nav.n - 1)) : nav.entry);
    const drawnStops = (e) => (nav.manualStops !== null ? nav.manualStops : e.exposure_stops + nav.offsetStops);
    const room = scene.room;
    let eye = q.has("eye") ? vec(q.get("eye"), 3, "eye") : room.center.slice();
    eye = clampToRoom(eye, room);
    let windows = scene.windows;
    if (q.has("window")) {
      windows = windows.filter((w) => w.name === q.get("window"));
      if (!windows.length) throw new Error(`window ${JSON.stringify(q.get("window"))}: the scene has ${scene.windows.map((w) => w.name).join(", ")}`);
    }
    const size = q.has("size") ? q.get("size").toLowerCase().split("x").map(Number) : windows[0].pixels;
    const stereo = q.get("stereo") === "1";
    const separation = parseFloat(q.get("separation") || "0.064");
    if (q.has("exposure")) nav.manualStops = parseFloat(q.get("exposure"));
    if (q.has("offset")) nav.offsetStops = parseFloat(q.get("offset"));
    if (q.has("time")) nav.jump(q.get("time"));
    else if (cfg.start) nav.jump(cfg.start);
    if (!q.has("time") || q.get("play") === "1") nav.play();
    const slider = document.getElementById("slider"), clock = document.getElementById("clock");
    slider.max = String(nav.n - 1);
    slider.addEventListener("input", () => nav.jumpIndex(parseInt(slider.value, 10)));
    const state = () => ({ index: nav.index, time: nav.entry.time_local.split("T")[1].slice(0, 5), playing: nav.playing,
      stops: nav.stops, eye: eye.slice(), manual: nav.manualStops !== null });
    const views = () => {
      const out = [];
      for (const w of windows) {
        if (stereo) for (const e of stereoEyes(w, eye, separation)) out.push({ window: w, eye: e });
        else out.push({ window: w, eye });
      }
      return out;
    };
    let frames = 0, xrFrames = 0, xrSession = null, pads = [];
    const skyNames = scene.sky || [];
    const noSky = q.get("sky") === "0";
    // the sky is never black: an entry whose image has not arrived yet is drawn under the image
    // of the nearest entry whose has, and every image of the day is loaded ahead, a few at a
    // time, from the entry shown onward (on a slow device images arrive slower than the day plays)
    const skyOf = (i) => {
      if (noSky) return null;
      for (let d = 0; d < nav.n; d++) {
        for (const j of d ? [i - d, i + d] : [i]) {
          const s = j >= 0 && j < nav.n ? viewer.skies.get(skyNames[j]) : null;
          if (s) return s;
        }
      }
      return null;
    };
    const want = new Set();
    let loading = 0, drawnSky = null;
    const AT_ONCE = 4;
    const load = (name) => {
      want.add(name);
      loading++;
      viewer.sky(name).then(() => {
        if (skyOf(nav.index) !== drawnSky) frame();  // a nearer sky than the one on screen: drawn now
      }).catch((e) => fail(e.message)).finally(() => {
        loading--;
        ahead();
      });
    };
    const ahead = () => {  // the next images not asked for yet, from the entry shown on
      for (let d = 0; d < nav.n && loading < AT_ONCE; d++) {
        const name = skyNames[(nav.index + d) % nav.n];
        if (!noSky && name && !viewer.skies.has(name) && !want.has(name)) load(name);
      }
    };
    const prefetch = (i) => {  // the sky of entry i first, ahead of the queue
      const name = skyNames[i];
      if (noSky || !name || viewer.skies.has(name) || want.has(name)) return;
      load(name);
    };
    await Promise.all([...new Set([nav.index].map((i) => skyNames[i]).filter(Boolean))].map((n) => noSky ? null : viewer.sky(n)));
    const frame = () => {
      if (xrSession) return;  // immersive: the session's frames draw
      prefetch(nav.index);
      prefetch((nav.index + 1) % nav.n);
      ahead();
      const e = drawn();
      drawnSky = skyOf(nav.index);
      viewer.draw(views(), size, e, drawnStops(e), drawnSky);
      const s = state();
      clock.textContent = `${s.time}  ${s.playing ? "playing" : "paused"}  exposure ${s.stops >= 0 ? "+" : ""}${s.stops.toFixed(2)} stops${s.manual ? "" : " (auto)"}`;
      slider.value = String(s.index);
      frames++;
    };
    const move = (axis, d) => { eye[axis] += d; eye = clampToRoom(eye, room); };
    window.addEventListener("keydown", (ev) => {
      const k = ev.key;
      if (k === " ") nav.toggle();
      else if (k === "ArrowRight") nav.step(1);
      else if (k === "ArrowLeft") nav.step(-1);
      else if (k === "+" || k === "=") nav.nudgeExposure(0.5);
      else if (k === "-") nav.nudgeExposure(-0.5);
      else if (k === "a") { nav.manualStops = null; nav.offsetStops = 0; }
      else if (k === "w") move(1, 0.1); else if (k === "s") move(1, -0.1);
      else if (k === "d") move(0, 0.1); else if (k === "q") move(0, -0.1);
      else if (k === "e") move(2, 0.1); else if (k === "c") move(2, -0.1);
      else return;
      ev.preventDefault();
      frame();
    });
    // the mouse: drag to move the eye across the first window (right/left, up/down), the wheel
    // toward or away from it; clamped to the room box like the keys
    const w0 = windows[0], unit = (a) => scale(a, 1 / norm(a));
    const across = unit(w0.u), up = unit(w0.v), toward = w0.normal;
    let drag = null;
    canvas.addEventListener("pointerdown", (ev) => { drag = [ev.clientX, ev.clientY]; });
    window.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("pointermove", (ev) => {
      if (!drag) return;
      const dx = (ev.clientX - drag[0]) * 0.005, dy = (ev.clientY - drag[1]) * 0.005;  // metres a pixel
      drag = [ev.clientX, ev.clientY];
      eye = clampToRoom(eye.map((x, i) => x + dx * across[i] - dy * up[i]), room);
      frame();
    });
    canvas.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      eye = clampToRoom(eye.map((x, i) => x - ev.deltaY * 0.002 * toward[i]), room);
      frame();
    }, { passive: false });
    if (q.get("heads") === "1") {
      const source = new EventSource("heads");
      source.onmessage = (ev) => {
        const v = ev.data.trim().split(/[\s,]+/).map(Number);
        if (v.length === 3 && v.every(Number.isFinite)) { eye = clampToRoom(v, room); frame(); }
      };
    }
    const anchor = xrAnchor(scene);
    const act = (actions) => {
      for (const a of actions) {
        if (a === "toggle") nav.toggle();
        else if (a === "step+") nav.step(1);
        else if (a === "step-") nav.step(-1);
        else if (a === "brighter") nav.nudgeExposure(0.5);
        else if (a === "darker") nav.nudgeExposure(-0.5);
        else if (a === "auto") { nav.manualStops = null; nav.offsetStops = 0; }
      }
    };
    // the clock in the room: a canvas drawn into a texture, updated when its text changes
    const clockCanvas = document.createElement("canvas");
    clockCanvas.width = 512; clockCanvas.height = 64;
    let clockText = null, clockTexture = null;
    const clockPanel = () => {
      const s = state();
      const text = `${s.time}  ${s.playing ? "playing" : "paused"}  ${s.stops >= 0 ? "+" : ""}${s.stops.toFixed(1)} stops`;
      if (text !== clockText) {
        const c = clockCanvas.getContext("2d");
        c.fillStyle = "#1a1a1e"; c.fillRect(0, 0, 512, 64);
        c.fillStyle = "#e8e8e8"; c.font = "36px sans-serif"; c.textBaseline = "middle";
        c.fillText(text, 16, 32);
        const gl = viewer.gl;
        if (!clockTexture) clockTexture = gl.createTexture();
        gl.bindTexture(gl.TEXTURE_2D, clockTexture);
        gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
        gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, clockCanvas);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
        clockText = text;
      }
      return clockTexture;
    };
    const xrFrame = (session, space, layer) => function onFrame(t, xf) {
      session.requestAnimationFrame(onFrame);
      const pose = xf.getViewerPose(space);
      if (!pose) return;
      const gamepads = [...session.inputSources].map((s) => s.gamepad).filter(Boolean);
      const polled = controllerActions(pads, gamepads);
      pads = polled.state;
      act(polled.actions);
      const e = drawn();
      const views = pose.views.map((v) => {
        const vp = layer.getViewport(v);
        return { viewport: [vp.x, vp.y, vp.width, vp.height], P: rowMajor(v.projectionMatrix),
          ...xrEye(anchor, v.transform.matrix, room) };
      });
      eye = views.reduce((m, v) => m.map((x, i) => x + v.eye[i] / views.length), [0, 0, 0]);
      viewer.gl.bindFramebuffer(viewer.gl.FRAMEBUFFER, layer.framebuffer);
      viewer.drawXR(views, e, drawnStops(e), skyOf(nav.index), clockPanel());
      prefetch(nav.index);
      ahead();
      xrFrames++;
    };
    const enterXR = async () => {
      const session = await navigator.xr.requestSession("immersive-vr", { requiredFeatures: ["local-floor"] });
      const gl = viewer.gl;
      let layer, space;
      try {
        if (gl.makeXRCompatible) await gl.makeXRCompatible();
        layer = new XRWebGLLayer(session, gl, { antialias: false, stencil: true, depth: true });
        // the renderer's clip distances (the default far plane, 1 km, would cut a site's distance off)
        session.updateRenderState({ baseLayer: layer, depthNear: 0.05, depthFar: 20000.0 });
        space = await session.requestReferenceSpace("local-floor");
      } catch (err) {
        session.end().catch(() => {});  // no session left open behind a failure
        throw err;
      }
      xrSession = session;
      session.addEventListener("end", () => {
        xrSession = null;
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
        frame();
      });
      session.requestAnimationFrame(xrFrame(session, space, layer));
    };
    const xrButton = document.getElementById("xr");
    if (navigator.xr && xrButton) {
      navigator.xr.isSessionSupported("immersive-vr").then((ok) => {
        if (!ok) return;
        xrButton.hidden = false;
        xrButton.addEventListener("click", () => enterXR().catch((err) => fail(`immersive mode: ${err.message}`)));
      }).catch(() => {});
    }
    // ?track=xr: the desktop page's eye from WebXR's viewer pose (an inline session: a phone, a
    // tracked display), through the same room anchoring, clamped to the room box
    if (q.get("track") === "xr") {
      if (!navigator.xr) throw new Error("track=xr: this browser has no WebXR");
      const session = await navigator.xr.requestSession("inline", { optionalFeatures: ["local"] });
      // an inline session runs its frames only with a layer (the page's canvas; the page draws as it does)
      session.updateRenderState({ baseLayer: new XRWebGLLayer(session, viewer.gl) });
      let space;
      try { space = await session.requestReferenceSpace("local"); } catch { space = await session.requestReferenceSpace("viewer"); }
      const tracked = (t, xf) => {
        session.requestAnimationFrame(tracked);
        const pose = xf.getViewerPose(space);
        if (!pose) return;
        const next = xrEye(anchor, pose.transform.matrix, room).eye;
        if (next.some((x, i) => x !== eye[i])) { eye = next; frame(); }
        xrFrames++;
      };
      session.requestAnimationFrame(tracked);
    }
    const loop = () => { if (nav.playing && !xrSession) frame(); requestAnimationFrame(loop); };
    frame();
    requestAnimationFrame(loop);
    const timing = (n) => {  // ms per frame over n frames, each finished by the GPU
      const px = new Uint8Array(4);
      const t = performance.now();
      for (let i = 0; i < n; i++) {
        const j = (nav.index + i) % nav.n;
        viewer.draw(views(), size, nav.entries[j], nav.stops, skyOf(j));
        viewer.gl.readPixels(0, 0, 1, 1, viewer.gl.RGBA, viewer.gl.UNSIGNED_BYTE, px);
      }
      frame();
      return (performance.now() - t) / n;
    };
    window.meshprep = { nav, state, frame, setEye: (v) => { eye = clampToRoom(v, room); frame(); },
      xrFrames: () => xrFrames, inXR: () => xrSession !== null, exitXR: () => xrSession && xrSession.end(),
      frames: () => frames, views: () => views().map((v) => v.eye), timing,
      loadSeconds: (performance.now() - t0) / 1000, triangles: pkg.buffers.reduce((s, b) => s + b.indices.length / 3, 0) };
    document.body.dataset.state = "ready";
  } catch (e) {
    fail(e.message || String(e));
  }
}
