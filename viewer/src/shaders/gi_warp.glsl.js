// GI warping in the fragment shader: the GLSL twin of addon/core/warp.py (section 4 of the
// paper, made exact). A reference cube is a float texture N wide and 6N high (faces stacked in
// +X, -X, +Y, -Y, +Z, -Z order, each face's row 0 first) holding GI in rgb and planar depth in a.
// All maths is in Blender world space (Z up); callers convert three.js positions first.

export const name = 'gi_warp';

// Named tolerances, equal to addon/core/tolerances.py and warp.py.
export const DEPTH_REL_TOL = 0.01;
export const DEPTH_TEXEL_TOL = 1.5;
export const HOLE_FILL_TOL_SCALE = 4.0;
export const HOLE_FILL_RADIUS = 2;
// Steps of a reflected ray's march through a node's depth (giReflect), before its bisection.
export const REFLECT_STEPS = 16;

// Codes of the per-pixel "used" output, as in warp.py.
export const CODES = { FILLED: 3, FALLBACK: 4, HOLE: -1, BACKGROUND: -2 };
// Debug views (the viewer's "view" menu) and the colours of "reference used".
export const VIEWS = { final: 0, 'GI only': 1, 'reference used': 2, holes: 3 };
export const USED_COLOURS = { 0: [1, 0, 0], 1: [0, 1, 0], 2: [0, 0, 1], 3: [1, 1, 0],
                              4: [0.2, 0.2, 1], [-1]: [1, 0, 1] };
const c3 = (v) => `vec3(${v.map(f).join(', ')})`;

const f = (x) => x.toFixed(6);

