// GI warping in the fragment shader: the GLSL twin of addon/core/blend.py (the blended warp:
// each fragment's GI from the resident nodes whose capture points are nearest to it) and of
// addon/core/warp.py (the paper's ranked references, hole fill and parent: the fallback).
// The resident nodes live in one half-float texture array (gi/nodes.js), one layer a node
// ("slot"): N wide and 6N high, faces stacked in +X, -X, +Y, -Y, +Z, -Z order, each face's
// row 0 first, GI in rgb and planar depth in a. A slot table holds each slot's capture point and
// fade (a node replacing another fades in over FADE_S, per node), and a list of the slots the
// blend may take (the candidates: one texel each). All maths is in Blender world space (Z up);
// callers convert three.js positions first.

export const name = 'gi_warp';

// Dynamic lights a tree's GI bases may hold (a uniform array; gi/nodes.js fills it).
export const MAX_BASES = 8;

// Named tolerances, equal to addon/core/tolerances.py and warp.py.
export const DEPTH_REL_TOL = 0.01;
export const DEPTH_TEXEL_TOL = 1.5;
export const HOLE_FILL_TOL_SCALE = 4.0;
export const HOLE_FILL_RADIUS = 2;
// addon/core/tolerances.py: SOFT_DEPTH_SCALE and WRAP_FLOOR (the blend's soft test and wrap),
// FALLBACK_WEIGHT (the nodes' weight below which the fallback fills in), NEAREST_NODES (how
// many nodes a fragment blends); blend.py's SMALL_SET_RADIUS (the kernel's radius over the
// farthest node's where there are no more).
export const SOFT_DEPTH_SCALE = 2.0;
export const WRAP_FLOOR = 0.0;
export const FALLBACK_WEIGHT = 0.05;
export const NEAREST_NODES = 12;
export const SMALL_SET_RADIUS = 1.1;
// Steps of a reflected ray's march through a node's depth (giReflect), before its bisection.
export const REFLECT_STEPS = 16;

// Codes of the per-pixel "used" output, as in warp.py.
export const CODES = { FILLED: 3, FALLBACK: 4, BLENDED: 5, HOLE: -1, BACKGROUND: -2 };
// Debug views (the viewer's "view" menu) and the colours of "reference used" (blended: cyan).
export const VIEWS = { final: 0, 'GI only': 1, 'reference used': 2, holes: 3 };
export const USED_COLOURS = { 0: [1, 0, 0], 1: [0, 1, 0], 2: [0, 0, 1], 3: [1, 1, 0],
                              4: [0.2, 0.2, 1], 5: [0, 1, 1], [-1]: [1, 0, 1] };
const c3 = (v) => `vec3(${v.map(f).join(', ')})`;

const f = (x) => x.toFixed(6);

// Face maths alone (the sky box uses it on a plain cube texture).
export const faceFunctions = /* glsl */ `
// Face (major axis; ties go to x, then y), continuous texel (row, col) and planar depth of the
// offset d from a cube's centre. Each face's right and up axes (addon/core/cube.py), written as
// selects: +X (-y, z), -X (y, z), +Y (x, z), -Y (-x, z), +Z (x, -y), -Z (x, y). A table indexed
// by the face (a constant array) cost a CPU-rendered frame 12% more: SwiftShader keeps
// dynamically indexed arrays in memory.
void giLocate(vec3 d, float n, out int face, out float row, out float col, out float z) {
  vec3 a = abs(d);
  int axis = (a.x >= a.y && a.x >= a.z) ? 0 : ((a.y >= a.z) ? 1 : 2);
  float comp = axis == 0 ? d.x : (axis == 1 ? d.y : d.z);
  face = 2 * axis + (comp < 0.0 ? 1 : 0);
  z = abs(comp);
  float sgn = comp < 0.0 ? -1.0 : 1.0;
  float x = (axis == 0 ? -sgn * d.y : (axis == 1 ? sgn * d.x : d.x)) / z;
  float y = (axis == 2 ? -sgn * d.y : d.z) / z;
  row = (1.0 - y) * 0.5 * n;
  col = (x + 1.0) * 0.5 * n;
}

vec4 giTexel(sampler2D cube, int face, int row, int col, int n) {
  return texelFetch(cube, ivec2(col, face * n + row), 0);
}
`;

