// Material patching: three.js's MeshStandardMaterial and MeshPhysicalMaterial get the GI at
// their shader chunks' anchors (#include lines, never a pattern over a chunk's body), so an
// app's materials, its own onBeforeCompile and three.js's updates keep working. The program
// cache key is a hash of what the patch adds (not a version bumped by hand) and the variant
// compiled, joined to the key the material had.
//
// The GI mode, whether reflections are drawn, whether a node is fading in and the layers of a
// slot are compiled in (a variant: defines, one program each, which three.js caches), not
// chosen by uniforms: on a CPU rasteriser (SwiftShader) a frame costs what the shader holds,
// whatever a uniform chooses. With the GI code in place and its mode off, the Cornell box's
// frame took 7.6 s, against 0.72 s with the mode compiled in (0.68 s for three.js's stock
// materials). For the same reason the reflection march is compiled only into the materials
// that may show it (mayReflect): a matte material never runs it.
//
// The GI pass (the variant's pass; gimap.js, `resolution` below 1): the GI is computed at a
// fraction of the frame's pixels, by twins of the materials (passTwin) drawn into a smaller
// target, and the frame's materials take it from there (giUpsample): the GI's code then runs
// at a quarter of the frame's pixels or fewer. The GI maps' texels are coarse (32 px a cube
// face for a room), so the GI seldom changes within a few of the frame's pixels. Where it does,
// at the edges of surfaces, the upsample keeps the GI of the fragment's own surface (its
// plane), as a joint bilateral upsample keeps that of its depth. The reflection march runs in
// the pass too, and is upsampled alike.
import * as THREE from 'three';

import { functions } from '../shaders/gi_warp.glsl.js';

const VERTEX_COMMON = 'out vec3 vGiWorld;';
const VERTEX_PROJECT = 'vGiWorld = (modelMatrix * vec4(transformed, 1.0)).xyz;';
// The upsample's depth test: a GI pass texel is the fragment's own surface where its depth is
// within this fraction of the depth the fragment's plane has along that texel's ray.
export const UPSAMPLE_DEPTH_TOL = 0.01;

