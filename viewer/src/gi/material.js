// Material patching: three.js's MeshStandardMaterial and MeshPhysicalMaterial get the GI at
// their shader chunks' anchors (#include lines, never a pattern over a chunk's body), so an
// app's materials, its own onBeforeCompile and three.js's updates keep working. The program
// cache key is a hash of what the patch adds (not a version bumped by hand), joined to the key
// the material had.
import * as THREE from 'three';

import { functions } from '../shaders/gi_warp.glsl.js';

const VERTEX_COMMON = 'out vec3 vGiWorld;';
const VERTEX_PROJECT = 'vGiWorld = (modelMatrix * vec4(transformed, 1.0)).xyz;';
const FRAGMENT_COMMON = `in vec3 vGiWorld;
uniform int uGiMode, uGiView, uGiReflSlot;
uniform vec3 uGiCamera;
uniform mat4 uGiToBlender;
uniform sampler2D uGiRefl, uGiSky;
uniform float uGiReach, uGiSkyN;
uniform bool uGiHasRefl, uGiHasSky;
${functions}`;
// GI at P with the blend's wrap term, which wants the surface's normal in Blender space:
// three's normal (view space, after normal maps), back to world, then the manifest's matrix.
const FRAGMENT_LIGHTS = `
vec3 giP = (uGiToBlender * vec4(vGiWorld, 1.0)).xyz; // three.js -> Blender world
vec3 giNormal = normalize(mat3(uGiToBlender) * inverseTransformDirection(normal, viewMatrix));
vec4 giA = vec4(0.0, 0.0, 0.0, -1.0);
if (uGiMode == 2 && (uGiBlendOn || uGiRefCount > 0)) {
  giA = giAt(giP, giNormal, true);
} else if (uGiMode == 3 && uGiRefCount > 0) {
  giA = giWarp(giP, uGiRefCount, true, uGiRefSlots);
} else if (uGiMode == 1 && uGiRefCount > 0) {
  giA = vec4(giCopy(uGiRefSlots.x, (uGiToBlender * vec4(uGiCamera, 1.0)).xyz, giP), 0.0);
}
// Reflections from the node's radiance cube, into three.js's own indirect specular (its
// Fresnel and roughness terms), where the specular lobe is worth a march; a rougher lobe sees
// about the cosine-weighted mean of what arrives, the GI itself. (metalnessFactor: three's own
// local; its material struct has a metalness field only in releases after 0.170.)
if (uGiHasRefl && (uGiMode == 2 || uGiMode == 3) && (metalnessFactor > 0.01 || material.roughness < 0.5)) {
  vec3 giR = normalize(mat3(uGiToBlender) * inverseTransformDirection(reflect(-geometryViewDir, geometryNormal), viewMatrix));
  radiance += giReflect(uGiReflSlot, uGiRefl, giP, giR, uGiReach,
                        material.roughness, uGiHasSky, uGiSky, uGiSkyN);
} else {
  radiance += giA.rgb;
}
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

function insertAfter(source, anchor, code, stage) {
  const at = source.indexOf(anchor);
  if (at < 0) {
    throw new Error(`gimap: the ${stage} shader has no "${anchor}" (a three.js release the `
                    + 'package does not support, or a material that replaced it)');
  }
  return `${source.slice(0, at + anchor.length)}\n${code}${source.slice(at + anchor.length)}`;
}

// The GI into a compiling shader (three's onBeforeCompile argument), with `uniforms`.
export function patchShader(shader, uniforms) {
  Object.assign(shader.uniforms, uniforms);
  let v = shader.vertexShader;
  v = insertAfter(v, '#include <common>', VERTEX_COMMON, 'vertex');
  v = insertAfter(v, '#include <project_vertex>', VERTEX_PROJECT, 'vertex');
  let f = shader.fragmentShader;
  f = insertAfter(f, '#include <common>', FRAGMENT_COMMON, 'fragment');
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

// Patch one material (once); returns whether it takes the GI. Its own onBeforeCompile runs
// first, then the GI's; unpatchMaterial puts back what it had.
export function patchMaterial(material, uniforms) {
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
    patchShader(shader, uniforms);
  };
  material.customProgramCacheKey = () => `${ownKey()}|${PATCH_KEY}`;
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
