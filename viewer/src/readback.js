// The frame in linear light, as the benchmarks read it: rendered into a float target (three.js
// tone-maps and encodes only the canvas), RGBA float32, bottom row first, as base64.
import * as THREE from 'three';

export function linearFrame(renderer, scene, camera) {
  const { width, height } = renderer.domElement;
  const target = new THREE.WebGLRenderTarget(width, height, { type: THREE.FloatType });
  renderer.setRenderTarget(target);
  renderer.render(scene, camera);
  const pixels = new Float32Array(width * height * 4);
  renderer.readRenderTargetPixels(target, 0, 0, width, height, pixels);
  renderer.setRenderTarget(null);
  target.dispose();
  return { width, height, data: base64Of(pixels) };
}

// A typed array's bytes as base64 (in chunks: one call per byte would overflow the stack).
export function base64Of(array) {
  const bytes = new Uint8Array(array.buffer, array.byteOffset, array.byteLength);
  let text = '';
  for (let i = 0; i < bytes.length; i += 0x8000) {
    text += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  }
  return btoa(text);
}
