// A GI basis's factor from its light's intensity, against the hand-worked vectors the Python
// side reads too (tests/vectors/basis_scale.json).
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { test } from 'node:test';

import { basisScale } from '../src/core/bases.js';

const vectors = JSON.parse(readFileSync(new URL('../../tests/vectors/basis_scale.json', import.meta.url)));

test('a basis scales by energy x colour, and by nothing when off', () => {
  for (const { light, scale } of vectors.cases) {
    const got = basisScale(light);
    assert.equal(got.length, 3);
    got.forEach((v, i) => assert.ok(Math.abs(v - scale[i]) < 1e-12, `${JSON.stringify(light)}: ${got}`));
  }
});

test('a light the client has not heard of scales its basis by 1 (the bake\'s unit white)', () => {
  assert.deepEqual(basisScale(undefined), [1, 1, 1]);
});
