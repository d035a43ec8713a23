// Refinement at rest: while nothing changes (camera, lights, GI maps, views), each frame is one
// more sample of what Cycles integrates over a pixel, and the canvas shows their running mean.
// - The pixel: a sub-pixel offset drawn from Cycles' pixel filter (the file's type and width,
//   Blackman-Harris 1.5 px by default), as Cycles draws its camera rays, so edges converge to
//   Cycles' antialiasing.
// - A sun: a direction drawn over its disc (the light's angle) with a hard shadow, so its soft
//   shadow converges to the exact penumbra; a moving frame has the soft-shadow estimate of
//   shaders/soft_shadows.glsl.js (its blocker search sees a chair's legs as speckles on the floor).
// The first frame at rest is the moving frame itself (one sample in SAMPLES of the estimate);
// after SAMPLES frames the mean is kept and nothing is rendered until something changes.
import * as THREE from 'three';

import { halton } from './core/halton.js';
import { aim } from './lights.js';
import { ScreenPass } from './screen_pass.js';

export const SAMPLES = 64;

// Cycles' pixel filters over [-width / 2, width / 2] (intern/cycles/scene/film.cpp).
const FILTERS = {
  BOX: () => 1,
  GAUSSIAN: (v, w) => Math.exp(-2 * (v * 6 / w) ** 2),
  BLACKMAN_HARRIS: (v, w) => {
    const x = 2 * Math.PI * (v / w + 0.5);
    return 0.35875 - 0.48829 * Math.cos(x) + 0.14128 * Math.cos(2 * x) - 0.01168 * Math.cos(3 * x);
  },
};

// An offset in pixels with the filter's density, from u in [0, 1) (inverse of its tabulated
// cumulative distribution; x and y are drawn apart, as Cycles does).
export function filterSampler({ type = 'BLACKMAN_HARRIS', width = 1.5 } = {}) {
  const f = FILTERS[type] || FILTERS.BLACKMAN_HARRIS;
  const n = 256;
  const cdf = new Float64Array(n + 1);
  for (let i = 0; i < n; i++) cdf[i + 1] = cdf[i] + f(((i + 0.5) / n - 0.5) * width, width);
  return (u) => {
    const target = u * cdf[n];
    let i = 0;
    while (i < n - 1 && cdf[i + 1] < target) i++;
    const t = (target - cdf[i]) / Math.max(cdf[i + 1] - cdf[i], 1e-12);
    return ((i + t) / n - 0.5) * width;
  };
}


export class Accumulator {
  constructor(width, height, pixelFilter) {
    const make = () => new THREE.WebGLRenderTarget(width, height, { type: THREE.FloatType,
                                                                     depthBuffer: false });
    this.means = [make(), make()];
    this.samples = 0; // in the mean now
    this.signature = '';
    this.offset = filterSampler(pixelFilter || undefined);
    this.pass = new ScreenPass({ uMean: { value: null }, uFrame: { value: null }, uWeight: { value: 1 } },
      /* glsl */ `
      uniform sampler2D uMean;
      uniform sampler2D uFrame;
      uniform float uWeight;
      varying vec2 vUv;
      void main() { gl_FragColor = mix(texture2D(uMean, vUv), texture2D(uFrame, vUv), uWeight); }`);
  }

  setSize(width, height) {
    this.means.forEach((t) => t.setSize(width, height));
    this.samples = 0;
  }

  get mean() { return this.means[0].texture; }

  get converged() { return this.samples >= SAMPLES; }

  // Start again when the signature of what the frame shows differs from the last frame's.
  watch(signature) {
    if (signature !== this.signature) {
      this.signature = signature;
      this.samples = 0;
    }
  }

  // Before sample k (>= 1) is rendered: the camera's sub-pixel offset and each sun's direction
  // on its disc. `restore` undoes both once the frame is rendered.
  jitter(camera, lights, renderer) {
    const k = this.samples;
    if (k === 0) return () => {};
    const size = renderer.getDrawingBufferSize(new THREE.Vector2());
    const dx = this.offset(halton(k, 2));
    const dy = this.offset(halton(k, 3));
    camera.setViewOffset(size.x, size.y, dx, dy, size.x, size.y);
    const kept = [];
    for (const light of Object.values(lights)) {
      const { blender } = light.userData;
      if (!light.isDirectionalLight || !light.visible || !(blender.angle > 0)) continue;
      const sun = new THREE.Vector3().subVectors(light.target.position, light.position).normalize();
      kept.push([light, sun, light.shadow.radius]);
      // Uniform over the disc of half-angle angle / 2 around the sun's direction.
      const dir = sun.clone();
      const a = new THREE.Vector3(1, 0, 0);
      if (Math.abs(dir.x) > 0.9) a.set(0, 1, 0);
      const t1 = a.cross(dir).normalize();
      const t2 = new THREE.Vector3().crossVectors(dir, t1);
      const r = Math.sqrt(halton(k, 5)) * Math.tan(blender.angle / 2);
      const phi = 2 * Math.PI * halton(k, 7);
      aim(light, dir.addScaledVector(t1, r * Math.cos(phi)).addScaledVector(t2, r * Math.sin(phi))
        .normalize());
      light.shadow.radius = 0; // a hard shadow: the disc is integrated over the samples
    }
    if (kept.length) renderer.shadowMap.needsUpdate = true;
    return () => {
      camera.clearViewOffset();
      for (const [light, sun, radius] of kept) {
        aim(light, sun);
        light.shadow.radius = radius;
      }
      // The next frame's suns (or the moving frame's) need their own shadow maps.
      if (kept.length) renderer.shadowMap.needsUpdate = true;
    };
  }

  // Fold the frame just rendered (a texture) into the mean.
  add(renderer, frame) {
    const [mean, next] = this.means;
    this.pass.uniforms.uMean.value = mean.texture;
    this.pass.uniforms.uFrame.value = frame;
    this.pass.uniforms.uWeight.value = 1 / (this.samples + 1);
    this.pass.render(renderer, next);
    this.means = [next, mean];
    this.samples++;
  }

  dispose() { this.means.forEach((t) => t.dispose()); }
}
