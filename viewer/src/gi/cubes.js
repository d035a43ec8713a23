// Plain cube textures (the world's sky, a node's radiance for reflections) and the reflection
// uniforms; the nodes' own maps live in the resident set's texture array (nodes.js).
import * as THREE from 'three';

// A cube as a texture N wide and 6N high (a node's maps: rgb = GI, a = planar depth; its
// radiance; the sky): half floats from a Uint16Array, else float.
export function cubeTexture(n, data) {
  const type = data instanceof Uint16Array ? THREE.HalfFloatType : THREE.FloatType;
  const tex = new THREE.DataTexture(data, n, 6 * n, THREE.RGBAFormat, type);
  tex.minFilter = tex.magFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.flipY = false;
  tex.needsUpdate = true;
  return tex;
}

const EMPTY = cubeTexture(1, new Float32Array(4 * 6));

// Frees the placeholder's GPU copy (three uploads it again if a material samples it later).
export function disposeShared() { EMPTY.dispose(); }

// Reflections: the radiance cube of one node (its glossy part) with that node's maps (for the
// depth that corrects parallax), and the world cube for rays that leave the scene.
export function reflectionUniforms() {
  return { uGiRefl: { value: EMPTY }, uGiReflSlot: { value: 0 },
           uGiHasRefl: { value: false }, uGiReach: { value: 1 },
           uGiSky: { value: EMPTY }, uGiSkyN: { value: 1 }, uGiHasSky: { value: false },
           uGiLobe: { value: new THREE.Vector3() } };
}

// ref: a resident buffer {slot, radiance (texture)} or null (no reflections this frame).
export function assignReflection(uniforms, ref) {
  uniforms.uGiHasRefl.value = Boolean(ref && ref.radiance);
  if (!uniforms.uGiHasRefl.value) return;
  uniforms.uGiRefl.value = ref.radiance;
  uniforms.uGiReflSlot.value = ref.slot;
}