const FRAGMENT_COMMON = `in vec3 vGiWorld;
uniform int uGiView, uGiReflSlot;
uniform vec3 uGiCamera;
uniform mat4 uGiToBlender;
uniform sampler2D uGiRefl, uGiSky;
uniform float uGiReach, uGiSkyN;
uniform bool uGiHasRefl, uGiHasSky;
uniform vec3 uGiLobe; // a sample at rest: (xi, 1) of its point in GGX's lobe; z 0: a moving frame
${functions}
#if GI_REFLECT
// The radiance the node's cube gives the ray reflected at P (Blender space) for a fragment's view
// direction and normal (three's view space, after normal maps) and three's roughness. A moving
// frame marches the mirror ray and averages a block of texels where it ends, a quarter of the
// lobe wide; a sample at rest marches one ray of the lobe (its half vector drawn from GGX's
// distribution, alpha = roughness^2, by uGiLobe.xy) and averages the same block there, so that
// the mean of the samples is the lobe's average with each of its rays marched: where a ray
// meets a nearer surface than the mirror ray does, and what it sees there. (The block smooths
// what lies between the samples' rays.)
vec3 giReflectFrom(vec3 P, vec3 viewDir, vec3 nrm, float roughness) {
  vec3 dir = reflect(-viewDir, nrm);
  if (uGiLobe.z > 0.0) {
    float a2 = pow(roughness, 4.0);
    float cosT = sqrt((1.0 - uGiLobe.x) / (1.0 + (a2 - 1.0) * uGiLobe.x));
    float sinT = sqrt(max(0.0, 1.0 - cosT * cosT));
    float phi = 6.283185307 * uGiLobe.y;
    vec3 t = normalize(cross(abs(nrm.z) < 0.999 ? vec3(0.0, 0.0, 1.0) : vec3(1.0, 0.0, 0.0), nrm));
    vec3 h = normalize(sinT * cos(phi) * t + sinT * sin(phi) * cross(nrm, t) + cosT * nrm);
    vec3 l = reflect(-viewDir, h);
    dir = dot(l, nrm) > 0.0 ? l : dir; // a ray below the surface: the mirror ray's
  }
  vec3 R = normalize(mat3(uGiToBlender) * inverseTransformDirection(dir, viewMatrix));
  return giReflect(uGiReflSlot, uGiRefl, P, R, uGiReach, roughness, uGiHasSky, uGiSky, uGiSkyN);
}
#endif
#if GI_PASS == 1
// The GI pass's second target: the reflected radiance (rgb) and a 1 (a) where the material
// reflects.
layout(location = 1) out highp vec4 giPassReflection;
uniform float uGiPassScale;       // the pass's pixels over the frame's, across
#endif
#if GI_PASS == 2
uniform highp sampler2D uGiPass;  // the GI pass: rgb the GI, a the view depth (0: nothing drawn)
uniform highp sampler2D uGiPassReflection; // and the reflected radiance (rgb)
uniform vec4 uGiPassViewport;     // the frame's viewport (x, y, width, height), in its pixels
uniform vec4 uGiRay;              // view rays from NDC (gimap.js, passRay)

// The view depth at which the ray through NDC xy' meets the plane dot(nv, X) = plane; xy is
// xy' * uGiRay.xy + uGiRay.zw: the ray t (xy, -1) from the eye (perspective), or (xy, 0) - t z
// (orthographic).
float giPlaneDepth(vec3 nv, float plane, vec2 xy) {
  float across = isOrthographic ? -nv.z : dot(nv, vec3(xy, -1.0));
  float along = isOrthographic ? plane - dot(nv.xy, xy) : plane;
  return abs(across) > 1e-20 ? along / across : 1e30;
}

// One texel of the upsample: kept (its bilinear weight) where its depth is on the plane; the
// nearest to the plane so far in case none is. Its reflection alike, where the pass's material
// marched one (a: 1; a texel of a matte surface on the same plane has none): reflTotal gets
// (weight x radiance, weight), and the marched texel nearest to the plane is kept.
void giUpsampleTap(ivec2 at, vec2 xy, float bilinear, vec3 nv, float plane, float tol,
                   inout vec3 total, inout vec4 reflTotal, inout float weight, inout vec3 nearest,
                   inout float nearestErr, inout vec4 nearestRefl, inout float nearestReflErr) {
  vec4 s = texelFetch(uGiPass, at, 0);
  float err = s.a > 0.0 ? abs(s.a - giPlaneDepth(nv, plane, xy)) : 1e30;
  float w = err <= tol ? bilinear : 0.0;
  total += w * s.rgb;
  weight += w;
  if (err < nearestErr) { nearestErr = err; nearest = s.rgb; }
#if GI_REFLECT
  vec4 r = texelFetch(uGiPassReflection, at, 0);
  reflTotal += w * r.a * vec4(r.rgb, 1.0);
  if (r.a > 0.0 && err < nearestReflErr) { nearestReflErr = err; nearestRefl = vec4(r.rgb, 1.0); }
#endif
}

// The GI at the fragment from the GI pass (frag: gl_FragCoord.xy; view: the fragment's view-space
// position; nv: its geometric normal, view space). Of the pass's four texels around it
// (bilinear weights), those on the fragment's plane: each texel's depth against the depth the
// plane has along that texel's own ray, within UPSAMPLE_DEPTH_TOL of it (a slanted floor keeps
// its texels; a chair in front of a wall does not lend the wall its GI). Where none is, the
// texel nearest to the plane (a surface narrower than the pass's texels). The reflection the
// pass marched comes with the same weights, over the texels that marched one; where none on
// the plane did, the marched texel nearest to it (a chrome tube's neighbour on the tube); where
// none of the four did, a = 0 (reflection: rgb, and a 1 where found).
vec3 giUpsample(vec2 frag, vec3 view, vec3 nv, out vec4 reflection) {
  vec2 size = vec2(textureSize(uGiPass, 0));
  vec2 p = (frag - uGiPassViewport.xy) / uGiPassViewport.zw * size - 0.5;
  vec2 b = floor(p);
  vec2 f = p - b, g = 1.0 - f;
  ivec2 last = ivec2(size) - 1;
  ivec2 lo = clamp(ivec2(b), ivec2(0), last), hi = clamp(ivec2(b) + 1, ivec2(0), last);
  vec2 xy0 = ((vec2(lo) + 0.5) / size * 2.0 - 1.0) * uGiRay.xy + uGiRay.zw;
  vec2 xy1 = ((vec2(hi) + 0.5) / size * 2.0 - 1.0) * uGiRay.xy + uGiRay.zw;
  float plane = dot(nv, view), tol = ${UPSAMPLE_DEPTH_TOL.toFixed(6)} * -view.z;
  vec3 total = vec3(0.0), nearest = vec3(0.0);
  vec4 reflTotal = vec4(0.0), nearestRefl = vec4(0.0);
  float weight = 0.0, nearestErr = 1e30, nearestReflErr = 1e30;
  giUpsampleTap(lo, xy0, g.x * g.y, nv, plane, tol, total, reflTotal, weight, nearest, nearestErr,
                nearestRefl, nearestReflErr);
  giUpsampleTap(ivec2(hi.x, lo.y), vec2(xy1.x, xy0.y), f.x * g.y, nv, plane, tol, total, reflTotal,
                weight, nearest, nearestErr, nearestRefl, nearestReflErr);
  giUpsampleTap(ivec2(lo.x, hi.y), vec2(xy0.x, xy1.y), g.x * f.y, nv, plane, tol, total, reflTotal,
                weight, nearest, nearestErr, nearestRefl, nearestReflErr);
  giUpsampleTap(hi, xy1, f.x * f.y, nv, plane, tol, total, reflTotal, weight, nearest, nearestErr,
                nearestRefl, nearestReflErr);
  reflection = reflTotal.a > 0.0 ? vec4(reflTotal.rgb / reflTotal.a, 1.0) : nearestRefl;
  return weight > 0.0 ? total / weight : nearest;
}
#endif`;
// GI at P in the variant's mode (GI_MODE: MODES in gimap.js; the blend's wrap term wants the
// surface's normal in Blender space: three's normal (view space, after normal maps), back to
// world, then the manifest's matrix).
const GI_TERM = `
#if GI_MODE != 0
vec3 giP = (uGiToBlender * vec4(vGiWorld, 1.0)).xyz; // three.js -> Blender world
#endif
#if GI_MODE == 2
vec3 giNormal = normalize(mat3(uGiToBlender) * inverseTransformDirection(normal, viewMatrix));
if (uGiNearCount > 0 || uGiRefCount > 0) giA = giAt(giP, giNormal);
#elif GI_MODE == 3
if (uGiRefCount > 0) giA = giWarp(giP, uGiRefCount, true, uGiRefSlots);
#elif GI_MODE == 1
if (uGiRefCount > 0) giA = vec4(giCopy(uGiRefSlots.x, (uGiToBlender * vec4(uGiCamera, 1.0)).xyz, giP), 0.0);
#endif
`;
// The GI pass's fragment (GI_PASS 1): the GI term and the view depth, as soon as the normal is
// known (after three's normal maps), and none of the lighting after it; and the reflection where
// the material's reflections are compiled in. The frame's fragment chooses between it and the GI
// as it would inline (FRAGMENT_LIGHTS), so the pass marches wherever the material may reflect.
const FRAGMENT_PASS = `
#if GI_PASS == 1
{
  vec4 giA = vec4(0.0);
${GI_TERM}
  giPassReflection = vec4(0.0);
#if GI_REFLECT && (GI_MODE == 2 || GI_MODE == 3)
  if (uGiHasRefl) {
    // three's roughness (lights_physical_fragment, after this point): its geometric part from
    // the normal's change across a pixel, the frame's pixel (the pass's is 1 / uGiPassScale of
    // them across).
    vec3 giDxy = max(abs(dFdx(nonPerturbedNormal)), abs(dFdy(nonPerturbedNormal))) * uGiPassScale;
    float giRoughness = min(max(roughnessFactor, 0.0525) + max(max(giDxy.x, giDxy.y), giDxy.z), 1.0);
    vec3 giViewDir = isOrthographic ? vec3(0.0, 0.0, 1.0) : normalize(vViewPosition);
    giPassReflection = vec4(giReflectFrom(giP, giViewDir, normal, giRoughness), 1.0);
  }
#endif
  gl_FragColor = vec4(giA.rgb, vViewPosition.z);
  return;
}
#endif
`;
const FRAGMENT_LIGHTS = `
vec4 giA = vec4(0.0, 0.0, 0.0, -1.0);
#if GI_PASS == 2 && GI_MODE != 0
// The plane is the surface's own, before normal maps (three's nonPerturbedNormal); the
// reflection is the pass's too.
vec4 giPassRefl;
giA = vec4(giUpsample(gl_FragCoord.xy, -vViewPosition, nonPerturbedNormal, giPassRefl), 5.0);
#else
${GI_TERM}
#endif
// Reflections from the node's radiance cube, into three.js's own indirect specular (its
// Fresnel and roughness terms), where the specular lobe is worth a march; a rougher lobe sees
// about the cosine-weighted mean of what arrives, the GI itself. (metalnessFactor: three's own
// local; its material struct has a metalness field only in releases after 0.170.)
#if GI_REFLECT && (GI_MODE == 2 || GI_MODE == 3)
if (uGiHasRefl && (metalnessFactor > 0.01 || material.roughness < 0.5)) {
#if GI_PASS == 2
  // Where none of the pass's four texels marched (a rod narrower than a texel, against a matte
  // wall), the GI: what a rough lobe would see (as below), not the black of no reflection.
  radiance += giPassRefl.a > 0.0 ? giPassRefl.rgb : giA.rgb;
#else
  radiance += giReflectFrom(giP, geometryViewDir, geometryNormal, material.roughness);
#endif
} else {
  radiance += giA.rgb;
}
#else
radiance += giA.rgb;
#endif
// The GI is Cycles' Diffuse Indirect (irradiance / pi; a Diffuse Color times it is the light a
// surface sends back). As three.js's image-based irradiance it meets three.js's diffuse layer:
// the base colour less metalness, less what the specular layer reflects (Cycles' Principled
// BSDF layers them so too), and its multiple-scattering specular term.
iblIrradiance += PI * giA.rgb;
`;
const FRAGMENT_OPAQUE = 'if (uGiView != 0) gl_FragColor.rgb = giDebugView(uGiView, giA, gl_FragColor.rgb);';

