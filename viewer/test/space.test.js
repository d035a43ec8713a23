// The viewer's one Blender <-> three.js conversion against the store's matrix (shared vector).
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { test } from 'node:test';

import { Space } from '../src/core/space.js';

const vectors = JSON.parse(readFileSync(new URL('../../tests/vectors/space.json', import.meta.url)));

test('points map both ways as the store\'s matrix says', () => {
  const space = new Space(vectors.three_matrix);
  for (const { blender, three } of vectors.points) {
    assert.deepEqual(space.toThree(blender).map((v) => v + 0), three);
    assert.deepEqual(space.toBlender(three).map((v) => v + 0), blender);
  }
});

test('a translated matrix inverts too', () => {
  const m = vectors.three_matrix.map((r, i) => r.map((v, j) => (j === 3 && i < 3 ? [5, -2, 1][i] : v)));
  const space = new Space(m);
  const p = [1.5, -2, 7];
  assert.deepEqual(space.toBlender(space.toThree(p)).map((v) => Math.round(v * 1e9) / 1e9), p);
  assert.deepEqual(space.directionToBlender(space.toThree(p).map((v, i) => v - space.toThree([0, 0, 0])[i]))
    .map((v) => Math.round(v * 1e9) / 1e9), p);
  const inv = space.inverseElements();
  const q = space.toThree(p);
  const back = [0, 1, 2].map((i) => inv[4 * i] * q[0] + inv[4 * i + 1] * q[1] + inv[4 * i + 2] * q[2] + inv[4 * i + 3]);
  assert.deepEqual(back.map((v) => Math.round(v * 1e9) / 1e9), p);
});
