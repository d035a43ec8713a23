// Blender's view transform of the scene (AgX, Filmic, Standard, with its look and exposure), so
// the frame looks as Blender renders it: the bake passes a lattice of colours through the file's
// colour management into a 3D table (addon/core/view_lut.py), and this pass looks the frame up
// in it. three.js's own AgX is not Blender's (mid-greys 14% brighter on the classroom).
//
// The scene renders in linear light into a float target (4x multisampled: the canvas's own
// antialiasing is bypassed), then one full-screen pass writes display colours to the canvas. At
// rest the frames are averaged first (accumulate.js).
import * as THREE from 'three';

import { Accumulator } from './accumulate.js';
import { ScreenPass } from './screen_pass.js';

export async function loadViewTable(view) {
  const r = await fetch(view.url.replace(/^\//, ''));
  if (!r.ok) return null;
  const bitmap = await createImageBitmap(await r.blob(), { colorSpaceConversion: 'none',
                                                            premultiplyAlpha: 'none' });
  const n = view.size;
  if (bitmap.width !== n || bitmap.height !== n * n) {
    throw new Error(`view table is ${bitmap.width}x${bitmap.height}, not ${n}x${n * n}`);
  }
  const canvas = new OffscreenCanvas(n, n * n);
  const ctx = canvas.getContext('2d', { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  // Row b * n + g, column r: the order of a 3D texture's data (r fastest, then g, then b).
  const texture = new THREE.Data3DTexture(ctx.getImageData(0, 0, n, n * n).data, n, n, n);
  texture.format = THREE.RGBAFormat;
  texture.type = THREE.UnsignedByteType;
  texture.minFilter = texture.magFilter = THREE.LinearFilter;
  texture.wrapS = texture.wrapT = texture.wrapR = THREE.ClampToEdgeWrapping;
  texture.unpackAlignment = 1;
  texture.needsUpdate = true;
  return { texture, n, stops: view.stops };
}

// The pass: linear colour -> log2 coordinate in the table -> display colour (already sRGB-encoded,
// so no colour-space conversion after it).
export class ViewTransformPass {
  constructor(table, width, height, pixelFilter) {
    this.accumulator = new Accumulator(width, height, pixelFilter);
    this.target = new THREE.WebGLRenderTarget(width, height, { type: THREE.HalfFloatType,
                                                               samples: 4 });
    this.pass = new ScreenPass(
      { uFrame: { value: this.target.texture }, uTable: { value: table.texture },
        uN: { value: table.n }, uStops: { value: new THREE.Vector2(...table.stops) } },
      /* glsl */ `
        precision highp sampler3D;
        uniform sampler2D uFrame;
        uniform sampler3D uTable;
        uniform float uN;
        uniform vec2 uStops;
        varying vec2 vUv;
        void main() {
          vec3 c = max(texture2D(uFrame, vUv).rgb, vec3(0.0));
          // Point 0 is black, point i > 0 is 2^(lo + (hi - lo) i / (n - 1)); below point 1 the
          // log coordinate is clamped to 0 (darker than 2^-12.5: black on any display).
          vec3 t = clamp((log2(max(c, vec3(1e-30))) - uStops.x) / (uStops.y - uStops.x), 0.0, 1.0);
          // Texel centres: point i sits at (i + 0.5) / n.
          gl_FragColor = vec4(texture(uTable, (t * (uN - 1.0) + 0.5) / uN).rgb, 1.0);
        }`);
  }

  setSize(width, height) {
    this.target.setSize(width, height);
    this.accumulator.setSize(width, height);
  }

  // One frame. With `rest` ({signature, lights, sample}) the frames are averaged while the
  // signature (what the frame shows) stays the same; `lights` are the scene's by name (suns are
  // drawn over their discs); `sample(k)`, if given, is told the index of the sample about to be
  // rendered (0: the moving frame itself) and -1 once it is rendered. Without it every frame is
  // shown as rendered.
  render(renderer, scene, camera, rest = null) {
    const acc = rest ? this.accumulator : null;
    if (acc) acc.watch(rest.signature);
    if (!acc || !acc.converged) {
      const restore = acc ? acc.jitter(camera, rest.lights, renderer) : () => {};
      if (acc && rest.sample) rest.sample(acc.samples);
      renderer.setRenderTarget(this.target);
      renderer.render(scene, camera);
      renderer.setRenderTarget(null);
      restore();
      if (acc && rest.sample) rest.sample(-1);
      if (acc) acc.add(renderer, this.target.texture);
    }
    this.pass.uniforms.uFrame.value = acc ? acc.mean : this.target.texture;
    this.pass.render(renderer);
  }

  // The mean at rest (linear, RGBA float32, bottom row first) and how many frames are in it.
  readMean(renderer) {
    const { width, height } = this.accumulator.means[0];
    const pixels = new Float32Array(width * height * 4);
    renderer.readRenderTargetPixels(this.accumulator.means[0], 0, 0, width, height, pixels);
    return { width, height, pixels, samples: this.accumulator.samples };
  }
}