// The anchors the patch needs, in every three.js release the package supports.
export const ANCHORS = {
  vertex: ['#include <common>', '#include <project_vertex>'],
  fragment: ['#include <common>', '#include <normal_fragment_maps>', '#include <lights_fragment_end>',
             '#include <opaque_fragment>'],
};

function fnv1a(text) {
  let h = 0x811c9dc5;
  for (let i = 0; i < text.length; i++) {
    h ^= text.charCodeAt(i);
    h = Math.imul(h, 0x01000193) >>> 0;
  }
  return h.toString(16).padStart(8, '0');
}

// What changes the patched shader: its code. The program cache key is made of it.
export const PATCH_KEY = `gimap-${fnv1a([VERTEX_COMMON, VERTEX_PROJECT, FRAGMENT_COMMON,
                                         FRAGMENT_PASS, FRAGMENT_LIGHTS, FRAGMENT_OPAQUE].join('\n'))}`;

// A variant of the patch: the GI mode (MODES in gimap.js: 0 off, 1 copy, 2 warp, 3 single
// node), whether reflections are drawn, whether a node is fading in (the second sample a fade
// takes), the texture layers a slot holds (1 + the GI bases) and the pass (PASSES). Its
// defines and its part of the program key.
const variantValues = ({ mode, reflections, fades, layers, pass }) => ({
  GI_MODE: mode | 0, GI_REFLECT: reflections ? 1 : 0, GI_FADE: fades ? 1 : 0,
  GI_LAYERS: Math.max(1, layers | 0), GI_PASS: pass | 0 });