export const functions = /* glsl */ `
const float GI_DEPTH_REL_TOL = ${f(DEPTH_REL_TOL)};
const float GI_DEPTH_TEXEL_TOL = ${f(DEPTH_TEXEL_TOL)};
const float GI_FILL_TOL_SCALE = ${f(HOLE_FILL_TOL_SCALE)};
const vec3 GI_RIGHT[6] = vec3[6](vec3(0., -1., 0.), vec3(0., 1., 0.), vec3(1., 0., 0.),
                                 vec3(-1., 0., 0.), vec3(1., 0., 0.), vec3(1., 0., 0.));
const vec3 GI_UP[6] = vec3[6](vec3(0., 0., 1.), vec3(0., 0., 1.), vec3(0., 0., 1.),
                              vec3(0., 0., 1.), vec3(0., -1., 0.), vec3(0., 1., 0.));

// Face (major axis; ties go to x, then y), continuous texel (row, col) and planar depth of the
// offset d from a cube's centre.
void giLocate(vec3 d, float n, out int face, out float row, out float col, out float z) {
  vec3 a = abs(d);
  int axis = (a.x >= a.y && a.x >= a.z) ? 0 : ((a.y >= a.z) ? 1 : 2);
  float comp = axis == 0 ? d.x : (axis == 1 ? d.y : d.z);
  face = 2 * axis + (comp < 0.0 ? 1 : 0);
  z = abs(comp);
  float x = dot(d, GI_RIGHT[face]) / z;
  float y = dot(d, GI_UP[face]) / z;
  row = (1.0 - y) * 0.5 * n;
  col = (x + 1.0) * 0.5 * n;
}

vec4 giTexel(sampler2D cube, int face, int row, int col, int n) {
  return texelFetch(cube, ivec2(col, face * n + row), 0);
}

float giTolerance(float z, float n) {
  return GI_DEPTH_REL_TOL * z + GI_DEPTH_TEXEL_TOL * (2.0 * z / n);
}

// Depth-tested bilinear GI of one cube at P: rgb = GI, a = accepted weight (0: rejected).
// Taps beyond a face's edge reuse the edge texel (seams are not crossed).
vec4 giSampleCube(sampler2D cube, vec3 centre, float n, vec3 P, bool depthTest) {
  int face; float row; float col; float z;
  vec3 d = P - centre;
  if (dot(d, d) == 0.0) return vec4(0.0);
  giLocate(d, n, face, row, col, z);
  float v = row - 0.5, u = col - 0.5;
  float r0f = floor(v), c0f = floor(u);
  float fv = v - r0f, fu = u - c0f;
  int r0 = int(r0f), c0 = int(c0f), ni = int(n);
  float tol = giTolerance(z, n);
  vec3 total = vec3(0.0);
  float weight = 0.0;
  for (int t = 0; t < 4; t++) {
    int dr = t / 2, dc = t - 2 * (t / 2);
    float w = (dr == 0 ? 1.0 - fv : fv) * (dc == 0 ? 1.0 - fu : fu);
    vec4 texel = giTexel(cube, face, clamp(r0 + dr, 0, ni - 1), clamp(c0 + dc, 0, ni - 1), ni);
    bool ok = !depthTest || abs(texel.a - z) <= tol;
    if (ok) { total += w * texel.rgb; weight += w; }
  }
  return weight > 0.0 ? vec4(total / weight, weight) : vec4(0.0);
}

// Hole fill: mean GI of the texels in the nearest square ring (radius 1, then 2) around P's
// texel in the best cube that pass a depth test GI_FILL_TOL_SCALE times looser.
vec4 giFillNeighbourhood(sampler2D cube, vec3 centre, float n, vec3 P) {
  int face; float row; float col; float z;
  vec3 d = P - centre;
  if (dot(d, d) == 0.0) return vec4(0.0);
  giLocate(d, n, face, row, col, z);
  int ni = int(n);
  int r0 = clamp(int(floor(row)), 0, ni - 1), c0 = clamp(int(floor(col)), 0, ni - 1);
  float tol = GI_FILL_TOL_SCALE * giTolerance(z, n);
  for (int rad = 1; rad <= ${HOLE_FILL_RADIUS}; rad++) {
    vec3 total = vec3(0.0);
    float count = 0.0;
    for (int dr = -rad; dr <= rad; dr++) {
      for (int dc = -rad; dc <= rad; dc++) {
        if (max(abs(dr), abs(dc)) != rad) continue;
        int rr = r0 + dr, cc = c0 + dc;
        if (rr < 0 || rr >= ni || cc < 0 || cc >= ni) continue;
        vec4 texel = giTexel(cube, face, rr, cc, ni);
        if (abs(texel.a - z) <= tol) { total += texel.rgb; count += 1.0; }
      }
    }
    if (count > 0.0) return vec4(total / count, 1.0);
  }
  return vec4(0.0);
}

// The warp of one set of ranked references: rgb = GI, a = code (rank 0..2 of the reference
// used, 3 filled, 4 fallback, -1 hole).
vec4 giWarp(vec3 P, int count, bool fill,
            sampler2D ref0, vec3 c0, float n0, sampler2D ref1, vec3 c1, float n1,
            sampler2D ref2, vec3 c2, float n2, bool hasFallback, sampler2D fb, vec3 cf, float nf) {
  // Of the references that accept P, the nearest to P (ties: the better ranked); a reference
  // is sampled only when it is nearer than the best accepted so far (warp.py, step 4).
  vec4 r;
  vec4 best = vec4(0.0, 0.0, 0.0, -1.0);
  float bestDist = 1e38;
  if (count > 0) {
    r = giSampleCube(ref0, c0, n0, P, true);
    if (r.a > 0.0) { best = vec4(r.rgb, 0.0); bestDist = length(P - c0); }
  }
  if (count > 1 && length(P - c1) < bestDist) {
    r = giSampleCube(ref1, c1, n1, P, true);
    if (r.a > 0.0) { best = vec4(r.rgb, 1.0); bestDist = length(P - c1); }
  }
  if (count > 2 && length(P - c2) < bestDist) {
    r = giSampleCube(ref2, c2, n2, P, true);
    if (r.a > 0.0) { best = vec4(r.rgb, 2.0); }
  }
  if (best.a > -0.5) return best;
  if (fill && count > 0) {
    r = giFillNeighbourhood(ref0, c0, n0, P);
    if (r.a > 0.0) return vec4(r.rgb, 3.0);
  }
  if (fill && hasFallback) {
    r = giSampleCube(fb, cf, nf, P, false);
    if (r.a > 0.0) return vec4(r.rgb, 4.0);
  }
  return vec4(0.0, 0.0, 0.0, -1.0);
}

// The set being faded out (for FADE_S after a swap): its best reference alone, depth-tested,
// without fill or fallback: where it has a hole, the incoming set shows alone (giBlend). A
// second full warp would double the shader, and a CPU (SwiftShader) compiles it on the frame
// that first binds the cubes: measured, 8.8 s to the first GI frame with it, 5.1 s without.
vec4 giWarpFading(vec3 P, int count, sampler2D ref0, vec3 c0, float n0) {
  if (count == 0) return vec4(0.0, 0.0, 0.0, -1.0);
  vec4 r = giSampleCube(ref0, c0, n0, P, true);
  return r.a > 0.0 ? vec4(r.rgb, 0.0) : vec4(0.0, 0.0, 0.0, -1.0);
}

// Reflections (mirrors, metals, glossy floors): the radiance a node saw (its glossy part, Cycles'
// Combined from its centre c) along the ray from P in direction R, parallax-corrected with the
// node's depth: the ray is marched (steps growing to reach) until it passes behind the surface
// the node saw in its direction, then refined by bisection; a ray that only ever sees
// background texels leaves the scene and shows the world cube. Rough surfaces average a 3 x 3
// block of radiance texels, wider with roughness. Returns the radiance (0 without a world).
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

// The depth the node saw in the direction of offset d (nearest texel), and d's own planar depth z.
float giWallAt(sampler2D cube, float n, vec3 d, out float z) {
  int face; float row; float col;
  giLocate(d, n, face, row, col, z);
  int ni = int(n);
  return giTexel(cube, face, clamp(int(row), 0, ni - 1), clamp(int(col), 0, ni - 1), ni).a;
}

vec3 giReflect(sampler2D cube, sampler2D radiance, vec3 c, float n, vec3 P, vec3 R, float reach,
               float roughness, bool hasSky, sampler2D sky, float skyN) {
  const int STEPS = ${REFLECT_STEPS};
  float z;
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
    wall = giWallAt(cube, n, P + t * R - c, z);
    if (z >= wall) { hit = true; break; }
    before = t;
  }
  if (!hit) {
    // Out of reach: the sky where the node saw background that way (faces that see only sky
    // are stored without radiance), else what it saw there.
    if (wall > 1e30) return hasSky ? giRadianceAt(sky, skyN, R, 0.0) : vec3(0.0);
    return giRadianceAt(radiance, n, P + reach * R - c, roughness);
  }
  float lo = before, hi = t;
  for (int i = 0; i < 5; i++) {
    float mid = 0.5 * (lo + hi);
    if (giWallAt(cube, n, P + mid * R - c, z) <= z) hi = mid; else lo = mid;
  }
  return giRadianceAt(radiance, n, P + hi * R - c, roughness);
}

// Cross-fade of two warps (the set faded out, the set faded in, fade 0..1), per texel: mixed
// only where both accept; where one has a hole (code -1, GI 0) the other is used whole, so a
// hole never darkens the picture. The code is the incoming set's where it has one.
vec4 giBlend(vec4 older, vec4 newer, float fade) {
  bool oldOk = older.a > -0.5, newOk = newer.a > -0.5;
  if (oldOk && newOk) return vec4(mix(older.rgb, newer.rgb, fade), newer.a);
  return newOk ? newer : (oldOk ? older : newer);
}

// What a debug view shows for a fragment whose final colour is color and whose warp gave
// gi (rgb, code): GI only (the GI term, no albedo); the reference used (one colour per
// code: rank 0 red, 1 green, 2 blue, filled yellow, fallback blue-grey, hole magenta); holes
// (red where the warp found nothing, else the final colour).
vec3 giDebugView(int view, vec4 gi, vec3 color) {
  if (view == 1) return gi.rgb;
  if (view == 2) {
    int code = int(floor(gi.a + 0.5));
    return code == -1 ? ${c3(USED_COLOURS[-1])} : code == 4 ? ${c3(USED_COLOURS[4])}
      : code == 3 ? ${c3(USED_COLOURS[3])} : code == 2 ? ${c3(USED_COLOURS[2])}
      : code == 1 ? ${c3(USED_COLOURS[1])} : ${c3(USED_COLOURS[0])};
  }
  if (view == 3 && gi.a < -0.5) return vec3(1.0, 0.0, 0.0);
  return color;
}

// Cube lookup without parallax (the paper's "copy" baseline): the GI seen along the view ray.
vec3 giCopy(sampler2D cube, vec3 cameraPos, float n, vec3 P) {
  int face; float row; float col; float z;
  giLocate(P - cameraPos, n, face, row, col, z);
  int ni = int(n);
  return giTexel(cube, face, clamp(int(row), 0, ni - 1), clamp(int(col), 0, ni - 1), ni).rgb;
}
`;

// Uniform declarations of one reference set (suffix A: current, B: previous, for cross-fades).
export const setUniforms = (s) => /* glsl */ `
uniform sampler2D uGiRef0${s}, uGiRef1${s}, uGiRef2${s}, uGiFallback${s};
uniform vec3 uGiCentre0${s}, uGiCentre1${s}, uGiCentre2${s}, uGiCentreF${s};
uniform float uGiN0${s}, uGiN1${s}, uGiN2${s}, uGiNF${s};
uniform int uGiCount${s};
uniform bool uGiHasFallback${s};
`;

export const fadingCall = (s, P) => /* glsl */ `giWarpFading(${P}, uGiCount${s}, uGiRef0${s},
  uGiCentre0${s}, uGiN0${s})`;

export const setCall = (s, P, fill) => /* glsl */ `giWarp(${P}, uGiCount${s}, ${fill},
  uGiRef0${s}, uGiCentre0${s}, uGiN0${s}, uGiRef1${s}, uGiCentre1${s}, uGiN1${s},
  uGiRef2${s}, uGiCentre2${s}, uGiN2${s}, uGiHasFallback${s}, uGiFallback${s}, uGiCentreF${s},
  uGiNF${s})`;
