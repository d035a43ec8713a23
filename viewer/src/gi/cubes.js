// GPU-side reference cubes and the uniforms of a reference set (see shaders/gi_warp.glsl.js).
import * as THREE from 'three';

// A node's maps as a float texture N wide and 6N high: rgb = GI, a = planar depth.
export function cubeTexture(n, data) {
  const tex = new THREE.DataTexture(data, n, 6 * n, THREE.RGBAFormat, THREE.FloatType);
  tex.minFilter = tex.magFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.flipY = false;
  tex.needsUpdate = true;
  return tex;
}

const EMPTY = cubeTexture(1, new Float32Array(4 * 6));

export function setUniforms(suffix) {
  const u = {};
  for (const i of ['0', '1', '2', 'F']) {
    u[`uGi${i === 'F' ? 'Fallback' : 'Ref' + i}${suffix}`] = { value: EMPTY };
    u[`uGiCentre${i}${suffix}`] = { value: new THREE.Vector3() };
    u[`uGiN${i}${suffix}`] = { value: 1 };
  }
  u[`uGiCount${suffix}`] = { value: 0 };
  u[`uGiHasFallback${suffix}`] = { value: false };
  return u;
}

// refs: up to 3 {texture, centre: [x, y, z] (Blender), n}, best first; fallback likewise or null.
export function assignSet(uniforms, suffix, refs, fallback) {
  refs.slice(0, 3).forEach((r, i) => {
    uniforms[`uGiRef${i}${suffix}`].value = r.texture;
    uniforms[`uGiCentre${i}${suffix}`].value.fromArray(r.centre);
    uniforms[`uGiN${i}${suffix}`].value = r.n;
  });
  uniforms[`uGiCount${suffix}`].value = Math.min(refs.length, 3);
  uniforms[`uGiHasFallback${suffix}`].value = Boolean(fallback);
  if (fallback) {
    uniforms[`uGiFallback${suffix}`].value = fallback.texture;
    uniforms[`uGiCentreF${suffix}`].value.fromArray(fallback.centre);
    uniforms[`uGiNF${suffix}`].value = fallback.n;
  }
}

// Reflections: the radiance cube of one node (its glossy part) with that node's maps (for the
// depth that corrects parallax), and the world cube for rays that leave the scene.
export function reflectionUniforms() {
  return { uGiRefl: { value: EMPTY }, uGiReflCube: { value: EMPTY },
           uGiReflCentre: { value: new THREE.Vector3() }, uGiReflN: { value: 1 },
           uGiHasRefl: { value: false }, uGiReach: { value: 1 },
           uGiSky: { value: EMPTY }, uGiSkyN: { value: 1 }, uGiHasSky: { value: false } };
}

// ref: {texture, radiance (texture), centre, n} or null (no reflections this frame).
export function assignReflection(uniforms, ref) {
  uniforms.uGiHasRefl.value = Boolean(ref && ref.radiance);
  if (!uniforms.uGiHasRefl.value) return;
  uniforms.uGiRefl.value = ref.radiance;
  uniforms.uGiReflCube.value = ref.texture;
  uniforms.uGiReflCentre.value.fromArray(ref.centre);
  uniforms.uGiReflN.value = ref.n;
}