// The uniforms of the resident nodes (gi/nodes.js fills them).
export const declarations = /* glsl */ `
uniform highp sampler2DArray uGiNodes; // uGiLayers layers a slot: rgb GI, a planar depth; bases
uniform int uGiLayers;                 // 1 + the dynamic lights with a GI basis
uniform vec3 uGiBasisScale[${MAX_BASES}];   // each light's energy x colour (0: off)
uniform highp sampler2D uGiSlots;      // slots x 2: (capture point, fade), (previous slot + 1)
uniform highp sampler2D uGiNear;       // the blend's candidates: (capture point, slot + fade / 2)
uniform int uGiNearCount;              // how many (0: the fallback alone)
uniform float uGiN;                    // face resolution of every slot
uniform ivec4 uGiRefSlots;             // the paper's references, best first, and the parent (-1: none)
uniform int uGiRefCount;
`;

// giBlendNearest's insertion of candidate key k into the K + 1 smallest so far (k0 < k1 < ...):
// with the keys sorted, the new k_j is min(k_j, max(k_j-1, k)), from the last down (two
// integer operations a place, where compare-and-swap took five; SwiftShader keeps dynamically
// indexed arrays in memory, so the places are written out).
function insertCode() {
  const lines = [];
  for (let j = NEAREST_NODES; j > 0; j--) lines.push(`      k${j} = min(k${j}, max(k${j - 1}, k));`);
  lines.push('      k0 = min(k0, k);');
  return lines.join('\n');
}

const nearestIndices = Array.from({ length: NEAREST_NODES + 1 }, (_, j) => j);

