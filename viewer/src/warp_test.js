// Test page: runs the viewer's warp shader (gi_warp.glsl.js) as a full-screen pass over given
// world positions and returns the float result, to compare with the numpy reference warp.
import * as THREE from 'three';

import { assignSet, cubeTexture, setUniforms } from './gi/cubes.js';
import { functions, setCall, setUniforms as setDecl } from './shaders/gi_warp.glsl.js';

const renderer = new THREE.WebGLRenderer({ antialias: false });

// spec: {width, height, positions: flat xyzw (w = 1 where a surface is seen), fill,
//        refs: [{centre, n, data: flat rgba}], fallback: same or null}
window.runWarp = (spec) => {
  const { width, height } = spec;
  const positions = new THREE.DataTexture(new Float32Array(spec.positions), width, height,
                                          THREE.RGBAFormat, THREE.FloatType);
  positions.minFilter = positions.magFilter = THREE.NearestFilter;
  positions.needsUpdate = true;
  const uniforms = { uPositions: { value: positions }, ...setUniforms('A') };
  const load = (r) => ({ centre: r.centre, n: r.n,
                         texture: cubeTexture(r.n, new Float32Array(r.data)) });
  assignSet(uniforms, 'A', spec.refs.map(load), spec.fallback ? load(spec.fallback) : null);
  const material = new THREE.RawShaderMaterial({
    glslVersion: THREE.GLSL3,
    uniforms,
    vertexShader: /* glsl */ `
      in vec3 position;
      void main() { gl_Position = vec4(position.xy, 0.0, 1.0); }`,
    fragmentShader: /* glsl */ `
      precision highp float;
      precision highp int;
      precision highp sampler2D;
      uniform sampler2D uPositions;
      ${setDecl('A')}
      ${functions}
      out vec4 outColor;
      void main() {
        vec4 p = texelFetch(uPositions, ivec2(gl_FragCoord.xy), 0);
        outColor = p.w > 0.5 ? ${setCall('A', 'p.xyz', spec.fill ? 'true' : 'false')}
                             : vec4(0.0, 0.0, 0.0, -2.0);
      }`,
  });
  const target = new THREE.WebGLRenderTarget(width, height, { type: THREE.FloatType,
    minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, depthBuffer: false });
  const scene = new THREE.Scene();
  const quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), material);
  scene.add(quad);
  renderer.setRenderTarget(target);
  renderer.render(scene, new THREE.Camera());
  const out = new Float32Array(width * height * 4);
  renderer.readRenderTargetPixels(target, 0, 0, width, height, out);
  renderer.setRenderTarget(null);
  return Array.from(out);
};
window.warpReady = true;
