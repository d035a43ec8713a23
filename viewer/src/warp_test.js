// Test page: runs the viewer's warp shader (gi_warp.glsl.js) as a full-screen pass over given
// world positions and returns the float result, to compare with the numpy reference warp.
import * as THREE from 'three';

import { decodePng } from './gi/client.js';
import { assignSet, cubeTexture, setUniforms } from './gi/cubes.js';
import { fadingCall, functions, setCall, setUniforms as setDecl } from './shaders/gi_warp.glsl.js';

const renderer = new THREE.WebGLRenderer({ antialias: false });

// A reference as the farm sends it: {centre, png: base64 of the rgbe8 PNG}, decoded by the
// viewer's own decoder (+inf background included).
async function load(r) {
  const bytes = Uint8Array.from(atob(r.png), (c) => c.charCodeAt(0));
  const { n, data } = await decodePng(new Blob([bytes], { type: 'image/png' }));
  return { centre: r.centre, n, texture: cubeTexture(n, data) };
}

// spec: {width, height, positions: flat xyzw (w = 1 where a surface is seen), fill,
//        refs: [reference], fallback: reference or null,
//        blend: optional {refs, fallback, fade}: a second set faded out as in the viewer,
//        view: optional debug view (VIEWS) drawn over a grey 0.5 "final" colour}
window.runWarp = async (spec) => {
  const { width, height } = spec;
  const positions = new THREE.DataTexture(new Float32Array(spec.positions), width, height,
                                          THREE.RGBAFormat, THREE.FloatType);
  positions.minFilter = positions.magFilter = THREE.NearestFilter;
  positions.needsUpdate = true;
  const uniforms = { uPositions: { value: positions }, uFade: { value: spec.blend ? spec.blend.fade : 1 },
                     uView: { value: spec.view || 0 },
                     ...setUniforms('A'), ...setUniforms('B') };
  const set = async (s, refs, fallback) => assignSet(uniforms, s, await Promise.all(refs.map(load)),
                                                     fallback ? await load(fallback) : null);
  await set('A', spec.refs, spec.fallback);
  await set('B', spec.blend ? spec.blend.refs : [], spec.blend ? spec.blend.fallback : null);
  const fill = spec.fill ? 'true' : 'false';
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
      uniform float uFade;
      uniform int uView;
      ${setDecl('A')}${setDecl('B')}
      ${functions}
      out vec4 outColor;
      void main() {
        vec4 p = texelFetch(uPositions, ivec2(gl_FragCoord.xy), 0);
        if (p.w < 0.5) { outColor = vec4(0.0, 0.0, 0.0, -2.0); return; }
        outColor = ${setCall('A', 'p.xyz', fill)};
        if (uGiCountB > 0) outColor = giBlend(${fadingCall('B', 'p.xyz')}, outColor, uFade);
        if (uView != 0) outColor = vec4(giDebugView(uView, outColor, vec3(0.5)), outColor.a);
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