export const functions = /* glsl */ `
#ifndef GI_FADE
#define GI_FADE 1
#endif
#ifndef GI_LAYERS
#define GI_LAYERS uGiLayers
#endif
${declarations}
${faceFunctions}
const float GI_DEPTH_REL_TOL = ${f(DEPTH_REL_TOL)};
const float GI_DEPTH_TEXEL_TOL = ${f(DEPTH_TEXEL_TOL)};
const float GI_FILL_TOL_SCALE = ${f(HOLE_FILL_TOL_SCALE)};
const float GI_SOFT_SCALE = ${f(SOFT_DEPTH_SCALE)};
const float GI_WRAP_FLOOR = ${f(WRAP_FLOOR)};
const float GI_FALLBACK_WEIGHT = ${f(FALLBACK_WEIGHT)};
const float GI_SMALL_SET_RADIUS = ${f(SMALL_SET_RADIUS)};
const float GI_NO_DISTANCE = 1e38;
const uint GI_NO_KEY = 0xffffffffu;

// A slot's texel: rgb the GI (the rest's plus each light's basis times its intensity: one
// weighted sum a texel, before any blend), a the depth.
// GI_LAYERS: uGiLayers, or the same count compiled in (material.js's variant: a loop of known
// length, none for a tree without bases).
vec4 giNodeTexel(int slot, int face, int row, int col, int n) {
  ivec3 at = ivec3(col, face * n + row, slot * GI_LAYERS);
  vec4 texel = texelFetch(uGiNodes, at, 0);
  for (int l = 1; l < GI_LAYERS; l++) {
    texel.rgb += uGiBasisScale[l - 1] * texelFetch(uGiNodes, at + ivec3(0, 0, l), 0).rgb;
  }
  return texel;
}

vec3 giSlotCentre(int slot) { return texelFetch(uGiSlots, ivec2(slot, 0), 0).xyz; }

float giTolerance(float z, float n) {
  return GI_DEPTH_REL_TOL * z + GI_DEPTH_TEXEL_TOL * (2.0 * z / n);
}

// How far a tap passes the depth test: test 0 none (1), 1 hard (warp.py), 2 soft (blend.py:
// whole within the tolerance, fading to nothing at GI_SOFT_SCALE times it).
float giAccept(float stored, float z, float tol, int test) {
  if (test == 0) return 1.0;
  float e = abs(stored - z);
  if (test == 1) return e <= tol ? 1.0 : 0.0;
  return clamp((GI_SOFT_SCALE * tol - e) / ((GI_SOFT_SCALE - 1.0) * tol), 0.0, 1.0);
}

// Depth-tested bilinear GI of one slot's cube at P: rgb = GI, a = accepted bilinear weight
// (0: rejected). Taps beyond a face's edge reuse the edge texel (seams are not crossed).
vec4 giSampleNode(int slot, vec3 centre, vec3 P, int test) {
  int face; float row; float col; float z;
  vec3 d = P - centre;
  if (dot(d, d) == 0.0) return vec4(0.0);
  giLocate(d, uGiN, face, row, col, z);
  float v = row - 0.5, u = col - 0.5;
  float r0f = floor(v), c0f = floor(u);
  float fv = v - r0f, fu = u - c0f;
  int r0 = int(r0f), c0 = int(c0f), ni = int(uGiN);
  float tol = giTolerance(z, uGiN);
  vec3 total = vec3(0.0);
  float weight = 0.0;
  for (int t = 0; t < 4; t++) {
    int dr = t / 2, dc = t - 2 * (t / 2);
    vec4 texel = giNodeTexel(slot, face, clamp(r0 + dr, 0, ni - 1), clamp(c0 + dc, 0, ni - 1), ni);
    float w = (dr == 0 ? 1.0 - fv : fv) * (dc == 0 ? 1.0 - fu : fu) * giAccept(texel.a, z, tol, test);
    total += w * texel.rgb;
    weight += w;
  }
  return weight > 0.0 ? vec4(total / weight, weight) : vec4(0.0);
}

// A slot's sample with its fade: a node that replaced another (the slot table's previous slot)
// is mixed with it where both accept; where one rejects, the other is used whole (a hole
// never darkens the picture). Compiled in only while a node fades (GI_FADE: material.js's
// variant): the second sample of every corner cost a CPU-rendered frame two fifths of its time.
vec4 giSampleEntry(int slot, vec4 entry, vec3 P, int test) {
  vec4 r = giSampleNode(slot, entry.xyz, P, test);
#if GI_FADE
  if (entry.w >= 1.0) return r;
  int prev = int(texelFetch(uGiSlots, ivec2(slot, 1), 0).x + 0.5) - 1;
  if (prev < 0) return r;
  vec4 q = giSampleNode(prev, giSlotCentre(prev), P, test);
  if (r.a > 0.0 && q.a > 0.0) return mix(q, r, entry.w);
  return r.a > 0.0 ? r : q;
#else
  return r;
#endif
}

vec4 giSampleSlot(int slot, vec3 P, int test) {
  return giSampleEntry(slot, texelFetch(uGiSlots, ivec2(slot, 0), 0), P, test);
}

// The blended warp (blend.py): the K nearest candidates to P (their distance over their fade
// while they fade in), each weighted by the kernel (1 - (d / r)^2)^2 (r: the (K + 1)-th
// distance, or GI_SMALL_SET_RADIUS times the farthest where there are no more), normalised,
// times wrap times the soft depth test's acceptance. rgb = GI, a = the total weight (0: no node
// accepts P).
void giAddNearest(int slot, float d, float r, vec3 P, vec3 nrm, inout vec3 total,
                  inout float weight, inout float kernel) {
  if (slot < 0) return;
  float q = d / r;
  float k = clamp(1.0 - q * q, 0.0, 1.0);
  k *= k;
  kernel += k;
  if (k <= 0.0) return;
  vec4 entry = texelFetch(uGiSlots, ivec2(slot, 0), 0);
  vec4 s = giSampleEntry(slot, entry, P, 2);
  if (s.a <= 0.0) return;
  vec3 to = entry.xyz - P;
  float cosine = dot(to, nrm) / max(length(to), 1e-12);
  float half1 = 0.5 * (cosine + 1.0);
  float wrap = dot(nrm, nrm) > 0.0 ? half1 * half1 + GI_WRAP_FLOOR : 1.0;
  float w = k * wrap * s.a;
  total += w * s.rgb;
  weight += w;
}

// A candidate's distance to P over its fade (GI_NO_DISTANCE: fading from nothing, not one).
float giNearDistance(vec4 e, vec3 P) {
  float fade = 2.0 * (e.w - floor(e.w));
  return fade > 0.0 ? length(P - e.xyz) / fade : GI_NO_DISTANCE;
}

// The nearest are found by keys: a distance's bits (a non-negative float's bits order as it
// does) with the candidate's index in the lowest 8 (the candidates are at most MAX_SLOTS,
// gi/nodes.js), so one integer orders both the distance and, where the distances agree to
// 2^-15, the candidates' order, as blend.py's stable sort does; the distances themselves are
// then taken again whole. With compare-and-swap on (distance, slot) pairs the Cornell box's
// CPU-rendered frame cost 2.06x GI off, with the keys 1.70x (45 candidates, 1280 x 720, the
// two shaders side by side in one run).
vec4 giBlendNearest(vec3 P, vec3 nrm) {
${nearestIndices.map((j) => `  uint k${j} = GI_NO_KEY;`).join('\n')}
  for (int c = 0; c < uGiNearCount; c++) {
    float d = giNearDistance(texelFetch(uGiNear, ivec2(c, 0), 0), P);
    uint k = (floatBitsToUint(d) & 0xffffff00u) | uint(c);
    if (d < GI_NO_DISTANCE && k < k${NEAREST_NODES}) {
${insertCode()}
    }
  }
${nearestIndices.map((j) => `  int s${j} = -1; float d${j} = 0.0;
  if (k${j} != GI_NO_KEY) {
    vec4 e = texelFetch(uGiNear, ivec2(int(k${j} & 0xffu), 0), 0);
    s${j} = int(floor(e.w) + 0.5);
    d${j} = giNearDistance(e, P);
  }`).join('\n')}
  float far = 0.0;
${nearestIndices.slice(0, -1).map((j) => `  if (s${j} >= 0) far = d${j};`).join('\n')}
  float r = s${NEAREST_NODES} >= 0 ? d${NEAREST_NODES} : GI_SMALL_SET_RADIUS * far;
  vec3 total = vec3(0.0);
  float weight = 0.0, kernel = 0.0;
${nearestIndices.slice(0, -1).map((j) => `  giAddNearest(s${j}, d${j}, r, P, nrm, total, weight, kernel);`).join('\n')}
  return weight > 0.0 && kernel > 0.0 ? vec4(total / weight, weight / kernel) : vec4(0.0);
}

// Hole fill: mean GI of the texels in the nearest square ring (radius 1, then 2) around P's
// texel in the best cube that pass a depth test GI_FILL_TOL_SCALE times looser. The ring is
// walked as its four sides (8 rad taps), not as its square with the inside skipped: a CPU
// rasteriser runs every iteration of a loop, skipped or not.
void giFillTap(int slot, int face, int rr, int cc, int ni, float z, float tol,
               inout vec3 total, inout float count) {
  if (rr < 0 || rr >= ni || cc < 0 || cc >= ni) return;
  vec4 texel = giNodeTexel(slot, face, rr, cc, ni);
  if (abs(texel.a - z) <= tol) { total += texel.rgb; count += 1.0; }
}

vec4 giFillNeighbourhood(int slot, vec3 P) {
  int face; float row; float col; float z;
  vec3 d = P - giSlotCentre(slot);
  if (dot(d, d) == 0.0) return vec4(0.0);
  giLocate(d, uGiN, face, row, col, z);
  int ni = int(uGiN);
  int r0 = clamp(int(floor(row)), 0, ni - 1), c0 = clamp(int(floor(col)), 0, ni - 1);
  float tol = GI_FILL_TOL_SCALE * giTolerance(z, uGiN);
  for (int rad = 1; rad <= ${HOLE_FILL_RADIUS}; rad++) {
    vec3 total = vec3(0.0);
    float count = 0.0;
    for (int t = -rad; t < rad; t++) { // each side from a corner up to the next one
      giFillTap(slot, face, r0 - rad, c0 + t, ni, z, tol, total, count);   // top, left to right
      giFillTap(slot, face, r0 + t, c0 + rad, ni, z, tol, total, count);   // right, downwards
      giFillTap(slot, face, r0 + rad, c0 - t, ni, z, tol, total, count);   // bottom, leftwards
      giFillTap(slot, face, r0 - t, c0 - rad, ni, z, tol, total, count);   // left, upwards
    }
    if (count > 0.0) return vec4(total / count, 1.0);
  }
  return vec4(0.0);
}

// The paper's ranked references (warp.py, step 4): of those that accept P, the nearest to P
// (ties: the better ranked); a reference is sampled only when it is nearer than the best
// accepted so far. rgb = GI, a = the rank used (0..2), -1 where none accepts.
vec4 giNearestRef(vec3 P, int count, ivec4 refs) {
  vec4 best = vec4(0.0, 0.0, 0.0, -1.0);
  float bestDist = 1e38;
  for (int i = 0; i < 3; i++) {
    if (i >= count) break;
    int slot = refs[i];
    float dist = length(P - giSlotCentre(slot));
    if (i > 0 && dist >= bestDist) continue;
    vec4 r = giSampleSlot(slot, P, 1);
    if (r.a > 0.0) { best = vec4(r.rgb, float(i)); bestDist = dist; }
  }
  return best;
}

// The parent's cube without a depth test (code 4), where nothing else answers; -1 without one.
vec4 giParentUntested(vec3 P, int parent) {
  vec4 r = parent >= 0 ? giSampleSlot(parent, P, 0) : vec4(0.0);
  return r.a > 0.0 ? vec4(r.rgb, 4.0) : vec4(0.0, 0.0, 0.0, -1.0);
}

// The single-node warp (warp.py): rgb = GI, a = code (rank 0..2 of the reference used, 3
// filled, 4 fallback, -1 hole). refs: slots best first (-1 unused), .w the parent.
vec4 giWarp(vec3 P, int count, bool fill, ivec4 refs) {
  vec4 best = giNearestRef(P, count, refs);
  if (best.a > -0.5 || !fill) return best;
  if (count > 0) {
    vec4 r = giFillNeighbourhood(refs[0], P);
    if (r.a > 0.0) return vec4(r.rgb, 3.0);
  }
  return giParentUntested(P, refs.w);
}

// The GI at P with normal nrm: the blend where the nodes weigh GI_FALLBACK_WEIGHT or more
// (code 5); below it the single-node warp fills in what they lack of it (its code), as
// blend.py does; before any candidate is known (uGiNearCount 0), the single-node warp alone.
vec4 giAt(vec3 P, vec3 nrm) {
  vec4 b = uGiNearCount > 0 ? giBlendNearest(P, nrm) : vec4(0.0);
  if (b.a >= GI_FALLBACK_WEIGHT && b.a > 0.0) return vec4(b.rgb, 5.0);
  vec4 w = giWarp(P, uGiRefCount, true, uGiRefSlots);
  if (w.a < -0.5) return b.a > 0.0 ? vec4(b.rgb, 5.0) : w;
  return vec4((b.rgb * b.a + w.rgb * (GI_FALLBACK_WEIGHT - b.a)) / GI_FALLBACK_WEIGHT, w.a);
}

// Reflections (mirrors, metals, glossy floors): the radiance a node saw (its glossy part, Cycles'
// Combined from its centre c) along the ray from P in direction R, parallax-corrected with the
// node's depth (its slot): the ray is marched (steps growing to reach) until it passes behind
// the surface the node saw in its direction, then refined by bisection; a ray that only ever
// sees background texels leaves the scene and shows the world cube. Rough surfaces average a
// 3 x 3 block of radiance texels, wider with roughness. Returns the radiance (0 without a world).
// A box as wide as GGX's lobe (+-roughness^2 n texels, 5 x 5 taps) was measured on the classroom
// (tests/bench/results/classroom_reflections.md): it mended the chrome window frames and blurred
// the chairs, and the viewer's frame scored 0.807 against Cycles where this block gives 0.811.
vec3 giRadianceAt(sampler2D radiance, float n, vec3 d, float roughness) {
  int face; float row; float col; float z;
  giLocate(d, n, face, row, col, z);
  int ni = int(n);
  float spread = max(0.0, roughness * roughness * n * 0.25);
  if (spread < 0.5) return giTexel(radiance, face, clamp(int(row), 0, ni - 1), clamp(int(col), 0, ni - 1), ni).rgb;
  vec3 total = vec3(0.0);
  for (int t = 0; t < 9; t++) {
    float dr = float(t / 3 - 1) * spread, dc = float(t - 3 * (t / 3) - 1) * spread;
    total += giTexel(radiance, face, clamp(int(row + dr), 0, ni - 1), clamp(int(col + dc), 0, ni - 1), ni).rgb;
  }
  return total / 9.0;
}

// The depth the node in slot saw in the direction of offset d (nearest texel), and d's own
// planar depth z.
float giWallAt(int slot, vec3 d, out float z) {
  int face; float row; float col;
  giLocate(d, uGiN, face, row, col, z);
  int ni = int(uGiN);
  return giNodeTexel(slot, face, clamp(int(row), 0, ni - 1), clamp(int(col), 0, ni - 1), ni).a;
}

vec3 giReflect(int slot, sampler2D radiance, vec3 P, vec3 R, float reach,
               float roughness, bool hasSky, sampler2D sky, float skyN) {
  const int STEPS = ${REFLECT_STEPS};
  float z;
  float n = uGiN;
  vec3 c = giSlotCentre(slot);
  // Start where the ray leaves P's own texel and its bilinear neighbours, as seen from the node
  // (which sees P's surface there): the depth test's slope tolerance (1.5 texels) across the
  // node's line of sight to P. A ray along that line stays in P's texel and would meet P's own
  // surface at once.
  float dist = length(P - c);
  vec3 sight = (P - c) / max(dist, 1e-12);
  float across = length(R - dot(R, sight) * sight);
  float start = clamp(GI_DEPTH_TEXEL_TOL * 2.0 * dist / n / max(across, 1e-3), 0.002 * reach, 0.5 * reach);
  float before = start, t = start, wall = 0.0;
  bool hit = false;
  for (int i = 0; i <= STEPS; i++) {
    t = start + (reach - start) * float(i * i) / float(STEPS * STEPS);
    wall = giWallAt(slot, P + t * R - c, z);
    if (z >= wall) { hit = true; break; }
    before = t;
  }
  if (!hit) {
    // Out of reach: the sky where the node saw background that way (faces that see only sky
    // are stored without radiance), else what it saw there.
    if (wall > 1e30) return hasSky ? giRadianceAt(sky, skyN, R, roughness) : vec3(0.0);
    return giRadianceAt(radiance, n, P + reach * R - c, roughness);
  }
  float lo = before, hi = t;
  for (int i = 0; i < 5; i++) {
    float mid = 0.5 * (lo + hi);
    if (giWallAt(slot, P + mid * R - c, z) <= z) hi = mid; else lo = mid;
  }
  return giRadianceAt(radiance, n, P + hi * R - c, roughness);
}

// What a debug view shows for a fragment whose final colour is color and whose warp gave
// gi (rgb, code): GI only (the GI term, no albedo); the reference used (one colour per
// code: blended cyan, rank 0 red, 1 green, 2 blue, filled yellow, fallback blue-grey, hole
// magenta); holes (red where the warp found nothing, else the final colour).
vec3 giDebugView(int view, vec4 gi, vec3 color) {
  if (view == 1) return gi.rgb;
  if (view == 2) {
    int code = int(floor(gi.a + 0.5));
    return code == -1 ? ${c3(USED_COLOURS[-1])} : code == 5 ? ${c3(USED_COLOURS[5])}
      : code == 4 ? ${c3(USED_COLOURS[4])}
      : code == 3 ? ${c3(USED_COLOURS[3])} : code == 2 ? ${c3(USED_COLOURS[2])}
      : code == 1 ? ${c3(USED_COLOURS[1])} : ${c3(USED_COLOURS[0])};
  }
  if (view == 3 && gi.a < -0.5) return vec3(1.0, 0.0, 0.0);
  return color;
}

// Cube lookup without parallax (the paper's "copy" baseline): the GI seen along the view ray.
vec3 giCopy(int slot, vec3 cameraPos, vec3 P) {
  int face; float row; float col; float z;
  giLocate(P - cameraPos, uGiN, face, row, col, z);
  int ni = int(uGiN);
  return giNodeTexel(slot, face, clamp(int(row), 0, ni - 1), clamp(int(col), 0, ni - 1), ni).rgb;
}
`;
