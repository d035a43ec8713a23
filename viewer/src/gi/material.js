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
import * as THREE from 'three';

import { functions } from '../shaders/gi_warp.glsl.js';

const VERTEX_COMMON = 'out vec3 vGiWorld;';
const VERTEX_PROJECT = 'vGiWorld = (modelMatrix * vec4(transformed, 1.0)).xyz;';
const FRAGMENT_COMMON = `in vec3 vGiWorld;
uniform int uGiView, uGiReflSlot;
uniform vec3 uGiCamera;
uniform mat4 uGiToBlender;
uniform sampler2D uGiRefl, uGiSky;
uniform float uGiReach, uGiSkyN;
uniform bool uGiHasRefl, uGiHasSky;
${functions}`;
// GI at P in the variant's mode (GI_MODE: MODES in gimap.js; the blend's wrap term wants the
// surface's normal in Blender space: three's normal (view space, after normal maps), back to
// world, then the manifest's matrix).
const FRAGMENT_LIGHTS = `
vec4 giA = vec4(0.0, 0.0, 0.0, -1.0);
#if GI_MODE != 0
vec3 giP = (uGiToBlender * vec4(vGiWorld, 1.0)).xyz; // three.js -> Blender world
#endif
#if GI_MODE == 2
vec3 giNormal = normalize(mat3(uGiToBlender) * inverseTransformDirection(normal, viewMatrix));
if (uGiBlendOn || uGiRefCount > 0) giA = giAt(giP, giNormal);
#elif GI_MODE == 3
if (uGiRefCount > 0) giA = giWarp(giP, uGiRefCount, true, uGiRefSlots);
#elif GI_MODE == 1
if (uGiRefCount > 0) giA = vec4(giCopy(uGiRefSlots.x, (uGiToBlender * vec4(uGiCamera, 1.0)).xyz, giP), 0.0);
#endif
// Reflections from the node's radiance cube, into three.js's own indirect specular (its
// Fresnel and roughness terms), where the specular lobe is worth a march; a rougher lobe sees
// about the cosine-weighted mean of what arrives, the GI itself. (metalnessFactor: three's own
// local; its material struct has a metalness field only in releases after 0.170.)
#if GI_REFLECT && (GI_MODE == 2 || GI_MODE == 3)
if (uGiHasRefl && (metalnessFactor > 0.01 || material.roughness < 0.5)) {
  vec3 giR = normalize(mat3(uGiToBlender) * inverseTransformDirection(reflect(-geometryViewDir, geometryNormal), viewMatrix));
  radiance += giReflect(uGiReflSlot, uGiRefl, giP, giR, uGiReach,
                        material.roughness, uGiHasSky, uGiSky, uGiSkyN);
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
  fragment: ['#include <common>', '#include <lights_fragment_end>', '#include <opaque_fragment>'],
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
                                         FRAGMENT_LIGHTS, FRAGMENT_OPAQUE].join('\n'))}`;

// A variant of the patch: the GI mode (MODES in gimap.js: 0 off, 1 copy, 2 warp, 3 single
// node), whether reflections are drawn, whether a node is fading in (the second sample a fade
// takes) and the texture layers a slot holds (1 + the GI bases). Its defines and its part of
// the program key.
const variantValues = ({ mode, reflections, fades, layers }) => ({
  GI_MODE: mode | 0, GI_REFLECT: reflections ? 1 : 0, GI_FADE: fades ? 1 : 0,
  GI_LAYERS: Math.max(1, layers | 0) });
export const variantDefines = (variant) => Object.entries(variantValues(variant))
  .map(([name, value]) => `#define ${name} ${value}`).join('\n');
export const variantKey = (variant) => Object.values(variantValues(variant)).join('.');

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

// The variant a material compiles: the tree's, its reflections only where they may show.
const materialVariant = (material, variant) => (
  { ...variant, reflections: Boolean(variant.reflections) && mayReflect(material) });

// Whether a material's reflections were keyed for other values than it now has (an app made a
// matte material glossy, or the reverse): it then needs a new program (needsUpdate).
export const reflectionsStale = (material) => {
  const kept = material.userData.gimap;
  return Boolean(kept) && kept.reflects !== undefined && kept.reflects !== mayReflect(material);
};

// Patch one material (once); returns whether it takes the GI. Its own onBeforeCompile runs
// first, then the GI's; unpatchMaterial puts back what it had. `variant` ({mode, reflections,
// fades, layers}) is read at each compile: after changing it, set the material's needsUpdate.
export function patchMaterial(material, uniforms, variant) {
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
    patchShader(shader, uniforms, materialVariant(material, variant));
  };
  // three asks for the key at each program change; what it keyed is kept for reflectionsStale.
  material.customProgramCacheKey = () => {
    material.userData.gimap.reflects = mayReflect(material);
    return `${ownKey()}|${PATCH_KEY}|${variantKey(materialVariant(material, variant))}`;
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
