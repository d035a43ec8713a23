// The resident set's candidate texels and its slot bound (the shader keys a candidate by its
// index in a byte, gi_warp.glsl.js giBlendNearest).
import assert from 'node:assert/strict';
import { test } from 'node:test';

import { MAX_SLOTS, ResidentNodes } from '../src/gi/nodes.js';

test('a candidate texel holds its capture point and slot + fade / 2, the fade only while it enters', () => {
  const nodes = new ResidentNodes(2, 4);
  nodes.setEntry(2, [1, 2, 3]);
  nodes.setEntry(0, [4, 5, 6], 0, -1);  // entering: its distance is divided by its fade
  nodes.setEntry(1, [7, 8, 9], 0.25, 3); // replacing slot 3's maps: mixed per texel instead
  nodes.setCandidates([2, 0, 1]);
  assert.equal(nodes.uniforms.uGiNearCount.value, 3);
  assert.deepEqual([...nodes.near.subarray(0, 12)], [1, 2, 3, 2.5, 4, 5, 6, 0, 7, 8, 9, 1.5]);
  nodes.setFade(0, 0.5);
  assert.equal(nodes.near[7], 0.25);
});

test('more slots than a byte keys are refused', () => {
  assert.ok(new ResidentNodes(2, MAX_SLOTS));
  assert.throws(() => new ResidentNodes(2, MAX_SLOTS + 1), /at most 254/);
});