export const variantDefines = (variant) => Object.entries(variantValues(variant))
  .map(([name, value]) => `#define ${name} ${value}`).join('\n');
export const variantKey = (variant) => Object.values(variantValues(variant)).join('.');

// The passes a material's program is compiled for: the GI computed at each fragment (inline),
// the GI pass's twin (it writes the GI and the depth), the frame's material taking the GI from
// the GI pass (upsampled).
export const PASSES = { inline: 0, gi: 1, upsampled: 2 };

function insertAfter(source, anchor, code, stage) {
  const at = source.indexOf(anchor);
  if (at < 0) {
    throw new Error(`gimap: the ${stage} shader has no "${anchor}" (a three.js release the `
                    + 'package does not support, or a material that replaced it)');
  }
  return `${source.slice(0, at + anchor.length)}\n${code}${source.slice(at + anchor.length)}`;
}

// The GI into a compiling shader (three's onBeforeCompile argument), with `uniforms`, as
// `variant` ({mode, reflections, fades, layers}) says.
export function patchShader(shader, uniforms, variant) {
  Object.assign(shader.uniforms, uniforms);
  let v = shader.vertexShader;
  v = insertAfter(v, '#include <common>', VERTEX_COMMON, 'vertex');
  v = insertAfter(v, '#include <project_vertex>', VERTEX_PROJECT, 'vertex');
  let f = shader.fragmentShader;
  f = insertAfter(f, '#include <common>', `${variantDefines(variant)}\n${FRAGMENT_COMMON}`, 'fragment');
  // Before three's own end of lights (its image-based light is added there).
  const end = '#include <lights_fragment_end>';
  const at = f.indexOf(end);
  if (at < 0) throw new Error(`gimap: the fragment shader has no "${end}"`);
  f = `${f.slice(0, at)}${FRAGMENT_LIGHTS}${f.slice(at)}`;
  f = insertAfter(f, '#include <normal_fragment_maps>', FRAGMENT_PASS, 'fragment');
  f = insertAfter(f, '#include <opaque_fragment>', FRAGMENT_OPAQUE, 'fragment');
  shader.vertexShader = v;
  shader.fragmentShader = f;
}

