// The viewer's rgbe8 decoder against the shared vectors (tests/vectors/rgbe8.json), which the
// Python encoder reproduces byte for byte (tests/farm/test_encoding.py).
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { test } from 'node:test';

import { decodeRgbe8, DEPTH_MAX, DEPTH_MIN } from '../src/core/encoding.js';

const { cases } = JSON.parse(readFileSync(new URL('../../tests/vectors/rgbe8.json', import.meta.url)));

// The PNG's pixels as the browser gives them (RGBA, 3N x 6N) for six 1 px faces; 5N wide with
// each vector's GI bytes as its radiance too.
function image(six, withRadiance = false) {
  const width = withRadiance ? 5 : 3;
  const rgba = new Uint8ClampedArray(width * 6 * 4);
  six.forEach((c, face) => {
    const row = face * width * 4;
    rgba.set([...c.mantissa, 255], row);
    rgba.set([c.exponent, 0, 0, 255], row + 4);
    rgba.set([...c.depth_bytes, 255], row + 8);
    if (withRadiance) {
      rgba.set([...c.mantissa, 255], row + 12);
      rgba.set([c.exponent, 0, 0, 255], row + 16);
    }
  });
  return rgba;
}

test('every vector decodes to its values, +inf background included', () => {
  assert.ok(cases.length >= 10);
  for (let start = 0; start < cases.length; start += 6) {
    const six = cases.slice(start, start + 6);
    while (six.length < 6) six.push(cases[0]);
    const { n, data } = decodeRgbe8(image(six), 3, 6);
    assert.equal(n, 1);
    six.forEach((c, face) => {
      const o = face * 4;
      c.decoded_gi.forEach((v, i) => {
        assert.ok(Math.abs(data[o + i] - v) <= 1e-6 * Math.abs(v), `${c.name} gi[${i}]: ${data[o + i]} != ${v}`);
      });
      if (c.decoded_depth === null) assert.equal(data[o + 3], Infinity, c.name);
      else assert.ok(Math.abs(data[o + 3] - c.decoded_depth) <= 1e-6 * c.decoded_depth, c.name);
    });
  }
});

test('the depth range is the one the vectors use', () => {
  assert.equal(DEPTH_MIN, 1e-4);
  assert.equal(DEPTH_MAX, 1e5);
  const smallest = cases.find((c) => c.name === 'smallest depth');
  const largest = cases.find((c) => c.name === 'largest depth');
  assert.equal(smallest.depth_code, 0);
  assert.equal(largest.depth_code, 2 ** 24 - 2);
});

// With the glossy part (5N wide), the radiance texels are RGBE like the GI: each vector's GI
// bytes in the radiance columns decode to its GI values, and the GI and depth are unchanged.
test('a 5N-wide map decodes its radiance like the GI', () => {
  const six = cases.slice(0, 6);
  const { n, data, radiance } = decodeRgbe8(image(six, true), 5, 6);
  assert.equal(n, 1);
  six.forEach((c, face) => {
    c.decoded_gi.forEach((v, i) => {
      assert.ok(Math.abs(radiance[face * 4 + i] - v) <= 1e-6 * Math.abs(v), `${c.name} radiance[${i}]`);
      assert.ok(Math.abs(data[face * 4 + i] - v) <= 1e-6 * Math.abs(v), `${c.name} gi[${i}]`);
    });
  });
  assert.equal(decodeRgbe8(image(six), 3, 6).radiance, null);
});
