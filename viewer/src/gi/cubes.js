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