// Whether a material takes the GI: three's physically based ones (standard and physical).
export const takesGi = (material) => Boolean(material && material.isMeshStandardMaterial);

// Whether a material's reflections are compiled in: the shader marches a reflected ray only
// where metalness > 0.01 or roughness < 0.5 (FRAGMENT_LIGHTS), and three's maps only lower
// them (it multiplies by a map's texels), so a matte material without a roughness map never
// reaches the march. A CPU rasteriser pays for the march wherever it is compiled in.
export const mayReflect = (material) => material.metalness > 0.01 || material.roughness < 0.5
  || Boolean(material.roughnessMap);

// Whether a material's GI may come from the GI pass: an opaque one. The pass draws opaque
// surfaces; a transparent or transmissive one is drawn over them and computes its GI inline.
export const takesPass = (material) => !material.transparent && !(material.transmission > 0);

// The variant a material compiles: the tree's, its reflections only where they may show, the
// upsample only where the GI pass draws the material's surface; `pass` forces a pass (a twin's).
const materialVariant = (material, variant, pass = null) => ({
  ...variant,
  reflections: Boolean(variant.reflections) && mayReflect(material),
  pass: pass ?? (variant.pass === PASSES.upsampled && !takesPass(material) ? PASSES.inline : variant.pass | 0),
});

