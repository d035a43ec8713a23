// Test page: runs the viewer's warp shader (gi_warp.glsl.js) as a full-screen pass over given
// world positions and normals and returns the float result, to compare with the numpy
// reference (addon/core/blend.py and warp.py).
import * as THREE from 'three';

import { decodePng } from './gi/decode.js';
import { ResidentNodes } from './gi/nodes.js';
import { functions } from './shaders/gi_warp.glsl.js';

const renderer = new THREE.WebGLRenderer({ antialias: false });

const floatTexture = (data, width, height) => {
  const tex = new THREE.DataTexture(new Float32Array(data), width, height, THREE.RGBAFormat,
                                    THREE.FloatType);
  tex.minFilter = tex.magFilter = THREE.NearestFilter;
  tex.needsUpdate = true;
  return tex;
};

// spec: {width, height, positions: flat xyzw (w = 1 where a surface is seen), normals: flat
//        xyzw or null, fill (the single-node warp's hole fill and parent, without a lattice),
//        nodes: [{centre, png: base64 of the rgbe8 PNG as the farm sends it, fade, previous}]
//          (slot i is nodes[i], decoded by the viewer's own decoder, +inf background included),
//        refs: [slot] best first, parent: slot or -1 (the fallback),
//        near: null (the single-node warp, giWarp) or the blend's candidate slots, in the
//          order numpy takes them (the blended warp, giAt),
//        view: optional debug view (VIEWS) drawn over a grey 0.5 "final" colour}
window.runWarp = async (spec) => {
  const { width, height } = spec;
  const decoded = await Promise.all(spec.nodes.map(async (node) => {
    const bytes = Uint8Array.from(atob(node.png), (c) => c.charCodeAt(0));
    return decodePng(new Blob([bytes], { type: 'image/png' }));
  }));
  const resident = new ResidentNodes(decoded.length ? decoded[0].n : 1, Math.max(1, decoded.length));
  decoded.forEach((d, slot) => {
    resident.upload(slot, d.data);
    const node = spec.nodes[slot];
    resident.setEntry(slot, node.centre, node.fade ?? 1, node.previous ?? -1);
  });
  resident.setReferences(spec.refs, spec.parent ?? -1);
  if (spec.near) resident.setCandidates(spec.near);
  const uniforms = { uPositions: { value: floatTexture(spec.positions, width, height) },
                     uNormals: { value: floatTexture(spec.normals || new Array(width * height * 4).fill(0), width, height) },
                     uView: { value: spec.view || 0 }, ...resident.uniforms };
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
      precision highp sampler2DArray;
      precision highp sampler3D;
      uniform sampler2D uPositions, uNormals;
      uniform int uView;
      ${functions}
      out vec4 outColor;
      void main() {
        vec4 p = texelFetch(uPositions, ivec2(gl_FragCoord.xy), 0);
        if (p.w < 0.5) { outColor = vec4(0.0, 0.0, 0.0, -2.0); return; }
        outColor = ${spec.near ? 'giAt(p.xyz, texelFetch(uNormals, ivec2(gl_FragCoord.xy), 0).xyz)'
                                  : `giWarp(p.xyz, uGiRefCount, ${fill}, uGiRefSlots)`};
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
  resident.dispose();
  target.dispose();
  material.dispose();
  return Array.from(out);
};
window.warpReady = true;
