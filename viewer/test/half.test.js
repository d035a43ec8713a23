// The decoding worker's half floats are three.js's, bit for bit (core/half.js has no import,
// so it runs in a worker without an import map).
import assert from 'node:assert/strict';
import { test } from 'node:test';

import { DataUtils } from 'three';

import { toHalf, toHalfFloat } from '../src/core/half.js';

test('half floats match three.js DataUtils.toHalfFloat', () => {
  const values = [0, -0, 1, -1, 0.5, 1 / 3, 65504, -65504, 1e-8, -1e-8, 6e-5, 3e-5, 1234.5678,
                  2 ** -24, 2 ** -14, 0.1, 7.1, 1e30, -1e30];
  for (let i = 0; i < 2000; i++) values.push((Math.random() - 0.5) * 10 ** (Math.random() * 10 - 5));
  for (const v of values) {
    const expected = DataUtils.toHalfFloat(Math.max(-65504, Math.min(65504, v)));
    assert.equal(toHalfFloat(v), expected, `${v}`);
  }
});

test('background depth stays infinite', () => {
  const out = toHalf(new Float32Array([Infinity, 1, 70000]));
  assert.equal(out[0], 0x7c00);
  assert.equal(DataUtils.fromHalfFloat(out[1]), 1);
  assert.equal(DataUtils.fromHalfFloat(out[2]), 65504);
});