// Whether a material's reflections were keyed for other values than it now has (an app made a
// matte material glossy, or the reverse): it then needs a new program (needsUpdate).
export const reflectionsStale = (material) => {
  const kept = material.userData.gimap;
  return Boolean(kept) && kept.reflects !== undefined && kept.reflects !== mayReflect(material);
};

// Patch one material (once); returns whether it takes the GI. Its own onBeforeCompile runs
// first, then the GI's; unpatchMaterial puts back what it had. `variant` ({mode, reflections,
// fades, layers, pass}) is read at each compile: after changing it, set the material's
// needsUpdate. `pass`: the pass it always compiles (the GI pass's twins), else the variant's.
export function patchMaterial(material, uniforms, variant, pass = null) {
  if (!takesGi(material)) return false;
  if (material.userData.gimap) return true;
  const previous = material.onBeforeCompile;
  const previousKey = material.customProgramCacheKey;
  // three's default key is the text of onBeforeCompile: the material's own, not ours.
  const ownKey = previousKey === THREE.Material.prototype.customProgramCacheKey
    ? () => previous.toString() : () => previousKey.call(material);
  material.userData.gimap = { previous, previousKey };
  material.onBeforeCompile = function onBeforeCompile(shader, renderer) {
    previous.call(this, shader, renderer);
    patchShader(shader, uniforms, materialVariant(material, variant, pass));
  };
  // three asks for the key at each program change; what it keyed is kept for reflectionsStale.
  material.customProgramCacheKey = () => {
    material.userData.gimap.reflects = mayReflect(material);
    return `${ownKey()}|${PATCH_KEY}|${variantKey(materialVariant(material, variant, pass))}`;
  };
  material.needsUpdate = true;
  return true;
}

export function unpatchMaterial(material) {
  const kept = material && material.userData.gimap;
  if (!kept) return;
  material.onBeforeCompile = kept.previous;
  material.customProgramCacheKey = kept.previousKey;
  delete material.userData.gimap;
  material.needsUpdate = true;
}

// What the GI pass takes from a material at every frame: what three reads as uniforms or
// render state (an app may change it without needsUpdate) and that moves or cuts out the
// surface the pass sees. What needs a new program comes with the material's version (passTwin).
const LIVE = ['side', 'opacity', 'alphaTest', 'colorWrite', 'depthTest', 'depthWrite', 'wireframe',
              'polygonOffset', 'polygonOffsetFactor', 'polygonOffsetUnits', 'clippingPlanes',
              'clipIntersection', 'map', 'alphaMap', 'normalMap', 'bumpMap', 'bumpScale',
              'displacementMap', 'displacementScale', 'displacementBias'];

// The GI pass's twin of a patched material: a copy compiled for the GI pass (its GI and depth),
// with the material's own onBeforeCompile (an app's vertex animation moves the twin alike).
export function passTwin(material, uniforms, variant) {
  const kept = material.userData.gimap;
  const twin = material.clone();
  twin.userData = {};
  twin.onBeforeCompile = kept.previous;
  twin.customProgramCacheKey = kept.previousKey;
  patchMaterial(twin, uniforms, variant, PASSES.gi);
  twin.userData.gimap.source = material;
  twin.userData.gimap.version = material.version;
  return twin;
}

// Brings a twin up to its material before a GI pass: all of it when the material's version
// moved (a change that needs a program: the twin then makes its own), else what LIVE lists.
// A transparent or transmissive material's twin is not drawn (takesPass).
export function syncTwin(twin) {
  const own = twin.userData;
  const source = own.gimap.source;
  if (source.version !== own.gimap.version) {
    twin.copy(source);
    twin.userData = own;
    own.gimap.version = source.version;
    twin.needsUpdate = true;
  } else {
    for (const k of LIVE) twin[k] = source[k];
    if (source.normalScale) twin.normalScale.copy(source.normalScale);
  }
  twin.visible = source.visible && takesPass(source);
  return twin;
}
