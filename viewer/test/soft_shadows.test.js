// The soft-shadow patch applies to the three.js this viewer is built with, and the penumbra
// scale is a sun's angle in shadow-map units.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import * as THREE from 'three';

import { penumbraScale } from '../src/lights.js';
import { softShadowChunk } from '../src/shaders/soft_shadows.glsl.js';

test("the patch replaces three.js's basic getShadow only", () => {
  const chunk = softShadowChunk();
  const count = (s, w) => s.split(w).length - 1;
  const before = THREE.ShaderChunk.shadowmap_pars_fragment;
  assert.equal(count(chunk, 'float getShadow('), count(before, 'float getShadow('));
  assert.ok(chunk.includes('giVogel') && chunk.includes('blockers'));
  assert.ok(chunk.includes('sampler2DShadow')); // the PCF one is still there
  assert.ok(!chunk.includes('float depth = texture2D( shadowMap, shadowCoord.xy ).r;'));
});

test('a changed three.js chunk is an error, not a silent hard shadow', () => {
  assert.throws(() => softShadowChunk('uniform float nothing;'), /soft shadow patch/);
});

test('the penumbra per unit of depth is far-near times tan(angle/2) over the width', () => {
  const camera = { near: 0, far: 60, left: -15, right: 15 };
  assert.ok(Math.abs(penumbraScale(0.1, camera) - (60 * Math.tan(0.05)) / 30) < 1e-12);
  assert.equal(penumbraScale(0, camera), 0);
});
